# The comparison at CPU scale (a few minutes on 2 cores): 8 shelf problems, 2 seeds, a few thousand
# training steps per learner. Too little training for the learners to solve much; this checks the
# pipeline end to end. The real comparison is compare_gpu.yaml.
#   python experiments/compare.py --config experiments/configs/compare_cpu.yaml --out /tmp/cmp
scene: shelf
mode: kinematic
num_problems: 8
problem_seed: 0
seeds: 2
# brax compiles SAC and PPO afresh for every seed (about a minute each here): one seed each on CPU.
brax_seeds: 1
planners: [td3x, td3, sac, ppo, rrt, teaching, teaching_ruckig, td3x_toppra]
# Shared by td3x (preset paper) and TD3 (preset vanilla); the presets set noise, PER and filter.
train:
  num_envs: 16
  total_env_steps: 4096
  steps_per_epoch: 16
  prefill_env_steps: 512
  updates_per_step: 2
  batch_size: 128
  buffer_capacity: 8192
  actor_hidden: [64, 64]
  critic_hidden: [64, 64]
  eval_every: 4
  eval_envs: 16
env:
  pool_size: 128
  # The Butterworth filter off for both TD3 variants, as in open_cpu.yaml and shelf_gpu.yaml.
  filter_order: 0
reward:
  # Loose tolerances (position within 5 cm, orientation free) and short episodes, as in
  # open_cpu.yaml; every planner is scored under these same settings.
  r_T: 0.05
  theta_T: 3.2
  max_steps_one_episode: 60
sac:
  num_timesteps: 4096
  num_envs: 16
  batch_size: 128
  hidden_layer_sizes: [64, 64]
  min_replay_size: 512
  max_replay_size: 8192
  num_evals: 2
  num_eval_envs: 16
ppo:
  num_timesteps: 4096
  num_envs: 16
  batch_size: 16
  num_minibatches: 4
  unroll_length: 8
  num_updates_per_batch: 2
  policy_hidden_layer_sizes: [64, 64]
  value_hidden_layer_sizes: [64, 64]
  num_evals: 2
  num_eval_envs: 16
rrt:
  time_limit_s: 2.0
teaching:
  random_tries: 64
path_stride: 5
