# Best of sweep '/root/out/sweep' (ga), first measured in gen_0002.json:
# held-out success rate 0.9629, execution time 1.413 s (512 episodes, pool_seed 1).
# base configuration: held-out success 0.8438, execution time 1.279 s; best beats it by +0.1191 success rate (execution time +0.134 s).
# td3x train --config experiments/results/sweep_shelf_h100/best.yaml   (the sweep ran in /root/out/sweep on the GPU host)
scene: shelf
mode: kinematic
preset: paper
checkpoint_every: 25
train:
  num_envs: 256
  total_env_steps: 3046400
  steps_per_epoch: 100
  prefill_env_steps: 25600
  updates_per_step: 4
  batch_size: 2048
  buffer_capacity: 1000000
  policy_delay: 2
  actor_hidden:
  - 256
  - 256
  critic_hidden:
  - 512
  - 512
  activation: relu
  normalize_obs: true
  prioritized: true
  noise_schedule: linear
  per_env_noise: false
  eval_every: 25
  eval_envs: 256
  eval_steps: 200
  memory_budget_gb: 40
  seed: 0
hparams:
  actor_lr: 0.0001231
  critic_lr: 0.002491
  gamma: 0.9823
  tau: 0.004588
  target_noise: 0.07231
  target_noise_clip: 0.5702
  weight_decay: 0.0
  noise_start: 0.2025
  noise_floor: 0.0954
  noise_decay_steps: 1540000.0
  noise_low: 0.001
  noise_high: 0.4
  per_alpha: 0.5581
  per_beta0: 0.3516
  per_eps: 1.0e-06
  per_beta_anneal_steps: 1523200.0
env:
  filter_order: 0
  pool_size: 8192
  pool_seed: 0
  start_curriculum: 0.5
reward:
  r_T: 0.05
  theta_T: 3.1416
  collision_penalty: 100
