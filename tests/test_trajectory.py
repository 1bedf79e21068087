"""Trajectory metrics against hand-computed values, export round trips and the limit validator."""

import json

import numpy as np
import pytest

from td3x.evaluation import trajectory
from td3x.sim import limits

DT = 0.05
LIMITS = limits.make_joint_limits(
    q_min=[-3.0, -3.0], q_max=[3.0, 3.0], qd_max=[2.0, 1.0], qdd_max=[10.0, 10.0]
)


def straight_line(steps: int = 40, speed=(0.3, -0.4)) -> np.ndarray:
    t = DT * np.arange(steps + 1)[:, None]
    return np.array([0.1, 0.2]) + t * np.asarray(speed)


def cubic(a=(0.8, -0.5), steps: int = 30) -> np.ndarray:
    t = DT * np.arange(steps + 1)[:, None]
    return np.asarray(a) * t**3


def test_straight_line_length_speed_and_zero_jerk():
    q = straight_line(steps=40, speed=(0.3, -0.4))
    # ||v|| = 0.5 rad/s over 40 steps of 0.05 s = 2 s -> 1 rad.
    assert trajectory.joint_path_length(q) == pytest.approx(1.0, rel=1e-12)
    qd = trajectory.velocities(q, DT)
    np.testing.assert_allclose(qd[0], 0.0)  # starts at rest
    np.testing.assert_allclose(qd[1:], np.broadcast_to([0.3, -0.4], (40, 2)), rtol=1e-9)
    qdd = trajectory.accelerations(q, DT)
    np.testing.assert_allclose(qdd[1], [0.3 / DT, -0.4 / DT], rtol=1e-9)  # out of rest
    np.testing.assert_allclose(qdd[2:], 0.0, atol=1e-9)
    stats = trajectory.jerk_stats(q, DT)
    assert stats.max == pytest.approx(0.0, abs=1e-6)
    assert stats.integrated_sq == pytest.approx(0.0, abs=1e-9)
    assert trajectory.execution_time(40, DT) == pytest.approx(2.0)


def test_cubic_has_constant_jerk_6a_and_known_integral():
    a, steps = np.array([0.8, -0.5]), 30
    q = cubic(a, steps)
    j = trajectory.jerks(q, DT)
    assert j.shape == (steps - 2, 2)
    np.testing.assert_allclose(j, np.broadcast_to(6 * a, j.shape), rtol=1e-6)
    stats = trajectory.jerk_stats(q, DT)
    duration = steps * DT
    assert stats.max == pytest.approx(6 * 0.8, rel=1e-6)
    assert stats.mean == pytest.approx(6 * (0.8 + 0.5) / 2, rel=1e-6)
    assert stats.integrated_sq == pytest.approx(36 * (a**2).sum() * duration, rel=1e-6)
    one = trajectory.jerk_stats(q[:, :1], DT)
    assert one.integrated_sq == pytest.approx(36 * 0.8**2 * duration, rel=1e-6)


def test_phase_split_parts_sum_to_the_whole_and_the_handover_goes_to_the_second():
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.normal(size=(21, 2)), axis=0) * 0.01
    whole_jerk = trajectory.jerk_stats(q, DT).integrated_sq
    whole_path = trajectory.joint_path_length(q)
    for b in range(-1, 23):
        split = trajectory.phase_split(q, DT, b)
        assert sum(split.jerk_integrated_sq) == pytest.approx(whole_jerk, rel=1e-12)
        assert sum(split.joint_path_length) == pytest.approx(whole_path, rel=1e-12)
        assert split.second_time_s == pytest.approx((20 - min(max(b, 0), 20)) * DT)
    # The first phase's jerk ends with j[b] (samples q[b-3..b]): nothing before b = 3.
    for b in (0, 1, 2):
        assert trajectory.phase_split(q, DT, b).jerk_integrated_sq == (0.0, whole_jerk)
    j2 = (trajectory.jerks(q, DT) ** 2).sum(axis=1)
    weight = 20 * DT / 18  # jerk_stats's: duration over its 18 jerk samples
    first = trajectory.phase_split(q, DT, 5).jerk_integrated_sq[0]
    assert first == pytest.approx(weight * j2[:3].sum(), rel=1e-12)  # j[3], j[4], j[5]
    assert trajectory.phase_split(q, DT, 5).joint_path_length[0] == pytest.approx(
        trajectory.joint_path_length(q[:6]), rel=1e-12
    )
    assert trajectory.phase_split(q, DT, 20) == trajectory.phase_split(q, DT, 99)
    assert trajectory.phase_split(q, DT, 20).jerk_integrated_sq == (whole_jerk, 0.0)
    short = trajectory.phase_split(straight_line(steps=2), DT, 1)
    assert np.isnan(short.jerk_integrated_sq).all() and short.joint_path_length[1] > 0


def test_braking_tail_stops_each_joint_at_its_limit():
    # Final velocities 1 and -0.25 rad/s; 10 rad/s^2 at dt 0.05 removes 0.5 rad/s a step: joint 0
    # moves 0.5 * 0.05 = 0.025 then stops, joint 1 stops at once; the last row repeats (at rest).
    q = np.array([[0.0, 0.0], [0.05, -0.0125]])
    tail = trajectory.braking_tail(q, np.array([10.0, 10.0]), 0.05)
    np.testing.assert_allclose(tail, [[0.075, -0.0125], [0.075, -0.0125]])
    # The braking samples (from q[-1] on; q's own start from rest is not the tail's) keep the limit.
    braking = trajectory.accelerations(np.concatenate([q, tail]), 0.05)[len(q) :]
    np.testing.assert_allclose(braking, [[-10.0, 5.0], [-10.0, 0.0]])
    assert trajectory.braking_tail(np.zeros((3, 2)), 10.0, 0.05).shape == (0, 2)


def test_too_short_for_jerk_is_nan_not_zero():
    stats = trajectory.jerk_stats(straight_line(steps=2), DT)
    assert np.isnan(stats.mean) and np.isnan(stats.max) and np.isnan(stats.integrated_sq)


def test_cartesian_path_length_of_a_polyline():
    pos = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [0.3, 0.4, 1.2]])
    assert trajectory.cartesian_path_length(pos) == pytest.approx(0.5 + 1.2)


def test_trajectory_from_positions_has_uniform_time():
    traj = trajectory.Trajectory.from_positions(straight_line(steps=10), DT, t0=1.0)
    assert traj.steps == 10 and traj.num_joints == 2
    assert traj.dt == pytest.approx(DT) and traj.duration == pytest.approx(0.5)
    np.testing.assert_allclose(traj.t, 1.0 + DT * np.arange(11))


def test_csv_round_trip_is_exact(tmp_path):
    traj = trajectory.Trajectory.from_positions(cubic() + 0.1234567890123, DT)
    path = trajectory.save_csv(tmp_path / "traj.csv", traj)
    header = path.read_text().splitlines()[0]
    assert header == "t,q1,q2,qd1,qd2,qdd1,qdd2"
    back = trajectory.load_trajectory(path)
    for name in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))


def test_json_round_trip_is_exact_and_keeps_meta(tmp_path):
    traj = trajectory.Trajectory.from_positions(cubic(), DT)
    path = trajectory.save_json(tmp_path / "traj.json", traj, meta={"planner": "rrt"})
    doc = json.loads(path.read_text())
    assert doc["meta"] == {"planner": "rrt"} and doc["dt"] == pytest.approx(DT)
    back = trajectory.load_trajectory(path)
    for name in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))


def test_load_rejects_wrong_files(tmp_path):
    bad_header = tmp_path / "bad.csv"
    bad_header.write_text("time,a,b\n0,1,2\n")
    with pytest.raises(ValueError, match="header must be"):
        trajectory.load_trajectory(bad_header)
    future = tmp_path / "future.json"
    future.write_text(json.dumps({"format": 99, "t": [], "q": [], "qd": [], "qdd": []}))
    with pytest.raises(ValueError, match="format 99"):
        trajectory.load_trajectory(future)
    with pytest.raises(ValueError, match=r"\.csv or \.json"):
        trajectory.load_trajectory(tmp_path / "traj.txt")


def smooth_move(steps: int = 60) -> np.ndarray:
    """A cosine ramp of 0.5 rad on each joint over 3 s: peak speed 0.26 rad/s, peak accel 0.27."""
    s = (1 - np.cos(np.pi * np.arange(steps + 1) / steps)) / 2
    return np.array([0.0, 0.5])[None] + 0.5 * s[:, None]


def test_validator_passes_a_good_trajectory():
    report = trajectory.validate(trajectory.Trajectory.from_positions(smooth_move(), DT), LIMITS)
    assert report.ok, str(report)
    counts = trajectory.limit_violations(
        trajectory.Trajectory.from_positions(smooth_move(), DT), LIMITS
    )
    assert counts["velocity_violations"] == 0 and counts["acceleration_violations"] == 0
    assert 0 < counts["velocity_max_ratio"] < 0.3


def test_validator_flags_a_velocity_break_at_its_time_and_joint():
    q = smooth_move()
    q[25:, 1] += 0.08  # joint 2 jumps 0.08 rad in one step at k = 25: 1.6 rad/s > 1 rad/s
    traj = trajectory.Trajectory.from_positions(q, DT)
    report = trajectory.validate(traj, LIMITS)
    assert not report.ok
    velocity = [v for v in report.violations if v.quantity == "velocity"]
    assert len(velocity) == 1
    (v,) = velocity
    assert v.joint == 2 and v.time == pytest.approx(25 * DT)
    assert v.limit == pytest.approx(1.0) and v.value > 1.5
    assert "J2 velocity" in str(v)
    # The jump also breaks the acceleration limit, entering and leaving it (k = 25, 26).
    accel = sorted(v.time for v in report.violations if v.quantity == "acceleration")
    assert accel == pytest.approx([25 * DT, 26 * DT])
    counts = trajectory.limit_violations(traj, LIMITS)
    assert counts["velocity_violations"] == 1 and counts["velocity_max_ratio"] > 1.5


def test_validator_checks_position_jerk_and_time_base():
    q = smooth_move()
    q[40:, 0] = np.linspace(3.0, 3.01, len(q) - 40)  # past q_max = 3 on joint 1
    traj = trajectory.Trajectory.from_positions(q, DT)
    report = trajectory.validate(traj, LIMITS, jerk_max=1e6)
    positions = [v for v in report.violations if v.quantity == "position"]
    assert positions and all(v.joint == 1 and v.limit == 3.0 for v in positions)
    assert positions[0].time > 40 * DT  # the first sample sits exactly on the limit
    assert not any(v.quantity == "jerk" for v in report.violations)
    tight = trajectory.validate(trajectory.Trajectory.from_positions(q, DT), LIMITS, jerk_max=1.0)
    assert any(v.quantity == "jerk" for v in tight.violations)

    good = trajectory.Trajectory.from_positions(smooth_move(), DT)
    t = good.t.copy()
    t[10:] += 0.01
    skewed = trajectory.validate(trajectory.Trajectory(t, good.q, good.qd, good.qdd), LIMITS)
    assert any("uniformly" in s for s in skewed.issues)
    qd = good.qd.copy()
    qd[5, 0] = np.nan
    nan = trajectory.validate(trajectory.Trajectory(good.t, good.q, qd, good.qdd), LIMITS)
    assert any("qd has 1 non-finite" in s for s in nan.issues) and not nan.ok
