"""The CI arm learning test's settings at another step budget, for seeds 0-3 vmapped (CPU).

    python experiments/tools/arm_seed_budget.py STEPS [envs=N] [utd=N] [preset=NAME] [fine=LAW]
        [seeds=FIRST-LAST] [HPARAM=VALUE ...]
    e.g. python experiments/tools/arm_seed_budget.py 150000   (~9 min on 2 cores)
    seeds=4-11 trains those seeds instead (inclusive), to see how far the test's thresholds sit
    below a draw that is not the test's own (another machine's float rounding is such a draw).

Prints the eval success rate of each seed (128 episodes) at the end of the run, under the env's
own task (the vanilla run's: 5 cm, orientation free), and its executable rate (1 cm, 0.01 rad, at
rest; with the preset's fine positioning where it has it); this is how `tests/test_train.py`'s
ARM_ENV_STEPS, ARM_SUCCESS and ARM_FINE_EXECUTABLE were chosen (the last with fine=time_optimal),
and the test builds its trainer with `arm_trainer` below. With preset=executable the env's task
is that preset's (the executable arrival, through its tolerance curriculum), scored with its eval
shield on; the collision rate of each seed follows. With fine=LAW (``proportional`` or ``time_optimal``) each seed's final policy is
then scored as `td3x eval` scores a policy with its fine positioning (`fine_positioning_rates`):
the executable rate on 128 held-out problems with the servo of that law taking over at 5 cm.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import jax
import numpy as np

import td3x
from td3x.agent import networks
from td3x.evaluation import policy_file, problems, scoring
from td3x.sim import reward
from td3x.sim.env import ArmReachEnv
from td3x.sim.servo import ServoConfig
from td3x.training.config import Hparams, TrainConfig, check_config, default_hparams
from td3x.training.loop import Trainer, make_train
from td3x.training.presets import apply_preset

STEPS_PER_EPOCH, PREFILL = 20, 2048
FINE_PROBLEMS, FINE_SEED = 128, 9137
"""Held-out problems `fine_positioning_rates` scores on, and the seed of their draw."""


def arm_trainer(
    preset: str, steps: int, num_envs: int = 32, utd: int = 4, **hparams: float
) -> tuple[Trainer, Hparams, ArmReachEnv]:
    """The arm test's trainer on the open scene for `steps` env steps, its hparams and its env.

    Kinematic, 256 problems, 100-step episodes, 128-128 networks, one evaluation of 128 episodes
    at the end.
    The task is the preset's where it sets one (the executable arrival), else the vanilla test's
    (5 cm, orientation free). ``hparams`` override the test's learning rates and the defaults.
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
    return make_train(config, env), hp, env


def fine_positioning_rates(
    env: ArmReachEnv, policies: list[networks.ActorPolicy], law: str
) -> list[float]:
    """Executable rates of trained policies with the fine positioning, as `td3x eval` scores them.

    The env is the training env with the servo of ``law`` on (its other settings the defaults:
    capture at 5 cm) and `policy_file.fine_positioning_task`'s task; filter as in training,
    shield off; `FINE_PROBLEMS` held-out problems (pool seed `FINE_SEED`).

    Args:
      env: the env the policies trained in (`arm_trainer`'s).
      policies: the policies to score, e.g. `networks.ActorPolicy.per_seed` of a vmapped run.
      law: the servo's law (`td3x.sim.servo.ServoConfig.law`).
    """
    config = dataclasses.replace(
        env.config,
        servo=ServoConfig(law=law),
        **policy_file.fine_positioning_task(env.config.reward),
    )
    env = ArmReachEnv(env.scene, config).evaluation_env
    problem_set = problems.make_problem_set(env, FINE_PROBLEMS, FINE_SEED)
    rates = []
    for policy in policies:
        record, seconds = scoring.record_episodes(env, problem_set, policy)
        rates.append(scoring.score_record(env, problem_set, record, seconds)[1]["success_rate"])
    return rates


def main(argv: list[str]) -> None:
    """Trains the seeds vmapped and prints their final eval rates (the module docstring)."""
    steps = int(argv[0])
    extra = dict(a.split("=") for a in argv[1:])
    num_envs, utd = int(extra.pop("envs", 32)), int(extra.pop("utd", 4))
    preset, fine = extra.pop("preset", "vanilla"), extra.pop("fine", None)
    first, last = (int(x) for x in extra.pop("seeds", "0-3").split("-"))
    trainer, hp, env = arm_trainer(
        preset, steps, num_envs, utd, **{k: float(v) for k, v in extra.items()}
    )
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(first, last + 1))
    t = time.perf_counter()
    state, m = jax.block_until_ready(jax.jit(jax.vmap(trainer.train, in_axes=(0, None)))(keys, hp))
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
    if fine:
        policies = networks.ActorPolicy.per_seed(
            trainer.networks,
            trainer.config.normalize_obs,
            state.agent.actor_params,
            state.normalizer,
        )
        rates = fine_positioning_rates(env, policies, fine)
        print(f"executable per seed with {fine} fine positioning", np.round(rates, 3), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
