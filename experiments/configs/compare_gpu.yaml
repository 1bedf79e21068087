# The comparison at GPU scale (one H100/H200), after shelf_gpu.yaml's recipe but smaller, since one
# device command holds both scenes (see experiments/gpu_compare.sh, which sets the scene and the
# training budget). Env and reward as shelf_gpu.yaml, the recipe that learned the shelf on an H200
# (start curriculum 0.5 for every learner's training, collision penalty 100; tolerances 5 cm and
# orientation not required, where the paper's are 0.01 m and 0.01 rad).
#   python experiments/compare.py --config experiments/configs/compare_gpu.yaml --scene pillars \
#     --train-minutes 1 --out out/pillars
scene: shelf
mode: kinematic
num_problems: 32
problem_seed: 0
seeds: 3
# brax compiles SAC and PPO afresh for each seed; one seed each keeps both scenes in one command.
brax_seeds: 1
planners: [td3x, td3, sac, ppo, rrt, teaching, teaching_ruckig, td3x_toppra]
# Shared by td3x (preset paper) and TD3 (preset vanilla), S = 3 seeds vmapped in one program.
train:
  num_envs: 2048
  total_env_steps: 20000000
  steps_per_epoch: 50
  prefill_env_steps: 200000
  updates_per_step: 8
  batch_size: 8192
  buffer_capacity: 1000000
  actor_hidden: [256, 256]
  critic_hidden: [512, 512]
  eval_every: 25
  eval_envs: 256
  memory_budget_gb: 40
hparams:
  actor_lr: 0.0003
  critic_lr: 0.001
  gamma: 0.98
env:
  pool_size: 16384
  # Filter off for both TD3 variants, as in shelf_gpu.yaml.
  filter_order: 0
  start_curriculum: 0.5
reward:
  r_T: 0.05
  theta_T: 3.1416
  collision_penalty: 100
# Seconds of training per TD3 variant after its compile; gpu_compare.sh sets it from MINUTES.
train_time_limit_s: 120
# SAC and PPO get about td3x's env steps in 75 s (8.5M on an H100). SAC with td3x's envs, batch,
# updates per step, prefill and buffer: brax SAC ran about 195k env steps/s at these sizes on an
# H100 (benchmarks/RESULTS.md), so about 45 s plus its compile. The shelf table in
# experiments/README.md was made with the earlier budgets (SAC 500k steps at 512 envs, UTD 4,
# batch 1024; PPO 3M), under which neither learned the shelf; SAC learns `open` on a CPU
# (experiments/tools/sac_open_probe.py: 0.89 at 120k steps).
sac:
  num_timesteps: 8000000
  num_envs: 2048
  batch_size: 8192
  grad_updates_per_step: 8
  hidden_layer_sizes: [256, 256]
  min_replay_size: 200000
  max_replay_size: 1000000
  discounting: 0.98
  num_evals: 5
  num_eval_envs: 256
ppo:
  num_timesteps: 8000000
  num_envs: 1024
  batch_size: 256
  num_minibatches: 16
  unroll_length: 20
  num_updates_per_batch: 4
  discounting: 0.98
  num_evals: 5
  num_eval_envs: 256
rrt:
  time_limit_s: 2.0
teaching:
  random_tries: 256
path_stride: 5
