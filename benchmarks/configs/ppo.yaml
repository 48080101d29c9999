# Experimental PPO presets (not in the package): the variants behind the published
# results that are not a recommendation. Load them with `torchrl-em train --preset-file
# benchmarks/configs/ppo.yaml --preset NAME`. Same format as torchrl_em/config/presets/.
pendulum:
  untuned:
    description: Table I's LunarLander PPO settings on Pendulum (not tuned)
    source: not tuned
    batch_steps: 4000
    num_envs: 20
    lr: 0.001
    minibatch_size: 500
lunarlander-continuous-t200:
  untuned:
    description: Table I's LunarLander PPO settings (not tuned)
    source: not tuned
    iterations: 2000
    batch_steps: 8000
    mu: 160
    hidden: [150, 150]
    num_envs: 64
    lr: 0.001
    minibatch_size: 500
