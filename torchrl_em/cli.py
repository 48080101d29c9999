"""Command line: ``torchrl-em train ...``."""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings

from torchrl_em.config.presets import DEFAULT_PRESET, PRESETS
from torchrl_em.config.schema import ALGO_CONFIGS, RUN_SETTINGS, TrainConfig
from torchrl_em.config.settings import format_value, setting_info
from torchrl_em.envs.make import ENVS
from torchrl_em.experiments.evaluate import add_parser as add_evaluate_parser
from torchrl_em.training.loggers import LOGGERS, row_logger
from torchrl_em.tuning.command import add_parser as add_tune_parser


def _parse_value(info, flag: str):
    """The argparse ``type=`` of a schema setting (``none`` where it may be unset)."""

    def parse(text: str):
        if info.optional and text.lower() == "none":
            return None
        try:
            if info.kind is bool:
                return {"true": True, "1": True, "yes": True, "false": False, "0": False,
                        "no": False}[text.lower()]
            if info.kind is tuple:
                return tuple(int(h) for h in text.split(","))
            return info.kind(text)
        except (ValueError, KeyError):
            what = {bool: "true or false", tuple: "comma-separated integers", int: "an integer",
                    float: "a number", str: "a string"}[info.kind]
            raise argparse.ArgumentTypeError(f"{flag} takes {what}, got {text!r}") from None

    return parse


def algorithm_flags() -> dict[str, dict[str, object]]:
    """Every algorithm setting of :mod:`torchrl_em.config.schema` as one ``train`` flag:
    ``name -> {algo: SettingInfo}`` (a name several algorithms share is one flag that
    applies to the chosen ``--algo``'s setting)."""
    flags: dict[str, dict[str, object]] = {}
    for algo, cls in ALGO_CONFIGS.items():
        for name, info in setting_info(cls).items():
            if info.flag:
                flags.setdefault(name, {})[algo] = info
    return flags


def _flag_help(per_algo: dict) -> str:
    parts = []
    for algo, info in per_algo.items():
        default = "none" if info.default is None else format_value(info.default)
        extra = ", beyond the paper" if info.beyond_paper else ""
        parts.append(f"{algo.upper()}{extra}: {info.doc} (schema default {default})")
    return "; ".join(parts).replace("%", "%%")


def _algos() -> list[str]:
    return list(ALGO_CONFIGS)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="torchrl-em", description="Constrained EM policy search (LEM, CBEM) on TorchRL."
    )
    commands = parser.add_subparsers(dest="command", required=True)
    train = commands.add_parser(
        "train",
        help="train one algorithm on one environment",
        description="Train one algorithm; writes metrics.csv, curve.png, policy.pt and config.json to --out.",
    )
    train.add_argument("--algo", default="lem", choices=_algos(), help="algorithm (default lem)")
    train.add_argument(
        "--env", default="cartpole", choices=sorted(ENVS), help="environment (default cartpole)"
    )
    train.add_argument(
        "--preset",
        default=DEFAULT_PRESET,
        help="named settings of --algo on --env: default (the recommended one), paper "
        "(Table I, on the paper's tasks), ...; `torchrl-em presets` lists them",
    )
    train.add_argument(
        "--preset-file",
        default=None,
        help="a YAML file of further presets, in the format of torchrl_em/config/presets/ALGO.yaml "
        "(e.g. benchmarks/configs/ALGO.yaml, the experimental ones)",
    )
    train.add_argument(
        "--seed", type=int, default=0, help="random seed of torch and the environments (default 0)"
    )
    train.add_argument("--out", default=None, help="output directory (default runs/ALGO-ENV-seedS)")
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    train.add_argument(
        "--stop-when-solved", action="store_true", help="stop at the first solved iteration"
    )
    train.add_argument(
        "--eval-every",
        type=int,
        default=0,
        help="every N iterations (and at the last) log the mean return of greedy episodes "
        "as greedy_mean (0: never, the default)",
    )
    train.add_argument(
        "--eval-episodes",
        type=int,
        default=10,
        help="episodes per greedy evaluation (default 10)",
    )
    train.add_argument(
        "--update-threads",
        type=int,
        default=1,
        help="torch threads for the update (default 1; collection always uses one): 2 on "
        "an otherwise idle 2-core machine speeds up large updates ~1.5x",
    )
    train.add_argument(
        "--workers",
        type=int,
        default=1,
        help="collector processes, each with --num-envs copies (default 1)",
    )
    train.add_argument(
        "--async-collection",
        action="store_true",
        help="collect the next batch in a background process while updating on the last "
        "(one update of policy lag; resume not exact)",
    )
    train.add_argument(
        "--checkpoint-every",
        type=int,
        default=10,
        help="iterations between checkpoints in --out, plus one at the end (0: none; default 10)",
    )
    train.add_argument(
        "--resume",
        action="store_true",
        help="continue from --out/checkpoint.pt (identical results with 1 worker)",
    )
    train.add_argument(
        "--overwrite",
        action="store_true",
        help="start again in an --out that holds a run, removing its files and checkpoint",
    )
    train.add_argument(
        "--logger",
        choices=LOGGERS,
        default=None,
        help="also log every row through torchrl.record.loggers, under --out/LOGGER "
        "(metrics.csv is written either way)",
    )
    presets = commands.add_parser(
        "presets",
        help="list the named presets as a table",
        description="A markdown table of the presets (torchrl_em/config/presets/*.yaml): task, "
        "its episode limit T, algorithm, preset (the recommended default marked), description "
        "and the source of its evidence.",
    )
    presets.add_argument("--algo", choices=_algos(), help="only this algorithm's presets")
    presets.add_argument("--env", choices=sorted(ENVS), help="only this environment's presets")
    presets.add_argument(
        "--settings", action="store_true", help="add what each changes from the schema defaults"
    )
    presets.add_argument("--preset-file", default=None, help="also list this file's presets")
    reproduce = commands.add_parser(
        "reproduce",
        help="rerun the paper's experiments on one environment",
        description=(
            "Run every (algorithm, seed) with progress bars and checkpoints (an interrupted "
            "reproduction resumes where it stopped), then write DIR/ENV.png (the paper's figure "
            "layout) and DIR/ENV.md (a table)."
        ),
    )
    reproduce.add_argument(
        "--env", default="cartpole", choices=sorted(ENVS), help="environment (default cartpole)"
    )
    reproduce.add_argument(
        "--algos",
        default=None,
        help="comma-separated algorithms (default: all six that have the --preset for "
        "--env: on continuous-action envs every one but DQN)",
    )
    reproduce.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    reproduce.add_argument(
        "--out", default="reproduce", help="output directory (default reproduce/)"
    )
    reproduce.add_argument(
        "--preset",
        default="paper",
        help="paper (Table I, default) or tuned (where an algorithm has one)",
    )
    reproduce.add_argument(
        "--budget",
        type=float,
        default=1.0,
        help="fraction of the paper's iterations to run (default 1)",
    )
    reproduce.add_argument(
        "--max-steps", type=int, help="T: episode cap (default the preset's, 200)"
    )
    reproduce.add_argument(
        "--workers", type=int, default=1, help="collector processes per run (default 1)"
    )
    reproduce.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="runs at once, each in its own process (default 1; the same results as one "
        "at a time); about one per free core",
    )
    reproduce.add_argument(
        "--checkpoint-every",
        type=int,
        default=10,
        help="iterations between checkpoints (default 10)",
    )
    reproduce.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    add_tune_parser(commands)  # torchrl-em tune: options and logic in torchrl_em/tuning/
    add_evaluate_parser(commands)  # torchrl-em evaluate: logic in experiments/evaluate.py
    common = train.add_argument_group("run settings (default: the preset's)")
    for name, info in setting_info(TrainConfig).items():
        if info.flag:
            flag = "--" + name.replace("_", "-")
            default = "the task's limit" if name == "max_steps" else format_value(info.default)
            common.add_argument(
                flag,
                dest=name,
                type=_parse_value(info, flag),
                help=f"{info.doc} (schema default {default})".replace("%", "%%"),
            )
    algo = train.add_argument_group("algorithm settings (default: the preset's)")
    for name, per_algo in algorithm_flags().items():
        flag = "--" + name.replace("_", "-")
        info = next(iter(per_algo.values()))
        algo.add_argument(flag, dest=name, type=_parse_value(info, flag), help=_flag_help(per_algo))
    return parser


def config_from_args(args: argparse.Namespace):
    """Turn parsed ``train`` arguments into a validated :class:`TrainConfig`."""
    from torchrl_em.config.presets import preset

    common = {key: getattr(args, key) for key in RUN_SETTINGS if getattr(args, key) is not None}
    section_fields = set(setting_info(ALGO_CONFIGS[args.algo]))
    section = {}
    for name in algorithm_flags():
        value = getattr(args, name)
        if value is None:
            continue
        if name not in section_fields:
            raise ValueError(f"--{name.replace('_', '-')} does not apply to --algo {args.algo}")
        section[name] = value
    return preset(
        args.algo,
        args.env,
        args.preset,
        preset_file=args.preset_file,
        seed=args.seed,
        **common,
        **{args.algo: section},
    )


def _reproduce_algos(args) -> list[str]:
    """``--algos``, or every algorithm with a ``--preset`` for ``--env`` (in Table I's order)."""
    from torchrl_em.experiments.reproduce import ALL_ALGOS

    if args.algos is not None:
        return [a.strip() for a in args.algos.split(",") if a.strip()]
    found = [a for a in ALL_ALGOS if (a, args.env, args.preset) in PRESETS]
    return found or list(ALL_ALGOS)  # none: let reproduce name the unknown preset


def settings_warnings(config) -> list[str]:
    """Settings that run but cannot learn as intended (said before the run starts)."""
    section = config.algo_config
    found = []
    delta = getattr(section, "delta", None)
    if delta is not None and delta > 1.0:
        found.append(
            f"--delta {delta:g} bounds nothing (a mean state KL of more than 1 nat; Table I "
            "uses 1e-3 to 1e-4): steps may be huge, or rejected for non-finite KL"
        )
    if delta is not None and delta > 1e3:
        found[-1] += f" ({delta:g} allows any step at all)"
    lr = getattr(section, "lr", None)
    if lr is not None and lr > 1.0:
        found.append(f"--lr {lr:g} is far above the usual range (1e-4 to 3e-2)")
    return found


def train_summary(config, result, out) -> str:
    """The lines printed at the end of ``torchrl-em train``: outcome and update statuses,
    flagged when no update was accepted (the run's warnings went to stderr as they came)."""
    solved = result.solved_at
    status = (
        f"solved at iteration {solved['iteration']} ({solved['env_steps']} env steps)"
        if solved
        else "not solved"
    )
    last = result.rows[-1]
    from torchrl_em.training.health import format_counts, no_update_accepted

    counts = format_counts(result.status_counts)
    flag = " (WARNING: no update was accepted)" if no_update_accepted(result.status_counts) else ""
    lines = [
        f"{config.algo} on {config.env}: {status}; {result.env_steps} env steps in "
        f"{result.seconds:.1f} s; last 100-episode mean {last['avg100']:.1f}; wrote {out}/"
        "{metrics.csv,curve.png,policy.pt,config.json,provenance.json}",
        f"updates: {counts}{flag}",
    ]
    return "\n".join(lines)


@contextlib.contextmanager
def console_warnings():
    """Show the run's :class:`UpdateMonitorWarning` as one ``warning: ...`` line on stderr
    (each at once, even under the progress bar); other warnings as usual."""
    from torchrl_em.training.health import UpdateMonitorWarning

    original = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, UpdateMonitorWarning):
            print(f"\nwarning: {message}", file=sys.stderr, flush=True)
        else:
            original(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = original


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "train":
        try:
            config = config_from_args(args)
        except (ValueError, TypeError) as error:
            parser.error(str(error))
        from torchrl_em.trainers.run import train
        from torchrl_em.training.checkpoint import CheckpointError
        from torchrl_em.training.interrupts import TrainingInterrupted

        if args.out is not None and not args.out.strip():
            parser.error("--out is empty: give a directory, or leave --out out for runs/...")
        out = args.out or f"runs/{config.algo}-{config.env}-seed{config.seed}"
        if args.stop_when_solved:
            from torchrl_em.envs.make import env_spec

            if env_spec(config.env).solve_threshold is None:
                parser.error(
                    f"--stop-when-solved: {config.env} has no solve threshold, so the run "
                    "would never stop early; leave the flag out"
                )
        for warning in settings_warnings(config):
            print(f"warning: {warning}", file=sys.stderr)
        from torchrl_em.data.validate import BoundlessDeltaWarning

        try:
            with console_warnings(), warnings.catch_warnings():
                warnings.simplefilter("ignore", BoundlessDeltaWarning)  # said just above
                result = train(
                    config,
                    out_dir=out,
                    progress=not args.no_progress,
                    stop_when_solved=args.stop_when_solved,
                    eval_every=args.eval_every,
                    eval_episodes=args.eval_episodes,
                    update_threads=args.update_threads,
                    workers=args.workers,
                    async_collection=args.async_collection,
                    checkpoint_every=args.checkpoint_every,
                    resume=args.resume,
                    overwrite=args.overwrite,
                    logger=row_logger(args.logger, out),  # --logger: TorchRL's logger
                )
        except (ValueError, CheckpointError) as error:
            parser.error(str(error))
        except TrainingInterrupted as stop:
            print(
                f"{stop}: wrote {' and '.join(stop.saved)}; continue with the same command "
                "and --resume",
                file=sys.stderr,
            )
            return stop.exit_code
        except KeyboardInterrupt:  # a second Ctrl-C / SIGTERM: stopped at once
            print(
                "interrupted again: stopped at once; --resume continues from the last "
                f"checkpoint in {out} (written every --checkpoint-every iterations)",
                file=sys.stderr,
            )
            return 130
        except OSError as error:
            print(f"torchrl-em train: error: cannot write {out}: {error}", file=sys.stderr)
            return 1
        print(train_summary(config, result, out))
    elif args.command == "reproduce":
        from torchrl_em.experiments.jobs import RunsFailed
        from torchrl_em.experiments.reproduce import reproduce
        from torchrl_em.training.checkpoint import CheckpointError
        from torchrl_em.training.interrupts import TrainingInterrupted

        try:
            seeds = [int(s) for s in args.seeds.split(",")]
        except ValueError:
            parser.error(f"--seeds takes comma-separated integers, got {args.seeds!r}")
        overrides = {} if args.max_steps is None else {"max_steps": args.max_steps}
        try:
            table = reproduce(
                args.env,
                _reproduce_algos(args),
                seeds,
                args.out,
                preset_name=args.preset,
                budget=args.budget,
                checkpoint_every=args.checkpoint_every,
                workers=args.workers,
                jobs=args.jobs,
                progress=not args.no_progress,
                overrides=overrides,
            )
        except (ValueError, TypeError, CheckpointError) as error:
            parser.error(str(error))
        except TrainingInterrupted as stop:
            print(f"{stop}: saved; rerun the same command to resume", file=sys.stderr)
            return stop.exit_code
        except KeyboardInterrupt:  # a second Ctrl-C: stopped at once
            print(
                "interrupted again: stopped at once; rerun the same command to resume from "
                "the last checkpoints",
                file=sys.stderr,
            )
            return 130
        except RunsFailed as error:
            print(f"torchrl-em reproduce: error: {error}", file=sys.stderr)
            return 1
        print(table.read_text())
        print(f"wrote {table} and {table.with_suffix('.png')}")
    elif args.command == "presets":
        from torchrl_em.config.presets import presets_table

        try:
            print(
                presets_table(
                    args.algo, args.env, settings=args.settings, preset_file=args.preset_file
                )
            )
        except ValueError as error:
            parser.error(str(error))
    elif args.command == "tune":
        from torchrl_em.tuning.command import run as run_tune

        return run_tune(args, parser, argv)
    elif args.command == "evaluate":
        from torchrl_em.experiments.evaluate import run_command as run_evaluate

        return run_evaluate(args, parser)
    return 0


if __name__ == "__main__":
    sys.exit(main())
