"""Unit tests for td3x.agent.replay: masked ring insert, uniform and PER sampling against hand values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from td3x.agent import prioritized, replay, sum_tree
from td3x.agent.replay import BufferState

EXAMPLE = {"obs": jnp.zeros((2,)), "reward": jnp.zeros(())}


def rows(values, valid=None):
    """Transitions whose reward is `values` and obs = (value, -value); all valid by default."""
    values = jnp.asarray(values, jnp.float32)
    items = {"obs": jnp.stack([values, -values], axis=1), "reward": values}
    mask = jnp.ones(values.shape, bool) if valid is None else jnp.asarray(valid)
    return items, mask


def filled_buffer(capacity, values, tree_alpha=None):
    state = replay.init_buffer(capacity, EXAMPLE, tree_alpha)
    return replay.insert(state, *rows(values))


def per_buffer(tree_alpha=None):
    """Capacity 6 (two blocks of 4 in the two-level CDF), 4 filled slots with p = [1, 2, 3, 4]."""
    state = filled_buffer(6, [10.0, 11.0, 12.0, 13.0], tree_alpha)
    return replay.update_priorities(state, jnp.arange(4), jnp.array([0.9, -1.9, 2.9, 3.9]), 0.1)


def stack(*trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def unstack(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def assert_trees_equal(a, b):
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)), a, b)


def frequencies(indices, length):
    counts = np.bincount(np.asarray(indices).ravel(), minlength=length)
    return counts / counts.sum()


# --- PER against hand-computed values ---------------------------------------------------------


def test_per_frequencies_match_hand_probabilities():
    state = per_buffer()
    np.testing.assert_allclose(state.priorities, [1.0, 2.0, 3.0, 4.0, 0.0, 0.0], rtol=1e-6)
    keys = jax.random.split(jax.random.key(0), 50_000)
    draw = jax.jit(
        jax.vmap(
            lambda k, a: replay.sample_prioritized(state, k, 4, a, 1.0).indices, in_axes=(0, None)
        )
    )
    # alpha = 1: P = p / sum(p) = [1, 2, 3, 4] / 10.
    freq = frequencies(draw(keys, 1.0), 6)  # 200k draws
    np.testing.assert_allclose(freq, [0.1, 0.2, 0.3, 0.4, 0.0, 0.0], atol=0.005)
    # alpha = 0.5: P = sqrt(p) / (1 + 1.414214 + 1.732051 + 2) = sqrt(p) / 6.146264.
    freq = frequencies(draw(keys, 0.5), 6)
    np.testing.assert_allclose(freq, [0.162700, 0.230094, 0.281808, 0.325400, 0, 0], atol=0.005)
    # alpha = 0: uniform over the filled slots only.
    freq = frequencies(draw(keys, 0.0), 6)
    np.testing.assert_allclose(freq, [0.25, 0.25, 0.25, 0.25, 0.0, 0.0], atol=0.005)


def test_importance_weights_match_hand_formula():
    state = per_buffer()
    # alpha = 1, size N = 4: N * P = [0.4, 0.8, 1.2, 1.6]; w = (N P)^-beta / max over the batch.
    weights = replay.importance_weights(state, jnp.arange(4), 1.0, 1.0)
    np.testing.assert_allclose(weights, [1.0, 0.5, 1.0 / 3.0, 0.25], rtol=1e-6)
    weights = replay.importance_weights(state, jnp.arange(4), 1.0, 0.5)
    np.testing.assert_allclose(weights, [1.0, 0.7071068, 0.5773503, 0.5], rtol=1e-6)
    # The maximum is over the given batch: slot 1 (N P = 0.8) is the least likely of [3, 1, 1].
    weights = replay.importance_weights(state, jnp.array([3, 1, 1]), 1.0, 1.0)
    np.testing.assert_allclose(weights, [0.5, 1.0, 1.0], rtol=1e-6)
    # alpha = 0.5: P_0 / P_3 = 1 / sqrt(4), so w_3 = 0.5 at beta = 1 and 1/sqrt(2) at beta = 0.5.
    np.testing.assert_allclose(
        replay.importance_weights(state, jnp.array([0, 3]), 0.5, 1.0), [1.0, 0.5], rtol=1e-6
    )
    np.testing.assert_allclose(
        replay.importance_weights(state, jnp.array([0, 3]), 0.5, 0.5), [1.0, 0.7071068], rtol=1e-6
    )


def test_sampled_weights_and_items_match_their_indices():
    state = per_buffer()
    batch = replay.sample_prioritized(state, jax.random.key(3), 6, 0.6, 0.4)
    expected = replay.importance_weights(state, batch.indices, 0.6, 0.4)
    np.testing.assert_allclose(batch.weights, expected, rtol=1e-6)
    assert float(jnp.max(batch.weights)) == 1.0
    np.testing.assert_array_equal(batch.items["reward"], 10.0 + batch.indices)
    np.testing.assert_array_equal(batch.items["obs"][:, 1], -(10.0 + batch.indices))


def test_tiny_priorities_behind_a_huge_one_keep_their_probability():
    # One slot of mass 2^24 and 2^20 slots of mass 1. In one flat float32 CDF the running sum
    # sits at 2^24..2^24+2^20 where the spacing is 2: rounded half to even, the unit slots get
    # masses 0, 2, 2, 0, 0, 2, 2, ... (two residues mod 4 are never drawn). The two-level CDF
    # keeps each at 1 outside the heavy slot's block.
    capacity = (1 << 20) + 1
    priorities = jnp.ones((capacity,), jnp.float32).at[0].set(2.0**24)
    state = replay.init_buffer(capacity, jnp.zeros(()))
    state = state.replace(priorities=priorities, size=jnp.int32(capacity))
    indices = np.asarray(replay.sample_prioritized(state, jax.random.key(1), 200_000, 1.0, 1.0)[1])
    assert abs(np.mean(indices > 0) - 1.0 / 17.0) < 0.005  # 2^20 / (2^24 + 2^20)
    outside_heavy_block = indices[indices >= 2048]
    residues = np.bincount(outside_heavy_block % 4, minlength=4) / len(outside_heavy_block)
    np.testing.assert_allclose(residues, [0.25] * 4, atol=0.03)


def test_beta_schedule_anneals_linearly_to_one():
    schedule = jax.jit(prioritized.beta_schedule)
    values = [float(schedule(0.4, step, 100)) for step in (0, 50, 100, 250)]
    np.testing.assert_allclose(values, [0.4, 0.7, 1.0, 1.0], rtol=1e-6)
    assert float(prioritized.beta_schedule(0.4, 3, 0)) == pytest.approx(1.0)  # T < 1 counts as 1


# --- the sum tree: exact against the CDF sampler, no drift ------------------------------------


def test_sum_tree_hand_values_and_set_leaves_equals_build():
    tree = sum_tree.build(jnp.array([1.0, 2.0, 3.0, 4.0, 5.0]))  # P = 8, three padding leaves
    np.testing.assert_array_equal(tree[:8], [0, 15, 10, 5, 3, 7, 5, 0])
    np.testing.assert_array_equal(tree[8:], [1, 2, 3, 4, 5, 0, 0, 0])
    # Slot -1 and slot 8 (= P) are dropped; duplicates carry equal masses.
    new = sum_tree.set_leaves(
        tree, jnp.array([1, -1, 4, 8, 4]), jnp.array([0.5, 9.0, 2.0, 9.0, 2.0])
    )
    np.testing.assert_array_equal(new, sum_tree.build(jnp.array([1.0, 0.5, 3.0, 4.0, 2.0])))
    # Descending from the root with targets in [0, 10.5): slot boundaries at 1, 1.5, 4.5, 8.5.
    leaves = sum_tree.descend(
        new, jnp.ones(5, jnp.int32), jnp.array([0.0, 1.2, 4.4, 8.5, 10.49]), 3
    )
    np.testing.assert_array_equal(leaves - 8, [0, 1, 2, 4, 4])


def tree_cycles(state, key, alpha, n):
    """n cycles of insert (some rows invalid) -> tree draw -> priority update, in one scan."""

    def body(state, key):
        k_rows, k_valid, k_draw, k_td = jax.random.split(key, 4)
        items, _ = rows(jax.random.normal(k_rows, (96,)))
        state = replay.insert(state, items, jax.random.bernoulli(k_valid, 0.8, (96,)))
        batch = replay.sample_prioritized(state, k_draw, 64, alpha, 0.4)
        td = jax.random.normal(k_td, (64,)) * 3.0
        return replay.update_priorities(state, batch.indices, td, 1e-3), None

    return jax.lax.scan(body, state, jax.random.split(key, n))[0]


def test_tree_stays_bit_identical_to_a_rebuild_and_to_the_priorities():
    # 300 cycles of 96 inserts and 64 updates on a capacity that is not a power of two (1000:
    # wraps twenty times; duplicate indices in most batches).
    state = replay.init_buffer(1000, EXAMPLE, 0.7)
    state = jax.jit(tree_cycles, static_argnums=3)(state, jax.random.key(4), 0.7, 300)
    rebuilt = replay.with_tree_alpha(state, 0.7).mass_tree
    np.testing.assert_array_equal(state.mass_tree, rebuilt)
    masses = prioritized.sampling_masses(state.priorities, state.size, 0.7)
    np.testing.assert_array_equal(state.mass_tree[1024 : 1024 + 1000], masses)
    assert int(state.size) == 1000 and len(np.unique(np.asarray(state.priorities))) > 300


@pytest.mark.parametrize("alpha", [1.0, 0.5, 0.0])
def test_tree_frequencies_match_hand_probabilities(alpha):
    state = replay.with_tree_alpha(per_buffer(0.3), alpha)
    keys = jax.random.split(jax.random.key(0), 50_000)
    draw = jax.jit(jax.vmap(lambda k: replay.sample_prioritized(state, k, 4, 9.0, 1.0).indices))
    expected = {
        1.0: [0.1, 0.2, 0.3, 0.4],
        0.5: [0.162700, 0.230094, 0.281808, 0.325400],
        0.0: [0.25, 0.25, 0.25, 0.25],
    }[alpha]
    np.testing.assert_allclose(frequencies(draw(keys), 6), [*expected, 0, 0], atol=0.005)
    weights = replay.importance_weights(state, jnp.array([0, 3]), 9.0, 1.0)
    np.testing.assert_allclose(weights, [1.0, (expected[0] / expected[3])], rtol=1e-6)


def test_tree_draws_the_cdf_samplers_slots_with_the_same_key():
    capacity, size = 50_000, 43_210
    priorities = jax.random.exponential(jax.random.key(7), (capacity,)) + 1e-3
    priorities = jnp.where(jnp.arange(capacity) < size, priorities, 0.0)
    cdf = replay.init_buffer(capacity, EXAMPLE).replace(priorities=priorities, size=size)
    tree = replay.with_tree_alpha(replay.init_buffer(capacity, EXAMPLE, 0.0), 0.6)
    tree = replay.with_tree_alpha(tree.replace(priorities=priorities, size=size), 0.6)
    key = jax.random.key(8)
    a = replay.sample_prioritized(cdf, key, 20_000, 0.6, 0.4)
    b = replay.sample_prioritized(tree, key, 20_000, 0.0, 0.4)
    same = np.asarray(a.indices) == np.asarray(b.indices)
    assert same.mean() > 0.999 and np.asarray(b.indices).max() < size
    np.testing.assert_allclose(a.weights[same], b.weights[same], rtol=1e-5)


def test_tree_keeps_tiny_priorities_behind_a_huge_one():
    capacity = (1 << 20) + 1  # as the CDF's test: P = 2^21 leaves, blocks of 2048
    priorities = jnp.ones((capacity,), jnp.float32).at[0].set(2.0**24)
    state = replay.init_buffer(capacity, jnp.zeros(()), 1.0)
    state = replay.with_tree_alpha(state.replace(priorities=priorities, size=capacity), 1.0)
    indices = np.asarray(replay.sample_prioritized(state, jax.random.key(1), 200_000, 1.0, 1.0)[1])
    assert abs(np.mean(indices > 0) - 1.0 / 17.0) < 0.005
    outside_heavy_block = indices[indices >= 2048]
    residues = np.bincount(outside_heavy_block % 4, minlength=4) / len(outside_heavy_block)
    np.testing.assert_allclose(residues, [0.25] * 4, atol=0.03)


def test_tree_alpha_is_a_vmapped_leaf():
    # Two members with different alpha in one vmapped program, each equal to its own run.
    def run(alpha, key):
        state = replay.insert(replay.init_buffer(64, EXAMPLE, alpha), *rows(jnp.arange(40.0)))
        state = replay.update_priorities(state, jnp.arange(40), jnp.arange(40.0), 1e-2)
        return replay.sample_prioritized(state, key, 16, alpha, 0.5), state.mass_tree

    alphas, keys = jnp.array([0.0, 1.0]), jax.random.split(jax.random.key(9), 2)
    batched = jax.jit(jax.vmap(run))(alphas, keys)
    for i in range(2):
        assert_trees_equal(unstack(batched, i), jax.jit(run)(alphas[i], keys[i]))
    # Roots: alpha 0 counts the 40 filled slots; alpha 1 sums p = |delta| + 0.01 = 780.4.
    np.testing.assert_allclose(batched[1][:, 1], [40.0, 780.4], rtol=1e-6)


# --- insert, fill and priorities --------------------------------------------------------------


def test_unfilled_slots_are_never_sampled():
    state = filled_buffer(64, np.arange(10.0))
    state = replay.update_priorities(state, jnp.arange(10), jnp.arange(10.0), 1e-3)
    keys = jax.random.split(jax.random.key(0), 2_000)
    for per in (False, True):
        draw = jax.jit(jax.vmap(lambda k, p=per: replay.sample(state, k, 32, p, 0.6, 0.4).indices))
        indices = np.asarray(draw(keys))
        assert indices.min() >= 0 and indices.max() <= 9
        assert len(np.unique(indices)) == 10  # every filled slot is reachable
    batch = replay.sample_uniform(state, jax.random.key(5), 32)
    np.testing.assert_array_equal(batch.weights, np.ones(32))
    np.testing.assert_array_equal(batch.items["reward"], batch.indices.astype(np.float32))


def test_masked_insert_drops_invalid_rows_and_keeps_order():
    state = replay.init_buffer(8, EXAMPLE)
    state = replay.insert(state, *rows([10, 11, 12, 13, 14], [True, False, True, False, True]))
    np.testing.assert_array_equal(state.data["reward"], [10, 12, 14, 0, 0, 0, 0, 0])
    assert int(state.size) == 3 and int(state.insert_pos) == 3
    # A NaN row flagged valid is dropped as well (an inf is kept).
    state = replay.insert(state, *rows([20.0, np.nan, 21.0, np.inf]))
    np.testing.assert_array_equal(state.data["reward"], [10, 12, 14, 20, 21, np.inf, 0, 0])
    assert int(state.size) == 6 and int(state.insert_pos) == 6
    # All rows invalid: nothing changes.
    after = replay.insert(state, *rows([30, 31], [False, False]))
    assert_trees_equal(after, state)


def test_ring_wraps_around_overwriting_the_oldest():
    state = filled_buffer(4, [0, 1, 2])
    state = replay.insert(state, *rows([3, 4, 5]))
    np.testing.assert_array_equal(state.data["reward"], [4, 5, 2, 3])
    assert int(state.size) == 4 and int(state.insert_pos) == 2
    state = replay.insert(state, *rows([6, 7, 8], [True, False, True]))
    np.testing.assert_array_equal(state.data["reward"], [4, 5, 6, 8])
    assert int(state.size) == 4 and int(state.insert_pos) == 0


def test_update_priorities_and_new_rows_get_max_priority():
    state = filled_buffer(8, [0, 1, 2, 3])
    np.testing.assert_array_equal(state.priorities, [1, 1, 1, 1, 0, 0, 0, 0])  # initial max 1
    state = replay.update_priorities(state, jnp.array([0, 1]), jnp.array([0.5, -3.0]), 0.01)
    np.testing.assert_allclose(state.priorities[:4], [0.51, 3.01, 1.0, 1.0], rtol=1e-6)
    assert float(state.max_priority) == pytest.approx(3.01)
    state = replay.insert(state, *rows([4, 5]))
    np.testing.assert_allclose(state.priorities, [0.51, 3.01, 1, 1, 3.01, 3.01, 0, 0], rtol=1e-6)
    # Lower priorities never lower max_priority.
    state = replay.update_priorities(state, jnp.array([1]), jnp.array([0.0]), 0.01)
    assert float(state.priorities[1]) == pytest.approx(0.01)
    assert float(state.max_priority) == pytest.approx(3.01)


def test_update_priorities_duplicates_last_wins_and_non_finite_is_skipped():
    state = filled_buffer(8, [0, 1, 2, 3])
    update = jax.jit(replay.update_priorities)
    state = update(
        state, jnp.array([1, 2, 1, 3, 0]), jnp.array([5.0, 2.0, 0.25, np.nan, np.inf]), 0.0
    )
    np.testing.assert_array_equal(state.priorities[:4], [1.0, 0.25, 2.0, 1.0])
    assert float(state.max_priority) == 2.0  # the overwritten 5.0 was never stored
    # The last finite occurrence of a duplicate wins over a later NaN.
    state = update(state, jnp.array([2, 2]), jnp.array([4.0, np.nan]), 0.0)
    assert float(state.priorities[2]) == 4.0 and float(state.max_priority) == 4.0


# --- eager / jit / vmap, retracing, checkpointing ---------------------------------------------


def cycle(state, key, items, valid, alpha, beta):
    """insert -> PER sample -> priority update -> uniform sample, as the trainer chains them."""
    k_per, k_uniform = jax.random.split(key)
    state = replay.insert(state, items, valid)
    per = replay.sample(state, k_per, 4, True, alpha, beta)
    state = replay.update_priorities(state, per.indices, per.items["reward"] - 20.0, 1e-3)
    uniform = replay.sample(state, k_uniform, 4, False, alpha, beta)
    return state, per, uniform


def test_eager_jit_and_vmap_agree():
    buffers = [filled_buffer(8, [0, 1, 2, 3, 4]), filled_buffer(8, [9, 8, 7])]
    inputs = [
        (jax.random.key(1), *rows([20, 21, 22], [True, False, True]), 0.6, 0.4),
        (jax.random.key(2), *rows([30, 31, 32], [True, True, True]), 1.0, 1.0),
    ]
    eager = [cycle(b, *x) for b, x in zip(buffers, inputs, strict=True)]
    jitted = [jax.jit(cycle)(b, *x) for b, x in zip(buffers, inputs, strict=True)]
    stacked_inputs = [stack(*xs) for xs in zip(*inputs, strict=True)]
    vmapped = jax.jit(jax.vmap(cycle))(stack(*buffers), *stacked_inputs)
    for i in range(2):
        assert_trees_equal(eager[i], jitted[i])
        assert_trees_equal(eager[i], unstack(vmapped, i))
    assert not np.array_equal(eager[0][1].indices, eager[1][1].indices)


def test_insert_sample_and_update_compile_once():
    traces = {"insert": 0, "sample": 0, "update": 0}

    def counted_insert(state, items, valid):
        traces["insert"] += 1
        return replay.insert(state, items, valid)

    def counted_sample(state, key, alpha, beta):
        traces["sample"] += 1
        return replay.sample(state, key, 3, True, alpha, beta)

    def counted_update(state, indices, td, eps):
        traces["update"] += 1
        return replay.update_priorities(state, indices, td, eps)

    insert, sample, update = (
        jax.jit(counted_insert),
        jax.jit(counted_sample),
        jax.jit(counted_update),
    )
    state = replay.init_buffer(5, EXAMPLE)
    for step in range(4):
        state = insert(state, *rows([step, step + 0.5], [True, step % 2 == 0]))
        alpha, beta = jnp.float32(0.5 + 0.1 * step), prioritized.beta_schedule(0.4, step, 3)
        batch = sample(state, jax.random.key(step), alpha, beta)
        state = update(state, batch.indices, batch.items["reward"], jnp.float32(1e-3 * (step + 1)))
    assert traces == {"insert": 1, "sample": 1, "update": 1}
    assert int(state.size) == 5 and int(state.insert_pos) == 1  # 6 rows stored, capacity 5


def test_state_round_trips_through_orbax(tmp_path):
    ocp = pytest.importorskip("orbax.checkpoint")
    state = per_buffer()
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(state))
    with ocp.StandardCheckpointer() as checkpointer:
        checkpointer.save(tmp_path / "buffer", state)
        checkpointer.wait_until_finished()
        abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), state)
        restored = checkpointer.restore(tmp_path / "buffer", abstract)
    assert isinstance(restored, BufferState)
    assert_trees_equal(restored, state)


# --- sizes and bad input, checked in Python ---------------------------------------------------


def test_buffer_nbytes_and_check_buffer_fits_hand_values():
    item = {"obs": jnp.zeros((3,), jnp.float32), "done": jnp.zeros((), bool)}
    # Row: 3 * 4 + 1 = 13 bytes, + 4 for its priority; x 10 slots; + 4 int32/float32 scalars.
    assert replay.buffer_nbytes(10, item) == 10 * 17 + 16
    # + batch 2 * (13 + 4 + 4) + scratch 2 * 4 * (3 blocks of 4 slots).
    assert replay.check_buffer_fits(10, 2, item, 10_000) == 186 + 42 + 96
    # A sum tree: 2 * 16 float32 nodes; its rebuild's scratch: 10 masses and 32 nodes.
    assert replay.buffer_nbytes(10, item, tree=True) == 186 + 128
    assert replay.check_buffer_fits(10, 2, item, 10_000, tree=True) == 314 + 42 + 4 * 42


def test_check_buffer_fits_refuses_too_large_with_the_size():
    item = jax.ShapeDtypeStruct((256,), jnp.float32)
    needed = replay.buffer_nbytes(1 << 20, item)
    with pytest.raises(ValueError, match="memory_budget_bytes") as err:
        replay.check_buffer_fits(1 << 20, 256, item, 512 * 1024**2)
    message = str(err.value)
    assert "needs 1.0 GiB" in message and "512.0 MiB" in message
    reported = int(message.split(" (")[1].split(" bytes")[0])
    assert reported > needed  # buffer plus sampled batch plus sampler scratch


@pytest.mark.parametrize(
    ("capacity", "batch_size", "field"),
    [(100, 101, "batch_size"), (0, 1, "capacity"), (100, 0, "batch_size"), (1e5, 32, "capacity")],
)
def test_check_buffer_fits_names_the_bad_field(capacity, batch_size, field):
    with pytest.raises(ValueError, match=field):
        replay.check_buffer_fits(capacity, batch_size, EXAMPLE, 1 << 30)


def test_trace_time_errors():
    state = replay.init_buffer(4, EXAMPLE)
    with pytest.raises(ValueError, match="capacity 4"):
        replay.insert(state, *rows(np.arange(5.0)))
    with pytest.raises(ValueError, match="dtype"):
        items, valid = rows([1.0])
        replay.insert(state, {**items, "reward": items["reward"].astype(jnp.int32)}, valid)
    with pytest.raises(ValueError, match="structure"):
        replay.insert(state, {"obs": jnp.zeros((1, 2))}, jnp.ones(1, bool))
    with pytest.raises(ValueError, match="valid"):
        replay.insert(state, *rows([1.0, 2.0], [True]))
    with pytest.raises(ValueError, match="batch_size"):
        jax.jit(lambda s, k: replay.sample_uniform(s, k, 5))(state, jax.random.key(0))
