# The comparison under the executable criterion (issue 31) at GPU scale (one H100/H200), one scene
# per device call with experiments/gpu_compare.sh (it sets the scene and the training budget):
#   CONFIG=experiments/configs/compare_executable_gpu.yaml \
#     PLANNERS="td3x td3x_unshielded td3x_paper td3 sac ppo" MINUTES=9 SCENES=shelf \
#     OUT=$OUT bash experiments/gpu_compare.sh
# then the geometric planners on a CPU, on the same problems:
#   python experiments/compare.py --config experiments/configs/compare_executable_gpu.yaml \
#     --scene shelf --reuse <returned>/shelf --out /tmp/cmp_shelf
# Every learner keeps its preset's task and filter: td3x the executable preset (1 cm, 0.01 rad, at
# rest; filter on, jerk limit, fine positioning; scored with the shield on, and again off as
# td3x_unshielded), td3x_paper the paper's method as printed (filter on, eq. 1 observation,
# 1 cm / 0.01 rad), TD3 the vanilla preset; SAC and PPO train in td3x's env. So this file sets no
# filter and no tolerance: the shared overrides below are the scale, the shelf recipe's start
# curriculum and crash penalty (shelf_gpu.yaml) alone. Every planner is scored by the one scorer,
# executable criterion first, the paper's eq. 17 beside it.
scene: shelf
mode: kinematic
num_problems: 64
problem_seed: 0
seeds: 3
brax_seeds: 3
planners: [td3x, td3x_unshielded, td3x_paper, td3, sac, ppo, rrt, teaching, teaching_ruckig, td3x_toppra]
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
  start_curriculum: 0.5
  # td3x is scored with the shield (eval_shield) and its slide, as its held-out runs are
  # (experiments/README.md, "The slide at scale"); the other learners run no shield, so it is theirs
  # to ignore.
  shield_slide: true
# td3x_servo (ServoConfig fields) would change its training too, where the clear-way check of
# the held-out runs would cost about a shield's check per env step: so td3x keeps its preset's servo.
reward:
  collision_penalty: 100
train_time_limit_s: 120
# SAC and PPO at about td3x's env steps (compare_gpu.yaml has the reasoning behind these sizes).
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
