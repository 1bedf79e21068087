# The executable preset on the obstacle-free scene, at the CPU budget of open_cpu.yaml: the env's
# task is the executable arrival (1 cm, 0.01 rad, at rest), the Butterworth filter is on (wind-up
# fixed, its state observed), the fine-positioning servo finishes each approach and the tolerance
# curriculum starts from 5 cm / 0.5 rad / 1 rad/s. The ablation in experiments/README.md starts here.
# td3x train --config experiments/configs/open_executable_cpu.yaml
scene: open
mode: kinematic
preset: executable
checkpoint_every: 10
train:
  num_envs: 32
  total_env_steps: 48000
  steps_per_epoch: 20
  prefill_env_steps: 2048
  updates_per_step: 8
  batch_size: 256
  buffer_capacity: 100000
  actor_hidden: [128, 128]
  critic_hidden: [128, 128]
  eval_every: 5
  eval_envs: 64
hparams:
  critic_lr: 0.001
env:
  pool_size: 256
reward:
  max_steps_one_episode: 100
