"""One-off: turn the per-run folders under benchmarks/results/ into runs.csv / curves.csv.

Reads every ``metrics.csv`` (with its ``config.json`` and ``provenance.json``) and the
hand-made JSON summaries, and writes ``<task>/runs.csv`` and ``<task>/curves.csv``. The
preset, variant, collection mode and machine notes of each folder come from the table
``FOLDERS`` below, transcribed from the READMEs that described those runs. Run once from
the repository root, before the raw folders were removed; git history keeps both.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from report_runs import CURVE_FIELDS, RUN_FIELDS, curve_points, run_row, task_name  # noqa: E402

ROOT = Path("benchmarks/results")

SHARED_OWN = "two or three runs at a time on the 2 cores"
ALONE = "one run at a time, no other job"

# (regex on the folder path under benchmarks/results, fields). First match wins.
# preset: the --preset the command named ("paper" where it named none); variant: the
# folder label beyond algo, preset, T and seed (empty for the plain preset); flags: the
# command-line changes where the README gives them.
FOLDERS: list[tuple[str, dict]] = [
    # --- CartPole (T = 200)
    (
        r"^cartpole/runs/",
        dict(
            preset="paper",
            machine_shared="true",
            machine_note="one run at a time while another run used the second core",
        ),
    ),
    (
        r"^cartpole-tuned/runs/",
        dict(
            preset="tuned",
            machine_shared="true",
            machine_note="one run at a time while another run used the second core",
        ),
    ),
    (
        r"^cartpole-oos-seeds300-329/runs/cbem-o4-mc-",
        dict(preset="optuna-4seeds", variant="mc", flags="--kernel identity --stop-when-solved"),
    ),
    (
        r"^cartpole-oos-seeds300-329/runs/cbem-o4-",
        dict(preset="optuna-4seeds", flags="--stop-when-solved"),
    ),
    (
        r"^cartpole-(oos-seeds300-329|cbem-mu10)/runs/lem-tuned-",
        dict(preset="tuned", flags="--stop-when-solved"),
    ),
    (
        r"^cartpole-(oos-seeds300-329|cbem-mu10)/runs/ppo-tuned-",
        dict(preset="tuned", flags="--stop-when-solved"),
    ),
    (
        r"^cartpole-cbem-mu10/runs/cbem-mu10-",
        dict(preset="optuna-4seeds-mu10", flags="--stop-when-solved"),
    ),
    (
        r"^cartpole-cbem-mu10/runs/cbem-o4-",
        dict(preset="optuna-4seeds", flags="--stop-when-solved"),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/base-",
        dict(preset="optuna-4seeds", flags="--stop-when-solved"),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/mu10-",
        dict(
            preset="optuna-4seeds", variant="mu10", flags="--mu 10 --capacity 10 --stop-when-solved"
        ),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/rank-",
        dict(
            preset="optuna-4seeds",
            variant="rank",
            flags="--return-transform rank --stop-when-solved",
        ),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/mu10rank-",
        dict(
            preset="optuna-4seeds",
            variant="mu10rank",
            flags="--mu 10 --capacity 10 --return-transform rank --stop-when-solved",
        ),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/d7e-3-",
        dict(preset="optuna-4seeds", variant="d7e-3", flags="--delta 0.007 --stop-when-solved"),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/mu20-",
        dict(
            preset="optuna-4seeds", variant="mu20", flags="--mu 20 --capacity 20 --stop-when-solved"
        ),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/mu10d7-",
        dict(
            preset="optuna-4seeds",
            variant="mu10d7",
            flags="--mu 10 --capacity 10 --delta 0.007 --stop-when-solved",
        ),
    ),
    (
        r"^cartpole-cbem-mu10/tuning/runs/fitted-",
        dict(
            preset="optuna-4seeds",
            variant="fitted",
            flags="--hyperparameters fitted --stop-when-solved",
        ),
    ),
    (r"^tuning/cartpole-oos/runs/", dict(preset="optuna", flags="--stop-when-solved")),
    (r"^tuning/cartpole-oos-ppo/runs/ppo-seed[01]$", dict(preset="tuned", variant="reproduce")),
    (r"^tuning/cartpole-oos-ppo/runs/", dict(preset="tuned", flags="--stop-when-solved")),
    (r"^tuning/cartpole-oos-beyond/runs/lem-optuna-gae-steps-", dict(preset="optuna-gae-steps")),
    (r"^tuning/cartpole-oos-beyond/runs/lem-optuna-gae-", dict(preset="optuna-gae")),
    (r"^tuning/cartpole-oos-beyond/runs/ppo-tuned-", dict(preset="tuned")),
    (
        r"^tuning/cartpole-cbem-beyond/mu5-check/runs/cbem-o4-gae25-",
        dict(
            preset="optuna-4seeds",
            variant="gae25",
            flags="--credit gae --return-transform rank --segment-length 25 --gae-lambda 0.95 "
            "--value-lr 0.0077 --value-epochs 10 --stop-when-solved",
            machine_shared="true",
            machine_note="one other job beside each run",
        ),
    ),
    (
        r"^tuning/cartpole-cbem-beyond/mu5-check/runs/cbem-o4-",
        dict(
            preset="optuna-4seeds",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="one other job beside each run",
        ),
    ),
    # --- LunarLander
    (r"^lunarlander/runs/", dict(preset="paper")),
    (r"^lunarlander-1000/runs/ppo-tuned-", dict(preset="tuned", flags="--max-steps 1000")),
    (r"^lunarlander-1000/runs/", dict(preset="paper", flags="--max-steps 1000")),
    (r"^lunarlander-beyond/runs/lem-optuna-gae-T200-", dict(preset="optuna-gae")),
    (r"^lunarlander-beyond/runs/ppo-tuned-T200-", dict(preset="tuned", flags="--iterations 31")),
    (
        r"^lunarlander-beyond/runs/lem-optuna-gae-credit-(\w+)-T200-",
        dict(preset="optuna-gae", variant="credit-{0}", flags="--credit {0}"),
    ),
    (
        r"^lunarlander-beyond/runs/lem-optuna-gae-adaptlr-T200-",
        dict(preset="optuna-gae", variant="adaptlr", flags="--adapt-lr 1.5"),
    ),
    (
        r"^lunarlander-beyond/runs/lem-optuna-gae-T1000-",
        dict(preset="optuna-gae", flags="--max-steps 1000 --iterations 489 --stop-when-solved"),
    ),
    (
        r"^lunarlander-beyond/runs/ppo-tuned-T1000-",
        dict(preset="tuned", flags="--max-steps 1000 --stop-when-solved"),
    ),
    (
        r"^lunarlander-beyond/runs/lem-gae-T1000-no-adapt-lambda-",
        dict(
            preset="optuna-gae",
            variant="no-adapt-lambda",
            flags="--max-steps 1000 --iterations 489 --minibatches 16 --epochs 4 --stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores, no other jobs",
        ),
    ),
    (
        r"^lunarlander-beyond/runs/lem-gae-T1000-",
        dict(preset="gae-T1000", flags="--stop-when-solved"),
    ),
    (
        r"^lunarlander-beyond/runs/lem-optuna-gae-mb16e4-al3-alr-T1000-",
        dict(
            preset="optuna-gae",
            variant="mb16e4-al3-alr",
            flags="--max-steps 1000 --iterations 293 --minibatches 16 --epochs 4 --adapt-lambda 3 "
            "--adapt-lr 1.5",
            stopped_by_hand="true",
        ),
    ),
    (
        r"^lunarlander-beyond/runs/lem-optuna-gae-mb16e4-al3-T1000-",
        dict(
            preset="optuna-gae",
            variant="mb16e4-al3",
            flags="--max-steps 1000 --iterations 293 --minibatches 16 --epochs 4 --adapt-lambda 3",
        ),
    ),
    (
        r"^lunarlander-beyond/runs/lem-optuna-gae-mb16e4-T1000-",
        dict(
            preset="optuna-gae",
            variant="mb16e4",
            flags="--max-steps 1000 --iterations 293 --minibatches 16 --epochs 4",
        ),
    ),
    (
        r"^lunarlander-beyond/runs/lem-gae-hand-T1000-",
        dict(
            preset="paper",
            variant="gae-hand",
            flags="--max-steps 1000 --batch-steps 4096 --num-envs 16 --mu 32 --capacity 32 "
            "--hidden 64,64 --gamma 0.99 --credit gae --gae-lambda 0.95 --lambda-scale returns "
            "--return-transform shift --iterations 245 --lr 3e-3 --epochs 20 --delta 0.02 "
            "--stop-when-solved",
        ),
    ),
    (
        r"^lunarlander-beyond/wall-session7/runs/lem-gae-T1000-",
        dict(
            preset="gae-T1000",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores, no other jobs",
        ),
    ),
    (
        r"^lunarlander-beyond/wall-session7/runs/ppo-tuned-T1000-",
        dict(
            preset="tuned",
            flags="--max-steps 1000 --stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores, no other jobs",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-more-seeds/runs/lem-gae-T1000-",
        dict(
            preset="gae-T1000",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="beside 1-3 other jobs on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-more-seeds/runs/ppo-tuned-T1000-",
        dict(
            preset="tuned",
            flags="--max-steps 1000 --stop-when-solved",
            machine_shared="true",
            machine_note="beside 1-3 other jobs on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-greedy/runs/lem-gae-T1000-",
        dict(
            preset="gae-T1000",
            variant="greedy-eval",
            flags="--stop-when-solved --eval-every 8",
            machine_shared="true",
            machine_note="two jobs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-greedy/runs/ppo-tuned-T1000-",
        dict(
            preset="tuned",
            variant="greedy-eval",
            flags="--max-steps 1000 --stop-when-solved --eval-every 1 --eval-episodes 10",
            machine_shared="true",
            machine_note="two jobs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-no-adapt-lambda-gamma999-",
        dict(
            preset="optuna-gae",
            variant="no-adapt-lambda-gamma999",
            flags="--max-steps 1000 --iterations 489 --minibatches 16 --epochs 4 --gamma 0.999 "
            "--stop-when-solved",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-lr26e-4-",
        dict(preset="gae-T1000", variant="gamma999-lr26e-4", flags="--gamma 0.999 --lr 2.6e-3"),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-ent01-",
        dict(
            preset="gae-T1000", variant="gamma999-ent01", flags="--gamma 0.999 --entropy-coeff 0.01"
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-entm01-",
        dict(
            preset="gae-T1000",
            variant="gamma999-entm01",
            flags="--gamma 0.999 --entropy-coeff -0.01",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-entm03-",
        dict(
            preset="gae-T1000",
            variant="gamma999-entm03",
            flags="--gamma 0.999 --entropy-coeff -0.03",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-gael98-",
        dict(
            preset="gae-T1000", variant="gamma999-gael98", flags="--gamma 0.999 --gae-lambda 0.98"
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-",
        dict(preset="gae-T1000", variant="gamma999", flags="--gamma 0.999 --stop-when-solved"),
    ),
    (
        r"^lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma99-",
        dict(preset="gae-T1000", variant="gamma99", flags="--gamma 0.99 --stop-when-solved"),
    ),
    (
        r"^lunarlander-beyond/T1000-rank/runs-s17/",
        dict(
            preset="gae-T1000-rank-fast",
            collection="async",
            flags="--async-collection --stop-when-solved",
            machine_shared="false",
            machine_note="one run at a time, no other job; the test suite ran beside the last 185 s "
            "of seed 3",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-rank/runs/lem-gae-T1000-rank-fast-",
        dict(
            preset="gae-T1000-rank-fast",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-rank/runs/lem-gae-T1000-rank-",
        dict(
            preset="gae-T1000-rank",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-rank/runs/ppo-tuned-T1000-",
        dict(
            preset="tuned",
            flags="--max-steps 1000 --stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-rank/runs/lem-gae-T1000-(g999-[\w-]+?)-seed",
        dict(
            preset="optuna-gae",
            variant="{0}",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-rank/runs/lem-(rank-[\w-]+?)-seed",
        dict(
            preset="gae-T1000-rank",
            variant="{0}",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-segments/runs/cbem-gae-T1000-rank-mc-seed\d+$",
        dict(
            preset="gae-T1000-rank",
            variant="mc",
            flags="--kernel identity --stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-segments/runs/cbem-gae-T1000-rank-seed\d+$",
        dict(
            preset="gae-T1000-rank",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-segments/runs/cbem-gae-T1000-rank-seed\d+-tuning",
        dict(
            preset="gae-T1000-rank",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-segments/runs/cbem-gae-T1000-rank-([\w-]+?)-seed",
        dict(
            preset="gae-T1000-rank",
            variant="{0}",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-segments/runs/cbem-(L[\w-]+?)-seed",
        dict(
            variant="{0}", machine_shared="true", machine_note="two runs at a time on the 2 cores"
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/cbem-gae-T1000-rank-fast-async-seed\d+-s1[56]$",
        dict(
            preset="gae-T1000-rank-fast",
            collection="async",
            flags="--async-collection --stop-when-solved",
            machine_shared="false",
            machine_note=ALONE,
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/cbem-gae-T1000-rank-fast-seed\d+-s1[56]$",
        dict(
            preset="gae-T1000-rank-fast",
            flags="--stop-when-solved",
            machine_shared="false",
            machine_note=ALONE,
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/cbem-gae-T1000-rank-fast-seed\d+-s14$",
        dict(
            preset="gae-T1000-rank-fast",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two or three runs at a time on the 2 cores (session-14 code)",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/cbem-gae-T1000-rank-fast-mc-",
        dict(
            preset="gae-T1000-rank-fast",
            variant="mc",
            flags="--kernel identity --stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/cbem-gae-T1000-rank-fast-seed\d+$",
        dict(
            preset="gae-T1000-rank-fast",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note=SHARED_OWN,
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/lem-gae-T1000-rank-fast-",
        dict(
            preset="gae-T1000-rank-fast",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-fast/runs/ppo-tuned-T1000-",
        dict(
            preset="tuned",
            flags="--max-steps 1000 --stop-when-solved",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/sb3-ppo-reference/control-",
        dict(
            preset="gae-T1000-rank-fast",
            variant="speed-control",
            flags="--stop-when-solved",
            machine_shared="false",
            machine_note=ALONE,
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-trpo/runs/trpo-T1000-",
        dict(
            preset="T1000",
            flags="--stop-when-solved",
            machine_shared="true",
            machine_note=SHARED_OWN,
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-trpo/runs/trpo-(b8192[\w-]+?)-seed",
        dict(preset="optuna", variant="{0}", machine_shared="true", machine_note=SHARED_OWN),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-tuned/runs/cbem-optuna-T1000-",
        dict(
            preset="optuna",
            flags="--max-steps 1000 --iterations 489 --stop-when-solved",
            machine_shared="true",
            machine_note="two or three jobs on the 2 cores",
        ),
    ),
    (
        r"^lunarlander-beyond/T1000-cbem-tuned/runs/trpo-optuna-T1000-",
        dict(
            preset="optuna",
            flags="--max-steps 1000 --iterations 489 --stop-when-solved",
            machine_shared="true",
            machine_note="two then one run at a time",
        ),
    ),
    (
        r"^lunarlander-beyond/T200-cbem-trpo-tuned/runs/cbem-optuna-hs5-T200-",
        dict(
            preset="optuna",
            variant="hs5",
            flags="--hessian-subsample 5",
            machine_shared="true",
            machine_note="one to two jobs beside each run",
        ),
    ),
    (
        r"^lunarlander-beyond/T200-cbem-trpo-tuned/runs/(cbem|trpo)-optuna-T200-",
        dict(preset="optuna", machine_shared="true", machine_note="2-4 jobs on the 2 cores"),
    ),
    # --- BipedalWalker (81 joint actions) and native torques, T = 200
    (r"^bipedalwalker/runs/", dict(preset="paper")),
    (r"^bipedalwalker-2M/runs/", dict(preset="paper")),
    (
        r"^bipedalwalker-2M/recipes/runs/",
        dict(
            preset="gae-rank", machine_shared="true", machine_note="one other job beside each run"
        ),
    ),
    (
        r"^bipedalwalker-2M/probe-session10/runs/lem-gae-rank-",
        dict(
            preset="paper",
            variant="gae-rank-probe",
            machine_shared="true",
            machine_note="two jobs at a time on the 2 cores",
        ),
    ),
    (
        r"^bipedalwalker-2M/probe-session10/runs/ppo-paper-",
        dict(
            preset="paper", machine_shared="true", machine_note="two jobs at a time on the 2 cores"
        ),
    ),
    (
        r"^bipedalwalker-2M/probe-session12/runs/cbem-(seg-[\w-]+?)-seed",
        dict(
            preset="paper",
            variant="{0}",
            machine_shared="true",
            machine_note="two or three jobs at a time on the 2 cores",
        ),
    ),
    (
        r"^bipedalwalker-continuous-2M/runs/",
        dict(
            preset="paper",
            machine_shared="true",
            machine_note="two runs at a time on the 2 cores, no other jobs",
        ),
    ),
    # --- continuous control
    (
        r"^pendulum/runs/(lem|cbem|trpo|ppo)-seed0$",
        dict(
            preset="paper", machine_shared="true", machine_note="shared with other jobs (load ~16)"
        ),
    ),
    (
        r"^pendulum/runs/lem-lr1e-2-delta1e-2-",
        dict(
            preset="paper",
            variant="lr1e-2-delta1e-2",
            flags="--iterations 50 --lr 1e-2 --delta 1e-2",
            machine_shared="true",
            machine_note="shared with other jobs",
        ),
    ),
    (
        r"^pendulum/runs/cbem-delta1e-2-",
        dict(
            preset="paper",
            variant="delta1e-2",
            flags="--iterations 50 --delta 1e-2",
            machine_shared="true",
            machine_note="shared with other jobs",
        ),
    ),
    (
        r"^pendulum/runs/lem-credit-gae-",
        dict(
            preset="paper",
            variant="credit-gae",
            machine_shared="false",
            machine_note="the only job on the machine",
            flags="--credit gae --return-transform shift --lambda-scale returns --lambda-init 0.048 "
            "--epochs 19 --lr 8.7e-4 --delta 3.4e-3 --gae-lambda 0.9 --value-lr 7.7e-3 "
            "--value-epochs 10 --iterations 50",
        ),
    ),
    (
        r"^pendulum/runs/lem-gae-",
        dict(
            preset="paper",
            variant="gae",
            flags="--credit gae --return-transform shift --lambda-scale returns --lambda-init 0.048 "
            "--epochs 19 --lr 8.7e-4 --delta 3.4e-3 --gae-lambda 0.9 --value-lr 7.7e-3 "
            "--value-epochs 10",
            machine_shared="true",
            machine_note="3-5 jobs at once",
        ),
    ),
    (
        r"^pendulum/runs/lem-optuna-gae-",
        dict(
            preset="optuna-gae",
            flags="--iterations 250",
            machine_shared="true",
            machine_note="3-5 jobs at once",
        ),
    ),
    (
        r"^pendulum/runs/ppo-tuned-",
        dict(preset="tuned", machine_shared="true", machine_note="3-5 jobs at once"),
    ),
    (
        r"^lunarlander-continuous/runs/(lem|cbem|trpo|ppo)-seed0$",
        dict(
            preset="paper",
            machine_shared="true",
            machine_note="shared with other jobs (4 runs in parallel, load ~16)",
        ),
    ),
    (
        r"^lunarlander-continuous/runs/lem-gae-T200-",
        dict(
            preset="paper",
            variant="gae",
            flags="--iterations 245 --batch-steps 2048 --num-envs 16 --gamma 1.0 --hidden 150,150 "
            "--mu 64 --capacity 64 --delta 0.003415523241485134 --lr 0.0008715336856386281 "
            "--epochs 19 --credit gae --lambda-scale returns --lambda-init 0.04778381441994374 "
            "--return-transform shift --gae-lambda 0.9 --value-lr 0.007712360106768204 "
            "--value-epochs 10",
        ),
    ),
    (
        r"^lunarlander-continuous/runs/ppo-tuned-T200-",
        dict(preset="tuned", flags="--iterations 31"),
    ),
    (
        r"^hopper/runs/",
        dict(preset="paper", machine_shared="true", machine_note="3-4 other jobs on the 2 cores"),
    ),
]

# Presets chosen on seeds below 1000: those seeds are tuning seeds for that preset.
IN_SAMPLE = {
    ("lem", "cartpole", "tuned"): set(range(5)),
    ("cbem", "cartpole", "tuned"): set(range(5)),
}

REPRODUCE_BUDGET = {  # reproduce --budget of the folders written by `torchrl-em reproduce`
    "lunarlander/": 0.05,
    "bipedalwalker/": 0.025,
    "lunarlander-1000/runs/lem": 0.0625,
    "lunarlander-1000/runs/cbem": 0.0625,
    "pendulum/runs/": 0.25,
    "bipedalwalker-continuous-2M/": 0.125,
    "lunarlander-continuous/runs/": 0.0125,
    "bipedalwalker-2M/runs/": 0.125,
}


# Flags of the tuning-seed variants, from the tables of the READMEs of their folders:
# (folder, variant) -> (preset, flags, other fields).
_SEG = "lunarlander-beyond/T1000-cbem-segments"
_SEG_BASE = (
    "LEM gae-T1000-rank-fast's data settings (T = 1000, 489 iterations, 16 copies, gamma "
    "0.999, 32-episode repository, --value-lr 0.0077 --value-epochs 10) + --credit gae "
    "--return-transform rank --gae-lambda 0.95 --hessian-subsample 4 --delta 1e-3"
)
_TRPO = "--max-steps 1000 --iterations 123 --batch-steps 8192 --mu 16 --capacity 16"
_RANK = "lunarlander-beyond/T1000-rank"
_LI = "--max-steps 1000 --iterations 489 --minibatches 16 --epochs 4"
_BW_LEM = (
    "--iterations 977 --batch-steps 2048 --num-envs 16 --mu 32 --capacity 32 --gamma 0.99 "
    "--lr 8.7e-4 --delta 0.0034 --epochs 4 --minibatches 16 --adapt-lambda 3 --lambda-scale "
    "returns --lambda-init 0.048 --credit gae --gae-lambda 0.9 --value-lr 7.7e-3 "
    "--value-epochs 10 --return-transform rank"
)
_BW_CBEM = (
    "--iterations 977 --batch-steps 2048 --num-envs 16 --mu 32 --capacity 32 --gamma 0.99 "
    "--fisher-damping 4.894011343514495 --noise 2.7635622528784283 --hessian-subsample 4 "
    "--credit gae --segment-length 25 --return-transform rank --gae-lambda 0.9 "
    "--value-lr 7.7e-3 --value-epochs 10 --delta "
)
_BW12 = "bipedalwalker-2M/probe-session12"
VARIANT_FLAGS = {
    ("bipedalwalker-2M/probe-session10", "gae-rank-probe"): ("paper", _BW_LEM, {}),
    (_BW12, "seg-d1e-2"): ("paper", _BW_CBEM + "1e-2", {}),
    (_BW12, "seg-d1e-3"): ("paper", _BW_CBEM + "1e-3", {}),
    (_BW12, "seg-d3e-3"): ("paper", _BW_CBEM + "3e-3", {}),
    (_SEG, "L25"): ("optuna", _SEG_BASE + " --segment-length 25", {}),
    (_SEG, "L50"): ("optuna", _SEG_BASE + " --segment-length 50", {}),
    (_SEG, "L50-delta3e-3"): ("optuna", _SEG_BASE + " --segment-length 50 --delta 3e-3", {}),
    (_SEG, "L50-gl98"): ("optuna", _SEG_BASE + " --segment-length 50 --gae-lambda 0.98", {}),
    (_SEG, "L50-ve5"): ("optuna", _SEG_BASE + " --segment-length 50 --value-epochs 5", {}),
    (_SEG, "gl90"): ("gae-T1000-rank", "--gae-lambda 0.9 --stop-when-solved", {}),
    (_SEG, "mc"): ("gae-T1000-rank", "--kernel identity --stop-when-solved", {}),
    (_SEG, "mu64"): ("gae-T1000-rank", "--mu 64 --capacity 64 --stop-when-solved", {}),
    (_SEG, "L10"): ("gae-T1000-rank", "--segment-length 10 --stop-when-solved", {}),
    (_SEG, "vh64-f32"): (
        "gae-T1000-rank",
        "--value-hidden 64,64 --gram-precision float32 --stop-when-solved",
        {},
    ),
    ("lunarlander-beyond/T1000-trpo", "b8192-mu16-norank-d1e-2"): (
        "optuna",
        _TRPO + " --delta 0.01",
        {},
    ),
    ("lunarlander-beyond/T1000-trpo", "b8192-mu16-rank-d1e-2"): (
        "optuna",
        _TRPO + " --delta 0.01 --return-transform rank",
        {},
    ),
    ("lunarlander-beyond/T1000-trpo", "b8192-mu16-rank"): (
        "optuna",
        _TRPO + " --return-transform rank",
        {},
    ),
    (_RANK, "g999-rank"): (
        "gae-T1000",
        "--gamma 0.999 --return-transform rank --stop-when-solved",
        {},
    ),
    (_RANK, "g999-psib"): ("gae-T1000", "--gamma 0.999 --psi baseline", {}),
    (_RANK, "g999-li1"): ("optuna-gae", _LI + " --lambda-init 1", {}),
    (_RANK, "g999-li10"): ("optuna-gae", _LI + " --lambda-init 10", {}),
    (_RANK, "rank-ve3"): ("gae-T1000-rank", "--value-epochs 3 --stop-when-solved", {}),
    (_RANK, "rank-ve2"): ("gae-T1000-rank", "--value-epochs 2 --stop-when-solved", {}),
    (_RANK, "rank-vh64"): ("gae-T1000-rank", "--value-hidden 64,64 --stop-when-solved", {}),
    (_RANK, "rank-b4096"): ("gae-T1000-rank", "--batch-steps 4096 --stop-when-solved", {}),
    (_RANK, "rank-mu32"): ("gae-T1000-rank", "--mu 32 --capacity 32 --stop-when-solved", {}),
    (_RANK, "rank-ut2-alone"): (
        "gae-T1000-rank",
        "--update-threads 2 --stop-when-solved",
        dict(machine_shared="false", machine_note="the only job on the machine"),
    ),
}

# Machine notes per folder prefix, from the READMEs, where FOLDERS gives none.
MACHINE = [
    (
        "cartpole-oos-seeds300-329/",
        "true",
        "one run of this set at a time, one BipedalWalker training job on the other core",
    ),
    (
        "cartpole-cbem-mu10/runs/",
        "true",
        "two of these runs at a time, with a BipedalWalker training job beside them",
    ),
    ("tuning/cartpole-oos/", "true", "shared with 5-9 other jobs (load ~20)"),
    ("tuning/cartpole-oos-beyond/", "true", "shared with 3-4 other jobs"),
    ("lunarlander-beyond/runs/", "true", "two training jobs at a time on the 2 cores"),
    ("lunarlander-beyond/T1000-gamma/", "true", "two runs at a time on the 2 cores, no other jobs"),
    ("lunarlander-continuous/runs/lem-gae-T200-seed0", "true", "shared with 2-3 other jobs"),
    ("lunarlander-continuous/runs/ppo-tuned-T200-seed0", "true", "shared with 2-3 other jobs"),
    (
        "lunarlander-continuous/runs/lem-gae-T200-seed",
        "true",
        "two runs at a time on the 2 cores, no other jobs",
    ),
    (
        "lunarlander-continuous/runs/ppo-tuned-T200-seed",
        "true",
        "two runs at a time on the 2 cores, no other jobs",
    ),
]
JSON_MACHINE = {
    "cartpole_oos_seeds10-14_20-29.json": "shared with two BipedalWalker runs for the whole time",
    "cartpole_oos_seeds100-104.json": "shared with ~5 other jobs (load 12-19 on 2 cores)",
    "cartpole_oos_session8.json": "one run at a time; the 2 cores also ran two or three training jobs",
    "lem_bound_seeds100-104.json": "shared with five other jobs (load 10-17 on 2 cores)",
}


def describe(rel: str) -> dict:
    for pattern, fields in FOLDERS:
        m = re.search(pattern, rel)
        if m:
            info = {
                k: v.format(*m.groups()) if isinstance(v, str) else v for k, v in fields.items()
            }
            if "machine_shared" not in info:
                for prefix, shared, note in MACHINE:
                    if rel.startswith(prefix):
                        info.update(machine_shared=shared, machine_note=note)
                        break
            return info
    raise SystemExit(f"no FOLDERS entry for {rel}")


def folder_rows() -> tuple[list[dict], dict]:
    files = subprocess.check_output(["git", "ls-files", str(ROOT)], text=True).split()
    dirs = sorted(str(Path(f).parent) for f in files if f.endswith("/metrics.csv"))
    rows, curves = [], {}
    for d in dirs:
        rel = d[len(str(ROOT)) + 1 :]
        info = describe(rel)
        row = run_row(Path(d))
        row.update({k: v for k, v in info.items() if k in RUN_FIELDS})
        row["task"] = task_name(row.pop("_env"), int(row["max_steps"]))
        row["batch"] = (
            re.sub(r"/(runs[^/]*)/[^/]+$", "", rel) if "/runs" in rel else str(Path(rel).parent)
        )
        if (row["batch"], row["variant"]) in VARIANT_FLAGS:
            preset, flags, extra = VARIANT_FLAGS[(row["batch"], row["variant"])]
            row.update(preset=preset, flags=flags, **extra)
        session = re.search(r"-(s1\d)$", rel)  # runs of one folder on different days
        if session:
            row["batch"] += f" ({session.group(1)})"
        key = (row["algo"], task_name_env(row["task"]), row["preset"])
        if key in IN_SAMPLE:
            row["seed_role"] = "tuning" if int(row["seed"]) in IN_SAMPLE[key] else "reporting"
        if "stopped" in rel.rsplit("/", 1)[-1]:
            row["stopped_by_hand"] = "true"
        for prefix, fraction in REPRODUCE_BUDGET.items():
            if rel.startswith(prefix) and not row["flags"] and row["preset"] == "paper":
                row["flags"] = f"reproduce --budget {fraction}"
        if rel.startswith(("cartpole/", "cartpole-tuned/", "hopper/")) or (
            rel.startswith("tuning/cartpole-oos-ppo/runs/ppo-seed") and info.get("variant")
        ):
            row["flags"] = row["flags"] or "reproduce"
        rows.append(row)
        curves[d] = curve_points(Path(d))
    return rows, curves


def task_name_env(task: str) -> str:
    return re.sub(r"-t\d+$", "", task)


def json_rows() -> list[dict]:
    """Rows of the hand-made JSON summaries (no per-run folder was committed for them)."""
    rows = []

    def base(source, algo, preset, seed, **extra):
        row = dict.fromkeys(RUN_FIELDS, "")
        row.update(
            task="cartpole-t200",
            algo=algo,
            preset=preset,
            seed=seed,
            max_steps=200,
            collection="sync",
            source_dir=source,
            stopped_by_hand="false",
            batch=source.split("#")[0][len(str(ROOT)) + 1 :]
            + (
                "#" + source.split("#")[1].split("/")[0]
                if "seeds 10-14" in source or "seeds 20-29" in source
                else ""
            ),
        )
        note = JSON_MACHINE.get(Path(source.split("#")[0]).name)
        if note:
            row.update(machine_shared="true", machine_note=note)
        key = (algo, "cartpole", preset)
        row["seed_role"] = (
            "tuning" if seed >= 1000 or seed in IN_SAMPLE.get(key, ()) else "reporting"
        )
        row.update(extra)
        return row

    def solve_fields(v):
        steps = v.get("solved_steps")
        return dict(
            solved="true" if steps is not None else "false",
            env_steps_to_solve="" if steps is None else steps,
            seconds_to_solve=""
            if v.get("solved_seconds") is None
            else round(v["solved_seconds"], 2),
        )

    s5_commit = subprocess.check_output(["git", "rev-parse", "4777675"], text=True).strip()
    name = "cartpole_oos_seeds10-14_20-29.json"
    for group, runs in json.loads((ROOT / name).read_text()).items():
        for label, v in runs.items():
            m = re.fullmatch(r"(\w+)-([\w-]+?)(-async)?/seed(\d+)", label)
            algo, preset, is_async, seed = m.groups()
            rows.append(
                base(
                    f"{ROOT}/{name}#{group}/{label}",
                    algo,
                    preset,
                    int(seed),
                    collection="async" if is_async else "sync",
                    commit=s5_commit,
                    flags="bench_cartpole_solve.py" + (" --async-collection" if is_async else ""),
                    **solve_fields(v),
                )
            )
    for name in ("cartpole_oos_seeds100-104.json", "cartpole_oos_session8.json"):
        for label, v in json.loads((ROOT / name).read_text()).items():
            m = re.fullmatch(r"(\w+)-([\w-]+?)/seed(\d+)", label)
            algo, preset, seed = m.groups()
            rows.append(
                base(
                    f"{ROOT}/{name}#{label}",
                    algo,
                    preset,
                    int(seed),
                    flags="bench_cartpole_solve.py",
                    **solve_fields(v),
                )
            )
    name = "lem_bound_seeds100-104.json"
    for label, v in json.loads((ROOT / name).read_text()).items():
        preset, variant, seed = re.fullmatch(r"(\w+)/(.+)/seed(\d+)", label).groups()
        rows.append(
            base(
                f"{ROOT}/{name}#{label}",
                "lem",
                preset,
                int(seed),
                variant="on_failure " + variant,
                flags="bench_lem_bound.py",
                last_avg100=v.get("final_avg100", ""),
                **solve_fields({"solved_steps": v["solved_steps"]}),
            )
        )
    for study in ("cartpole-cbem-4seeds", "cartpole-cbem-s8"):
        for f in sorted((ROOT / "tuning" / study).glob("validation-seeds*.json")):
            for trial, seeds in json.loads(f.read_text()).items():
                for seed, steps in seeds.items():
                    rows.append(
                        base(
                            f"{f}#{trial}/{seed}",
                            "cbem",
                            "",
                            int(seed),
                            variant=f"tuning study {study} trial {trial}",
                            flags="validate_trials.py",
                            **solve_fields({"solved_steps": steps}),
                        )
                    )
    sb3 = ROOT / "lunarlander-beyond/sb3-ppo-reference"
    for f in sorted(sb3.glob("seed*.json")):
        v = json.loads(f.read_text())
        row = dict.fromkeys(RUN_FIELDS, "")
        row.update(
            task="lunarlander",
            algo="sb3-ppo",
            preset="",
            variant="rl-baselines3-zoo settings",
            flags="bench_sb3_ppo_reference.py --threads 1",
            seed=v["seed"],
            seed_role="reporting",
            solved="true" if v["solved"] else "false",
            env_steps_to_solve=v["env_steps_to_solve"] or "",
            seconds_to_solve=v["wall_seconds_to_solve"] or "",
            best_avg100=round(v["best_100_episode_mean"], 2),
            env_steps_total=v["env_steps"],
            seconds_total=round(v["wall_seconds"], 1),
            max_steps=1000,
            torch_threads=v["torch_threads"],
            collection="sync",
            machine_shared="false",
            machine_note=ALONE,
            source_dir=str(f),
            stopped_by_hand="false",
            batch="lunarlander-beyond/sb3-ppo-reference",
        )
        rows.append(row)
    return rows


TRIAL_FIELDS = [
    "study",
    "study_name",
    "algo",
    "env",
    "max_steps",
    "base_preset",
    "beyond_paper",
    "trial",
    "state",
    "value",
    "became_preset",
    "params",
    "overrides",
    "seeds",
    "budget",
    "per_seed",
    "intermediate",
    "git_commit",
    "datetime_start",
    "duration_s",
    "error",
    "other_attrs",
    "command",
]
# Which trial became which preset (benchmarks/results/README.md, "Tuning studies").
BECAME = {
    ("cartpole-lem", "best"): "optuna",
    ("cartpole-cbem", "best"): "optuna",
    ("lunarlander200-lem-beyond", "best"): "optuna-gae",
    ("cartpole-lem-beyond", "best"): "optuna-gae",
    ("cartpole-lem-beyond", 12): "optuna-gae-steps",
    ("pendulum-lem-beyond", "best"): "optuna-gae",
    ("cartpole-cbem-4seeds", "best"): "optuna-4seeds",
    ("lunarlander200-cbem", "best"): "optuna",
    ("lunarlander200-trpo", "best"): "optuna",
}


def trial_rows() -> list[dict]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    rows = []
    for db in sorted((ROOT / "tuning").glob("*/study.db")):
        folder = db.parent.name
        storage = f"sqlite:///{db}"
        (name,) = optuna.get_all_study_names(storage)
        study = optuna.load_study(study_name=name, storage=storage)
        attrs = study.user_attrs
        best = (
            json.loads((db.parent / "best.json").read_text())
            if (db.parent / "best.json").exists()
            else {}
        )
        for t in study.trials:
            ua = dict(t.user_attrs)
            per_seed = {
                k: ua.pop(k) for k in list(ua) if re.match(r"(score|seconds|solve_steps)_seed", k)
            }
            became = BECAME.get((folder, t.number)) or (
                BECAME.get((folder, "best")) if best.get("best_trial") == t.number else ""
            )
            rows.append(
                dict(
                    study=folder,
                    study_name=name,
                    algo=attrs.get("algo", ""),
                    env=attrs.get("env", ""),
                    max_steps=attrs.get("max_steps") or "",
                    base_preset=attrs.get("base_preset", ""),
                    beyond_paper=str(attrs.get("beyond_paper", "")).lower(),
                    trial=t.number,
                    state=t.state.name,
                    value="" if t.value is None else t.value,
                    became_preset=became or "",
                    params=json.dumps(t.params, sort_keys=True),
                    overrides=json.dumps(ua.pop("overrides", {}), sort_keys=True),
                    seeds=";".join(str(x) for x in attrs.get("seeds", [])),
                    budget=attrs.get("budget", ""),
                    per_seed=json.dumps(per_seed, sort_keys=True),
                    intermediate=json.dumps(
                        {str(k): v for k, v in sorted(t.intermediate_values.items())}
                    ),
                    git_commit=ua.pop("git_commit", ""),
                    datetime_start=t.datetime_start.isoformat() if t.datetime_start else "",
                    duration_s="" if t.duration is None else round(t.duration.total_seconds(), 1),
                    error=ua.pop("error", ""),
                    command=attrs.get("command", ""),
                )
            )
            rows[-1]["other_attrs"] = json.dumps(ua, sort_keys=True) if ua else ""
    return rows


def main() -> None:
    trials = trial_rows()
    with open(ROOT / "tuning" / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, TRIAL_FIELDS, lineterminator="\n")
        w.writeheader()
        w.writerows(trials)
    print(f"tuning/trials.csv: {len(trials)} trials")
    rows, curves = folder_rows()
    rows += json_rows()
    by_task: dict[str, list[dict]] = {}
    for row in rows:
        by_task.setdefault(row["task"], []).append(row)
    for task, task_rows in sorted(by_task.items()):
        task_rows.sort(
            key=lambda r: (
                r["algo"],
                r["preset"],
                r["variant"],
                r["collection"],
                int(r["seed"]),
                r["source_dir"],
            )
        )
        out = ROOT / task
        out.mkdir(exist_ok=True)
        for i, row in enumerate(task_rows):
            row["run_id"] = i
        with open(out / "runs.csv", "w", newline="") as f:
            w = csv.DictWriter(f, RUN_FIELDS, lineterminator="\n")
            w.writeheader()
            w.writerows(task_rows)
        with open(out / "curves.csv", "w", newline="") as f:
            w = csv.DictWriter(f, CURVE_FIELDS, lineterminator="\n")
            w.writeheader()
            for row in task_rows:
                if row["seed_role"] != "reporting" or row["source_dir"] not in curves:
                    continue
                for steps, avg in curves[row["source_dir"]]:
                    w.writerow(
                        dict(
                            run_id=row["run_id"],
                            algo=row["algo"],
                            preset=row["preset"],
                            seed=row["seed"],
                            env_steps=steps,
                            avg100=avg,
                        )
                    )
        print(f"{task}: {len(task_rows)} runs")


if __name__ == "__main__":
    main()
