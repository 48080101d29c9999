"""CartPole (T = 200): ``bench_solve.py --env cartpole``, under the name the published
CartPole rows cite (``benchmarks/results/cartpole/runs.csv``, column ``flags``).

    python benchmarks/bench_cartpole_solve.py --algos lem,cbem,ppo --seeds 10,11,12,13,14
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_solve import main  # noqa: E402

if __name__ == "__main__":
    sys.argv[1:1] = ["--env", "cartpole"]
    main()
