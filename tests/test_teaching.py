"""Tests for td3x.baselines.teaching: the teach-pendant via-point baseline on the shelf scene."""

import functools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import td3x
from td3x.baselines import retime, rrt, teaching

PROBLEM = 0  # its program is start -> pre-approach point -> goal


@functools.cache
def _env():
    return td3x.make_env("shelf", pool_size=64)


@functools.cache
def _plan(i: int = PROBLEM) -> teaching.TeachingResult:
    pool = _env().pool
    return teaching.plan_teaching(_env(), np.asarray(pool.start_q[i]), np.asarray(pool.target_q[i]))


def test_teaching_candidates_order_and_raised_joints():
    home = np.array([1.0, -1.5, 1.5, -1.5, -1.5, 0.0])
    start = np.array([2.0, -1.0, 1.0, -1.0, -1.0, 0.3])
    goal = np.array([-0.5, -1.0, 1.0, 0.0, 1.0, 0.0])
    approach = np.stack([goal + 0.1, goal + 0.2, goal + 0.3])
    candidates = teaching.teaching_candidates(home, start, goal, approach)
    names = [name for name, _ in candidates]
    assert names[:3] == ["home", "pre-approach", "start raised"]
    vias = dict(candidates)
    np.testing.assert_array_equal(vias["home"], home[None])
    np.testing.assert_array_equal(vias["pre-approach"], approach[1][None])
    np.testing.assert_array_equal(vias["start raised"][0], [2.0, -1.5, 1.5, -1.0, -1.0, 0.3])
    np.testing.assert_array_equal(vias["goal raised"][0], [-0.5, -1.5, 1.5, 0.0, 1.0, 0.0])
    np.testing.assert_array_equal(vias["pre-approach + close approach"], approach[[1, 0]])
    side = np.stack([goal - 0.1, goal - 0.2, goal - 0.3, goal - 0.4])
    vias = dict(teaching.side_approaches(home, side))
    np.testing.assert_array_equal(vias["side approach"], side[::-1])  # farthest first
    np.testing.assert_array_equal(vias["home + side approach"], np.vstack([home, side[::-1]]))


def test_tool_retreat_moves_the_tool_back_along_its_axis():
    env = _env()
    goal = np.asarray(env.pool.target_q[PROBLEM], np.float64)
    retreated = teaching.tool_retreat(env, goal, [0.1, 0.3])
    pos, quat = env.arm.tool_poses(np.vstack([goal, retreated]))
    rot = Rotation.from_quat(np.asarray(quat, np.float64))
    axis = rot[0].as_matrix()[:, 2]
    for k, distance in enumerate([0.1, 0.3], start=1):
        assert np.linalg.norm(pos[k] - (pos[0] - distance * axis)) < 0.015
        assert (rot[k] * rot[0].inv()).magnitude() < 0.02


def test_tool_retreat_along_a_direction_holds_the_orientation():
    env = _env()
    goal = np.asarray(env.pool.target_q[PROBLEM], np.float64)
    direction = teaching.toward_base(env, goal)
    pos, quat = env.arm.tool_poses(goal[None])
    np.testing.assert_allclose(direction[:2], -pos[0, :2] / np.linalg.norm(pos[0, :2]), rtol=1e-6)
    assert direction[2] == 0.0
    retreated = teaching.tool_retreat(env, goal, [0.2], direction=2.0 * direction)
    pos, quat = env.arm.tool_poses(np.vstack([goal, retreated]))
    rot = Rotation.from_quat(np.asarray(quat, np.float64))
    assert np.linalg.norm(pos[1] - (pos[0] + 0.2 * direction)) < 0.015
    assert (rot[1] * rot[0].inv()).magnitude() < 0.02
    with pytest.raises(ValueError, match="nonzero 3-vector"):
        teaching.tool_retreat(env, goal, [0.2], direction=np.zeros(3))


def test_side_approach_reaches_under_the_overhead_bar():
    # Overhead problem 5 (pool of 64): its goal lies under the bar, where the tool-axis
    # pre-approach point (straight up) is blocked; the side approach reaches in from the near side.
    env = td3x.make_env("overhead", pool_size=64)
    start, goal = (np.asarray(x[5], np.float64) for x in (env.pool.start_q, env.pool.target_q))
    result = teaching.plan_teaching(env, start, goal, random_tries=0)
    assert result.success and result.status == "side approach", result.status
    assert len(result.via_points) == 4
    assert np.all(rrt.CollisionChecker(env, resolution=0.005).free(result.q))
    np.testing.assert_allclose(result.q[-1], goal, atol=1e-9)


def test_teaching_trajectory_is_collision_free_and_ends_at_the_goal():
    env = _env()
    result = _plan()
    assert result.success, result.status
    start = np.asarray(env.pool.start_q[PROBLEM], np.float64)
    goal = np.asarray(env.pool.target_q[PROBLEM], np.float64)
    assert not rrt.CollisionChecker(env).segment_free(start, goal)  # a via point was needed
    np.testing.assert_array_equal(result.q[0], start)
    np.testing.assert_array_equal(result.q[-1], goal)
    assert len(result.via_points) >= 1
    assert np.all(env.arm.configurations_free(rrt.densify_path(result.q, 0.01)))
    limits = env.limits
    assert retime.within_limits(
        result.q, np.asarray(limits.qd_max), np.asarray(limits.qdd_max), env.dt
    )


def test_teaching_stops_at_each_via_point():
    env = _env()
    result = _plan()
    assert len(result.via_indices) == len(result.via_points)
    qdd_max = np.asarray(env.limits.qdd_max, np.float64)
    for index, via in zip(result.via_indices, result.via_points, strict=True):
        np.testing.assert_array_equal(result.q[index], via)
        # At rest at the via point: within one period the speed is at most qdd_max dt / 2
        # (average of a ramp from zero), far below the cruise speed of a passing move.
        for step in (result.q[index] - result.q[index - 1], result.q[index + 1] - result.q[index]):
            assert np.all(np.abs(step) / env.dt <= 0.5 * qdd_max * env.dt * (1 + 1e-9))
    velocity = np.diff(result.q, axis=0) / env.dt
    assert np.max(np.abs(velocity)) > 1.0  # the moves themselves are fast


def test_teaching_goal_in_collision_fails_cleanly():
    env = _env()
    goal = np.array(env.scene.home, np.float64)
    goal[1] = 1.4  # shoulder down: the upper arm goes through the floor
    result = teaching.plan_teaching(env, np.asarray(env.pool.start_q[PROBLEM]), goal)
    assert not result.success
    assert result.status.startswith("invalid goal")
    assert result.q.shape == (0, 6) and result.via_points.shape == (0, 6)


def test_plan_teaching_rejects_malformed_input():
    with pytest.raises(ValueError, match="start_q"):
        teaching.plan_teaching(_env(), np.zeros(3), np.zeros(6))


def test_jerk_limited_teaching_runs_the_same_program_within_the_jerk_limit():
    env = _env()
    pool = env.pool
    start, goal = np.asarray(pool.start_q[PROBLEM]), np.asarray(pool.target_q[PROBLEM])
    smooth = teaching.plan_teaching(env, start, goal, jerk_max=100.0)
    sharp = _plan()
    assert smooth.success and smooth.status == sharp.status
    np.testing.assert_array_equal(smooth.via_points, sharp.via_points)
    np.testing.assert_array_equal(smooth.q[-1], goal)
    for index, via in zip(smooth.via_indices, smooth.via_points, strict=True):
        np.testing.assert_array_equal(smooth.q[index], via)
    padded = np.concatenate([smooth.q[:1]] * 3 + [smooth.q] + [smooth.q[-1:]] * 3)
    jerk = np.diff(padded, n=3, axis=0) / env.dt**3
    assert np.max(np.abs(jerk)) <= 100.0 * (1 + 1e-6)
    assert len(smooth.q) > len(sharp.q)  # ramping the acceleration costs time
    assert np.all(env.arm.configurations_free(rrt.densify_path(smooth.q, 0.01)))
    with pytest.raises(ValueError, match="jerk_max"):
        teaching.plan_teaching(env, start, goal, jerk_max=0.0)
