"""The tolerance curriculum: the training task's level and the env parameters at a level.

Level 0 is the env's loosest task (`td3x.sim.env_config.EnvConfig.curriculum_start`), level 1 its
own; `TrainConfig.tolerance_curriculum` switches it on, and the trainer raises the level by
``curriculum_step`` after each epoch whose finished training episodes reached
``curriculum_success``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from td3x.sim import criteria
from td3x.sim.wrappers import Env
from td3x.training.config import Hparams, TrainConfig


def next_level(
    config: TrainConfig, level: jax.Array, episodes: jax.Array, success: jax.Array
) -> jax.Array:
    """The level after an epoch: one ``curriculum_step`` up (to at most 1) when it succeeded.

    Args:
      config: the run's config (``curriculum_success``, ``curriculum_step``).
      level: the epoch's level, in [0, 1].
      episodes: training episodes the epoch finished.
      success: their success rate at that level.
    """
    ready = (episodes > 0) & (success >= config.curriculum_success)
    raised = jnp.minimum(level + config.curriculum_step, 1.0)
    raised = jnp.where(raised >= 1.0 - 1e-6, 1.0, raised)  # no float drift short of the full task
    return jnp.where(ready, raised, level)


def task_at(env: Env) -> Callable[[Hparams, jax.Array], Any]:
    """The training envs' parameters at a level, through ``env.tightened``.

    The final task is ``hparams.env`` where a run carries one, else the env's own parameters.
    """

    def at(hparams: Hparams, level: jax.Array) -> Any:
        return env.tightened(env.params if hparams.env is None else hparams.env, level)

    return at


def level_note(env: Env, hparams: Hparams, level: float) -> str:
    """The training task at a level, in words, for the console (three significant digits).

    E.g. ``tolerance curriculum at level 0.35: training to 2.84 cm, 0.184 rad, at rest <= 0.351
    rad/s``; evaluation still judges the env's own task.
    """
    reward = task_at(env)(hparams, jnp.float32(level)).reward
    r_T, theta_T, v_T = (
        float(f"{float(getattr(reward, n)):.3g}") for n in ("r_T", "theta_T", "v_T")
    )
    return (
        f"tolerance curriculum at level {level:.2f}: training to "
        f"{criteria.describe(r_T, theta_T, v_T)}"
    )
