"""The scorer against the env: policy rollouts agree with the env's step metrics, collisions are seen."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import td3x
from td3x.agent import networks
from td3x.evaluation import policy_file, problems
from td3x.evaluation import scoring as evaluate
from td3x.sim import criteria, reward

NUM = 8
STEPS = 20
# Pseudo-random deterministic policy: actions depend on the joint angles and the tool pose only
# (observation entries 0-12), never on the target or the flags, so moving the target leaves the
# path unchanged up to the episode's end. Arms whose first joint is above -2.1 rad hold still
# (and run to the step limit), the others wander into obstacles.
_W = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (20, 6))) * 3.0
_W[13:] = 0.0
_W = jnp.asarray(_W)


def mixing_policy(obs: jax.Array) -> jax.Array:
    return jnp.where(obs[0] < -2.1, 0.25, 0.0) * jnp.tanh(obs @ _W)


@functools.cache
def pillars_env() -> td3x.ArmReachEnv:
    cfg = reward.RewardConfig(max_steps_one_episode=STEPS)
    return td3x.make_env("pillars", pool_size=64, reward=cfg)


@functools.cache
def pool_set() -> problems.ProblemSet:
    env = pillars_env()
    return problems.problem_set_from(env, jax.tree.map(lambda x: x[:NUM], env.pool), seed=0)


@functools.cache
def random_run():
    return evaluate.evaluate_policy(pillars_env(), pool_set(), mixing_policy)


def with_target(ps: problems.ProblemSet, i: int, q_goal: np.ndarray) -> problems.ProblemSet:
    """The set with problem i's target moved to the tool pose at q_goal."""
    pos, quat = pillars_env().arm.tool_poses(q_goal[None])
    tasks = ps.problems
    tasks = tasks.replace(
        target_q=tasks.target_q.copy(),
        target_pos=tasks.target_pos.copy(),
        target_quat=tasks.target_quat.copy(),
    )
    tasks.target_q[i], tasks.target_pos[i], tasks.target_quat[i] = q_goal, pos[0], quat[0]
    return ps.replace(problems=tasks)


def test_rollout_records_each_episode_to_its_first_done():
    env, ps = pillars_env(), pool_set()
    q, lengths, seconds = evaluate.rollout_policy(env, ps, mixing_policy)
    assert q.shape == (NUM, STEPS + 1, 6) and lengths.shape == (NUM,) and seconds > 0
    np.testing.assert_array_equal(q[:, 0], ps.problems.start_q)
    assert ((lengths >= 1) & (lengths <= STEPS)).all()
    for i in range(NUM):
        np.testing.assert_array_equal(
            q[i, lengths[i] :], np.broadcast_to(q[i, lengths[i]], q[i, lengths[i] :].shape)
        )
    assert np.abs(np.diff(q, axis=1)).max() > 0.01  # the arm moved


def test_a_set_too_large_for_the_device_is_recorded_in_halves_with_the_same_record(
    monkeypatch,
):
    """Out of device memory, the recording halves its batch until it fits; nothing changes."""
    env, ps = pillars_env(), pool_set()
    whole, _ = evaluate.record_episodes(env, ps, mixing_policy)
    in_threes, _ = evaluate.record_episodes(
        env, ps, mixing_policy, chunk=3
    )  # 3 + 3 + 2 padded to 3
    record = evaluate._record_episodes
    sizes = []

    def small_device(env, policy, num_steps, tasks, layouts):
        sizes.append(tasks.start_q.shape[0])
        if sizes[-1] > 2:
            raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying ...")
        return record(env, policy, num_steps, tasks, layouts)

    monkeypatch.setattr(evaluate, "_record_episodes", small_device)
    with pytest.warns(UserWarning, match="recording them 2 at a time"):
        halved, seconds = evaluate.record_episodes(env, ps, mixing_policy)
    assert sizes[:2] == [NUM, 4] and set(sizes[2:]) == {2} and seconds > 0
    for other in (in_threes, halved):
        for field in ("q", "lengths", "env_success", "env_collision", "shielded", "servo_start"):
            np.testing.assert_array_equal(getattr(other, field), getattr(whole, field), field)
    assert (whole.lengths < STEPS).any() and (whole.lengths == STEPS).any()  # not vacuous
    monkeypatch.setattr(evaluate, "_record_episodes", lambda *a: 1 / 0)
    with pytest.raises(ZeroDivisionError):  # any other error is the caller's
        evaluate.record_episodes(env, ps, mixing_policy)
    with pytest.raises(ValueError, match="chunk must be at least 1"):
        evaluate.record_episodes(env, ps, mixing_policy, chunk=0)


def test_actor_policies_of_one_architecture_share_one_compiled_rollout():
    """Seeds' policies are data to the rollout: a second seed compiles nothing, and still counts."""
    env, ps = pillars_env(), pool_set()
    nets = networks.make_networks(env.observation_size, env.action_size, (16,))
    norm = networks.init_normalizer(env.observation_size)
    seeds = [
        networks.ActorPolicy(nets, True, nets.init_actor(jax.random.PRNGKey(k)), norm)
        for k in range(2)
    ]
    before = evaluate._record_episodes._cache_size()
    first, second = (evaluate.rollout_policy(env, ps, policy)[0] for policy in seeds)
    assert evaluate._record_episodes._cache_size() == before + 1
    assert np.abs(first - second).max() > 1e-3  # each seed's own parameters were used
    # The same actor as a closure (compiled in) rolls out the same trajectories.
    closure = evaluate.rollout_policy(env, ps, lambda obs: seeds[1](obs))[0]
    np.testing.assert_allclose(closure, second, atol=1e-5)


def test_per_seed_policies_of_a_stacked_state_are_the_seeds_own():
    env = pillars_env()
    nets = networks.make_networks(env.observation_size, env.action_size, (16,))
    actors = [nets.init_actor(jax.random.PRNGKey(k)) for k in range(3)]
    norms = [
        networks.init_normalizer(env.observation_size).replace(
            mean=jnp.full(env.observation_size, float(k))
        )
        for k in range(3)
    ]

    def stack(trees):
        return jax.tree.map(lambda *x: jnp.stack(x), *trees)

    policies = networks.ActorPolicy.per_seed(nets, True, stack(actors), stack(norms))
    assert len(policies) == 3
    obs = jnp.linspace(-1.0, 1.0, env.observation_size)
    for actor, norm, policy in zip(actors, norms, policies, strict=True):
        alone = networks.ActorPolicy(nets, True, actor, norm)
        np.testing.assert_array_equal(policy(obs), alone(obs))
    assert np.abs(np.asarray(policies[0](obs) - policies[2](obs))).max() > 1e-4


def test_random_policy_scores_agree_with_the_env_step_metrics():
    per_problem, summary = random_run()
    assert len(per_problem) == NUM
    for s in per_problem:
        assert s["success_task"] == s["env_success"], s
        assert s["collision"] == s["env_collision"], s
        assert s["starts_at_start"] and not s["limit_violation"], s
        if s["collision"]:
            assert s["min_clearance_m"] <= 0.05 or s["min_self_distance_m"] <= 0.0
            assert s["first_collision_time_s"] == pytest.approx(s["duration_s"])
    assert summary["env_agreement_rate"] == 1.0
    # Not vacuous: some episodes end in collision, others run to the step limit collision-free.
    assert any(s["collision"] for s in per_problem)
    assert any(not s["collision"] and s["steps"] == STEPS for s in per_problem)
    assert summary["num_problems"] == NUM
    assert summary["collision_rate"] == pytest.approx(
        np.mean([s["collision"] for s in per_problem])
    )
    assert summary["planning_time_s_mean"] == pytest.approx(summary["inference_time_s"] / NUM)


def test_policy_that_reaches_its_target_is_a_success_for_both():
    env, ps = pillars_env(), pool_set()
    per_problem, _ = random_run()
    q, _, _ = evaluate.rollout_policy(env, ps, mixing_policy)
    # A problem whose episode ran past step k (so nothing ended it there); its target moves to
    # the tool pose of step k.
    k = 4
    i = next(s["problem"] for s in per_problem if s["steps"] > k)
    moved = with_target(ps, i, q[i, k])
    results, summary = evaluate.evaluate_policy(env, moved, mixing_policy)
    s = results[i]
    # The env's task is the paper's eq. 17 (1 cm, 0.01 rad, speed free): it ends the episode
    # there; the arm passes the target moving, so it is no executable arrival.
    assert s["env_success"] and s["success_task"] and s["success_eq17"], s
    assert not s["success"] and s["final_joint_speed"] > 0.05
    assert s["steps"] <= k
    assert s["execution_time_eq17_s"] <= k * env.dt + 1e-9
    assert s["final_position_error_m"] <= env.config.reward.r_T
    assert summary["env_agreement_rate"] == 1.0
    assert summary["num_success_eq17"] >= 1
    assert summary["execution_time_eq17_s_mean"] <= k * env.dt + 1e-9


def test_an_arrival_speed_tolerance_asks_env_and_scorer_alike_for_a_stop():
    env, ps = pillars_env(), pool_set()
    stop = td3x.make_env(
        "pillars", pool_size=64, reward=reward.RewardConfig(max_steps_one_episode=STEPS, v_T=0.05)
    )
    per_problem, _ = random_run()
    q, _, _ = evaluate.rollout_policy(env, ps, mixing_policy)
    k = 4
    i = next(s["problem"] for s in per_problem if s["steps"] > k)
    assert np.abs(q[i, k] - q[i, k - 1]).max() / env.dt > 0.05  # it passes the target moving
    moved = with_target(ps, i, q[i, k])
    results, summary = evaluate.evaluate_policy(stop, moved, mixing_policy)
    assert not results[i]["env_success"] and not results[i]["success_task"], results[i]
    assert summary["env_agreement_rate"] == 1.0
    # A collision-free move that ends at rest on its goal still succeeds.
    j, goal, rest = free_small_move(env, ps)
    s = evaluate.score_trajectory(stop, with_target(ps, j, goal), j, rest)
    assert s["success"] and s["final_joint_speed"] == 0.0, s


def test_trajectory_into_an_obstacle_is_a_collision():
    env, ps = pillars_env(), pool_set()
    start = ps.problems.start_q[0]
    # A configuration inside a pillar: sample the joint limits for one with d_o < 0 (not the floor).
    rng = np.random.default_rng(0)
    low, high = np.asarray(env.limits.q_min), np.asarray(env.limits.q_max)
    cand = rng.uniform(low, high, (256, 6)).astype(np.float32)
    no_floor = env.obstacles.replace(
        plane_point=env.obstacles.plane_point - jnp.array([0.0, 0.0, 10.0])
    )
    d_boxes, _ = env.arm.configuration_distances(cand, no_floor)
    bad = cand[np.argmin(d_boxes)]
    assert d_boxes.min() < 0.0
    q = start + np.linspace(0.0, 1.0, 41)[:, None] * (bad - start)
    s = evaluate.score_trajectory(env, ps, 0, q)
    assert s["collision"] and not s["success"]
    assert s["min_clearance_m"] < env.config.reward.r_D
    assert 0 < s["first_collision_time_s"] <= 40 * env.dt
    assert s["execution_time_s"] == pytest.approx(40 * env.dt)
    assert np.isnan(s["planning_time_s"])


def minimum_jerk_move(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """A 2 s minimum-jerk move from start to goal (41 samples), then a 0.5 s hold (10 samples)."""
    tau = np.arange(41) / 40
    ramp = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    return np.concatenate([start + ramp[:, None] * (goal - start), np.repeat(goal[None], 10, 0)])


def free_small_move(env: td3x.ArmReachEnv, ps: problems.ProblemSet):
    """(problem i, goal, q): the first problem and direction whose small minimum-jerk move is free."""
    delta = np.array([0.15, 0.0, 0.0, 0.0, 0.0, 0.1], np.float32)
    return next(
        (i, start + sign * delta, minimum_jerk_move(start, start + sign * delta))
        for i, start in enumerate(ps.problems.start_q)
        for sign in (1.0, -1.0)
        if env.arm.configurations_free(minimum_jerk_move(start, start + sign * delta)).all()
    )


def test_limits_start_and_settling_decide_success():
    env, ps = pillars_env(), pool_set()
    i, goal, q = free_small_move(env, ps)
    moved = with_target(ps, i, goal)
    s = evaluate.score_trajectory(env, moved, i, q, planning_time_s=0.25)
    assert s["success"] and not s["collision"] and not s["limit_violation"], s
    assert s["planning_time_s"] == 0.25
    assert s["duration_s"] == pytest.approx(50 * env.dt)
    # Both tolerances first hold, to the end, somewhere in the last steps of the ramp.
    assert 30 * env.dt <= s["execution_time_s"] <= 40 * env.dt + 1e-9
    assert s["final_position_error_m"] < 1e-4 and s["final_orientation_error_rad"] < 1e-3
    assert s["joint_path_length_rad"] == pytest.approx(np.linalg.norm(goal - q[0]), rel=1e-5)
    # The largest jerk of a minimum-jerk move is 60 |dq| / T^3 (at both ends); finite differences
    # average it with positive weights, so they cannot exceed it.
    assert 0.5 < s["jerk_max"] <= 60 * 0.15 / 2.0**3 + 1e-6
    assert s["final_joint_speed"] == 0.0

    jump = q.copy()
    jump[20:] = goal  # half-way, jump to the goal in one step: 1.6 rad/s out of 0.3 rad/s
    s = evaluate.score_trajectory(env, moved, i, jump)
    assert s["position_reached"] and s["pose_reached"] and s["limit_violation"]
    assert not s["success"] and not s["success_eq17"]
    assert s["velocity_violations"] == 0 and s["acceleration_violations"] >= 1
    assert s["acceleration_max_ratio"] > 2.0  # about 26 rad/s^2 against 10

    shifted = q + 0.01  # does not start at the problem's start
    assert not evaluate.score_trajectory(env, moved, i, shifted)["starts_at_start"]
    with pytest.raises(ValueError, match=r"shape \(T\+1, 6\)"):
        evaluate.score_trajectory(env, moved, i, q[:, :3])


def test_the_executable_arrival_against_hand_made_trajectories():
    """At rest inside the paper's tolerances passes; through the target at speed, 1.01 cm or
    0.0101 rad off, or a collision anywhere fails (the last two fail eq. 17 too)."""
    env, ps = pillars_env(), pool_set()
    i, goal, q = free_small_move(env, ps)
    at_goal = with_target(ps, i, goal)
    s = evaluate.score_trajectory(env, at_goal, i, q)
    assert s["success"] and s["success_eq17"] and s["final_joint_speed"] == 0.0
    # Through the target at speed: the tolerances hold at the end (eq. 17), the speed does not.
    middle = with_target(ps, i, q[20])
    s = evaluate.score_trajectory(env, middle, i, q[:21])
    assert s["success_eq17"] and not s["success"] and s["final_joint_speed"] > 0.05
    # Off by just over the tolerances: the target moved 1.01 cm, or turned 0.0101 rad.
    pos, quat = env.arm.tool_poses(goal[None])
    for shift, turn in ((0.0101, 0.0), (0.0, 0.0101), (0.0099, 0.0), (0.0, 0.0099)):
        tasks = at_goal.problems
        rotation = Rotation.from_rotvec([0.0, 0.0, turn]) * Rotation.from_quat(quat[0])
        tasks = tasks.replace(
            target_pos=tasks.target_pos.copy(), target_quat=tasks.target_quat.copy()
        )
        tasks.target_pos[i] = pos[0] + np.array([shift, 0.0, 0.0], np.float32)
        tasks.target_quat[i] = rotation.as_quat().astype(np.float32)
        s = evaluate.score_trajectory(env, at_goal.replace(problems=tasks), i, q)
        inside = shift < 0.01 and turn < 0.01
        assert s["success"] is inside and s["success_eq17"] is inside, (shift, turn, s)
    # A collision anywhere: one pillar of this problem shrunk to a 2 cm ball on the path.
    layout = at_goal.obstacles
    a, b, radius = (x.copy() for x in (layout.capsule_a, layout.capsule_b, layout.capsule_radius))
    mid_pos, _ = env.arm.tool_poses(q[10][None])
    a[i, 0], b[i, 0], radius[i, 0] = mid_pos[0], mid_pos[0], 0.02
    blocked = at_goal.replace(
        obstacles=layout.replace(capsule_a=a, capsule_b=b, capsule_radius=radius)
    )
    s = evaluate.score_trajectory(env, blocked, i, q)
    assert s["collision"] and not s["success"] and not s["success_eq17"]


def test_trajectories_scored_together_score_as_each_alone_across_blocks(monkeypatch):
    """`score_trajectories` on a mix (lengths 1-21, a repeated problem, a non-finite one) equals
    `score_trajectory` on each: every flag and count exactly, every measure to float32 rounding,
    also when the samples are split over several jitted blocks."""
    env, ps = pillars_env(), pool_set()
    q, lengths, _ = evaluate.rollout_policy(env, ps, mixing_policy)
    qs = [q[i, : lengths[i] + 1] for i in range(NUM)] + [q[3, :1], np.full((4, 6), np.nan)]
    indices = [*range(NUM), 3, 5]
    alone = [
        evaluate.score_trajectory(env, ps, i, x, planning_time_s=0.5)
        for i, x in zip(indices, qs, strict=True)
    ]
    assert sum(len(x) for x in qs) > 64 and any(s["collision"] for s in alone)
    for block in (evaluate._SAMPLES_PER_CALL, 64, 16):
        monkeypatch.setattr(evaluate, "_SAMPLES_PER_CALL", block)
        together = evaluate.score_trajectories(env, ps, indices, qs, planning_time_s=0.5)
        for a, b in zip(alone, together, strict=True):
            assert a.keys() == b.keys()
            for key, value in a.items():
                if isinstance(value, bool | int):
                    assert b[key] == value, (block, key)
                else:
                    np.testing.assert_allclose(b[key], value, rtol=1e-5, atol=1e-6, err_msg=key)
    assert not together[-1]["finite"] and np.isnan(together[-1]["min_clearance_m"])
    with pytest.raises(ValueError, match="2 problem indices for 1 trajectories"):
        evaluate.score_trajectories(env, ps, [0, 1], qs[:1])
    with pytest.raises(IndexError):
        evaluate.score_trajectories(env, ps, [NUM], qs[:1])


def test_score_record_splits_time_jerk_and_path_where_the_servo_took_over():
    """q_0 = 1e-4 k^3 rad: every jerk sample is 6e-4 / dt^3, each weighted 10 dt / 8 (the 8
    samples of 10 steps). Servo from step 7 (6 policy steps): j[3..6] are the policy's, j[7..10]
    the servo's, the path 1e-4 (6^3) against 1e-4 (10^3 - 6^3); from step 1, all the servo's."""
    env, ps = pillars_env(), pool_set()
    steps, dt = 10, ps.dt
    k = np.arange(steps + 1, dtype=np.float64)
    q = np.repeat(np.asarray(ps.problems.start_q, np.float64)[:, None], steps + 1, axis=1)
    q[:, :, 0] += 1e-4 * k**3
    servo_start = np.full(NUM, steps)
    servo_start[0], servo_start[2] = 6, 0
    record = evaluate.EpisodeRecord(
        q=q,
        lengths=np.full(NUM, steps),
        env_success=np.zeros(NUM, bool),
        env_collision=np.zeros(NUM, bool),
        shielded=np.zeros(NUM, np.int32),
        servo_start=servo_start,
    )
    per_problem, summary = evaluate.score_record(env, ps, record, seconds=0.0)
    jerk_sq = (6e-4 / dt**3) ** 2
    whole = steps * dt * jerk_sq
    expected = {
        0: (4 * dt, 4 * 10 * dt / 8 * jerk_sq, 4 * 10 * dt / 8 * jerk_sq, 0.0216, 0.0784),
        1: (0.0, whole, 0.0, 0.1, 0.0),  # never: the whole is the policy's
        2: (10 * dt, 0.0, whole, 0.0, 0.1),
    }
    names = (
        "fine_positioning_time_s",
        "jerk_integrated_sq_policy",
        "jerk_integrated_sq_fine_positioning",
        "joint_path_length_policy_rad",
        "joint_path_length_fine_positioning_rad",
    )
    for i, values in expected.items():
        s = per_problem[i]
        assert s["jerk_integrated_sq"] == pytest.approx(whole, rel=1e-6)
        assert s["joint_path_length_rad"] == pytest.approx(0.1, rel=1e-9)
        for name, value in zip(names, values, strict=True):
            assert s[name] == pytest.approx(value, rel=1e-6, abs=1e-12), (i, name)
    # The path parts are averaged over every problem, the jerk and time over successes (none).
    path = [s["joint_path_length_policy_rad"] for s in per_problem]
    assert summary["joint_path_length_policy_rad_mean"] == pytest.approx(np.mean(path))
    assert np.isnan(summary["jerk_integrated_sq_policy_mean"])
    assert np.isnan(summary["fine_positioning_time_s_mean"])
    # A record without servo_start (made before it existed) reads as no servo anywhere.
    old = evaluate.EpisodeRecord(
        q=q,
        lengths=record.lengths,
        env_success=record.env_success,
        env_collision=record.env_collision,
        shielded=record.shielded,
    )
    for s in evaluate.score_record(env, ps, old, seconds=0.0)[0]:
        assert s["fine_positioning_time_s"] == 0.0
        assert s["jerk_integrated_sq_fine_positioning"] == 0.0
        assert s["joint_path_length_fine_positioning_rad"] == 0.0
        assert s["jerk_integrated_sq_policy"] == pytest.approx(s["jerk_integrated_sq"], rel=1e-12)
        assert s["joint_path_length_policy_rad"] == s["joint_path_length_rad"]


def test_the_record_keeps_the_servos_first_step_of_each_episode():
    """`EpisodeRecord.servo_start` against the env's own ``servo`` metric, stepped apart."""
    cfg = reward.RewardConfig(max_steps_one_episode=STEPS)
    env = td3x.make_env(
        "open", pool_size=16, filter_order=0, reward=cfg, servo={"capture_radius": 0.3}
    )
    ps = problems.problem_set_from(env, jax.tree.map(lambda x: x[:NUM], env.pool), seed=0)
    weights = jax.random.normal(jax.random.PRNGKey(5), (env.observation_size, 6)) * 0.5

    def policy(obs):
        return jnp.tanh(obs @ weights)

    record, _ = evaluate.record_episodes(env, ps, policy)

    def body(state, _):
        state = jax.vmap(env.step)(state, jax.vmap(policy)(state.obs))
        return state, (state.metrics["servo"], state.done)

    start = jax.vmap(env.reset_to_problem)(ps.problems, ps.obstacles)
    servo_on, done = (np.asarray(x) > 0 for x in jax.lax.scan(body, start, None, STEPS)[1])
    for i in range(NUM):
        length = int(np.argmax(done[:, i])) + 1 if done[:, i].any() else STEPS
        on = np.flatnonzero(servo_on[:length, i])
        assert record.lengths[i] == length
        assert record.servo_start[i] == (on[0] if on.size else length), i
    assert (record.servo_start < record.lengths).any()  # not vacuous
    assert (record.servo_start > 0).any()
    per_problem, _ = evaluate.score_record(env, ps, record, seconds=0.0)
    for i, s in enumerate(per_problem):
        steps = record.lengths[i] - record.servo_start[i]
        assert s["fine_positioning_time_s"] == pytest.approx(steps * ps.dt)


def test_conditions_name_the_filter_the_servo_and_the_shield():
    assert (
        evaluate.conditions(td3x.make_env("open", filter_order=3, filter_cutoff_hz=2.5))
        == "Butterworth filter order 3 at 2.5 Hz, fine positioning off, no shield"
    )
    assert (
        evaluate.conditions(td3x.make_env("open", filter_order=0, max_joint_jerk=50, servo=True))
        == "filter off, jerk limit 50 rad/s^3, fine positioning on, no shield"
    )
    shielded = td3x.make_env("open", pool_size=16, shield=True)
    assert evaluate.conditions(shielded).endswith("fine positioning off, shield on")
    fast = td3x.make_env("open", pool_size=16, servo={"law": "time_optimal"})
    assert "fine positioning on (time-optimal), no shield" in evaluate.conditions(fast)
    way = td3x.make_env("open", pool_size=16, servo={"law": "time_optimal", "clear_path_nodes": 8})
    assert "fine positioning on (time-optimal, clear-way capture)," in evaluate.conditions(way)


def test_summarize_takes_time_and_jerk_over_successes_only():
    base = {"success": True, "collision": False, "execution_time_s": 2.0, "jerk_max": 1.0}
    scores = [
        {**base, "joint_path_length_rad": 1.0},
        {**base, "execution_time_s": 4.0, "jerk_max": 3.0, "joint_path_length_rad": 2.0},
        {**base, "success": False, "collision": True, "execution_time_s": 10.0,
         "jerk_max": 50.0, "joint_path_length_rad": 6.0},
    ]  # fmt: skip
    out = evaluate.summarize(scores)
    assert out["num_problems"] == 3 and out["num_success"] == 2
    assert out["success_rate"] == pytest.approx(2 / 3) and out["collision_rate"] == pytest.approx(
        1 / 3
    )
    assert out["execution_time_s_mean"] == pytest.approx(3.0)
    assert out["execution_time_s_std"] == pytest.approx(1.0)
    assert out["jerk_max_mean"] == pytest.approx(2.0)
    assert out["joint_path_length_rad_mean"] == pytest.approx(3.0)
    none = evaluate.summarize([scores[2]])
    assert np.isnan(none["execution_time_s_mean"]) and none["num_success"] == 0


def test_the_fine_positioning_phase_shows_the_policy_the_flags_of_its_training_task():
    """Scored at 1 cm / 0.01 rad, a policy trained at 5 cm, orientation free, sees what it learned.

    Until the servo takes over, its observations are those of its training env (eq. 1's flags bit
    for bit, the rest to float32 rounding: the servo's branch is computed and discarded); the
    env's own task (termination, success) is the executable one. Judged by the executable task,
    the pose flag it always saw set would read 0.
    """
    meta = {
        "scene": "open",
        "mode": "kinematic",
        "reward": {"r_T": 0.05, "theta_T": 3.2},
        "env": {"pool_size": 16, "filter_order": 0},
    }
    trained = policy_file.phase_env(meta, servo=False)
    scored = policy_file.phase_env(meta, servo=True)
    assert scored.config.flag_tolerances == (0.05, 3.2)
    assert (scored.config.reward.r_T, scored.config.reward.theta_T) == (0.01, 0.01)
    task = criteria.EXECUTABLE.task()
    unflagged = td3x.make_env("open", pool_size=16, filter_order=0, servo=True, reward=task)
    actions = jax.random.uniform(jax.random.PRNGKey(3), (STEPS, NUM, 6), minval=-1, maxval=1)
    keys = jax.random.split(jax.random.PRNGKey(4), NUM)

    def observations(env):
        def body(state, action):
            state = jax.vmap(env.step)(state, action)
            return state, (state.obs, state.metrics["servo"], state.metrics["pose_reached"])

        return jax.jit(lambda s: jax.lax.scan(body, s, actions))(jax.vmap(env.reset)(keys))[1]

    obs, _, pose_trained = observations(trained)
    obs_scored, servo_on, pose_scored = observations(scored)
    obs_unflagged, _, _ = observations(unflagged)
    before = np.asarray(servo_on) == 0  # (STEPS, NUM): the policy still in charge
    assert before.sum() > NUM * STEPS // 2
    seen, learned = np.asarray(obs_scored)[before], np.asarray(obs)[before]
    np.testing.assert_allclose(seen, learned, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(seen[:, -3:], learned[:, -3:])  # collision, position, pose
    assert np.all(np.asarray(pose_trained) == 1) and np.all(np.asarray(pose_scored)[before] == 0)
    assert not np.array_equal(np.asarray(obs_unflagged)[before], np.asarray(obs)[before])


def test_flag_tolerances_must_be_two_positive_numbers():
    for bad in ((0.05,), (0.05, 0.0), (0.05, -1.0), (True, 1.0), 0.05):
        with pytest.raises(ValueError, match="flag_tolerances"):
            td3x.make_env("open", pool_size=16, flag_tolerances=bad)
