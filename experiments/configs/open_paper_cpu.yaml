# The paper's method as printed on the obstacle-free scene at the CPU budget of open_cpu.yaml: the
# paper preset with its Butterworth filter on and the paper's tolerances (eq. 17: 1 cm, 0.01 rad).
# The base of `experiments/tools/ablation.py --family paper`, which switches each of the paper's
# improvements off alone. Expect little executable success at this budget (open_cpu.yaml's 5 cm,
# orientation-free, filter-off task is the one that learns in minutes).
# td3x train --config experiments/configs/open_paper_cpu.yaml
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
  r_T: 0.01
  theta_T: 0.01
  max_steps_one_episode: 100
