"""Tests for td3x.baselines.retime: trapezoidal PTP moves (hand-computed) and TOPP-RA retiming (limits)."""

import math

import numpy as np
import pytest

from td3x.baselines import retime

# Limits of the hand-computed cases: v = 2 rad/s, a = 4 rad/s^2, so v^2 / a = 1 rad.
V, A = 2.0, 4.0
FR5_QD = np.array([3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
FR5_QDD = np.full(6, 10.0)
DT = 0.05


def _finite_differences(q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration by finite differences, at rest before q[0] and after q[-1]."""
    padded = np.concatenate([q[:1], q, q[-1:]])
    velocity = np.diff(padded, axis=0) / dt
    return velocity, np.diff(velocity, axis=0) / dt


@pytest.mark.parametrize(
    ("distance", "expected"),
    [
        (0.25, 0.5),  # triangular: 0.25 < v^2/a = 1, 2 sqrt(0.25 / 4) = 0.5 s
        (1.0, 1.0),  # the boundary: both formulas give 2 v / a = 1 s
        (3.0, 2.0),  # trapezoidal: 3 / 2 + 2 / 4 = 2 s
        (0.0, 0.0),
    ],
)
def test_trapezoidal_duration_hand_computed(distance, expected):
    assert retime.trapezoidal_duration(distance, V, A) == pytest.approx(expected, abs=1e-12)


def test_trapezoidal_segment_trapezoid_reaches_top_speed_and_known_duration():
    dt = 0.01
    q = retime.trapezoidal_segment([0.0], [3.0], V, A, dt)
    assert q.shape == (202, 1)  # 2.0 s / 0.01 s, then the period at rest on the goal
    assert q[0, 0] == 0.0 and q[-2, 0] == q[-1, 0] == 3.0
    velocity, acceleration = _finite_differences(q, dt)
    assert np.max(np.abs(velocity)) <= V * (1 + 1e-9)
    assert np.max(np.abs(velocity)) >= 0.999 * V  # cruises at the limit
    assert np.max(np.abs(acceleration)) <= A * (1 + 1e-9)
    # Hand-computed samples: end of the ramp at t = 0.5 s, s = a t^2 / 2 = 0.5; t = 1 s: 0.5 + 2 * 0.5.
    assert q[50, 0] == pytest.approx(0.5, abs=1e-12)
    assert q[100, 0] == pytest.approx(1.5, abs=1e-12)


def test_trapezoidal_segment_triangle_stays_below_top_speed():
    dt = 0.01
    q = retime.trapezoidal_segment([0.0], [0.25], V, A, dt)
    assert q.shape == (52, 1)  # 0.5 s and the period at rest
    velocity, _ = _finite_differences(q, dt)
    # Peak speed a * t_half = 4 * 0.25 = 1 rad/s, below v = 2.
    assert np.max(velocity) == pytest.approx(1.0, abs=A * dt)
    assert np.max(velocity) < 0.6 * V


def test_trapezoidal_segment_synchronizes_joints_on_a_straight_line():
    q0, q1 = np.array([0.0, 1.0, 0.5]), np.array([3.0, -0.5, 0.5])
    q = retime.trapezoidal_segment(q0, q1, V, A, 0.01)
    assert q.shape == (202, 3)  # joint 1 (3 rad) is the slowest: 2.0 s, then at rest
    phase = (q[:, 0] - q0[0]) / (q1[0] - q0[0])
    np.testing.assert_allclose(q, q0 + phase[:, None] * (q1 - q0), atol=1e-12)
    # Joint 2 (1.5 rad) finishes with joint 1, not at its own 1.25 s.
    assert q[-3, 1] != q1[1] and q[-2, 1] == q[-1, 1] == q1[1]
    assert q[-1, 2] == 0.5


def test_trapezoidal_segment_slowest_joint_with_per_joint_limits():
    # Joint 2 has the lower speed limit: 1 rad at v = 0.5, a = 4 takes 1 / 0.5 + 0.5 / 4 = 2.125 s.
    q = retime.trapezoidal_segment([0.0, 0.0], [1.0, 1.0], [2.0, 0.5], 4.0, 0.125)
    assert q.shape == (19, 2)  # 2.125 / 0.125 = 17 steps, then one at rest
    assert retime.within_limits(q, [2.0, 0.5], 4.0, 0.125)


def test_trapezoidal_segment_no_motion_is_one_sample():
    q = retime.trapezoidal_segment([0.3, 0.2], [0.3, 0.2], V, A, DT)
    assert q.shape == (1, 2)


def test_within_limits_flags_a_jump():
    q = np.array([[0.0], [0.0], [1.0], [1.0]])
    # One step of 1 rad in 0.1 s from rest: 10 rad/s, reached at 10 / 0.1 = 100 rad/s^2.
    assert retime.within_limits(q, 10.0, 100.0, 0.1)
    assert not retime.within_limits(q, 9.9, 100.0, 0.1)
    assert not retime.within_limits(q, 10.0, 99.0, 0.1)


def test_toppra_straight_path_needs_at_least_the_slowest_joint_time():
    path = np.array([np.zeros(6), [1.5, -0.4, 0.2, 0.0, 0.9, 0.0]])
    q = retime.retime_toppra(path, FR5_QD, FR5_QDD, DT)
    np.testing.assert_array_equal(q[0], path[0])
    np.testing.assert_array_equal(q[-1], path[-1])
    duration = (len(q) - 1) * DT
    assert duration >= np.max(np.abs(path[1] - path[0]) / FR5_QD)
    # Time-optimal along a straight line is the synchronized PTP profile (limits scaled by 0.98).
    ptp = (len(retime.trapezoidal_segment(path[0], path[1], FR5_QD, FR5_QDD, DT)) - 1) * DT
    assert ptp - DT <= duration <= ptp / 0.98 + DT


def test_toppra_polyline_respects_limits_and_stays_near_the_path():
    path = np.array(
        [np.zeros(6), [1.5, -1.0, 0.5, 0.0, 0.3, 0.0], [2.0, 0.5, 1.0, -1.0, 0.0, 0.2], np.zeros(6)]
    )
    spacing = 0.05
    q = retime.retime_toppra(path, FR5_QD, FR5_QDD, DT, spacing=spacing)
    np.testing.assert_array_equal(q[0], path[0])
    np.testing.assert_array_equal(q[-1], path[-1])
    velocity, acceleration = _finite_differences(q, DT)
    assert np.all(np.abs(velocity) <= FR5_QD * (1 + 1e-6))
    assert np.all(np.abs(acceleration) <= FR5_QDD * (1 + 1e-6))
    assert np.max(np.abs(velocity) / FR5_QD) > 0.9  # it does move at speed somewhere
    # Each sample lies within the per-joint box of two knots of the polyline: at most
    # sqrt(n) * spacing from it.
    a, b = path[:-1], path[1:]
    t = (
        np.clip(
            np.einsum("kd,sd->ks", q, b - a) - np.einsum("sd,sd->s", a, b - a)[None],
            0.0,
            np.einsum("sd,sd->s", b - a, b - a)[None],
        )
        / np.einsum("sd,sd->s", b - a, b - a)[None]
    )
    nearest = a[None] + t[..., None] * (b - a)[None]
    gap = np.min(np.linalg.norm(q[:, None] - nearest, axis=-1), axis=1)
    assert np.max(gap) <= math.sqrt(6) * spacing


def test_toppra_drops_repeated_waypoints_and_handles_no_motion():
    still = retime.retime_toppra(np.ones((3, 2)), 1.0, 1.0, DT)
    assert still.shape == (1, 2)
    path = np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.5], [0.5, 0.5]])
    q = retime.retime_toppra(path, 1.0, 2.0, DT)
    np.testing.assert_array_equal(q[-1], [0.5, 0.5])
    assert retime.within_limits(q, 1.0, 2.0, DT)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"qd_max": 0.0}, "qd_max"),
        ({"qdd_max": [1.0, 2.0, 3.0]}, "qdd_max"),
        ({"dt": 0.0}, "dt"),
        ({"safety": 1.5}, "safety"),
    ],
)
def test_retime_toppra_rejects_bad_arguments(kwargs, match):
    args = {"path": np.zeros((2, 2)), "qd_max": 1.0, "qdd_max": 1.0, "dt": DT} | kwargs
    with pytest.raises(ValueError, match=match):
        retime.retime_toppra(**args)


# -- jerk-limited (S-curve) moves from Ruckig --------------------------------------------------

J = 16.0
"""Jerk limit of the hand-computed S-curve: a / j = 0.25 s to reach full acceleration."""


def _jerk(q: np.ndarray, dt: float) -> np.ndarray:
    """Jerk by finite differences, at rest before q[0] and after q[-1]."""
    _, acceleration = _finite_differences(np.concatenate([q[:1], q, q[-1:]]), dt)
    return np.diff(acceleration, axis=0) / dt


def test_jerk_limited_segment_hand_computed_duration_and_limits():
    # Every limit is reached (v >= a^2 / j = 1, distance >= v (v / a + a / j) = 1.5): the
    # duration is distance / v + v / a + a / j = 1.5 + 0.5 + 0.25 = 2.25 s.
    dt = 0.01
    q = retime.jerk_limited_segment([0.0], [3.0], V, A, J, dt)
    assert q.shape == (227, 1)  # 225 periods, then the period at rest on the goal
    assert q[0, 0] == 0.0 and q[-2, 0] == q[-1, 0] == 3.0
    velocity, acceleration = _finite_differences(q, dt)
    jerk = _jerk(q, dt)
    assert np.max(np.abs(velocity)) <= V * (1 + 1e-9) and np.max(velocity) >= 0.999 * V
    assert np.max(np.abs(acceleration)) <= A * (1 + 1e-9)
    assert np.max(np.abs(acceleration)) >= 0.99 * A
    assert np.max(np.abs(jerk)) <= J * (1 + 1e-6)
    # Hand-computed: the jerk phase ends at t = 0.25 s with s = j t^3 / 6 = 16 / 6 / 64.
    assert q[25, 0] == pytest.approx(J * 0.25**3 / 6, abs=1e-9)
    # The trapezoid of the same v, a is a / j faster and its jerk is unbounded (A / dt per step).
    trapezoid = retime.trapezoidal_segment([0.0], [3.0], V, A, dt)
    assert len(q) - len(trapezoid) == 25
    assert np.max(np.abs(_jerk(trapezoid, dt))) > 10 * J


def test_jerk_limited_segment_synchronizes_joints_on_a_straight_line():
    q0, q1 = np.array([0.0, 1.0, 0.5]), np.array([3.0, -0.5, 0.5])
    q = retime.jerk_limited_segment(q0, q1, V, A, J, 0.01)
    phase = (q[:, 0] - q0[0]) / (q1[0] - q0[0])
    np.testing.assert_allclose(q, q0 + phase[:, None] * (q1 - q0), atol=1e-12)
    assert q.shape == (227, 3)  # joint 1 (3 rad) sets the time
    assert np.max(np.abs(_jerk(q, 0.01))) <= J * (1 + 1e-6)
    still = retime.jerk_limited_segment([0.3, 0.2], [0.3, 0.2], V, A, J, DT)
    assert still.shape == (1, 2)
    with pytest.raises(ValueError, match="jerk_max"):
        retime.jerk_limited_segment([0.0], [1.0], V, A, [1.0, 2.0], DT)
