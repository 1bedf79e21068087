"""The "manual teaching" baseline: a teach-pendant via-point program of point-to-point moves.

The paper compares its learned trajectories with manual teaching. An operator teaching a pick in a
confined cell records a few via points and plays them back as PTP moves: each move a straight line
in joint space, all joints synchronized, at the controller's velocity and acceleration limits,
coming to rest at every taught point (a "fine" point, no blending). This module builds that program:
start -> via point(s) -> goal, each move a `td3x.baselines.retime.trapezoidal_segment` (or, with a
jerk limit, the S-curve `jerk_limited_segment` a jerk-limited controller runs), the whole
trajectory sampled at the env's control period.

Via points follow the operator's rule of thumb, "retreat, traverse, approach". The approach is
taught as a pre-approach point: the goal pose jogged back along the tool's approach axis (its z
axis) by 0.35 m, orientation held (`tool_retreat`; the shelf's cubbies are 0.32 m deep), from
where the last move goes straight in. The first of these programs whose moves are all
collision-free by the env's own test (`env.arm.configurations_free`, at a fine joint resolution) is
used, fewest via points first:

1. the scene's home configuration (``env.scene.home``), a safe retreat pose;
2. the pre-approach point;
3. the start with shoulder and elbow (J2, J3) at their home values: lift in place;
4. the goal with shoulder and elbow at their home values;
5. the pre-approach point, then a close approach point (0.15 m);
6. a far pre-approach point (0.5 m), then the pre-approach point;
7. home, then the pre-approach point;
8. the raised start, then the pre-approach point;
9. the raised start, then the raised goal.

If none fits, the operator jogs around: via points drawn (seeded) within 1 rad of home on every
joint, each followed by the pre-approach point, are tried. If those fail too, the operator teaches
a side approach, with more via points (`side_approaches`): the goal jogged horizontally toward the
robot's base axis by 0.45, 0.3, 0.2 and 0.1 m, orientation held, visited farthest first, so the arm
reaches in under whatever lies above the goal (the overhead scene's bar); first directly, then from
home. Failure is reported if all fail.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from td3x.baselines import retime
from td3x.baselines.rrt import CollisionChecker
from td3x.sim import geometry
from td3x.sim.arm import damped_least_squares
from td3x.sim.env import ArmReachEnv

_RAISED_JOINTS = (1, 2)
_RANDOM_BATCH = 64
_APPROACH_DISTANCES_M = (0.15, 0.35, 0.5)
_SIDE_DISTANCES_M = (0.1, 0.2, 0.3, 0.45)
_RANDOM_SPREAD_RAD = 1.0
_JOG_STEP_M = 0.02
_JOG_ITERATIONS = 2
_DAMPING = 1e-6


@dataclasses.dataclass(frozen=True)
class TeachingResult:
    """What `plan_teaching` returns.

    Attributes:
      q: the joint trajectory, shape (T+1, n), float64, rad, sampled at env.dt: q[0] = start,
        q[-1] = goal exactly; shape (0, n) on failure.
      via_points: the taught via points, shape (V, n), rad, in order (shape (0, n) on failure).
      via_indices: index into q of each via point, where the arm is at rest.
      success: whether a collision-free program was found.
      planning_time_s: wall-clock seconds spent choosing via points and sampling.
      collision_checks: number of configurations evaluated by `env.arm.configurations_free`.
      status: which program gave the via points (a `teaching_candidates` name or
        "random + pre-approach"), or why none was found.
    """

    q: np.ndarray
    via_points: np.ndarray
    via_indices: tuple[int, ...]
    success: bool
    planning_time_s: float
    collision_checks: int
    status: str


def _pose(env: ArmReachEnv, qs: np.ndarray) -> tuple[np.ndarray, Rotation]:
    pos, quat = env.arm.tool_poses(qs)
    return np.asarray(pos, np.float64), Rotation.from_quat(np.asarray(quat, np.float64))


def tool_retreat(
    env: ArmReachEnv,
    q: ArrayLike,
    distances: Sequence[float],
    direction: ArrayLike | None = None,
) -> np.ndarray:
    """The configurations reached by jogging the tool back along its approach axis (or a direction).

    A teach pendant's jog: the tool moves back along its own z axis (or along a given world-frame
    ``direction``) with its orientation held, followed in steps of at most 2 cm by damped
    least-squares inverse kinematics (two Gauss-Newton iterations per step, Jacobian from
    `env.arm.tool_jacobians`), so the arm stays on the branch of q; the configuration at each requested
    distance is recorded on the way. The results are via-point candidates, not checked for
    collisions or joint limits here; each is within about 1 cm and 0.01 rad of its jogged pose.

    Args:
      env: the env (its forward kinematics).
      q: the configuration to retreat from, shape (n,), rad.
      distances: how far to move the tool back, m, increasing, each > 0.
      direction: None: back along the tool's z axis; else the world-frame direction to move the
        tool in, shape (3,), nonzero (normalized here).

    Returns:
      One configuration per distance, shape (len(distances), n), float64, rad.
    """
    distances = np.asarray(distances, np.float64)
    if distances.ndim != 1 or distances.size == 0 or not np.all(np.diff(distances) > 0):
        raise ValueError(f"distances must be a non-empty increasing sequence, got {distances}")
    if distances[0] <= 0:
        raise ValueError(f"distances must be > 0, got {distances.tolist()}")
    q = np.array(q, np.float64)
    pos, rot = _pose(env, q[None])
    if direction is None:
        step = -rot[0].as_matrix()[:, 2]
    else:
        step = np.asarray(direction, np.float64)
        if step.shape != (3,) or not np.linalg.norm(step) > 0:
            raise ValueError(f"direction must be a nonzero 3-vector, got {step}")
        step = step / np.linalg.norm(step)
    out, reached = [], 0.0
    for distance in distances.tolist():
        steps = max(1, math.ceil((distance - reached) / _JOG_STEP_M))
        for d in np.linspace(reached, distance, steps + 1)[1:]:
            target = pos[0] + step * d
            for _ in range(_JOG_ITERATIONS):
                now_pos, now_rot = _pose(env, q[None])
                error = np.concatenate(
                    [target - now_pos[0], (rot[0] * now_rot[0].inv()).as_rotvec()]
                )
                jac = env.arm.tool_jacobians(q)[0]
                q = q + damped_least_squares(jac, error, _DAMPING)
        out.append(q.copy())
        reached = distance
    return np.stack(out)


def toward_base(env: ArmReachEnv, q: ArrayLike) -> np.ndarray:
    """The horizontal unit vector from the tool at ``q`` toward the robot's base (z) axis, (3,)."""
    pos, _ = _pose(env, np.asarray(q, np.float64)[None])
    horizontal = np.array([-pos[0, 0], -pos[0, 1], 0.0])
    norm = np.linalg.norm(horizontal)
    return horizontal / norm if norm > 0 else np.array([1.0, 0.0, 0.0])


def teaching_candidates(
    home: ArrayLike,
    start_q: ArrayLike,
    goal_q: ArrayLike,
    approach: ArrayLike,
) -> list[tuple[str, np.ndarray]]:
    """The operator's via-point programs, in the order they are tried (module docstring).

    Args:
      home: the scene's home configuration, shape (n,), rad.
      start_q: start configuration, shape (n,), rad.
      goal_q: goal configuration, shape (n,), rad.
      approach: the goal jogged back along the tool axis (`tool_retreat`) by 0.15 m, 0.35 m
        (the pre-approach point) and 0.5 m, shape (3, n), rad.

    Returns:
      (name, via points of shape (V, n)) pairs. "Raised" sets the shoulder and elbow (J2, J3)
      to their home values.
    """
    home = np.asarray(home, np.float64)
    close, near, far = np.asarray(approach, np.float64)
    joints = list(_RAISED_JOINTS)

    def raised(q: ArrayLike) -> np.ndarray:
        lifted = np.array(q, np.float64)
        lifted[joints] = home[joints]
        return lifted

    start_up, goal_up = raised(start_q), raised(goal_q)
    return [
        ("home", home[None]),
        ("pre-approach", near[None]),
        ("start raised", start_up[None]),
        ("goal raised", goal_up[None]),
        ("pre-approach + close approach", np.stack([near, close])),
        ("far pre-approach + pre-approach", np.stack([far, near])),
        ("home + pre-approach", np.stack([home, near])),
        ("start raised + pre-approach", np.stack([start_up, near])),
        ("start raised + goal raised", np.stack([start_up, goal_up])),
    ]


def side_approaches(home: ArrayLike, side: ArrayLike) -> list[tuple[str, np.ndarray]]:
    """The side-approach programs (module docstring), in the order they are tried.

    Args:
      home: the scene's home configuration, shape (n,), rad.
      side: the goal jogged toward the robot's base axis (`toward_base`) by 0.1, 0.2, 0.3 and
        0.45 m, shape (4, n), rad.

    Returns:
      (name, via points) pairs: the side points farthest first, directly and from home.
    """
    inward = np.asarray(side, np.float64)[::-1]
    home = np.asarray(home, np.float64)
    return [
        ("side approach", inward),
        ("home + side approach", np.concatenate([home[None], inward])),
    ]


def _program_free(checker: CollisionChecker, points: np.ndarray) -> bool:
    """Whether every via point and every straight move between consecutive points is free."""
    vias = points[1:-1]
    if not np.all(checker.free(vias)):
        return False
    return all(checker.segment_free(a, b) for a, b in zip(points[:-1], points[1:], strict=True))


def _program_trajectory(
    env: ArmReachEnv, points: np.ndarray, jerk_max: float | None
) -> tuple[np.ndarray, list[int]]:
    """PTP moves through the points, each at rest at both ends; returns (q, index of each point).

    Each move is trapezoidal, or jerk-limited (`retime.jerk_limited_segment`) with ``jerk_max``.
    """
    qd_max, qdd_max = np.asarray(env.limits.qd_max), np.asarray(env.limits.qdd_max)
    pieces, ends = [points[:1]], [0]
    for a, b in zip(points[:-1], points[1:], strict=True):
        move = (
            retime.trapezoidal_segment(a, b, qd_max, qdd_max, env.dt)
            if jerk_max is None
            else retime.jerk_limited_segment(a, b, qd_max, qdd_max, jerk_max, env.dt)
        )
        pieces.append(move[1:])
        ends.append(ends[-1] + len(move) - 1)
    return np.concatenate(pieces), ends


def plan_teaching(
    env: ArmReachEnv,
    start_q: ArrayLike,
    goal_q: ArrayLike,
    obstacles: geometry.Obstacles | None = None,
    seed: int = 0,
    resolution: float = 0.02,
    random_tries: int = 256,
    jerk_max: float | None = None,
) -> TeachingResult:
    """Builds the teach-pendant program start -> via point(s) -> goal and samples it at env.dt.

    Args:
      env: the env; its arm's `configurations_free` defines a collision, its limits the PTP moves.
      start_q: start configuration, shape (n,), rad (a problem's ``start_q``).
      goal_q: goal configuration, shape (n,), rad (a problem's ``target_q``).
      obstacles: the obstacle layout; None means the scene's own.
      seed: seed of the random via points tried after the rule-of-thumb candidates.
      resolution: joint resolution of the move checks, rad, > 0.
      random_tries: how many random via points to draw at most, >= 0.
      jerk_max: None: trapezoidal PTP moves (velocity and acceleration limits); a number
        (rad/s^3): jerk-limited S-curve moves from Ruckig, as a controller with a jerk limit runs
        them. The path is the same straight lines either way.

    Returns:
      The program; success False, with the reason in ``status``, when start or goal is invalid
      or no candidate gives collision-free moves.

    Raises:
      ValueError: start_q or goal_q is not n finite numbers, or random_tries < 0.
    """
    n = env.action_size
    start = np.asarray(start_q, np.float64)
    goal = np.asarray(goal_q, np.float64)
    for name, q in (("start_q", start), ("goal_q", goal)):
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"{name} must be {n} finite joint angles, got shape {q.shape}: {q}")
    if random_tries < 0:
        raise ValueError(f"random_tries must be >= 0, got {random_tries}")
    if jerk_max is not None and not jerk_max > 0:
        raise ValueError(f"jerk_max must be > 0 (or None for trapezoidal moves), got {jerk_max}")
    checker = CollisionChecker(env, obstacles, resolution)
    checker.warm_up()
    begin = time.perf_counter()

    def result(status: str, vias: np.ndarray | None) -> TeachingResult:
        if vias is None:
            q, via_points, indices = np.zeros((0, n)), np.zeros((0, n)), ()
        else:
            points = np.concatenate([start[None], vias, goal[None]])
            q, ends = _program_trajectory(env, points, jerk_max)
            via_points, indices = vias, tuple(ends[1:-1])
        return TeachingResult(
            q=q,
            via_points=via_points,
            via_indices=indices,
            success=vias is not None,
            planning_time_s=time.perf_counter() - begin,
            collision_checks=checker.checks,
            status=status,
        )

    error = checker.endpoint_error(start, goal)
    if error is not None:
        return result(error, None)
    home = np.asarray(env.scene.home, np.float64)
    approach = tool_retreat(env, goal, _APPROACH_DISTANCES_M)
    near = approach[1]
    candidates = teaching_candidates(home, start, goal, approach)
    for name, vias in candidates:
        if _program_free(checker, np.concatenate([start[None], vias, goal[None]])):
            return result(name, vias)
    rng = np.random.default_rng(seed)
    low, high = np.asarray(env.limits.q_min), np.asarray(env.limits.q_max)
    drawn = 0
    while drawn < random_tries:
        size = (min(_RANDOM_BATCH, random_tries - drawn), n)
        batch = np.clip(
            home + rng.uniform(-_RANDOM_SPREAD_RAD, _RANDOM_SPREAD_RAD, size), low, high
        )
        drawn += len(batch)
        for via in batch[checker.free(batch)]:
            vias = np.stack([via, near])
            if _program_free(checker, np.concatenate([start[None], vias, goal[None]])):
                return result("random + pre-approach", vias)
    side = tool_retreat(env, goal, _SIDE_DISTANCES_M, direction=toward_base(env, goal))
    for name, vias in side_approaches(home, side):
        if _program_free(checker, np.concatenate([start[None], vias, goal[None]])):
            return result(name, vias)
    return result(
        f"no collision-free via point: the {len(candidates)} rule-of-thumb candidates, "
        f"{random_tries} random via points and the side approaches all give a colliding move",
        None,
    )
