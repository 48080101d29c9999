"""Raw stepping rate: gymnasium's ``SyncVectorEnv`` (what ``make_env`` wraps) against
envpool's C++ thread pool, random actions, same copies, side by side in one process.

envpool is not a dependency of torchrl-em (it pins its own Box2D port and pulls optree);
run this in a separate venv: ``pip install envpool "gymnasium[box2d]"``. envpool has
LunarLander-v2 (gymnasium's v3 fixed a few physics bugs), CartPole-v1, Pendulum-v1 and
BipedalWalker-v3, so its rates are of near, not identical, envs.

    python benchmarks/bench_envpool_raw.py --envs LunarLander --copies 16,64 --threads 1,2
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

GYM_IDS = {
    "CartPole": ("CartPole-v1", "CartPole-v1"),
    "LunarLander": ("LunarLander-v3", "LunarLander-v2"),
    "Pendulum": ("Pendulum-v1", "Pendulum-v1"),
    "BipedalWalker": ("BipedalWalker-v3", "BipedalWalker-v3"),
}


def rate(step, sample, reset, copies: int, seconds: float) -> float:
    reset()
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step(sample())
        steps += copies
    return steps / (time.perf_counter() - t0)


def gym_rate(gym_id: str, copies: int, seconds: float) -> float:
    env = gym.vector.SyncVectorEnv([lambda: gym.make(gym_id) for _ in range(copies)])
    space = env.action_space
    out = rate(env.step, space.sample, lambda: env.reset(seed=0), copies, seconds)
    env.close()
    return out


def envpool_rate(task: str, copies: int, threads: int, seconds: float) -> float:
    import envpool

    env = envpool.make_gymnasium(task, num_envs=copies, num_threads=threads, seed=0)
    space = env.action_space
    rng = np.random.default_rng(0)
    if hasattr(space, "n"):

        def sample():
            return rng.integers(space.n, size=copies)
    else:

        def sample():
            return rng.uniform(space.low, space.high, size=(copies, *space.shape)).astype(
                np.float32
            )

    out = rate(env.step, sample, env.reset, copies, seconds)
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", default="CartPole,LunarLander")
    parser.add_argument("--copies", default="16,64")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    print("| env | copies | gymnasium SyncVectorEnv steps/s | envpool threads | envpool steps/s | ratio |")
    print("|---|---|---|---|---|---|")
    for name in args.envs.split(","):
        gym_id, pool_id = GYM_IDS[name]
        for copies in (int(c) for c in args.copies.split(",")):
            base = gym_rate(gym_id, copies, args.seconds)
            for threads in (int(t) for t in args.threads.split(",")):
                pool = envpool_rate(pool_id, copies, threads, args.seconds)
                print(
                    f"| {name} ({gym_id} / {pool_id}) | {copies} | {base:,.0f} | {threads} "
                    f"| {pool:,.0f} | {pool / base:.1f}x |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
