"""Time-parameterizing geometric paths under the joint limits of eq. 3, for fair timing comparisons.

Every planner is timed the same way (DOMAIN.md, "Trajectory quality"): its geometric path is
retimed under the same joint velocity and acceleration limits theta_max', theta_max'', then
sampled at the control period dt into the shared trajectory format, ``q`` of shape (T+1, n) with
q[0] the start, at rest at both ends (the last sample repeats the goal: the period spent at rest
there, so the sampled trajectory's final speed is 0).

`retime_toppra` gives the time-optimal timing along a path with TOPP-RA (`toppra` 0.6.10). A
waypoint polyline has corners that no finite acceleration can turn, so the path is first
re-interpolated: the straight segments are subdivided so that no joint moves more than
``spacing`` between knots, and a per-joint monotone cubic (PCHIP) runs through the knots. On a
straight segment PCHIP is the segment itself; near a corner it rounds it off, and between two
knots every joint stays between its values at those knots, so the curve never leaves the polyline
by more than ``spacing`` per joint. TOPP-RA (constant path acceleration between gridpoints,
``ParametrizeConstAccel``) enforces the limits at its gridpoints only, so it runs with the limits
scaled by ``safety`` (0.98), and the sampled trajectory is verified by finite differences at dt
(rest before q[0] and after q[-1] included); if a sample still exceeds a limit, the safety factor
shrinks by 5 % and TOPP-RA runs again.

`trapezoidal_segment` is a point-to-point (PTP) move as an industrial controller does it: a
straight line in joint space, all joints starting and finishing together, along the fastest
trapezoidal (or, for short moves, triangular) velocity profile that keeps every joint within its
limits. Sampling an exact profile (held at rest after its end) at dt can never exceed its limits:
a finite-difference velocity is the mean velocity over one period and a finite-difference
acceleration a weighted mean of the acceleration over two periods.
"""

from __future__ import annotations

import math

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from numpy.typing import ArrayLike
from scipy.interpolate import PchipInterpolator

from td3x.evaluation import trajectory

_SAFETY_SHRINK = 0.95
_SAFETY_TRIES = 6
_GRID_PER_KNOT = 4
_DUPLICATE_TOL = 1e-12
_LIMIT_RTOL = 1e-9


class _PchipPath(toppra.interpolator.AbstractGeometricPath):
    """A geometric path q(s) for TOPP-RA: per-joint PCHIP through knots (s_k, q_k)."""

    def __init__(self, ss: np.ndarray, qs: np.ndarray):
        self._ss = ss
        self._qs = qs
        self._q = PchipInterpolator(ss, qs, axis=0)
        self._dq = self._q.derivative(1)
        self._ddq = self._q.derivative(2)

    def __call__(self, path_positions: float | np.ndarray, order: int = 0) -> np.ndarray:
        if order not in (0, 1, 2):
            raise ValueError(f"order must be 0, 1 or 2, got {order}")
        return (self._q, self._dq, self._ddq)[order](path_positions)

    @property
    def dof(self) -> int:
        return self._qs.shape[1]

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([self._ss[0], self._ss[-1]])

    @property
    def waypoints(self) -> tuple[np.ndarray, np.ndarray]:
        return self._ss, self._qs


def _per_joint_limit(value: ArrayLike, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, np.float64)
    if arr.ndim > 1 or arr.size not in (1, n):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got shape {arr.shape}")
    arr = np.broadcast_to(arr.reshape(-1), (n,)).copy()
    if not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"{name} must be finite and > 0 for every joint, got {arr.tolist()}")
    return arr


def _check_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")


def within_limits(
    q: ArrayLike, qd_max: ArrayLike, qdd_max: ArrayLike, dt: float, rtol: float = _LIMIT_RTOL
) -> bool:
    """Whether a sampled trajectory keeps finite-difference velocity and acceleration in bounds.

    The arm is taken to rest before q[0] and after q[-1], so starting or stopping abruptly
    counts as acceleration.

    Args:
      q: joint trajectory, shape (T+1, n), rad, sampled at dt.
      qd_max: velocity limits theta_max', scalar or (n,), rad/s.
      qdd_max: acceleration limits theta_max'', scalar or (n,), rad/s^2.
      dt: sampling period, s.
      rtol: relative tolerance on each limit.

    Returns:
      Whether |dq/dt| <= qd_max (1 + rtol) and |d2q/dt2| <= qdd_max (1 + rtol) at every sample.
    """
    q = np.asarray(q, np.float64)
    n = q.shape[1]
    v_lim = _per_joint_limit(qd_max, n, "qd_max")
    a_lim = _per_joint_limit(qdd_max, n, "qdd_max")
    # At rest after the end too: the last sample held for two more periods.
    padded = np.concatenate([q, q[-1:], q[-1:]])
    velocity = trajectory.velocities(padded, dt)
    acceleration = trajectory.accelerations(padded, dt)
    return bool(
        np.all(np.abs(velocity) <= v_lim * (1 + rtol))
        and np.all(np.abs(acceleration) <= a_lim * (1 + rtol))
    )


def _sample(trajectory, duration: float, dt: float, q_start: np.ndarray, q_end: np.ndarray):
    """Samples a trajectory at t = k dt, k = 0..ceil(duration / dt), then one more sample at rest.

    The last period of a rest-to-rest move still moves (a sampled velocity is the mean over the
    period); the repeated final sample is the period the arm spends at rest on the goal, so the
    sampled trajectory ends at rest, as an executable arrival must (`td3x.sim.criteria`).
    """
    steps = max(1, math.ceil(duration / dt - 1e-9))
    ts = np.minimum(np.arange(steps + 2) * dt, duration)
    q = np.asarray(trajectory(ts), np.float64).reshape(steps + 2, -1)
    q[0], q[-2:] = q_start, q_end
    return q


def _knots(path: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline subdivided so that no joint moves more than ``spacing`` between knots."""
    pieces = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        m = max(1, math.ceil(float(np.max(np.abs(b - a))) / spacing))
        t = np.arange(1, m + 1)[:, None] / m
        segment = a + t * (b - a)
        segment[-1] = b
        pieces.append(segment)
    return np.concatenate(pieces)


def _toppra_duration(knots: np.ndarray, ss: np.ndarray, v_lim: np.ndarray, a_lim: np.ndarray):
    """TOPP-RA along the PCHIP through the knots; returns (trajectory, duration)."""
    path = _PchipPath(ss, knots)
    fine = np.linspace(0.0, 1.0, _GRID_PER_KNOT, endpoint=False)[None, :]
    grid = (ss[:-1, None] + fine * np.diff(ss)[:, None]).reshape(-1)
    grid = np.append(grid, ss[-1])
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.stack([-v_lim, v_lim], axis=1)),
        toppra.constraint.JointAccelerationConstraint(
            np.stack([-a_lim, a_lim], axis=1),
            discretization_scheme=toppra.constraint.DiscretizationType.Interpolation,
        ),
    ]
    algorithm = toppra.algorithm.TOPPRA(
        constraints, path, gridpoints=grid, parametrizer="ParametrizeConstAccel"
    )
    trajectory = algorithm.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        raise RuntimeError("TOPP-RA found no feasible parameterization of the path")
    return trajectory, float(trajectory.duration)


def retime_toppra(
    path: ArrayLike,
    qd_max: ArrayLike,
    qdd_max: ArrayLike,
    dt: float,
    safety: float = 0.98,
    spacing: float = 0.05,
) -> np.ndarray:
    """Time-optimal retiming of a waypoint path under velocity and acceleration limits (TOPP-RA).

    The path is the polyline through the waypoints, rounded at the corners as the module
    docstring describes; the arm starts and ends at rest.

    Args:
      path: waypoints, shape (K, n), K >= 1, rad; repeated consecutive waypoints are dropped.
      qd_max: velocity limits theta_max', scalar or (n,), rad/s, > 0.
      qdd_max: acceleration limits theta_max'', scalar or (n,), rad/s^2, > 0.
      dt: sampling period, s (the env's control period), > 0.
      safety: factor in (0, 1] on both limits for TOPP-RA, leaving room for what happens
        between its gridpoints.
      spacing: the most any joint moves between interpolation knots, rad, > 0; also the bound
        on how far (per joint) the rounded corners leave the polyline.

    Returns:
      q, shape (T+1, n), float64, sampled at dt: q[0] = path[0] and q[-2] = q[-1] = path[-1]
      exactly (the final period at rest), finite-difference velocities and accelerations within the limits (`within_limits`). A path
      that never moves gives shape (1, n).

    Raises:
      ValueError: a malformed path, limit, dt, safety or spacing.
      RuntimeError: TOPP-RA fails, or the samples still break a limit after shrinking the
        safety factor repeatedly.
    """
    path = np.asarray(path, np.float64)
    if path.ndim != 2 or len(path) == 0 or not np.all(np.isfinite(path)):
        raise ValueError(f"path must be a finite array of shape (K, n), K >= 1, got {path.shape}")
    n = path.shape[1]
    v_lim = _per_joint_limit(qd_max, n, "qd_max")
    a_lim = _per_joint_limit(qdd_max, n, "qdd_max")
    _check_dt(dt)
    if not 0 < safety <= 1:
        raise ValueError(f"safety must lie in (0, 1], got {safety}")
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    moves = np.max(np.abs(np.diff(path, axis=0)), axis=1) > _DUPLICATE_TOL
    path = np.concatenate([path[:1], path[1:][moves]])
    if len(path) == 1:
        return path.copy()
    knots = _knots(path, spacing)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))])
    factor = safety
    for _ in range(_SAFETY_TRIES):
        trajectory, duration = _toppra_duration(knots, ss, factor * v_lim, factor * a_lim)
        q = _sample(trajectory, duration, dt, path[0], path[-1])
        if within_limits(q, v_lim, a_lim, dt):
            return q
        factor *= _SAFETY_SHRINK
    raise RuntimeError(
        f"TOPP-RA samples exceed the limits even with safety factor {factor / _SAFETY_SHRINK:.3f}"
    )


def trapezoidal_duration(distance: float, qd_max: float, qdd_max: float) -> float:
    """Shortest time to move a distance from rest to rest under |v| <= qd_max, |a| <= qdd_max.

    Triangular profile when distance < qd_max^2 / qdd_max (top speed never reached):
    2 sqrt(distance / qdd_max); trapezoidal otherwise: distance / qd_max + qd_max / qdd_max.

    Args:
      distance: distance to travel, >= 0.
      qd_max: speed limit, > 0.
      qdd_max: acceleration limit, > 0.

    Returns:
      The duration, s.
    """
    if distance < qd_max * qd_max / qdd_max:
        return 2.0 * math.sqrt(distance / qdd_max)
    return distance / qd_max + qd_max / qdd_max


def _unit_profile(t: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """Phase s(t) in [0, 1] of the fastest rest-to-rest move of unit length (speed, accel)."""
    ramp = min(speed / accel, math.sqrt(1.0 / accel))
    top = accel * ramp
    total = trapezoidal_duration(1.0, speed, accel)
    t = np.clip(t, 0.0, total)
    rise = 0.5 * accel * np.minimum(t, ramp) ** 2
    cruise = top * np.clip(t - ramp, 0.0, total - 2 * ramp)
    fall_t = np.clip(t - (total - ramp), 0.0, ramp)
    fall = top * fall_t - 0.5 * accel * fall_t**2
    return np.minimum(rise + cruise + fall, 1.0)


def _phase_limits(
    q0: ArrayLike, q1: ArrayLike, dt: float, **limits: ArrayLike
) -> tuple[np.ndarray, np.ndarray, list[float] | None]:
    """A synchronized move's phase limits: each limit's min over the moving joints of lim_i / |dq_i|.

    Checks the move's shapes, each limit (scalar or (n,), > 0, named by its keyword) and dt.

    Returns:
      ``(q0, q1, bounds)`` as float64, bounds in the keywords' order; None when q0 == q1.
    """
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    if q0.ndim != 1 or q1.shape != q0.shape:
        raise ValueError(f"q0 and q1 must both have shape (n,), got {q0.shape} and {q1.shape}")
    per_joint = [_per_joint_limit(value, q0.size, name) for name, value in limits.items()]
    _check_dt(dt)
    distance = np.abs(q1 - q0)
    moving = distance > 0
    if not np.any(moving):
        return q0, q1, None
    return q0, q1, [float(np.min(lim[moving] / distance[moving])) for lim in per_joint]


def trapezoidal_segment(
    q0: ArrayLike, q1: ArrayLike, qd_max: ArrayLike, qdd_max: ArrayLike, dt: float
) -> np.ndarray:
    """A synchronized point-to-point move q0 -> q1 at the limits, sampled at dt.

    All joints follow one phase s(t): q(t) = q0 + s(t) (q1 - q0), a straight line in joint space.
    Joint i needs s' <= qd_max_i / |dq_i| and s'' <= qdd_max_i / |dq_i|; s(t) is the fastest
    trapezoidal (or triangular) rest-to-rest profile under the tightest of those bounds, so the
    slowest joint sets the time and every joint starts and stops together. When one joint binds
    both bounds (equal limits on all joints, for example), the duration is that joint's
    `trapezoidal_duration`.

    Args:
      q0: start configuration, shape (n,), rad.
      q1: end configuration, shape (n,), rad.
      qd_max: velocity limits theta_max', scalar or (n,), rad/s, > 0.
      qdd_max: acceleration limits theta_max'', scalar or (n,), rad/s^2, > 0.
      dt: sampling period, s, > 0.

    Returns:
      q, shape (T+1, n), float64, T = ceil(duration / dt) + 1: q[k] the profile at min(k dt,
      duration), the last sample the period at rest on q1; q[0] = q0 and q[-1] = q1 exactly.
      Shape (1, n) if q0 == q1.
    """
    q0, q1, bounds = _phase_limits(q0, q1, dt, qd_max=qd_max, qdd_max=qdd_max)
    if bounds is None:
        return q0[None].copy()
    speed, accel = bounds
    delta = q1 - q0
    duration = trapezoidal_duration(1.0, speed, accel)
    q = _sample(
        lambda ts: q0 + _unit_profile(ts, speed, accel)[:, None] * delta, duration, dt, q0, q1
    )
    return q


def jerk_limited_segment(  # noqa: PLR0913
    q0: ArrayLike,
    q1: ArrayLike,
    qd_max: ArrayLike,
    qdd_max: ArrayLike,
    jerk_max: ArrayLike,
    dt: float,
) -> np.ndarray:
    """A synchronized point-to-point move q0 -> q1 under velocity, acceleration and jerk limits.

    As `trapezoidal_segment`, q(t) = q0 + s(t) (q1 - q0), a straight line in joint space with all
    joints starting and finishing together, but s(t) is the time-optimal jerk-limited (S-curve)
    rest-to-rest profile from Ruckig under s' <= min_i qd_max_i / |dq_i|, s'' <= min_i qdd_max_i /
    |dq_i| and s''' <= min_i jerk_max_i / |dq_i|.

    Args:
      q0: start configuration, shape (n,), rad.
      q1: end configuration, shape (n,), rad.
      qd_max: velocity limits, scalar or (n,), rad/s, > 0.
      qdd_max: acceleration limits, scalar or (n,), rad/s^2, > 0.
      jerk_max: jerk limits, scalar or (n,), rad/s^3, > 0.
      dt: sampling period, s, > 0.

    Returns:
      q, shape (T+1, n), float64, sampled as in `trapezoidal_segment` (the last sample is the
      period at rest on q1); shape (1, n) if q0 == q1.

    Raises:
      RuntimeError: Ruckig finds no profile (it always should for a rest-to-rest move).
    """
    import ruckig

    q0, q1, bounds = _phase_limits(q0, q1, dt, qd_max=qd_max, qdd_max=qdd_max, jerk_max=jerk_max)
    if bounds is None:
        return q0[None].copy()
    delta = q1 - q0
    request = ruckig.InputParameter(1)
    request.current_position, request.target_position = [0.0], [1.0]
    request.max_velocity, request.max_acceleration, request.max_jerk = ([b] for b in bounds)
    profile = ruckig.Trajectory(1)
    if ruckig.Ruckig(1).calculate(request, profile) != ruckig.Result.Working:
        raise RuntimeError(f"Ruckig found no profile from {q0} to {q1}")

    def phase(ts: np.ndarray) -> np.ndarray:
        s = np.array([profile.at_time(float(t))[0][0] for t in ts])
        return q0 + np.clip(s, 0.0, 1.0)[:, None] * delta

    return _sample(phase, profile.duration, dt, q0, q1)
