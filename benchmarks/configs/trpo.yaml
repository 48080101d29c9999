# Experimental TRPO presets (not in the package): the variants behind the published
# results that are not a recommendation. Load them with `torchrl-em train --preset-file
# benchmarks/configs/trpo.yaml --preset NAME`. Same format as torchrl_em/config/presets/.
lunarlander-t200:
  optuna:
    description: b = 2048 on 16 copies, the latest 40 episodes, delta 2.3e-3, gamma 0.999, lambda 0.99
    source: best trial (2) of `torchrl-em tune --algo trpo --env lunarlander --trials 12 --budget 500000
      --seeds 1000` at T = 200, stopped after 5 trials
    iterations: 245
    batch_steps: 2048
    mu: 40
    capacity: 40
    gamma: 0.999
    hidden: [150, 150]
    num_envs: 16
    delta: 0.0022773703426773417
    gae_lambda: 0.99
    value_lr: 0.009478675948634677
    value_epochs: 3
