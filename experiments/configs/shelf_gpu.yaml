# The GPU recipe for the shelf scene (one H100/H200): thousands of envs, large batches, UTD 8.
# td3x train --config experiments/configs/shelf_gpu.yaml --out runs/shelf-gpu
scene: shelf
mode: kinematic
preset: paper
checkpoint_every: 25
train:
  num_envs: 2048
  total_env_steps: 40000000
  steps_per_epoch: 100
  prefill_env_steps: 200000
  updates_per_step: 8
  batch_size: 8192
  buffer_capacity: 4000000
  actor_hidden: [256, 256]
  critic_hidden: [512, 512]
  eval_every: 25
  eval_envs: 1024
  memory_budget_gb: 40
hparams:
  actor_lr: 0.0003
  critic_lr: 0.001
  gamma: 0.98
env:
  pool_size: 65536
  # The paper's Butterworth filter is off here: its state is not in the eq. 1 observation and on the
  # arm it slowed learning sharply in CPU trials (see open_cpu.yaml).
  filter_order: 0
reward:
  # Tolerances of this recipe (the paper's are 0.01 m and 0.01 rad).
  r_T: 0.02
  theta_T: 0.1
