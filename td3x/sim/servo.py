"""The terminal fine-positioning phase: a pose servo that takes the tool onto the target and stops.

Industrial controllers finish a move this way: the path planner brings the tool near, a fine
positioning loop puts it on the exact pose and brings the arm to rest. Here, inside a capture region
around the target (`ServoConfig.capture_radius`, ``capture_angle``), or wherever the straight joint
path to the target is verified clear (``clear_path_nodes``), the env hands the arm to the servo for
the rest of the episode. Its laws (`ServoConfig.law`):

- ``"proportional"``: each step the damped-least-squares joint step that closes the 6-D pose error,

      dq = J^T (J J^T + damping I)^-1 e,   e = [target_pos - tool_pos; rotation vector to target],

  on the tool Jacobian J of the jittable forward kinematics (closed form on the joint tree:
  `td3x.sim.kinematics.ArmKinematics.tool_jacobian`), commanded as the joint velocity
  ``gain * dq``; it vanishes with the error, so the arm comes to rest on the pose.
- ``"time_optimal"``: the target's joint angles are solved (`joint_goal`, DLS iterated from the
  current angles) and the arm moves to them on the straight joint path, accelerating while a
  brake under the acceleration and jerk limits can still stop it there (`path_acceleration`,
  `brake_distance`), so it arrives about as soon as those limits allow (the discrete law is within
  a few control periods of the continuous optimum) instead of closing a fixed share of the
  error per step.

Either command then passes eq. 3's projection (and the jerk limit) like any other, so no limit can
break, and its time counts in the episode's. The env checks each servo step's new configuration:
one that would come within ``margin`` of the danger zone (or of a self-collision) is replaced by
braking at the acceleration limit, so the servo stops short of an obstacle in its way rather than
hitting it. That guard looks one step ahead: an arm captured at speed may need more than the margin
to stop (a policy arriving at 2.7 rad/s needs about 0.36 rad), and only the safety shield
(`td3x.sim.env.EnvConfig.shield`), which checks the whole braking motion, rules the collision out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from td3x.sim import limits as joint_limits
from td3x.sim import rotations

PoseJacobian = Callable[[jax.Array], tuple[jax.Array, jax.Array, jax.Array]]
"""Joint angles (n,) -> the tool's position (3,), (x, y, z, w) quaternion (4,) and geometric
Jacobian (6, n) (linear, then angular velocity rows), jittable: the env's
`td3x.sim.kinematics.ArmKinematics.tool_jacobian`."""

LAWS = ("proportional", "time_optimal")
"""The servo's control laws (`ServoConfig.law`)."""

IK_TOLERANCE = 1e-3
"""A joint goal whose pose error (m and rad alike, 2-norm) is within this counts as solved."""

PATH_CHOICES = 33
"""Accelerations the time-optimal law weighs per step, spread over one step's jerk-limited reach."""


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """The fine-positioning phase's settings (`td3x.sim.env.EnvConfig.servo`).

    Attributes:
      capture_radius: the tool within this distance of the target (m) hands the arm to the servo.
      capture_angle: ... and within this orientation error (rad); pi, the default, takes any
        orientation (the wrist turns the tool in place).
      law: ``"proportional"`` commands ``gain`` times the DLS step; ``"time_optimal"`` solves
        the pose for its joint angles (``ik_iterations`` DLS steps) and moves there on a straight
        joint path, accelerating while a brake under the acceleration and jerk limits can still
        stop it at the goal (`profile_velocity`).
      gain: joint velocity per radian of remaining error (1/s); the error shrinks by about
        ``gain * dt`` per step (0.2 at 4/s and 50 ms), so gain * dt < 1. The time-optimal law
        settles its last millimetres this way.
      damping: the DLS damping (m^2 and rad^2 alike), which bounds the step near singularities.
      margin: a servo step that would bring d_o within r_D + margin (or the self-distance within
        its margin + margin) brakes instead (m).
      ik_iterations: the time-optimal law's DLS iterations per control step, from the current
        joint angles.
      braking: the share of the acceleration and jerk limits the time-optimal law plans its
        braking with; the rest absorbs the control period's lag.
      clear_path_nodes: 0 (the default): the capture region alone hands the arm over. N > 0:
        so does a clear way, wherever it is: the straight joint path to the target's joint
        angles (``ik_iterations`` DLS steps, converged to `IK_TOLERANCE`) verified
        collision-free through N evenly spaced configurations by the shield's swept-margin check
        (`td3x.sim.shield.Shield.verify`), as a planner connects to its goal once it can.
    """

    capture_radius: float = 0.05
    capture_angle: float = math.pi
    gain: float = 4.0
    damping: float = 1e-3
    margin: float = 0.01
    law: str = "proportional"
    ik_iterations: int = 8
    braking: float = 0.7
    clear_path_nodes: int = 0

    def __post_init__(self):
        """Refuses settings the servo cannot run with, naming the field."""
        for name in ("capture_radius", "capture_angle", "gain", "damping", "margin"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ServoConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.law not in LAWS:
            raise ValueError(f"ServoConfig.law must be one of {LAWS}, got {self.law!r}")
        if not (isinstance(self.ik_iterations, int) and self.ik_iterations >= 1):
            raise ValueError(
                f"ServoConfig.ik_iterations must be an int >= 1, got {self.ik_iterations}"
            )
        if not 0 < self.braking <= 1:
            raise ValueError(f"ServoConfig.braking must be in (0, 1], got {self.braking}")
        if not (isinstance(self.clear_path_nodes, int) and self.clear_path_nodes in range(0, 1025)):
            raise ValueError(
                f"ServoConfig.clear_path_nodes must be an int in 0..1024, got {self.clear_path_nodes}"
            )
        if self.clear_path_nodes == 1:
            raise ValueError("ServoConfig.clear_path_nodes must be 0 or >= 2 (the path's two ends)")


def parse_fields(pairs: Sequence[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` strings (a command line's) as `ServoConfig` fields, each of its type.

    Raises:
      ValueError: a string without ``=``, an unknown field, or a value of the wrong type.
    """
    defaults = ServoConfig()
    fields = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not hasattr(defaults, name):
            known = [f.name for f in dataclasses.fields(ServoConfig)]
            raise ValueError(f"servo setting {pair!r}: expected FIELD=VALUE with FIELD in {known}")
        kind = type(getattr(defaults, name))
        try:
            fields[name] = kind(value)
        except ValueError:
            raise ValueError(f"servo setting {pair!r}: {name} takes a {kind.__name__}") from None
    ServoConfig(**fields)
    return fields


def pose_error(
    tool_pos: jax.Array, tool_quat: jax.Array, target_pos: jax.Array, target_quat: jax.Array
) -> jax.Array:
    """The 6-D error from the tool's pose to the target's: position (m), then rotation vector (rad).

    The rotation vector is the axis times the angle of the shortest rotation from the tool's
    orientation to the target's, in the world frame (quaternions (x, y, z, w)).
    """
    rotation = rotations.rotation_vector(tool_quat, target_quat)
    return jnp.concatenate([target_pos - tool_pos, rotation])


def proportional_velocity(
    config: ServoConfig,
    pose_jacobian: PoseJacobian,
    q: jax.Array,
    target: tuple[jax.Array, jax.Array],
) -> jax.Array:
    """The proportional law's joint velocity (n,): ``gain`` times the DLS step towards `target`.

    Args:
      config: the servo's settings.
      pose_jacobian: the tool pose and Jacobian at joint angles (`PoseJacobian`).
      q: the joint angles (n,).
      target: the target position (3,), m, and orientation (4,), (x, y, z, w).

    Returns:
      The commanded joint velocity, rad/s, before eq. 3's projection.
    """
    return config.gain * dls_step(config, pose_jacobian, q, *target)


def dls_step(
    config: ServoConfig,
    pose_jacobian: PoseJacobian,
    q: jax.Array,
    target_pos: jax.Array,
    target_quat: jax.Array,
) -> jax.Array:
    """The damped-least-squares joint step ``J^T (J J^T + damping I)^-1 e`` at q (n,), rad."""
    tool_pos, tool_quat, jac = pose_jacobian(q)
    error = pose_error(tool_pos, tool_quat, target_pos, target_quat)
    gram = jac @ jac.T + config.damping * jnp.eye(6, dtype=jac.dtype)
    return jac.T @ jnp.linalg.solve(gram, error)


def joint_goal(
    config: ServoConfig,
    pose_jacobian: PoseJacobian,
    q: jax.Array,
    target_pos: jax.Array,
    target_quat: jax.Array,
    limits: joint_limits.JointLimits,
) -> jax.Array:
    """Joint angles (n,) of the target pose from q: ``ik_iterations`` DLS steps, in the limits."""

    def iterate(_, qk):
        step = dls_step(config, pose_jacobian, qk, target_pos, target_quat)
        return jnp.clip(qk + step, limits.q_min, limits.q_max)

    return jax.lax.fori_loop(0, config.ik_iterations, iterate, q)


def solves(
    pose_jacobian: PoseJacobian,
    goal: jax.Array,
    target_pos: jax.Array,
    target_quat: jax.Array,
) -> jax.Array:
    """Whether the pose at joint angles `goal` is within `IK_TOLERANCE` of the target."""
    tool_pos, tool_quat, _ = pose_jacobian(goal)
    error = pose_error(tool_pos, tool_quat, target_pos, target_quat)
    return jnp.linalg.norm(error) <= IK_TOLERANCE


def with_fields(own: Any, fields: Mapping[str, Any]) -> dict[str, Any]:
    """A run's servo setting (True, None or a mapping of `ServoConfig` fields) with `fields` on top."""
    return {**(own if isinstance(own, Mapping) else {}), **fields}


def merge(base: Any, over: Any) -> Any:
    """The servo setting `over` given on top of `base` (a preset's or a config file's).

    A setting is off (None or False), on with the defaults (True), or on with a mapping of
    `ServoConfig` fields. A mapping `over` adds its fields to `base`'s and turns the servo on;
    True turns it on and keeps `base`'s fields; off turns it off.
    """
    if over is True:
        return base if isinstance(base, Mapping) else True
    if isinstance(over, Mapping):
        return with_fields(base, over)
    return over


def _stop_from_coasting(speed: jax.Array, accel: jax.Array, jerk: jax.Array) -> jax.Array:
    """Distance to rest from `speed` >= 0 at zero acceleration, braking under `accel` and `jerk`.

    The deceleration ramps up at `jerk` and back down; it reaches `accel` only when speed >
    accel^2 / jerk, and the distance is speed * sqrt(speed / jerk) below that, else
    speed^2 / (2 accel) + speed * accel / (2 jerk).
    """
    ramp = speed * jnp.sqrt(speed / jerk)
    trapezoid = speed * speed / (2.0 * accel) + speed * accel / (2.0 * jerk)
    return jnp.where(speed <= accel * accel / jerk, ramp, trapezoid)


def brake_distance(
    speed: jax.Array, accel: jax.Array, limit: jax.Array, jerk: jax.Array
) -> jax.Array:
    """Displacement until rest when the fastest jerk-limited brake starts now, from (speed, accel).

    One dimension, signed (a negative speed brakes to a negative displacement); `limit` and
    `jerk` bound the acceleration and its rate. Moving forwards: a positive acceleration is first
    ramped to zero; a negative one is read as a point on the ramp of a brake begun at the speed
    ``speed + accel^2 / (2 jerk)``, unless it brakes so hard that rest comes before it can be
    ramped off (then the displacement until the speed crosses zero).
    """
    forward = speed >= 0
    v = jnp.abs(speed)
    a = jnp.where(forward, accel, -accel)
    t_off = jnp.maximum(a, 0.0) / jerk
    ramped = v + 0.5 * a * t_off
    pushing = v * t_off + 0.5 * a * t_off**2 - jerk * t_off**3 / 6.0
    pushing = pushing + _stop_from_coasting(ramped, limit, jerk)
    b = jnp.minimum(a, 0.0)
    t_on = -b / jerk
    begun = v + b * b / (2.0 * jerk)
    on_ramp = _stop_from_coasting(begun, limit, jerk) - (begun * t_on - jerk * t_on**3 / 6.0)
    t_hard = (-b - jnp.sqrt(jnp.maximum(b * b - 2.0 * jerk * v, 0.0))) / jerk
    hard = v * t_hard + 0.5 * b * t_hard**2 + jerk * t_hard**3 / 6.0
    braking = jnp.where(v >= b * b / (2.0 * jerk), on_ramp, hard)
    distance = jnp.where(a > 0, pushing, braking)
    return jnp.where(forward, distance, -distance)


def path_acceleration(
    config: ServoConfig,
    distance: jax.Array,
    speed: jax.Array,
    accel: jax.Array,
    limits: tuple[jax.Array, jax.Array, jax.Array],
    dt: float | jax.Array,
) -> jax.Array:
    """The time-optimal law's next acceleration along a straight path `distance` >= 0 long.

    Among the accelerations one jerk-limited step can reach (a grid of `PATH_CHOICES`, and the
    one that moves ``gain * dt`` of the distance, which settles the last millimetres), the largest
    after which a brake started at the next step still stops at or before the end; where none
    does, the hardest brake. `limits` are the path's (speed, acceleration, jerk) bounds.
    """
    top_speed, accel_max, jerk_max = limits
    reach = jerk_max * dt
    grid = accel + reach * jnp.linspace(-1.0, 1.0, PATH_CHOICES)
    settle = jnp.clip((config.gain * distance - speed) / dt, accel - reach, accel + reach)
    choices = jnp.clip(jnp.append(grid, settle), -accel_max, accel_max)
    speeds = jnp.clip(speed + choices * dt, -top_speed, top_speed)
    choices = (speeds - speed) / dt
    stops = brake_distance(speeds, choices, accel_max, jerk_max) <= distance - speeds * dt
    return jnp.where(jnp.any(stops), jnp.max(jnp.where(stops, choices, -jnp.inf)), jnp.min(choices))


def profile_velocity(
    config: ServoConfig,
    remaining: jax.Array,
    qd: jax.Array,
    qdd: jax.Array,
    limits: joint_limits.JointLimits,
    jerk_max: float | jax.Array,
    dt: float | jax.Array,
) -> jax.Array:
    """The time-optimal law's joint velocity (n,) along the straight joint path `remaining` (rad).

    The arm's velocity qd and acceleration qdd are read along the path; its bounds are what every
    joint allows over its share of the direction, ``braking`` times so for acceleration and jerk
    (an infinite jerk limit is read as 1e9 rad/s^3); `path_acceleration` picks the step.
    """
    distance = jnp.linalg.norm(remaining)
    direction = remaining / jnp.maximum(distance, 1e-12)
    share = jnp.maximum(jnp.abs(direction), 1e-12)
    bounds = (
        jnp.min(limits.qd_max / share),
        config.braking * jnp.min(limits.qdd_max / share),
        config.braking * jnp.min(jnp.minimum(jerk_max, 1e9) / share),
    )
    speed = direction @ qd
    accel = path_acceleration(config, distance, speed, direction @ qdd, bounds, dt)
    return direction * (speed + accel * dt)
