"""The fine-positioning servo's laws against hand-computed values (`td3x.sim.servo`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import td3x
from td3x.sim import servo
from td3x.sim.servo import ServoConfig

ACCEL, JERK, SPEED, DT = 10.0, 100.0, 3.15, 0.05


@pytest.mark.parametrize(
    ("speed", "accel", "expected"),
    [
        (0.0, 0.0, 0.0),
        (1.0, 0.0, 0.1),  # v <= A^2/J: peak deceleration sqrt(J v) = 10 over 0.2 s at 0.5 m/s mean
        (3.0, 0.0, 0.6),  # 9 / 20 + 3 * 10 / 200
        (
            1.0,
            5.0,
            0.0541667 + 0.1195313,
        ),  # ramp 5 -> 0 in 0.05 s to 1.125, then 1.125 ** 2 / 20 + 1.125 / 20
        (1.0, -10.0, 0.0375 + 0.0166667),  # hold -10 down to 0.5 (0.05 s), ramp off over 0.1 s
        (0.2, -10.0, 0.0021586),  # braking too hard: at rest after 0.02254 s, still decelerating
    ],
)
def test_brake_distance_matches_the_hand_computed_jerk_limited_stops(speed, accel, expected):
    got = float(servo.brake_distance(jnp.float32(speed), jnp.float32(accel), ACCEL, JERK))
    np.testing.assert_allclose(got, expected, atol=2e-6)
    mirrored = float(servo.brake_distance(jnp.float32(-speed), jnp.float32(-accel), ACCEL, JERK))
    np.testing.assert_allclose(mirrored, -expected, atol=2e-6)


def test_brake_distance_without_a_jerk_limit_is_the_constant_deceleration_stop():
    got = servo.brake_distance(jnp.float32(2.0), jnp.float32(0.0), ACCEL, 1e9)
    np.testing.assert_allclose(float(got), 4.0 / 20.0, rtol=1e-4)


def _path_rollout(distance: float, speed: float = 0.0, steps: int = 40) -> np.ndarray:
    """(steps, 3): remaining distance, speed and acceleration after each step of the 1-D law."""
    config = ServoConfig(law="time_optimal", braking=1.0)
    choose = jax.jit(
        lambda s, v, a: servo.path_acceleration(config, s, v, a, (SPEED, ACCEL, JERK), DT)
    )
    s, v, a, out = distance, speed, 0.0, []
    for _ in range(steps):
        a = float(choose(jnp.float32(s), jnp.float32(v), jnp.float32(a)))
        v = v + a * DT
        s = s - v * DT
        out.append((s, v, a))
    return np.asarray(out)


def test_the_time_optimal_path_law_comes_to_rest_on_the_goal_near_the_continuous_optimum():
    # Rest to rest over 1.1 rad at A = 10, J = 100: peak speed v with (v^2 + v) / 10 = 1.1,
    # v = 2.854 < 3.15, so the optimum takes 2 (v / A + A / J) = 0.771 s.
    path = _path_rollout(1.1)
    remaining, speed, accel = path.T
    at_rest = np.flatnonzero((np.abs(remaining) < 1e-3) & (np.abs(speed) < 0.05))
    assert at_rest.size and (at_rest[0] + 1) * DT <= 0.771 + 3 * DT
    assert np.all(remaining > -1e-4)  # no overshoot
    assert np.abs(accel).max() <= ACCEL * (1 + 1e-5)
    assert np.abs(np.diff(np.concatenate([[0.0], accel]))).max() <= JERK * DT * (1 + 1e-5)
    assert np.all(np.abs(path[at_rest[0] :, 1]) < 0.05)  # and it stays


def test_the_time_optimal_path_law_turns_an_arm_that_arrives_at_speed():
    path = _path_rollout(0.2, speed=2.5)
    remaining, speed, _ = path.T
    assert remaining.min() < 0  # 2.5 rad/s cannot stop in 0.2 rad: it passes, then comes back
    assert abs(remaining[-1]) < 1e-3 and abs(speed[-1]) < 0.05


def test_joint_goal_solves_a_reachable_pose_and_says_when_it_cannot():
    env = td3x.make_env("open", pool_size=8)
    q_star = jnp.asarray([0.3, -1.2, 1.4, -1.6, -1.5, 0.2], jnp.float32)
    pose_jacobian = env.kinematics.tool_jacobian
    target = pose_jacobian(q_star)[:2]
    config = ServoConfig(law="time_optimal")
    start = q_star + jnp.asarray([0.1, -0.08, 0.1, 0.05, -0.1, 0.1])
    goal = servo.joint_goal(config, pose_jacobian, start, *target, env.limits)
    assert bool(servo.solves(pose_jacobian, goal, *target))
    error = servo.pose_error(*pose_jacobian(goal)[:2], *target)
    assert float(jnp.linalg.norm(error)) < servo.IK_TOLERANCE
    far = (target[0] + 5.0, target[1])
    goal = servo.joint_goal(config, pose_jacobian, start, *far, env.limits)
    assert not bool(servo.solves(pose_jacobian, goal, *far))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("law", "bang_bang", "law must be one of"),
        ("ik_iterations", 0, "ik_iterations must be an int >= 1"),
        ("braking", 0.0, r"braking must be in \(0, 1\]"),
        ("clear_path_nodes", 1, "clear_path_nodes must be 0 or >= 2"),
        ("clear_path_nodes", 2.0, "clear_path_nodes must be an int"),
    ],
)
def test_servo_config_refuses_settings_it_cannot_run_with(field, value, message):
    with pytest.raises(ValueError, match=message):
        ServoConfig(**{field: value})
