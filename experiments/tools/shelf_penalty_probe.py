"""CPU probe: the shelf scene at CI scale for one crash penalty (vanilla or paper preset, seed 0).

    python experiments/tools/shelf_penalty_probe.py STEPS PENALTY PRESET [START_CURRICULUM]
    e.g. python experiments/tools/shelf_penalty_probe.py 300000 1000 vanilla 0.5  (~7 min, 2 cores)

32 envs, 8 updates of batch 256 per vectorized step, 128-128 networks, filter off, position
tolerance 5 cm, orientation ignored, 100-step episodes; prints eval success and collision rates
at five evenly spaced evaluations (128 episodes each) and the training success rate between them.
"""

import math
import sys
import time

import jax
import numpy as np

import td3x
from td3x.sim import reward
from td3x.training.config import TrainConfig, default_hparams
from td3x.training.loop import make_train
from td3x.training.presets import apply_preset

steps, penalty, preset = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
curriculum = float(sys.argv[4]) if len(sys.argv) > 4 else 0.0
num_envs, spe, prefill = 32, 20, 4096
num_epochs = math.ceil((steps - prefill) / (num_envs * spe))
evals = 5
num_epochs = math.ceil(num_epochs / evals) * evals
config = TrainConfig(
    num_envs=num_envs,
    total_env_steps=steps,
    steps_per_epoch=spe,
    prefill_env_steps=prefill,
    updates_per_step=8,
    batch_size=256,
    buffer_capacity=steps + num_envs * spe,
    actor_hidden=(128, 128),
    critic_hidden=(128, 128),
    eval_every=num_epochs // evals,
    eval_envs=128,
)
hp = default_hparams(
    actor_lr=3e-4, critic_lr=1e-3, noise_decay_steps=steps / 2, per_beta_anneal_steps=steps / 2
)
config, hp, env_over, _ = apply_preset(preset, config, hp)
env_over["filter_order"] = 0
env = td3x.make_env(
    "shelf",
    mode="kinematic",
    pool_size=1024,
    start_curriculum=curriculum,
    reward=reward.RewardConfig(
        r_T=0.05, theta_T=math.pi, max_steps_one_episode=100, collision_penalty=penalty
    ),
    **env_over,
)
trainer = make_train(config, env)
t = time.perf_counter()
_, m = jax.block_until_ready(jax.jit(trainer.train)(jax.random.PRNGKey(0), hp))
print(
    preset,
    steps,
    "penalty",
    penalty,
    "curriculum",
    curriculum,
    "success",
    np.round(np.asarray(m.eval["eval/success_rate"]), 3),
    "collision",
    np.round(np.asarray(m.eval["eval/collision_rate"]), 3),
    "train success",
    np.round(np.asarray(m.train["train/success_rate"]).reshape(evals, -1).mean(axis=1), 3),
    f"{time.perf_counter() - t:.0f}s",
    flush=True,
)
