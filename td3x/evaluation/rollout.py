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


def make_rollout(env: Env, policy: Policy, num_envs: int, num_steps: int):
    """Builds ``rollout(key) -> (final_state, metrics_per_step)``, jitted.

    Args:
      env: a single (unbatched) env.
      policy: maps a batch of observations and a key to actions.
      num_envs: simulations stepped together.
      num_steps: control steps per simulation.

    Returns:
      The jitted rollout; ``metrics_per_step`` holds reward, done and every env metric with shape
      (num_steps, num_envs).
    """
    venv = batched_env(env)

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


def first_episode_stats(env: Env, policy: Policy, num_envs: int, seed: int = 0) -> dict[str, float]:
    """Runs each of ``num_envs`` fresh episodes to its end and scores the first episode of each.

    Args:
      env: a single (unbatched) env with ``max_steps`` and td3x's metrics.
      policy: maps a batch of observations and a key to actions.
      num_envs: episodes, run at once.
      seed: key of the problem draw and of the policy's keys.

    Returns:
      ``success_rate``, ``collision_rate``, ``episode_length`` (steps), ``execution_time_s`` (mean
      over successful episodes, steps x dt; NaN when none succeeded), ``final_d_t`` (m) and
      ``final_angle`` (rad), means over the episodes.
    """
    venv = brax_training.VmapWrapper(env)

    def run(key: jax.Array) -> dict[str, jax.Array]:
        k_reset, k_run = jax.random.split(key)
        state = venv.reset(jax.random.split(k_reset, num_envs))

        def body(carry, k):
            state, alive, length, final = carry
            state = venv.step(state, policy(state.obs, k))
            ends = alive & (state.done > 0)
            final = jax.tree.map(
                lambda old, new: jnp.where(ends, new, old),
                final,
                {name: state.metrics[name] for name in final},
            )
            return (state, alive & ~ends, length + alive, final), None

        final = {name: jnp.zeros(num_envs) for name in ("success", "collision", "d_t", "angle")}
        carry = (state, jnp.ones(num_envs, bool), jnp.zeros(num_envs), final)
        (_, _, length, final), _ = jax.lax.scan(body, carry, jax.random.split(k_run, env.max_steps))
        return {"length": length, **final}

    out = jax.device_get(jax.jit(run)(jax.random.PRNGKey(seed)))
    success = out["success"] > 0
    return {
        "success_rate": float(success.mean()),
        "collision_rate": float((out["collision"] > 0).mean()),
        "episode_length": float(out["length"].mean()),
        "execution_time_s": float((out["length"][success] * env.dt).mean())
        if success.any()
        else float("nan"),
        "final_d_t": float(out["d_t"].mean()),
        "final_angle": float(out["angle"].mean()),
    }
