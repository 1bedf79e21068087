# The comparison under the executable criterion on the obstacle-free scene, on a CPU: td3x loaded
# from runs of open_executable_long_cpu.yaml (one seed each; the settings below are those runs', so
# td3x_unshielded rolls them out in the same env with the shield off) against the geometric planners
# on the same problems. About 3 min on 2 cores once the two runs exist (13-15 min each to train):
#   td3x train --config experiments/configs/open_executable_long_cpu.yaml --seed S --out /tmp/long_S
#   python experiments/compare.py --config experiments/configs/compare_executable_open_cpu.yaml \
#     --td3x-runs /tmp/long_0/policy_best.msgpack /tmp/long_1/policy_best.msgpack --out /tmp/cmp_open
# Every planner is scored by the one scorer: executable first (1 cm, 0.01 rad, at rest), eq. 17
# beside it; td3x keeps its preset's filter, jerk limit and fine positioning, the geometric planners
# none (their trajectories are the retimed or taught moves themselves).
scene: open
mode: kinematic
num_problems: 128
problem_seed: 9137
seeds: 2
planners: [td3x, td3x_unshielded, rrt, teaching, teaching_ruckig, td3x_toppra]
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
rrt:
  time_limit_s: 2.0
teaching:
  random_tries: 64
path_stride: 5
