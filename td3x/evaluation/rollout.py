"""Batched rollouts of a policy function through an env, as one jitted ``lax.scan``."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from td3x.sim import reward
from td3x.sim.wrappers import AutoResetWrapper, Env, State, brax_training

Policy = Callable[[jax.Array, jax.Array], jax.Array]
"""``policy(obs (N, obs_size), key) -> actions (N, action_size)`` in [-1, 1]."""


def random_policy(action_size: int) -> Policy:
    """Uniform random actions in [-1, 1]."""

    def policy(obs: jax.Array, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, (obs.shape[0], action_size), minval=-1.0, maxval=1.0)

    return policy


def batched_env(env: Env) -> Env:
    """Vmaps an env and restarts each finished episode on a fresh problem."""
    return AutoResetWrapper(brax_training.VmapWrapper(env))


def make_rollout(env: Env, policy: Policy, num_envs: int, num_steps: int, auto_reset: bool = True):
    """Builds ``rollout(key) -> (final_state, metrics_per_step)``, jitted.

    Args:
      env: a single (unbatched) env.
      policy: maps a batch of observations and a key to actions.
      num_envs: simulations stepped together.
      num_steps: control steps per simulation.
      auto_reset: restart finished episodes (`batched_env`); False steps every env on past its
        end, which is what a benchmark of the auto-reset's own cost sets beside it.

    Returns:
      The jitted rollout; ``metrics_per_step`` holds reward, done and every env metric with shape
      (num_steps, num_envs).
    """
    venv = batched_env(env) if auto_reset else brax_training.VmapWrapper(env)

    def rollout(key: jax.Array) -> tuple[State, dict[str, jax.Array]]:
        k_reset, k_run = jax.random.split(key)
        state = venv.reset(jax.random.split(k_reset, num_envs))

        def body(state: State, k: jax.Array):
            action = policy(state.obs, k)
            state = venv.step(state, action)
            out = dict(state.metrics)
            out.update(reward=state.reward, done=state.done)
            return state, out

        return jax.lax.scan(body, state, jax.random.split(k_run, num_steps))

    return jax.jit(rollout)


def episode_summary(metrics: dict[str, jax.Array]) -> dict[str, float]:
    """Means over finished episodes of a rollout's per-step metrics.

    Args:
      metrics: the per-step metrics of `make_rollout`, shape (num_steps, num_envs).

    Returns:
      episodes finished, success and collision rates among them, mean reward per step and the
      mean of each reward term per step.
    """
    done = metrics["done"] > 0
    finished = jnp.maximum(done.sum(), 1)
    summary = {
        "episodes": float(done.sum()),
        "success_rate": float((metrics["success"] * done).sum() / finished),
        "collision_rate": float((metrics["collision"] * done).sum() / finished),
        "reward_per_step": float(metrics["reward"].mean()),
        "min_d_o": float(metrics["d_o"].min()),
    }
    for term in reward.TERMS:
        summary[term] = float(metrics[term].mean())
    return summary
