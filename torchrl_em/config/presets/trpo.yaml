# TRPO presets, keyed by task: `paper` (Table I, only on the paper's tasks), `default`
# (the recommended one) and few others. Each has a description and the source of its
# evidence; every other key is a setting of torchrl_em.config.schema (TrainConfig or
# TRPOConfig), overriding its default. `base` names a preset of the same task it starts from.
cartpole:
  paper:
    description: 'Table I: b = 800, mu = 20, hidden 32x32, 200 iterations; delta 0.001'
    source: the paper, Table I
    capacity: 20
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
lunarlander:
  default:
    description: b = 8192, the latest 16 episodes (mu = capacity = 16), delta 1e-2, gamma 0.999, on the
      T = 200 study's critic settings
    source: chosen by hand on tuning seeds 1000-1002 (seed 1000 solved at 401,408 env steps; 100-episode
      means 122 / 188 at 1M on 1001 / 1002); reporting seeds in benchmarks/results/lunarlander/runs.csv
    iterations: 123
    batch_steps: 8192
    mu: 16
    capacity: 16
    gamma: 0.999
    hidden: [150, 150]
    num_envs: 16
    delta: 0.01
    gae_lambda: 0.99
    value_lr: 0.009478675948634677
    value_epochs: 3
lunarlander-t200:
  paper:
    description: 'Table I: b = 8000, mu = 60, hidden 150x150, 2000 iterations; delta 0.001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 60
    capacity: 60
    hidden: [150, 150]
    num_envs: 64
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
bipedalwalker-t200:
  paper:
    description: 'Table I: b = 8000, mu = 60, hidden 150x150, 2000 iterations; delta 0.001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 60
    capacity: 60
    hidden: [150, 150]
    num_envs: 64
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
pendulum:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    batch_steps: 4000
    capacity: 20
    num_envs: 20
lunarlander-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 60
    capacity: 60
    hidden: [150, 150]
    num_envs: 64
bipedalwalker-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 60
    capacity: 60
    hidden: [150, 150]
    num_envs: 64
hopper:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 125
    batch_steps: 8000
    mu: 8
    capacity: 8
    hidden: [64, 64]
halfcheetah:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 125
    batch_steps: 8000
    mu: 8
    capacity: 8
    hidden: [64, 64]
