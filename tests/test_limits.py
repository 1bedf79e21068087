"""Tests for td3x.sim.limits: the eq. 3 projection (hand-computed, fuzzed) and MJCF limits."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from td3x.sim import limits as lim

# --------------------------------------------------------------------------------------------------
# constrain_velocity: hand-computed examples
# --------------------------------------------------------------------------------------------------

DT = 0.05
QDD = 10.0
# Gap g = 1.0, dt = 0.05, qdd_max = 10:
#   v_pos = qdd (-1.5 dt + sqrt(2.25 dt^2 + 2 g / qdd)) = 10 (-0.075 + sqrt(0.005625 + 0.2))
#         = 10 (-0.075 + 0.45345893) = 3.7845893 rad/s;
#   check: 1.5 * 3.7845893 * 0.05 + 3.7845893^2 / 20 = 0.2838442 + 0.7161558 = 1.0.
V_POS_GAP_1 = 3.7845893
# Gap g = 0.01: v_pos = 10 (-0.075 + sqrt(0.005625 + 0.002)) = 10 (-0.075 + 0.08732125) = 0.1232125.
V_POS_GAP_001 = 0.1232125


def _one_joint(qd_max: float = 5.0) -> lim.JointLimits:
    return lim.make_joint_limits([-1.0], [1.0], qd_max, QDD)


@pytest.mark.parametrize(
    ("q", "qd_prev", "qd_desired", "expected"),
    [
        (0.0, 0.0, 100.0, 0.5),  # acceleration window: qd_prev + qdd dt = 0.5
        (0.0, 0.0, -2.0, -0.5),
        (0.0, 1.0, 1.2, 1.2),  # inside every bound: passes unchanged
        (0.0, 3.8, 100.0, V_POS_GAP_1),  # position bound v_pos < min(4.3, qd_max = 5)
        (0.0, -3.8, -100.0, -V_POS_GAP_1),  # the lower limit, symmetric
        (0.0, 3.0, 0.0, 2.5),  # braking is limited by the acceleration bound too
        (1.0, 0.0, 100.0, 0.0),  # exactly at q_max: no speed towards it
        (1.0, 0.0, -100.0, -0.5),  # ... but free to leave
        (-1.0, 0.0, -math.inf, 0.0),  # exactly at q_min with an infinite command
        (0.0, 0.0, math.inf, 0.5),
    ],
)
def test_constrain_velocity_hand_computed(q, qd_prev, qd_desired, expected):
    qd = lim.constrain_velocity(
        _one_joint(), jnp.array([q]), jnp.array([qd_prev]), jnp.array([qd_desired]), DT
    )
    np.testing.assert_allclose(np.asarray(qd), [expected], rtol=1e-6, atol=1e-7)


def test_speed_limit_binds_far_from_position_limits():
    qd = lim.constrain_velocity(
        _one_joint(qd_max=0.3), jnp.zeros(1), jnp.array([0.2]), jnp.array([9.0]), DT
    )
    np.testing.assert_allclose(np.asarray(qd), [0.3], rtol=1e-6)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_position_wins_when_state_was_moved_externally(side):
    # q = +-0.99 (gap 0.01) while already moving at 3 rad/s towards the limit: no velocity satisfies
    # both the acceleration window [2.5, 3.5] and v <= v_pos = 0.1232125, so position must win, on
    # both sides (a plain clip(x, lo, hi) with lo > hi would return hi and cross the lower limit).
    limits = _one_joint()
    q = jnp.array([0.99 * side])
    q_next, qd = lim.step_positions(limits, q, jnp.array([3.0 * side]), jnp.array([side * 50]), DT)
    np.testing.assert_allclose(np.asarray(qd), [V_POS_GAP_001 * side], rtol=1e-5)
    assert abs(float(q_next[0])) <= 1.0


def test_step_positions_integrates_and_clips():
    limits = lim.make_joint_limits([-1.0, -1.0], [1.0, 1.0], 5.0, QDD)
    q = jnp.array([0.2, 1.0])
    q_next, qd = lim.step_positions(limits, q, jnp.array([1.0, 0.0]), jnp.array([1.2, 3.0]), DT)
    np.testing.assert_allclose(np.asarray(qd), [1.2, 0.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(q_next), [0.2 + 1.2 * DT, 1.0], rtol=1e-6)


# --------------------------------------------------------------------------------------------------
# limit_jerk: hand-computed examples (qd_max 5, dt 0.05, jerk 100: a may move 5 rad/s^2 per step)
# --------------------------------------------------------------------------------------------------

JERK = 100.0
# Towards qd_max from qd_prev, a <= 2 g / (1.5 dt + sqrt(2.25 dt^2 + 2 g / jerk)), g = 5 - qd_prev:
#   qd_prev 0: 10 / (0.075 + sqrt(0.105625)) = 10 / 0.4 = 25 rad/s^2;
#   qd_prev 4.9: 0.2 / (0.075 + sqrt(0.007625)) = 0.2 / 0.1623212 = 1.232125;
#   towards -qd_max from qd_prev 2 (g = 7): 14 / (0.075 + sqrt(0.145625)) = 30.661.


@pytest.mark.parametrize(
    ("qd_prev", "qdd_prev", "qd_desired", "expected"),
    [
        (0.0, 0.0, 100.0, 0.25),  # a = 25 by the speed rule, then 0 + 5 by the jerk bound
        (1.0, 8.0, 100.0, 1.65),  # a = 8 + 5 = 13 (below the speed rule's 21.76)
        (1.0, 2.0, 1.15, 1.15),  # a = 3, inside every bound: unchanged
        (2.0, 0.0, -10.0, 1.75),  # braking: a = -5 (the jerk bound; the speed rule gives -30.66)
        (4.9, 8.0, 5.0, 4.9 + 0.05 * 3.0),  # the speed rule's 1.23 is below 8 - 5: jerk wins
        (4.9, 1.0, 5.0, 4.9 + 0.05 * 1.232125),  # approaching qd_max: the speed rule binds
    ],
)
def test_limit_jerk_hand_computed(qd_prev, qdd_prev, qd_desired, expected):
    far = lim.make_joint_limits([-100.0], [100.0], 5.0, QDD)  # no position limit in reach
    qd = lim.limit_jerk(
        far,
        jnp.array([0.0]),
        jnp.array([qd_desired]),
        jnp.array([qd_prev]),
        jnp.array([qdd_prev]),
        JERK,
        DT,
    )
    np.testing.assert_allclose(np.asarray(qd), [expected], rtol=1e-5)


def _jerk_limited_run(limits, q0, desired, jerk, dt):
    """One joint from rest at q0: limit_jerk then step_positions on each desired speed.

    Returns q, qd and qdd per sample (the start's first: q0, 0, 0).
    """
    q, qd, qdd, out = q0, 0.0, 0.0, [(q0, 0.0, 0.0)]
    for want in desired:
        wanted = lim.limit_jerk(
            limits, jnp.array([q]), jnp.array([want]), jnp.array([qd]), jnp.array([qdd]), jerk, dt
        )
        q_next, qd_next = lim.step_positions(limits, jnp.array([q]), jnp.array([qd]), wanted, dt)
        qdd = (float(qd_next[0]) - qd) / dt
        q, qd = float(q_next[0]), float(qd_next[0])
        out.append((q, qd, qdd))
    return tuple(np.asarray(x) for x in zip(*out, strict=True))


def test_jerk_limited_run_up_to_full_speed_ramps_every_acceleration():
    limits = lim.make_joint_limits([-100.0], [100.0], 5.0, QDD)  # no position limit in reach
    _, speeds, accels = _jerk_limited_run(limits, 0.0, [5.0] * 60, JERK, DT)
    steps = np.abs(np.diff(accels))
    assert steps.max() <= JERK * DT * (1 + 1e-4)  # the jerk limit held on every step
    assert max(accels) == pytest.approx(QDD, rel=1e-4)  # through the acceleration limit
    assert max(speeds) <= 5.0 and speeds[-1] == pytest.approx(5.0, abs=1e-3)  # onto full speed


def test_a_full_speed_run_at_a_position_limit_brakes_within_the_jerk_limit():
    """[-1, 1] rad, 3 rad/s, 10 rad/s^2, jerk 100, dt 0.05: from rest at -0.9, full speed asked
    towards +1 for 4 s, then towards -1. Before the position rule, eq. 3's brake at the limit took
    the acceleration from 0 to -10 in a step or two (jerk 169 here). Now the jerk limit holds on
    every step, and the joint still reaches each limit."""
    limits = lim.make_joint_limits([-1.0], [1.0], 3.0, 10.0)
    assert lim.brake_horizon(limits, 100.0, DT) == 13  # ceil(4 + 3.5 / 0.5) + 2
    desired = [10.0] * 80 + [-10.0] * 80
    q, _, accels = _jerk_limited_run(limits, -0.9, desired, 100.0, DT)
    assert np.abs(np.diff(accels)).max() <= 100.0 * DT * (1 + 1e-4)
    assert np.abs(accels).max() <= 10.0 * (1 + 1e-5) and np.abs(np.diff(q)).max() <= 3.0 * DT
    assert q.min() >= -1.0 and q.max() <= 1.0
    # Pressed on against each limit, it hovers within a few mm of it, slower than 0.05 rad/s.
    assert q[70:81].min() > 0.99 and np.abs(np.diff(q[70:81])).max() < 0.05 * DT
    assert q[150:].max() < -0.99 and np.abs(np.diff(q[150:])).max() < 0.05 * DT


def _jerk_fuzz_problem(seed: int):
    """`_fuzz_problem`'s limits, starts and commands with random acceleration limits, dt and jerk
    limits per trajectory; returns (limits, q0, desired, dt, jerk, each one's brake_horizon)."""
    limits, _, q0, desired = _fuzz_problem(seed=seed)
    rng = np.random.default_rng(seed)
    qdd_max = rng.uniform(5.0, 20.0, (N_TRAJ, N_JOINTS))
    limits = limits.replace(qdd_max=jnp.asarray(qdd_max, jnp.float32))
    dt = rng.uniform(0.02, 0.1, N_TRAJ)
    jerk = np.exp(rng.uniform(np.log(50.0), np.log(400.0), N_TRAJ))
    horizons = [
        lim.brake_horizon(jax.tree.map(lambda x, i=i: x[i], limits), jerk[i], dt[i])
        for i in range(N_TRAJ)
    ]
    return limits, q0, desired, dt, jerk, horizons


def test_fuzz_the_jerk_limit_holds_every_step_with_eq3():
    """Random limits, dt, jerk limits and starts at rest (some at a limit); random, extreme and
    limit-slamming commands for 200 steps: every step's acceleration differs from the previous one
    by at most jerk dt, and eq. 3's speed, acceleration and position limits hold."""
    limits, q0, desired, dt, jerk, horizons = _jerk_fuzz_problem(seed=2)
    qdd_max = np.asarray(limits.qdd_max, np.float64)
    horizon = max(horizons)

    def rollout(limits, dt, jerk, q0, desired):
        def body(carry, qd_desired):
            q, qd_prev, qdd_prev = carry
            wanted = lim.limit_jerk(limits, q, qd_desired, qd_prev, qdd_prev, jerk, dt, horizon)
            q_next, qd = lim.step_positions(limits, q, qd_prev, wanted, dt)
            after = (q_next, qd, (qd - qd_prev) / dt)
            return after, after

        zeros = jnp.zeros_like(q0)
        return jax.lax.scan(body, (q0, zeros, zeros), desired)[1]

    batched = jax.jit(jax.vmap(rollout, in_axes=(0, 0, 0, 0, 1), out_axes=1))
    f32 = jnp.float32
    q, qd, qdd = (
        np.asarray(x, np.float64)
        for x in batched(limits, jnp.asarray(dt, f32), jnp.asarray(jerk, f32), q0, desired)
    )
    accels = np.concatenate([np.zeros_like(qdd[:1]), qdd])
    step = jerk[None, :, None] * dt[None, :, None]
    # float32 velocities divided by dt twice: about 1e-3 rad/s^2 of rounding per acceleration.
    assert np.all(np.abs(np.diff(accels, axis=0)) <= step * (1 + 1e-4) + 2e-3)
    assert np.all(np.abs(qd) <= np.asarray(limits.qd_max, np.float64) * (1 + REL_TOL))
    assert np.all(np.abs(qdd) <= qdd_max * (1 + 1e-4) + 2e-3)
    assert np.all((q >= np.asarray(limits.q_min)) & (q <= np.asarray(limits.q_max)))
    near = np.minimum(q - np.asarray(limits.q_min), np.asarray(limits.q_max) - q) < 0.05
    assert near.mean() > 0.05  # the commands drive the joints to their limits


def test_jerk_limited_brake_step_by_hand():
    """qdd_max 10, jerk 100, dt 0.05 (a jerk window of +-5 rad/s^2 per step), from 1 rad/s, qdd 0.
    Each step aims at the hardest deceleration that can still be ramped back to 0 before rest,
    v(g) = 2 g / (1.5 dt + sqrt(2.25 dt^2 + 2 g / jerk)) at g = |qd|: v(1) = 8.508, clipped to the
    window: -5, qd 0.75; v(0.75) = 6.8614: qd 0.40693; v(0.40693) = 4.2318: qd 0.19534; then
    |qd| <= jerk dt^2 = 0.25 and -qd / dt = -3.9068 lies in the window: the step ends at rest, and
    the acceleration's return from -3.9 to 0 is inside the jerk limit too. At rest it stays."""
    limits = lim.make_joint_limits([-100.0], [100.0], 5.0, QDD)
    q, qd, qdd, speeds, accels = jnp.zeros(1), jnp.ones(1), jnp.zeros(1), [], []
    for _ in range(6):
        q, qd_next = lim.brake_step(limits, q, qd, qdd, DT, JERK)
        qd, qdd = qd_next, (qd_next - qd) / DT
        speeds.append(float(qd[0]))
        accels.append(float(qdd[0]))
    np.testing.assert_allclose(speeds, [0.75, 0.40693, 0.19534, 0, 0, 0], atol=1e-5)
    np.testing.assert_allclose(accels, [-5, -6.8614, -4.2318, -3.9068, 0, 0], atol=1e-3)
    assert speeds[3:] == [0.0, 0.0, 0.0]  # exactly at rest
    # Without a jerk limit it is eq. 3's brake at qdd_max: 1 -> 0.5 -> 0.
    _, qd_plain = lim.brake_step(limits, jnp.zeros(1), jnp.ones(1), jnp.zeros(1), DT)
    assert float(qd_plain[0]) == pytest.approx(0.5)


def test_fuzz_the_jerk_limited_brake_keeps_the_limit_and_comes_to_rest_in_the_horizon():
    """The jerk fuzz's runs, each switched at a random step to `brake_step`: from every state the
    jerk limit reached, the brake keeps the jerk limit and eq. 3, is at rest within
    `brake_horizon` steps and stays there (what the shield's failsafe relies on)."""
    limits, q0, desired, dt, jerk, horizons = _jerk_fuzz_problem(seed=3)
    horizon = max(horizons)
    switch = np.random.default_rng(4).integers(1, N_STEPS - horizon, N_TRAJ)

    def rollout(limits, dt, jerk, q0, desired, switch):
        def body(carry, inputs):
            q, qd_prev, qdd_prev = carry
            qd_desired, k = inputs
            wanted = lim.limit_jerk(limits, q, qd_desired, qd_prev, qdd_prev, jerk, dt, horizon)
            driven = lim.step_positions(limits, q, qd_prev, wanted, dt)
            braked = lim.brake_step(limits, q, qd_prev, qdd_prev, dt, jerk)
            q_next, qd = jax.tree.map(lambda a, b: jnp.where(k >= switch, b, a), driven, braked)
            after = (q_next, qd, (qd - qd_prev) / dt)
            return after, after

        zeros = jnp.zeros_like(q0)
        steps = jnp.arange(desired.shape[0])
        return jax.lax.scan(body, (q0, zeros, zeros), (desired, steps))[1]

    batched = jax.jit(jax.vmap(rollout, in_axes=(0, 0, 0, 0, 1, 0), out_axes=1))
    f32 = jnp.float32
    q, qd, qdd = (
        np.asarray(x, np.float64)
        for x in batched(
            limits, jnp.asarray(dt, f32), jnp.asarray(jerk, f32), q0, desired, jnp.asarray(switch)
        )
    )
    accels = np.concatenate([np.zeros_like(qdd[:1]), qdd])
    step = jerk[None, :, None] * dt[None, :, None]
    assert np.all(np.abs(np.diff(accels, axis=0)) <= step * (1 + 1e-4) + 2e-3)
    assert np.all(np.abs(qd) <= np.asarray(limits.qd_max, np.float64) * (1 + REL_TOL))
    assert np.all((q >= np.asarray(limits.q_min)) & (q <= np.asarray(limits.q_max)))
    moving = 0
    for i in range(N_TRAJ):
        braking = qd[switch[i] :, i]
        moving += np.any(braking[0] != 0)
        assert np.all(braking[horizons[i] :] == 0), i  # at rest within the horizon, and stays
    assert moving > N_TRAJ // 2  # most brakes start at speed


# --------------------------------------------------------------------------------------------------
# constrain_velocity: fuzz over random limits, starts and extreme commands
# --------------------------------------------------------------------------------------------------

N_TRAJ, N_STEPS, N_JOINTS = 64, 200, 6
REL_TOL = 1e-5


def _fuzz_problem(seed: int):
    """Random per-trajectory limits, dt, in-limit starts (some exactly at a limit) and commands."""
    rng = np.random.default_rng(seed)
    shape = (N_TRAJ, N_JOINTS)
    q_min = rng.uniform(-3.0, -0.05, shape)
    q_max = rng.uniform(0.05, 3.0, shape)
    qd_max = rng.uniform(0.2, 4.0, shape)
    qdd_max = np.exp(rng.uniform(np.log(1.0), np.log(100.0), shape))
    dt = rng.uniform(0.01, 0.1, N_TRAJ)
    q0 = rng.uniform(q_min, q_max)
    q0[:16, :3] = q_max[:16, :3]  # start exactly at a limit
    q0[16:32, 3:] = q_min[16:32, 3:]
    t = np.arange(N_STEPS)[:, None, None]
    alternating = np.where(t % 2 == 0, 1.0, -1.0)
    desired = np.empty((N_STEPS, N_TRAJ, N_JOINTS))
    mode = np.arange(N_TRAJ) % 4
    desired[:, mode == 0] = rng.normal(0.0, 10.0, (N_STEPS, np.sum(mode == 0), N_JOINTS))
    desired[:, mode == 1] = np.broadcast_to(1e30 * alternating, desired[:, mode == 1].shape)
    desired[:, mode == 2] = np.where(t % 40 < 20, np.inf, -np.inf)  # slam into each limit in turn
    desired[:, mode == 3] = rng.choice(
        [-1.0, 1.0], (N_STEPS, np.sum(mode == 3), N_JOINTS)
    ) * np.exp(rng.uniform(np.log(1e-3), np.log(1e30), (N_STEPS, np.sum(mode == 3), N_JOINTS)))
    limits = lim.JointLimits(
        q_min=jnp.asarray(q_min, jnp.float32),
        q_max=jnp.asarray(q_max, jnp.float32),
        qd_max=jnp.asarray(qd_max, jnp.float32),
        qdd_max=jnp.asarray(qdd_max, jnp.float32),
    )
    return limits, jnp.asarray(dt, jnp.float32), jnp.asarray(q0, jnp.float32), desired


def _make_rollout():
    """Jitted vmap over trajectories of a scan over steps; counts its traces."""
    traces = []

    def rollout(limits, dt, q0, desired):
        traces.append(None)

        def body(carry, qd_desired):
            q, qd_prev = carry
            q_next, qd = lim.step_positions(limits, q, qd_prev, qd_desired, dt)
            return (q_next, qd), (q, qd_prev, qd, q_next)

        return jax.lax.scan(body, (q0, jnp.zeros_like(q0)), desired)[1]

    batched = jax.jit(jax.vmap(rollout, in_axes=(0, 0, 0, 1), out_axes=1))
    return batched, traces


def _brake_stays_inside(q, v, q_lo, q_hi, accel_step, dt, tol):
    """Simulates braking v -> v - a dt -> ... -> 0 (velocity held per step) in float64."""
    q, v = q.copy(), v.copy()
    inside = np.ones(q.shape, dtype=bool)
    while np.any(v != 0.0):
        v = np.sign(v) * np.maximum(np.abs(v) - accel_step, 0.0)
        q = q + v * dt
        inside &= (q >= q_lo - tol) & (q <= q_hi + tol)
    return inside


def test_fuzz_all_constraints_hold_every_step_and_stay_feasible():
    limits, dt, q0, desired = _fuzz_problem(seed=0)
    rollout, traces = _make_rollout()
    q, qd_prev, qd, q_next = (np.asarray(a, np.float64) for a in rollout(limits, dt, q0, desired))
    # A second problem of the same shapes reuses the compiled rollout.
    rollout(*_fuzz_problem(seed=1))
    assert len(traces) == 1

    q_min, q_max, qd_max, qdd_max = (
        np.asarray(x, np.float64)[None]
        for x in (limits.q_min, limits.q_max, limits.qd_max, limits.qdd_max)
    )
    dt64 = np.asarray(dt, np.float64)[None, :, None]
    accel_step = qdd_max * dt64
    pos_tol = REL_TOL * np.maximum(np.abs(q_min), np.abs(q_max))

    # 1. speed, 2. acceleration, 3. position before the belt-and-braces clip, then after it exactly.
    assert np.all(np.abs(qd) <= qd_max * (1 + REL_TOL))
    assert np.all(np.abs(qd - qd_prev) <= accel_step + REL_TOL * (accel_step + np.abs(qd_prev)))
    raw_next = q + qd * dt64
    assert np.all((raw_next >= q_min - pos_tol) & (raw_next <= q_max + pos_tol))
    q_next32 = q_next.astype(np.float32)
    assert np.all((q_next32 >= np.asarray(limits.q_min)) & (q_next32 <= np.asarray(limits.q_max)))

    # 3'. from every q_next the joint can still brake to rest inside the limits.
    shape = qd.shape
    inside = _brake_stays_inside(
        q_next,
        qd,
        np.broadcast_to(q_min, shape),
        np.broadcast_to(q_max, shape),
        np.broadcast_to(accel_step, shape),
        np.broadcast_to(dt64, shape),
        np.broadcast_to(pos_tol, shape),
    )
    assert np.all(inside)

    # The docstring's claim: the window max(qd_prev - a dt, -qd_max, -v_neg) ..
    # min(qd_prev + a dt, qd_max, v_pos) is never empty (float64 re-derivation of the bounds).
    def v_adm(gap):
        g = np.maximum(gap, 0.0)
        return qdd_max * (-1.5 * dt64 + np.sqrt(2.25 * dt64**2 + 2.0 * g / qdd_max))

    v_pos, v_neg = v_adm(q_max - q), v_adm(q - q_min)
    lo = np.maximum.reduce([qd_prev - accel_step, -qd_max * np.ones(shape), -v_neg])
    hi = np.minimum.reduce([qd_prev + accel_step, qd_max * np.ones(shape), v_pos])
    assert np.all(lo <= hi + REL_TOL * (accel_step + np.abs(qd_prev)))

    # The fuzz must exercise every bound, or the asserts above prove little.
    assert np.mean(np.isclose(qd, v_pos, rtol=1e-4) & (v_pos < qd_prev + accel_step)) > 0.01
    assert np.mean(np.isclose(np.abs(qd), qd_max[0], rtol=1e-6)) > 0.01
    assert np.mean(np.isclose(np.abs(qd - qd_prev), accel_step, rtol=1e-4)) > 0.1
    assert (
        np.mean(np.isclose(q_next, q_max, atol=1e-3) | np.isclose(q_next, q_min, atol=1e-3)) > 0.01
    )


# --------------------------------------------------------------------------------------------------
# make_joint_limits and limits_from_model
# --------------------------------------------------------------------------------------------------

VEL = '<numeric name="td3x_max_joint_velocity" data="3.15 3.15 3.2"/>'
ACC = '<numeric name="td3x_max_joint_acceleration" data="12"/>'


def _model(numerics: str = VEL + ACC) -> mujoco.MjModel:
    """Three limited hinges (ranges in degrees, like the FR5 manual), a slide, a free hinge."""
    xml = f"""
    <mujoco>
      <compiler angle="degree"/>
      <custom>{numerics}</custom>
      <worldbody>
        <body name="l1">
          <joint name="j1" type="hinge" axis="0 0 1" range="-175 175"/>
          <geom type="capsule" size="0.04" fromto="0 0 0 0 0 0.2"/>
          <body name="l2" pos="0 0 0.2">
            <joint name="j2" type="hinge" axis="0 1 0" range="-265 85"/>
            <geom type="capsule" size="0.04" fromto="0 0 0 0.3 0 0"/>
            <body name="l3" pos="0.3 0 0">
              <joint name="j3" type="hinge" axis="0 1 0" range="-160 160"/>
              <geom type="capsule" size="0.03" fromto="0 0 0 0.3 0 0"/>
              <body name="slider" pos="0.3 0 0">
                <joint name="s" type="slide" axis="1 0 0" range="0 0.1"/>
                <geom type="sphere" size="0.02"/>
                <body name="spinner">
                  <joint name="spin" type="hinge" axis="1 0 0"/>
                  <geom type="sphere" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </worldbody>
    </mujoco>
    """
    return mujoco.MjModel.from_xml_string(xml)


def test_limits_from_model_reads_ranges_and_numerics():
    limits = lim.limits_from_model(_model(), [0, 1, 2])
    np.testing.assert_allclose(np.asarray(limits.q_min), np.deg2rad([-175, -265, -160]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(limits.q_max), np.deg2rad([175, 85, 160]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(limits.qd_max), [3.15, 3.15, 3.2], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(limits.qdd_max), [12.0, 12.0, 12.0], rtol=1e-6)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(limits))


def test_limits_from_model_follows_joint_id_order_and_overrides_win():
    limits = lim.limits_from_model(
        _model(), [2, 0, 1], qd_max_override=[1.0, 2.0, 3.0], qdd_max_override=4.0
    )
    np.testing.assert_allclose(np.asarray(limits.q_max), np.deg2rad([160, 175, 85]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(limits.qd_max), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.asarray(limits.qdd_max), [4.0, 4.0, 4.0])


@pytest.mark.parametrize(
    ("numerics", "match"),
    [(ACC, "td3x_max_joint_velocity"), (VEL, "td3x_max_joint_acceleration")],
)
def test_limits_from_model_missing_numeric_names_it_and_the_convention(numerics, match):
    with pytest.raises(ValueError, match=match) as err:
        lim.limits_from_model(_model(numerics), [0, 1, 2])
    assert "<custom><numeric" in str(err.value)
    assert "override" in str(err.value)


def test_overrides_replace_missing_numerics():
    limits = lim.limits_from_model(_model(""), [0, 1], qd_max_override=3.0, qdd_max_override=9.0)
    np.testing.assert_allclose(np.asarray(limits.qd_max), [3.0, 3.0])
    np.testing.assert_allclose(np.asarray(limits.qdd_max), [9.0, 9.0])


@pytest.mark.parametrize(
    ("numerics", "joint_ids", "kwargs", "match"),
    [
        ('<numeric name="td3x_max_joint_velocity" data="1 2"/>' + ACC, [0, 1, 2], {}, "qd_max"),
        (
            VEL + '<numeric name="td3x_max_joint_acceleration" data="0 1 1"/>',
            [0, 1, 2],
            {},
            "qdd_max",
        ),
        (VEL + ACC, [0, 1], {}, "qd_max"),  # 3 values for 2 joints
        (VEL + ACC, [0, 1, 2], {"qdd_max_override": -1.0}, "qdd_max_override"),
        (VEL + ACC, [0, 1, 2], {"qd_max_override": [1.0, 2.0]}, "qd_max_override"),
        (VEL + ACC, [0, 3], {"qd_max_override": 1.0}, "not a hinge"),
        (VEL + ACC, [0, 4], {"qd_max_override": 1.0}, "no range"),
        (VEL + ACC, [0, 7], {}, "joint_ids"),
        (VEL + ACC, [0, 0, 1], {}, "distinct"),
        (VEL + ACC, [], {}, "joint_ids"),
    ],
)
def test_limits_from_model_rejects_bad_input(numerics, joint_ids, kwargs, match):
    with pytest.raises(ValueError, match=match):
        lim.limits_from_model(_model(numerics), joint_ids, **kwargs)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0.0, 1.0], [1.0, 0.5], 1.0, 1.0), "q_max must exceed"),
        (([0.0, 1.0], [1.0], 1.0, 1.0), "q_max must have the shape"),
        (([[0.0]], [[1.0]], 1.0, 1.0), "q_min"),
        (([0.0], [1.0], 0.0, 1.0), "qd_max"),
        (([0.0], [1.0], 1.0, np.nan), "qdd_max"),
        (([0.0], [np.inf], 1.0, 1.0), "finite"),
    ],
)
def test_make_joint_limits_rejects_bad_values(args, match):
    with pytest.raises(ValueError, match=match):
        lim.make_joint_limits(*args)
