"""Generic brax-Env wrappers td3x's trainer and rollouts rely on (no MJX, no scene).

An env state may carry its own parameters in ``state.info[ENV_PARAMS_KEY]`` (a pytree the env
defines, e.g. `td3x.sim.env_state.EnvParams`: reward weights, filter coefficients); an env that finds
them there steps with them instead of its own, so a vmapped population of runs can differ in them
within one compiled program. `with_env_params` puts them into a batch of states; `info` survives
auto-resets, so they stay for the whole run.

Importing brax through this module also keeps MJX's notice about its optional warp backend off the
console.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import jax
import jax.numpy as jnp

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints a notice when optional warp is absent
    from brax.envs.base import Env, State, Wrapper
    from brax.envs.wrappers import training as brax_training

__all__ = [
    "ENV_PARAMS_KEY",
    "AutoResetWrapper",
    "Env",
    "State",
    "Wrapper",
    "brax_training",
    "with_env_params",
]

ENV_PARAMS_KEY = "env_params"
"""The ``state.info`` key of an env state's own parameters (see the module docstring)."""


def with_env_params(state: State, params: Any) -> State:
    """A batch of env states (leading axis: envs) that carry ``params``, the same for every env.

    Args:
      state: batched env states.
      params: the env's parameter pytree for one env (broadcast over the batch).
    """
    batch = state.reward.shape

    def broadcast(leaf):
        leaf = jnp.asarray(leaf)
        return jnp.broadcast_to(leaf, batch + leaf.shape)

    info = dict(state.info)
    info[ENV_PARAMS_KEY] = jax.tree.map(broadcast, params)
    return state.replace(info=info)


class AutoResetWrapper(Wrapper):
    """Starts a fresh problem, drawn with a new key, wherever an episode ended.

    Unlike brax's wrapper of the same name (which replays each env's first start forever) it draws
    a new problem from the pool, and it keeps the last observation of the ended episode in
    ``info["final_obs"]`` so a learner can bootstrap a truncated episode from its true last state.
    Expects batched states (wrap a `brax.envs.training.VmapWrapper`). A state leaf without the
    batch axis is shared by all envs, as MJX-Warp's contact buffers are (their rows carry a world
    id; the physics step rebuilds them): it stays as stepped.
    """

    def reset(self, rng: jax.Array) -> State:
        """Resets every env from a batch of keys (N, 2), keeping a next-reset key per env."""
        keys = jax.vmap(jax.random.split)(rng)
        state = self.env.reset(keys[:, 0])
        info = dict(state.info)
        info.update(final_obs=state.obs, reset_rng=keys[:, 1])
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """Steps every env, then resets those that are done."""
        state = self.env.step(state, action)
        keys = jax.vmap(jax.random.split)(state.info["reset_rng"])
        fresh = self.env.reset(keys[:, 0])
        done = state.done.astype(bool)

        def where_done(new, old):
            if new.shape[: done.ndim] != done.shape:
                return old  # shared by all envs (MJX-Warp's contact buffers), rebuilt every step
            mask = done.reshape(done.shape + (1,) * (new.ndim - done.ndim))
            return jnp.where(mask, new, old)

        info = dict(state.info)
        info.update(final_obs=state.obs, reset_rng=keys[:, 1])
        return state.replace(
            pipeline_state=jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state),
            obs=where_done(fresh.obs, state.obs),
            info=info,
        )
