"""Joint limits and the projection that enforces the kinematic constraints of eq. 3.

Eq. 3 requires, at every moment, |theta_i| <= theta_max, |theta_i'| <= theta_max' and
|theta_i''| <= theta_max'' for every joint i. The env turns the filtered action (joint-angle
increments Delta a_n of eq. 2) into a desired joint velocity qd_desired = Delta a / dt and calls
`constrain_velocity` (or `step_positions`), which returns the closest commanded velocity that keeps
all three limits now and keeps every future step feasible. The kinematic model is the one the env
integrates: the velocity qd is held over the control period, so q_next = q + qd * dt, and the
acceleration of a step is (qd - qd_prev) / dt.

`limit_jerk`, run before it where the env has a jerk limit, ramps the accelerations and brakes for
the speed and position limits early enough that `constrain_velocity` need not brake harder.

`limits_from_model` reads the limits from an MJCF model: positions from the joints' `range`, and the
velocity and acceleration limits from two custom numerics in the model file::

    <custom>
      <numeric name="td3x_max_joint_velocity" data="3.15 3.15 3.15 3.2 3.2 3.2"/>  <!-- rad/s -->
      <numeric name="td3x_max_joint_acceleration" data="10"/>                      <!-- rad/s^2 -->
    </custom>

Each numeric holds one value per controlled joint, in the order of `joint_ids`, or one value for
all.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from numpy.typing import ArrayLike

MAX_VELOCITY_NUMERIC = "td3x_max_joint_velocity"
"""Name of the MJCF custom numeric holding theta_max' (rad/s) per joint."""

MAX_ACCELERATION_NUMERIC = "td3x_max_joint_acceleration"
"""Name of the MJCF custom numeric holding theta_max'' (rad/s^2) per joint."""


@flax.struct.dataclass
class JointLimits:
    """Per-joint kinematic limits of eq. 3, built by `make_joint_limits` or `limits_from_model`."""

    q_min: jax.Array
    """Lower joint-angle limit, shape (n,), float32, rad."""
    q_max: jax.Array
    """Upper joint-angle limit, shape (n,), float32, rad; q_max > q_min."""
    qd_max: jax.Array
    """Joint speed limit theta_max', shape (n,), float32, rad/s; > 0."""
    qdd_max: jax.Array
    """Joint acceleration limit theta_max'', shape (n,), float32, rad/s^2; > 0."""


def _positive_per_joint(value: ArrayLike, n: int, field: str) -> np.ndarray:
    """Broadcasts a scalar or (n,) value to (n,) float64 and checks it is finite and > 0."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim > 1 or arr.size not in (1, n):
        raise ValueError(f"{field} must be a scalar or have shape ({n},), got shape {arr.shape}")
    arr = np.broadcast_to(arr.reshape(-1), (n,))
    if not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"{field} must be finite and > 0 for every joint, got {arr.tolist()}")
    return arr


def make_joint_limits(
    q_min: ArrayLike, q_max: ArrayLike, qd_max: ArrayLike, qdd_max: ArrayLike
) -> JointLimits:
    """Validates limits in Python and stores them as float32 arrays.

    Args:
      q_min: lower joint-angle limits, shape (n,), rad.
      q_max: upper joint-angle limits, shape (n,), rad, each > q_min.
      qd_max: speed limits theta_max', scalar (all joints) or shape (n,), rad/s, > 0.
      qdd_max: acceleration limits theta_max'', scalar (all joints) or shape (n,), rad/s^2, > 0.

    Returns:
      The limits.

    Raises:
      ValueError: naming the field whose shape or value is invalid.
    """
    lo = np.asarray(q_min, dtype=np.float64)
    hi = np.asarray(q_max, dtype=np.float64)
    if lo.ndim != 1 or lo.size == 0:
        raise ValueError(f"q_min must have shape (n,) with n >= 1, got shape {lo.shape}")
    if hi.shape != lo.shape:
        raise ValueError(f"q_max must have the shape of q_min {lo.shape}, got shape {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"q_min and q_max must be finite, got {lo.tolist()} and {hi.tolist()}")
    if not np.all(lo < hi):
        raise ValueError(
            f"q_max must exceed q_min for every joint, got {lo.tolist()}, {hi.tolist()}"
        )
    n = lo.size
    return JointLimits(
        q_min=jnp.asarray(lo, jnp.float32),
        q_max=jnp.asarray(hi, jnp.float32),
        qd_max=jnp.asarray(_positive_per_joint(qd_max, n, "qd_max"), jnp.float32),
        qdd_max=jnp.asarray(_positive_per_joint(qdd_max, n, "qdd_max"), jnp.float32),
    )


def _admissible_speed(gap: jax.Array, qdd_max: jax.Array, dt: float | jax.Array) -> jax.Array:
    """Largest speed v >= 0 towards a limit `gap` away with 1.5 v dt + v^2 / (2 qdd_max) <= gap.

    Written as v = 2 g / (1.5 dt + sqrt(2.25 dt^2 + 2 g / qdd_max)), the rationalised root, which
    has no cancellation for small gaps; g = max(gap, 0), so a joint at or past the limit gets 0.
    """
    g = jnp.maximum(gap, 0.0)
    return 2.0 * g / (1.5 * dt + jnp.sqrt(2.25 * dt * dt + 2.0 * g / qdd_max))


def constrain_velocity(
    limits: JointLimits,
    q: jax.Array,
    qd_prev: jax.Array,
    qd_desired: jax.Array,
    dt: float | jax.Array,
) -> jax.Array:
    """Projects a desired joint velocity onto the constraints of eq. 3 for the next control step.

    With q_next = q + qd dt the result satisfies, per joint,
      1. |qd| <= qd_max,
      2. |qd - qd_prev| <= qdd_max dt,
      3. q_min <= q_next <= q_max, and from q_next the joint can still brake to rest inside the
         limits at qdd_max, so no later step is ever infeasible.

    Derivation (upper limit; the lower one is symmetric). From q_next, braking at qdd_max with the
    velocity held per step (v - qdd_max dt, v - 2 qdd_max dt, ..., 0) travels at most
    v^2 / (2 qdd_max). With gap g = q_max - q >= 0, a velocity v >= 0 is admissible if
        1.5 v dt + v^2 / (2 qdd_max) <= g,
    i.e. v <= v_pos = qdd_max (-1.5 dt + sqrt(2.25 dt^2 + 2 g / qdd_max)), which keeps a margin of
    0.5 v dt over the sufficient v dt + v^2 / (2 qdd_max). The result is
        qd = clip(qd_desired, max(qd_prev - qdd_max dt, -qd_max, -v_neg),
                              min(qd_prev + qdd_max dt, qd_max, v_pos)),
    computed as a clip to the speed/acceleration window followed by a final clip to the
    position-derived window [-v_neg, v_pos]. The two agree whenever the windows intersect; if a
    state not produced by this function (q moved externally) makes them disjoint, position and
    speed win over acceleration.

    Arguments are per joint, shape (n,); batch with `jax.vmap`. Jittable, no Python branching on
    values; dt must be > 0 (not checked under jit). Any finite or infinite qd_desired is accepted.

    Args:
      limits: the joint limits.
      q: current joint angles, rad, inside [q_min, q_max].
      qd_prev: velocity commanded at the previous step, rad/s (zero at episode start).
      qd_desired: desired velocity, rad/s: the filtered increment Delta a / dt.
      dt: control period, s.

    Returns:
      The commanded joint velocity qd for the next step, rad/s, shape (n,).
    """
    # Why the window is never empty (the fuzz test checks this numerically): suppose the previous
    # step obeyed the same bounds, i.e. 1.5 v' dt + v'^2 / (2 a) <= g' for v' = qd_prev > 0,
    # a = qdd_max, g' the previous gap; then g = g' - v' dt >= 0.5 v' dt + v'^2 / (2 a). Braking,
    # v = v' - a dt (when v' >= a dt), gives
    #   1.5 v dt + v^2 / (2 a) = 0.5 v' dt + v'^2 / (2 a) - a dt^2 <= g,
    # so v <= v_pos; when v' < a dt, qd_prev - a dt < 0 <= v_pos. Hence the lower end
    # qd_prev - a dt never exceeds v_pos, and likewise -v_neg never exceeds qd_prev + a dt; the
    # remaining pairs hold because -v_neg <= 0 <= v_pos and |qd_prev| <= qd_max. At episode start
    # qd_prev = 0 inside the limits, which satisfies the hypothesis, so it holds for every step.
    accel_step = limits.qdd_max * dt
    v_pos = _admissible_speed(limits.q_max - q, limits.qdd_max, dt)
    v_neg = _admissible_speed(q - limits.q_min, limits.qdd_max, dt)
    lower = jnp.maximum(qd_prev - accel_step, -limits.qd_max)
    upper = jnp.minimum(qd_prev + accel_step, limits.qd_max)
    qd = jnp.clip(qd_desired, lower, upper)
    return jnp.clip(qd, -v_neg, v_pos)


JERK_CHOICES = 9
"""Accelerations `limit_jerk` weighs per joint per step against the position limits, spread over one
step's jerk-limited reach (beside the desired one itself)."""


def brake_horizon(limits: JointLimits, jerk_max: float, dt: float) -> int:
    """`limit_jerk`'s look-ahead: steps in which any joint's jerk-limited brake passes rest.

    From any speed and acceleration inside the limits, with the acceleration ramped at
    ``jerk_max`` to -qdd_max. Ramping the acceleration from +qdd_max to -qdd_max takes
    2 qdd_max / (jerk dt) steps and adds at most qdd_max^2 / (2 jerk) to the speed; braking that
    speed at qdd_max takes the rest. Needs concrete limits (not traced).
    """
    qd_max, qdd_max = np.asarray(limits.qd_max, np.float64), np.asarray(limits.qdd_max, np.float64)
    ramp = 2.0 * qdd_max / (jerk_max * dt)
    brake = (qd_max + qdd_max**2 / (2.0 * jerk_max)) / (qdd_max * dt)
    return int(np.ceil(np.max(ramp + brake))) + 2


def _brakes_inside(
    gap: jax.Array,
    speed: jax.Array,
    accel: jax.Array,
    qdd_max: jax.Array,
    jerk_max: float | jax.Array,
    dt: float | jax.Array,
    horizon: int,
) -> jax.Array:
    """Whether a step at ``speed`` with ``accel``, ``gap`` short of a position limit, can brake.

    The gap is measured along the motion (rad). Braking: the acceleration ramped down at
    ``jerk_max`` to -qdd_max; eq. 3's speed bound towards the limit (`_admissible_speed`) must
    hold on this step and every later one, and the joint must come to rest within ``horizon``
    steps.

    ``speed`` and ``accel`` broadcast against ``gap`` (per joint, one column per candidate).
    """

    def step(carry, _):
        gap, speed, accel, ok = carry
        ok = ok & (speed <= _admissible_speed(gap, qdd_max, dt))
        gap = gap - speed * dt
        accel = jnp.maximum(accel - jerk_max * dt, -qdd_max)
        return (gap, speed + accel * dt, accel, ok), None

    shape = jnp.broadcast_shapes(gap.shape, speed.shape, accel.shape)
    start = (*(jnp.broadcast_to(x, shape) for x in (gap, speed, accel)), jnp.ones(shape, bool))
    (_, speed, _, ok), _ = jax.lax.scan(step, start, None, length=horizon, unroll=True)
    return ok & (speed <= 0.0)


def limit_jerk(
    limits: JointLimits,
    q: jax.Array,
    qd_desired: jax.Array,
    qd_prev: jax.Array,
    qdd_prev: jax.Array,
    jerk_max: float | jax.Array,
    dt: float | jax.Array,
    horizon: int | None = None,
) -> jax.Array:
    """Clips a desired joint velocity to what a jerk limit allows after the previous step.

    The step's acceleration a = (qd - qd_prev) / dt may differ from the previous one, qdd_prev,
    by at most jerk_max dt. Towards the speed limit it is also held to what can still be ramped
    down to zero at jerk_max before qd reaches qd_max: 1.5 a dt + a^2 / (2 jerk_max) <= qd_max -
    qd_prev, the rule `constrain_velocity` applies one derivative lower (and likewise towards
    -qd_max), so a full-speed approach ends on the speed limit without a jump in acceleration.
    Towards a position limit it is held to what leaves a jerk-limited brake: among
    `JERK_CHOICES` accelerations across the step's jerk-limited reach (and the desired one), the
    largest (smallest, towards q_min) after which the acceleration ramped down at jerk_max to
    -qdd_max keeps eq. 3's braking bound (`constrain_velocity`'s 3.) on every step until rest
    (`_brakes_inside`), so eq. 3 never has to brake harder than the jerk limit allows. Each step
    that passed leaves the next step's hardest choice passing too (the rest of the same brake),
    so from a start at rest inside the limits the jerk limit holds up to float rounding.
    Where both bounds cannot hold, the jerk bound wins. The limit is soft: `constrain_velocity`
    runs after it and wins where a state was not reached this way (a start at speed, a shield's
    brake).

    Args:
      limits: the joint limits.
      q: current joint angles, rad, shape (n,).
      qd_desired: desired velocity, rad/s, shape (n,).
      qd_prev: velocity commanded at the previous step, rad/s.
      qdd_prev: acceleration of the previous step, rad/s^2 (zero at episode start).
      jerk_max: the jerk limit, rad/s^3, > 0.
      dt: control period, s.
      horizon: the brakes' look-ahead in steps; None: `brake_horizon` (concrete limits only).

    Returns:
      The clipped desired velocity, rad/s, shape (n,).
    """
    if horizon is None:
        horizon = brake_horizon(limits, float(jerk_max), float(dt))
    up = _admissible_speed(limits.qd_max - qd_prev, jerk_max, dt)
    down = _admissible_speed(limits.qd_max + qd_prev, jerk_max, dt)
    qdd = jnp.clip((qd_desired - qd_prev) / dt, -down, up)
    low, high = qdd_prev - jerk_max * dt, qdd_prev + jerk_max * dt
    spread = jnp.linspace(0.0, 1.0, JERK_CHOICES)
    choices = jnp.concatenate(
        [low[:, None] + spread * (high - low)[:, None], jnp.clip(qdd, low, high)[:, None]], axis=1
    )
    qdd_max = limits.qdd_max[:, None]
    accel = jnp.clip(choices, -qdd_max, qdd_max)  # what eq. 3 would let each choice be
    speed = qd_prev[:, None] + accel * dt
    towards_max = _brakes_inside(
        (limits.q_max - q)[:, None], speed, accel, qdd_max, jerk_max, dt, horizon
    )
    towards_min = _brakes_inside(
        (q - limits.q_min)[:, None], -speed, -accel, qdd_max, jerk_max, dt, horizon
    )
    highest = jnp.max(jnp.where(towards_max, choices, -jnp.inf), axis=1)
    lowest = jnp.min(jnp.where(towards_min, choices, jnp.inf), axis=1)
    # No passing choice: the hardest brake within the jerk bound, and eq. 3 does the rest.
    qdd = jnp.clip(
        qdd,
        jnp.where(jnp.isfinite(lowest), lowest, high),
        jnp.where(jnp.isfinite(highest), highest, low),
    )
    qdd = jnp.clip(qdd, low, high)
    return qd_prev + qdd * dt


def step_positions(
    limits: JointLimits,
    q: jax.Array,
    qd_prev: jax.Array,
    qd_desired: jax.Array,
    dt: float | jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Applies `constrain_velocity` and integrates one control step.

    Args:
      limits: the joint limits.
      q: current joint angles, rad, shape (n,).
      qd_prev: velocity commanded at the previous step, rad/s.
      qd_desired: desired velocity, rad/s (the filtered increment Delta a / dt).
      dt: control period, s.

    Returns:
      (q_next, qd): the next joint angles q + qd dt, clipped to [q_min, q_max] against float
      rounding, and the commanded velocity qd, both shape (n,).
    """
    qd = constrain_velocity(limits, q, qd_prev, qd_desired, dt)
    q_next = jnp.clip(q + qd * dt, limits.q_min, limits.q_max)
    return q_next, qd


def command_step(
    limits: JointLimits,
    q: jax.Array,
    qd_prev: jax.Array,
    qdd_prev: jax.Array,
    qd_desired: jax.Array,
    dt: float | jax.Array,
    jerk_max: float = math.inf,
    horizon: int | None = None,
) -> tuple[jax.Array, jax.Array]:
    """A desired velocity as the env commands it: `limit_jerk`, then `step_positions`.

    Args:
      limits: the joint limits.
      q: current joint angles, rad, shape (n,).
      qd_prev: velocity commanded at the previous step, rad/s.
      qdd_prev: acceleration of the previous step, rad/s^2 (unused without a jerk limit).
      qd_desired: desired velocity, rad/s.
      dt: control period, s.
      jerk_max: the jerk limit, rad/s^3 (a Python math.inf, the default: none).
      horizon: `limit_jerk`'s brake look-ahead in steps (None: `brake_horizon`).

    Returns:
      (q_next, qd) as `step_positions`.
    """
    if jerk_max < math.inf:
        qd_desired = limit_jerk(limits, q, qd_desired, qd_prev, qdd_prev, jerk_max, dt, horizon)
    return step_positions(limits, q, qd_prev, qd_desired, dt)


def brake_step(
    limits: JointLimits,
    q: jax.Array,
    qd_prev: jax.Array,
    qdd_prev: jax.Array,
    dt: float | jax.Array,
    jerk_max: float | jax.Array = math.inf,
) -> tuple[jax.Array, jax.Array]:
    """One control step of braking to rest inside eq. 3's limits: the safety shield's failsafe.

    Without a jerk limit every joint decelerates at qdd_max (`step_positions` towards qd = 0).
    With one, each joint's acceleration moves at most jerk_max dt from qdd_prev towards
    -sign(qd) min(qdd_max, `_admissible_speed`(|qd|, jerk_max, dt)), the hardest deceleration
    that can still be ramped back to 0 at jerk_max before the speed reaches 0 (the rule
    `limit_jerk` applies towards the speed limits); the step that can end at rest, where -qd / dt
    lies inside that window and within jerk_max dt of 0 (so the acceleration's own return to 0 is
    jerk-limited too), ends there. From a state the jerk limit allows (|qdd| within what can be
    ramped down before a speed limit), no step exceeds the jerk limit and the joint is at rest
    within `brake_horizon` steps (tests/test_limits.py); eq. 3's projection runs last and brakes
    harder only near a position limit. At rest with qdd_prev = 0 the joint stays at rest.

    Args:
      limits: the joint limits.
      q: current joint angles, rad, shape (n,).
      qd_prev: velocity commanded at the previous step, rad/s.
      qdd_prev: acceleration of the previous step, rad/s^2 (unused without a jerk limit).
      dt: control period, s.
      jerk_max: the jerk limit, rad/s^3 (a Python math.inf, the default: none, as
        `EnvConfig.max_joint_jerk` has it; may be traced where finite).

    Returns:
      (q_next, qd): the braking step, as `step_positions` returns it.
    """
    if isinstance(jerk_max, float | int) and math.isinf(jerk_max):
        return step_positions(limits, q, qd_prev, jnp.zeros_like(qd_prev), dt)
    speed = jnp.abs(qd_prev)
    target = -jnp.sign(qd_prev) * jnp.minimum(
        limits.qdd_max, _admissible_speed(speed, jerk_max, dt)
    )
    low = jnp.maximum(qdd_prev - jerk_max * dt, -limits.qdd_max)
    high = jnp.minimum(qdd_prev + jerk_max * dt, limits.qdd_max)
    stop = -qd_prev / dt
    ends = (stop >= low) & (stop <= high) & (speed <= jerk_max * dt * dt)
    qdd = jnp.where(ends, stop, jnp.clip(target, low, high))
    return step_positions(limits, q, qd_prev, jnp.where(ends, 0.0, qd_prev + qdd * dt), dt)


def _read_numeric(mj_model: mujoco.MjModel, name: str, field: str, override_arg: str) -> np.ndarray:
    """Returns custom numeric `name`'s data, or raises a ValueError explaining the convention."""
    numeric_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if numeric_id < 0:
        raise ValueError(
            f"the model has no custom numeric {name!r} for {field}: add "
            f'<custom><numeric name="{name}" data="..."/></custom> to the MJCF (one value per '
            f"joint in joint_ids order, or one value for all), or pass {override_arg}"
        )
    adr = mj_model.numeric_adr[numeric_id]
    return np.array(mj_model.numeric_data[adr : adr + mj_model.numeric_size[numeric_id]])


def limits_from_model(
    mj_model: mujoco.MjModel,
    joint_ids: Sequence[int],
    qd_max_override: ArrayLike | None = None,
    qdd_max_override: ArrayLike | None = None,
) -> JointLimits:
    """Reads the joint limits of eq. 3 from a compiled MuJoCo model.

    q_min, q_max come from `jnt_range` (always radians after compilation, whatever the MJCF's
    `<compiler angle>`). qd_max and qdd_max come from the custom numerics `td3x_max_joint_velocity`
    (rad/s) and `td3x_max_joint_acceleration` (rad/s^2), each one value per joint in `joint_ids`
    order or a single value for all; numerics are raw numbers, never converted from degrees.

    Args:
      mj_model: the compiled model.
      joint_ids: ids of the controlled joints, each a limited hinge joint, distinct.
      qd_max_override: speed limits (scalar or (n,), rad/s); wins over the numeric, which may
        then be absent.
      qdd_max_override: acceleration limits (scalar or (n,), rad/s^2); wins over the numeric,
        which may then be absent.

    Returns:
      The limits, in the order of joint_ids.

    Raises:
      ValueError: for an empty, repeated or out-of-range joint id, a joint that is not a limited
        hinge, a missing numeric without override, or a value of the wrong size or not > 0 (naming
        the field).
    """
    ids = np.asarray(joint_ids)
    if ids.ndim != 1 or ids.size == 0 or not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"joint_ids must be a non-empty sequence of ints, got {joint_ids!r}")
    if len(set(ids.tolist())) != ids.size:
        raise ValueError(f"joint_ids must be distinct, got {ids.tolist()}")
    if np.any(ids < 0) or np.any(ids >= mj_model.njnt):
        raise ValueError(f"joint_ids must lie in [0, {mj_model.njnt}), got {ids.tolist()}")
    for j in ids.tolist():
        name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT, j)
        if mj_model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"joint_ids: joint {j} ({name!r}) is not a hinge joint")
        if not mj_model.jnt_limited[j]:
            raise ValueError(f"joint_ids: joint {j} ({name!r}) has no range (q_min, q_max)")

    def per_joint(override: ArrayLike | None, numeric: str, field: str, arg: str) -> np.ndarray:
        if override is not None:
            return _positive_per_joint(override, ids.size, arg)
        data = _read_numeric(mj_model, numeric, field, arg)
        return _positive_per_joint(data, ids.size, f"{field} (custom numeric {numeric!r})")

    qd_max = per_joint(qd_max_override, MAX_VELOCITY_NUMERIC, "qd_max", "qd_max_override")
    qdd_max = per_joint(qdd_max_override, MAX_ACCELERATION_NUMERIC, "qdd_max", "qdd_max_override")
    joint_range = np.asarray(mj_model.jnt_range[ids], dtype=np.float64)
    return make_joint_limits(joint_range[:, 0], joint_range[:, 1], qd_max, qdd_max)
