# LEM / CBEM / TRPO through Hydra, composed with TorchRL's own collector and logger configs.
#   python examples/hydra/train.py                                  # LEM on CartPole
#   python examples/hydra/train.py trainer=cbem env=lunarlander-t200  # another trainer, task
#   python examples/hydra/train.py trainer.total_frames=8000 logger=tensorboard
defaults:
  - env: cartpole          # torchrl_em's tasks: cartpole | lunarlander | lunarlander-t200 | ...
  - collector: sync        # torchrl: CollectorConfig (torchrl.collectors.Collector)
  - logger: csv            # torchrl: csv | tensorboard | wandb
  - trainer: lem           # torchrl_em: lem | cbem | trpo
  - _self_

env:
  num_envs: 8
  seed: 0                  # max_steps (T): the task's limit unless set here

collector:
  create_env_fn: ${env}
  frames_per_batch: 800    # b, steps per batch (Table I: 800 CartPole, 8000 otherwise)
  total_frames: -1         # the trainer counts the budget
  auto_register_policy_transforms: false
  _partial_: true          # the trainer hands it the policy it trains

logger:
  exp_name: ${hydra:runtime.choices.trainer}-${hydra:runtime.choices.env}
  log_dir: logs

trainer:
  env: ${env}
  collector: ${collector}
  logger: ${logger}
  total_frames: 24000      # max_steps (T) is read from the env's time limit
  mu: 20                   # episodes per update (Table I: 20 CartPole, 160 otherwise)
  seed: 0
