"""Tests of td3x.agent.networks and td3x.agent.td3: network shapes, the normalizer, TD3 losses and update.

RELIABILITY.md item 11 (clipped target noise, min of the twin critics, actor and targets untouched
on non-delayed steps, Polyak with tau), importance weights, no retracing, vmapped hyperparameters,
and three probe problems with analytic Q values.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from td3x.agent.networks import (
    ACTIVATIONS,
    init_normalizer,
    make_networks,
    normalize,
    update_normalizer,
)
from td3x.agent.td3 import (
    TD3Hparams,
    Transition,
    actor_loss,
    critic_loss,
    default_hparams,
    init_td3_state,
    smoothed_target_action,
    td_target,
    update,
    validate_hparams,
)

OBS, ACT, B = 3, 2, 16

jit_update = jax.jit(update, static_argnames=("networks", "policy_delay"))
"""One jitted update shared by the tests (same shapes, so each policy_delay compiles once)."""


def leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True))


def leaves_all_differ(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return all(not np.array_equal(x, y) for x, y in zip(la, lb, strict=True))


@pytest.fixture(scope="module")
def nets():
    return make_networks(OBS, ACT, (16, 16), (16, 16))


@pytest.fixture(scope="module")
def state0(nets):
    return jax.jit(init_td3_state, static_argnums=0)(nets, jax.random.key(0))


@pytest.fixture(scope="module")
def batch():
    k_obs, k_act, k_rew, k_next = jax.random.split(jax.random.key(1), 4)
    return Transition(
        obs=jax.random.normal(k_obs, (B, OBS)),
        action=jax.random.uniform(k_act, (B, ACT), minval=-1.0, maxval=1.0),
        reward=jax.random.normal(k_rew, (B,)),
        next_obs=jax.random.normal(k_next, (B, OBS)),
        discount=jnp.ones((B,)).at[::4].set(0.0),
    )


def constant_critics(critic_params, values):
    """Critic params whose critic i outputs values[i] everywhere (zero head kernel, set bias)."""
    head = critic_params["params"]["q_head"]
    new_head = {
        "kernel": jnp.zeros_like(head["kernel"]),
        "bias": jnp.asarray(values, jnp.float32).reshape(head["bias"].shape),
    }
    return {"params": {**critic_params["params"], "q_head": new_head}}


# --- networks ---


def test_unknown_activation_lists_names():
    with pytest.raises(ValueError, match="relu") as err:
        make_networks(OBS, ACT, (8,), (8,), "swish")
    assert all(name in str(err.value) for name in ACTIVATIONS)


def test_bad_sizes_name_the_argument():
    with pytest.raises(ValueError, match="obs_size"):
        make_networks(0, ACT)
    with pytest.raises(ValueError, match="critic_hidden"):
        make_networks(OBS, ACT, (8,), (8, 0))


def test_networks_are_static_and_hashable(nets):
    twin = make_networks(OBS, ACT, (16, 16), (16, 16))
    assert twin == nets and hash(twin) == hash(nets)
    assert jax.tree.leaves(nets) == [nets]  # not a pytree: a single opaque leaf


def test_bf16_matmuls_stay_close_to_float32_with_float32_params(batch):
    f32 = make_networks(OBS, ACT, (64, 64), (64, 64))
    bf16 = make_networks(OBS, ACT, (64, 64), (64, 64), matmul_dtype="bfloat16")
    params = f32.init(jax.random.key(5))
    bf16_params = bf16.init(jax.random.key(5))
    assert jax.tree.structure(params) == jax.tree.structure(bf16_params)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(bf16_params), strict=True):
        assert b.dtype == jnp.float32
        np.testing.assert_array_equal(a, b)  # the same initialization
    action, bf16_action = (n.policy(params.actor, batch.obs) for n in (f32, bf16))
    q, bf16_q = (n.q_values(params.critic, batch.obs, batch.action) for n in (f32, bf16))
    assert bf16_action.dtype == jnp.float32 and bf16_q.dtype == jnp.float32
    # bfloat16 keeps 8 significant bits: relative rounding 2^-9 per operand.
    np.testing.assert_allclose(bf16_action, action, atol=2e-2)
    np.testing.assert_allclose(bf16_q, q, atol=2e-2 * float(jnp.max(jnp.abs(q))) + 1e-3)
    assert not np.array_equal(bf16_q, q)  # the bfloat16 path really ran
    state = init_td3_state(bf16, jax.random.key(5))
    h = default_hparams(actor_lr=1e-3, critic_lr=1e-3)
    new, metrics, _ = jit_update(bf16, h, state, batch, jnp.ones(B), jax.random.key(6), 1)
    for leaf in jax.tree.leaves((new.actor_params, new.critic_params, new.critic_opt_state)):
        assert leaf.dtype == jnp.float32 or leaf.dtype == jnp.int32
    ref, ref_metrics, _ = jit_update(
        f32, h, init_td3_state(f32, jax.random.key(5)), batch, jnp.ones(B), jax.random.key(6), 1
    )
    np.testing.assert_allclose(metrics["critic_loss"], ref_metrics["critic_loss"], rtol=5e-2)


def test_unknown_matmul_dtype_is_refused():
    with pytest.raises(ValueError, match="matmul_dtype"):
        make_networks(OBS, ACT, matmul_dtype="float16")


def test_twin_critics_stacked_and_distinct(nets, state0, batch):
    kernels = state0.critic_params["params"]["q_head"]["kernel"]
    assert kernels.shape == (2, 16, 1)
    assert not np.array_equal(kernels[0], kernels[1])
    q = nets.q_values(state0.critic_params, batch.obs, batch.action)
    assert q.shape == (2, B)
    q0 = nets.critic.apply(
        jax.tree.map(lambda x: x[0], state0.critic_params), batch.obs, batch.action
    )
    np.testing.assert_allclose(q[0], q0, rtol=1e-6)


def test_actor_output_in_box(nets, state0):
    huge = 1e4 * jax.random.normal(jax.random.key(2), (64, OBS))
    action = nets.policy(state0.actor_params, huge)
    assert action.shape == (64, ACT)
    assert float(jnp.max(jnp.abs(action))) <= 1.0
    assert float(jnp.max(jnp.abs(action))) > 0.99  # saturated by tanh, not by a clip at 0


# --- observation normalizer ---


def test_normalizer_matches_numpy_over_batches():
    rng = np.random.default_rng(0)
    loc, scale = np.array([100.0, -5.0, 0.0]), np.array([0.1, 2.0, 1.0])
    chunks = [(loc + scale * rng.standard_normal((n, 3))).astype(np.float32) for n in (7, 50, 300)]
    norm = init_normalizer(3)
    step = jax.jit(update_normalizer)
    for chunk in chunks:
        norm = step(norm, jnp.asarray(chunk))
    data = np.concatenate(chunks).astype(np.float64)
    np.testing.assert_allclose(norm.mean, data.mean(0), rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(norm.var, data.var(0), rtol=1e-3)
    assert float(norm.count) == 357.0
    assert norm.mean.dtype == jnp.float32 and norm.var.dtype == jnp.float32


def test_normalizer_leading_axes_and_mask():
    rng = np.random.default_rng(1)
    obs = rng.standard_normal((4, 5, 2)).astype(np.float32)
    mask = np.ones((4, 5), bool)
    mask[1, 2] = False
    poisoned = obs.copy()
    poisoned[1, 2] = np.nan
    norm = update_normalizer(init_normalizer(2), jnp.asarray(poisoned), jnp.asarray(mask))
    kept = obs[mask].astype(np.float64)
    np.testing.assert_allclose(norm.mean, kept.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(norm.var, kept.var(0), rtol=1e-5)
    assert float(norm.count) == 19.0
    empty = update_normalizer(norm, jnp.asarray(poisoned), jnp.zeros((4, 5), bool))
    assert leaves_equal(empty, norm)


def test_normalize_hand_values():
    fresh = init_normalizer(2)
    np.testing.assert_allclose(normalize(fresh, jnp.array([0.5, -2.0])), [0.5, -2.0], rtol=1e-6)
    norm = fresh.replace(mean=jnp.array([1.0, 0.0]), var=jnp.array([4.0, 1.0]))
    np.testing.assert_allclose(normalize(norm, jnp.array([5.0, 1e6])), [2.0, 10.0], rtol=1e-6)
    np.testing.assert_allclose(normalize(norm, jnp.array([1.0, -50.0]), clip=3.0), [0.0, -3.0])


# --- hyperparameters ---


def test_default_hparams_are_float32_scalars():
    h = default_hparams(actor_lr=1e-3)
    assert all(leaf.dtype == jnp.float32 and leaf.shape == () for leaf in jax.tree.leaves(h))
    assert float(h.actor_lr) == pytest.approx(1e-3)
    assert float(h.critic_lr) == pytest.approx(3e-4)
    assert (float(h.gamma), float(h.tau)) == pytest.approx((0.99, 0.005))
    assert (float(h.target_noise), float(h.target_noise_clip)) == pytest.approx((0.2, 0.5))
    assert float(h.weight_decay) == 0.0
    validate_hparams(h)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("actor_lr", -1e-4),
        ("critic_lr", -1.0),
        ("gamma", 1.5),
        ("gamma", -0.1),
        ("tau", 0.0),
        ("tau", 1.01),
        ("target_noise", -0.2),
        ("target_noise_clip", -0.5),
        ("weight_decay", -1e-3),
        ("actor_lr", float("nan")),
    ],
)
def test_validate_hparams_names_field(field, value):
    with pytest.raises(ValueError, match=f"TD3Hparams.{field} "):
        validate_hparams(default_hparams(**{field: value}))


def test_validate_hparams_checks_whole_population():
    good, bad = default_hparams(), default_hparams(gamma=2.0)
    population = jax.tree.map(lambda *x: jnp.stack(x), good, bad)
    with pytest.raises(ValueError, match="gamma"):
        validate_hparams(population)
    validate_hparams(jax.tree.map(lambda *x: jnp.stack(x), good, good))


# --- target policy smoothing and the TD target ---


def test_target_noise_is_clipped(nets, state0, batch):
    pi = nets.policy(state0.target_actor_params, batch.next_obs)
    smoothed = smoothed_target_action(
        nets, state0.target_actor_params, batch.next_obs, jax.random.key(5), 1e3, 0.5
    )
    deviation = np.abs(np.asarray(smoothed - pi))
    assert deviation.max() <= 0.5 + 1e-6
    assert deviation.mean() > 0.45  # the huge noise is really applied, then clipped to +-0.5
    assert float(jnp.max(jnp.abs(smoothed))) <= 1.0
    no_noise = smoothed_target_action(
        nets, state0.target_actor_params, batch.next_obs, jax.random.key(5), 0.0, 0.5
    )
    np.testing.assert_array_equal(no_noise, pi)


def test_target_uses_min_of_twin_target_critics(nets, state0, batch):
    state = state0.replace(
        target_critic_params=constant_critics(state0.target_critic_params, [5, -3])
    )
    h = default_hparams(gamma=0.9)
    y = td_target(nets, h, state, batch, jax.random.key(6))
    np.testing.assert_allclose(y, batch.reward + 0.9 * batch.discount * -3.0, rtol=1e-6, atol=1e-6)
    swapped = state0.replace(
        target_critic_params=constant_critics(state0.target_critic_params, [-2, 7])
    )
    y = td_target(nets, h, swapped, batch, jax.random.key(6))
    np.testing.assert_allclose(y, batch.reward + 0.9 * batch.discount * -2.0, rtol=1e-6, atol=1e-6)


def test_discount_zero_cuts_bootstrap_even_from_nan(nets, state0, batch):
    state = state0.replace(
        target_critic_params=constant_critics(state0.target_critic_params, [4, 4])
    )
    terminal = batch.replace(discount=jnp.zeros((B,)), next_obs=jnp.full((B, OBS), jnp.nan))
    y = td_target(nets, default_hparams(), state, terminal, jax.random.key(7))
    np.testing.assert_array_equal(y, terminal.reward)
    (_, _), grads = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params,
        nets,
        default_hparams(),
        state,
        terminal,
        jnp.ones(B),
        jax.random.key(7),
    )
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
    half = batch.replace(discount=jnp.full((B,), 0.5))
    y = td_target(nets, default_hparams(gamma=0.9), state, half, jax.random.key(7))
    np.testing.assert_allclose(y, batch.reward + 0.9 * 0.5 * 4.0, rtol=1e-6)


# --- critic and actor losses ---


def test_critic_loss_hand_value_and_td_error(nets, state0, batch):
    h = default_hparams()
    key = jax.random.key(8)
    loss, aux = critic_loss(state0.critic_params, nets, h, state0, batch, jnp.ones(B), key)
    y = np.asarray(td_target(nets, h, state0, batch, key))
    q = np.asarray(nets.q_values(state0.critic_params, batch.obs, batch.action))
    assert float(loss) == pytest.approx(np.mean(np.sum((q - y) ** 2, axis=0)), rel=1e-5)
    np.testing.assert_allclose(aux.td_error, np.abs(q - y).mean(0), rtol=1e-5)
    assert float(aux.q_mean) == pytest.approx(q.mean(), rel=1e-5, abs=1e-7)
    one_hot = jnp.zeros(B).at[3].set(1.0)
    loss3, _ = critic_loss(state0.critic_params, nets, h, state0, batch, one_hot, key)
    assert float(loss3) == pytest.approx(np.sum((q[:, 3] - y[3]) ** 2) / B, rel=1e-5)


def test_importance_weights_scale_loss_and_zero_gives_zero_gradient(nets, state0, batch):
    h, key = default_hparams(), jax.random.key(9)

    def loss_and_grad(w):
        return jax.value_and_grad(critic_loss, has_aux=True)(
            state0.critic_params, nets, h, state0, batch, w, key
        )

    (loss1, _), _ = loss_and_grad(jnp.ones(B))
    (loss2, _), _ = loss_and_grad(jnp.full((B,), 2.0))
    assert float(loss2) == pytest.approx(2.0 * float(loss1), rel=1e-6)
    (loss0, aux0), grads0 = loss_and_grad(jnp.zeros(B))
    assert float(loss0) == 0.0
    assert all(np.all(np.asarray(g) == 0.0) for g in jax.tree.leaves(grads0))
    assert float(jnp.sum(aux0.td_error)) > 0.0  # priorities do not depend on the weights


def test_actor_loss_uses_first_critic(nets, state0, batch):
    zero_heads = constant_critics(state0.critic_params, [0.0, 0.0])
    first_only = jax.tree.map(lambda z, p: z.at[0].set(p[0]), zero_heads, state0.critic_params)
    second_only = jax.tree.map(lambda z, p: z.at[1].set(p[1]), zero_heads, state0.critic_params)
    q1 = nets.critic.apply(
        jax.tree.map(lambda x: x[0], state0.critic_params),
        batch.obs,
        nets.policy(state0.actor_params, batch.obs),
    )
    got = actor_loss(state0.actor_params, nets, first_only, batch.obs)
    assert float(got) == pytest.approx(-float(jnp.mean(q1)), rel=1e-6)
    assert float(actor_loss(state0.actor_params, nets, second_only, batch.obs)) == 0.0


# --- the update step ---


def run_updates(nets, h, state, batch, n, policy_delay):
    history = []
    key = jax.random.key(10)
    for _ in range(n):
        key, k_update = jax.random.split(key)
        new_state, metrics, _ = jit_update(
            nets, h, state, batch, jnp.ones(B), k_update, policy_delay
        )
        history.append((state, new_state, metrics))
        state = new_state
    return history


def test_delayed_actor_and_target_updates(nets, state0, batch):
    h = default_hparams(actor_lr=1e-3, critic_lr=1e-3, tau=0.1)
    history = run_updates(nets, h, state0, batch, n=6, policy_delay=3)
    for n, (old, new, metrics) in enumerate(history, start=1):
        assert int(new.update_step) == n
        assert leaves_all_differ(new.critic_params, old.critic_params)
        if n % 3:
            assert leaves_equal(new.actor_params, old.actor_params)
            assert leaves_equal(new.actor_opt_state, old.actor_opt_state)
            assert leaves_equal(new.target_actor_params, old.target_actor_params)
            assert leaves_equal(new.target_critic_params, old.target_critic_params)
            assert float(metrics["actor_loss"]) == float(old.last_actor_loss)
        else:
            assert leaves_all_differ(new.actor_params, old.actor_params)
            assert leaves_all_differ(new.target_actor_params, old.target_actor_params)
            assert leaves_all_differ(new.target_critic_params, old.target_critic_params)
            assert not leaves_equal(new.actor_opt_state, old.actor_opt_state)
            expected_actor = jax.tree.map(
                lambda o, t: 0.1 * o + 0.9 * t, new.actor_params, old.target_actor_params
            )
            expected_critic = jax.tree.map(
                lambda o, t: 0.1 * o + 0.9 * t, new.critic_params, old.target_critic_params
            )
            for got, want in zip(
                jax.tree.leaves((new.target_actor_params, new.target_critic_params)),
                jax.tree.leaves((expected_actor, expected_critic)),
                strict=True,
            ):
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
            expected_loss = actor_loss(old.actor_params, nets, new.critic_params, batch.obs)
            assert float(metrics["actor_loss"]) == pytest.approx(float(expected_loss), rel=1e-5)
        assert set(metrics) == {"critic_loss", "actor_loss", "q_mean"}


def test_policy_delay_one_updates_actor_every_step(nets, state0, batch):
    history = run_updates(nets, default_hparams(), state0, batch, n=2, policy_delay=1)
    for old, new, _ in history:
        assert leaves_all_differ(new.actor_params, old.actor_params)


def test_static_actor_step_overrides_the_traced_delay(nets, state0, batch):
    h, key = default_hparams(), jax.random.key(14)
    step = jax.jit(update, static_argnames=("networks", "policy_delay", "actor_step"))
    # update_step 0 -> 1 with policy_delay 1 would be a delayed step; False skips it.
    skipped, _, _ = step(nets, h, state0, batch, jnp.ones(B), key, 1, False)
    assert leaves_equal(skipped.actor_params, state0.actor_params)
    assert leaves_equal(skipped.target_critic_params, state0.target_critic_params)
    traced, _, _ = step(nets, h, state0, batch, jnp.ones(B), key, 1)
    assert leaves_equal(skipped.critic_params, traced.critic_params)
    # With policy_delay 2 step 1 is not delayed; True runs the actor and targets anyway.
    forced, _, _ = step(nets, h, state0, batch, jnp.ones(B), key, 2, True)
    assert leaves_all_differ(forced.actor_params, state0.actor_params)
    assert leaves_all_differ(forced.target_actor_params, state0.target_actor_params)
    for got, want in zip(
        jax.tree.leaves(forced.actor_params), jax.tree.leaves(traced.actor_params), strict=True
    ):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)


def test_each_learning_rate_drives_its_own_network(nets, state0, batch):
    key = jax.random.key(13)
    frozen_actor, _, _ = jit_update(
        nets, default_hparams(actor_lr=0.0), state0, batch, jnp.ones(B), key, 1
    )
    assert leaves_equal(frozen_actor.actor_params, state0.actor_params)
    assert leaves_all_differ(frozen_actor.critic_params, state0.critic_params)
    frozen_critic, _, _ = jit_update(
        nets, default_hparams(critic_lr=0.0), state0, batch, jnp.ones(B), key, 1
    )
    assert leaves_equal(frozen_critic.critic_params, state0.critic_params)
    assert leaves_all_differ(frozen_critic.actor_params, state0.actor_params)


@pytest.mark.parametrize("bad", [0, -1, 2.0, True])
def test_policy_delay_validated(nets, state0, batch, bad):
    with pytest.raises(ValueError, match="policy_delay"):
        update(nets, default_hparams(), state0, batch, jnp.ones(B), jax.random.key(0), bad)


def test_decoupled_weight_decay(nets, state0, batch):
    # Zero weights give zero gradients, so Adam's step is 0 and only the decay acts on the critic.
    h = default_hparams(critic_lr=0.1, weight_decay=0.5)
    new, _, _ = jit_update(nets, h, state0, batch, jnp.zeros(B), jax.random.key(0), 3)
    for got, old in zip(
        jax.tree.leaves(new.critic_params), jax.tree.leaves(state0.critic_params), strict=True
    ):
        np.testing.assert_allclose(got, old * (1.0 - 0.1 * 0.5), rtol=1e-6)


def test_update_compiles_once(nets, state0, batch):
    traces = 0

    def counted(networks, hparams, state, key, policy_delay):
        nonlocal traces
        traces += 1
        return update(networks, hparams, state, batch, jnp.ones(B), key, policy_delay)

    step = jax.jit(counted, static_argnames=("networks", "policy_delay"))
    state, key = state0, jax.random.key(11)
    for i in range(8):
        key, k_update = jax.random.split(key)
        networks = make_networks(OBS, ACT, (16, 16), (16, 16))  # equal, not identical
        h = default_hparams(actor_lr=1e-4 * (i + 1), tau=0.01 * (i + 1))
        state, metrics, td_error = step(networks, h, state, k_update, 2)
    assert traces == 1
    assert int(state.update_step) == 8 and state.update_step.dtype == jnp.int32
    assert td_error.shape == (B,) and np.isfinite(float(metrics["critic_loss"]))


def test_vmap_over_hparams_equals_separate_runs(nets, state0, batch):
    keys = jax.random.split(jax.random.key(12), 3)  # policy_delay 3: step 3 updates the actor

    def train(h):
        def body(state, key):
            state, metrics, _ = update(nets, h, state, batch, jnp.ones(B), key, 3)
            return state, metrics["critic_loss"]

        return jax.lax.scan(body, state0, keys)

    fast = default_hparams(actor_lr=1e-3, critic_lr=1e-3)
    slow = default_hparams(actor_lr=1e-5, critic_lr=3e-5, tau=0.02)
    population = jax.tree.map(lambda *x: jnp.stack(x), fast, slow)
    batched_state, batched_losses = jax.jit(jax.vmap(train))(population)
    for i, h in enumerate((fast, slow)):
        state, losses = state0, []
        for key in keys:
            state, metrics, _ = jit_update(nets, h, state, batch, jnp.ones(B), key, 3)
            losses.append(metrics["critic_loss"])
        np.testing.assert_allclose(batched_losses[i], losses, rtol=1e-5, atol=1e-7)
        member = jax.tree.map(lambda x, i=i: x[i], batched_state)
        for got, want in zip(jax.tree.leaves(member), jax.tree.leaves(state), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    kernels = batched_state.actor_params["params"]["action_head"]["kernel"]
    assert not np.allclose(kernels[0], kernels[1])


# --- probe problems with analytic answers (full-batch updates, lax.scan) ---
# All three share one network shape, step count and batch size (and strong float32 dtypes), so one
# compiled `train_probe` serves them all. elu (smooth) rather than relu keeps the critic's argmax in probe (c) off the
# kinks a piecewise-linear critic puts near the optimum.

PROBE_BATCH, PROBE_STEPS = 128, 2000
PROBE_NETS = make_networks(2, 1, (32, 32), (32, 32), "elu")
PROBE_ACTIONS = jnp.linspace(-1.0, 1.0, PROBE_BATCH)[:, None]
"""Actions of every probe batch: an even grid over the action box [-1, 1]."""


@jax.jit
def train_probe(batch):
    """PROBE_STEPS TD3 updates (policy_delay 2) on one fixed batch; returns the final state."""
    h = default_hparams(actor_lr=1e-3, critic_lr=1e-3, tau=0.05, gamma=0.9)

    def body(state, key):
        state, _, _ = update(PROBE_NETS, h, state, batch, jnp.ones(PROBE_BATCH), key, 2)
        return state, None

    keys = jax.random.split(jax.random.key(100), PROBE_STEPS)
    return jax.lax.scan(body, init_td3_state(PROBE_NETS, jax.random.key(0)), keys)[0]


def test_probe_constant_reward_one_step():
    # One observation, r = 1, discount 0: Q(s, a) = 1 for every action.
    obs = jnp.tile(jnp.array([0.5, -0.5]), (PROBE_BATCH, 1))
    batch = Transition(
        obs=obs,
        action=PROBE_ACTIONS,
        reward=jnp.ones(PROBE_BATCH),
        next_obs=obs,
        discount=jnp.zeros(PROBE_BATCH),
    )
    state = train_probe(batch)
    held_out = jax.random.uniform(jax.random.key(21), (PROBE_BATCH, 1), minval=-1.0, maxval=1.0)
    q = PROBE_NETS.q_values(state.critic_params, obs, held_out)
    assert float(jnp.max(jnp.abs(q - 1.0))) < 0.05


def test_probe_two_step_chain():
    # A -> B with r = 0, B -> terminal with r = 1, gamma = 0.9: Q(A, .) = 0.9, Q(B, .) = 1.
    s_a, s_b, s_end = jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0]), jnp.array([0.0, 0.0])
    is_a = jnp.arange(PROBE_BATCH) % 2 == 0
    batch = Transition(
        obs=jnp.where(is_a[:, None], s_a, s_b),
        action=PROBE_ACTIONS,
        reward=jnp.where(is_a, 0.0, 1.0).astype(jnp.float32),
        next_obs=jnp.where(is_a[:, None], s_b, s_end),
        discount=jnp.where(is_a, 1.0, 0.0).astype(jnp.float32),
    )
    state = train_probe(batch)
    grid = jnp.linspace(-1.0, 1.0, 9)[:, None]
    q_a = PROBE_NETS.q_values(state.critic_params, jnp.tile(s_a, (9, 1)), grid)
    q_b = PROBE_NETS.q_values(state.critic_params, jnp.tile(s_b, (9, 1)), grid)
    assert float(jnp.max(jnp.abs(q_a - 0.9))) < 0.05
    assert float(jnp.max(jnp.abs(q_b - 1.0))) < 0.05


def test_probe_action_dependent_reward_actor_finds_optimum():
    # r = -(a - 0.3)^2, one step: the optimal action is 0.3.
    obs = jnp.ones((PROBE_BATCH, 2))
    batch = Transition(
        obs=obs,
        action=PROBE_ACTIONS,
        reward=-jnp.square(PROBE_ACTIONS[:, 0] - 0.3),
        next_obs=obs,
        discount=jnp.zeros(PROBE_BATCH),
    )
    state = train_probe(batch)
    assert float(PROBE_NETS.policy(state.actor_params, jnp.ones(2))[0]) == pytest.approx(
        0.3, abs=0.05
    )


def test_hparams_dataclass_defaults_match_default_hparams():
    assert leaves_equal(
        jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), TD3Hparams()), default_hparams()
    )
