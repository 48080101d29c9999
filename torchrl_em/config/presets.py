"""Presets: named settings per algorithm and task, kept as data.

One YAML file per algorithm (``torchrl_em/config/presets/<algo>.yaml``, as
rl-baselines3-zoo's ``hyperparams/<algo>.yml``), keyed by task, then by preset name:

.. code-block:: yaml

    cartpole:
      paper:                    # Table I (only on the paper's tasks)
        description: ...
        source: the paper, Table I
      default:                  # the recommended one: what `torchrl-em train` runs
        description: ...
        source: ...             # the study and the out-of-sample runs behind it
        batch_steps: 104        # any field of TrainConfig or of the algorithm's config
        lr: 0.01

Every key other than ``description``, ``source`` and ``base`` (a preset of the same task
to start from) is a setting of :mod:`torchrl_em.config.schema`, overriding its default;
the file is validated against the schema when it is loaded. Experimental presets live
outside the package (``benchmarks/configs/``) in the same format and are loaded with
``preset_file=`` (``torchrl-em train --preset-file``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from torchrl_em.config.schema import ALGO_CONFIGS, TrainConfig
from torchrl_em.config.settings import format_value, setting_info

__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "Preset",
    "load_preset_file",
    "preset",
    "preset_changes",
    "preset_entry",
    "presets_for",
    "presets_table",
]

#: The preset ``torchrl-em train`` and :func:`preset` use when none is named.
DEFAULT_PRESET = "default"
#: Not a preset entry: the schema's defaults on the task (what the tuner starts from
#: where the task has no ``paper`` preset).
SCHEMA_DEFAULTS = "schema"
PRESET_DIR = Path(__file__).with_name("presets")
_META_KEYS = ("description", "source", "base")


@dataclass(frozen=True)
class Preset:
    """One named preset: where it applies, what it says, and the settings it changes."""

    algo: str
    env: str
    name: str
    description: str
    source: str
    #: settings over the schema defaults, flat (run and algorithm fields), ``base`` resolved
    settings: dict = field(default_factory=dict)
    file: str = ""

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.algo, self.env, self.name)


def _run_fields() -> set[str]:
    return set(setting_info(TrainConfig)) - {"env", "algo", "seed"}


def _split(algo: str, settings: dict, where: str) -> tuple[dict, dict]:
    """Flat settings -> (run fields, algorithm fields); unknown keys are an error."""
    run_fields, algo_fields = _run_fields(), set(setting_info(ALGO_CONFIGS[algo]))
    run, section = {}, {}
    for key, value in settings.items():
        if key in run_fields:
            run[key] = value
        elif key in algo_fields:
            section[key] = value
        else:
            raise ValueError(
                f"{where}: {key!r} is not a setting of {algo} (TrainConfig or "
                f"{ALGO_CONFIGS[algo].__name__}); known: {sorted(run_fields | algo_fields)}"
            )
    return run, section


def load_preset_file(path: str | Path, algo: str | None = None) -> dict[tuple, Preset]:
    """The presets of one YAML file (the algorithm is the file's stem unless given),
    each validated by building its :class:`TrainConfig`."""
    path = Path(path)
    algo = algo or path.stem
    if algo not in ALGO_CONFIGS:
        raise ValueError(
            f"{path}: the file name must be an algorithm ({sorted(ALGO_CONFIGS)}), got {algo!r}"
        )
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"cannot read presets file {path}: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping task -> preset name -> settings")
    from torchrl_em.envs.make import env_spec

    found: dict[tuple, Preset] = {}
    for env, named in data.items():
        try:
            env_spec(env)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
        if not isinstance(named, dict):
            raise ValueError(f"{path}: {env}: expected a mapping preset name -> settings")
        for name in named:
            found[(algo, env, name)] = _resolve(path, algo, env, name, named, set())
    return found


def _resolve(path, algo, env, name, named: dict, seen: set) -> Preset:
    where = f"{path}: {env}/{name}"
    entry = named.get(name)
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected a mapping of settings")
    for key in ("description", "source"):
        if not isinstance(entry.get(key), str) or not entry[key].strip():
            raise ValueError(f"{where}: needs a one-line {key!r}")
    settings = {k: v for k, v in entry.items() if k not in _META_KEYS}
    base = entry.get("base")
    if base is not None:
        if base in seen or base == name or base not in named:
            raise ValueError(f"{where}: base {base!r} is not another preset of {env}")
        settings = {**_resolve(path, algo, env, base, named, seen | {name}).settings, **settings}
    run, section = _split(algo, settings, where)
    try:
        TrainConfig(env=env, algo=algo, **run, **{algo: section})
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where}: {error}") from None
    return Preset(
        algo=algo,
        env=env,
        name=name,
        description=" ".join(entry["description"].split()),
        source=" ".join(entry["source"].split()),
        settings=settings,
        file=str(path),
    )


def _load_package_presets() -> dict[tuple, Preset]:
    found: dict[tuple, Preset] = {}
    for path in sorted(PRESET_DIR.glob("*.yaml")):
        found.update(load_preset_file(path))
    return found


#: The package's presets, ``(algo, env, name) -> Preset``.
PRESETS: dict[tuple[str, str, str], Preset] = _load_package_presets()


def presets_for(preset_file: str | Path | None = None, algo: str | None = None) -> dict:
    """The package's presets, plus those of ``preset_file`` (which win on the same key)."""
    if preset_file is None:
        return PRESETS
    return {**PRESETS, **load_preset_file(preset_file, algo)}


def preset(
    algo: str,
    env: str,
    name: str = DEFAULT_PRESET,
    *,
    preset_file: str | Path | None = None,
    **overrides,
) -> TrainConfig:
    """The :class:`TrainConfig` of preset ``(algo, env, name)`` with ``overrides`` on top.

    ``overrides`` may hold :class:`TrainConfig` fields, the algorithm's fields (flat, as in
    the preset files) and, under ``lem=`` / ``cbem=`` / ... , a dict of that algorithm's
    fields. ``preset_file`` adds the presets of a YAML file of the same format.
    """
    known = presets_for(preset_file, algo if preset_file else None)
    key = (algo, env, name)
    if name == SCHEMA_DEFAULTS and algo in ALGO_CONFIGS:
        known = {**known, key: Preset(algo, env, name, "the schema defaults", "schema")}
    if key not in known:
        names = sorted(n for a, e, n in known if (a, e) == (algo, env))
        if algo not in ALGO_CONFIGS:
            raise ValueError(f"unknown algo {algo!r}; choose one of {sorted(ALGO_CONFIGS)}")
        from torchrl_em.envs.make import env_spec

        env_spec(env)
        hint = f"known: {names}" if names else "it has none: name every setting yourself"
        renamed = renamed_presets().get(key)
        if renamed is not None:
            new_env, new_name, where = renamed
            place = "" if where == "package" else f" in --preset-file {where}"
            hint = f"it is now --env {new_env} --preset {new_name}{place} ({hint})"
        raise ValueError(f"no preset {name!r} for algo {algo!r} on env {env!r}; {hint}")
    sections = {s: overrides.pop(s) for s in list(overrides) if s in ALGO_CONFIGS}
    seed = {"seed": overrides.pop("seed")} if "seed" in overrides else {}
    run, section = _split(algo, {**known[key].settings, **overrides}, "overrides")
    section.update(sections.pop(algo, {}))
    return TrainConfig(env=env, algo=algo, **seed, **run, **{algo: section}, **sections)


def tuning_base(algo: str, env: str) -> str:
    """The preset a study's draws apply to: ``paper`` where the task has one, else the
    schema defaults (:data:`SCHEMA_DEFAULTS`)."""
    return "paper" if (algo, env, "paper") in PRESETS else SCHEMA_DEFAULTS


def renamed_presets() -> dict[tuple[str, str, str], tuple[str, str, str]]:
    """Former preset names: ``(algo, old env, old name) -> (env, name, file)``, where file
    is ``"package"`` or the experimental presets file that holds it now."""
    import csv

    path = Path(__file__).with_name("renamed_presets.csv")
    with path.open(newline="") as f:
        return {
            (r["algo"], r["old_env"], r["old_preset"]): (r["env"], r["preset"], r["file"])
            for r in csv.DictReader(f)
        }


def preset_changes(algo: str, env: str, name: str, preset_file=None) -> dict[str, object]:
    """The settings of a preset that differ from the schema defaults on its task."""
    chosen = dataclasses.asdict(preset(algo, env, name, preset_file=preset_file))
    base = dataclasses.asdict(TrainConfig(env=env, algo=algo))
    changes = {k: v for k, v in chosen[algo].items() if base[algo][k] != v}
    for key in _run_fields():
        if base[key] != chosen[key]:
            changes[key] = chosen[key]
    order = list(setting_info(TrainConfig)) + list(chosen[algo])
    return dict(sorted(changes.items(), key=lambda kv: order.index(kv[0])))


def presets_table(
    algo: str | None = None,
    env: str | None = None,
    *,
    settings: bool = False,
    preset_file: str | Path | None = None,
) -> str:
    """A markdown table of the presets (optionally of one algorithm and/or task): task,
    its episode limit T, algorithm, preset (the recommended one marked), description,
    source; with ``settings`` also what each changes from the schema defaults."""
    from torchrl_em.envs.make import ENVS

    known = presets_for(preset_file)
    keys = [k for k in known if (algo is None or k[0] == algo) and (env is None or k[1] == env)]
    if not keys:
        raise ValueError(f"no presets for algo {algo!r} on env {env!r}")
    task_order, algo_order = list(ENVS), list(ALGO_CONFIGS)

    def rank(key):
        name_rank = {DEFAULT_PRESET: 0, "paper": 1}.get(key[2], 2)
        return (task_order.index(key[1]), algo_order.index(key[0]), name_rank, key[2])

    header = "| task | T | algo | preset | description | source |"
    rule = "|---|---|---|---|---|---|"
    if settings:
        header, rule = header + " settings |", rule + "---|"
    lines = [header, rule]
    for key in sorted(keys, key=rank):
        entry = known[key]
        name = f"**{key[2]}** (recommended)" if key[2] == DEFAULT_PRESET else key[2]
        T = preset(*key, preset_file=preset_file).max_steps
        row = f"| {key[1]} | {T} | {key[0]} | {name} | {entry.description} | {entry.source} |"
        if settings:
            changes = preset_changes(*key, preset_file=preset_file)
            row += (
                " "
                + (", ".join(f"{k}={format_value(v)}" for k, v in changes.items()) or "-")
                + " |"
            )
        lines.append(row)
    return "\n".join(lines)


def preset_entry(
    algo: str, env: str, name: str, settings: dict, *, description: str, source: str
) -> str:
    """The YAML text of one preset entry (what ``torchrl-em tune`` writes for its best
    trial), validated as :func:`load_preset_file` would; paste it into a presets file."""
    flat = {}
    for key, value in settings.items():
        if key in ALGO_CONFIGS:
            flat.update(value)
        else:
            flat[key] = value
    flat = {k: list(v) if isinstance(v, tuple) else v for k, v in flat.items()}
    run, section = _split(algo, flat, f"{env}/{name}")
    TrainConfig(env=env, algo=algo, **run, **{algo: section})
    entry = {env: {name: {"description": description, "source": source, **flat}}}
    return yaml.safe_dump(entry, sort_keys=False, width=100)


def with_section_defaults(stored: dict) -> dict:
    """A stored :meth:`TrainConfig.to_dict` with the algorithm-section fields added since
    it was written filled with their defaults, so that checkpoints of earlier versions
    still compare equal to the same settings today."""
    stored = dict(stored)
    for section, cls in ALGO_CONFIGS.items():
        if isinstance(stored.get(section), dict):
            defaults = dataclasses.asdict(cls())
            stored[section] = {**defaults, **stored[section]}
    return stored
