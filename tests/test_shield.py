"""The safety shield (`td3x.sim.shield`): braking by hand, then no collision on any scene."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import td3x
from td3x.evaluation import policy_file
from td3x.evaluation import scoring as evaluate
from td3x.sim import limits, shield

N_ENVS = 8
STEPS = 60
"""Steps of every rollout (3 s at 20 Hz: enough for full-speed actions to reach an obstacle)."""


@functools.cache
def env_pair(scene: str, fractions: tuple[float, ...] = (1.0,)):
    """The scene's env with the shield on, and without (small pools)."""
    return (
        td3x.make_env(scene, pool_size=64, shield=True, shield_fractions=fractions),
        td3x.make_env(scene, pool_size=64, shield=False),
    )


@functools.cache
def rollout_fn(scene: str, fractions: tuple[float, ...] = (1.0,)):
    """One compiled scan per scene: the shielded rollout, the plain env stepped from each shielded
    state (the same step without the shield) and the plain rollout on its own, same actions."""
    on, off = env_pair(scene, fractions)

    def body(carry, action):
        s_on, s_off = carry
        nxt_on = jax.vmap(on.step)(s_on, action)
        both = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), s_on, s_off)
        nxt_off = jax.vmap(off.step)(both, jnp.concatenate([action, action]))
        cross = jax.tree.map(lambda x: x[:N_ENVS], nxt_off)
        plain = jax.tree.map(lambda x: x[N_ENVS:], nxt_off)
        record = {
            "on": (nxt_on.pipeline_state, nxt_on.metrics, nxt_on.obs, nxt_on.reward),
            "cross": (cross.pipeline_state, cross.obs, cross.reward),
            "prev": s_on.pipeline_state,
            "off_collision": plain.metrics["collision"],
        }
        return (nxt_on, plain), record

    @jax.jit
    def run(state, actions):
        return jax.lax.scan(body, (state, state), actions)[1]

    return run


def fuzz_actions(seed: int = 0) -> jax.Array:
    """(STEPS, N_ENVS, 6): uniform random, constant +-1, +-1 alternating every step and every 8."""
    rng = np.random.default_rng(seed)
    t = np.arange(STEPS)[:, None, None]
    signs = rng.choice([-1.0, 1.0], (1, N_ENVS, 6))
    uniform = rng.uniform(-1, 1, (STEPS, N_ENVS, 6))
    actions = np.concatenate(
        [
            uniform[:, :2],
            np.broadcast_to(signs[:, 2:4], (STEPS, 2, 6)),
            signs[:, 4:6] * (-1.0) ** t,
            signs[:, 6:8] * (-1.0) ** (t // 8),
        ],
        axis=1,
    )
    return jnp.asarray(actions, jnp.float32)


@functools.cache
def fuzz(scene: str):
    """The fuzz rollout of a scene from the pool's problems, as numpy arrays."""
    on, _ = env_pair(scene)
    state = jax.jit(jax.vmap(on.reset))(jax.random.split(jax.random.PRNGKey(1), N_ENVS))
    return jax.tree.map(np.asarray, rollout_fn(scene)(state, fuzz_actions()))


def check_limits(env, q, q_prev, qd, qd_prev):
    """Eq. 3 on a recorded rollout (as `tests/test_env.py` checks it)."""
    lim, dt, tol = env.limits, env.dt, 1e-5
    assert np.all(q >= np.asarray(lim.q_min) - tol) and np.all(q <= np.asarray(lim.q_max) + tol)
    assert np.all(np.abs(qd) <= np.asarray(lim.qd_max) * (1 + tol))
    assert np.all(np.abs((q - q_prev) / dt) <= np.asarray(lim.qd_max) * (1 + 1e-3) + tol)
    assert np.all(np.abs(qd - qd_prev) <= np.asarray(lim.qdd_max) * dt * (1 + 1e-3) + tol)


# -- the pieces by hand ---------------------------------------------------------------------------


def test_braking_steps_motion_and_swept_margin_by_hand():
    lim = limits.make_joint_limits([-10.0, -10.0], [10.0, 10.0], [1.0, 2.0], [4.0, 4.0])
    # ceil(max(1, 2) / (4 * 0.1)) = ceil(5) = 5, plus one against rounding.
    assert shield.braking_steps(lim, 0.1) == 6
    qs, qds, _ = shield.braking_motion(
        lim, jnp.zeros(2), jnp.array([1.0, -2.0]), jnp.zeros(2), 0.1, 6
    )
    np.testing.assert_allclose(qds[:, 0], [0.6, 0.2, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(qds[:, 1], [-1.6, -1.2, -0.8, -0.4, 0, 0], atol=1e-6)
    np.testing.assert_allclose(qs[-1], [0.08, -0.4], atol=1e-6)  # sum of qd dt
    # Two nodes with margins 5 cm and 4 cm: a sub-segment moving a point by < 9 cm cannot reach
    # the obstacle (each point is at most s * 9 cm from one end, (1 - s) * 9 cm from the other).
    margins = jnp.array([[0.05], [0.04]])
    assert shield._swept_safe(margins, jnp.array([[0.0899]]))
    assert not shield._swept_safe(margins, jnp.array([[0.0901]]))
    assert not shield._swept_safe(jnp.array([[0.05], [-0.001]]), jnp.array([[0.0]]))


def test_joint_reach_bounds_every_capsule_point_from_every_joint_axis():
    on, _ = env_pair("shelf")
    scene = on.scene
    reach, moves = shield.joint_reach(scene)
    assert not moves[0].any() and moves[-1].all()  # the base stands; the tool turns with all six
    model, data = scene.model, mujoco.MjData(scene.model)
    rng, worst = np.random.default_rng(3), np.zeros(reach.shape)
    low, high = model.jnt_range[scene.joint_ids].T
    for _ in range(200):
        data.qpos[scene.qpos_adr] = rng.uniform(low, high)
        mujoco.mj_kinematics(model, data)
        for c, geom in enumerate(scene.capsule_geoms):
            half = scene.capsule_half_length[c] * data.geom_xmat[geom].reshape(3, 3)[:, 2]
            for end in (data.geom_xpos[geom] - half, data.geom_xpos[geom] + half):
                for j, joint in enumerate(scene.joint_ids):
                    v, axis = end - data.xanchor[joint], data.xaxis[joint]
                    off_axis = np.linalg.norm(v - (v @ axis) * axis)
                    worst[c, j] = max(worst[c, j], off_axis if moves[c, j] else 0.0)
    assert np.all(worst <= reach + 1e-6)
    # One full-speed sub-segment moves no capsule more than twice the warning band.
    sh = on.shield
    full = np.asarray(on.limits.qd_max) * on.dt / sh.substeps
    band = on.config.reward.r_W - on.config.reward.r_D - shield.SLACK
    assert np.max(np.asarray(sh.obstacle_reach) @ full) <= 2 * band
    assert np.max(np.asarray(sh.pair_reach) @ full) <= 2 * band


def test_shield_refuses_dynamic_mode_and_bad_fractions():
    with pytest.raises(ValueError, match="kinematic"):
        td3x.make_env("open", mode="dynamic", pool_size=16, shield=True)
    for bad in [(), (0.5,), (1.0, 1.0), (1.0, 0.0)]:
        with pytest.raises(ValueError, match="shield_fractions"):
            td3x.make_env("open", pool_size=16, shield=True, shield_fractions=bad)
    for bad in [(), (0.5, 0.5), (1.5,), (0.5, 0.0)]:
        with pytest.raises(ValueError, match="shield_slide_fractions"):
            td3x.make_env("open", pool_size=16, shield=True, shield_slide_fractions=bad)
    with pytest.raises(ValueError, match="shield_slide must be True or False"):
        td3x.make_env("open", pool_size=16, shield=True, shield_slide="yes")


# -- the guarantee ---------------------------------------------------------------------------------


@pytest.mark.parametrize("scene", td3x.list_scenes())
def test_no_step_collides_with_the_shield_and_the_same_actions_do_without(scene):
    on, _ = env_pair(scene)
    out = fuzz(scene)
    arm, metrics, _, _ = out["on"]
    r_D, margin = on.config.reward.r_D, on.config.self_collision_margin
    assert np.all(metrics["d_o"] > r_D), np.min(metrics["d_o"])
    assert np.all(metrics["d_self"] > margin), np.min(metrics["d_self"])
    assert np.all(metrics["collision"] == 0) and np.all(metrics["nan"] == 0)
    check_limits(on, arm.q_cmd, out["prev"].q_cmd, arm.qd_cmd, out["prev"].qd_cmd)
    np.testing.assert_array_equal(arm.q, arm.q_cmd)
    # What the shield recorded: it acted, and its change is zero exactly where it did not.
    intervened = metrics["shield_intervened"] > 0
    assert intervened.any()
    assert np.all((metrics["shield_change"] > 0) <= intervened)
    if scene != "open":
        assert out["off_collision"].any(), "the actions must collide without the shield"


@pytest.mark.parametrize("scene", ["open", "shelf"])
def test_far_from_obstacles_the_shield_leaves_the_step_unchanged_bit_for_bit(scene):
    on, _ = env_pair(scene)
    out = fuzz(scene)
    arm, metrics, obs, rew = out["on"]
    cross_arm, cross_obs, cross_rew = out["cross"]
    prev = out["prev"]
    # The plain env's proposals from the shielded states, through the shield itself.
    rows = np.random.default_rng(0).choice(STEPS * N_ENVS, 64, replace=False)
    pieces = (prev.q_cmd, prev.qd_cmd, prev.qdd_cmd, cross_arm.q_cmd, cross_arm.qd_cmd)
    flat = [x.reshape(-1, 6)[rows] for x in pieces]

    @jax.jit
    def shielded(q0, qd0, qdd0, q1, qd1):
        apply = functools.partial(on.shield.apply, obstacles=on.obstacles)
        braking_qs = jax.vmap(on.shield.braking)(q1, qd1, (qd1 - qd0) / on.dt)[0]
        nodes = jax.vmap(on.shield.nodes)(q0, q1, braking_qs)
        caps = jax.vmap(jax.vmap(on.kinematics.forward))(nodes).capsules
        clear = jax.vmap(jax.vmap(on.arm.capsule_clearances, (0, None)), (0, None))
        return jax.vmap(apply)(q0, qd0, qdd0, q1, qd1), (
            clear(caps, on.obstacles),
            jax.vmap(jax.vmap(on.arm.pair_distances))(caps),
        )

    outcome, (d_obs, d_pair) = jax.tree.map(np.asarray, shielded(*flat))
    # The same with the slide on (its candidates come after the proposal's), where an obstacle
    # is near enough to slide along.
    if scene == "shelf":
        sliding = shield.Shield(
            on.arm, on.dt, on.config.reward.r_W, slide=on.config.shield_slide_fractions
        )
        slid = jax.jit(jax.vmap(functools.partial(sliding.apply, obstacles=on.obstacles)))
        slid = jax.tree.map(np.asarray, slid(*flat))
        assert np.all(np.isfinite(slid.q)) and np.all(np.isfinite(slid.qd))
    else:
        slid = outcome
    # Far from everything: at every checked configuration each capsule (pair) clears r_D (the
    # self-collision margin) by more than half of what one full-speed sub-step can move it.
    sh, slack = on.shield, shield.SLACK
    far = np.all(d_obs - on.config.reward.r_D - slack > sh.obstacle_step_bound / 2, axis=(1, 2))
    far &= np.all(
        d_pair - on.config.self_collision_margin - slack > sh.pair_step_bound / 2, axis=(1, 2)
    )
    assert far.mean() > 0.1, far.mean()
    np.testing.assert_array_equal(outcome.q[far], flat[3][far])
    np.testing.assert_array_equal(outcome.qd[far], flat[4][far])
    assert not outcome.intervened[far].any() and np.all(outcome.change[far] == 0)
    np.testing.assert_array_equal(slid.q[far], flat[3][far])
    np.testing.assert_array_equal(slid.qd[far], flat[4][far])
    assert not slid.intervened[far].any() and np.all(slid.change[far] == 0)
    # In the env: where the shield accepted, the step is the unshielded one. The two envs' steps
    # are different XLA programs, whose float32 rounding differs by an ulp here and there
    # (2.4e-7 rad under the tests' XLA flags), whatever the shield does.
    accepted = metrics["shield_intervened"] == 0
    for name in ("q_cmd", "qd_cmd", "tool_pos"):
        mine, plain = getattr(arm, name)[accepted], getattr(cross_arm, name)[accepted]
        np.testing.assert_allclose(mine, plain, rtol=0, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(obs[accepted], cross_obs[accepted], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(rew[accepted], cross_rew[accepted], rtol=1e-5, atol=1e-5)


def near_obstacle_starts(env, count: int, seed: int = 0) -> np.ndarray:
    """Collision-free configurations 1-3 cm outside the danger radius."""
    rng = np.random.default_rng(seed)
    low, high = np.asarray(env.limits.q_min), np.asarray(env.limits.q_max)
    found = []
    for _ in range(20):
        qs = rng.uniform(low, high, (4096, 6)).astype(np.float32)
        d_o, d_self = env.arm.configuration_distances(qs)
        r_D = env.config.reward.r_D
        ok = (d_o > r_D + 0.01) & (d_o < r_D + 0.03) & (d_self > 0.02)
        found.extend(qs[ok])
        if len(found) >= count:
            return np.stack(found[:count])
    raise AssertionError(f"only {len(found)} starts near an obstacle in 20 draws")


def test_an_arm_at_rest_next_to_an_obstacle_driven_into_it_stops_short_of_r_D():
    scene = "shelf"
    on, _ = env_pair(scene)
    starts = near_obstacle_starts(on, N_ENVS)
    # The action that drives each arm straight at its obstacle: down the gradient of d_o.
    eps = 1e-3
    probes = starts[:, None] + eps * np.eye(6, dtype=np.float32)[None]
    d0, _ = on.arm.configuration_distances(starts)
    d1, _ = on.arm.configuration_distances(probes.reshape(-1, 6))
    grad = (d1.reshape(N_ENVS, 6) - d0[:, None]) / eps
    action = -grad / np.max(np.abs(grad), axis=1, keepdims=True)
    target = np.asarray(on.pool.target_pos[0])
    states = [on.reset_to(q, target) for q in starts]
    state = jax.tree.map(lambda *x: jnp.stack(x), *states)
    actions = jnp.broadcast_to(jnp.asarray(action, jnp.float32), (STEPS, N_ENVS, 6))
    out = jax.tree.map(np.asarray, rollout_fn(scene)(state, actions))
    _, metrics, _, _ = out["on"]
    assert out["off_collision"].any(axis=0).all(), "each action must hit without the shield"
    assert np.all(metrics["d_o"] > on.config.reward.r_D)
    assert np.all(metrics["collision"] == 0)
    assert (metrics["shield_intervened"] > 0).any(axis=0).all()


def test_scaled_candidates_keep_part_of_the_proposal_and_never_collide():
    scene, fractions = "shelf", (1.0, 0.5, 0.25)
    on, _ = env_pair(scene, fractions)
    state = jax.jit(jax.vmap(on.reset))(jax.random.split(jax.random.PRNGKey(1), N_ENVS))
    out = jax.tree.map(np.asarray, rollout_fn(scene, fractions)(state, fuzz_actions()))
    arm, metrics, _, _ = out["on"]
    prev = out["prev"]
    assert np.all(metrics["d_o"] > on.config.reward.r_D)
    assert np.all(metrics["d_self"] > on.config.self_collision_margin)
    assert np.all(metrics["collision"] == 0)
    check_limits(on, arm.q_cmd, prev.q_cmd, arm.qd_cmd, prev.qd_cmd)
    # Some interventions took a scaled step, not the braking one (step_positions is per element).
    _, brake_qd = limits.step_positions(on.limits, prev.q_cmd, prev.qd_cmd, 0 * prev.qd_cmd, on.dt)
    partial = (metrics["shield_intervened"] > 0) & np.any(arm.qd_cmd != np.asarray(brake_qd), -1)
    assert partial.any()


# -- evaluation with the shield ----------------------------------------------------------------


def test_eval_shield_scores_with_the_shield_an_env_that_trains_without():
    env = td3x.make_env("shelf", pool_size=16, eval_shield=True, start_curriculum=0.5)
    scored = env.evaluation_env
    assert env.shield is None and not env.config.shield
    assert scored.shield is not None and scored.config.shield
    assert scored.config.start_curriculum == 0.0
    assert evaluate.conditions(scored).endswith("shield on")
    assert evaluate.conditions(env).endswith("no shield")
    np.testing.assert_array_equal(scored.pool.target_pos, env.pool.target_pos)
    # Without eval_shield and without a start curriculum it is the env itself.
    plain = td3x.make_env("shelf", pool_size=16)
    assert plain.evaluation_env is plain
    with pytest.raises(ValueError, match="kinematic"):
        td3x.make_env("open", mode="dynamic", pool_size=16, eval_shield=True)


@pytest.mark.parametrize(
    ("run_env", "asked", "expected"),
    [
        ({}, None, False),
        ({"eval_shield": True}, None, True),
        ({"eval_shield": True}, False, False),
        ({}, True, True),
        ({"shield": True}, None, True),
    ],
)
def test_policy_scoring_shields_as_the_run_evaluated_unless_told(run_env, asked, expected):
    meta = {"scene": "open", "mode": "kinematic", "reward": {}, "env": {"pool_size": 16, **run_env}}
    for servo in policy_file.PHASES.values():
        env = policy_file.phase_env(meta, servo, asked)
        assert env.config.shield is expected and (env.shield is not None) is expected


def test_policy_scoring_slides_as_the_run_evaluated_unless_told():
    meta = {"scene": "open", "mode": "kinematic", "reward": {}, "env": {"pool_size": 16}}
    for servo in policy_file.PHASES.values():
        plain = policy_file.phase_env(meta, servo, True)
        sliding = policy_file.phase_env(meta, servo, True, shield_slide=True)
        assert plain.shield.slide == () and not plain.config.shield_slide
        assert sliding.shield.slide == sliding.config.shield_slide_fractions == (1.0, 0.5, 0.25)
        assert evaluate.conditions(plain).endswith(", shield on")
        assert evaluate.conditions(sliding).endswith(", shield on (slide)")
    run = {**meta, "env": {**meta["env"], "shield": True, "shield_slide": True}}
    assert policy_file.phase_env(run, False).shield.slide != ()
    assert policy_file.phase_env(run, False, shield_slide=False).shield.slide == ()


def test_the_servo_under_the_shield_never_collides():
    """With the shield on the servo's own collision guard is skipped: the shield checks its steps."""
    on = td3x.make_env("shelf", pool_size=64, shield=True, servo={"capture_radius": 10.0})
    state = jax.jit(jax.vmap(on.reset))(jax.random.split(jax.random.PRNGKey(2), N_ENVS))
    step = jax.jit(jax.vmap(on.step))
    zero = jnp.zeros((N_ENVS, 6))
    intervened = 0.0
    for _ in range(STEPS):
        state = step(state, zero)
        assert np.all(np.asarray(state.pipeline_state.servo_active))
        assert np.all(np.asarray(state.metrics["d_o"]) > on.config.reward.r_D)
        assert np.all(np.asarray(state.metrics["collision"]) == 0)
        intervened += float(np.sum(state.metrics["shield_intervened"]))
    assert intervened > 0, "the servo's straight-line approaches must need the shield somewhere"


JERK = 100.0
"""The jerk limit of the jerk-limited rollouts (rad/s^3), the `executable` preset's."""


@functools.cache
def jerk_rollout(scene: str, slide: bool = False):
    """The scene's shielded env with `JERK` (and the slide or not), and one compiled scan of it
    recording each step's previous state, next state and metrics."""
    on = td3x.make_env(scene, pool_size=64, shield=True, max_joint_jerk=JERK, shield_slide=slide)

    def body(state, action):
        nxt = jax.vmap(on.step)(state, action)
        return nxt, (state.pipeline_state, nxt.pipeline_state, nxt.metrics)

    run = jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])
    return on, lambda state, actions: jax.tree.map(np.asarray, run(state, actions))


@pytest.mark.parametrize("slide", [False, True], ids=["brake", "slide"])
@pytest.mark.parametrize("scene", ["shelf", "pillars", "overhead"])
def test_with_a_jerk_limit_the_shield_brakes_within_it_and_never_collides(scene, slide):
    """With `max_joint_jerk` the failsafe brake ramps its acceleration (`limits.brake_step`): the
    fuzz's actions never collide, and every step, the shield's interventions among them, keeps the
    jerk limit, where eq. 3's brake at qdd_max from the same states would not. With the slide
    (`EnvConfig.shield_slide`) too: its steps are projected onto the same windows and verified as
    every candidate is."""
    jerk = JERK
    on, run = jerk_rollout(scene, slide)
    assert on.shield.steps == limits.brake_horizon(on.limits, jerk, on.dt)
    assert on.shield.slide == (on.config.shield_slide_fractions if slide else ())
    state = jax.jit(jax.vmap(on.reset))(jax.random.split(jax.random.PRNGKey(1), N_ENVS))
    prev, arm, metrics = run(state, fuzz_actions())
    assert np.all(metrics["d_o"] > on.config.reward.r_D)
    assert np.all(metrics["d_self"] > on.config.self_collision_margin)
    assert np.all(metrics["collision"] == 0)
    check_limits(on, arm.q_cmd, prev.q_cmd, arm.qd_cmd, prev.qd_cmd)
    jumps = np.abs(arm.qdd_cmd - prev.qdd_cmd)  # from rest at qdd = 0 after the reset
    assert jumps.max() <= jerk * on.dt * (1 + 1e-4) + 2e-3, jumps.max()
    intervened = metrics["shield_intervened"] > 0
    assert intervened.sum() > 10
    brake = jax.jit(jax.vmap(lambda q, qd: limits.brake_step(on.limits, q, qd, 0 * qd, on.dt)))
    _, hard = brake(prev.q_cmd[intervened], prev.qd_cmd[intervened])
    hard_qdd = (np.asarray(hard) - prev.qd_cmd[intervened]) / on.dt
    assert np.abs(hard_qdd - prev.qdd_cmd[intervened]).max() > 2 * jerk * on.dt


def test_an_arm_pressed_against_an_obstacle_stays_braked_and_slides_along_it_with_the_slide():
    """The deadlock the slide is for: arms at rest 1-3 cm outside r_D pushed at the nearest
    margin (with a smaller sideways part), under the jerk limit. Braked, they stop against it and
    stand for the rest of the rollout; with the slide they move along it, never nearer than
    r_D + SLACK."""
    brake_env, brake_run = jerk_rollout("shelf", False)
    slide_env, slide_run = jerk_rollout("shelf", True)
    starts = near_obstacle_starts(brake_env, N_ENVS, seed=1)
    eps = 1e-3  # the gradient of d_o, as the test above takes it
    probes = starts[:, None] + eps * np.eye(6, dtype=np.float32)[None]
    d0, _ = brake_env.arm.configuration_distances(starts)
    d1, _ = brake_env.arm.configuration_distances(probes.reshape(-1, 6))
    g = (d1.reshape(N_ENVS, 6) - d0[:, None]) / eps
    side = np.random.default_rng(0).normal(size=g.shape)
    side -= np.sum(side * g, 1, keepdims=True) / np.sum(g * g, 1, keepdims=True) * g
    push = -g / np.linalg.norm(g, axis=1, keepdims=True)
    push += 0.5 * side / np.linalg.norm(side, axis=1, keepdims=True)
    push /= np.max(np.abs(push), axis=1, keepdims=True)
    actions = jnp.broadcast_to(jnp.asarray(push, jnp.float32), (STEPS, N_ENVS, 6))
    kin = brake_env.kinematics.native(starts)
    problem = jax.tree.map(lambda x: x[:N_ENVS], brake_env.pool).replace(
        start_q=jnp.asarray(starts), start_pos=kin.tool_pos, start_quat=kin.tool_quat
    )
    state = jax.jit(jax.vmap(brake_env.reset_to_problem))(problem)  # the shield plays no part
    late = slice(STEPS // 2, None)
    moved = {}
    for env, run in ((brake_env, brake_run), (slide_env, slide_run)):
        _, arm, metrics = run(state, actions)
        assert np.all(metrics["collision"] == 0)
        assert np.all(metrics["d_o"] > env.config.reward.r_D + shield.SLACK)
        assert np.all(metrics["d_self"] > env.config.self_collision_margin + shield.SLACK)
        moved[env.shield.slide != ()] = np.any(np.abs(arm.qd_cmd[late]) > 0, axis=(0, 2))
    assert not moved[False].any(), "braked, every arm stands in the rollout's second half"
    assert moved[True].mean() >= 0.5, moved[True]
