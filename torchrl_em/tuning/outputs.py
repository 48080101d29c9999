"""What a study leaves in ``OUT/``: ``trials.csv``, ``best.json`` and ``study.png``."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

from torchrl_em.config.schema import ALGO_CONFIGS, setting_info
from torchrl_em.config.schema import RUN_SETTINGS as COMMON_FLAGS


def write_outputs(study, settings, *, plot: bool = True) -> dict[str, Path]:
    """Write ``trials.csv``, ``best.json`` (once a trial completed) and, with ``plot``,
    ``study.png``; returns their paths."""
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"trials": write_trials(study, out / "trials.csv")}
    if plot:
        paths["plot"] = plot_study(study, out / "study.png")
    best = best_summary(study, settings)
    if best is not None:
        paths["best"] = out / "best.json"
        paths["best"].write_text(json.dumps(best, indent=2) + "\n")
    return paths


def write_trials(study, path: Path) -> Path:
    """One row per trial: number, state, value, duration, params, per-seed scores and
    solve points, the last reported value (pruned trials), the error (failed ones)."""
    trials = study.get_trials(deepcopy=False)
    params = sorted({name for t in trials for name in t.params})
    attrs = sorted({name for t in trials for name in t.user_attrs} - {"overrides", "error"})
    columns = ["number", "state", "value", "datetime_start", "duration_s", "last_report"]
    columns += [f"params_{n}" for n in params] + attrs + ["error"]
    with Path(path).open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for t in trials:
            duration = t.duration.total_seconds() if t.duration is not None else None
            last = (
                t.intermediate_values[max(t.intermediate_values)] if t.intermediate_values else None
            )
            row = {
                "number": t.number,
                "state": t.state.name,
                "value": t.value,
                "datetime_start": t.datetime_start.isoformat() if t.datetime_start else None,
                "duration_s": round(duration, 2) if duration is not None else None,
                "last_report": last,
                "error": t.user_attrs.get("error"),
                **{f"params_{n}": t.params.get(n) for n in params},
                **{n: t.user_attrs.get(n) for n in attrs},
            }
            writer.writerow({k: "" if v is None else v for k, v in row.items()})
    return path


def train_command(algo: str, env: str, base_preset: str, overrides: dict, seed: str = "SEED"):
    """The ``torchrl-em train`` command of ``overrides``, and the settings it cannot express
    (no such flag), which need a preset entry (:func:`torchrl_em.config.presets.preset_entry`)."""
    flags = {name for name, info in setting_info(ALGO_CONFIGS[algo]).items() if info.flag}
    parts = ["torchrl-em", "train", "--algo", algo, "--env", env, "--preset", base_preset]
    parts += ["--seed", seed]
    missing = []
    for key in COMMON_FLAGS:
        if key in overrides:
            value = overrides[key]
            text = ",".join(str(h) for h in value) if key == "hidden" else str(value)
            parts += ["--" + key.replace("_", "-"), text]
    for key, value in overrides.get(algo, {}).items():
        if key in flags:
            text = ",".join(str(h) for h in value) if isinstance(value, tuple | list) else value
            parts += ["--" + key.replace("_", "-"), "none" if text is None else str(text)]
        else:
            missing.append(f"{algo}.{key}={value!r}")
    return " ".join(parts), missing


def best_summary(study, settings) -> dict | None:
    """The best completed trial: value, params, preset overrides, commands, per-seed data."""
    from optuna.trial import TrialState

    try:
        best = study.best_trial
    except ValueError:
        return None
    overrides = best.user_attrs["overrides"]
    command, missing = train_command(settings.algo, settings.env, settings.base_preset, overrides)
    counts = {}
    for trial in study.get_trials(deepcopy=False):
        counts[trial.state.name] = counts.get(trial.state.name, 0) + 1
    per_seed = {
        seed: {
            "score": best.user_attrs.get(f"score_seed{seed}"),
            "solve_env_steps": best.user_attrs.get(f"solve_steps_seed{seed}"),
            "seconds": best.user_attrs.get(f"seconds_seed{seed}"),
        }
        for seed in settings.seeds
    }
    return {
        "study": settings.name,
        "storage": settings.storage_url,
        "tune_command": study.user_attrs.get("command") or settings.command,
        "objective": (
            "mean over the tuning seeds of the normalised area under the 100-episode-mean "
            "curve over the budget (torchrl_em/tuning/objective.py); maximised, in [0, 1]"
        ),
        "algo": settings.algo,
        "env": settings.env,
        "budget_env_steps": settings.budget,
        "tuning_seeds": list(settings.seeds),
        "trials": counts,
        "completed": sum(t.state == TrialState.COMPLETE for t in study.trials),
        "best_trial": best.number,
        "value": best.value,
        "params": best.params,
        "per_seed": per_seed,
        "git_commit": best.user_attrs.get("git_commit"),
        "preset_overrides": overrides,
        "train_command": command,
        "not_expressible_as_train_flags": missing,
        "preset_entry": _preset_entry(settings, best, overrides),
    }


def _preset_entry(settings, best, overrides) -> str:
    """The best trial as a presets-file entry (YAML), to paste under the algorithm's file."""
    from torchrl_em.config.presets import preset, preset_changes, preset_entry

    base = preset_changes(settings.algo, settings.env, settings.base_preset)
    config = preset(settings.algo, settings.env, settings.base_preset, **overrides)
    chosen = {**base}
    for key, value in dataclasses.asdict(config).items():
        if key == settings.algo:
            chosen.update(value)
        elif key not in ALGO_CONFIGS and key not in ("env", "algo", "seed"):
            chosen[key] = value
    from torchrl_em.config.schema import TrainConfig

    defaults = TrainConfig(env=settings.env, algo=settings.algo).to_dict()
    flat_defaults = {**defaults, **defaults[settings.algo]}
    changed = {k: v for k, v in chosen.items() if flat_defaults.get(k) != v}
    seeds = ",".join(map(str, settings.seeds))
    return preset_entry(
        settings.algo,
        settings.env,
        f"trial-{best.number}",
        changed,
        description="(describe what it changes)",
        source=f"best trial ({best.number}) of study {settings.name!r} on tuning seeds {seeds}, "
        f"{settings.budget} env steps per seed",
    )


def plot_study(study, path: Path) -> Path:
    """(a) optimisation history (value per trial, best so far; pruned at their last
    reported value, failed at the bottom) and (b) parameter importances (Optuna's default
    evaluator, PED-ANOVA in Optuna 4-5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    fig, (history, importance) = plt.subplots(1, 2, figsize=(11, 4))
    marks = {
        TrialState.COMPLETE: ("o", "C0", "complete"),
        TrialState.PRUNED: ("x", "0.5", "pruned (last report)"),
        TrialState.FAIL: ("v", "C3", "failed"),
    }
    for state, (marker, color, label) in marks.items():
        xs, ys = [], []
        for t in trials:
            if t.state != state:
                continue
            if state == TrialState.COMPLETE:
                y = t.value
            elif state == TrialState.PRUNED and t.intermediate_values:
                y = t.intermediate_values[max(t.intermediate_values)]
            else:
                y = 0.0
            xs.append(t.number)
            ys.append(y)
        if xs:
            history.scatter(xs, ys, marker=marker, color=color, label=f"{label} ({len(xs)})")
    best, xs, ys = -math.inf, [], []
    for t in trials:
        if t.state == TrialState.COMPLETE:
            best = max(best, t.value)
        if best > -math.inf:
            xs.append(t.number)
            ys.append(best)
    if xs:
        history.step(xs, ys, where="post", color="C1", label="best so far")
    history.set(xlabel="trial", ylabel="objective (normalised curve area)", title="(a) history")
    history.set_ylim(-0.05, 1.05)
    history.legend(loc="lower right", fontsize=8)

    importance.set_title("(b) parameter importances (Optuna's default evaluator)")
    try:
        import warnings

        import optuna

        with warnings.catch_warnings():  # "too few trials": the panel says so instead
            warnings.simplefilter("ignore", UserWarning)
            values = optuna.importance.get_param_importances(study)
    except (ValueError, RuntimeError) as error:
        values, reason = {}, str(error)
    else:
        reason = "needs completed trials with varied parameters"
    if values:
        names = list(values)[::-1]
        importance.barh(names, [values[n] for n in names], color="C0")
        importance.set_xlabel("importance")
    else:
        importance.text(0.5, 0.5, reason[:80], ha="center", va="center", wrap=True)
        importance.set_axis_off()
    fig.suptitle(f"study {study.study_name}: {len(trials)} trials")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
