"""The study runner of ``torchrl-em tune``: a resumable Optuna study over one algorithm.

Each trial draws preset overrides from the algorithm's space (:mod:`.space`), trains on
every tuning seed in turn with :func:`torchrl_em.training.train` (stopping a seed early
once solved), and returns the mean over seeds of the normalised curve area
(:mod:`.objective`). Every ``budget / reports_per_seed`` environment steps it reports the
running objective to Optuna's ``MedianPruner``, which stops trials that trail the median
of earlier ones at the same point. Crashes, invalid configurations and non-finite runs
end as FAILED trials with the error in the trial's ``error`` attribute; nothing is
dropped.

The study lives in an sqlite file (default ``OUT/study.db``): rerunning the same command
continues it up to ``trials`` finished trials. A trial stopped by Ctrl-C (SIGINT/SIGTERM),
or left RUNNING by a killed process, is marked FAILED ("interrupted") on the next start,
does not count toward ``trials``, and its parameters are enqueued again, so the point it
was evaluating (sampled or ``--enqueue``'d) still gets run. Run one process per study.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import subprocess
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

from torchrl_em.envs.make import env_spec
from torchrl_em.trainers.run import train
from torchrl_em.training.config import preset
from torchrl_em.training.loggers import quiet_torchrl_info
from torchrl_em.training.run_dir import check_writable_directory
from torchrl_em.tuning.objective import curve_area, score_range
from torchrl_em.tuning.seeds import DEFAULT_TUNING_SEEDS, check_tuning_seeds
from torchrl_em.tuning.space import SPACES, suggest

#: Study attributes that must match when a study is resumed.
IDENTITY = ("algo", "env", "budget", "seeds", "base_preset", "max_steps", "beyond_paper")
#: What a study stored before an identity key existed means (older studies resume).
IDENTITY_DEFAULTS = {"beyond_paper": False}
#: ``storage`` value of a throw-away study kept in memory (not resumable; for tests).
MEMORY = "memory"


class NonFiniteRunError(RuntimeError):
    """A training run produced a non-finite return or parameter."""


@dataclass
class TuneSettings:
    """One ``torchrl-em tune`` command.

    Attributes:
        algo, env: what to tune (:data:`~torchrl_em.tuning.space.SPACES`, envs with a
            score range).
        trials: finished trials (complete, pruned or failed) the study should hold;
            rerunning continues up to this number.
        budget: environment steps per seed and trial; iterations = ceil(budget / b).
        seeds: tuning seeds, all ``>= TUNING_SEED_MIN`` (1000) (disjoint from reporting seeds).
        out: output folder (``trials.csv``, ``best.json``, ``study.png``, ``study.db``).
        storage: Optuna storage URL; ``None`` means ``sqlite:///OUT/study.db``;
            ``"memory"`` keeps a throw-away study in memory.
        base_preset: the preset the space's overrides apply to (default ``paper`` on the
            paper's tasks, else ``schema``: the schema defaults on the task).
        max_steps: ``T``; ``None`` keeps the preset's (200).
        beyond_paper: search the named extensions beyond the paper too
            (:func:`~torchrl_em.tuning.space.suggest`).
        study_name: ``None`` means ``ALGO-ENV``.
        sampler_seed: seed of the TPE sampler (offset by the trials already run).
        reports_per_seed: intermediate values reported per seed (pruning points).
        prune: use the median pruner (``False``: every trial runs to its end).
        startup_trials: trials run to the end before the pruner may stop one.
        progress: show a progress bar over trials.
        enqueue: trial parameters (names and values as in ``trials.csv``'s ``params_``
            columns) to run first, e.g. the in-space point of an existing preset; the
            rest of such a trial is drawn. Each is checked against the space up front;
            one already in the study is not enqueued again.
    """

    algo: str
    env: str
    trials: int
    budget: int
    seeds: tuple[int, ...] = DEFAULT_TUNING_SEEDS
    out: Path = Path("tune")
    storage: str | None = None
    base_preset: str | None = None
    max_steps: int | None = None
    beyond_paper: bool = False
    study_name: str | None = None
    sampler_seed: int = 0
    reports_per_seed: int = 10
    prune: bool = True
    startup_trials: int = 5
    progress: bool = True
    enqueue: tuple[dict, ...] = ()
    command: str = field(default="", repr=False)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        if self.base_preset is None:
            from torchrl_em.config.presets import tuning_base

            self.base_preset = tuning_base(self.algo, self.env)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad setting."""
        if self.algo not in SPACES:
            raise ValueError(
                f"no search space for algo {self.algo!r}; choose one of {sorted(SPACES)}"
            )
        env_spec(self.env)
        score_range(self.env)
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.budget < 1:
            raise ValueError(f"budget must be >= 1 env step, got {self.budget}")
        self.seeds = check_tuning_seeds(self.seeds)
        if self.reports_per_seed < 1:
            raise ValueError(f"reports_per_seed must be >= 1, got {self.reports_per_seed}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        self.enqueue = tuple(self.enqueue)
        for params in self.enqueue:
            check_in_space(params, self)
        check_writable_directory(self.out)
        check_storage(self.storage)

    @property
    def name(self) -> str:
        return self.study_name or f"{self.algo}-{self.env}"

    @property
    def storage_url(self) -> str:
        return self.storage or f"sqlite:///{self.out / 'study.db'}"

    def identity(self) -> dict:
        values = asdict(self)
        values["seeds"] = list(self.seeds)
        return {key: values[key] for key in IDENTITY}


def git_commit() -> str:
    """The commit the study runs at (``+dirty`` when the package has uncommitted edits)."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "torchrl_em"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def check_in_space(params: dict, settings: TuneSettings) -> None:
    """Raise ``ValueError`` unless the space draws exactly ``params`` where it is given
    them (a dry run of the space on a throw-away study)."""
    try:
        import optuna
    except ImportError:
        raise ValueError("--enqueue needs Optuna: pip install 'torchrl-em[tune]'") from None

    if not isinstance(params, dict) or not params:
        raise ValueError(f"an enqueued trial is a non-empty JSON object, got {params!r}")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    probe = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    probe.enqueue_trial(params)
    trial = probe.ask()
    try:
        with warnings.catch_warnings():  # Optuna's out-of-range warning: refused below
            warnings.simplefilter("ignore", UserWarning)
            trial_overrides(trial, settings)
    except ValueError as error:
        raise ValueError(f"enqueued trial {params}: {error}") from None
    for key, value in params.items():
        if key not in trial.params:
            raise ValueError(
                f"enqueued trial: {key!r} is not a parameter of the {settings.algo} space "
                f"here (drawn: {sorted(trial.params)})"
            )
        distribution = trial.distributions[key]
        if trial.params[key] != value or not distribution._contains(
            distribution.to_internal_repr(value)
        ):
            raise ValueError(
                f"enqueued trial: {key}={value!r} is outside the {settings.algo} space "
                f"(the space made it {trial.params[key]!r})"
            )


def trial_overrides(trial, settings: TuneSettings) -> dict:
    """The preset overrides of one trial: its space's draw, the budget's iterations, T."""
    overrides = suggest(trial, settings.algo, settings.env, beyond_paper=settings.beyond_paper)
    overrides["iterations"] = max(1, math.ceil(settings.budget / overrides["batch_steps"]))
    if settings.max_steps is not None:
        overrides["max_steps"] = settings.max_steps
    return overrides


class _Reporter:
    """The training-loop callback of one seed: reports the running objective at fixed env
    steps and raises ``TrialPruned`` when the pruner says so."""

    def __init__(self, trial, settings: TuneSettings, seed_index: int, done_scores, low, high):
        self.trial, self.settings, self.seed_index = trial, settings, seed_index
        self.done, self.low, self.high = sum(done_scores), low, high
        step = settings.budget / settings.reports_per_seed
        self.points = [step * (k + 1) for k in range(settings.reports_per_seed)]
        self.next, self.rows = 0, []

    def __call__(self, row: dict) -> None:
        if row["episodes"] and not math.isfinite(row["mean_return"]):
            raise NonFiniteRunError(
                f"non-finite mean return {row['mean_return']} at iteration {row['iteration']}"
            )
        self.rows.append(row)
        self._report(upto=row["env_steps"])

    def finish(self) -> None:
        """Report the points after an early stop (the curve held at its last value)."""
        self._report(upto=math.inf)

    def _report(self, upto: float) -> None:
        import optuna

        while self.next < len(self.points) and self.points[self.next] <= upto:
            point = self.points[self.next]
            partial = curve_area(self.rows, point, self.low, self.high, budget=self.settings.budget)
            value = (self.done + partial) / len(self.settings.seeds)
            self.trial.report(value, self.seed_index * len(self.points) + self.next)
            self.next += 1
            if self.trial.should_prune():
                raise optuna.TrialPruned(
                    f"pruned at seed {self.settings.seeds[self.seed_index]}, "
                    f"{point:.0f} env steps, running objective {value:.4f}"
                )


def run_trial(trial, settings: TuneSettings) -> float:
    """Train on every tuning seed; the mean normalised curve area (:mod:`.objective`)."""
    import torch

    low, high = score_range(settings.env)
    overrides = trial_overrides(trial, settings)
    trial.set_user_attr("overrides", json.loads(json.dumps(overrides)))
    trial.set_user_attr("git_commit", git_commit())
    scores: list[float] = []
    for index, seed in enumerate(settings.seeds):
        config = preset(
            settings.algo, settings.env, settings.base_preset, seed=seed, **copy.deepcopy(overrides)
        )
        reporter = _Reporter(trial, settings, index, scores, low, high)
        result = train(config, progress=False, stop_when_solved=True, callback=reporter)
        if result.actor is not None and not all(
            torch.isfinite(p).all() for p in result.actor.parameters()
        ):
            raise NonFiniteRunError(f"non-finite policy parameters after seed {seed}")
        score = curve_area(result.rows, settings.budget, low, high)
        if not math.isfinite(score):
            raise NonFiniteRunError(f"non-finite score {score} on seed {seed}")
        reporter.finish()
        scores.append(score)
        solved = result.solved_at["env_steps"] if result.solved_at else None
        trial.set_user_attr(f"score_seed{seed}", score)
        trial.set_user_attr(f"solve_steps_seed{seed}", solved)
        trial.set_user_attr(f"seconds_seed{seed}", round(result.seconds, 2))
    return sum(scores) / len(scores)


class _QuietAfterInterrupt(logging.Filter):
    """Drops Optuna's "trial failed" records (with the traceback) once a trial has been
    interrupted: ``torchrl-em tune`` reports an interruption in one line of its own."""

    interrupted = False

    def filter(self, record: logging.LogRecord) -> bool:
        return not self.interrupted


def _objective(settings: TuneSettings, quiet: _QuietAfterInterrupt):
    import optuna

    def objective(trial) -> float:
        try:
            return run_trial(trial, settings)
        except optuna.TrialPruned:
            raise
        except KeyboardInterrupt:  # Optuna fails the trial and stops the study
            trial.set_user_attr("error", "interrupted: KeyboardInterrupt")
            quiet.interrupted = True
            raise
        except Exception as error:  # recorded as a FAILED trial (study.optimize catches it)
            trial.set_user_attr("error", f"{type(error).__name__}: {error}"[:2000])
            raise

    return objective


#: URL schemes of the databases Optuna's RDB storage (SQLAlchemy) opens.
STORAGE_SCHEMES = ("sqlite", "postgresql", "mysql", "oracle", "mssql")


def check_storage(storage: str | None) -> None:
    """``ValueError`` unless ``storage`` is ``None`` (``OUT/study.db``), ``"memory"`` or
    an Optuna storage URL of a known database (:data:`STORAGE_SCHEMES`, with an optional
    ``+driver``); an SQLite file must not be a directory and its folder must exist.
    Opens nothing."""
    if storage is None or storage == MEMORY:
        return
    scheme, sep, rest = storage.partition("://")
    if not sep or scheme.split("+")[0] not in STORAGE_SCHEMES:
        raise ValueError(
            f"--storage {storage!r} is not an Optuna storage URL: give e.g. "
            f"sqlite:///path/study.db ({', '.join(STORAGE_SCHEMES)}), or memory"
        )
    if scheme.split("+")[0] != "sqlite":
        return
    if not rest.startswith("/") or rest == "/":
        raise ValueError(
            f"--storage {storage!r}: an SQLite URL names a file, sqlite:///relative/path.db "
            "or sqlite:////absolute/path.db"
        )
    path = Path(rest[1:].split("?")[0])
    if path.is_dir():
        raise ValueError(f"--storage {storage!r}: {path} is a directory, not a database file")
    if not path.parent.is_dir():
        raise ValueError(f"--storage {storage!r}: the folder {path.parent} does not exist")


def interrupted(trial) -> bool:
    """Whether a FAILED trial was stopped from outside (Ctrl-C, a killed process) rather
    than by its own error."""
    return str(trial.user_attrs.get("error", "")).startswith("interrupted")


def open_study(settings: TuneSettings):
    """Create or resume the study; fail trials a killed process left RUNNING and enqueue
    every interrupted trial's parameters once more."""
    import optuna
    from optuna.trial import TrialState

    created = not settings.out.exists()
    settings.out.mkdir(parents=True, exist_ok=True)
    try:
        storage = (
            optuna.storages.InMemoryStorage()
            if settings.storage == MEMORY
            else optuna.storages.get_storage(settings.storage_url)
        )
    except Exception as error:  # SQLAlchemy's errors for a URL it cannot open
        if created and not any(settings.out.iterdir()):
            settings.out.rmdir()  # nothing left behind
        first = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise ValueError(
            f"cannot open --storage {settings.storage_url} ({type(error).__name__}: {first})"
        ) from None
    pruner = (
        # no pruning in the first third of the first seed: a large batch has had no
        # update yet there, and its area is still 0
        optuna.pruners.MedianPruner(
            n_startup_trials=settings.startup_trials,
            n_warmup_steps=max(1, settings.reports_per_seed // 3),
        )
        if settings.prune
        else optuna.pruners.NopPruner()
    )
    existing = [
        s.study_name
        for s in optuna.study.get_all_study_summaries(storage, include_best_trial=False)
    ]
    resumed = settings.name in existing
    sampler_offset = 0
    if resumed:
        probe = optuna.load_study(study_name=settings.name, storage=storage)
        stored = {k: probe.user_attrs.get(k, IDENTITY_DEFAULTS.get(k)) for k in IDENTITY}
        if stored != settings.identity():
            raise ValueError(
                f"study {settings.name!r} in {settings.storage_url} was started with "
                f"{stored}, not {settings.identity()}; use another --out/--storage or "
                "--study-name"
            )
        sampler_offset = len(probe.trials)
    sampler = optuna.samplers.TPESampler(
        seed=settings.sampler_seed + sampler_offset,
        n_startup_trials=min(10, max(2, settings.trials // 3)),
    )
    study = optuna.create_study(
        study_name=settings.name,
        storage=storage,
        direction="maximize",
        sampler=sampler,
        pruner=pruner,
        load_if_exists=True,
    )
    if not resumed:
        for key, value in settings.identity().items():
            study.set_user_attr(key, value)
        study.set_user_attr("objective", "mean over seeds of the normalised 100-episode-mean area")
        study.set_user_attr("command", settings.command)
    for params in settings.enqueue:
        study.enqueue_trial(params, skip_if_exists=True)
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        storage.set_trial_user_attr(
            trial._trial_id, "error", "interrupted: the process running it ended"
        )
        storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
    retried = {t.user_attrs.get("retry_of") for t in study.get_trials(deepcopy=False)}
    for trial in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        if interrupted(trial) and trial.params and trial.number not in retried:
            study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
    return study


def tune(settings: TuneSettings):
    """Run (or continue) the study to ``settings.trials`` finished trials and write its
    outputs (:func:`torchrl_em.tuning.outputs.write_outputs`). Returns the study."""
    import optuna
    from tqdm.auto import tqdm

    from torchrl_em.tuning.outputs import write_outputs

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    quiet_torchrl_info()  # TorchRL's INFO lines would break the bar
    study = open_study(settings)
    finished = sum(
        t.state.is_finished() and not interrupted(t) for t in study.get_trials(deepcopy=False)
    )
    remaining = max(0, settings.trials - finished)
    bar = tqdm(
        total=settings.trials,
        initial=min(finished, settings.trials),
        desc=f"tune {settings.name}",
        unit="trial",
        disable=not settings.progress,
    )

    def advance(study, trial) -> None:
        bar.update(1)
        try:
            bar.set_postfix(best=f"{study.best_value:.4f}", last=trial.state.name.lower())
        except ValueError:  # no completed trial yet
            bar.set_postfix(last=trial.state.name.lower())
        write_outputs(study, settings, plot=False)  # a killed study keeps its table

    quiet = _QuietAfterInterrupt()
    optuna_trials_log = logging.getLogger("optuna.study._optimize")  # logs failed trials
    optuna_trials_log.addFilter(quiet)
    try:
        if remaining:
            study.optimize(
                _objective(settings, quiet),
                n_trials=remaining,
                catch=(Exception,),
                callbacks=[advance],
                gc_after_trial=True,
            )
    finally:
        optuna_trials_log.removeFilter(quiet)
        bar.close()
        write_outputs(study, settings)
    return study
