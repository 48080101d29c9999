"""``torchrl-em evaluate``: the returns of a trained policy, greedy and sampling, and a video.

A run directory written by :func:`torchrl_em.training.train` holds ``config.json`` and
``policy.pt``. :func:`evaluate_run` rebuilds the policy from them, runs ``episodes``
episodes with the greedy policy (the mode of the softmax, ``ExplorationType.DETERMINISTIC``)
and as many with the sampling policy (``ExplorationType.RANDOM``, the one the run trained
with), each on fresh environment seeds (10,000 and up, apart from training's), and reports
the undiscounted return (eq. 1 with ``gamma = 1``): mean, std, min, max. With ``video`` it
records one greedy episode from ``rgb_array`` frames (TorchRL's ``GymWrapper(from_pixels=True)``;
CartPole, LunarLander and BipedalWalker render headless) and writes it with imageio
(``.gif`` always; ``.mp4`` needs ``imageio-ffmpeg``).

A run trained with ``normalize_observations`` (beyond the paper) also needs
``normalization.pt``, the running observation statistics its policy learned with
(:func:`torchrl_em.envs.normalization_state`): every episode, and the video, sees
observations standardised by them, frozen. Without that file the run is refused.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_em.envs.make import (
    NORMALIZATION_FILE,
    NORMALIZATION_KEYS,
    check_requirements,
    env_spec,
    load_normalization_state,
    make_env,
    observation_normalizer,
    wrap_gym_env,
)
from torchrl_em.envs.rollout import EVAL_SEED, ReturnStats, first_episode_returns, run_episodes
from torchrl_em.training.algorithms import build_algorithm
from torchrl_em.training.config import ALGO_CONFIGS, TrainConfig
from torchrl_em.training.loggers import quiet_torchrl_info

__all__ = [
    "EVAL_SEED",
    "EvaluationResult",
    "ReturnStats",
    "first_episode_returns",
    "run_episodes",
    "check_video_path",
    "evaluate_run",
    "load_run",
    "read_config",
    "read_normalization",
    "read_policy_weights",
    "write_video",
]

VIDEO_SUFFIXES = (".gif", ".mp4")


@dataclass
class EvaluationResult:
    greedy: ReturnStats
    sampling: ReturnStats
    video: Path | None = None

    def report(self) -> str:
        lines = [self.greedy.line("greedy"), self.sampling.line("sampling")]
        if self.video is not None:
            lines.append(f"video     {self.video} ({self.video.stat().st_size} bytes)")
        return "\n".join(lines)


def config_from_dict(data: dict) -> TrainConfig:
    """The :class:`TrainConfig` that ``config.json`` (``TrainConfig.to_dict()``) holds."""
    data = dict(data)
    sections = {}
    for name, cls in ALGO_CONFIGS.items():
        known = {f.name for f in dataclasses.fields(cls)}
        section = data.pop(name, {}) or {}
        unknown = set(section) - known
        if unknown:
            raise ValueError(f"config.json: unknown {name} settings {sorted(unknown)}")
        sections[name] = cls(**section)
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"config.json: unknown settings {sorted(unknown)}")
    return TrainConfig(**data, **sections)


def load_run(run_dir: str | Path) -> tuple[TrainConfig, torch.nn.Module]:
    """``(config, policy)`` of a run directory (``config.json`` and ``policy.pt``)."""
    run = Path(run_dir)
    for name in ("config.json", "policy.pt"):
        if not (run / name).is_file():
            raise ValueError(
                f"{run} has no {name}: pass the --out directory of a finished torchrl-em train run"
            )
    config = read_config(run / "config.json")
    probe = make_env(config.env, num_envs=1, max_steps=config.max_steps)
    try:
        policy = build_algorithm(config, probe).policy
    finally:
        probe.close()
    weights = read_policy_weights(run / "policy.pt")
    try:
        policy.load_state_dict(weights)
    except RuntimeError as error:
        first = str(error).strip().splitlines()
        detail = " ".join(line.strip() for line in first[1:3]) or first[0]
        raise ValueError(
            f"{run / 'policy.pt'} does not fit the policy of {run / 'config.json'} "
            f"({config.algo} on {config.env}, hidden {list(config.hidden)}): written by "
            f"another run or env? ({detail})"
        ) from None
    return config, policy


def read_config(path: str | Path) -> TrainConfig:
    """The checked :class:`TrainConfig` of a run's ``config.json``; ``ValueError`` naming
    the file when it is not valid JSON or not a torchrl-em configuration."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path} is not valid JSON ({error}): a damaged or edited file?") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a {type(data).__name__}, not a torchrl-em configuration")
    try:
        config = config_from_dict(data)
        config.validate()
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path} is not a usable configuration: {error}") from None
    return config


def read_normalization(run_dir: str | Path, config: TrainConfig) -> dict | None:
    """The observation statistics (``normalization.pt``) of a run that trained with
    ``normalize_observations``, ``None`` for a run that did not; ``ValueError`` naming the
    file when it is missing, damaged or not such statistics."""
    if not config.normalize_observations:
        return None
    path = Path(run_dir) / NORMALIZATION_FILE
    if not path.is_file():
        raise ValueError(
            f"{Path(run_dir)} was trained with normalize_observations but has no "
            f"{NORMALIZATION_FILE} (the running observation statistics): its policy cannot "
            "be evaluated on unnormalised observations"
        )
    try:
        state = torch.load(path, weights_only=True)
    except Exception as error:  # UnpicklingError, RuntimeError, EOFError, ... by damage
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ValueError(
            f"cannot load {path}: not the observation statistics of a torchrl-em run ({first})"
        ) from None
    if (
        not isinstance(state, dict)
        or set(state) != set(NORMALIZATION_KEYS)
        or not all(isinstance(v, torch.Tensor) for v in state.values())
    ):
        raise ValueError(
            f"{path} does not hold observation statistics (tensors {list(NORMALIZATION_KEYS)})"
        )
    return state


def read_policy_weights(path: str | Path) -> dict:
    """The ``state_dict`` in a run's ``policy.pt``, read with ``weights_only=True``;
    ``ValueError`` naming the file when it is damaged, not plain weights (a pickle that
    would run code is refused by torch), or not made of tensors."""
    path = Path(path)
    try:
        state = torch.load(path, weights_only=True)
    except Exception as error:  # UnpicklingError, RuntimeError, EOFError, ... by damage
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ValueError(
            f"cannot load {path}: not the plain weights of a torchrl-em policy "
            f"(truncated, or a pickle torch refuses to run: {first})"
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path} does not hold a policy's state_dict (named tensors)")
    for name, value in state.items():
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"{path}: weight {name!r} holds NaN or infinite values")
    return state


def record_frames(
    config: TrainConfig, policy, *, seed: int = EVAL_SEED, normalization: dict | None = None
) -> torch.Tensor:
    """RGB frames ``[steps, H, W, 3]`` (uint8) of one greedy episode (observations
    standardised by ``normalization``, frozen, for a ``normalize_observations`` run)."""
    check_requirements(config.env)
    if config.normalize_observations and normalization is None:
        raise ValueError("a normalize_observations run needs its normalisation statistics")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless pygame, no display warning
    base = gym.make(
        env_spec(config.env).gym_id, render_mode="rgb_array", max_episode_steps=config.max_steps
    )
    env = wrap_gym_env(base, config.env, from_pixels=True, pixels_only=False)
    if config.normalize_observations:
        env = env.append_transform(observation_normalizer())
        load_normalization_state(env, normalization, frozen=True)
    env.set_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(config.max_steps, policy)
    env.close()
    return rollout.get("pixels")


def check_video_path(path: str | Path) -> Path:
    """``ValueError`` unless a video can be written to ``path``: a ``.gif`` or ``.mp4``
    name, the packages it needs, and a writable place (an existing directory named
    ``path``, a file there that cannot be replaced, or no writable directory to create it
    in are refused). Writes nothing."""
    path = Path(path)
    if path.suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"--video must end in one of {VIDEO_SUFFIXES}, got {path.name!r}")
    if importlib.util.find_spec("imageio") is None:
        raise ValueError('writing a video needs imageio: pip install "torchrl-em[video]"')
    if path.suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise ValueError(
            "an .mp4 video needs imageio-ffmpeg (pip install imageio-ffmpeg); .gif works without"
        )
    if path.is_dir():
        raise ValueError(f"--video {path} is a directory: give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"--video {path}: no permission to overwrite that file")
    probe = path.parent
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"--video {path} lies under {probe}, which is a file, not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"--video {path}: no permission to write in {probe}")
    return path


def write_video(frames: torch.Tensor, path: str | Path, *, fps: int = 25, stride: int = 2) -> Path:
    """Write ``frames`` (every ``stride``-th, at half size) to a ``.gif`` or ``.mp4`` file."""
    path = check_video_path(path)
    import imageio.v3 as iio

    clip = frames[::stride, ::2, ::2].numpy()
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        iio.imwrite(path, clip, duration=1000 / fps, loop=0)
    else:
        iio.imwrite(path, clip, fps=fps)
    return path


def evaluate_run(
    run_dir: str | Path,
    *,
    episodes: int = 100,
    video: str | Path | None = None,
    progress: bool = True,
) -> EvaluationResult:
    """Greedy and sampling returns over ``episodes`` episodes each; a video if asked.

    Examples:
        >>> from torchrl_em.experiments.evaluate import ReturnStats
        >>> print(ReturnStats([200.0, 180.0]).line("greedy"))
        greedy    2 episodes  mean   190.00  std   10.00  min   180.00  max   200.00
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if video is not None:
        check_video_path(video)  # before any episode runs
    quiet_torchrl_info()
    torch.set_num_threads(1)
    config, policy = load_run(run_dir)
    stats = read_normalization(run_dir, config)  # None unless normalize_observations
    if stats is not None:
        probe = make_env(config.env, num_envs=1, max_steps=1, normalize_observations=True)
        try:
            load_normalization_state(probe, stats)  # shapes checked before any episode
        except ValueError as error:
            raise ValueError(f"{Path(run_dir) / NORMALIZATION_FILE}: {error}") from None
        finally:
            probe.close()
    common = dict(progress=progress, normalization=stats)
    greedy = run_episodes(
        config, policy, episodes, ExplorationType.DETERMINISTIC, desc="greedy", **common
    )
    sampling = run_episodes(
        config, policy, episodes, ExplorationType.RANDOM, desc="sampling", **common
    )
    written = None
    if video is not None:
        written = write_video(record_frames(config, policy, normalization=stats), video)
    return EvaluationResult(greedy, sampling, written)


def add_parser(commands) -> None:
    """The ``torchrl-em evaluate`` subcommand (its logic: :func:`evaluate_run`)."""
    evaluate = commands.add_parser(
        "evaluate",
        help="returns of a trained policy (greedy and sampling), and a video",
        description=(
            "Load --run's policy.pt and config.json, run the greedy and the sampling policy "
            "for --episodes episodes each, print mean/std/min/max of the return, and with "
            "--video write one greedy episode (.gif, or .mp4 with imageio-ffmpeg)."
        ),
    )
    evaluate.add_argument("--run", required=True, help="the --out directory of a train run")
    evaluate.add_argument(
        "--episodes", type=int, default=100, help="episodes per policy (default 100)"
    )
    evaluate.add_argument("--video", default=None, help="write one greedy episode: out.gif|out.mp4")
    evaluate.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def run_command(args, parser) -> int:
    """Run ``torchrl-em evaluate`` from parsed arguments; print the statistics."""
    try:
        result = evaluate_run(
            args.run, episodes=args.episodes, video=args.video, progress=not args.no_progress
        )
    except ValueError as error:
        parser.error(str(error))
    except OSError as error:  # e.g. the disk filled up while the video was written
        print(f"torchrl-em evaluate: error: {error}", file=sys.stderr)
        return 1
    print(result.report())
    return 0
