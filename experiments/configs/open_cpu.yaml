# A quick CPU run on the obstacle-free scene (a few minutes on 2 cores): position reaching with a
# loose tolerance, small networks, few envs. The paper preset with its Butterworth filter off: at
# this budget the filter hurts (0.2-0.33 success at 100k steps against 0.8 at 53k without it),
# because the filter's state is not part of the eq. 1 observation, so the agent cannot see its lag.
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
  filter_order: 0
reward:
  r_T: 0.05
  theta_T: 3.2
  max_steps_one_episode: 100
