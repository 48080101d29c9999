# PPO presets, keyed by task: `paper` (Table I, only on the paper's tasks), `default`
# (the recommended one) and few others. Each has a description and the source of its
# evidence; every other key is a setting of torchrl_em.config.schema (TrainConfig or
# PPOConfig), overriding its default. `base` names a preset of the same task it starts from.
cartpole:
  paper:
    description: 'Table I: b = 800, mu = 20, hidden 32x32, 200 iterations; lr 0.001'
    source: the paper, Table I
    lr: 0.001
    minibatch_size: 200
  default:
    description: 'rl-baselines3-zoo''s CartPole-v1 settings: 8 copies x 32 steps, 20 epochs of one 256-step
      minibatch, lambda 0.8, gamma 0.98, lr 1e-3 annealed, 64x64'
    source: rl-baselines3-zoo hyperparams/ppo.yml (CartPole-v1), translated to TorchRL (only lr is annealed)
    iterations: 390
    batch_steps: 256
    gamma: 0.98
    hidden: [64, 64]
    lr: 0.001
    anneal_lr: true
    gae_lambda: 0.8
    epochs: 20
    minibatch_size: 256
lunarlander:
  default:
    description: 'rl-baselines3-zoo''s LunarLander settings: 16 copies x 1024 steps, 4 epochs of 64, lambda
      0.98, gamma 0.999, entropy 0.01, 64x64, 1M env steps'
    source: rl-baselines3-zoo hyperparams/ppo.yml (LunarLander), translated to TorchRL
    iterations: 61
    batch_steps: 16384
    mu: 160
    gamma: 0.999
    hidden: [64, 64]
    num_envs: 16
    gae_lambda: 0.98
    epochs: 4
    entropy_coeff: 0.01
lunarlander-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; lr 0.001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    lr: 0.001
    minibatch_size: 500
  default:
    description: rl-baselines3-zoo's LunarLander settings (as on lunarlander) at T = 200
    source: rl-baselines3-zoo hyperparams/ppo.yml (LunarLander), translated to TorchRL
    iterations: 61
    batch_steps: 16384
    mu: 160
    gamma: 0.999
    hidden: [64, 64]
    num_envs: 16
    gae_lambda: 0.98
    epochs: 4
    entropy_coeff: 0.01
bipedalwalker-t200:
  paper:
    description: 'Table I: b = 8000, mu = 160, hidden 150x150, 2000 iterations; lr 0.001'
    source: the paper, Table I
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    lr: 0.001
    minibatch_size: 500
  default:
    description: Table I's settings (no preset tuned for this task)
    source: the paper, Table I
    base: paper
pendulum:
  default:
    description: 'rl-baselines3-zoo''s Pendulum-v1 settings: 4 copies x 1024 steps, 10 epochs of 64, lambda
      0.95, gamma 0.9, lr 1e-3 (plain TanhNormal, no gSDE)'
    source: rl-baselines3-zoo hyperparams/ppo.yml (Pendulum-v1, marked Tuned there), translated to TorchRL
    iterations: 49
    batch_steps: 4096
    gamma: 0.9
    hidden: [64, 64]
    num_envs: 4
    lr: 0.001
lunarlander-continuous-t200:
  default:
    description: rl-baselines3-zoo's LunarLander settings (as on lunarlander) at T = 200
    source: rl-baselines3-zoo hyperparams/ppo.yml (LunarLander), translated to TorchRL
    iterations: 61
    batch_steps: 16384
    mu: 160
    gamma: 0.999
    hidden: [64, 64]
    num_envs: 16
    gae_lambda: 0.98
    epochs: 4
    entropy_coeff: 0.01
bipedalwalker-continuous-t200:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    lr: 0.001
    minibatch_size: 500
hopper:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 125
    batch_steps: 8000
    mu: 8
    hidden: [64, 64]
    lr: 0.001
    minibatch_size: 500
halfcheetah:
  default:
    description: 'untuned (beyond the paper): Table I''s LunarLander settings on this task'
    source: not tuned
    iterations: 125
    batch_steps: 8000
    mu: 8
    hidden: [64, 64]
    lr: 0.001
    minibatch_size: 500
