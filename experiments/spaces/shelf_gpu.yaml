# A GA over the shelf GPU recipe (experiments/configs/shelf_gpu.yaml, the run that learned the
# shelf), sized for one H100/H200 in about 7 minutes, with the recipe itself measured beside it:
#   td3x sweep --space experiments/spaces/shelf_gpu.yaml --population 8 --generations 3 \
#       --seeds-per-member 2 --out sweeps/shelf-gpu
# Generation 0's member 0 is the base run below (the recipe, downsized), trained with the same two
# seeds and scored on the same held-out problems as every other member: the console's last lines,
# best.yaml's header, results.csv's `base` column and fitness.png's dashed line say by how much
# the best beats it (`--no-base` leaves it out). Then train the winner and the base at full
# budget: td3x train --config sweeps/shelf-gpu/best.yaml (raise train.total_env_steps first).
#
# Budget (per member run: 256 envs, 100 steps per epoch = 25,600 env steps per epoch):
#   total_env_steps = 25,600 prefill + 118 epochs x 25,600 = 3,046,400 env steps, 5 evaluations
#   (eval_every 25 and the last), 118 x 100 x 4 = 47,200 updates of batch 2048 (UTD 4: 32 sampled
#   transitions per env step, the recipe's 8 x 8192 / 2048).
#   Each generation trains 16 runs side by side (8 members x 2 seeds; from generation 1 the 2
#   elites are not trained again and the 6 x 2 = 12 new runs are padded to the same width 16, so
#   one compiled program serves all three generations): 16 x 3.05M = 48.7M env steps.
#   Measured (benchmarks/RESULTS.md, sweep throughput, H100): populations of these members train
#   at 400k (P = 8) to 545k (P = 32) env steps/s, so a generation takes about 110 s and 3
#   generations about 5.5 min, plus about 50 s of compilation and the env construction: about 7
#   minutes. 20 configurations are measured.
#   One member needs 0.26 GiB (the planner, run on CPU: 1M-transition buffer, PER tree, networks,
#   Adam, eval envs): 16 runs take 4.2 GiB; 150 members x 2 seeds would fit 78 GiB.
# A member's 3M env steps are 8% of the recipe's 40M: the sweep ranks configurations early in
# learning (the recipe's evaluation success was 0.51 at 5.3M steps with 2048 envs). With
# P = 8, the best of 20 configurations is also favoured by chance over the one base: retrain
# best.yaml and the base with more seeds before calling the gain settled.
#
# Only vmappable hyperparameters are searched (no `train`, `env` or `reward` dimension): every
# member, the base included, falls in one compiled group.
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
  actor_hidden: [256, 256]
  critic_hidden: [512, 512]
  eval_every: 25
  eval_envs: 256
  memory_budget_gb: 40
hparams:
  actor_lr: 0.0003
  critic_lr: 0.001
  gamma: 0.98
  # Exploration noise and PER beta anneal over half the run, as in the recipe (20M of 40M).
  noise_decay_steps: 1523200
  per_beta_anneal_steps: 1523200
env:
  # The recipe's 16384 problems, halved: env construction (the start curriculum's checked paths)
  # runs on the host before each group.
  pool_size: 8192
  pool_seed: 0
  # Half the training starts backed out near their target (EnvConfig.start_curriculum).
  start_curriculum: 0.5
  # The Butterworth filter off, as in the recipe.
  filter_order: 0
reward:
  # The recipe's task: position within 5 cm, orientation not required, the paper's crash penalty.
  r_T: 0.05
  theta_T: 3.1416
  collision_penalty: 100

# Fitness: success rate, then mean execution time of the successes, of the deterministic policy
# on problems of another pool (seed 1), the same 512 episodes for every member.
heldout:
  # Fitness counts successes of the recipe's loose task (5 cm, orientation free, speed free):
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

# Every range holds the base run's value (the recipe's), so the base is a point of the space.
space:
  hparams:
    actor_lr: {low: 3.0e-5, high: 1.0e-3, log: true}
    critic_lr: {low: 1.0e-4, high: 3.0e-3, log: true}
    gamma: {low: 0.95, high: 0.995}
    tau: {low: 1.0e-3, high: 2.0e-2, log: true}
    noise_start: {low: 0.1, high: 0.5}
    noise_floor: {low: 0.01, high: 0.1, log: true}
    noise_decay_steps: {low: 3.0e+5, high: 3.0e+6, log: true}
    target_noise: {low: 0.05, high: 0.4}
    target_noise_clip: {low: 0.2, high: 0.6}
    per_alpha: {low: 0.3, high: 0.9}
    per_beta0: {low: 0.2, high: 0.7}
