# Experimental CBEM presets (not in the package): the variants behind the published
# results that are not a recommendation. Load them with `torchrl-em train --preset-file
# benchmarks/configs/cbem.yaml --preset NAME`. Same format as torchrl_em/config/presets/.
cartpole:
  b200:
    description: b = 200, delta 3e-3 (4x smaller batches and a 30x larger trust region than Table I)
    source: tuned by hand on seeds 0-4
    iterations: 400
    batch_steps: 200
    delta: 0.003
  mu5:
    description: the default with 5 trajectories per update instead of 10 (the recommended preset until
      tuning seeds showed it stalls more often)
    source: 'best trial (26) of `torchrl-em tune --algo cbem --env cartpole --trials 30 --budget 50000
      --seeds 1000,1001,1002,1003`, then 3/5 further tuning seeds 1004-1008; fresh seeds 300-359: 50/60
      solved, median 0.754x PPO default''s env steps; 400-429: 20/30 (benchmarks/results/cartpole/runs.csv)'
    iterations: 521
    batch_steps: 96
    mu: 5
    capacity: 5
    gamma: 1.0
    num_envs: 4
    delta: 0.0035246790509054736
    fisher_damping: 3.19345059410383
    noise: 7.4065655697871176
  optuna-2seeds:
    description: b = 192, delta 3e-3
    source: best trial (3) of `torchrl-em tune --algo cbem --env cartpole --trials 20 --budget 50000 --seeds
      1000,1001`, stopped after 5 trials
    iterations: 261
    batch_steps: 192
    capacity: 20
    delta: 0.003
lunarlander:
  gae-rank:
    description: 'the default with the policy''s 150x150 critic and a float64 Gram matrix: about 1.75x
      the update cost'
    source: chosen by hand on tuning seeds 1000-1002 (solved at 262,144 / 258,048 / 362,496 env steps)
    iterations: 489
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
lunarlander-t200:
  optuna:
    description: b = 2048 on 32 copies, mu 40 of 80, delta 4.1e-4, fisher_damping 4.9, noise 2.8, gamma
      0.995
    source: best trial (14) of `torchrl-em tune --algo cbem --env lunarlander --trials 16 --budget 500000
      --seeds 1000` at T = 200
    iterations: 245
    batch_steps: 2048
    mu: 40
    capacity: 80
    gamma: 0.995
    hidden: [150, 150]
    num_envs: 32
    delta: 0.0004092415931299571
    fisher_damping: 4.894011343514495
    noise: 2.7635622528784283
hopper:
  recipe:
    description: 'beyond the paper: LunarLander''s default (the quadrature over 25-step segments valued
      by ranked GAE advantages, a 32-episode repository, b = 2048 on 16 copies) with LEM''s Hopper networks
      (64x64), gamma 0.99, GAE lambda 0.95 and TRPO''s usual MuJoCo trust region, delta 0.01; 1M env steps'
    source: 'not tuned: a probe on tuning seed 1000 (benchmarks/results/hopper/runs.csv)'
    iterations: 489
    batch_steps: 2048
    mu: 32
    capacity: 32
    num_envs: 16
    hidden: [64, 64]
    delta: 0.01
    fisher_damping: 4.894011343514495
    noise: 2.7635622528784283
    hessian_subsample: 4
    credit: gae
    segment_length: 25
    return_transform: rank
    gae_lambda: 0.95
    value_lr: 0.0077
    value_epochs: 10
    value_hidden: [64, 64]
    gram_precision: float32
