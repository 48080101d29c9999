"""The mature-PPO reference, measured on this machine: stable-baselines3 with
rl-baselines3-zoo's hyperparameters (``hyperparams/ppo.yml``). On LunarLander
(``--task lunarlander``, the default) until it solves LunarLander-v3 (1000-step limit; a
mean of 200 over the last 100 training episodes, the criterion of ``torchrl-em train
--stop-when-solved``); on Hopper-v5 and HalfCheetah-v5 (``--task hopper``,
``--task halfcheetah``: the zoo's tuned Hopper-v3 / HalfCheetah-v3 settings, with its
``VecNormalize`` of observations and rewards) and on BipedalWalker-v3 with its native
torques and 1,600-step limit (``--task bipedalwalker-continuous``, the zoo's
BipedalWalker-v3 settings; pass ``--budget 2000000``) for the whole budget, reporting the
best and the last 100-training-episode means (raw rewards), as the task's ``runs.csv``
does.

Wall seconds only compare on one machine (an earlier machine measured 134-156 s and
771k-893k env steps), so this script reruns the reference where the others run.
stable-baselines3 is not a dependency of torchrl-em (it is the reference, not the
library); install it in a separate environment beside the CPU torch wheel::

    python -m venv sb3 && sb3/bin/pip install torch==2.13.0 && \
        sb3/bin/pip install stable-baselines3 "gymnasium[box2d]"
    sb3/bin/python benchmarks/bench_sb3_ppo_reference.py --seeds 0,1,2 --out DIR
    python benchmarks/bench_sb3_ppo_reference.py --seeds 0,1,2 --out DIR \
        --append-csv benchmarks/results/lunarlander/runs.csv --commit C --machine-note N
    sb3/bin/pip install "gymnasium[mujoco]" && sb3/bin/python \
        benchmarks/bench_sb3_ppo_reference.py --task halfcheetah --seeds 0,1,2 --threads 1 --out DIR

On a 2-core machine with other jobs, pass ``--threads 1``: torch's default of one thread
per core slows SB3's small updates down many times over when the cores are busy. A
finished seed's JSON is read back on a rerun (the runs resume seed by seed); the MuJoCo
settings update 20 (HalfCheetah) or 5 (Hopper) epochs of 256x256 networks every 512 env
steps: HalfCheetah's first 1,024 env steps took 8.7 s on a 2-core machine busy with three
other jobs, i.e. about 2 hours per 1M env steps there.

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
#: rl-baselines3-zoo, hyperparams/ppo.yml, the tuned Hopper-v3 and HalfCheetah-v3 entries
#: (``normalize: true``, one env; policy_kwargs in :func:`run`), in these columns:
ZOO_MUJOCO_KEYS = (
    "batch_size",
    "n_steps",
    "gamma",
    "learning_rate",
    "ent_coef",
    "clip_range",
    "n_epochs",
    "gae_lambda",
    "max_grad_norm",
    "vf_coef",
)
ZOO_HOPPER = dict(
    zip(
        ZOO_MUJOCO_KEYS,
        (32, 512, 0.999, 9.80828e-05, 0.00229519, 0.2, 5, 0.99, 0.7, 0.835671),
        strict=True,
    )
)
ZOO_HALFCHEETAH = dict(
    zip(
        ZOO_MUJOCO_KEYS,
        (64, 512, 0.98, 2.0633e-05, 0.000401762, 0.1, 20, 0.92, 0.8, 0.58096),
        strict=True,
    )
)
#: rl-baselines3-zoo, hyperparams/ppo.yml, BipedalWalker-v3 (``normalize: true``, 32 envs,
#: the default 64x64 policy): LunarLander's batch size and gamma, otherwise
#: n_steps 2048, gae_lambda 0.95, 10 epochs, no entropy bonus, lr 3e-4, clip 0.18.
ZOO_BIPEDALWALKER = ZOO_LUNARLANDER | dict(
    n_steps=2048, gae_lambda=0.95, n_epochs=10, ent_coef=0.0, learning_rate=3e-4, clip_range=0.18
)
#: task -> (gymnasium id, zoo settings, n_envs, VecNormalize, MuJoCo policy_kwargs, solve
#: threshold or None: run the whole budget, gymnasium's episode limit)
TASKS = {
    "lunarlander": ("LunarLander-v3", ZOO_LUNARLANDER, 16, False, False, 200.0, 1000),
    "hopper": ("Hopper-v5", ZOO_HOPPER, 1, True, True, None, 1000),
    "halfcheetah": ("HalfCheetah-v5", ZOO_HALFCHEETAH, 1, True, True, None, 1000),
    "bipedalwalker-continuous": (
        "BipedalWalker-v3",
        ZOO_BIPEDALWALKER,
        32,
        True,
        False,
        None,
        1600,
    ),
}
BUDGET = 1_000_000


def run(seed: int, budget: int, threads: int | None, task: str = "lunarlander") -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    gym_id, settings, n_envs, normalize, mujoco, solved_at, _ = TASKS[task]
    if threads:
        torch.set_num_threads(threads)

    class Track(BaseCallback):
        """The 100-training-episode mean: its best, its curve at each rollout's end, and
        (with a threshold) a stop at the first step where it reaches it."""

        def __init__(self, start: float):
            super().__init__()
            self.start = start
            self.solved_at: tuple[int, float] | None = None
            self.best = float("-inf")
            self.curve: list[tuple[int, float]] = []

        def _mean(self) -> float | None:
            buffer = self.model.ep_info_buffer
            if len(buffer) < 100:
                return None
            return statistics.fmean(info["r"] for info in buffer)

        def _on_step(self) -> bool:
            if solved_at is None:
                return True
            mean = self._mean()
            if mean is None:
                return True
            self.best = max(self.best, mean)
            if mean >= solved_at:
                self.solved_at = (self.num_timesteps, time.perf_counter() - self.start)
                return False
            return True

        def _on_rollout_end(self) -> None:
            mean = self._mean()
            if mean is not None:
                self.best = max(self.best, mean)
                self.curve.append((int(self.num_timesteps), round(mean, 1)))

    start = time.perf_counter()
    env = make_vec_env(gym_id, n_envs=n_envs, seed=seed)
    if normalize:  # the zoo's normalize: true (its gamma the algorithm's)
        env = VecNormalize(env, gamma=settings["gamma"])
    kwargs = dict(settings)
    if mujoco:
        kwargs["policy_kwargs"] = dict(
            log_std_init=-2,
            ortho_init=False,
            activation_fn=torch.nn.ReLU,
            net_arch=dict(pi=[256, 256], vf=[256, 256]),
        )
    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)
    callback = Track(start)
    model.learn(total_timesteps=budget, callback=callback)
    wall = time.perf_counter() - start
    env.close()
    last = callback._mean()
    return {
        "task": task,
        "gym_id": gym_id,
        "seed": seed,
        "solved": callback.solved_at is not None,
        "env_steps_to_solve": callback.solved_at[0] if callback.solved_at else None,
        "wall_seconds_to_solve": callback.solved_at[1] if callback.solved_at else None,
        "best_100_episode_mean": None if last is None else max(callback.best, last),
        "last_100_episode_mean": last,
        "env_steps": int(model.num_timesteps),
        "wall_seconds": wall,
        "torch_threads": torch.get_num_threads(),
        "hyperparameters": {**settings, "n_envs": n_envs, "normalize": normalize},
        "curve": callback.curve,
    }


def append_rows(args) -> None:
    """The seeds of ``args.seeds`` finished in ``args.out`` as rows of a task's
    ``runs.csv`` (algorithm ``sb3-ppo``) and thinned curves in its ``curves.csv``; the
    ``cpu`` column is this machine's (append on the machine that ran them)."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    import report_runs  # torchrl-em's environment
    from common import cpu_name

    rows, points = [], []
    for seed in (int(s) for s in args.seeds.split(",")):
        path = args.out / f"seed{seed}.json"
        if not path.exists():
            raise SystemExit(f"{path} does not exist: seed {seed} has not finished in {args.out}")
        r = json.loads(path.read_text())
        rows.append(
            dict(
                task=args.task,
                algo="sb3-ppo",
                preset="",
                preset_file="",
                former_preset="",
                variant="rl-baselines3-zoo settings",
                flags=f"bench_sb3_ppo_reference.py --task {args.task} --seeds {seed} "
                f"--threads {r['torch_threads']}",
                collection="sync",
                seed=seed,
                seed_role="reporting",
                solved=str(r["solved"]).lower(),
                env_steps_to_solve=r["env_steps_to_solve"] or "",
                seconds_to_solve=round(r["wall_seconds_to_solve"], 1) if r["solved"] else "",
                best_avg100=round(r["best_100_episode_mean"], 2),
                last_avg100=round(r["last_100_episode_mean"], 2),
                env_steps_total=r["env_steps"],
                seconds_total=round(r["wall_seconds"], 1),
                budget_env_steps=args.budget,
                max_steps=TASKS[args.task][-1],
                stopped_by_hand="false",
                commit=args.commit,
                cpu=cpu_name(),
                torch_threads=r["torch_threads"],
                machine_shared="true" if args.machine_note else "false",
                machine_note=args.machine_note,
                batch=f"sb3-ppo-reference (stable-baselines3 "
                f"{r['versions']['stable_baselines3']}, torch {r['versions']['torch']})",
                source_dir=f"bench_sb3_ppo_reference.py seed{seed}.json (not kept)",
            )
        )
        points.append(report_runs.thin_points([tuple(p) for p in r["curve"]]))
    report_runs.write_rows(args.append_csv, rows)
    report_runs.write_curves(args.append_csv, rows, points)
    print(f"appended {len(rows)} rows to {args.append_csv}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="lunarlander", choices=sorted(TASKS))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--budget", type=int, default=BUDGET, help="env steps per seed")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default torch's own)"
    )
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--append-csv",
        type=Path,
        default=None,
        metavar="RUNS_CSV",
        help="train nothing: append the finished seeds of --out as rows of this runs.csv "
        "(and their curves to the curves.csv beside it); run it in torchrl-em's environment",
    )
    parser.add_argument("--commit", default="", help="with --append-csv: the runs' commit")
    parser.add_argument("--machine-note", default="", help="with --append-csv: the machine")
    args = parser.parse_args(argv)
    if args.append_csv is not None:
        append_rows(args)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    import stable_baselines3
    import torch

    print(
        f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}, "
        f"{platform.processor() or platform.machine()}"
    )
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        path = args.out / f"seed{seed}.json"
        if path.exists():  # resumable: a finished seed is read back
            rows.append(json.loads(path.read_text()))
            continue
        result = run(seed, args.budget, args.threads, args.task)
        result["versions"] = {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
        }
        path.write_text(json.dumps(result, indent=2) + "\n")
        rows.append(result)
        print(json.dumps({k: v for k, v in result.items() if k != "curve"}))
    print(
        "\n| seed | solved | env steps to solve | wall s to solve | best 100-episode mean "
        "| last 100-episode mean | wall s |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        steps = f"{r['env_steps_to_solve']:,}" if r["solved"] else "-"
        wall = f"{r['wall_seconds_to_solve']:.0f}" if r["solved"] else "-"
        last = r.get("last_100_episode_mean")
        best = r["best_100_episode_mean"]
        print(
            f"| {r['seed']} | {r['solved']} | {steps} | {wall} | "
            f"{'-' if best is None else f'{best:.0f}'} | {'-' if last is None else f'{last:.0f}'} "
            f"| {r['wall_seconds']:.0f} |"
        )


if __name__ == "__main__":
    main()
