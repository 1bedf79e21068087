"""CPU probe: does brax SAC, through td3x's wrapper, learn the open scene at CI scale?

    python experiments/tools/sac_open_probe.py [STEPS]     (default 150000, ~2.5 min on 2 cores)

The settings of the CI's TD3 learning test (tests/test_train.py): 32 envs, 8 updates of batch 256
per vectorized step, 128-128 networks, gamma 0.98, 2048 prefill, filter off, position tolerance
5 cm, orientation ignored, 100-step episodes, seed 0; prints brax's evaluation (128 fresh
episodes, deterministic policy) six times. Measured 2026-12-16: success 0.031, 0.156, 0.500, 0.805,
0.891, 0.828 at 0, 32k, 61k, 91k, 120k, 150k env steps (130-141 s; twice, identical), where vanilla TD3 passes 0.8 at
150k: so a SAC row at 0 on a confined scene means its budget, not the wrapper.
"""

import math
import sys
import time

import td3x
from td3x.baselines import brax_learners as brax_baselines
from td3x.sim import reward

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 150_000
env = td3x.make_env(
    "open",
    mode="kinematic",
    pool_size=256,
    filter_order=0,
    reward=reward.RewardConfig(r_T=0.05, theta_T=math.pi, max_steps_one_episode=100),
)
began = time.time()


def progress(step: int, metrics: dict) -> None:
    """Prints one of brax's evaluations."""
    success = metrics.get("eval/episode_success", float("nan"))
    print(f"{time.time() - began:6.0f} s  step {step:7d}  eval success {success:.3f}", flush=True)


brax_baselines.train_sac(
    env,
    num_timesteps=steps,
    num_envs=32,
    batch_size=256,
    grad_updates_per_step=8,
    hidden_layer_sizes=(128, 128),
    discounting=0.98,
    min_replay_size=2048,
    max_replay_size=200_000,
    num_evals=6,
    num_eval_envs=128,
    progress_fn=progress,
    seed=0,
)
