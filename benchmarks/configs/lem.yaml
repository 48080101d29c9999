# Experimental LEM presets (not in the package): the variants behind the published
# results that are not a recommendation. Load them with `torchrl-em train --preset-file
# benchmarks/configs/lem.yaml --preset NAME`. Same format as torchrl_em/config/presets/.
cartpole:
  gae:
    description: 'beyond the paper: per-step GAE credit, 16 epochs, b = 96'
    source: best trial (14) by the objective of `torchrl-em tune --algo lem --env cartpole --beyond-paper
      --trials 40 --budget 50000 --seeds 1000,1001`
    iterations: 521
    batch_steps: 96
    capacity: 20
    gamma: 1.0
    delta: 0.031506492306694237
    lr: 0.013076674141322187
    epochs: 16
    lambda_init: 0.06432925791815897
    lambda_scale: returns
    return_transform: shift
    credit: gae
    value_lr: 0.0007930210140535553
    value_epochs: 4
  gae-steps:
    description: 'beyond the paper: per-step GAE credit, 17 epochs, b = 192'
    source: 'trial 12 of the same study: fewest env steps to solve over the trials that solved both tuning
      seeds (21,312 / 21,504)'
    iterations: 261
    batch_steps: 192
    capacity: 20
    gamma: 1.0
    delta: 0.01252695782363055
    lr: 0.0009870237929809204
    epochs: 17
    lambda_init: 0.4077548404970297
    lambda_scale: returns
    return_transform: shift
    credit: gae
    value_lr: 0.0002499154960287323
    value_epochs: 2
  optuna:
    description: b = 96, lr = delta = 1e-2, undiscounted
    source: best trial (9) of `torchrl-em tune --algo lem --env cartpole --trials 24 --budget 50000 --seeds
      1000,1001` (enqueued by hand near the default)
    iterations: 521
    batch_steps: 96
    capacity: 20
    gamma: 1.0
    delta: 0.01
    lr: 0.01
lunarlander:
  h150:
    description: 'LunarLander''s former default: its recipe with 150x150 networks (Table I''s width)'
    source: chosen by hand on tuning seeds 1000-1002 from variants of the T = 200 study's best trial;
      its reporting runs are the variant h150 rows of benchmarks/results/lunarlander/runs.csv
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    gamma: 0.999
    hidden: [150, 150]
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
  capped:
    description: 'beyond the paper: LunarLander''s former default (h150) with both fits capped: at most 8,192 samples
      in each of the loss''s epochs and 4,096 states in each pass of the critic''s fit'
    source: not tuned (the caps set for the update's cost); side by side with the default on reporting
      seeds 700-704 5/5 solved each, medians 247,808 / 241,664 env steps; on seeds 0-9 10/10 each,
      medians 350,208 / 273,408 (benchmarks/results/lunarlander/runs.csv)
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    gamma: 0.999
    hidden: [150, 150]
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
    value_max_states: 4096
    max_samples: 8192
  gae-shift:
    description: the T = 200 study's best trial at T = 1000 with 4 epochs x 16 minibatches and the adaptive
      lambda start (shifted, not ranked, advantages)
    source: 'chosen by hand on tuning seed 1000 at 600k env steps; reporting seeds 0-2: 3/3 solved on
      one machine, 1/3 on another'
    iterations: 489
    batch_steps: 2048
    mu: 64
    capacity: 64
    gamma: 1.0
    hidden: [150, 150]
    num_envs: 16
    delta: 0.003415523241485134
    lr: 0.0008715336856386281
    epochs: 4
    minibatches: 16
    adapt_lambda: 3.0
    lambda_init: 0.04778381441994374
    lambda_scale: returns
    return_transform: shift
    credit: gae
    gae_lambda: 0.9
    value_lr: 0.007712360106768204
    value_epochs: 10
  repository-64:
    description: 'the former default (h150) with a 64-episode repository: fewer env steps on some seeds, about twice
      the update time'
    source: chosen by hand on tuning seeds 1000-1001 (solved at 210,944 / 215,040 env steps)
    iterations: 489
    batch_steps: 2048
    mu: 64
    capacity: 64
    gamma: 0.999
    hidden: [150, 150]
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
  gae:
    description: 'beyond the paper: per-step GAE credit, 19 epochs, b = 2048 on 16 copies, a 64-episode
      repository'
    source: best trial (10) of `torchrl-em tune --algo lem --env lunarlander --beyond-paper --trials 30
      --budget 500000 --seeds 1000` at T = 200
    iterations: 245
    batch_steps: 2048
    mu: 64
    capacity: 64
    gamma: 1.0
    hidden: [150, 150]
    num_envs: 16
    delta: 0.003415523241485134
    lr: 0.0008715336856386281
    epochs: 19
    lambda_init: 0.04778381441994374
    lambda_scale: returns
    return_transform: shift
    credit: gae
    gae_lambda: 0.9
    value_lr: 0.007712360106768204
    value_epochs: 10
pendulum:
  untuned:
    description: Table I's LunarLander settings on Pendulum (not tuned)
    source: not tuned
    batch_steps: 4000
    num_envs: 20
    return_transform: shift
hopper:
  trajectory:
    description: 'untuned: Table I''s LunarLander settings on Hopper (whole-trajectory returns, shifted),
      b = 8000, mu = 8, 64x64, 1M env steps (Hopper''s default until the GAE recipe replaced it)'
    source: not tuned; reporting seed 0 at 1M env steps 240 (benchmarks/results/hopper/runs.csv); tuning
      seeds 1000-1002 at 1.6M 343 / 343 / 333 (benchmarks/results/normalization/summary-lem-hopper.csv)
    iterations: 125
    batch_steps: 8000
    mu: 8
    hidden: [64, 64]
    return_transform: shift
halfcheetah:
  gae:
    description: 'beyond the paper: Hopper''s default recipe on HalfCheetah (per-step GAE credit with
      ranked advantages, a 32-episode repository, b = 2048 on 16 copies, 4 epochs x 16 minibatches,
      adaptive lambda start), 64x64 networks, 1M env steps'
    source: not tuned on this task; Hopper's default (torchrl_em/config/presets/lem.yaml)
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
  g99:
    description: 'beyond the paper: LEM''s former HalfCheetah default, the default with gamma 0.99 and GAE
      lambda 0.95'
    source: 'tuning seeds 1000-1002 at 1M env steps, last 100-episode means 3,405 / 4,076 / 3,707; reporting
      seeds 0-2: 4,182 / 4,399 / 4,669 (mean 4,417) (benchmarks/results/halfcheetah/runs.csv)'
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    num_envs: 16
    gamma: 0.99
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
bipedalwalker-continuous:
  recipe:
    description: 'beyond the paper: HalfCheetah''s former default (g99) on BipedalWalker''s native torques
      at gymnasium''s 1,600-step limit (per-step GAE credit with ranked advantages, a 32-episode repository,
      b = 2048 on 16 copies, 4 epochs x 16 minibatches, observations normalised, log-std started at -1),
      64x64 networks, gamma 0.99, 2M env steps'
    source: not tuned on this task; HalfCheetah's former default (g99 above)
    iterations: 977
    batch_steps: 2048
    mu: 32
    capacity: 32
    num_envs: 16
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
