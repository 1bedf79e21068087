# A quick CPU run on the obstacle-free scene (a few minutes on 2 cores): position reaching with a
# loose tolerance, small networks, few envs.
# td3x train --config experiments/configs/open_cpu.yaml
scene: open
mode: kinematic
preset: paper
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
  r_T: 0.05
  theta_T: 3.2
  max_steps_one_episode: 100
