"""Butterworth low-pass filter for the action (the paper's improvement 1, motion generation).

The policy's action a_t = [Delta a_1, ..., Delta a_6] (eq. 2) is a vector of joint-angle increments.
Before the kinematic constraints of eq. 3 are applied (`td3x.sim.limits`), the increments pass a
causal Butterworth low-pass filter, one sample per control step, so that high-frequency chatter from
the actor and its exploration noise never reaches the joints.

The coefficients are designed once in numpy (`scipy.signal.butter`, second-order sections) and held
as float32 array leaves. Filters of equal order therefore share one pytree structure: a population
with different cutoffs can be stacked and vmapped without recompiling (the env steps with an env
state's own coefficients when it carries them, `td3x.sim.env_state.EnvParams`). The per-episode delay
lines are a `FilterState` that lives in the env state and resets with the episode; episodes start at
rest with zero increments, for which zero delay lines are the exact steady state.

Typical use inside an env step (batch with `jax.vmap`, the filter broadcast)::

    filt = make_butterworth(order=2, cutoff_hz=2.0, control_dt=0.05)
    state = init_state(filt, n_channels=6)        # at reset
    dq, state = apply(filt, state, action)         # every step
"""

from __future__ import annotations

import math
import numbers

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import scipy.signal

_SECTION_WIDTH = 6  # one second-order section: [b0, b1, b2, a0 = 1, a1, a2], scipy's sos layout.


@flax.struct.dataclass
class ButterworthFilter:
    """A causal IIR low-pass filter as cascaded second-order sections (scipy's `sos` layout).

    Build with `make_butterworth` (a designed low-pass) or `identity_filter` (the filter switched
    off, same API, so the env needs no Python branch on whether filtering is on).
    """

    sos: jax.Array
    """Second-order sections, shape (n_sections, 6), float32; row i is [b0, b1, b2, 1, a1, a2] of
    section i, applied in order. Zero sections is the identity."""


@flax.struct.dataclass
class FilterState:
    """Delay lines of the filter for one action vector (direct form II transposed).

    Lives in the env state beside the joint state and is reset to `init_state` with the episode.
    """

    z: jax.Array
    """Delay lines, shape (n_sections, 2, n_channels), float32: z[i, 0] and z[i, 1] are the two
    states of section i for each channel (joint)."""


def make_butterworth(order: int, cutoff_hz: float, control_dt: float) -> ButterworthFilter:
    """Designs a digital Butterworth low-pass filter for the action increments.

    The coefficients come from `scipy.signal.butter(order, cutoff_hz, fs=1 / control_dt,
    output="sos")`, so the DC gain is one (a constant increment passes unchanged at steady state)
    and the response is maximally flat below the cutoff. Order n has ceil(n / 2) sections. The
    float32 coefficients keep the DC gain within about 1e-5 of one for cutoff_hz * control_dt >=
    0.01; far lower cutoff-to-rate ratios (below about 1e-3) lose accuracy in float32. A step input
    overshoots by about 5% (order 2) to 12% (order 4); `td3x.sim.limits` is applied after the
    filter.

    Args:
      order: filter order n >= 1 (the roll-off is 20 n dB per decade above the cutoff).
      cutoff_hz: -3 dB cutoff frequency in Hz, 0 < cutoff_hz < Nyquist = 0.5 / control_dt.
      control_dt: control period in s (one filter sample per env step), > 0.

    Returns:
      The designed filter.

    Raises:
      ValueError: naming `order`, `cutoff_hz` or `control_dt` when it is out of range.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
        raise ValueError(f"order must be an integer >= 1, got {order!r}")
    if not (isinstance(control_dt, numbers.Real) and math.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"control_dt must be a finite number of seconds > 0, got {control_dt!r}")
    rate_hz = 1.0 / control_dt
    nyquist_hz = 0.5 * rate_hz
    if not (isinstance(cutoff_hz, numbers.Real) and 0.0 < cutoff_hz < nyquist_hz):
        raise ValueError(
            "cutoff_hz must satisfy 0 < cutoff_hz < Nyquist = 0.5 / control_dt = "
            f"{nyquist_hz:g} Hz, got {cutoff_hz!r}"
        )
    sos = scipy.signal.butter(int(order), float(cutoff_hz), btype="low", fs=rate_hz, output="sos")
    return ButterworthFilter(sos=jnp.asarray(sos, dtype=jnp.float32))


def identity_filter(n_sections: int = 0) -> ButterworthFilter:
    """The filter switched off: `apply` returns its input unchanged.

    With the default zero sections the state is empty and `apply` costs nothing. Pass
    `n_sections` equal to that of a designed filter to get pass-through sections
    [1, 0, 0, 1, 0, 0] with the same pytree shapes, so "off" can sit in a stacked, vmapped
    population beside designed filters.

    Args:
      n_sections: number of pass-through sections, >= 0.

    Returns:
      A filter whose output equals its input.

    Raises:
      ValueError: naming `n_sections` when it is negative or not an integer.
    """
    if (
        isinstance(n_sections, bool)
        or not isinstance(n_sections, int | np.integer)
        or n_sections < 0
    ):
        raise ValueError(f"n_sections must be an integer >= 0, got {n_sections!r}")
    row = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0], dtype=np.float32)
    sos = np.tile(row, (int(n_sections), 1)).reshape(int(n_sections), _SECTION_WIDTH)
    return ButterworthFilter(sos=jnp.asarray(sos))


def init_state(filt: ButterworthFilter, n_channels: int) -> FilterState:
    """Zero delay lines: the steady state for an episode that starts at rest (zero increments).

    Args:
      filt: the filter the state belongs to.
      n_channels: number of filtered channels (joints), >= 1; 6 for the FR5.

    Returns:
      The initial filter state, shape (n_sections, 2, n_channels).

    Raises:
      ValueError: naming `n_channels` when it is not a positive integer.
    """
    if (
        isinstance(n_channels, bool)
        or not isinstance(n_channels, int | np.integer)
        or n_channels < 1
    ):
        raise ValueError(f"n_channels must be an integer >= 1, got {n_channels!r}")
    n_sections = filt.sos.shape[-2]
    return FilterState(z=jnp.zeros((n_sections, 2, int(n_channels)), dtype=jnp.float32))


def apply(
    filt: ButterworthFilter, state: FilterState, x: jax.Array
) -> tuple[jax.Array, FilterState]:
    """Filters one sample of every channel and advances the delay lines.

    Each section i (direct form II transposed, a0 = 1) computes, per channel,
        y = b0 x + z0,   z0' = b1 x - a1 y + z1,   z1' = b2 x - a2 y,
    and feeds y to section i + 1. Sections are unrolled over the static section count. Jittable;
    batch environments with `jax.vmap(apply, in_axes=(None, 0, 0))`.

    Args:
      filt: the filter (from `make_butterworth` or `identity_filter`).
      state: delay lines from `init_state` or the previous call.
      x: the raw sample, shape (n_channels,): the action increments Delta a_n of eq. 2.

    Returns:
      (y, new_state): the filtered sample, shape (n_channels,), and the advanced delay lines.

    Raises:
      ValueError: when x's shape does not match the state's channel count (checked at trace time).
    """
    return _run(filt, state, x, None)


def saturated(
    filt: ButterworthFilter, state: FilterState, x: jax.Array, y_applied: jax.Array
) -> FilterState:
    """The delay lines after ``x`` when the output actually applied was ``y_applied`` (anti-windup).

    The eq. 3 projection after the filter may clip its output. Fed back unclipped, the delay lines
    keep integrating what the joints never did (wind-up): after the arm was held at a limit, the
    filter goes on pushing and releases late. Here the last section's feedback terms use the
    applied output, ``z0' = b1 x - a1 y_applied + z1``, ``z1' = b2 x - a2 y_applied``, so the
    state follows the motion; with ``y_applied`` equal to `apply`'s output it is `apply`'s state.

    Args:
      filt: the filter.
      state: the delay lines before ``x`` (those `apply` was given).
      x: the raw sample `apply` filtered.
      y_applied: what was applied instead of its output, shape (n_channels,).

    Returns:
      The corrected delay lines (unchanged for a filter of zero sections).
    """
    return _run(filt, state, x, y_applied)[1]


def _run(
    filt: ButterworthFilter, state: FilterState, x: jax.Array, last_output: jax.Array | None
) -> tuple[jax.Array, FilterState]:
    """The cascade of sections; the last one's feedback uses ``last_output`` when given."""
    if x.shape != state.z.shape[2:]:
        raise ValueError(f"x must have shape {state.z.shape[2:]} (n_channels,), got {x.shape}")
    y = x
    new_z = []
    sections = filt.sos.shape[0]
    for i in range(sections):
        b0, b1, b2, _, a1, a2 = (filt.sos[i, j] for j in range(_SECTION_WIDTH))
        out = b0 * y + state.z[i, 0]
        if last_output is not None and i == sections - 1:
            out = last_output
        new_z.append(jnp.stack([b1 * y - a1 * out + state.z[i, 1], b2 * y - a2 * out]))
        y = out
    z = jnp.stack(new_z) if new_z else state.z
    return y, FilterState(z=z)
