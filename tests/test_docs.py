"""The user documentation (README.md, docs/*.md, benchmarks/README.md) matches the code:
every relative link resolves to a file of the repository (and its anchor to a heading),
every ``torchrl-em`` command shown in a code block parses, ``docs/presets.md`` is what
``docs/generate.py`` writes from the preset files, and the README's Python runs."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_em.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted([ROOT / "README.md", ROOT / "benchmarks" / "README.md", *ROOT.glob("docs/*.md")])
FENCE = re.compile(r"^```([\w-]*)\n(.*?)^```", re.S | re.M)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def code_blocks(text: str, language: str | None = None) -> list[str]:
    return [body for lang, body in FENCE.findall(text) if language is None or lang == language]


def prose(text: str) -> str:
    """The page without its fenced code blocks and inline code (links there are code)."""
    return re.sub(r"`[^`\n]*`", "", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    return {slug(m) for m in re.findall(r"^#+\s+(.*)$", text, re.M)}


def links(page: Path) -> list[str]:
    return [t for t in LINK.findall(prose(page.read_text())) if not re.match(r"[a-z]+:", t)]


def commands(text: str) -> list[list[str]]:
    """The ``torchrl-em ...`` command lines of the code blocks (continuations joined),
    cut at a shell operator."""
    found = []
    for block in code_blocks(text):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip()
            if not line.startswith("torchrl-em "):
                continue
            words = shlex.split(line, comments=True)
            for i, word in enumerate(words):
                if word in {"&&", "||", "|", ";", ">", ">>"}:
                    words = words[:i]
                    break
            found.append(words[1:])
    return found


def test_the_pages_exist_and_have_links_and_commands():
    """Guards against a finder that silently finds nothing."""
    names = {rel(p) for p in PAGES}
    expected = {"algorithms", "extensions", "presets", "reproducing", "results", "torchrl"}
    assert {f"docs/{n}.md" for n in expected} <= names, names
    assert len(links(ROOT / "README.md")) >= 8
    assert sum(len(commands(p.read_text())) for p in PAGES) >= 15


@pytest.mark.parametrize("page", PAGES, ids=rel)
def test_relative_links_resolve(page):
    broken = []
    for target in links(page):
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists() or ROOT not in (resolved, *resolved.parents):
            broken.append(f"{target} (no such file)")
        elif anchor and (resolved.suffix != ".md" or anchor not in anchors(resolved)):
            broken.append(f"{target} (no heading #{anchor})")
    assert not broken, f"{rel(page)}: {broken}"


@pytest.mark.parametrize("page", PAGES, ids=rel)
def test_shown_commands_parse(page):
    parser = build_parser()
    failures = []
    for argv in commands(page.read_text()):
        if "--help" in argv or "-h" in argv:
            continue
        stderr = io.StringIO()
        try:
            with contextlib.redirect_stderr(stderr):
                parser.parse_args(argv)
        except SystemExit:
            failures.append(f"torchrl-em {shlex.join(argv)}: {stderr.getvalue().strip()}")
    assert not failures, "\n".join(failures)


def test_a_wrong_command_is_caught():
    """The check above can fail: an unknown flag is a parse error."""
    (argv,) = commands("```bash\ntorchrl-em train --algo lem --no-such-flag 1\n```\n")
    with pytest.raises(SystemExit), contextlib.redirect_stderr(io.StringIO()):
        build_parser().parse_args(argv)


def load_generator():
    spec = importlib.util.spec_from_file_location("docs_generate", ROOT / "docs" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_presets_page_is_up_to_date(tmp_path):
    """``python docs/generate.py`` after changing a preset file."""
    generator = load_generator()
    out = tmp_path / "presets.md"
    assert generator.main(["--out", str(out)]) == 0
    current = (ROOT / "docs" / "presets.md").read_text()
    assert out.read_text() == current, "docs/presets.md is stale: run python docs/generate.py"
    assert generator.main(["--check", "--out", str(ROOT / "docs" / "presets.md")]) == 0
    for algo in ("lem", "cbem", "trpo", "ppo"):  # every algorithm's recommended preset
        assert f"| cartpole | 200 | {algo} | **default** |" in current


def test_every_python_block_compiles():
    for page in PAGES:
        for i, block in enumerate(code_blocks(page.read_text(), "python")):
            compile(block, f"{rel(page)} python block {i}", "exec")


def test_readme_example_is_examples_quickstart_and_learns():
    """The README's Python example is ``examples/quickstart.py``, which runs and learns:
    seed 0 reaches CartPole's cap of 200 within its 24,000 env steps."""
    first = code_blocks((ROOT / "README.md").read_text(), "python")[0]
    assert first == (ROOT / "examples" / "quickstart.py").read_text()
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "quickstart.py")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    returns = [float(r) for r in re.findall(r"mean return\s+([\d.]+)", proc.stdout)]
    assert len(returns) >= 20, proc.stdout
    assert returns[0] < 50 and max(returns[-5:]) >= 195, proc.stdout


def test_readme_trainer_snippet_runs():
    """The README's trainer lines, on the example's env and actor, with a small budget."""
    blocks = code_blocks((ROOT / "README.md").read_text(), "python")
    (snippet,) = [b for b in blocks if "LEMTrainer(" in b]
    assert "total_frames=24_000" in snippet
    quick = blocks[0].split("for i, batch")[0].replace("total_frames=24_000", "total_frames=-1")
    namespace: dict = {}
    exec(compile(quick, "quickstart set-up", "exec"), namespace)
    small = snippet.replace("total_frames=24_000", "total_frames=1_600")
    exec(compile(small, "README trainer", "exec"), namespace)
    assert namespace["trainer"].collected_frames == 1_600


def resolve(dotted: str):
    """The object a dotted ``torchrl_em....`` name refers to (a module, or an attribute of
    the longest importable module prefix)."""
    import importlib

    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(dotted)


def test_named_functions_and_modules_exist():
    """Every ``torchrl_em.<...>`` name the pages show in inline code is a real object."""
    names = set()
    for page in PAGES:
        for code in re.findall(r"`([^`\n]+)`", FENCE.sub("", page.read_text())):
            names.update(re.findall(r"\btorchrl_em(?:\.\w+)+", code))
    assert len(names) >= 15, names
    missing = []
    for name in sorted(names):
        try:
            resolve(name)
        except (ImportError, AttributeError):
            missing.append(name)
    assert not missing, missing


def test_readme_layout_matches_the_tree():
    """Every folder and file the README's Layout block names exists, and every package
    folder of ``torchrl_em`` is named there."""
    (layout,) = [b for b in code_blocks((ROOT / "README.md").read_text(), "") if "torchrl_em/" in b]
    named, parent = [], ROOT
    for line in layout.splitlines():
        entry = line.split()[0] if line.strip() else ""
        if not entry:
            continue
        if not line.startswith(" "):
            parent = ROOT if entry != "torchrl_em/" else ROOT / "torchrl_em"
            named.append(ROOT / entry.rstrip("/"))
        else:
            named.append(parent / entry.rstrip("/"))
    missing = [rel(p) for p in named if not p.exists()]
    assert not missing, missing
    packages = {p for p in (ROOT / "torchrl_em").iterdir() if (p / "__init__.py").exists()}
    assert packages <= set(named), sorted(rel(p) for p in packages - set(named))
