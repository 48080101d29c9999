"""The package's layers: no module imports from a layer above its own (at any depth of
the module: a function-level import is an import too), hence no import circle."""

import ast
from pathlib import Path

import torchrl_em

#: Lowest first: pure tensor functions, data, networks, envs, the losses and updates, the
#: baselines, the configuration, the wiring (the command line's loop, the trainers),
#: experiments and tuning over them, the command line on top.
LAYERS = (
    "functional",
    "data",
    "models",
    "envs",
    "objectives",
    "optimizers",
    "baselines",
    "config",
    "training",
    "trainers",
    "experiments",
    "tuning",
    "cli",
)


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.lineno, node.module
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name


def test_no_module_imports_from_a_higher_layer():
    root = Path(torchrl_em.__file__).parent
    checked, upward = 0, []
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts == ("__init__",):
            continue  # the package's public names gather every layer
        layer = parts[0]
        assert layer in LAYERS, f"{path}: a layer the test does not know"
        for lineno, module in _imports(path):
            if not module.startswith("torchrl_em."):
                continue
            other = module.split(".")[1]
            checked += 1
            if LAYERS.index(other) > LAYERS.index(layer):
                upward.append(f"{path.relative_to(root)}:{lineno} imports {module}")
    assert checked > 100
    assert upward == []
