# REINFORCE presets, keyed by task: `paper` (Table I, only on the paper's tasks), `default`
# (the recommended one) and few others. Each has a description and the source of its
# evidence; every other key is a setting of torchrl_em.config.schema (TrainConfig or
# ReinforceConfig), overriding its default. `base` names a preset of the same task it starts from.
cartpole:
  paper:
    description: 'Table I: b = 800, mu = 20, hidden 32x32, 200 iterations; lr 0.001'
    source: the paper, Table I
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
lunarlander-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; lr 0.001'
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
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; lr 0.001'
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
