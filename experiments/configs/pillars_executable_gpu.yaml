# The executable preset on the pillars scene, at the GPU scale of shelf_gpu.yaml (one H100/H200): the env's
# task is the executable arrival (1 cm, 0.01 rad, at rest <= 0.05 rad/s), the Butterworth filter is
# on (wind-up fixed, its state observed), the fine-positioning servo finishes each approach, and the
# tolerance curriculum starts from 5 cm / 0.5 rad / 1 rad/s.
# td3x train --config experiments/configs/pillars_executable_gpu.yaml --out runs/pillars-executable
scene: pillars
mode: kinematic
preset: executable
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
  noise_decay_steps: 20000000
  per_beta_anneal_steps: 20000000
env:
  pool_size: 16384
  # Half the training starts backed out 0.15-0.35 m from their target along the tool axis (the
  # reverse curriculum of EnvConfig.start_curriculum); evaluation uses the scene's own starts.
  start_curriculum: 0.5
reward:
  # The crash penalty of shelf_gpu.yaml (see there).
  collision_penalty: 100
