"""``torchrl-em tune``: the subcommand's options and its entry point (used by ``cli.py``).

Importing this module does not import Optuna (the optional ``torchrl-em[tune]`` extra);
running the command does.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from torchrl_em.tuning.objective import SCORE_RANGES
from torchrl_em.tuning.seeds import DEFAULT_TUNING_SEEDS, TUNING_SEED_MIN
from torchrl_em.tuning.space import SPACES


def add_parser(commands) -> argparse.ArgumentParser:
    """Add the ``tune`` subparser to ``commands`` (an ``add_subparsers`` object)."""
    tune = commands.add_parser(
        "tune",
        help="tune one algorithm's hyperparameters with Optuna (resumable)",
        description=(
            "Search one algorithm's hyperparameters with Optuna (TPE sampler, median pruner). "
            "Each trial trains on every tuning seed; its objective is the mean normalised area "
            "under the 100-episode-mean curve over the budget (1 = solved from the start). "
            "Writes OUT/trials.csv, OUT/best.json and OUT/study.png; the study lives in "
            "OUT/study.db (or --storage), so rerunning the same command continues it."
        ),
    )
    tune.add_argument("--algo", required=True, choices=sorted(SPACES), help="algorithm to tune")
    tune.add_argument(
        "--env",
        default="cartpole",
        choices=sorted(SCORE_RANGES),
        help="environment (default cartpole)",
    )
    tune.add_argument(
        "--trials",
        type=int,
        required=True,
        help="finished trials (complete, pruned or failed; interrupted ones do not count "
        "and are run again) the study should hold; a rerun continues up to this number",
    )
    tune.add_argument(
        "--budget", type=int, required=True, help="environment steps per seed and trial"
    )
    tune.add_argument(
        "--seeds",
        default=",".join(map(str, DEFAULT_TUNING_SEEDS)),
        help=f"comma-separated tuning seeds, each >= {TUNING_SEED_MIN} (seeds below are "
        f"reserved for reporting; default {','.join(map(str, DEFAULT_TUNING_SEEDS))})",
    )
    tune.add_argument("--out", required=True, help="output directory of the study")
    tune.add_argument(
        "--storage",
        default=None,
        help="Optuna storage URL (default sqlite:///OUT/study.db; memory: a throw-away study)",
    )
    tune.add_argument(
        "--study-name", default=None, help="study name in the storage (default ALGO-ENV)"
    )
    tune.add_argument(
        "--base-preset",
        default=None,
        help="preset the searched settings override (default paper on the paper's tasks, "
        "else schema: the schema defaults on the task)",
    )
    tune.add_argument("--max-steps", type=int, help="T: episode cap (default the task's limit)")
    tune.add_argument(
        "--beyond-paper",
        action="store_true",
        help="also search the named extensions beyond the paper (LEM: per-step --credit "
        "reward_to_go/gae, its critic, --lambda-scale; CBEM: --credit gae segments, "
        "--segment-length, its critic, --return-transform rank; TRPO: --return-transform rank)",
    )
    tune.add_argument(
        "--sampler-seed", type=int, default=0, help="seed of the TPE sampler (default 0)"
    )
    tune.add_argument(
        "--reports-per-seed",
        type=int,
        default=10,
        help="intermediate objective values reported per seed for pruning (default 10)",
    )
    tune.add_argument(
        "--startup-trials",
        type=int,
        default=5,
        help="trials run to the end before the median pruner may stop one (default 5)",
    )
    tune.add_argument(
        "--enqueue",
        action="append",
        default=[],
        metavar="JSON",
        help="run this point first: a JSON object of trial parameters (names as in "
        "trials.csv without params_), e.g. an existing preset's; repeatable",
    )
    tune.add_argument("--no-prune", action="store_true", help="run every trial to its end")
    tune.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return tune


def _seeds(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ValueError(f"--seeds takes comma-separated integers, got {text!r}") from None


def _enqueued(text: str) -> dict:
    try:
        params = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"--enqueue takes a JSON object, got {text!r} ({error})") from None
    if not isinstance(params, dict):
        raise ValueError(f"--enqueue takes a JSON object, got {text!r}")
    return params


def run(args: argparse.Namespace, parser: argparse.ArgumentParser, argv=None) -> int:
    """Run the parsed ``tune`` command (``argv``: its arguments, recorded in the study as
    the exact command; default ``sys.argv[1:]``); bad input ends in ``parser.error``."""
    from torchrl_em.tuning.study import TuneSettings

    try:
        settings = TuneSettings(
            algo=args.algo,
            env=args.env,
            trials=args.trials,
            budget=args.budget,
            seeds=_seeds(args.seeds),
            out=args.out,
            storage=args.storage,
            base_preset=args.base_preset,
            max_steps=args.max_steps,
            beyond_paper=args.beyond_paper,
            study_name=args.study_name,
            sampler_seed=args.sampler_seed,
            reports_per_seed=args.reports_per_seed,
            prune=not args.no_prune,
            startup_trials=args.startup_trials,
            progress=not args.no_progress,
            enqueue=tuple(_enqueued(text) for text in args.enqueue),
            command=shlex.join(["torchrl-em", *(sys.argv[1:] if argv is None else argv)]),
        )
        from torchrl_em.training.config import preset

        preset(settings.algo, settings.env, settings.base_preset)  # fails now, not per trial
    except ValueError as error:
        parser.error(str(error))
    try:
        import optuna  # noqa: F401
    except ImportError:
        parser.error("torchrl-em tune needs Optuna: pip install 'torchrl-em[tune]'")
    from torchrl_em.tuning.study import tune

    try:
        study = tune(settings)
    except ValueError as error:  # e.g. a stored study started with other settings
        parser.error(str(error))
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM (TrainingInterrupted): outputs are written
        print(
            "torchrl-em tune: interrupted; the running trial is recorded as FAIL "
            f"(interrupted), does not count toward --trials and runs again when the same "
            f"command is rerun. Outputs so far: {settings.out}/",
            file=sys.stderr,
        )
        return 130
    states = {}
    for trial in study.trials:
        states[trial.state.name.lower()] = states.get(trial.state.name.lower(), 0) + 1
    summary = ", ".join(f"{n} {s}" for s, n in sorted(states.items()))
    try:
        best = f"best trial {study.best_trial.number}: {study.best_value:.4f}"
    except ValueError:
        best = "no completed trial yet"
    print(f"study {settings.name}: {summary}; {best}; wrote {settings.out}/")
    return 0
