# The paper's hyperparameter search (its genetic algorithm over the improved TD3), on the shelf
# scene, sized for one H100/H200: 32 members of 256 envs train side by side (vmapped).
#   td3x sweep --space experiments/spaces/paper.yaml --population 32 --generations 10 \
#       --scene shelf --out sweeps/paper-shelf
# Then train the winner at full budget: td3x train --config sweeps/paper-shelf/best.yaml
# (raise its train.total_env_steps, num_envs... first: best.yaml keeps this file's budget).
#
# The top-level keys are the base run, in the format of a `td3x train --config` file (see
# experiments/configs/shelf_gpu.yaml); every member starts from it. `space` lists what is searched.
#
# Learning rates, gamma, tau, exploration and target noise, PER exponents, the reward's weights
# and the Butterworth cutoff are vmappable: any range costs nothing extra (members differing only
# in them train as one program). Other `env`, `reward` and `train` entries are compiled in
# (network widths change array shapes): each distinct combination is a separate compiled group,
# trained one after another. Keep them to a few discrete choices (here 2 groups).
scene: shelf
mode: kinematic
preset: paper
train:
  num_envs: 256
  total_env_steps: 2000000
  steps_per_epoch: 100
  prefill_env_steps: 51200
  updates_per_step: 4
  batch_size: 2048
  buffer_capacity: 1000000
  actor_hidden: [256, 256]
  critic_hidden: [256, 256]
  eval_every: 25
  eval_envs: 256
hparams:
  actor_lr: 0.0003
  critic_lr: 0.001
  gamma: 0.98
env:
  pool_size: 8192
  pool_seed: 0
  filter_order: 2
reward:
  # The shelf GPU recipe's task (experiments/configs/shelf_gpu.yaml): position within 5 cm, a crash
  # penalty above the approach reward (with the paper's 100, policies learned to hit the shelf).
  r_T: 0.05
  theta_T: 3.1416
  collision_penalty: 1000

# Fitness: success rate, then mean execution time of the successes, of the deterministic policy
# on problems of another pool (seed 1), the same 512 episodes for every member.
heldout:
  # Fitness counts successes of the base run's loose task (5 cm, orientation free, speed free):
  # few of these runs arrive executably (1 cm, 0.01 rad, at rest), the default criterion.
  criterion: task
  episodes: 512
  pool_seed: 1
  pool_size: 2048
  key_seed: 0

ga:
  selection: tournament
  tournament_size: 3
  crossover_rate: 0.9
  blend_alpha: 0.5
  mutation_rate: 0.2
  mutation_scale: 0.1
  elites: 2

space:
  hparams:
    actor_lr: {low: 1.0e-5, high: 1.0e-3, log: true}
    critic_lr: {low: 1.0e-4, high: 3.0e-3, log: true}
    gamma: {low: 0.95, high: 0.995}
    tau: {low: 1.0e-3, high: 2.0e-2, log: true}
    noise_start: {low: 0.1, high: 0.5}
    noise_floor: {low: 0.01, high: 0.1, log: true}
    noise_decay_steps: {low: 2.0e+5, high: 2.0e+6, log: true}
    target_noise: {low: 0.05, high: 0.4}
    target_noise_clip: {low: 0.2, high: 0.6}
    per_alpha: {low: 0.3, high: 0.9}
    per_beta0: {low: 0.2, high: 0.7}
  env:
    filter_cutoff_hz: {low: 1.5, high: 5.0}
  reward:
    w_a: {low: 300.0, high: 900.0, log: true}
  train:
    critic_hidden: {choices: [[256, 256], [512, 512]]}
