"""The observation, declared once: eq. 1's parts and td3x's additions, each a row of `FIELDS`.

Eq. 1 is s_t = [A, P, D, T]: the joint angles, the tool pose (position and (x, y, z, w)
quaternion), the pose error (the position difference to the target and the orientation error) and
three flags (collision, position reached, pose reached). An env observes the fields its
`td3x.sim.env.EnvConfig` names, in order; a new field is one row here (its size and how it is read
off the step), and the env's size, reset and step follow from it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from td3x.sim import rotations


@struct.dataclass
class Flags:
    """Eq. 1's T: what the step decided, as booleans.

    Attributes:
      collision: d_o <= r_D or a self-collision.
      position_reached: d_t <= r_T.
      pose_reached: the orientation error <= theta_T.
    """

    collision: jax.Array
    position_reached: jax.Array
    pose_reached: jax.Array


@dataclasses.dataclass(frozen=True)
class Field:
    """One part of the observation.

    Attributes:
      doc: what it holds.
      size: its length, from the joint count and the filter's section count.
      read: its value, from the arm state (`td3x.sim.env_state.ArmState`), the flags and the env's
        full-action increment per joint (rad).
    """

    doc: str
    size: Callable[[int, int], int]
    read: Callable[[Any, Flags, jax.Array], jax.Array]


FIELDS: dict[str, Field] = {
    "joint_angles": Field(
        "A: the joint angles (rad)", lambda joints, sections: joints, lambda arm, flags, inc: arm.q
    ),
    "tool_pose": Field(
        "P: tool position (m) and (x, y, z, w) quaternion",
        lambda joints, sections: 7,
        lambda arm, flags, inc: jnp.concatenate([arm.tool_pos, arm.tool_quat]),
    ),
    "pose_error": Field(
        "D: target position minus tool position (m), orientation error (rad)",
        lambda joints, sections: 4,
        lambda arm, flags, inc: jnp.concatenate(
            [arm.problem.target_pos - arm.tool_pos, arm.angle[None]]
        ),
    ),
    "flags": Field(
        "T: collision, position reached, pose reached (0 or 1)",
        lambda joints, sections: 3,
        lambda arm, flags, inc: jnp.stack(
            [flags.collision, flags.position_reached, flags.pose_reached]
        ).astype(jnp.float32),
    ),
    "joint_velocities": Field(
        "the joint velocities (rad/s)",
        lambda joints, sections: joints,
        lambda arm, flags, inc: arm.qd,
    ),
    "joint_accelerations": Field(
        "the last step's commanded joint accelerations (rad/s^2), which a jerk limit acts on",
        lambda joints, sections: joints,
        lambda arm, flags, inc: arm.qdd_cmd,
    ),
    "previous_action": Field(
        "the previous action, in [-1, 1] (zeros at the start)",
        lambda joints, sections: joints,
        lambda arm, flags, inc: arm.action,
    ),
    "filter_state": Field(
        "the Butterworth filter's delay lines over the full-action increment (2 per section and "
        "joint; none with the filter off)",
        lambda joints, sections: 2 * sections * joints,
        lambda arm, flags, inc: (arm.filter_state.z / inc).reshape(-1),
    ),
    "rotation_error": Field(
        "the rotation vector from the tool's orientation to the target's (rad, world frame): the "
        "direction of the orientation error, which eq. 1's D gives only as an angle",
        lambda joints, sections: 3,
        lambda arm, flags, inc: rotations.rotation_vector(arm.tool_quat, arm.problem.target_quat),
    ),
    "goal_joint_error": Field(
        "the problem's goal configuration minus the joint angles (rad; `Problem.target_q`, a "
        "collision-free solution of the target pose): the inverse-kinematics branch to arrive in",
        lambda joints, sections: joints,
        lambda arm, flags, inc: arm.problem.target_q - arm.q,
    ),
}
"""Every observable field by name."""

EQ1: tuple[str, ...] = ("joint_angles", "tool_pose", "pose_error", "flags")
"""The paper's observation, eq. 1: 20 floats for six joints."""
MARKOV: tuple[str, ...] = (*EQ1, "joint_velocities", "filter_state", "previous_action")
"""Eq. 1 and what else the next state depends on: 38 floats for six joints and a 2nd-order filter
(20 without the filter: its delay lines are empty)."""
NAMED: dict[str, tuple[str, ...]] = {"eq1": EQ1, "markov": MARKOV}
"""Named observations, usable where a field name is."""


def expand(names: Sequence[str]) -> tuple[str, ...]:
    """The fields of an observation given by field names and named sets (`NAMED`), in order.

    Raises:
      ValueError: an unknown or repeated name, naming the known ones.
    """
    fields = tuple(f for name in names for f in NAMED.get(name, (name,)))
    unknown = [f for f in fields if f not in FIELDS]
    if unknown or not fields or len(set(fields)) != len(fields):
        raise ValueError(
            f"observation must name distinct fields of {sorted(FIELDS)} or the sets "
            f"{sorted(NAMED)}, got {list(names)}"
        )
    return fields


def observation_size(names: Sequence[str], joints: int, sections: int) -> int:
    """The observation's length for the fields ``names``.

    Args:
      names: keys of `FIELDS`, in order.
      joints: the arm's joint count.
      sections: the action filter's second-order sections (0 with the filter off).
    """
    return sum(FIELDS[name].size(joints, sections) for name in names)


def observe(names: Sequence[str], arm: Any, flags: Flags, increment: jax.Array) -> jax.Array:
    """The observation: the fields ``names`` read off the step and concatenated, float32.

    Args:
      names: keys of `FIELDS`, in order.
      arm: the arm state after the step.
      flags: the step's flags.
      increment: the full-action joint increment (rad), per joint.
    """
    parts = [FIELDS[name].read(arm, flags, increment) for name in names]
    return jnp.concatenate(parts).astype(jnp.float32)
