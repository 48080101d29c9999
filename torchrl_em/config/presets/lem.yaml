# LEM presets, keyed by task: `paper` (Table I, only on the paper's tasks), `default`
# (the recommended one) and few others. Each has a description and the source of its
# evidence; every other key is a setting of torchrl_em.config.schema (TrainConfig or
# LEMConfig), overriding its default. `base` names a preset of the same task it starts from.
cartpole:
  paper:
    description: 'Table I: b = 800, mu = 20, hidden 32x32, 200 iterations; delta 0.001, lr 0.001'
    source: the paper, Table I
  default:
    description: b = 104 (more updates per env step), lr = delta = 1e-2, lambda_init 100, undiscounted
      returns
    source: 'tuned by hand on seeds 0-4; fresh seeds 300-359: 59/60 solved, median env steps to solve
      0.66x PPO default''s on the same seeds (benchmarks/results/cartpole/runs.csv)'
    iterations: 500
    batch_steps: 104
    gamma: 1.0
    delta: 0.01
    lr: 0.01
    lambda_init: 100.0
lunarlander:
  default:
    description: 'beyond the paper: per-step GAE credit with ranked advantages, a 32-episode repository,
      b = 2048 on 16 copies, 4 epochs x 16 minibatches, adaptive lambda start, gamma 0.999, 64x64
      networks'
    source: 'chosen by hand on tuning seeds 1000-1002 from variants of the T = 200 study''s best trial,
      with 150x150 networks (now the experimental h150 of benchmarks/configs/lem.yaml); 64x64 networks
      on tuning seeds 1000-1004 side by side at commit 737eec5: 5/5 solved each, median 221,184 env steps
      against 227,328 (benchmarks/results/profile/network_size.csv). Reporting seeds 900-909 side
      by side: 10/10 solved each, medians 202,752 against 220,160 env steps, 1.7x less update time
      per iteration; seeds 0-9: 10/10, median 237,568 (benchmarks/results/lunarlander/runs.csv)'
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    gamma: 0.999
    hidden: [64, 64]
    num_envs: 16
    delta: 0.003415523241485134
    lr: 0.0008715336856386281
    epochs: 4
    minibatches: 16
    adapt_lambda: 3.0
    lambda_init: 0.04778381441994374
    lambda_scale: returns
    return_transform: rank
    credit: gae
    gae_lambda: 0.9
    value_lr: 0.007712360106768204
    value_epochs: 10
lunarlander-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; delta 0.001, lr 0.001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    return_transform: shift
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
bipedalwalker-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; delta 0.001, lr 0.001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    return_transform: shift
  default:
    description: 'LEM''s LunarLander recipe: per-step GAE credit with ranked advantages, a 32-episode
      repository, b = 2048 on 16 copies, 64x64 networks, delta 0.0068, 977 iterations = 2M env steps'
    source: 'an in-sample probe on tuning seed 1000 (52.6 at 2M), not a study; then on tuning seeds
      1000 / 1001 at 2M (last 100-episode means): 64x64 networks 64 / 53 against 150x150''s 48 / 48
      (update 0.91 against 1.42 s per iteration side by side); then delta 0.0068 65 / 62 against
      0.0034''s 64 / 53 and 0.01''s 64 / 63. Reporting seeds 0-2 at 2M (commit efd77d6): 64 / 63 / 52;
      delta 0.0034 (commit 58f69f2, variant delta0.0034) 53 / 63 / 69, 150x150 (variant h150) 47 / 54
      / 49, PPO paper 66 / 71 / 77. Later tuning-seed probes behind on both seeds: GAE lambda 0.95 56 / 56,
      a 16-episode repository 60 / 50, gamma 0.995 52 / 48, observations normalised 54 / 58, an entropy
      bonus of 0.01 50 / 60, 8 loss epochs 53 / 57 (benchmarks/results/bipedalwalker-t200/runs.csv)'
    iterations: 977
    batch_steps: 2048
    mu: 32
    capacity: 32
    hidden: [64, 64]
    num_envs: 16
    delta: 0.0068
    lr: 0.00087
    epochs: 4
    minibatches: 16
    adapt_lambda: 3.0
    lambda_init: 0.048
    lambda_scale: returns
    return_transform: rank
    credit: gae
    gae_lambda: 0.9
    value_lr: 0.0077
    value_epochs: 10
pendulum:
  default:
    description: 'beyond the paper: per-step GAE credit, b = 800 on 4 copies, a 10-episode repository,
      10 epochs x 16 minibatches, gamma 0.9, 64x64'
    source: best trial (11) of `torchrl-em tune --algo lem --env pendulum --beyond-paper --trials 30 --budget
      100000 --seeds 1000,1001` (solved both at 50,400 / 44,000 env steps); reporting runs in benchmarks/results/pendulum/runs.csv
    iterations: 125
    mu: 10
    capacity: 10
    gamma: 0.9
    hidden: [64, 64]
    num_envs: 4
    delta: 0.02
    lr: 0.003
    epochs: 10
    minibatches: 16
    lambda_init: 0.048
    lambda_scale: returns
    return_transform: shift
    credit: gae
    value_epochs: 10
lunarlander-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    return_transform: shift
bipedalwalker-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    return_transform: shift
hopper:
  default:
    description: 'beyond the paper: LunarLander''s recipe (per-step GAE credit with ranked advantages,
      a 32-episode repository, b = 2048 on 16 copies, 4 epochs x 16 minibatches, adaptive lambda start),
      64x64 networks, gamma 0.99, the critic fitted to standardised targets (normalize_values), 1M env steps'
    source: 'tuning seeds 1000-1002 at 1M env steps, best / last 100-episode means: 2,647 / 2,032, 2,065
      / 1,672, 2,017 / 1,735 (mean of the last 1,813), against 2,256 / 1,830, 1,791 / 1,744, 1,965 / 1,629
      (mean 1,734) with the critic fitted to raw returns (variant raw-values, the default before).
      The gain did not carry over: reporting seeds 0-2 end at 1,654 / 2,042 / 1,204 (mean 1,633), raw-values
      at 2,245 / 1,737 / 1,889 (mean 1,957), PPO default at 1,652 / 1,885 / 2,146 (mean 1,894), stable-baselines3
      PPO with rl-baselines3-zoo''s settings at 546 / 533 / 619 (mean 566) (benchmarks/results/hopper/runs.csv)'
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    num_envs: 16
    hidden: [64, 64]
    delta: 0.003415523241485134
    lr: 0.0008715336856386281
    epochs: 4
    minibatches: 16
    adapt_lambda: 3.0
    lambda_init: 0.04778381441994374
    lambda_scale: returns
    return_transform: rank
    credit: gae
    gae_lambda: 0.95
    value_lr: 0.0077
    value_epochs: 10
    normalize_values: true
halfcheetah:
  default:
    description: 'beyond the paper: Hopper''s recipe (per-step GAE credit with ranked advantages, a
      32-episode repository, b = 2048 on 16 copies, 4 epochs x 16 minibatches, adaptive lambda start),
      64x64 networks, observations normalised by running statistics, the Gaussian''s log-std started
      at -1, gamma 0.98 and GAE lambda 0.92 (the zoo''s), 1M env steps'
    source: 'tuning seeds 1000-1002 at 1M env steps, last 100-episode means: 3,614 / 3,170 / 4,882 (mean
      3,889) against 3,405 / 4,076 / 3,707 (mean 3,729) with gamma 0.99 and GAE lambda 0.95 (the experimental
      g99 of benchmarks/configs/lem.yaml, the default before); seeds 1001-1002 were added after the reporting
      runs had been seen. Reporting seeds 0-2: 5,714 / 4,674 / 4,945 (mean 5,111; seeds 3-4, run after the choice: 4,317
      / 4,106), g99 4,182 / 4,399 / 4,669, PPO default 1,630 / 1,472 / 1,301, stable-baselines3 PPO with rl-baselines3-zoo''s settings 5,960 /
      4,116 / 4,526 (mean 4,867) on the same seeds and 5,591 / 5,277 on seeds 3-4 (seeds 0-4: LEM 4,751, the zoo PPO
      5,094, -7%) (benchmarks/results/halfcheetah/runs.csv)'
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    num_envs: 16
    gamma: 0.98
    hidden: [64, 64]
    normalize_observations: true
    init_log_std: -1.0
    delta: 0.003415523241485134
    lr: 0.0008715336856386281
    epochs: 4
    minibatches: 16
    adapt_lambda: 3.0
    lambda_init: 0.04778381441994374
    lambda_scale: returns
    return_transform: rank
    credit: gae
    gae_lambda: 0.92
    value_lr: 0.0077
    value_epochs: 10
bipedalwalker-continuous:
  default:
    description: 'beyond the paper: HalfCheetah''s former default (per-step GAE credit with ranked advantages, GAE lambda 0.95,
      a 32-episode repository, b = 2048 on 16 copies, 4 epochs x 16 minibatches, observations normalised,
      log-std started at -1) with gamma 0.999 (the zoo''s) and an update only after 4 new episodes,
      64x64 networks, 2M env steps'
    source: 'probes on tuning seed 1000 at 2M env steps: last 100-episode mean 166, where the recipe fell
      to -115 with gamma 0.99 and to -114 with 0.999 without the 4-episode wait, each after long stretches
      of updates on the same stored episodes. Tuning seed 1001: 193 at 768k env steps (stopped there). Out of sample it falls
      short: reporting seeds 0-2 end at 43 / -41 / 0.2 (mean 0.6) where stable-baselines3 PPO with the
      zoo''s settings ends them at 114 / 109 / 177 (mean 133); on seed 1 it fell from -39 to -117 near 365k env steps
      and climbed back only to -41 by 2M (benchmarks/results/bipedalwalker-continuous/runs.csv)'
    iterations: 977
    batch_steps: 2048
    mu: 32
    capacity: 32
    num_envs: 16
    min_new_episodes: 4
    gamma: 0.999
    hidden: [64, 64]
    normalize_observations: true
    init_log_std: -1.0
    delta: 0.003415523241485134
    lr: 0.0008715336856386281
    epochs: 4
    minibatches: 16
    adapt_lambda: 3.0
    lambda_init: 0.04778381441994374
    lambda_scale: returns
    return_transform: rank
    credit: gae
    gae_lambda: 0.95
    value_lr: 0.0077
    value_epochs: 10
