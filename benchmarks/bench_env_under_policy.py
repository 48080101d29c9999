"""The raw env's own rate under a trained policy, against random actions.

The loop-to-raw ratios of ``bench_throughput.py`` divide the whole loop's rate by the raw rate of the same vector env
stepping **random** actions. On LunarLander random actions crash within ~100 steps; a
policy that lands keeps its legs on the ground for hundreds of steps, and every step with
a contact runs Box2D's solver for its 180 velocity / 60 position iterations. This script
steps the same bare gymnasium ``SyncVectorEnv`` (the construction of
:func:`common.bare_vector_env`, no torch in the timed part) with the
actions of a trained run's policy (``policy.pt`` of a ``torchrl-em train --out`` folder,
sampled as in training) and with random ones, and times only ``venv.step``::

    python benchmarks/bench_env_under_policy.py --run RUN_DIR [--steps 64000]

It prints frames/s both ways, their ratio, and the share of steps with a leg contact
(LunarLander's observation entries 6 and 7).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_em.experiments.evaluate import load_run

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import bare_vector_env  # noqa: E402


def timed_steps(venv, act, steps: int) -> tuple[float, float]:
    """``(frames/s of venv.step alone, share of frames with a leg contact)``."""
    obs, _ = venv.reset(seed=0)
    n = max(1, steps // venv.num_envs)
    stepping, contact = 0.0, 0
    for _ in range(n):
        action = act(obs)
        start = time.perf_counter()
        obs, _, _, _, _ = venv.step(action)
        stepping += time.perf_counter() - start
        contact += int((obs[:, 6:8] > 0.5).any(axis=1).sum())  # legs' contact flags
    return n * venv.num_envs / stepping, contact / (n * venv.num_envs)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="a train run's --out folder")
    parser.add_argument("--steps", type=int, default=64_000)
    parser.add_argument("--num-envs", type=int, default=None, help="default: the run's")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config, policy = load_run(args.run)
    if config.env != "lunarlander":  # the leg-contact count reads LunarLander's observation
        parser.error(f"--run must be a LunarLander run (discrete actions), not {config.env!r}")
    if args.steps < 1 or (args.num_envs is not None and args.num_envs < 1):
        parser.error("--steps and --num-envs must be >= 1")
    num_envs = args.num_envs or config.num_envs
    venv = bare_vector_env(config.env, num_envs, config.max_steps)
    venv.action_space.seed(0)

    def random_action(obs):
        return venv.action_space.sample()

    in_key = policy.in_keys[0]

    @torch.no_grad()
    def policy_action(obs):
        td = TensorDict({in_key: torch.as_tensor(obs, dtype=torch.float32)}, [len(obs)])
        with set_exploration_type(ExplorationType.RANDOM):
            action = policy(td).get("action")
        if action.ndim > 1 and action.shape[-1] == venv.single_action_space.n:  # one-hot
            action = action.argmax(-1)
        return np.asarray(action, dtype=np.int64)

    print(f"{config.env}, {num_envs} copies, T = {config.max_steps}, run {args.run}")
    print("| actions | venv.step frames/s | frames with a leg contact |")
    print("|---|---|---|")
    rates = {}
    for name, act in (("random", random_action), ("trained policy (sampled)", policy_action)):
        rates[name], contact = timed_steps(venv, act, args.steps)
        print(f"| {name} | {rates[name]:,.0f} | {contact:.0%} |")
    print(f"policy / random: {rates['trained policy (sampled)'] / rates['random']:.2f}")
    venv.close()


if __name__ == "__main__":
    main()
