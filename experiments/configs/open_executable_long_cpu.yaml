# The executable preset on the obstacle-free scene, long enough to learn on a CPU: the settings of
# tests/test_train.py's executable test at 600,000 env steps (about 12 min on 2 cores). Measured with
# experiments/tools/arm_seed_budget.py 600000 preset=executable: final executable rates 0.953, 0.289,
# 0.672 and 0.945 for seeds 0-3 with the preset's former proportional servo (experiments/README.md,
# "The executable preset's levers"); seed 0 with today's time-optimal servo: 0.992 on 512 held-out
# problems, shield on (experiments/README.md, "... with its time-optimal servo").
# td3x train --config experiments/configs/open_executable_long_cpu.yaml
scene: open
mode: kinematic
preset: executable
checkpoint_every: 50
train:
  num_envs: 32
  total_env_steps: 600000
  steps_per_epoch: 20
  prefill_env_steps: 2048
  updates_per_step: 4
  batch_size: 256
  buffer_capacity: 600640
  actor_hidden: [128, 128]
  critic_hidden: [128, 128]
  eval_every: 50
  eval_envs: 128
hparams:
  actor_lr: 0.0003
  critic_lr: 0.001
env:
  pool_size: 256
reward:
  max_steps_one_episode: 100
