# The GPU recipe for the shelf scene (one H100/H200): thousands of envs, large batches, UTD 8.
# td3x train --config experiments/configs/shelf_gpu.yaml --out runs/shelf-gpu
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
  # Exploration noise and PER beta anneal over half the run (the 1e6-step defaults would end
  # within the first 5 epochs of 2048 envs).
  noise_decay_steps: 20000000
  per_beta_anneal_steps: 20000000
env:
  pool_size: 16384
  # Half the training starts backed out 0.15-0.35 m from their target along the tool axis (the
  # reverse curriculum of EnvConfig.start_curriculum); evaluation uses the scene's own starts.
  start_curriculum: 0.5
  # The paper's Butterworth filter is off here: its state is not in the eq. 1 observation and on the
  # arm it slowed learning sharply in CPU trials (see open_cpu.yaml).
  filter_order: 0
reward:
  # Tolerances of this recipe: position within 5 cm, orientation not required (the paper's are
  # 0.01 m and 0.01 rad). With r_T 0.02 m, theta_T 0.1 rad and the paper's collision penalty of
  # 100, a 41M-step run on an H100 learned to dive at the target and hit the shelf (success 0.4%,
  # collisions 99.6%, return ~600 > 0: the approach reward outweighed the crash).
  r_T: 0.05
  theta_T: 3.1416
  # The paper's crash penalty. 1000 (more than a whole episode's approach reward) made CPU probes
  # keep away and time out; with the start curriculum, 100 is the one that found successes there.
  collision_penalty: 100
