"""Exploration noise: the paper's dynamic noise attenuation and FastTD3's per-env noise scales.

The paper decays TD3's Gaussian exploration noise over training ("dynamic noise attenuation") but
publishes no schedule, so `noise_scale` offers four, each from `start` down to `floor` over
`decay_steps` (the step counter is the caller's: td3x's trainer passes environment steps):

- "constant":    sigma(t) = start
- "linear":      sigma(t) = start + (floor - start) * min(t / T, 1)
- "cosine":      sigma(t) = floor + (start - floor) * (1 + cos(pi * min(t / T, 1))) / 2
- "exponential": sigma(t) = floor + (start - floor) * exp(-5 t / T)
  (time constant T / 5: at t = T, exp(-5) ~ 0.7% of the gap start - floor remains)

with T = decay_steps. Every schedule is finally clipped from below at `floor` (so a `start` below
`floor` gives `floor`). `start`, `floor`, `decay_steps` and `step` may be traced jnp scalars, so a
population of schedules can be vmapped; `schedule` is a static string.

FastTD3 (Seo et al., 2025) instead gives each parallel environment its own fixed sigma, drawn once
uniformly in [0.001, 0.4] (`per_env_noise_scales`). td3x combines the two in `exploration_sigma`:

    sigma_env(t) = per_env_scale[env] * noise_scale(schedule, start, floor, T, t) / start

i.e. each environment's own scale follows the schedule's relative decay (1 at t = 0, floor / start
once decayed). With per-env scales off, every environment uses noise_scale(...) itself.
`exploration_action` then draws a = clip(pi(s) + sigma_env * N(0, I), -1, 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

SCHEDULES: tuple[str, ...] = ("constant", "linear", "exponential", "cosine")
"""Names accepted by `noise_scale`."""

EXPONENTIAL_RATE: float = 5.0
"""Decay rate of the "exponential" schedule per `decay_steps`: exp(-5) of the gap remains at T."""

FASTTD3_SIGMA_LOW: float = 0.001
"""Lower end of FastTD3's per-environment exploration sigma range."""

FASTTD3_SIGMA_HIGH: float = 0.4
"""Upper end of FastTD3's per-environment exploration sigma range."""


def _check_schedule(schedule: str) -> None:
    if schedule not in SCHEDULES:
        raise ValueError(f"noise schedule must be one of {SCHEDULES}, got {schedule!r}")


def noise_scale(
    schedule: str,
    start: jax.Array | float,
    floor: jax.Array | float,
    decay_steps: jax.Array | float,
    step: jax.Array | int,
) -> jax.Array:
    """Exploration sigma at a step of the decay schedule (see the module docstring for formulas).

    Args:
        schedule: One of `SCHEDULES` (static).
        start: sigma at step 0.
        floor: Lowest sigma; the value never goes below it.
        decay_steps: T, steps to reach `floor` (linear, cosine) or five time constants
            (exponential). Values below 1 are treated as 1.
        step: Current step t >= 0 (environment steps in td3x's trainer).

    Returns:
        sigma(t) as a float32 scalar (or broadcast array when the inputs are arrays).

    Raises:
        ValueError: If `schedule` is not one of `SCHEDULES`.
    """
    _check_schedule(schedule)
    start = jnp.asarray(start, jnp.float32)
    floor = jnp.asarray(floor, jnp.float32)
    t = jnp.asarray(step, jnp.float32) / jnp.maximum(jnp.asarray(decay_steps, jnp.float32), 1.0)
    frac = jnp.clip(t, 0.0, 1.0)
    if schedule == "constant":
        sigma = start
    elif schedule == "linear":
        sigma = start + (floor - start) * frac
    elif schedule == "cosine":
        sigma = floor + (start - floor) * 0.5 * (1.0 + jnp.cos(jnp.pi * frac))
    else:
        sigma = floor + (start - floor) * jnp.exp(-EXPONENTIAL_RATE * jnp.maximum(t, 0.0))
    return jnp.maximum(sigma, floor)


def validate_noise_schedule(
    schedule: str,
    start: jax.Array | float,
    floor: jax.Array | float,
    decay_steps: jax.Array | float,
) -> None:
    """Checks concrete schedule settings (call outside jit; stacked populations are checked whole).

    Args:
        schedule: Schedule name.
        start: sigma at step 0; must be >= 0.
        floor: Lowest sigma; must satisfy 0 <= floor <= start.
        decay_steps: Must be >= 1.

    Raises:
        ValueError: Naming the offending argument.
    """
    _check_schedule(schedule)
    start_np, floor_np, steps_np = (np.asarray(v) for v in (start, floor, decay_steps))
    if not np.all(np.isfinite(start_np)) or np.any(start_np < 0):
        raise ValueError(f"noise start must be finite and >= 0, got {start_np}")
    if not np.all(np.isfinite(floor_np)) or np.any(floor_np < 0) or np.any(floor_np > start_np):
        raise ValueError(f"noise floor must satisfy 0 <= floor <= start, got {floor_np}")
    if not np.all(np.isfinite(steps_np)) or np.any(steps_np < 1):
        raise ValueError(f"noise decay_steps must be >= 1, got {steps_np}")


def per_env_noise_scales(
    key: jax.Array,
    num_envs: int,
    low: jax.Array | float = FASTTD3_SIGMA_LOW,
    high: jax.Array | float = FASTTD3_SIGMA_HIGH,
) -> jax.Array:
    """Draws one exploration sigma per environment, uniformly in [low, high] (FastTD3).

    Draw once at the start of training and keep the result in the trainer's state.

    Args:
        key: PRNG key, consumed.
        num_envs: Number of parallel environments (static).
        low: Lower bound of the range (may be traced).
        high: Upper bound of the range (may be traced); `low <= high` is checked when concrete.

    Returns:
        float32 array of shape (num_envs,).

    Raises:
        ValueError: If num_envs < 1, or on concrete bounds with low < 0 or low > high.
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    if not isinstance(low, jax.core.Tracer) and not isinstance(high, jax.core.Tracer):
        low_np, high_np = np.asarray(low), np.asarray(high)
        if np.any(low_np < 0) or np.any(low_np > high_np):
            raise ValueError(f"per-env noise range needs 0 <= low <= high, got [{low}, {high}]")
    low, high = jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)
    return jax.random.uniform(key, (num_envs,), jnp.float32, minval=low, maxval=high)


def exploration_sigma(
    schedule: str,
    start: jax.Array | float,
    floor: jax.Array | float,
    decay_steps: jax.Array | float,
    step: jax.Array | int,
    per_env_scales: jax.Array | None = None,
) -> jax.Array:
    """Combines the decay schedule with optional per-environment scales.

    Args:
        schedule: One of `SCHEDULES` (static).
        start: Schedule sigma at step 0.
        floor: Schedule floor.
        decay_steps: Schedule length T.
        step: Current step.
        per_env_scales: Optional per-env sigmas of shape (num_envs,) from `per_env_noise_scales`;
            None (static) to use the schedule value for every environment.

    Returns:
        noise_scale(...) (a scalar) without per-env scales, else
        per_env_scales * noise_scale(...) / start of shape (num_envs,) (zeros when start == 0).
    """
    sigma = noise_scale(schedule, start, floor, decay_steps, step)
    if per_env_scales is None:
        return sigma
    start = jnp.asarray(start, jnp.float32)
    positive = start > 0
    relative = jnp.where(positive, sigma / jnp.where(positive, start, 1.0), 0.0)
    return per_env_scales * relative


def exploration_action(key: jax.Array, mean_action: jax.Array, sigma: jax.Array) -> jax.Array:
    """Adds Gaussian exploration noise to the policy's action and clips to the action box.

    Args:
        key: PRNG key, consumed.
        mean_action: pi(s), shape (..., action_size), in [-1, 1].
        sigma: Noise standard deviation: a scalar, one per environment (shape
            mean_action.shape[:-1], broadcast over the action axis) or the full shape.

    Returns:
        clip(mean_action + sigma * N(0, I), -1, 1), same shape as mean_action.
    """
    sigma = jnp.asarray(sigma, mean_action.dtype)
    if sigma.ndim == mean_action.ndim - 1:
        sigma = sigma[..., None]
    noise = jax.random.normal(key, mean_action.shape, mean_action.dtype)
    return jnp.clip(mean_action + sigma * noise, -1.0, 1.0)
