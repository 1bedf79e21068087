"""The trainer's evaluation: the deterministic policy on fresh episodes, first episodes only.

`evaluate` runs one `lax.scan` of the batched eval env from fresh resets; each env counts its first
episode only (its success, collision, executable and eq. 17 flags at that episode's end, its
return, length and the steps the safety shield changed), and the means come back as "eval/..."
metrics. `metric` and `safe_div` are the loop's too.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import flax.struct
import jax
import jax.numpy as jnp

from td3x.sim.wrappers import Env, State


def metric(env_state: State, name: str) -> jax.Array:
    """An env metric as float32, zeros when the env does not report it (a Python-level .get)."""
    value = env_state.metrics.get(name, jnp.zeros_like(env_state.reward))
    return value.astype(jnp.float32)


def safe_div(total: jax.Array, count: jax.Array) -> jax.Array:
    """The ratio total / count, and 0 (not NaN) where count is 0."""
    return jnp.where(count > 0, total / jnp.maximum(count, 1.0), 0.0)


@flax.struct.dataclass
class EvalCarry:
    """Per-env evaluation state, carried through the evaluation scan.

    Attributes:
        env_state: Batched env state of the eval envs.
        alive: (eval_envs,) bool, the env's first episode has not ended yet.
        episode_return: (eval_envs,) return of the first episode so far.
        episode_length: (eval_envs,) length of the first episode so far.
        success: (eval_envs,) 1 if the first episode ended in success (the env's task).
        collision: (eval_envs,) 1 if the first episode ended in a collision.
        executable: (eval_envs,) the env's "executable" metric at the first episode's end.
        eq17: (eval_envs,) the env's "eq17" metric there.
        shielded: (eval_envs,) steps of the first episode the env's safety shield changed.
    """

    env_state: State
    alive: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    success: jax.Array
    collision: jax.Array
    executable: jax.Array
    eq17: jax.Array
    shielded: jax.Array


def _eval_step(
    eval_venv: Env, policy: Callable[[jax.Array], jax.Array], carry: EvalCarry, _: None
) -> tuple[EvalCarry, None]:
    """One deterministic step of every eval env; only first episodes still running count."""
    env_state = eval_venv.step(carry.env_state, policy(carry.env_state.obs))
    alive = carry.alive
    done = env_state.done > 0
    ended = alive & done
    carry = EvalCarry(
        env_state=env_state,
        alive=alive & ~done,
        episode_return=carry.episode_return + jnp.where(alive, env_state.reward, 0.0),
        episode_length=carry.episode_length + alive.astype(jnp.float32),
        success=jnp.where(ended, metric(env_state, "success"), carry.success),
        collision=jnp.where(ended, metric(env_state, "collision"), carry.collision),
        executable=jnp.where(ended, metric(env_state, "executable"), carry.executable),
        eq17=jnp.where(ended, metric(env_state, "eq17"), carry.eq17),
        shielded=carry.shielded + jnp.where(alive, metric(env_state, "shield_intervened"), 0.0),
    )
    return carry, None


def evaluate(  # noqa: PLR0913
    eval_venv: Env,
    policy: Callable[[jax.Array], jax.Array],
    num: int,
    steps: int,
    dt: float,
    key: jax.Array,
) -> dict[str, jax.Array]:
    """``num`` fresh episodes of a deterministic policy, each env's first episode only.

    Args:
        eval_venv: The batched eval env (AutoResetWrapper(VmapWrapper(env))).
        policy: Batched observations -> actions.
        num: Episodes (eval envs).
        steps: Scan length, the longest episode.
        dt: Seconds per env step, for the execution times.
        key: Reset key.

    Returns:
        float32 scalars "eval/success_rate", "eval/collision_rate", "eval/episode_return",
        "eval/episode_length", "eval/execution_time_s" (mean over successes),
        "eval/executable_rate", "eval/executable_time_s", "eval/eq17_rate", "eval/eq17_time_s"
        and "eval/shield_rate" (steps the shield changed over first-episode steps).
    """
    zeros = jnp.zeros((num,), jnp.float32)
    carry = EvalCarry(
        env_state=eval_venv.reset(jax.random.split(key, num)),
        alive=jnp.ones((num,), bool),
        episode_return=zeros,
        episode_length=zeros,
        success=zeros,
        collision=zeros,
        executable=zeros,
        eq17=zeros,
        shielded=zeros,
    )
    carry, _ = jax.lax.scan(
        functools.partial(_eval_step, eval_venv, policy), carry, None, length=steps
    )

    def mean_time(ended: jax.Array) -> jax.Array:
        return safe_div(jnp.sum(ended * carry.episode_length) * dt, jnp.sum(ended))

    metrics = {
        "eval/success_rate": jnp.mean(carry.success),
        "eval/collision_rate": jnp.mean(carry.collision),
        "eval/episode_return": jnp.mean(carry.episode_return),
        "eval/episode_length": jnp.mean(carry.episode_length),
        "eval/execution_time_s": mean_time(carry.success),
        "eval/executable_rate": jnp.mean(carry.executable),
        "eval/executable_time_s": mean_time(carry.executable),
        "eval/eq17_rate": jnp.mean(carry.eq17),
        "eval/eq17_time_s": mean_time(carry.eq17),
        "eval/shield_rate": safe_div(jnp.sum(carry.shielded), jnp.sum(carry.episode_length)),
    }
    return {k: v.astype(jnp.float32) for k, v in metrics.items()}
