"""The env's state types: what an episode carries and what a step reports.

The arm's state, the step constants a population may vary, and the step's measurements;
`td3x.sim.env.ArmReachEnv` reads and writes them.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
from flax import struct

from td3x.sim import filters, geometry, reward
from td3x.sim.problem_pool import Problem

if TYPE_CHECKING:
    from mujoco import mjx


@struct.dataclass
class ArmState:
    """Everything that evolves within an episode (brax's ``State.pipeline_state``).

    Attributes:
      q: joint angles (rad); in dynamic mode, the measured ones.
      qd: joint velocities (rad/s).
      q_cmd: the commanded joint angles after the constraint projection (rad).
      qd_cmd: the commanded joint velocities (rad/s), which the acceleration limit acts on.
      qdd_cmd: the last step's commanded acceleration (rad/s^2), which a jerk limit acts on
        (`EnvConfig.max_joint_jerk`; zeros at the start).
      filter_state: the Butterworth filter's delay lines.
      action: the last action taken, clipped to [-1, 1] (zeros at the start).
      servo_active: the fine-positioning servo has taken over (`EnvConfig.servo`; it keeps the
        arm to the episode's end).
      problem: the episode's start and target.
      obstacles: the episode's obstacles (jittered when domain randomization is on).
      tool_pos: tool position (m).
      tool_quat: tool orientation (x, y, z, w).
      d_t: distance from tool to target (m), eq. 4.
      angle: orientation error (rad), eq. 7.
      path_length: tool path length travelled so far in the episode (m).
      step: control steps taken in the episode.
      data: the MJX simulation state (dynamic mode only, else None).
    """

    q: jax.Array
    qd: jax.Array
    q_cmd: jax.Array
    qd_cmd: jax.Array
    qdd_cmd: jax.Array
    filter_state: filters.FilterState
    action: jax.Array
    servo_active: jax.Array
    problem: Problem
    obstacles: geometry.Obstacles
    tool_pos: jax.Array
    tool_quat: jax.Array
    d_t: jax.Array
    angle: jax.Array
    path_length: jax.Array
    step: jax.Array
    data: mjx.Data | None


@struct.dataclass
class EnvParams:
    """The constants a step reads that a population may vary within one compiled program.

    An env steps with its own (`ArmReachEnv.params`, the config's values) unless the state
    carries others in ``info[td3x.sim.wrappers.ENV_PARAMS_KEY]`` (`ArmReachEnv.params_with`).

    Attributes:
      reward: the composite reward's constants (its float fields may be arrays).
      filter: the Butterworth filter's coefficients (its order is the env's).
    """

    reward: reward.RewardConfig
    filter: filters.ButterworthFilter


@struct.dataclass
class StepStatus:
    """What a step measured and decided, beside the reward terms (all in ``state.metrics``).

    Attributes:
      d_t: distance from tool to target (m), eq. 4.
      angle: orientation error (rad), eq. 7.
      d_o: least distance of an arm capsule to an obstacle (m), eq. 8; +inf without obstacles.
      d_self: least distance between two non-adjacent arm capsules (m).
      collision: 1 when d_o <= r_D or d_self <= the self-collision margin.
      position_reached: 1 when d_t <= r_T.
      pose_reached: 1 when the orientation error <= theta_T.
      success: 1 when the env's task is met: the target reached (at its arrival speed, see
        `reward.arrived_flag`) without a collision; the episode terminates.
      executable: 1 when this step is an executable arrival (`criteria.EXECUTABLE`: the
        paper's tolerances, every joint at rest, no collision), whatever the env's task.
      eq17: 1 when this step meets the paper's eq. 17 (`criteria.EQ17`) without a collision.
      servo: 1 when the fine-positioning servo commanded this step (`EnvConfig.servo`).
      shield_intervened: 1 when the safety shield replaced this step's proposed motion by its
        braking step, or by a scaled one or a slide (`EnvConfig.shield`, ``shield_fractions``,
        ``shield_slide``; always 0 without it).
      shield_change: how much it changed the commanded velocity, max_j |qd_j - qd_proposed,j|
        (rad/s; 0 when it did not intervene).
      nan: 1 when the simulation went non-finite; the episode terminates with zero reward.
      path_length: tool path length travelled so far in the episode (m).
    """

    d_t: jax.Array
    angle: jax.Array
    d_o: jax.Array
    d_self: jax.Array
    collision: jax.Array
    position_reached: jax.Array
    pose_reached: jax.Array
    success: jax.Array
    executable: jax.Array
    eq17: jax.Array
    servo: jax.Array
    shield_intervened: jax.Array
    shield_change: jax.Array
    nan: jax.Array
    path_length: jax.Array


METRIC_KEYS: tuple[str, ...] = (*reward.TERMS, *(f.name for f in dataclasses.fields(StepStatus)))
"""Keys of ``state.metrics``: the reward terms, then the `StepStatus` fields."""
