"""The terminal fine-positioning phase: a pose servo that takes the tool onto the target and stops.

Industrial controllers finish a move this way: the path planner brings the tool near, a fine
positioning loop puts it on the exact pose and brings the arm to rest. Here, inside a capture region
around the target (`ServoConfig.capture_radius`, ``capture_angle``), the env hands the arm to the
servo for the rest of the episode: each step it takes the damped-least-squares joint step that
closes the 6-D pose error,

    dq = J^T (J J^T + damping I)^-1 e,   e = [target_pos - tool_pos; rotation vector to target],

on the tool Jacobian J of the jittable forward kinematics (autodiff: `jacobian`), and commands the
joint velocity ``gain * dq``. The command then passes eq. 3's projection like any other, so no
limit can break, and it vanishes with the error, so the arm comes to rest on the pose. Its time
counts in the episode's. The env checks each servo step's new configuration: one that would come
within ``margin`` of the danger zone (or of a self-collision) is replaced by braking at the
acceleration limit, so the servo stops short of an obstacle in its way rather than hitting it.
That guard looks one step ahead: an arm captured at speed may need more than the margin to stop
(a policy arriving at 2.7 rad/s needs about 0.36 rad), and only the safety shield
(`td3x.sim.env.EnvConfig.shield`), which checks the whole braking motion, rules the collision out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from td3x.sim import rotations


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """The fine-positioning phase's settings (`td3x.sim.env.EnvConfig.servo`).

    Attributes:
      capture_radius: the tool within this distance of the target (m) hands the arm to the servo.
      capture_angle: ... and within this orientation error (rad); pi, the default, takes any
        orientation (the wrist turns the tool in place).
      gain: joint velocity per radian of the DLS step (1/s); the error shrinks by about
        ``gain * dt`` per step (0.2 at 4/s and 50 ms), so gain * dt < 1.
      damping: the DLS damping (m^2 and rad^2 alike), which bounds the step near singularities.
      margin: a servo step that would bring d_o within r_D + margin (or the self-distance within
        its margin + margin) brakes instead (m).
    """

    capture_radius: float = 0.05
    capture_angle: float = math.pi
    gain: float = 4.0
    damping: float = 1e-3
    margin: float = 0.01

    def __post_init__(self):
        """Refuses settings the servo cannot run with, naming the field."""
        for name in ("capture_radius", "capture_angle", "gain", "damping", "margin"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ServoConfig.{name} must be >= 0, got {getattr(self, name)}")


def pose_error(
    tool_pos: jax.Array, tool_quat: jax.Array, target_pos: jax.Array, target_quat: jax.Array
) -> jax.Array:
    """The 6-D error from the tool's pose to the target's: position (m), then rotation vector (rad).

    The rotation vector is the axis times the angle of the shortest rotation from the tool's
    orientation to the target's, in the world frame (quaternions (x, y, z, w)).
    """
    relative = rotations.quat_mul_xyzw(target_quat, rotations.quat_conjugate_xyzw(tool_quat))
    relative = jnp.where(relative[3] < 0, -relative, relative)
    vector = relative[:3]
    sin_half = jnp.linalg.norm(vector)
    angle = 2.0 * jnp.arctan2(sin_half, relative[3])
    # angle / sin(angle / 2) -> 2 as the angle -> 0; the guard keeps the gradient finite there.
    scale = jnp.where(sin_half > 1e-7, angle / jnp.maximum(sin_half, 1e-7), 2.0)
    return jnp.concatenate([target_pos - tool_pos, scale * vector])


def jacobian(pose: Callable[[jax.Array], tuple[jax.Array, jax.Array]], q: jax.Array) -> jax.Array:
    """The tool's geometric Jacobian (6, n): linear velocity, then world angular velocity.

    Args:
      pose: joint angles -> (tool position (3,), quaternion (4,) (x, y, z, w)), jittable.
      q: the joint angles (n,).

    Returns:
      Rows 0-2 d(position)/dq; rows 3-5 omega per unit joint speed, ``2 vec(dquat ⊗ quat*)``.
    """
    _, quat = pose(q)
    dpos, dquat = jax.jacfwd(pose)(q)
    conj = rotations.quat_conjugate_xyzw(quat)
    angular = jax.vmap(lambda d: 2.0 * rotations.quat_mul_xyzw(d, conj)[:3], in_axes=1, out_axes=1)
    return jnp.concatenate([dpos, angular(dquat)], axis=0)


def velocity(
    config: ServoConfig,
    pose: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
    q: jax.Array,
    target_pos: jax.Array,
    target_quat: jax.Array,
) -> jax.Array:
    """The servo's joint velocity command: ``gain`` times the DLS step that closes the pose error.

    Args:
      config: the servo's settings.
      pose: joint angles -> (tool position, quaternion), jittable (the env's forward kinematics).
      q: the joint angles (n,).
      target_pos: the target position (3,), m.
      target_quat: the target orientation (4,), (x, y, z, w).

    Returns:
      The commanded joint velocity (n,), rad/s, before eq. 3's projection.
    """
    tool_pos, tool_quat = pose(q)
    error = pose_error(tool_pos, tool_quat, target_pos, target_quat)
    jac = jacobian(pose, q)
    gram = jac @ jac.T + config.damping * jnp.eye(6, dtype=jac.dtype)
    return config.gain * (jac.T @ jnp.linalg.solve(gram, error))
