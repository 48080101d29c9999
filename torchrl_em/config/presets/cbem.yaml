# CBEM presets, keyed by task: `paper` (Table I, only on the paper's tasks), `default`
# (the recommended one) and few others. Each has a description and the source of its
# evidence; every other key is a setting of torchrl_em.config.schema (TrainConfig or
# CBEMConfig), overriding its default. `base` names a preset of the same task it starts from.
cartpole:
  paper:
    description: 'Table I: b = 800, mu = 20, hidden 32x32, 200 iterations; delta 0.0001'
    source: the paper, Table I
  default:
    description: 'b = 96 on 4 copies, a 10-episode repository, delta 3.5e-3, fisher_damping 3.2, noise 7.4,
      undiscounted returns, 100k env steps (PPO default''s budget); beyond the paper: the policy mixed with
      the uniform one (eps 0.05) until the 100-episode mean reaches 185'
    source: 'the best trial (26) of `torchrl-em tune --algo cbem --env cartpole --trials 30 --budget 50000
      --seeds 1000,1001,1002,1003` with 10 trajectories per update instead of its 5 (tuning seeds 1000-1023
      22/24 solved against 17/24, 2000-2029 26/30 against 21/30), its budget doubled to 100k (2000-2029:
      28/30), then the uniform mixture eps 0.05 lifted at a 100-episode mean of 185: tuning seeds
      2000-2029 30/30 against 28/30 (median of the solved 33,744 against 29,376 env steps), 2030-2059 30/30
      against 25/30 (30,288 against 27,360); without the lift (eps 0.05 throughout) 28/30, lifted at 190
      29/30, at 170 28/30, eps 0.1 lifted at 180 29/30, with delta 5e-3 28/30. The former default is
      variant nofloor. Reporting seeds 500-559: 55/60 solved (nofloor 54/60, PPO default 60/60), median
      30,768 env steps, 0.87x PPO default''s on the same seeds (benchmarks/results/cartpole/runs.csv,
      benchmarks/results/cbem-stalls)'
    iterations: 1042
    batch_steps: 96
    mu: 10
    capacity: 10
    gamma: 1.0
    num_envs: 4
    delta: 0.0035246790509054736
    fisher_damping: 3.19345059410383
    noise: 7.4065655697871176
    action_epsilon: 0.05
    action_epsilon_until: 185.0
lunarlander:
  default:
    description: 'beyond the paper: the quadrature over 25-step segments valued by ranked GAE advantages,
      a 32-episode repository, delta 1e-3, a 64x64 critic, float32 Gram matrix, 2M env steps'
    source: 'chosen by hand on tuning seeds 1000-1005, 6/6 solved within 1M env steps; tuning seed 1006, unsolved
      at 1M, solved at 1,177,600 with 2M, so the budget is 2M (PPO default''s is 1M). At 1M (variant 1M),
      reporting seeds 0-11: 11/12 solved with sync and 11/12 with async collection, medians 391,168 / 434,176
      env steps. At 2M, fresh reporting seeds 800-809: 8/10 solved (6/10 within 1M), median 729,088, PPO
      default 6/10, median 925,696 (benchmarks/results/lunarlander/runs.csv)'
    iterations: 977
    batch_steps: 2048
    mu: 32
    capacity: 32
    gamma: 0.999
    hidden: [150, 150]
    num_envs: 16
    delta: 0.001
    fisher_damping: 4.894011343514495
    noise: 2.7635622528784283
    hessian_subsample: 4
    credit: gae
    segment_length: 25
    return_transform: rank
    value_lr: 0.0077
    value_epochs: 10
    value_hidden: [64, 64]
    gram_precision: float32
lunarlander-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; delta 0.0001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
bipedalwalker-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; delta 0.0001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
  default:
    description: 'CBEM''s LunarLander recipe: 25-step segments valued by ranked GAE advantages, a 32-episode
      repository, delta 3e-3, b = 2048 on 16 copies, 64x64 networks, 2M env steps'
    source: 'an in-sample probe on tuning seed 1000 (40.8 at 2M, delta 3e-3 of 1e-3 / 3e-3 / 1e-2), not
      a study; then 64x64 networks instead of 150x150 on tuning seeds 1000 / 1001 / 1002 at 2M, each pair
      side by side: last 100-episode means 41 / 34 / 38 against 32 / 39 / -82, update 1.7-2.5x cheaper;
      reporting seeds 0-2 at 2M (commit b7e49bf): -82 / 33 / 38; the 150x150 recipe (variant h150) 26 / 0
      / 29, PPO paper 66 / 71 / 77 (benchmarks/results/bipedalwalker-t200/runs.csv)'
    iterations: 977
    batch_steps: 2048
    mu: 32
    capacity: 32
    hidden: [64, 64]
    num_envs: 16
    delta: 0.003
    fisher_damping: 4.894011343514495
    noise: 2.7635622528784283
    hessian_subsample: 4
    credit: gae
    segment_length: 25
    return_transform: rank
    gae_lambda: 0.9
    value_lr: 0.0077
    value_epochs: 10
pendulum:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    batch_steps: 4000
    num_envs: 20
lunarlander-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
bipedalwalker-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
hopper:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 125
    batch_steps: 8000
    mu: 8
    hidden: [64, 64]
halfcheetah:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 125
    batch_steps: 8000
    mu: 8
    hidden: [64, 64]
