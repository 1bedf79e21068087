"""The CI arm learning tests' settings at another step budget, for seeds 0-3 vmapped (CPU).

    python experiments/tools/arm_seed_budget.py STEPS [envs=N] [utd=N] [preset=NAME] [HPARAM=VALUE ...]
    e.g. python experiments/tools/arm_seed_budget.py 150000   (~9 min on 2 cores)

Prints the eval success rate of each seed (128 episodes) at the end of the run, under the env's
own task (the vanilla run's: 5 cm, orientation free), and its executable rate (1 cm, 0.01 rad, at
rest; with the preset's fine positioning where it has it); this is how `tests/test_train.py`'s
ARM_ENV_STEPS, ARM_SUCCESS and ARM_EXECUTABLE were chosen, and the tests build their trainer with
`arm_trainer` below. With preset=executable the env's task is that preset's (the executable
arrival, through its tolerance curriculum), scored with its eval shield on; the collision rate of
each seed follows.
"""

from __future__ import annotations

import math
import sys
import time

import jax
import numpy as np

import td3x
from td3x.sim import reward
from td3x.training.config import Hparams, TrainConfig, check_config, default_hparams
from td3x.training.loop import Trainer, make_train
from td3x.training.presets import apply_preset

STEPS_PER_EPOCH, PREFILL = 20, 2048


def arm_trainer(
    preset: str, steps: int, num_envs: int = 32, utd: int = 4, **hparams: float
) -> tuple[Trainer, Hparams]:
    """The arm tests' trainer on the open scene for `steps` env steps.

    Kinematic, 256 problems, 100-step episodes, 128-128 networks, one evaluation of 128 episodes
    at the end.
    The task is the preset's where it sets one (the executable arrival), else the vanilla test's
    (5 cm, orientation free). ``hparams`` override the tests' learning rates and the defaults.
    """
    num_epochs = math.ceil((steps - PREFILL) / (num_envs * STEPS_PER_EPOCH))
    config = TrainConfig(
        num_envs=num_envs,
        total_env_steps=steps,
        steps_per_epoch=STEPS_PER_EPOCH,
        prefill_env_steps=PREFILL,
        updates_per_step=utd,
        batch_size=256,
        buffer_capacity=steps + num_envs * STEPS_PER_EPOCH,
        actor_hidden=(128, 128),
        critic_hidden=(128, 128),
        eval_every=num_epochs,
        eval_envs=128,
    )
    hp = default_hparams(**{"actor_lr": 3e-4, "critic_lr": 1e-3, **hparams})
    config, hp, env_over, reward_over = apply_preset(preset, config, hp)
    task = {} if reward_over else {"r_T": 0.05, "theta_T": math.pi}
    env = td3x.make_env(
        "open",
        mode="kinematic",
        pool_size=256,
        reward=reward.RewardConfig(max_steps_one_episode=100, **{**task, **reward_over}),
        **env_over,
    )
    check_config(config, hp, env)
    return make_train(config, env), hp


def main(argv: list[str]) -> None:
    """Trains seeds 0-3 vmapped and prints their final eval rates (the module docstring)."""
    steps = int(argv[0])
    extra = dict(a.split("=") for a in argv[1:])
    num_envs, utd = int(extra.pop("envs", 32)), int(extra.pop("utd", 4))
    preset = extra.pop("preset", "vanilla")
    trainer, hp = arm_trainer(
        preset, steps, num_envs, utd, **{k: float(v) for k, v in extra.items()}
    )
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(4))
    t = time.perf_counter()
    _, m = jax.block_until_ready(jax.jit(jax.vmap(trainer.train, in_axes=(0, None)))(keys, hp))
    print(
        steps,
        extra,
        preset,
        "success per seed",
        np.asarray(m.eval["eval/success_rate"])[:, -1],
        "executable per seed",
        np.asarray(m.eval["eval/executable_rate"])[:, -1],
        "collisions per seed",
        np.asarray(m.eval["eval/collision_rate"])[:, -1],
        f"{time.perf_counter() - t:.0f}s",
        flush=True,
    )


if __name__ == "__main__":
    main(sys.argv[1:])
