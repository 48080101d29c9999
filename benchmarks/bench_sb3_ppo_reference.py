"""The wall-time reference of LunarLander, measured on this machine: a mature PPO
(stable-baselines3 with rl-baselines3-zoo's LunarLander-v3 hyperparameters) until it
solves LunarLander-v3 (1000-step limit; a mean of 200 over the last 100 training
episodes, the criterion of ``torchrl-em train --stop-when-solved``).

Wall seconds only compare on one machine (an earlier machine measured 134-156 s and
771k-893k env steps), so this script reruns the reference where the others run.
stable-baselines3 is not a dependency of torchrl-em (it is the reference, not the
library); install it in a separate environment beside the CPU torch wheel::

    python -m venv sb3 && sb3/bin/pip install torch==2.13.0 && \
        sb3/bin/pip install stable-baselines3 "gymnasium[box2d]"
    sb3/bin/python benchmarks/bench_sb3_ppo_reference.py --seeds 0,1,2 --out DIR

Writes ``DIR/seed<S>.json`` per seed (env steps and wall seconds to solve, or the best
100-episode mean when unsolved) and prints a Markdown table. Seeds are replicates of
the reference, not tuning seeds: nothing here was tuned.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

#: rl-baselines3-zoo, hyperparams/ppo.yml, LunarLander-v3 (the settings our PPO "tuned"
#: preset copies).
ZOO_LUNARLANDER = dict(
    n_steps=1024,
    batch_size=64,
    gae_lambda=0.98,
    gamma=0.999,
    n_epochs=4,
    ent_coef=0.01,
)
N_ENVS = 16
BUDGET = 1_000_000
SOLVED_AT = 200.0


def run(seed: int, budget: int, threads: int | None) -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    if threads:
        torch.set_num_threads(threads)

    class StopWhenSolved(BaseCallback):
        """Stops at the first step where the last 100 training episodes average 200."""

        def __init__(self, start: float):
            super().__init__()
            self.start = start
            self.solved_at: tuple[int, float] | None = None
            self.best = float("-inf")

        def _on_step(self) -> bool:
            buffer = self.model.ep_info_buffer
            if len(buffer) < 100:
                return True
            mean = statistics.fmean(info["r"] for info in buffer)
            self.best = max(self.best, mean)
            if mean >= SOLVED_AT:
                self.solved_at = (self.num_timesteps, time.perf_counter() - self.start)
                return False
            return True

    start = time.perf_counter()
    env = make_vec_env("LunarLander-v3", n_envs=N_ENVS, seed=seed)
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **ZOO_LUNARLANDER)
    callback = StopWhenSolved(start)
    model.learn(total_timesteps=budget, callback=callback)
    wall = time.perf_counter() - start
    env.close()
    return {
        "seed": seed,
        "solved": callback.solved_at is not None,
        "env_steps_to_solve": callback.solved_at[0] if callback.solved_at else None,
        "wall_seconds_to_solve": callback.solved_at[1] if callback.solved_at else None,
        "best_100_episode_mean": callback.best,
        "env_steps": int(model.num_timesteps),
        "wall_seconds": wall,
        "torch_threads": torch.get_num_threads(),
        "hyperparameters": {**ZOO_LUNARLANDER, "n_envs": N_ENVS},
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--budget", type=int, default=BUDGET, help="env steps per seed")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default torch's own)"
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    import stable_baselines3
    import torch

    print(
        f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}, "
        f"{platform.processor() or platform.machine()}"
    )
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        result = run(seed, args.budget, args.threads)
        result["versions"] = {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
        }
        (args.out / f"seed{seed}.json").write_text(json.dumps(result, indent=2) + "\n")
        rows.append(result)
        print(json.dumps(result))
    print("\n| seed | solved | env steps to solve | wall s to solve | best 100-episode mean |")
    print("|---|---|---|---|---|")
    for r in rows:
        steps = f"{r['env_steps_to_solve']:,}" if r["solved"] else "-"
        wall = f"{r['wall_seconds_to_solve']:.0f}" if r["solved"] else "-"
        print(
            f"| {r['seed']} | {r['solved']} | {steps} | {wall} | {r['best_100_episode_mean']:.0f} |"
        )


if __name__ == "__main__":
    main()
