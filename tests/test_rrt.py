"""Tests for td3x.baselines.rrt: segment discretization (hand-computed) and RRT-Connect on the shelf scene."""

import functools

import numpy as np
import pytest

import td3x
from td3x.baselines import rrt

PROBLEM = 2  # a pool problem RRT-Connect solves in well under a second


@functools.cache
def _env():
    return td3x.make_env("shelf", pool_size=64)


def _problem(i: int = PROBLEM) -> tuple[np.ndarray, np.ndarray]:
    pool = _env().pool
    return np.asarray(pool.start_q[i], np.float64), np.asarray(pool.target_q[i], np.float64)


def _colliding_configuration() -> np.ndarray:
    """Home with the shoulder turned down: the upper arm goes through the floor."""
    q = np.array(_env().scene.home, np.float64)
    q[1] = 1.4
    assert not _env().arm.configurations_free(q[None])[0]
    return q


def test_segment_configurations_hand_computed():
    # max |dq| = 0.05 at resolution 0.02: ceil(2.5) = 3 steps of a third each; q0 excluded.
    points = rrt.segment_configurations([0.0, 1.0], [0.05, 0.99], 0.02)
    np.testing.assert_allclose(
        points, [[0.05 / 3, 1.0 - 0.01 / 3], [0.1 / 3, 1.0 - 0.02 / 3], [0.05, 0.99]], atol=1e-15
    )
    assert rrt.segment_configurations([0.0], [0.0], 0.02).shape == (1, 1)


def test_densify_path_keeps_waypoints_and_resolution():
    path = np.array([[0.0, 0.0], [0.1, -0.03], [0.1, 0.2]])
    dense = rrt.densify_path(path, 0.02)
    assert len(dense) == 1 + 5 + 12
    for waypoint in path:
        assert np.any(np.all(dense == waypoint, axis=1))
    assert np.max(np.abs(np.diff(dense, axis=0))) <= 0.02 + 1e-12


def test_rrt_connect_finds_a_collision_free_path():
    env = _env()
    start, goal = _problem()
    checker = rrt.CollisionChecker(env)
    assert not checker.segment_free(start, goal)  # the straight joint move hits the shelf
    result = rrt.plan_rrt_connect(env, start, goal, time_limit_s=10.0, seed=0)
    assert result.success, result.status
    assert result.status == "Exact solution"
    np.testing.assert_array_equal(result.path[0], start)
    np.testing.assert_array_equal(result.path[-1], goal)
    assert len(result.path) >= 3  # a detour needs at least one intermediate waypoint
    assert result.collision_checks > 0 and result.planning_time_s > 0
    dense = rrt.densify_path(result.path, 0.01)  # twice as fine as the planner's own checks
    assert np.all(env.arm.configurations_free(dense))


def test_rrt_connect_is_deterministic_per_seed():
    env = _env()
    start, goal = _problem()
    first = rrt.plan_rrt_connect(env, start, goal, time_limit_s=10.0, seed=3)
    second = rrt.plan_rrt_connect(env, start, goal, time_limit_s=10.0, seed=3)
    assert first.success and second.success
    np.testing.assert_array_equal(first.path, second.path)


def test_rrt_connect_without_simplification_is_longer():
    env = _env()
    start, goal = _problem()
    raw = rrt.plan_rrt_connect(env, start, goal, time_limit_s=10.0, seed=0, simplify=False)
    short = rrt.plan_rrt_connect(env, start, goal, time_limit_s=10.0, seed=0)
    assert raw.success and short.success

    def length(path: np.ndarray) -> float:
        return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))

    assert length(short.path) < length(raw.path)
    assert np.all(env.arm.configurations_free(rrt.densify_path(raw.path, 0.01)))


def test_rrt_connect_goal_in_collision_fails_cleanly():
    start, _ = _problem()
    result = rrt.plan_rrt_connect(_env(), start, _colliding_configuration(), time_limit_s=1.0)
    assert not result.success
    assert result.path.shape == (0, 6)
    assert result.status.startswith("invalid goal")
    assert result.collision_checks == 2  # start and goal only: no search was started


def test_rrt_connect_rejects_malformed_input():
    start, _ = _problem()
    with pytest.raises(ValueError, match="goal_q"):
        rrt.plan_rrt_connect(_env(), start, np.zeros(5))
    with pytest.raises(ValueError, match="resolution"):
        rrt.plan_rrt_connect(_env(), start, start, resolution=0.0)
