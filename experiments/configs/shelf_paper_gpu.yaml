# The paper's method as printed on the shelf at the GPU scale of shelf_gpu.yaml (one H100/H200):
# the paper preset with its Butterworth filter on (order 2 at 3 Hz) and the paper's tolerances
# (eq. 17: 1 cm, 0.01 rad), the eq. 1 observation. The base of
#   python experiments/tools/ablation.py OUT --family paper --seeds 3 \
#     --config experiments/configs/shelf_paper_gpu.yaml
# and the `td3x_paper` row of the comparison. Put a sweep's best.yaml here to ablate the GA.
scene: shelf
mode: kinematic
preset: paper
checkpoint_every: 25
train:
  num_envs: 2048
  total_env_steps: 40000000
  steps_per_epoch: 100
  prefill_env_steps: 200000
  updates_per_step: 8
  batch_size: 8192
  buffer_capacity: 4000000
  actor_hidden: [256, 256]
  critic_hidden: [512, 512]
  eval_every: 25
  eval_envs: 1024
  memory_budget_gb: 40
hparams:
  actor_lr: 0.0003
  critic_lr: 0.001
  gamma: 0.98
  noise_decay_steps: 20000000
  per_beta_anneal_steps: 20000000
env:
  pool_size: 16384
  # shelf_gpu.yaml's reverse curriculum on half the training starts (evaluation: the scene's own).
  start_curriculum: 0.5
reward:
  r_T: 0.01
  theta_T: 0.01
  collision_penalty: 100
