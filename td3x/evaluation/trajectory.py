"""Joint trajectories as numpy arrays: finite-difference derivatives, quality metrics, export, checks.

Every planner td3x compares (the learned policy, RRT-Connect, manual teaching, retimed paths) hands
over the same thing: joint angles ``q`` of shape (T+1, n) sampled every ``dt`` seconds, ``q[0]`` the
start. This module turns that into the numbers of DOMAIN.md's "Trajectory quality" and into files a
controller integrator can read (CSV, JSON), and it checks a trajectory against the joint limits
before anyone sends it to a robot.

Finite-difference convention (the env's own, so a recorded RL trajectory reproduces its state):
the arm starts at rest, and the velocity at sample k is the one that carried it from sample k-1,
    qd[0] = 0,  qd[k] = (q[k] - q[k-1]) / dt,
    qdd[0] = 0, qdd[k] = (qd[k] - qd[k-1]) / dt,
so ``qdd[1] = qd[1] / dt`` is the acceleration out of rest, which the env's eq. 3 projection bounds
by theta_max''. Jerk uses only samples of q (no rest padding): the third differences
    j[k] = (q[k] - 3 q[k-1] + 3 q[k-2] - q[k-3]) / dt^3,  k = 3..T,
exact for a cubic. Pure numpy, float64; nothing here is jitted.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from td3x.sim.limits import JointLimits

TRAJECTORY_FORMAT = 1
"""Version of the JSON layout written by `save_json`."""
POSITION_TOL = 1e-6
"""Joint angles (rad) may pass q_min / q_max by this much (float32 rounding) before it counts."""
_TIME_RTOL = 1e-6


def _positions(q: np.ndarray) -> np.ndarray:
    """Joint angles as float64 (T+1, n), rejecting other shapes."""
    q = np.asarray(q, np.float64)
    if q.ndim != 2 or q.shape[0] < 1:
        raise ValueError(f"q must have shape (T+1, n) with T+1 >= 1, got {q.shape}")
    return q


def _check_dt(dt: float) -> float:
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    return float(dt)


def velocities(q: np.ndarray, dt: float) -> np.ndarray:
    """Joint velocities at each sample, starting from rest: qd[0] = 0, qd[k] = (q[k] - q[k-1]) / dt.

    Args:
      q: joint angles (T+1, n), rad.
      dt: sample period, s.

    Returns:
      qd (T+1, n), rad/s.
    """
    q, dt = _positions(q), _check_dt(dt)
    return np.concatenate([np.zeros_like(q[:1]), np.diff(q, axis=0) / dt])


def accelerations(q: np.ndarray, dt: float) -> np.ndarray:
    """Joint accelerations at each sample: qdd[0] = 0, qdd[k] = (qd[k] - qd[k-1]) / dt.

    Args:
      q: joint angles (T+1, n), rad.
      dt: sample period, s.

    Returns:
      qdd (T+1, n), rad/s^2; ``qdd[1]`` is the acceleration out of rest.
    """
    qd = velocities(q, dt)
    return np.concatenate([np.zeros_like(qd[:1]), np.diff(qd, axis=0) / dt])


def jerks(q: np.ndarray, dt: float) -> np.ndarray:
    """Third finite differences of q, j[k] = (q[k] - 3 q[k-1] + 3 q[k-2] - q[k-3]) / dt^3.

    Args:
      q: joint angles (T+1, n), rad.
      dt: sample period, s.

    Returns:
      Jerks (max(T-2, 0), n) in rad/s^3, at samples k = 3..T (times ``3 dt .. T dt``).
    """
    q, dt = _positions(q), _check_dt(dt)
    return np.diff(q, n=3, axis=0) / dt**3


def joint_path_length(q: np.ndarray) -> float:
    """Joint-space path length sum_k ||q[k+1] - q[k]||.

    Args:
      q: joint angles (T+1, n), rad.

    Returns:
      The length in rad.
    """
    return float(np.linalg.norm(np.diff(_positions(q), axis=0), axis=1).sum())


def cartesian_path_length(tool_pos: np.ndarray) -> float:
    """End-effector path length sum_k ||p[k+1] - p[k]|| (the env's ``path_length``).

    Args:
      tool_pos: tool positions (T+1, 3), m.

    Returns:
      The length in m.
    """
    return float(np.linalg.norm(np.diff(_positions(tool_pos), axis=0), axis=1).sum())


def execution_time(steps: int, dt: float) -> float:
    """Execution time = steps x control period (DOMAIN.md).

    Args:
      steps: control steps (T for a trajectory of T+1 samples).
      dt: control period, s.

    Returns:
      Seconds.
    """
    return float(steps) * _check_dt(dt)


def braking_tail(q: np.ndarray, qdd_max: np.ndarray, dt: float) -> np.ndarray:
    """The samples after q[-1] of the fastest stop from the trajectory's final velocity.

    Each joint brakes on its own at its acceleration limit from the last finite-difference
    velocity, qd <- qd - clip(qd, -qdd_max dt, qdd_max dt), q <- q + qd dt, until every joint is
    at rest; the finite-difference acceleration never exceeds qdd_max. For a trajectory that ends
    moving (a policy that reaches the tolerance at speed) it says where the arm would come to rest.

    Args:
      q: joint positions (T+1, n), T >= 1, sampled every dt.
      qdd_max: acceleration limits, scalar or (n,), rad/s^2, > 0.
      dt: control period, s.

    Returns:
      The tail (K, n): the last row repeats the one before it (at rest); (0, n) if q ends at rest.
    """
    q = _positions(q)
    dt = _check_dt(dt)
    step = np.broadcast_to(np.asarray(qdd_max, np.float64), q.shape[1:]) * dt
    qd = (q[-1] - q[-2]) / dt
    tail, pos = [], q[-1].copy()
    while np.any(qd != 0.0):
        qd = qd - np.clip(qd, -step, step)
        pos = pos + qd * dt
        tail.append(pos)
    return np.asarray(tail, np.float64).reshape(-1, q.shape[1])


@dataclasses.dataclass(frozen=True)
class JerkStats:
    """Jerk of a trajectory; NaN everywhere when it has fewer than 4 samples.

    Attributes:
      mean: mean of |d3q/dt3| over the jerk samples and joints, rad/s^3.
      max: largest |d3q/dt3|, rad/s^3.
      integrated_sq: integrated squared jerk, int ||d3q/dt3||^2 dt over the whole duration,
        estimated as duration x the mean over jerk samples of the joint-summed squares
        (exact for a cubic: 36 a^2 T for q = a t^3), rad^2/s^5.
    """

    mean: float
    max: float
    integrated_sq: float


def jerk_stats(q: np.ndarray, dt: float) -> JerkStats:
    """Mean, max and integrated squared jerk of a trajectory.

    Args:
      q: joint angles (T+1, n), rad.
      dt: sample period, s.

    Returns:
      The `JerkStats`.
    """
    j = jerks(q, dt)
    if j.shape[0] == 0:
        return JerkStats(mean=float("nan"), max=float("nan"), integrated_sq=float("nan"))
    duration = (len(q) - 1) * dt
    return JerkStats(
        mean=float(np.abs(j).mean()),
        max=float(np.abs(j).max()),
        integrated_sq=float(duration * (j**2).sum(axis=1).mean()),
    )


@dataclasses.dataclass(frozen=True)
class PhaseSplit:
    """A trajectory's integrated squared jerk and joint path length, split between two phases.

    The first phase holds samples q[0..b] (its steps 1..b), the second the steps b+1..T. Each
    finite-difference quantity goes to the phase that commanded the last step it spans: path
    segment q[k-1] -> q[k] and jerk sample j[k] (which spans q[k-3..k]) belong to the second
    phase when k > b. So the jerk of the handover itself (j[b+1..b+3], which reach back into the
    first phase) counts to the second phase, whose first step caused it. Every jerk sample keeps
    the weight `jerk_stats` gives it (duration / (T - 2), the whole trajectory's), so the two
    parts sum to the whole, and so do the path lengths, to float rounding.

    Attributes:
      second_time_s: (T - b) dt, the second phase's duration, s.
      jerk_integrated_sq: (first, second), rad^2/s^5; NaN both with fewer than 4 samples (as
        `jerk_stats`).
      joint_path_length: (first, second), rad.
    """

    second_time_s: float
    jerk_integrated_sq: tuple[float, float]
    joint_path_length: tuple[float, float]


def phase_split(q: np.ndarray, dt: float, boundary: int) -> PhaseSplit:
    """Splits `jerk_stats`'s integrated squared jerk and `joint_path_length` at a sample.

    Args:
      q: joint angles (T+1, n), rad.
      dt: sample period, s.
      boundary: b, the last sample of the first phase (clipped to [0, T]; T: no second phase).

    Returns:
      The `PhaseSplit`.
    """
    q, dt = _positions(q), _check_dt(dt)
    steps = len(q) - 1
    b = min(max(int(boundary), 0), steps)
    segments = np.linalg.norm(np.diff(q, axis=0), axis=1)  # segment k-1 ends at sample k
    path = (float(segments[:b].sum()), float(segments[b:].sum()))
    j2 = (jerks(q, dt) ** 2).sum(axis=1)  # j2[m] is at sample m + 3
    if j2.shape[0] == 0:
        jerk = (float("nan"), float("nan"))
    else:
        cut = max(b - 2, 0)  # the first jerk sample at k = m + 3 > b
        weight = steps * dt / j2.shape[0]
        jerk = (float(weight * j2[:cut].sum()), float(weight * j2[cut:].sum()))
    return PhaseSplit(
        second_time_s=execution_time(steps - b, dt), jerk_integrated_sq=jerk, joint_path_length=path
    )


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A sampled joint trajectory with its derivatives (the export format's columns).

    Attributes:
      t: sample times (T+1,), s, uniformly spaced.
      q: joint angles (T+1, n), rad.
      qd: joint velocities (T+1, n), rad/s (see the module's convention).
      qdd: joint accelerations (T+1, n), rad/s^2.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    @classmethod
    def from_positions(cls, q: np.ndarray, dt: float, t0: float = 0.0) -> Trajectory:
        """Builds the trajectory of joint angles sampled every ``dt`` from rest.

        Args:
          q: joint angles (T+1, n), rad.
          dt: sample period, s.
          t0: time of the first sample, s.

        Returns:
          The trajectory with finite-difference velocities and accelerations.
        """
        q = _positions(q)
        t = t0 + _check_dt(dt) * np.arange(len(q), dtype=np.float64)
        return cls(t=t, q=q, qd=velocities(q, dt), qdd=accelerations(q, dt))

    @property
    def num_joints(self) -> int:
        """n, the number of joints."""
        return self.q.shape[1]

    @property
    def steps(self) -> int:
        """T, the number of control steps (samples minus one)."""
        return self.q.shape[0] - 1

    @property
    def dt(self) -> float:
        """The sample period, s (the mean spacing of ``t``; NaN for a single sample)."""
        return float((self.t[-1] - self.t[0]) / self.steps) if self.steps else float("nan")

    @property
    def duration(self) -> float:
        """t[-1] - t[0], s."""
        return float(self.t[-1] - self.t[0])


def _columns(n: int) -> list[str]:
    return (
        ["t"]
        + [f"q{j + 1}" for j in range(n)]
        + [f"qd{j + 1}" for j in range(n)]
        + [f"qdd{j + 1}" for j in range(n)]
    )


def save_csv(path: str | os.PathLike, traj: Trajectory) -> Path:
    """Writes a trajectory as CSV: a header row, then one row per sample.

    Columns are ``t, q1..qn, qd1..qdn, qdd1..qddn`` (s, rad, rad/s, rad/s^2); values are written
    with 17 significant digits, so `load_trajectory` reads back the same float64 numbers.

    Args:
      path: the file to write.
      traj: the trajectory.

    Returns:
      The path written.
    """
    path = Path(path)
    table = np.column_stack([traj.t, traj.q, traj.qd, traj.qdd])
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(_columns(traj.num_joints))
        writer.writerows([[repr(float(v)) for v in row] for row in table])
    return path


def save_json(path: str | os.PathLike, traj: Trajectory, meta: dict | None = None) -> Path:
    """Writes a trajectory as JSON: ``{"format", "dt", "meta", "t", "q", "qd", "qdd"}``.

    Args:
      path: the file to write.
      traj: the trajectory.
      meta: optional JSON-ready description (planner, scene, problem index...).

    Returns:
      The path written.
    """
    path = Path(path)
    doc = {
        "format": TRAJECTORY_FORMAT,
        "dt": traj.dt if traj.steps else None,
        "meta": dict(meta or {}),
        "t": traj.t.tolist(),
        "q": traj.q.tolist(),
        "qd": traj.qd.tolist(),
        "qdd": traj.qdd.tolist(),
    }
    path.write_text(json.dumps(doc))
    return path


def load_trajectory(path: str | os.PathLike) -> Trajectory:
    """Reads a trajectory written by `save_csv` (``.csv``) or `save_json` (``.json``).

    The stored velocity and acceleration columns are kept as written (not recomputed), so a file
    from another tool is checked as it is by `validate`.

    Args:
      path: the file.

    Returns:
      The trajectory.

    Raises:
      ValueError: an unknown extension, a missing column or key, or a table of the wrong shape.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            raise ValueError(f"'{path}' is empty")
        header, body = rows[0], rows[1:]
        n = (len(header) - 1) // 3
        if len(header) != 1 + 3 * n or n < 1 or header != _columns(n):
            raise ValueError(
                f"'{path}': header must be t, q1..qn, qd1..qdn, qdd1..qddn, got {header}"
            )
        table = np.asarray(body, np.float64).reshape(len(body), len(header))
        parts = dict(t=table[:, 0], q=table[:, 1 : 1 + n], qd=table[:, 1 + n : 1 + 2 * n])
        return Trajectory(**parts, qdd=table[:, 1 + 2 * n :])
    if suffix == ".json":
        doc = json.loads(path.read_text())
        missing = sorted({"format", "t", "q", "qd", "qdd"} - set(doc))
        if missing:
            raise ValueError(f"'{path}' is not a td3x trajectory: missing {missing}")
        if doc["format"] != TRAJECTORY_FORMAT:
            raise ValueError(
                f"'{path}' has trajectory format {doc['format']}; this td3x reads "
                f"format {TRAJECTORY_FORMAT}"
            )
        arrays = {k: np.asarray(doc[k], np.float64) for k in ("t", "q", "qd", "qdd")}
        shape = arrays["q"].shape
        if (
            len(shape) != 2
            or arrays["t"].shape != shape[:1]
            or any(arrays[k].shape != shape for k in ("qd", "qdd"))
        ):
            raise ValueError(f"'{path}': t, q, qd, qdd disagree in shape")
        return Trajectory(**arrays)
    raise ValueError(f"'{path}': expected a .csv or .json trajectory file")


# -- limit checks ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Violation:
    """One sample of one joint beyond a limit.

    Attributes:
      time: sample time, s.
      joint: joint number, 1-based as in the CSV columns (q1..qn).
      quantity: ``position``, ``velocity``, ``acceleration`` or ``jerk``.
      value: the sample's value (rad, rad/s, rad/s^2 or rad/s^3).
      limit: the limit it broke (for position, the bound it passed).
    """

    time: float
    joint: int
    quantity: str
    value: float
    limit: float

    def __str__(self) -> str:
        """E.g. ``t=0.350 s J3 velocity 3.4 beyond limit 3.15``."""
        return (
            f"t={self.time:.3f} s J{self.joint} {self.quantity} {self.value:.6g} beyond limit "
            f"{self.limit:.6g}"
        )


@dataclasses.dataclass(frozen=True)
class _Check:
    """One quantity's samples against its limits: where it breaks them and by how much."""

    quantity: str
    times: np.ndarray
    values: np.ndarray
    limit: np.ndarray
    broken: np.ndarray
    ratio: np.ndarray


def _checks(
    traj: Trajectory, limits: JointLimits, tol: float, jerk_max: float | np.ndarray | None
) -> list[_Check]:
    """Position, velocity, acceleration and (with ``jerk_max``) jerk against their limits."""
    n = traj.num_joints
    lo, hi = (
        np.broadcast_to(np.asarray(x, np.float64), (n,)) for x in (limits.q_min, limits.q_max)
    )
    checks = []
    below, above = traj.q < lo - POSITION_TOL, traj.q > hi + POSITION_TOL
    bound = np.where(traj.q < lo, lo, hi) * np.ones_like(traj.q)
    checks.append(_Check("position", traj.t, traj.q, bound, below | above, np.zeros_like(traj.q)))
    rates = [
        ("velocity", traj.t, traj.qd, limits.qd_max),
        ("acceleration", traj.t, traj.qdd, limits.qdd_max),
    ]
    if jerk_max is not None:
        j = jerks(traj.q, traj.dt) if traj.steps >= 3 else np.zeros((0, n))
        rates.append(("jerk", traj.t[3:], j, jerk_max))
    for quantity, times, values, limit in rates:
        limit = np.broadcast_to(np.asarray(limit, np.float64), (n,)) * np.ones_like(values)
        ratio = np.abs(values) / limit
        checks.append(_Check(quantity, times, values, limit, ratio > 1.0 + tol, ratio))
    return checks


def limit_violations(
    traj: Trajectory,
    limits: JointLimits,
    tol: float = 1e-3,
    jerk_max: float | np.ndarray | None = None,
) -> dict[str, float]:
    """Counts of limit violations and the largest |value| / limit ratios.

    A rate sample breaks its limit when |value| > (1 + tol) x limit; a joint angle when it lies
    more than `POSITION_TOL` outside [q_min, q_max].

    Args:
      traj: the trajectory.
      limits: the joint limits (``td3x.sim.limits.JointLimits``: q_min, q_max, qd_max, qdd_max).
      tol: relative slack on the rate limits (float32 rounding of finite differences).
      jerk_max: jerk limit (rad/s^3), scalar or per joint; None skips the jerk check.

    Returns:
      ``{quantity}_violations`` (count of samples x joints) for each checked quantity, and
      ``velocity_max_ratio``, ``acceleration_max_ratio`` (and ``jerk_max_ratio``).
    """
    out: dict[str, float] = {}
    for check in _checks(traj, limits, tol, jerk_max):
        out[f"{check.quantity}_violations"] = int(check.broken.sum())
        if check.quantity != "position":
            out[f"{check.quantity}_max_ratio"] = float(check.ratio.max(initial=0.0))
    return out


@dataclasses.dataclass(frozen=True)
class ValidationReport:
    """What an integrator checks before handing a trajectory to a real controller.

    Attributes:
      violations: every sample of every joint beyond a limit, in time order per quantity.
      issues: structural problems (shapes, non-finite values, non-uniform or decreasing time).
    """

    violations: list[Violation]
    issues: list[str]

    @property
    def ok(self) -> bool:
        """True when there is neither a violation nor an issue."""
        return not self.violations and not self.issues

    def __str__(self) -> str:
        """A readable summary, one line per issue and per violation."""
        if self.ok:
            return "trajectory OK"
        lines = [f"{len(self.issues)} issue(s), {len(self.violations)} limit violation(s)"]
        return "\n".join(lines + self.issues + [str(v) for v in self.violations])


def _structure_issues(traj: Trajectory, n_limits: int) -> list[str]:
    issues = []
    shape = traj.q.shape
    if (
        traj.q.ndim != 2
        or traj.t.shape != shape[:1]
        or traj.qd.shape != shape
        or (traj.qdd.shape != shape)
    ):
        return [
            f"shapes disagree: t {traj.t.shape}, q {shape}, qd {traj.qd.shape}, qdd "
            f"{traj.qdd.shape}"
        ]
    if shape[1] != n_limits:
        issues.append(f"{shape[1]} joints in the trajectory, {n_limits} in the limits")
    for name in ("t", "q", "qd", "qdd"):
        bad = ~np.isfinite(getattr(traj, name))
        if bad.any():
            first = int(np.argwhere(bad)[0][0])
            issues.append(
                f"{name} has {int(bad.sum())} non-finite value(s), first at sample {first}"
            )
    if len(traj.t) > 1 and np.isfinite(traj.t).all():
        steps = np.diff(traj.t)
        dt = traj.dt
        if not dt > 0:
            issues.append(f"time does not increase: t[0] = {traj.t[0]}, t[-1] = {traj.t[-1]}")
        else:
            off = np.flatnonzero(np.abs(steps - dt) > _TIME_RTOL * dt + 1e-12)
            if off.size:
                k = int(off[0])
                issues.append(
                    f"time is not uniformly increasing: {off.size} step(s) differ from dt = "
                    f"{dt:.6g} s, first from t = {traj.t[k]:.6g} s to {traj.t[k + 1]:.6g} s"
                )
    return issues


def validate(
    traj: Trajectory,
    limits: JointLimits,
    tol: float = 1e-3,
    jerk_max: float | np.ndarray | None = None,
) -> ValidationReport:
    """Checks a trajectory against the joint limits and for a sound time base.

    Velocities and accelerations are checked as stored in ``traj`` (as a controller would receive
    them), jerk as the third differences of q.

    Args:
      traj: the trajectory (e.g. from `load_trajectory`).
      limits: the joint limits (q_min, q_max, qd_max, qdd_max).
      tol: relative slack on the rate limits, as in `limit_violations`.
      jerk_max: jerk limit (rad/s^3), scalar or per joint; None skips the jerk check.

    Returns:
      The report listing each violation (time, joint, quantity, value, limit) and each issue.
    """
    issues = _structure_issues(traj, int(np.asarray(limits.qd_max).size))
    if issues:
        return ValidationReport(violations=[], issues=issues)
    violations = []
    for check in _checks(traj, limits, tol, jerk_max):
        for k, j in np.argwhere(check.broken):
            violations.append(
                Violation(
                    time=float(check.times[k]),
                    joint=int(j) + 1,
                    quantity=check.quantity,
                    value=float(check.values[k, j]),
                    limit=float(check.limit[k, j]),
                )
            )
    return ValidationReport(violations=violations, issues=[])
