# A sweep a laptop runs in minutes: the genetic algorithm over experiments/configs/open_cpu.yaml's
# run on the obstacle-free scene, with a smaller budget (12k env steps a member) so that a few
# generations of a few members fit on a 2-core CPU. It shows how td3x sweep works; the GPU spaces
# (paper.yaml, shelf_gpu.yaml) are the ones that find better settings.
#   td3x sweep --space experiments/spaces/open_cpu.yaml --population 4 --generations 2
# Every member varies only learning rates, gamma and the exploration noise (all vmappable), so the
# whole population trains as one compiled program.
scene: open
mode: kinematic
preset: paper
train:
  num_envs: 16
  total_env_steps: 12000
  steps_per_epoch: 20
  prefill_env_steps: 1024
  updates_per_step: 4
  batch_size: 128
  buffer_capacity: 20000
  actor_hidden: [64, 64]
  critic_hidden: [64, 64]
  eval_every: 10
  eval_envs: 32
hparams:
  critic_lr: 0.001
env:
  pool_size: 256
  filter_order: 0
reward:
  # open_cpu.yaml's loose task: the tool within 5 cm of the target, orientation and speed free.
  r_T: 0.05
  theta_T: 3.2
  max_steps_one_episode: 100

# Fitness: success rate under the base run's own task (5 cm, orientation free, speed free, filter
# off, no fine positioning, no shield), then the execution time of the successes, of the
# deterministic policy on 64 problems of another pool (seed 1).
heldout:
  criterion: task
  episodes: 64
  pool_seed: 1
  pool_size: 256
  key_seed: 0

ga:
  selection: tournament
  tournament_size: 2
  crossover_rate: 0.9
  blend_alpha: 0.5
  mutation_rate: 0.3
  mutation_scale: 0.1
  elites: 1

space:
  hparams:
    actor_lr: {low: 1.0e-4, high: 3.0e-3, log: true}
    critic_lr: {low: 3.0e-4, high: 3.0e-3, log: true}
    gamma: {low: 0.95, high: 0.995}
    noise_start: {low: 0.1, high: 0.5}
