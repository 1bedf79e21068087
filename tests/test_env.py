"""Env contract tests: every scene, both modes, limits, termination, NaN containment, bad input."""

import functools
import importlib.util
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training
from mujoco import mjx
from scipy.spatial.transform import Rotation

import td3x
from td3x.evaluation import rollout as rollouts
from td3x.sim import env as env_lib
from td3x.sim import env_config, kinematics, reward, wrappers
from td3x.sim.servo import ServoConfig

N_ENVS = 8
SMALL_POOL = 64
EQ1_SIZE = 6 + 7 + 4 + 3
"""Eq. 1 for the FR5: six joint angles, the tool pose, the pose error and three flags."""


@functools.cache
def small_env(scene: str, mode: str = "kinematic", **overrides) -> env_lib.ArmReachEnv:
    return td3x.make_env(scene, mode=mode, pool_size=SMALL_POOL, **overrides)


@functools.cache
def step_traces(env) -> list:
    """One entry per trace of `batched(env)`'s step: a trace is a compile."""
    return []


@functools.cache
def batched(env):
    """Jitted, vmapped reset and step, compiled once per env and shared by the tests.

    Each compile of the arm's step costs ~10 s on CPU, so the tests call these with one batch
    shape (N_ENVS) wherever they can. The step records its traces in `step_traces(env)`.
    """
    traces = step_traces(env)

    def step(state, action):
        traces.append(action.shape)
        return jax.vmap(env.step)(state, action)

    return jax.jit(jax.vmap(env.reset)), jax.jit(step)


def tile(state, n: int = N_ENVS):
    """A batch of n copies of one unbatched state."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), state)


@functools.cache
def autoreset(env):
    return wrappers.AutoResetWrapper(brax_training.VmapWrapper(env))


@functools.cache
def autoreset_fns(env):
    """Jitted reset and step of `autoreset(env)`, shared by the tests."""
    venv = autoreset(env)
    return jax.jit(venv.reset), jax.jit(venv.step)


@functools.cache
def _scan(venv):
    def body(s, a):
        s = venv.step(s, a)
        return s, s

    return jax.jit(lambda s, a: jax.lax.scan(body, s, a))


def rollout(venv, state, actions):
    """Steps through `actions` (T, N, 6); returns the stacked per-step states.

    The jitted scan is cached per venv, so rollouts of one shape share a compile.
    """
    return _scan(venv)(state, actions)


def check_limits(env, q, q_prev, qd, qd_prev):
    lim = env.limits
    dt = env.dt
    tol = 1e-5
    assert np.all(q >= np.asarray(lim.q_min) - tol) and np.all(q <= np.asarray(lim.q_max) + tol)
    assert np.all(np.abs(qd) <= np.asarray(lim.qd_max) * (1 + tol))
    assert np.all(np.abs((q - q_prev) / dt) <= np.asarray(lim.qd_max) * (1 + 1e-3) + tol)
    assert np.all(np.abs(qd - qd_prev) <= np.asarray(lim.qdd_max) * dt * (1 + 1e-3) + tol)


def test_list_scenes_has_open_and_three_confined():
    names = td3x.list_scenes()
    assert "open" in names
    assert len([n for n in names if n != "open"]) >= 3


CONTRACT_STEPS = 200
"""Steps of the contract rollouts (the collision test reuses the pillars rollout's compile)."""


@pytest.mark.parametrize("scene", td3x.list_scenes())
def test_scene_contract_and_limits(scene):
    env = small_env(scene)
    venv = autoreset(env)
    state = autoreset_fns(env)[0](jax.random.split(jax.random.PRNGKey(0), N_ENVS))
    assert state.obs.shape == (N_ENVS, EQ1_SIZE) and state.obs.dtype == jnp.float32
    assert env.action_size == 6
    steps = CONTRACT_STEPS
    random_actions = jax.random.uniform(
        jax.random.PRNGKey(1), (steps, N_ENVS, 6), minval=-1, maxval=1
    )
    sign = jnp.where(jnp.arange(steps) % 2 == 0, 1.0, -1.0).astype(jnp.float32)  # not weak:
    extreme_actions = jnp.broadcast_to(sign[:, None, None], (steps, N_ENVS, 6))  # one compile
    for actions in (random_actions, extreme_actions):
        assert actions.shape[1:] == (N_ENVS, env.action_size)
        _, states = rollout(venv, state, actions)
        obs, done = np.asarray(states.obs), np.asarray(states.done)
        assert obs.shape == (steps, N_ENVS, EQ1_SIZE)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(np.asarray(states.reward)))
        assert set(np.unique(obs[..., -3:])) <= {0.0, 1.0}
        assert set(np.unique(done)) <= {0.0, 1.0}
        arm = states.pipeline_state
        q = np.concatenate([np.asarray(state.pipeline_state.q_cmd)[None], np.asarray(arm.q_cmd)])
        qd = np.concatenate([np.asarray(state.pipeline_state.qd_cmd)[None], np.asarray(arm.qd_cmd)])
        # An env that finished at step t shows its fresh start there; the others continue.
        live = done == 0
        check_limits(env, q[1:][live], q[:-1][live], qd[1:][live], qd[:-1][live])


def test_observation_layout_matches_eq1():
    env = small_env("open")
    reset, _ = batched(env)
    state = jax.tree.map(lambda x: x[0], reset(jax.random.split(jax.random.PRNGKey(3), N_ENVS)))
    arm = state.pipeline_state
    obs = np.asarray(state.obs)
    np.testing.assert_allclose(obs[:6], arm.q)
    np.testing.assert_allclose(obs[6:9], arm.tool_pos)
    np.testing.assert_allclose(obs[9:13], arm.tool_quat)
    np.testing.assert_allclose(np.linalg.norm(obs[9:13]), 1.0, atol=1e-5)
    np.testing.assert_allclose(obs[13:16], arm.problem.target_pos - arm.tool_pos, atol=1e-6)
    np.testing.assert_allclose(obs[16], arm.angle)
    np.testing.assert_array_equal(obs[17:], [0, 0, 0])


def test_reset_draws_valid_distinct_problems():
    env = small_env("shelf")
    reset, _ = batched(env)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 16))
    arm = state.pipeline_state
    assert len({tuple(np.round(np.asarray(q), 5)) for q in arm.q}) > 1
    gap = np.linalg.norm(np.asarray(arm.tool_pos - arm.problem.target_pos), axis=1)
    assert np.all(gap >= env.config.min_target_distance - 1e-6)
    # Targets are reachable: the tool pose at target_q is the target pose.
    kin = env.kinematics.native(np.asarray(arm.problem.target_q))
    np.testing.assert_allclose(kin.tool_pos, arm.problem.target_pos, atol=1e-5)


def test_success_terminates_with_success_reward():
    env = small_env("open")
    start = np.asarray(env.scene.home, np.float32)
    kin = jax.tree.map(lambda x: x[0], env.kinematics.native(start[None]))
    state = tile(env.reset_to(start, kin.tool_pos, kin.tool_quat))
    _, step = batched(env)
    new = jax.tree.map(lambda x: x[0], step(state, jnp.zeros((N_ENVS, 6))))
    assert float(new.metrics["success"]) == 1.0
    assert float(new.info["termination"]) == 1.0 and float(new.info["truncation"]) == 0.0
    assert float(new.done) == 1.0
    assert float(new.metrics["R_suc"]) == 2000.0
    np.testing.assert_array_equal(np.asarray(new.obs[-3:]), [0, 1, 1])


def test_arrival_speed_term_charges_the_step_speed_near_the_target():
    # td3x's R_v (w_v > 0): a step that moves joint 1 away from a target at the home pose is
    # charged -w_v * (1 - d_t / d_v) * sum(qd^2) with the step's own speed and distance.
    env = small_env("open", filter_order=0, reward=reward.RewardConfig(w_v=1.0, v_T=0.3))
    start = np.asarray(env.scene.home, np.float32)
    kin = jax.tree.map(lambda x: x[0], env.kinematics.native(start[None]))
    state = tile(env.reset_to(start, kin.tool_pos, kin.tool_quat))
    _, step = batched(env)
    action = jnp.zeros((N_ENVS, 6)).at[:, 0].set(0.4)
    new = jax.tree.map(lambda x: x[0], step(state, action))
    qd = np.asarray(new.pipeline_state.qd)
    # From rest the acceleration limit allows 10 rad/s^2 * 0.05 s = 0.5 rad/s: above v_T.
    assert qd[0] > 0.3 and np.allclose(qd[1:], 0.0)
    d_t = float(new.metrics["d_t"])
    assert 0.0 < d_t < 0.2
    np.testing.assert_allclose(
        float(new.metrics["R_v"]), -(1.0 - d_t / 0.2) * float(qd @ qd), rtol=1e-5
    )
    assert float(new.metrics["success"]) == 0.0 and float(new.metrics["R_suc"]) == 0.0


SHORT = reward.RewardConfig(max_steps_one_episode=3)


def test_step_limit_truncates_not_terminates():
    # Through the auto-reset wrapper (its compile is shared with the auto-reset test below): the
    # wrapper passes the env's done, termination and truncation through unchanged.
    reset, step = autoreset_fns(small_env("open", reward=SHORT))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    for t in range(3):
        state = step(state, jnp.zeros((4, 6)))
        expected = 1.0 if t == 2 else 0.0
        np.testing.assert_array_equal(state.info["truncation"], expected)
        np.testing.assert_array_equal(state.info["termination"], 0.0)
        np.testing.assert_array_equal(state.metrics["success"], 0.0)
        np.testing.assert_array_equal(state.metrics["collision"], 0.0)
    np.testing.assert_array_equal(state.done, 1.0)


def test_collision_with_obstacle_terminates():
    env = small_env("pillars")
    state = autoreset_fns(env)[0](jax.random.split(jax.random.PRNGKey(0), N_ENVS))
    # Sweep joint 1 (and lift the arm) until the first env hits a pillar or itself. (The contract
    # test's rollout, compiled once; done, metrics and info at a done step are the env's own.)
    sweep = jnp.array([1.0, 0.3, 0.3, 0.0, 0.0, 0.0])
    _, states = rollout(autoreset(env), state, jnp.tile(sweep, (CONTRACT_STEPS, N_ENVS, 1)))
    ended = np.flatnonzero(np.asarray(states.done[:, 0]))
    assert ended.size, "the first env's episode never ended"
    first = int(ended[0])
    hit = float(states.metrics["collision"][first, 0]) == 1.0
    assert hit, "sweeping the arm around the pillars cell never collided"
    state = jax.tree.map(lambda x: x[first, 0], states)
    assert float(state.info["termination"]) == 1.0
    assert float(state.metrics["R_o"]) == -100.0
    assert (
        float(state.metrics["d_o"]) <= env.config.reward.r_D or float(state.metrics["d_self"]) <= 0
    )


def test_step_compiles_once():
    # The shared step: its first call with this shape may have been made by an earlier test.
    env = small_env("open")
    reset, step = batched(env)
    state = step(reset(jax.random.split(jax.random.PRNGKey(0), N_ENVS)), jnp.zeros((N_ENVS, 6)))
    traces = len(step_traces(env))
    assert traces >= 1
    for i in range(1, 5):  # new action values, and the stepped state fed back in
        state = step(state, jnp.full((N_ENVS, 6), 0.1 * i, jnp.float32))
    assert len(step_traces(env)) == traces
    # Whatever earlier tests compiled: a stepped state has the reset state's types (shapes, dtypes,
    # weak types, static fields), so feeding it back can never compile again.
    fresh = reset(jax.random.split(jax.random.PRNGKey(1), N_ENVS))
    assert jax.tree.structure(state) == jax.tree.structure(fresh)
    assert jax.tree.leaves(jax.tree.map(jax.typeof, state)) == jax.tree.leaves(
        jax.tree.map(jax.typeof, fresh)
    )


def test_nan_in_one_env_is_contained():
    env = small_env("open")
    reset, step = batched(env)
    state = reset(jax.random.split(jax.random.PRNGKey(0), N_ENVS))
    arm = state.pipeline_state
    poisoned = state.replace(pipeline_state=arm.replace(q_cmd=arm.q_cmd.at[2, 0].set(jnp.nan)))
    action = jnp.full((N_ENVS, 6), 0.5, jnp.float32)  # float32 as elsewhere: no second compile
    clean = step(state, action)
    out = step(poisoned, action)
    assert np.all(np.isfinite(np.asarray(out.obs)))
    assert float(out.reward[2]) == 0.0 and float(out.done[2]) == 1.0
    assert float(out.metrics["nan"][2]) == 1.0
    np.testing.assert_array_equal(np.asarray(out.obs[2]), np.asarray(state.obs[2]))
    others = np.delete(np.arange(N_ENVS), 2)
    np.testing.assert_array_equal(np.asarray(out.obs)[others], np.asarray(clean.obs)[others])
    np.testing.assert_array_equal(np.asarray(out.metrics["nan"])[others], 0.0)


def test_autoreset_restarts_on_a_fresh_problem_with_fresh_keys():
    reset, step = autoreset_fns(small_env("open", reward=SHORT))
    state = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    first_problem = np.asarray(state.pipeline_state.problem.start_q)
    keys = [np.asarray(state.info["reset_rng"])]
    for _ in range(3):
        state = step(state, jnp.zeros((4, 6)))
        keys.append(np.asarray(state.info["reset_rng"]))
    assert np.all(np.asarray(state.done) == 1.0)
    assert np.all(np.asarray(state.pipeline_state.step) == 0)
    assert not np.array_equal(np.asarray(state.pipeline_state.problem.start_q), first_problem)
    assert not np.array_equal(np.asarray(state.info["final_obs"]), np.asarray(state.obs))
    flat = [tuple(k.reshape(-1)) for k in keys]
    assert len(set(flat)) == len(flat)


def test_brax_training_wrap_runs():
    env = brax_training.wrap(small_env("open"), episode_length=10)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    state = jax.jit(env.step)(state, jnp.zeros((2, 6)))
    assert state.obs.shape == (2, EQ1_SIZE)


def test_obstacle_jitter_changes_obstacles_per_episode():
    env = small_env("shelf", obstacle_jitter=0.02)
    reset, _ = batched(env)
    boxes = np.asarray(
        reset(jax.random.split(jax.random.PRNGKey(0), 2)).pipeline_state.obstacles.box_pos
    )
    nominal = np.asarray(env.scene.obstacles.box_pos)
    assert not np.allclose(boxes[0], boxes[1])
    assert np.all(np.abs(boxes - nominal) <= 0.02 + 1e-6)


def test_dynamic_mode_shapes_and_tracking():
    env = small_env("open", mode="dynamic")
    reset, step = batched(env)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    for _ in range(3):
        state = step(state, jnp.full((2, 6), 0.5))
    assert state.obs.shape == (2, EQ1_SIZE)
    assert np.all(np.isfinite(np.asarray(state.obs)))
    arm = state.pipeline_state
    # Position actuators follow the commanded angles closely.
    assert np.max(np.abs(np.asarray(arm.q - arm.q_cmd))) < 0.1


def test_warp_and_jax_physics_agree_through_auto_resets():
    # MJX-Warp and MJX-JAX step the same model with different solvers. Measured here (open scene,
    # 3 envs x 10 random steps, an auto-reset after every 4): final joint angles within 2.4e-3 rad
    # and tool distances within 1.5e-3 m of each other.
    runs = {}
    for physics in ("jax", "warp"):
        env = td3x.make_env(
            "open",
            mode="dynamic",
            pool_size=16,
            physics=physics,
            reward=reward.RewardConfig(max_steps_one_episode=4),
        )
        assert env.physics == physics
        run = rollouts.make_rollout(env, rollouts.random_policy(env.action_size), 3, 10)
        final, metrics = run(jax.random.PRNGKey(0))
        runs[physics] = [
            np.asarray(x) for x in (final.pipeline_state.q, metrics["d_t"], metrics["done"])
        ]
    (q_jax, d_jax, done_jax), (q_warp, d_warp, done_warp) = runs["jax"], runs["warp"]
    assert done_warp.sum(axis=0).tolist() == [2, 2, 2]  # both resets passed through the wrapper
    np.testing.assert_array_equal(done_jax, done_warp)
    assert np.all(np.isfinite(q_warp))
    assert np.abs(q_jax - q_warp).max() < 1e-2
    assert np.abs(d_jax - d_warp).max() < 5e-3


def test_a_rollout_without_auto_reset_steps_every_env_past_its_end():
    # What benchmarks/env_throughput.py --auto-reset off times: the same steps, no restarts.
    env = small_env("open", reward=reward.RewardConfig(max_steps_one_episode=4))
    policy = rollouts.random_policy(env.action_size)
    steps = {}
    for auto_reset in (True, False):
        final, metrics = rollouts.make_rollout(env, policy, 3, 10, auto_reset)(
            jax.random.PRNGKey(0)
        )
        steps[auto_reset] = np.asarray(final.pipeline_state.step).tolist()
        assert np.asarray(metrics["done"])[3].all()  # every episode ends at step 4
    assert steps == {True: [2, 2, 2], False: [10, 10, 10]}


def test_physics_auto_picks_warp_where_it_imports(monkeypatch):
    assert env_config.resolve_physics("jax") == "jax"
    assert env_config.resolve_physics("auto") == "warp", "warp-lang comes with td3x[dev]"
    assert small_env("open").physics is None  # kinematic mode runs no physics step
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "warp" else find_spec(name, *a),
    )
    assert env_config.resolve_physics("auto") == "jax"
    with pytest.raises(ValueError, match=r'pip install "td3x\[warp\]"'):
        td3x.make_env("open", mode="dynamic", physics="warp")
    with pytest.raises(ValueError, match="physics must be one of"):
        td3x.make_env("open", physics="bullet")


def test_unknown_scene_lists_known_ones():
    with pytest.raises(ValueError, match="known scenes: .*open"):
        td3x.make_env("no_such_scene")


def open_scene_variant(path, old: str, new: str):
    """Writes the bundled open scene to ``path`` with ``old`` replaced by ``new``; returns path."""
    from td3x.sim import scenes

    text = (scenes.MJCF_DIR / "scenes" / "open.xml").read_text()
    fr5 = (scenes.MJCF_DIR / "fr5.xml").resolve()
    path.write_text(text.replace('file="../fr5.xml"', f'file="{fr5}"').replace(old, new))
    return path


def test_user_scene_file_by_path(tmp_path):
    user = open_scene_variant(
        tmp_path / "my_cell.xml",
        "<worldbody>",
        '<worldbody><geom name="obstacle_ball" type="sphere" pos="-0.5 0.5 0.3" size="0.05"/>',
    )
    env = td3x.make_env(user, pool_size=16)
    assert env.scene.name == "my_cell"
    assert env.scene.obstacles.sphere_pos.shape == (1, 3)


def test_malformed_mjcf_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom type='capsule'</worldbody></mujoco>")
    with pytest.raises(ValueError, match="malformed MJCF"):
        td3x.make_env(bad)


def test_unknown_option_and_bad_mode():
    with pytest.raises(ValueError, match="unknown env option"):
        td3x.make_env("open", num_legs=4)
    with pytest.raises(ValueError, match="mode must be one of"):
        td3x.make_env("open", mode="teleport", pool_size=SMALL_POOL)


def test_reward_takes_a_config_or_a_mapping_of_its_fields():
    as_mapping = td3x.make_env("open", pool_size=SMALL_POOL, reward={"r_T": 0.02, "w_v": 1.0})
    assert as_mapping.config.reward == reward.RewardConfig(r_T=0.02, w_v=1.0)
    with pytest.raises(ValueError, match="reward must be a RewardConfig"):
        td3x.make_env("open", pool_size=SMALL_POOL, reward=0.02)
    with pytest.raises(TypeError, match="r_t"):
        td3x.make_env("open", pool_size=SMALL_POOL, reward={"r_t": 0.02})


def test_wrong_action_shape_is_a_clear_error():
    env = small_env("open")
    reset, step = batched(env)
    state = reset(jax.random.split(jax.random.PRNGKey(0), N_ENVS))
    with pytest.raises(ValueError, match="trailing dimension of 6"):
        step(state, jnp.zeros((N_ENVS, 5)))


def test_target_outside_workspace_is_a_clear_error():
    env = small_env("open")
    with pytest.raises(ValueError, match="outside the workspace"):
        env.reset_to(env.scene.home, [3.0, 0.0, 0.5])
    with pytest.raises(ValueError, match="outside their limits"):
        env.reset_to(np.full(6, 10.0), [0.4, 0.0, 0.4])


def test_reset_to_problem_starts_exactly_that_problem():
    env = small_env("shelf")
    problem = jax.tree.map(lambda x: x[3], env.pool)
    state = jax.jit(env.reset_to_problem)(problem)
    arm = state.pipeline_state
    np.testing.assert_array_equal(arm.q, problem.start_q)
    np.testing.assert_array_equal(arm.problem.target_pos, problem.target_pos)
    np.testing.assert_allclose(arm.d_t, np.linalg.norm(problem.start_pos - problem.target_pos))


def test_configuration_checks_agree_with_the_step():
    env = small_env("shelf")
    pool_starts = np.asarray(env.pool.start_q[:5])
    assert env.arm.configurations_free(pool_starts).all()
    # Outside the joint limits is never free, even when collision-free.
    outside = pool_starts[:1].copy()
    outside[0, 0] = float(env.limits.q_max[0]) + 0.1
    assert not env.arm.configurations_free(outside)[0]
    # A collision found by stepping the env is a collision for the planner check too.
    venv = brax_training.VmapWrapper(env)
    state = jax.jit(venv.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    toward = jnp.broadcast_to(jnp.asarray([0.0, 1.0, 1.0, 0.0, 0.0, 0.0]), (40, 4, 6))
    _, states = rollout(venv, state, toward)
    q = np.asarray(states.pipeline_state.q).reshape(-1, 6)
    collided = np.asarray(states.metrics["collision"]).reshape(-1) > 0
    free = env.arm.configurations_free(q)
    np.testing.assert_array_equal(free[collided], False)
    d_o, _ = env.arm.configuration_distances(q)
    np.testing.assert_allclose(d_o, np.asarray(states.metrics["d_o"]).reshape(-1), atol=1e-4)
    pos, quat = env.arm.tool_poses(q[:3])
    np.testing.assert_allclose(
        pos, np.asarray(states.pipeline_state.tool_pos).reshape(-1, 3)[:3], atol=1e-5
    )
    assert quat.shape == (3, 4)
    # The scorer's one-pass form returns exactly what the two separate calls do.
    one_pass = env.arm.poses_and_distances(q)
    separate = (*env.arm.tool_poses(q), *env.arm.configuration_distances(q))
    for got, want in zip(one_pass, separate, strict=True):
        np.testing.assert_array_equal(got, want)


def test_jittered_pool_stays_valid_and_floor_is_not_inflated():
    # 0.03 m of jitter grows the pillars by 5.2 cm but not the floor plane (which never moves):
    # growing the floor too left no valid start in this scene.
    env = small_env("pillars", obstacle_jitter=0.03)
    reset = jax.jit(jax.vmap(env.reset))
    states = reset(jax.random.split(jax.random.PRNGKey(1), 16))
    for i in range(16):
        layout = jax.tree.map(lambda x, i=i: x[i], states.pipeline_state.obstacles)
        q = np.asarray(states.pipeline_state.q[i])[None]
        assert env.arm.configurations_free(q, layout)[0]


def test_markov_observation_appends_velocities_filter_lines_and_the_previous_action():
    plain, env = small_env("open"), small_env("open", observation=("markov",))
    lines = 2 * env.filter.sos.shape[0] * env.action_size
    assert lines > 0 and env.observation_size == EQ1_SIZE + 6 + lines + 6
    unfiltered = small_env("open", filter_order=0, observation=("markov",))
    assert unfiltered.observation_size == EQ1_SIZE + 12  # no filter: no delay lines
    with pytest.raises(ValueError, match="observation must name distinct fields"):
        small_env("open", observation=("eq1", "joint_angles"))
    keys = jax.random.split(jax.random.PRNGKey(3), N_ENVS)
    (reset, step), (plain_reset, _) = batched(env), batched(plain)
    state, reference = reset(keys), plain_reset(keys)
    np.testing.assert_array_equal(state.obs[:, :EQ1_SIZE], reference.obs)
    np.testing.assert_array_equal(state.obs[:, EQ1_SIZE:], 0.0)
    state = step(state, jnp.full((N_ENVS, env.action_size), 0.5))
    velocities, rest = state.obs[:, EQ1_SIZE : EQ1_SIZE + 6], state.obs[:, EQ1_SIZE + 6 :]
    np.testing.assert_array_equal(velocities, state.pipeline_state.qd)
    z = np.asarray(state.pipeline_state.filter_state.z)
    expected = (z / np.asarray(env._max_increment)).reshape(N_ENVS, -1)
    np.testing.assert_allclose(rest[:, :lines], expected, rtol=1e-6)
    assert np.abs(expected).max() > 0.1
    np.testing.assert_array_equal(rest[:, lines:], 0.5)


def test_the_rotation_and_goal_errors_are_observable_and_reset_to_checks_the_goal():
    fields = ("eq1", "rotation_error", "goal_joint_error")
    env = small_env("open", observation=fields)
    assert env.observation_size == EQ1_SIZE + 3 + 6
    problem = jax.tree.map(lambda x: np.asarray(x[0]), env.pool)
    with pytest.raises(ValueError, match="observes goal_joint_error: reset_to needs target_q"):
        env.reset_to(problem.start_q, problem.target_pos, problem.target_quat)
    with pytest.raises(ValueError, match="target_q reaches .* from the target pose"):
        env.reset_to(problem.start_q, problem.target_pos, problem.target_quat, problem.start_q)
    with pytest.raises(ValueError, match="target_q must be 6 finite joint angles"):
        env.reset_to(problem.start_q, problem.target_pos, problem.target_quat, [0.0] * 5)
    state = env.reset_to(problem.start_q, problem.target_pos, problem.target_quat, problem.target_q)
    start = env.reset_to_problem(jax.tree.map(jnp.asarray, problem), env.obstacles)
    np.testing.assert_allclose(state.obs, start.obs, atol=1e-6)
    state = jax.jit(env.step)(state, jnp.full(env.action_size, 0.5))
    arm = state.pipeline_state
    rotation, goal = state.obs[EQ1_SIZE : EQ1_SIZE + 3], state.obs[EQ1_SIZE + 3 :]
    expected = Rotation.from_quat(problem.target_quat) * Rotation.from_quat(arm.tool_quat).inv()
    np.testing.assert_allclose(rotation, expected.as_rotvec(), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(rotation), state.obs[EQ1_SIZE - 4], atol=1e-5)
    np.testing.assert_allclose(goal, problem.target_q - np.asarray(arm.q), atol=1e-6)
    assert np.abs(goal).max() > 0.1  # not vacuous
    plain = small_env("open")  # no goal observed: reset_to goes on without target_q
    assert plain.reset_to(problem.start_q, problem.target_pos).obs.shape == (EQ1_SIZE,)


def random_configurations(env, n: int, seed: int = 0) -> np.ndarray:
    """n joint configurations drawn uniformly within the joint limits, float32 (n, 6)."""
    low, high = np.asarray(env.limits.q_min), np.asarray(env.limits.q_max)
    return np.random.default_rng(seed).uniform(low, high, (n, low.size)).astype(np.float32)


def frames_and_distances(env, q):
    """Body frames (xpos, xquat), `env.kinematics.forward` and d_o, d_self at joint angles q.

    The body frames are the tree's (`ArmKinematics.tree_body_frames`) where the env runs the tree, else those
    of `mjx.kinematics` over the whole model (``data.xpos``, ``data.xquat``).
    """
    if env.kinematics.tree is not None:
        pos, quat = env.kinematics.tree_body_frames(q)
    else:
        data = mjx.make_data(env._mjx_model)
        data = data.replace(qpos=data.qpos.at[env.scene.qpos_adr].set(q))
        data = mjx.kinematics(env._mjx_model, data)
        pos, quat = dict(enumerate(data.xpos)), dict(enumerate(data.xquat))
    kin = env.kinematics.forward(q)
    return pos, quat, kin, env.arm.distances(kin.capsules, env.obstacles)


KINEMATICS_TOL = 2e-6
"""float32 rounding (the tree's and MJX's chains round differently): measured at most ~5e-7."""


def test_tree_kinematics_equals_mjx_kinematics_on_random_configurations():
    # One scene: every bundled scene includes the same arm (mjcf/fr5.xml) and adds world geoms only,
    # so the chain is the same; overhead has the most obstacle kinds (boxes, a capsule, the floor).
    # The pillars rollout below compares the step on another scene.
    scene = "overhead"
    assert "overhead" in td3x.list_scenes()
    tree_env, mjx_env = small_env(scene), small_env(scene, kinematics="mjx")
    assert (
        tree_env.config.kinematics == "tree" and tree_env.kinematics.tree is not None
    )  # the default
    assert mjx_env.kinematics.tree is None
    q = random_configurations(tree_env, 64)
    (pos, quat, kin, dist), (ref_pos, ref_quat, ref_kin, ref_dist) = (
        jax.jit(jax.vmap(functools.partial(frames_and_distances, env)))(q)
        for env in (tree_env, mjx_env)
    )
    # Every body frame of the chain; the tool site's pose and the capsules the env reads of them;
    # the distances d_o and d_self over those capsules.
    assert len(pos) > 6  # the world, the base and at least one body per joint
    for body in pos:
        np.testing.assert_allclose(pos[body], ref_pos[body], atol=KINEMATICS_TOL)
        np.testing.assert_allclose(quat[body], ref_quat[body], atol=KINEMATICS_TOL)
    for ours, theirs in zip(
        jax.tree.leaves((kin, dist)), jax.tree.leaves((ref_kin, ref_dist)), strict=True
    ):
        np.testing.assert_allclose(ours, theirs, atol=KINEMATICS_TOL)


def test_the_closed_form_tool_jacobian_equals_autodiff_and_the_base_joints_hand_column():
    tree_env, mjx_env = small_env("overhead"), small_env("overhead", kinematics="mjx")
    q = jnp.asarray(random_configurations(tree_env, 32))

    def pose(x):
        kin = tree_env.kinematics.forward(x)
        return kin.tool_pos, kin.tool_quat

    pos, quat, jac = jax.jit(jax.vmap(tree_env.kinematics.tool_jacobian))(q)
    reference = jax.jit(jax.vmap(lambda x: kinematics.autodiff_jacobian(pose, x)))(q)
    np.testing.assert_allclose(jac, reference, atol=KINEMATICS_TOL)
    ref_pos, ref_quat = jax.vmap(pose)(q)
    np.testing.assert_allclose(pos, ref_pos, atol=KINEMATICS_TOL)
    np.testing.assert_allclose(quat, ref_quat, atol=KINEMATICS_TOL)
    # The mjx path (no tree) differentiates its own forward kinematics: the same Jacobian.
    np.testing.assert_allclose(
        jax.jit(jax.vmap(mjx_env.kinematics.tool_jacobian))(q)[2], jac, atol=KINEMATICS_TOL
    )
    # Joint 1 turns the arm about the world z axis through the origin (mjcf/fr5.xml): the tool
    # moves at z x p = (-y, x, 0) per rad/s and turns at (0, 0, 1).
    x, y = np.asarray(pos[:, 0]), np.asarray(pos[:, 1])
    hand = np.stack([-y, x, 0 * x, 0 * x, 0 * x, 1 + 0 * x], axis=1)
    np.testing.assert_allclose(jac[:, :, 0], hand, atol=KINEMATICS_TOL)


def test_tree_and_mjx_kinematics_give_the_same_rollout():
    # The step's rewards, distances and terminations on both paths, through collisions and resets.
    # (The tree side is the pillars contract rollout's compile.)
    keys = jax.random.split(jax.random.PRNGKey(5), N_ENVS)
    actions = jax.random.uniform(
        jax.random.PRNGKey(6), (CONTRACT_STEPS, N_ENVS, 6), minval=-1, maxval=1
    )
    tree, ref = (
        rollout(autoreset(env), autoreset_fns(env)[0](keys), actions)[1]
        for env in (small_env("pillars"), small_env("pillars", kinematics="mjx"))
    )
    assert np.asarray(ref.metrics["collision"]).sum() > 0  # the comparison passes collisions
    np.testing.assert_array_equal(tree.done, ref.done)
    for key in ("collision", "success", "position_reached"):
        np.testing.assert_array_equal(tree.metrics[key], ref.metrics[key])
    # The same arithmetic in two programs: XLA may fuse its multiply-adds differently.
    np.testing.assert_allclose(tree.pipeline_state.q, ref.pipeline_state.q, atol=KINEMATICS_TOL)
    for key in ("d_t", "angle", "d_o", "d_self", "R_s", "R_t", "R_l", "R_o"):
        np.testing.assert_allclose(tree.metrics[key], ref.metrics[key], atol=KINEMATICS_TOL * 10)
    np.testing.assert_allclose(tree.obs, ref.obs, atol=KINEMATICS_TOL)
    # R_a is w_a (600) times a difference of d_t and of the angle: their rounding, times 600.
    w_a = reward.RewardConfig().w_a
    np.testing.assert_allclose(
        tree.metrics["R_a"], ref.metrics["R_a"], atol=2 * w_a * KINEMATICS_TOL
    )
    np.testing.assert_allclose(tree.reward, ref.reward, atol=2 * w_a * KINEMATICS_TOL)


# --- env parameters a state carries ---

PARAM_STEPS = 6


def test_a_state_carrying_env_params_steps_as_an_env_built_with_them():
    """Reward weights and the filter cutoff as arrays in the state (`params_with`) give the steps
    of an env whose config holds them (to float32 rounding), and other values in the same compiled
    step give other rewards: one program serves a population."""
    weights = {"w_a": 300.0, "mu": 10.0, "w_t": 0.5}
    own = small_env("open")
    built = small_env("open", filter_cutoff_hz=2.0, reward=reward.RewardConfig(**weights))
    params = own.params_with(weights, filter_cutoff_hz=2.0)
    assert isinstance(params.reward.w_a, jax.Array) and float(params.reward.w_a) == 300.0
    traces = []

    def run(env, state, actions):
        def body(s, a):
            traces.append(env is own)
            s = jax.vmap(env.step)(s, a)
            return s, (s.reward, s.obs, s.metrics["R_a"])

        return jax.lax.scan(body, state, actions)[1]

    keys = jax.random.split(jax.random.PRNGKey(3), N_ENVS)
    actions = jax.random.uniform(jax.random.PRNGKey(4), (PARAM_STEPS, N_ENVS, 6), minval=-1.0)
    with_params = wrappers.with_env_params(jax.vmap(own.reset)(keys), params)
    carried = jax.jit(functools.partial(run, own))
    ours = carried(with_params, actions)
    theirs = jax.jit(functools.partial(run, built))(jax.vmap(built.reset)(keys), actions)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4)  # float32 rounding, compounded
    other = wrappers.with_env_params(jax.vmap(own.reset)(keys), own.params_with({"w_a": 1.0}))
    rewards = carried(other, actions)[0]
    assert traces.count(True) == 1  # the second parameter set reused the compiled step
    assert not np.allclose(rewards, ours[0])


def test_params_with_refuses_what_a_population_cannot_vary():
    env = small_env("open")
    with pytest.raises(ValueError, match=r"\['r_T'\] are not shaping constants"):
        env.params_with({"r_T": 0.02})
    with pytest.raises(ValueError, match="max_steps_one_episode"):
        env.params_with({"max_steps_one_episode": 10})
    with pytest.raises(ValueError, match="filter_order is 0"):
        small_env("open", filter_order=0).params_with({}, filter_cutoff_hz=2.0)


def test_a_scene_without_any_obstacle_steps(tmp_path):
    """No obstacle at all (not even a floor): d_o is +inf, which is no NaN, so steps go on."""
    floorless = open_scene_variant(
        tmp_path / "void.xml",
        '<geom name="floor" type="plane" size="3 3 0.05" material="floor"/>',
        "",
    )
    env = td3x.make_env(floorless, pool_size=16)
    assert all(np.size(x) == 0 for x in jax.tree.leaves(env.obstacles))
    reset, step = batched(env)
    state = reset(jax.random.split(jax.random.PRNGKey(0), N_ENVS))
    for k in range(3):
        action = jax.random.uniform(jax.random.PRNGKey(k), (N_ENVS, 6), minval=-1.0)
        state = step(state, action)
        assert np.all(np.asarray(state.metrics["nan"]) == 0)
        assert np.all(np.isinf(state.metrics["d_o"])) and np.all(np.isfinite(state.reward))
        assert np.all(np.asarray(state.done) == 0)


def test_step_flags_an_executable_arrival_and_eq17_apart_from_the_task():
    """At the target and at rest: executable and eq. 17; leaving it at speed: not executable (and
    eq. 17 only while inside 1 cm and 0.01 rad); the env's own loose task succeeds on both."""
    task = reward.RewardConfig(r_T=0.05, theta_T=3.2)
    env = small_env("open", filter_order=0, reward=task)
    problem = jax.tree.map(lambda x: x[0], env.pool)
    at_start = problem.replace(target_pos=problem.start_pos, target_quat=problem.start_quat)
    reset, step = batched(env)
    starts = tile(jax.jit(env.reset_to_problem)(at_start), N_ENVS)
    moving = jnp.zeros((N_ENVS, 6)).at[1].set(0.05)  # env 1: 5 % of full speed, 0.16 rad/s
    state = step(starts, moving)
    m = {k: np.asarray(v)[:2] for k, v in state.metrics.items()}
    np.testing.assert_array_equal(m["success"], [1.0, 1.0])
    np.testing.assert_array_equal(m["executable"], [1.0, 0.0])
    assert float(jnp.max(jnp.abs(state.pipeline_state.qd[1]))) > 0.05
    inside = (m["d_t"][1] <= 0.01) & (m["angle"][1] <= 0.01)
    np.testing.assert_array_equal(m["eq17"], [1.0, float(inside)])


# --- the fine-positioning servo ---

SERVO_STEPS = 40
EXECUTABLE_TASK = reward.RewardConfig(r_T=0.01, theta_T=0.01, v_T=0.05, max_steps_one_episode=60)


def servo_problem(env, delta):
    """Pool problem 0 with its target moved to the tool pose of start_q + delta (a near goal)."""
    problem = jax.tree.map(lambda x: x[0], env.pool)
    goal = np.asarray(problem.start_q) + np.asarray(delta, np.float32)
    pos, quat = env.arm.tool_poses(goal[None])
    return problem.replace(target_q=jnp.asarray(goal), target_pos=pos[0], target_quat=quat[0])


def servo_rollout(env, problem, obstacles=None):
    """Steps of zero actions from the problem's start (the servo takes over): per-step states."""
    state = jax.jit(env.reset_to_problem)(problem, obstacles)

    def body(s, _):
        s = env.step(s, jnp.zeros(6))
        return s, s

    return jax.jit(lambda s: jax.lax.scan(body, s, None, length=SERVO_STEPS)[1])(state)


def test_servo_takes_the_tool_onto_the_exact_pose_and_stops_there_within_the_limits():
    env = small_env("open", filter_order=0, servo=True, reward=EXECUTABLE_TASK)
    assert env.config.servo == ServoConfig()
    problem = servo_problem(env, [0.04, -0.03, 0.03, 0.02, -0.03, 0.05])
    d0 = float(np.linalg.norm(problem.start_pos - problem.target_pos))
    assert 0.01 < d0 < env.config.servo.capture_radius  # starts captured, off the pose
    states = servo_rollout(env, problem)
    done = np.asarray(states.done)
    first = int(np.argmax(done > 0))
    assert done[first] == 1 and states.metrics["success"][first] == 1, states.metrics["d_t"]
    assert states.metrics["executable"][first] == 1 and states.metrics["collision"][first] == 0
    assert np.all(np.asarray(states.metrics["servo"][: first + 1]) == 1)
    assert first < 30  # 0.2 of the error closes per step
    q = np.concatenate([np.asarray(problem.start_q)[None], np.asarray(states.pipeline_state.q)])
    qd = np.concatenate([np.zeros((1, 6)), np.asarray(states.pipeline_state.qd)])
    for k in range(1, first + 2):
        check_limits(env, q[k], q[k - 1], qd[k], qd[k - 1])


def blocking_ball(env, problem):
    """A 1 cm ball half-way along the tool's way from the problem's start to its target."""
    middle = 0.5 * (np.asarray(problem.start_pos) + np.asarray(problem.target_pos))
    return env.obstacles.replace(
        sphere_pos=jnp.asarray(middle[None], jnp.float32),
        sphere_radius=jnp.asarray([0.01], jnp.float32),
    )


def test_time_optimal_servo_arrives_within_the_jerk_limit_sooner_than_the_proportional_one():
    jerk = 100.0
    arrivals = {}
    for law in ("proportional", "time_optimal"):
        wide = ServoConfig(capture_radius=0.5, capture_angle=3.2, law=law)  # 31 cm off
        env = small_env(
            "open", filter_order=0, servo=wide, reward=EXECUTABLE_TASK, max_joint_jerk=jerk
        )
        problem = servo_problem(env, [0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
        states = servo_rollout(env, problem)
        done = np.asarray(states.done)
        first = int(np.argmax(done > 0)) if done.any() else SERVO_STEPS
        arrivals[law] = first
        if law == "time_optimal":
            assert states.metrics["executable"][first] == 1, states.metrics["d_t"]
            q = np.concatenate([np.asarray(problem.start_q)[None], states.pipeline_state.q])
            qd = np.concatenate([np.zeros((2, 6)), states.pipeline_state.qd])
            for k in range(1, first + 2):
                check_limits(env, q[k], q[k - 1], qd[k + 1], qd[k])
            jerks = np.abs(np.diff(qd[: first + 3], n=2, axis=0)) / env.dt**2
            assert jerks.max() <= jerk * (1 + 1e-3)
    # Rest to rest over 0.7 rad of joint 1 takes 0.64 s (13 steps) at the full 10 rad/s^2 and
    # 100 rad/s^3, 0.79 s at the law's default share of them (braking 0.7): 15 measured, 19 for
    # the proportional law.
    assert 13 <= arrivals["time_optimal"] <= 16 < arrivals["proportional"], arrivals


@pytest.mark.parametrize(
    ("law", "jerk"),
    [("proportional", math.inf), ("time_optimal", math.inf), ("time_optimal", 100.0)],
)
def test_servo_stops_short_where_its_straight_path_is_blocked(law, jerk):
    wide = ServoConfig(
        capture_radius=0.5, capture_angle=3.2, law=law
    )  # captured at once, 31 cm off
    env = small_env("open", filter_order=0, servo=wide, reward=EXECUTABLE_TASK, max_joint_jerk=jerk)
    problem = servo_problem(env, [0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
    obstacles = blocking_ball(env, problem)  # 9 cm from the arm at the start
    start_q = np.asarray(problem.start_q)[None]
    assert env.arm.configuration_distances(start_q, obstacles)[0][0] > 0.08
    states = servo_rollout(env, problem, obstacles)
    assert np.all(np.asarray(states.metrics["collision"]) == 0)
    assert np.all(np.asarray(states.metrics["d_o"]) > env.config.reward.r_D)
    assert np.all(np.asarray(states.metrics["success"]) == 0)
    assert float(np.abs(states.pipeline_state.qd[-1]).max()) < 1e-3  # it stopped
    assert float(states.metrics["d_t"][-1]) > 0.1  # short of the target
    if jerk < math.inf:  # the guard stops it in time by braking harder than the jerk limit
        qd = np.concatenate([np.zeros((2, 6)), states.pipeline_state.qd])
        assert np.abs(np.diff(qd, n=2, axis=0)).max() / env.dt**2 > 2 * jerk
    # Without the obstacle the same problem is solved.
    free = servo_rollout(env, problem)
    assert np.any(np.asarray(free.metrics["success"]) == 1)


def test_a_clear_way_hands_the_arm_to_the_servo_far_from_the_target_and_a_blocked_one_does_not():
    config = ServoConfig(law="time_optimal", clear_path_nodes=16, ik_iterations=12)
    env = small_env("open", filter_order=0, servo=config, reward=EXECUTABLE_TASK)
    problem = servo_problem(env, [0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert float(np.linalg.norm(problem.start_pos - problem.target_pos)) > 0.3  # far outside 5 cm
    free = servo_rollout(env, problem)
    assert np.all(np.asarray(free.metrics["servo"]) == 1)  # from the first step
    assert np.any(np.asarray(free.metrics["executable"]) == 1)
    blocked = servo_rollout(env, problem, blocking_ball(env, problem))
    assert np.all(np.asarray(blocked.metrics["servo"]) == 0)  # zero actions: the arm stays


def _alternating_rollout(env, steps: int = 24):
    """Joint angles (steps + 1, N, 6) and observations under full actions that flip every 4 steps."""
    reset, step = batched(env)
    state = reset(jax.random.split(jax.random.PRNGKey(5), N_ENVS))
    qs, observations = [state.pipeline_state.q], []
    for k in range(steps):
        sign = 1.0 if (k // 4) % 2 == 0 else -1.0
        state = step(state, jnp.full((N_ENVS, env.action_size), sign))
        qs.append(state.pipeline_state.q)
        observations.append(state.obs)
    return np.asarray(qs, np.float64), np.asarray(observations)


def test_jerk_limit_ramps_the_accelerations_and_is_observable():
    jerk = 100.0
    env = small_env("open", max_joint_jerk=jerk, observation=("eq1", "joint_accelerations"))
    assert env.observation_size == EQ1_SIZE + 6
    q, obs = _alternating_rollout(env)
    dt = env.dt
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(qd, axis=0) / dt
    np.testing.assert_allclose(obs[1:, :, EQ1_SIZE:], qdd, atol=2e-3)  # the field is qdd_cmd
    jerks = np.abs(np.diff(qdd, axis=0)) / dt
    gap = np.minimum(q[3:] - np.asarray(env.limits.q_min), np.asarray(env.limits.q_max) - q[3:])
    # Near a position limit too: the jerk limit brakes in time for eq. 3 (limits.limit_jerk).
    assert (gap < 0.5).any() and jerks.max() <= jerk * (1 + 1e-3)
    unlimited, _ = _alternating_rollout(small_env("open"))
    assert (np.abs(np.diff(unlimited, n=3, axis=0)) / dt**3).max() > 2 * jerk  # it can fail
    with pytest.raises(ValueError, match=r"max_joint_jerk must be > 0 \(inf: no limit\)"):
        small_env("open", max_joint_jerk=0.0)
