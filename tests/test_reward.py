"""Unit tests for td3x.sim.reward: every term of eqs. 9-17 against hand-computed values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from td3x.sim.reward import (
    TERMS,
    RewardConfig,
    alpha_dis,
    arrival_speed_reward,
    arrived_flag,
    composite_reward,
    in_collision,
    obstacle_reward,
    path_length_reward,
    precision_reward,
    reached_flags,
    smoothness_reward,
    success_reward_term,
    time_reward,
)

# float32 tolerances: values here are O(1e-2 .. 1e3), float32 eps is ~1.2e-7.
RTOL = 1e-5
ATOL = 1e-5

CFG = RewardConfig()
STILL = jnp.zeros(6)  # joint velocities at rest
FAR = 1.0  # d_o (m): far from every obstacle

# Joint state used by the smoothness tests (6 joints).
Q = jnp.array([0.5, -1.0, 2.0, 0.0, 0.0, 0.1])
QDOT = jnp.array([1.0, 0.5, -3.0, 0.0, 0.2, 0.0])


def close(actual, expected, atol=ATOL):
    np.testing.assert_allclose(np.asarray(actual), expected, rtol=RTOL, atol=atol)


# --- defaults -------------------------------------------------------------------------------


def test_published_and_chosen_defaults():
    assert (CFG.w_a, CFG.w_s, CFG.w_t, CFG.w_l) == (600.0, 0.14, 2.0, 0.5)
    assert (CFG.r_D, CFG.r_T, CFG.theta_T) == (0.05, 0.01, 0.01)
    assert (CFG.collision_penalty, CFG.success_reward) == (100.0, 2000.0)
    assert (CFG.alpha_initial, CFG.d_threshold, CFG.lambda_theta, CFG.lambda_v) == (
        0.8,
        0.2,
        0.1,
        0.1,
    )
    assert (CFG.rho, CFG.mu, CFG.r_W, CFG.max_steps_one_episode) == (3.0, 50.0, 0.15, 200)
    assert (CFG.smoothness_joints, CFG.obstacle_form) == ("all", "proximity")
    assert (CFG.v_T, CFG.w_v, CFG.d_v) == (float("inf"), 0.0, 0.2)  # td3x's, off by default


# --- alpha_dis (eq. 11) ---------------------------------------------------------------------


def test_alpha_dis_far_and_at_threshold():
    # d_t >= d_threshold -> alpha_initial = 0.8, including d_t == d_threshold exactly.
    close(alpha_dis(CFG, 0.3), 0.8)
    close(alpha_dis(CFG, 0.2), 0.8)


def test_alpha_dis_continuous_from_below():
    # d_t = 0.2 - 1e-5: 0.8 * (0.2 + 0.8 * 0.99995) = 0.8 * 0.99996 = 0.799968
    close(alpha_dis(CFG, 0.2 - 1e-5), 0.799968, atol=2e-6)


def test_alpha_dis_inside_threshold():
    # d_t = 0.1: 0.8 * ((1 - 0.8) + 0.8 * 0.1 / 0.2) = 0.8 * (0.2 + 0.4) = 0.48
    close(alpha_dis(CFG, 0.1), 0.48)
    # d_t = 0: 0.8 * (0.2 + 0) = 0.16
    close(alpha_dis(CFG, 0.0), 0.16)


# --- R_a (eq. 12) ---------------------------------------------------------------------------


def test_precision_reward_far():
    # alpha = 0.8 (d_t = 0.25 >= 0.2)
    # 600 * [0.8 * (0.30 - 0.25) + 0.2 * (0.5 - 0.4)] = 600 * (0.04 + 0.02) = 36
    close(precision_reward(CFG, 0.30, 0.25, 0.5, 0.4), 36.0, atol=1e-3)


def test_precision_reward_near_uses_alpha_at_d_t():
    # alpha(0.1) = 0.48
    # 600 * [0.48 * (0.12 - 0.10) + 0.52 * (0.30 - 0.25)] = 600 * (0.0096 + 0.026) = 21.36
    close(precision_reward(CFG, 0.12, 0.10, 0.30, 0.25), 21.36, atol=1e-3)


def test_precision_reward_moving_away_is_negative():
    # 600 * [0.8 * (0.25 - 0.30) + 0.2 * 0] = 600 * (-0.04) = -24
    close(precision_reward(CFG, 0.25, 0.30, 0.4, 0.4), -24.0, atol=1e-3)


def test_precision_reward_as_an_exact_potential_difference():
    cfg = RewardConfig(precision_form="potential")
    # alpha(0.10) = 0.48, alpha(0.12) = 0.8 * (0.2 + 0.8 * 0.6) = 0.544
    # phi_t = -(0.48 * 0.10 + 0.52 * 0.25) = -0.178; phi_prev = -(0.544 * 0.12 + 0.456 * 0.30)
    # = -0.20208; R_a = 600 * (-0.178 + 0.20208) = 14.448
    close(precision_reward(cfg, 0.12, 0.10, 0.30, 0.25), 14.448, atol=1e-3)
    # Far from the target alpha is constant and both forms agree.
    close(precision_reward(cfg, 0.30, 0.25, 0.5, 0.4), 36.0, atol=1e-3)
    # A loop there and back: as printed it earns 21.36 - 20.208 = 1.152; as a potential, nothing.
    there, back = (0.12, 0.10, 0.30, 0.25), (0.10, 0.12, 0.25, 0.30)
    close(precision_reward(CFG, *there) + precision_reward(CFG, *back), 1.152, atol=1e-3)
    close(precision_reward(cfg, *there) + precision_reward(cfg, *back), 0.0, atol=1e-3)
    with pytest.raises(ValueError, match="precision_form"):
        RewardConfig(precision_form="exact")


# --- R_s (eq. 13) ---------------------------------------------------------------------------


def test_smoothness_all_joints():
    # sum q^2    = 0.25 + 1 + 4 + 0 + 0 + 0.01 = 5.26
    # sum qdot^2 = 1 + 0.25 + 9 + 0 + 0.04 + 0 = 10.29
    # -0.14 * (0.1 * 5.26 + 0.1 * 10.29) = -0.14 * 1.555 = -0.2177
    close(smoothness_reward(CFG, Q, QDOT), -0.2177)


def test_smoothness_paper_first_two_joints():
    # joints 1-2 only: q^2 = 0.25 + 1 = 1.25, qdot^2 = 1 + 0.25 = 1.25
    # -0.14 * (0.1 * 1.25 + 0.1 * 1.25) = -0.14 * 0.25 = -0.035
    paper = CFG.replace(smoothness_joints="paper")
    close(smoothness_reward(paper, Q, QDOT), -0.035)


def test_smoothness_joint_3_counts_only_in_all_form():
    q3_zero = Q.at[2].set(0.0)
    paper = CFG.replace(smoothness_joints="paper")
    # "all": sum q^2 drops from 5.26 to 1.26 -> -0.14 * 0.1 * (1.26 + 10.29) = -0.1617
    close(smoothness_reward(CFG, q3_zero, QDOT), -0.1617)
    # "paper": joint 3 is not summed, still -0.035
    close(smoothness_reward(paper, q3_zero, QDOT), -0.035)
    close(smoothness_reward(paper, q3_zero, QDOT), smoothness_reward(paper, Q, QDOT), atol=0)


def test_smoothness_any_joint_count():
    # 7 joints at 1 rad, at rest: -0.14 * 0.1 * 7 * 1^2 = -0.098
    close(smoothness_reward(CFG, jnp.ones(7), jnp.zeros(7)), -0.098)


def test_smoothness_rejects_bad_shapes():
    with pytest.raises(ValueError, match="one n_joints"):
        smoothness_reward(CFG, jnp.zeros(6), jnp.zeros(5))
    with pytest.raises(ValueError, match="joints 1-2"):
        smoothness_reward(CFG.replace(smoothness_joints="paper"), jnp.zeros(1), jnp.zeros(1))


# --- R_t (eq. 14) ---------------------------------------------------------------------------


def test_time_reward_boundaries_and_midpoint():
    # step 0: 2 * (200 / 200)^2 = 2
    close(time_reward(CFG, 0), 2.0)
    # step = max_steps: 2 * (0 / 200)^2 = 0
    close(time_reward(CFG, 200), 0.0)
    # step 50: 2 * (150 / 200)^2 = 2 * 0.5625 = 1.125
    close(time_reward(CFG, jnp.int32(50)), 1.125)


# --- R_l (eq. 15) ---------------------------------------------------------------------------


def test_path_length_reward():
    # L = 0: 0.5 * 1^2 = 0.5;  L = 1.5: 0.5 * (1.5 / 3)^2 = 0.125;  L = rho = 3: 0
    close(path_length_reward(CFG, 0.0), 0.5)
    close(path_length_reward(CFG, 1.5), 0.125)
    close(path_length_reward(CFG, 3.0), 0.0)
    # literal square rises again past rho: L = 6 -> 0.5 * (-3 / 3)^2 = 0.5
    close(path_length_reward(CFG, 6.0), 0.5)


# --- R_o (eq. 16) ---------------------------------------------------------------------------


def test_obstacle_proximity_form():
    # d_o <= r_D (inclusive): -100
    close(obstacle_reward(CFG, 0.05), -100.0)
    close(obstacle_reward(CFG, 0.01), -100.0)
    # just above r_D: -50 * (0.15 - 0.0501) = -50 * 0.0999 = -4.995
    close(obstacle_reward(CFG, 0.0501), -4.995, atol=1e-4)
    # mid warning zone: -50 * (0.15 - 0.10) = -2.5
    close(obstacle_reward(CFG, 0.10), -2.5, atol=1e-4)
    # d_o == r_W: -50 * 0 = 0; safe zone and no obstacle: 0
    close(obstacle_reward(CFG, 0.15), 0.0)
    close(obstacle_reward(CFG, 0.30), 0.0)
    close(obstacle_reward(CFG, jnp.inf), 0.0)


def test_obstacle_literal_form():
    literal = CFG.replace(obstacle_form="literal")
    close(obstacle_reward(literal, 0.05), -100.0)
    # -50 + (0.15 - 0.0501) = -50 + 0.0999 = -49.9001
    close(obstacle_reward(literal, 0.0501), -49.9001, atol=1e-4)
    # -50 + (0.15 - 0.10) = -49.95
    close(obstacle_reward(literal, 0.10), -49.95, atol=1e-4)
    # d_o >= r_W and d_o = inf: -50 + 0 = -50
    close(obstacle_reward(literal, 0.15), -50.0)
    close(obstacle_reward(literal, jnp.inf), -50.0)


def test_collision_flag_matches_obstacle_penalty():
    d_o = jnp.array([0.0, 0.049, 0.05, np.nextafter(np.float32(0.05), np.float32(1)), 0.2, np.inf])
    hit = in_collision(CFG, d_o)
    np.testing.assert_array_equal(np.asarray(hit), [True, True, True, False, False, False])
    np.testing.assert_array_equal(np.asarray(obstacle_reward(CFG, d_o) == -100.0), np.asarray(hit))


# --- R_suc (eq. 17) and the reached flags ---------------------------------------------------


def test_success_exactly_at_tolerance():
    # d_t == r_T and angle == theta_T, both inclusive -> 2000
    close(success_reward_term(CFG, 0.01, 0.01, STILL, FAR), 2000.0)
    close(success_reward_term(CFG, 0.0, 0.0, STILL, FAR), 2000.0)


def test_success_slightly_above_either_tolerance():
    above = np.nextafter(np.float32(0.01), np.float32(1))  # one float32 ulp above 0.01
    close(success_reward_term(CFG, above, 0.01, STILL, FAR), 0.0)
    close(success_reward_term(CFG, 0.01, above, STILL, FAR), 0.0)
    close(success_reward_term(CFG, 0.0101, 0.0, STILL, FAR), 0.0)


def test_no_success_reward_on_a_colliding_step():
    # At the target and at rest, but 4 cm from the shelf (r_D = 5 cm): no R_suc, only R_o's -100.
    close(success_reward_term(CFG, 0.0, 0.0, STILL, 0.04), 0.0)
    close(success_reward_term(CFG, 0.0, 0.0, STILL, 0.05), 0.0)  # d_o == r_D collides (eq. 16)
    close(success_reward_term(CFG, 0.0, 0.0, STILL, 0.0501), 2000.0)
    inputs = {**INPUTS, "d_prev": 0.0, "d_t": 0.0, "angle_prev": 0.0, "angle_t": 0.0}
    total, terms = composite_reward(CFG, **{**inputs, "d_o": 0.04})
    close(terms["R_suc"], 0.0)
    close(terms["R_o"], -100.0)
    others = sum(float(terms[k]) for k in ("R_a", "R_s", "R_t", "R_l", "R_v"))
    close(total, others - 100.0)


def test_reached_flags_match_success():
    above = np.nextafter(np.float32(0.01), np.float32(1))
    d_t = jnp.array([0.0, 0.01, above, 0.01, 0.5])
    angle = jnp.array([0.0, 0.01, 0.0, above, 0.0])
    pos, pose = reached_flags(CFG, d_t, angle)
    np.testing.assert_array_equal(np.asarray(pos), [True, True, False, True, False])
    np.testing.assert_array_equal(np.asarray(pose), [True, True, True, False, True])
    success = success_reward_term(CFG, d_t, angle, jnp.zeros((5, 6)), FAR) == 2000.0
    np.testing.assert_array_equal(np.asarray(success), np.asarray(pos & pose))


def test_arrival_speed_tolerance_gates_success_only_when_finite():
    fast = jnp.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])  # one joint at 3 rad/s
    # The paper's eq. 17 (v_T = inf): reaching at full speed counts.
    assert bool(arrived_flag(CFG, fast)) and arrived_flag(CFG, jnp.zeros((4, 6))).shape == (4,)
    close(success_reward_term(CFG, 0.0, 0.0, fast, FAR), 2000.0)
    stop = RewardConfig(v_T=0.1)
    slow = jnp.array([0.1, -0.1, 0.0, 0.05, 0.0, 0.0])  # at v_T exactly: inclusive
    np.testing.assert_array_equal(
        np.asarray(arrived_flag(stop, jnp.stack([fast, slow]))), [False, True]
    )
    close(success_reward_term(stop, 0.0, 0.0, fast, FAR), 0.0)
    close(success_reward_term(stop, 0.0, 0.0, slow, FAR), 2000.0)
    with pytest.raises(ValueError, match="v_T must be > 0"):
        RewardConfig(v_T=0.0)


# --- arrival speed (td3x's R_v) --------------------------------------------------------------


def test_arrival_speed_reward_hand_values():
    cfg = RewardConfig(w_v=2.0, d_v=0.2)
    # sum QDOT^2 = 1 + 0.25 + 9 + 0 + 0.04 + 0 = 10.29
    close(arrival_speed_reward(cfg, 0.0, QDOT), -2.0 * 10.29)  # at the target: full weight
    close(arrival_speed_reward(cfg, 0.05, QDOT), -2.0 * 0.75 * 10.29)  # 1 - 0.05 / 0.2 = 0.75
    close(arrival_speed_reward(cfg, 0.2, QDOT), 0.0)  # at d_v and beyond: nothing
    close(arrival_speed_reward(cfg, 0.5, QDOT), 0.0)
    close(arrival_speed_reward(cfg, 0.0, STILL), 0.0)  # at rest on the target: nothing
    close(arrival_speed_reward(CFG, 0.0, QDOT), 0.0)  # the paper's reward: off
    batch = arrival_speed_reward(cfg, jnp.array([0.0, 0.1]), jnp.stack([QDOT, QDOT]))
    close(batch, [-20.58, -10.29])
    for field, value in (("w_v", -1.0), ("d_v", 0.0)):
        with pytest.raises(ValueError, match=f"RewardConfig.{field}"):
            RewardConfig(**{field: value})


# --- composite (eq. 9) ----------------------------------------------------------------------

# One transition with every term known by hand:
#   R_a   = 36        (d 0.30 -> 0.25, angle 0.5 -> 0.4, alpha 0.8)
#   R_s   = -0.2177   (Q, QDOT, all joints)
#   R_t   = 1.125     (step 50)
#   R_l   = 0.125     (path 1.5 m)
#   R_o   = -2.5      (d_o 0.10, proximity)
#   R_suc = 0
#   total = 36 - 0.2177 + 1.125 + 0.125 - 2.5 = 34.5323
INPUTS = {
    "d_prev": 0.30,
    "d_t": 0.25,
    "angle_prev": 0.5,
    "angle_t": 0.4,
    "q": Q,
    "qdot": QDOT,
    "step": 50,
    "path_length": 1.5,
    "d_o": 0.10,
}
EXPECTED_TERMS = {
    "R_a": 36.0,
    "R_s": -0.2177,
    "R_t": 1.125,
    "R_l": 0.125,
    "R_o": -2.5,
    "R_suc": 0.0,
    "R_v": 0.0,
}
EXPECTED_TOTAL = 34.5323


def test_composite_hand_values():
    total, terms = composite_reward(CFG, **INPUTS)
    assert tuple(terms) == TERMS == ("R_a", "R_s", "R_t", "R_l", "R_o", "R_suc", "R_v")
    for name, value in EXPECTED_TERMS.items():
        close(terms[name], value, atol=1e-3)
    close(total, EXPECTED_TOTAL, atol=1e-3)
    assert total.dtype == jnp.float32
    assert all(t.dtype == jnp.float32 for t in terms.values())


def test_composite_success_step():
    # at the target: alpha(0.01) = 0.8 * (0.2 + 0.8 * 0.05) = 0.192
    # R_a = 600 * [0.192 * (0.02 - 0.01) + 0.808 * (0.02 - 0.01)] = 600 * 0.01 = 6
    # R_s = 0 (zero joints), R_t = 2 * (100/200)^2 = 0.5, R_l = 0.5 * (2/3)^2 = 0.222222
    # R_o = 0 (no obstacle), R_suc = 2000 -> total = 2006.722222
    zeros = jnp.zeros(6)
    total, terms = composite_reward(
        CFG,
        d_prev=0.02,
        d_t=0.01,
        angle_prev=0.02,
        angle_t=0.01,
        q=zeros,
        qdot=zeros,
        step=100,
        path_length=1.0,
        d_o=jnp.inf,
    )
    close(terms["R_a"], 6.0, atol=1e-3)
    close(terms["R_suc"], 2000.0)
    close(total, 2006.722222, atol=1e-3)
    # With R_v on (w_v = 1, d_v = 0.2) and one joint at 2 rad/s, 0.01 m out: nearness 0.95, so
    # R_v = -1 * 0.95 * 4 = -3.8 and R_suc stays (v_T = inf).
    moving = zeros.at[0].set(2.0)
    cfg = CFG.replace(w_v=1.0)
    _, fast = composite_reward(
        cfg, d_prev=0.02, d_t=0.01, angle_prev=0.02, angle_t=0.01, q=zeros, qdot=moving,
        step=100, path_length=1.0, d_o=jnp.inf,
    )  # fmt: skip
    close(fast["R_v"], -3.8)
    close(fast["R_suc"], 2000.0)


@pytest.mark.parametrize("form", ["proximity", "literal"])
def test_composite_finite_without_obstacles(form):
    cfg = CFG.replace(obstacle_form=form)
    total, terms = composite_reward(cfg, **{**INPUTS, "d_o": jnp.inf})
    assert np.isfinite(np.asarray(total))
    assert all(np.isfinite(np.asarray(t)) for t in terms.values())
    close(terms["R_o"], 0.0 if form == "proximity" else -50.0)


def test_composite_batch_shapes_and_jit():
    batch = (4, 3)
    batched = {
        name: jnp.broadcast_to(jnp.asarray(value), batch + jnp.shape(value))
        for name, value in INPUTS.items()
    }
    total, terms = jax.jit(composite_reward)(CFG, **batched)
    assert total.shape == batch
    for name, value in EXPECTED_TERMS.items():
        assert terms[name].shape == batch
        close(terms[name], np.full(batch, value), atol=1e-3)
    close(total, np.full(batch, EXPECTED_TOTAL), atol=1e-3)
    close(total, sum(terms.values()), atol=0)


def test_composite_broadcasts_scalar_inputs_to_batch():
    # step and d_o stay scalar while the rest is batched: every term still has the batch shape.
    batched = {**INPUTS, "d_t": jnp.full((4, 3), 0.25), "q": jnp.broadcast_to(Q, (4, 3, 6))}
    total, terms = composite_reward(CFG, **batched)
    assert total.shape == (4, 3)
    assert all(t.shape == (4, 3) for t in terms.values())
    close(terms["R_t"], np.full((4, 3), 1.125))


# --- config as a pytree ---------------------------------------------------------------------


def test_config_is_a_pytree_that_round_trips():
    same = jax.tree_util.tree_map(lambda x: x, CFG)
    assert same == CFG
    literal = CFG.replace(obstacle_form="literal", smoothness_joints="paper")
    leaves, treedef = jax.tree_util.tree_flatten(literal)
    assert len(leaves) == 19  # float fields only; the three static fields live in the treedef
    rebuilt = jax.tree_util.tree_unflatten(treedef, [object()] * len(leaves))
    assert rebuilt.obstacle_form == "literal" and rebuilt.smoothness_joints == "paper"


def test_cfg_as_jit_argument_does_not_recompile_on_new_values():
    traces = []

    def reward_a(cfg, d_t):
        traces.append(1)
        return precision_reward(cfg, 0.30, d_t, 0.5, 0.4)

    jitted = jax.jit(reward_a)
    close(jitted(CFG, 0.25), 36.0, atol=1e-3)
    # w_a = 300: 300 * 0.06 = 18
    close(jitted(CFG.replace(w_a=300.0), 0.25), 18.0, atol=1e-3)
    assert len(traces) == 1


def test_vmap_over_stacked_configs():
    cfgs = [CFG, CFG.replace(w_a=300.0)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *cfgs)

    def total_and_r_a(cfg):
        total, terms = composite_reward(cfg, **INPUTS)
        return total, terms["R_a"]

    total, r_a = jax.jit(jax.vmap(total_and_r_a))(stacked)
    # R_a = w_a * 0.06: 600 -> 36, 300 -> 18; the other terms sum to 34.5323 - 36 = -1.4677
    close(r_a, [36.0, 18.0], atol=1e-3)
    close(total, [34.5323, 16.5323], atol=1e-3)


# --- validation -----------------------------------------------------------------------------


def test_invalid_form_strings_name_the_field():
    with pytest.raises(ValueError, match="smoothness_joints.*'all', 'paper'"):
        RewardConfig(smoothness_joints="first_three")
    with pytest.raises(ValueError, match="obstacle_form.*'proximity', 'literal'"):
        CFG.replace(obstacle_form="exponential")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("d_threshold", 0.0),
        ("rho", -1.0),
        ("alpha_initial", 1.5),
        ("r_W", 0.01),
        ("max_steps_one_episode", 0),
        ("max_steps_one_episode", 200.0),
    ],
)
def test_invalid_numeric_fields_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"RewardConfig.{field}"):
        RewardConfig(**{field: value})
