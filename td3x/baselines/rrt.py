"""RRT-Connect in joint space against the env's own collision model: the sampling-based baseline.

The paper compares its learned trajectories with RRT. This module plans that baseline with OMPL's
RRT-Connect (`ompl` 2.0.1, OMPL's own nanobind wheel) rather than a home-made tree: OMPL is a
well-kept, widely tested planner library, so a weak baseline cannot be blamed on our planner code.
What *is* ours is the collision model, and it is the env's own: a configuration is valid exactly
when `Arm.configurations_free` says so (joint limits, d_o > r_D, self-distance > margin),
the same test that ends an episode with a collision. The learned policy and RRT therefore answer
to one definition of "collision-free".

Motion validity: the straight joint-space segment q0 -> q1 is checked at every configuration
``q0 + k/m (q1 - q0)``, k = 1..m, with m = ceil(max_i |q1_i - q0_i| / resolution), so no joint
moves more than ``resolution`` (0.02 rad by default, about 1.8 cm at the FR5's 0.92 m reach)
between two checked configurations. The points of one segment go to the env in one batch (a few
large batches are far cheaper than many single calls); a coarse subset goes first, so a blocked
segment, the common case while the trees try to connect, usually costs one small batch.

Path shortcutting uses OMPL's `PathSimplifier` with the same motion validator, in a fixed number of
passes (random vertex shortcuts `reduceVertices`, per-joint partial shortcuts `partialShortcutPath`,
`collapseCloseVertices`), not its time-bounded `simplify`, so the result depends on the seed only,
not on the machine's speed. No B-spline smoothing: the result stays a short polyline of waypoints
whose straight segments were all checked; `td3x.baselines.retime` turns it into a timed trajectory.

OMPL 2.0.1 details this relies on: ``ompl.util.RNG.setSeed`` reseeds the global seed generator
even after sampling has started (it logs a misleading "Random number generation already started"
error, which is silenced here), so seeding before building the planner makes every call
deterministic; OMPL ignores seed 0, so OMPL gets ``seed + 1``. A Python subclass of
``ompl.base.MotionValidator`` overrides only the two-state ``checkMotion``, which is what
RRT-Connect and the simplifier passes used here call; its built-in motion counters are not
updated from Python, so collision checks are counted here.
"""

from __future__ import annotations

import dataclasses
import math
import time
import weakref

import numpy as np
from numpy.typing import ArrayLike
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from td3x.sim import geometry
from td3x.sim.env import ArmReachEnv

_COARSE_BATCH = 16
_FINE_BATCH = 64
_SIMPLIFY_PASSES = 5
_WARM_ENVS: weakref.WeakSet = weakref.WeakSet()


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """What a geometric planner returns.

    Attributes:
      path: waypoints, shape (K, n), float64, rad; path[0] is the start and path[-1] the goal
        exactly, every straight segment between consecutive waypoints checked collision-free.
        Shape (0, n) when planning failed.
      success: whether a collision-free path from start to goal was found.
      planning_time_s: wall-clock seconds spent, checks and shortcutting included.
      collision_checks: number of configurations evaluated by `env.arm.configurations_free`.
      status: OMPL's planner status ("Exact solution", "Timeout", ...) or why planning did not
        start (start or goal invalid).
    """

    path: np.ndarray
    success: bool
    planning_time_s: float
    collision_checks: int
    status: str


def segment_configurations(q0: ArrayLike, q1: ArrayLike, resolution: float) -> np.ndarray:
    """The configurations at which a straight joint-space segment is checked.

    Args:
      q0: segment start, shape (n,), rad (not included in the result).
      q1: segment end, shape (n,), rad (the last row of the result).
      resolution: the most any joint may move between two consecutive configurations, rad, > 0.

    Returns:
      ``q0 + k/m (q1 - q0)`` for k = 1..m, shape (m, n), m = max(1, ceil(max|q1 - q0| /
      resolution)).
    """
    if resolution <= 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    m = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / resolution))
    t = np.arange(1, m + 1, dtype=np.float64)[:, None] / m
    points = q0 + t * (q1 - q0)
    points[-1] = q1
    return points


def densify_path(path: ArrayLike, resolution: float) -> np.ndarray:
    """A waypoint path re-interpolated along its straight segments.

    Args:
      path: waypoints, shape (K, n), K >= 1, rad.
      resolution: the most any joint moves between consecutive output rows, rad, > 0.

    Returns:
      path[0] followed by `segment_configurations` of every segment, shape (M, n); it contains
      every waypoint.
    """
    path = np.asarray(path, np.float64)
    if path.ndim != 2 or len(path) == 0:
        raise ValueError(f"path must have shape (K, n) with K >= 1, got {path.shape}")
    pieces = [path[:1]]
    pieces += [
        segment_configurations(a, b, resolution) for a, b in zip(path[:-1], path[1:], strict=True)
    ]
    return np.concatenate(pieces)


class CollisionChecker:
    """Counts and batches validity checks through `env.arm.configurations_free`.

    Attributes:
      env: the env whose arm's `configurations_free` defines validity.
      obstacles: the layout checked against; None means the scene's own.
      resolution: joint resolution of segment checks, rad.
      checks: configurations evaluated so far.
    """

    def __init__(
        self,
        env: ArmReachEnv,
        obstacles: geometry.Obstacles | None = None,
        resolution: float = 0.02,
    ):
        """Wraps an env's collision test.

        Args:
          env: the env whose arm's `configurations_free` defines validity.
          obstacles: the layout to check against; None means the scene's own.
          resolution: joint resolution of segment checks, rad, > 0.
        """
        if resolution <= 0:
            raise ValueError(f"resolution must be > 0, got {resolution}")
        self.env = env
        self.obstacles = obstacles
        self.resolution = resolution
        self.checks = 0

    def free(self, qs: np.ndarray) -> np.ndarray:
        """Whether each configuration is valid (joint limits, d_o > r_D, self-distance > margin).

        Args:
          qs: configurations, shape (B, n) (or (n,) for one), rad.

        Returns:
          A bool array of shape (B,).
        """
        qs = np.asarray(qs).reshape(-1, self.env.action_size)
        self.checks += len(qs)
        return self.env.arm.configurations_free(qs, self.obstacles)

    def segment_free(self, q0: ArrayLike, q1: ArrayLike) -> bool:
        """Whether the straight segment q0 -> q1 is valid at the checker's resolution.

        A spread-out subset of at most 16 configurations (the endpoint q1 among them) is checked
        first, then the rest in batches of at most 64, stopping at the first invalid one. Fixed
        batch sizes keep the env's jitted distance function at two compiled shapes.

        Args:
          q0: segment start, shape (n,), rad, assumed valid (not checked).
          q1: segment end, shape (n,), rad.

        Returns:
          Whether every checked configuration is valid.
        """
        points = segment_configurations(q0, q1, self.resolution)
        stride = max(1, math.ceil(len(points) / _COARSE_BATCH))
        coarse = np.zeros(len(points), bool)
        coarse[stride - 1 :: stride] = True
        coarse[-1] = True
        if not np.all(self.free(points[coarse])):
            return False
        rest = points[~coarse]
        return all(
            np.all(self.free(rest[i : i + _FINE_BATCH])) for i in range(0, len(rest), _FINE_BATCH)
        )

    def endpoint_error(self, start: np.ndarray, goal: np.ndarray) -> str | None:
        """Why a plan from ``start`` to ``goal`` cannot exist (an endpoint invalid), else None."""
        free = self.free(np.stack([start, goal]))
        for name, q, ok in (("start", start, free[0]), ("goal", goal, free[1])):
            if not ok:
                return (
                    f"invalid {name}: {name} configuration {q.tolist()} is in collision or "
                    "outside the joint limits"
                )
        return None

    def warm_up(self) -> None:
        """Compiles the env's distances for the padded batch sizes 16, 32, 64 outside any clock."""
        if self.env in _WARM_ENVS:
            return
        for size in (_COARSE_BATCH, _COARSE_BATCH + 1, _FINE_BATCH):
            self.env.arm.configurations_free(np.repeat(self.env.scene.home[None], size, 0))
        _WARM_ENVS.add(self.env)


class _EnvMotionValidator(ob.MotionValidator):
    """OMPL motion validator that checks straight segments through a `CollisionChecker`."""

    def __init__(self, si: ob.SpaceInformation, checker: CollisionChecker, n: int):
        super().__init__(si)
        self._checker = checker
        self._n = n

    def checkMotion(self, s1: ob.State, s2: ob.State) -> bool:
        """Whether the segment s1 -> s2 is collision-free at the checker's resolution."""
        return self._checker.segment_free(_to_array(s1, self._n), _to_array(s2, self._n))


def _to_array(state: ob.State, n: int) -> np.ndarray:
    return np.array([state[i] for i in range(n)], np.float64)


def _set_state(state: ob.State, q: np.ndarray) -> None:
    for i, value in enumerate(q.tolist()):
        state[i] = value


def _seed_ompl(seed: int) -> None:
    """Seeds OMPL's global RNG, silencing OMPL 2.0.1's spurious 'already started' error."""
    if not 0 <= seed < 2**32 - 1:
        raise ValueError(f"seed must lie in [0, 2**32 - 1), got {seed}")
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(seed + 1)  # OMPL ignores 0
    finally:
        ou.setLogLevel(level)


def _check_configuration(q: ArrayLike, n: int, name: str) -> np.ndarray:
    q = np.asarray(q, np.float64)
    if q.shape != (n,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be {n} finite joint angles, got shape {q.shape}: {q}")
    return q


def plan_rrt_connect(
    env: ArmReachEnv,
    start_q: ArrayLike,
    goal_q: ArrayLike,
    obstacles: geometry.Obstacles | None = None,
    time_limit_s: float = 5.0,
    seed: int = 0,
    resolution: float = 0.02,
    simplify: bool = True,
) -> PlanResult:
    """Plans a collision-free joint-space path with OMPL's RRT-Connect, then shortcuts it.

    The joint box is the env's [q_min, q_max]; the distance is Euclidean in joint space; the
    extension range is OMPL's default (a fifth of the box diagonal). Same seed, same env and
    inputs give the same path (unless the time limit cuts the search).

    Args:
      env: the env; its arm's `configurations_free` defines a valid configuration.
      start_q: start configuration, shape (n,), rad (a problem's ``start_q``).
      goal_q: goal configuration, shape (n,), rad (a problem's ``target_q``).
      obstacles: the obstacle layout; None means the scene's own.
      time_limit_s: RRT-Connect's time budget, seconds, > 0 (shortcutting comes on top).
      seed: seed of OMPL's sampler and simplifier, in [0, 2**32 - 1).
      resolution: joint resolution of motion checks, rad, > 0.
      simplify: whether to shortcut the path with OMPL's `PathSimplifier`.

    Returns:
      The plan; success False (path of shape (0, n)) when start or goal is invalid or no exact
      solution is found in time, with the reason in ``status``.

    Raises:
      ValueError: start_q or goal_q is not n finite numbers, or time_limit_s, seed or resolution
        is out of range.
    """
    n = env.action_size
    start = _check_configuration(start_q, n, "start_q")
    goal = _check_configuration(goal_q, n, "goal_q")
    if time_limit_s <= 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s}")
    checker = CollisionChecker(env, obstacles, resolution)
    checker.warm_up()
    begin = time.perf_counter()

    def failure(status: str) -> PlanResult:
        return PlanResult(
            path=np.zeros((0, n)),
            success=False,
            planning_time_s=time.perf_counter() - begin,
            collision_checks=checker.checks,
            status=status,
        )

    error = checker.endpoint_error(start, goal)
    if error is not None:
        return failure(error)

    _seed_ompl(seed)
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_WARN)
    try:
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for i, (lo, hi) in enumerate(
            zip(np.asarray(env.limits.q_min), np.asarray(env.limits.q_max), strict=True)
        ):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(lambda state: bool(checker.free(_to_array(state, n))[0]))
        validator = _EnvMotionValidator(si, checker, n)
        si.setMotionValidator(validator)
        si.setup()
        start_state, goal_state = si.allocState(), si.allocState()
        _set_state(start_state, start)
        _set_state(goal_state, goal)
        problem = ob.ProblemDefinition(si)
        problem.setStartAndGoalStates(start_state, goal_state)
        planner = og.RRTConnect(si)
        planner.setProblemDefinition(problem)
        planner.setup()
        status = planner.solve(float(time_limit_s))
        if not problem.hasExactSolution():
            return failure(status.asString())
        solution = problem.getSolutionPath()
        if simplify:
            simplifier = og.PathSimplifier(si)
            simplifier.reduceVertices(solution)
            simplifier.collapseCloseVertices(solution)
            for _ in range(_SIMPLIFY_PASSES):
                shortened = simplifier.reduceVertices(solution)
                shortened |= simplifier.partialShortcutPath(solution)
                if not shortened:
                    break
        path = np.stack(
            [_to_array(solution.getState(i), n) for i in range(solution.getStateCount())]
        )
    finally:
        ou.setLogLevel(level)
    path[0], path[-1] = start, goal
    return PlanResult(
        path=path,
        success=True,
        planning_time_s=time.perf_counter() - begin,
        collision_checks=checker.checks,
        status=status.asString(),
    )
