"""Device-resident, jittable replay buffer for td3x: storage, masked insert, uniform and PER draws.

The buffer is a `BufferState` pytree plus pure functions, as in brax's `replay_buffers.py`:
`init_buffer` -> `insert` -> `sample` (`sample_uniform` / `sample_prioritized`) ->
`update_priorities`. Every function is jittable and vmappable (a population of buffers is a
`BufferState` with a leading population axis). Sizes are checked in Python, before any work
starts: `check_buffer_fits` refuses a buffer larger than a memory budget and a batch larger than
the buffer, and `insert` / `sample` raise at trace time on shapes that cannot work. A transition
is any pytree of arrays; the buffer stores it with a leading `capacity` axis and never looks
inside it, so td3x's other modules are not imported here.

Insertion is a fixed-shape masked ring-buffer write. Of the N rows offered, only those with
`valid[n]` True and no NaN in any floating leaf are stored (environments flag NaN episodes; such
rows must never reach the learner). Stored row n goes to slot (insert_pos + rank_n) % capacity,
rank_n = cumsum(stored)_n - 1, so the stored rows keep their order and the oldest are overwritten
first; the other rows are scattered to an out-of-range index and dropped.

Prioritized sampling (the paper's improvement 3): `sample_prioritized`, `importance_weights` and
`update_priorities` apply the distribution of `td3x.agent.prioritized` to the buffer.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from td3x.agent import prioritized, sum_tree

Transition = Any
"""A pytree of arrays (one transition unbatched, or with a leading batch axis)."""

INITIAL_MAX_PRIORITY: float = 1.0
"""`max_priority` of an empty buffer: the priority given to rows inserted before any update."""

_INDEX_BYTES = 4
"""Bytes of one int32 index or float32 priority / weight."""


@flax.struct.dataclass
class BufferState:
    """A replay buffer: the stored transitions, their priorities and the ring-buffer pointers.

    Every field is a plain array (no static fields), so orbax checkpoints and restores it as is,
    and a population of buffers is the same dataclass with a leading population axis.
    """

    data: Transition
    """Stored transitions: the transition pytree with a leading `capacity` axis on every leaf.
    Slots [0, size) hold data; the rest are zeros."""

    priorities: jax.Array
    """(capacity,) float32: p_i = |delta_i| + eps, before the alpha exponent; `max_priority` at
    insertion for rows not yet updated; 0 for unfilled slots."""

    insert_pos: jax.Array
    """int32 scalar: the slot the next valid row is written to (the oldest row once full)."""

    size: jax.Array
    """int32 scalar: number of filled slots, min(rows ever stored, capacity)."""

    max_priority: jax.Array
    """float32 scalar: the largest p_i ever written (starts at 1.0); given to new rows. It never
    decreases, even after the row that set it is overwritten or updated."""

    mass_tree: jax.Array
    """Sum tree of the sampling masses p_i^tree_alpha (`td3x.agent.sum_tree`): (2P,) float32 for
    a buffer built with a `tree_alpha` (PER draws in O(B log C)), else (1,) zeros, no tree
    (O(C) draws; one element, as orbax saves no empty array)."""

    tree_alpha: jax.Array
    """float32 scalar: the alpha of mass_tree's masses (0 without a tree); set only by
    `init_buffer` and `with_tree_alpha`, which rebuild the tree."""


class ReplaySample(NamedTuple):
    """A sampled batch. A NamedTuple, so it unpacks as `items, indices, weights`."""

    items: Transition
    """The sampled transitions, leading axis `batch_size`."""

    indices: jax.Array
    """(batch_size,) int32 slots they came from (pass them to `update_priorities`)."""

    weights: jax.Array
    """(batch_size,) float32 importance weights w_i (all ones for uniform sampling)."""


# ---------------------------------------------------------------------------------------------
# Sizes, checked in Python before jit


def format_bytes(num_bytes: int) -> str:
    """Human-readable binary size, e.g. 3435973837 -> "3.2 GiB"."""
    units = ("B", "KiB", "MiB", "GiB", "TiB")
    value, exponent = float(num_bytes), 0
    while value >= 1024.0 and exponent < len(units) - 1:
        value, exponent = value / 1024.0, exponent + 1
    return f"{num_bytes} B" if exponent == 0 else f"{value:.1f} {units[exponent]}"


def _check_positive_int(name: str, value: Any) -> None:
    """Raise a ValueError naming `name` unless `value` is a Python or numpy int >= 1."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an int, got {value!r} of type {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")


def _check_batch_size(batch_size: Any, capacity: int) -> None:
    """Raise a ValueError naming `batch_size` unless 1 <= batch_size <= capacity."""
    _check_positive_int("batch_size", batch_size)
    if batch_size > capacity:
        raise ValueError(f"batch_size ({batch_size}) must not exceed the capacity ({capacity})")


def _leaf_shape_dtype(leaf: Any) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of an array-like leaf (arrays, ShapeDtypeStructs, Python scalars)."""
    if not (hasattr(leaf, "shape") and hasattr(leaf, "dtype")):
        leaf = jnp.asarray(leaf)
    return tuple(int(d) for d in leaf.shape), np.dtype(leaf.dtype)


def _example_leaves(example_item: Transition) -> list[Any]:
    """The leaves of `example_item`; a ValueError if it has none."""
    leaves = jax.tree.leaves(example_item)
    if not leaves:
        raise ValueError("example_item must contain at least one array leaf")
    return leaves


def _row_nbytes(example_item: Transition) -> int:
    """Bytes of one stored transition."""
    total = 0
    for leaf in _example_leaves(example_item):
        shape, dtype = _leaf_shape_dtype(leaf)
        total += math.prod(shape) * dtype.itemsize
    return total


def buffer_nbytes(capacity: int, example_item: Transition, tree: bool = False) -> int:
    """Bytes of the `BufferState` for `capacity` rows of `example_item`, from shapes and dtypes.

    Args:
        capacity: Number of slots.
        example_item: One unbatched transition (arrays or `jax.ShapeDtypeStruct`s).
        tree: Whether the buffer keeps a sum tree (`init_buffer`'s tree_alpha).

    Returns:
        capacity * (bytes of one transition + 4 for its float32 priority) + 16 for the scalars,
        + 4 * 2P for the sum tree's float32 nodes if it has one.

    Raises:
        ValueError: If `capacity` is not an int >= 1 or `example_item` has no leaves.
    """
    _check_positive_int("capacity", capacity)
    tree_bytes = 2 * sum_tree.num_leaves(capacity) * _INDEX_BYTES if tree else 0
    return (
        int(capacity) * (_row_nbytes(example_item) + _INDEX_BYTES) + 4 * _INDEX_BYTES + tree_bytes
    )


def check_buffer_fits(
    capacity: int,
    batch_size: int,
    example_item: Transition,
    memory_budget_bytes: int,
    tree: bool = False,
) -> int:
    """Refuse, before any work starts, a buffer that cannot work or does not fit a memory budget.

    The bytes counted are the buffer itself (`buffer_nbytes`), one sampled batch (transitions,
    int32 indices, float32 weights) and the prioritized sampler's scratch: two float32 arrays over
    the block-padded capacity (the masses p^alpha and their in-block CDF), or with a sum tree
    the tree rebuild's (the masses and a second tree). Not counted: XLA's
    copy of the buffer when a jitted insert does not donate its input state (run inserts inside a
    `lax.scan` or jit them with `donate_argnums`).

    Args:
        capacity: Number of slots.
        batch_size: Transitions per sampled batch.
        example_item: One unbatched transition (arrays or `jax.ShapeDtypeStruct`s).
        memory_budget_bytes: Bytes the buffer may use on its device.
        tree: Whether the buffer keeps a sum tree (`init_buffer`'s tree_alpha).

    Returns:
        The number of bytes counted, when it fits.

    Raises:
        ValueError: Naming the field, if capacity, batch_size or memory_budget_bytes is not an
            int >= 1, or batch_size > capacity; saying how many bytes are needed (e.g.
            "3.2 GiB") and what the budget is, if the buffer does not fit.
    """
    _check_positive_int("capacity", capacity)
    _check_batch_size(batch_size, capacity)
    _check_positive_int("memory_budget_bytes", memory_budget_bytes)
    state_bytes = buffer_nbytes(capacity, example_item, tree)
    batch_bytes = int(batch_size) * (_row_nbytes(example_item) + 2 * _INDEX_BYTES)
    if tree:
        scratch_bytes = _INDEX_BYTES * (capacity + 2 * sum_tree.num_leaves(capacity))
    else:
        block = prioritized.cdf_block_size(capacity)
        scratch_bytes = 2 * _INDEX_BYTES * block * math.ceil(capacity / block)
    needed = state_bytes + batch_bytes + scratch_bytes
    if needed > memory_budget_bytes:
        raise ValueError(
            f"replay buffer with capacity={capacity}, batch_size={batch_size} needs "
            f"{format_bytes(needed)} ({needed} bytes: buffer {format_bytes(state_bytes)}, "
            f"sampled batch {format_bytes(batch_bytes)}, sampler scratch "
            f"{format_bytes(scratch_bytes)}), more than memory_budget_bytes="
            f"{format_bytes(memory_budget_bytes)} ({memory_budget_bytes} bytes)"
        )
    return needed


# ---------------------------------------------------------------------------------------------
# Init and insert


def init_buffer(
    capacity: int, example_item: Transition, tree_alpha: jax.Array | float | None = None
) -> BufferState:
    """An empty buffer for `capacity` transitions shaped like `example_item`.

    Args:
        capacity: Number of slots (static).
        example_item: One unbatched transition; only its structure, shapes and dtypes are used.
        tree_alpha: With a value (a float or a traced scalar), the buffer keeps a sum tree of
            p_i^tree_alpha, and prioritized draws use it (`sample_prioritized`); None (the
            default) keeps none.

    Returns:
        A `BufferState` with zero data and priorities, insert_pos = size = 0 and
        max_priority = `INITIAL_MAX_PRIORITY`.

    Raises:
        ValueError: If `capacity` is not an int >= 1 or `example_item` has no leaves.
    """
    _check_positive_int("capacity", capacity)
    _example_leaves(example_item)

    def zeros(leaf: Any) -> jax.Array:
        shape, dtype = _leaf_shape_dtype(leaf)
        return jnp.zeros((capacity, *shape), dtype)

    return BufferState(
        data=jax.tree.map(zeros, example_item),
        priorities=jnp.zeros((capacity,), jnp.float32),
        insert_pos=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
        max_priority=jnp.asarray(INITIAL_MAX_PRIORITY, jnp.float32),
        mass_tree=jnp.zeros((1 if tree_alpha is None else 2 * sum_tree.num_leaves(capacity),)),
        tree_alpha=jnp.asarray(0.0 if tree_alpha is None else tree_alpha, jnp.float32),
    )


def has_tree(state: BufferState) -> bool:
    """Whether the buffer keeps a sum tree (static: read from its shape)."""
    return state.mass_tree.shape[-1] > 1


def with_tree_alpha(state: BufferState, alpha: jax.Array | float) -> BufferState:
    """The buffer with its sum tree rebuilt from the priorities at exponent alpha, in O(C).

    Args:
        state: A buffer with a sum tree (`has_tree`).
        alpha: The new priority exponent alpha >= 0 (may be traced / vmapped).

    Returns:
        The buffer with mass_tree = the tree of p_i^alpha and tree_alpha = alpha.
    """
    masses = prioritized.sampling_masses(state.priorities, state.size, alpha)
    return state.replace(
        mass_tree=sum_tree.build(masses), tree_alpha=jnp.asarray(alpha, jnp.float32)
    )


def _capacity(state: BufferState) -> int:
    """Static capacity of a (possibly vmapped-over) buffer."""
    return state.priorities.shape[0]


def _check_items(state: BufferState, items: Transition) -> int:
    """Check `items` against the buffer's layout at trace time; return the row count N."""
    data_leaves, data_def = jax.tree.flatten(state.data)
    if jax.tree.structure(items) != data_def:
        raise ValueError(
            f"items structure {jax.tree.structure(items)} does not match the buffer's {data_def}"
        )
    item_leaves = jax.tree_util.tree_flatten_with_path(items)[0]
    num_rows = None
    for (path, item), stored in zip(item_leaves, data_leaves, strict=True):
        name = jax.tree_util.keystr(path) or "items"
        if item.ndim < 1 or item.shape[1:] != stored.shape[1:]:
            raise ValueError(
                f"items{name} has shape {item.shape}, expected (N, *{stored.shape[1:]})"
            )
        if item.dtype != stored.dtype:
            raise ValueError(
                f"items{name} has dtype {item.dtype}, the buffer stores {stored.dtype}"
            )
        if num_rows is not None and item.shape[0] != num_rows:
            raise ValueError(f"items{name} has {item.shape[0]} rows, other leaves {num_rows}")
        num_rows = item.shape[0]
    if num_rows == 0:
        raise ValueError("items must have at least one row")
    return num_rows


def _rows_without_nan(items: Transition, num_rows: int) -> jax.Array:
    """(N,) bool: True where no floating leaf of the row holds a NaN (inf is allowed)."""
    clean = jnp.ones((num_rows,), bool)
    for leaf in jax.tree.leaves(items):
        if jnp.issubdtype(leaf.dtype, jnp.inexact):
            clean &= ~jnp.any(jnp.isnan(leaf.reshape(num_rows, -1)), axis=1)
    return clean


def insert(state: BufferState, items: Transition, valid: jax.Array) -> BufferState:
    """Store the valid rows of a batch of transitions, ring-buffer style.

    Row n is stored iff `valid[n]` and none of its floating leaves holds a NaN. Stored rows go to
    slots (insert_pos + rank) % capacity in their batch order, rank = cumsum(stored) - 1,
    overwriting the oldest rows once the buffer is full; each gets priority `max_priority`.
    Rows not stored are scattered out of range and dropped, so the shapes are fixed: N is static,
    the number stored is traced.

    Args:
        state: The buffer.
        items: Transitions with a leading axis N (static, N <= capacity), same structure, trailing
            shapes and dtypes as the buffer's `data`.
        valid: (N,) bool; False rows (e.g. NaN-flagged episodes) are not stored.

    Returns:
        The buffer with insert_pos and size advanced by the number of rows stored.

    Raises:
        ValueError: At trace time, if `items` does not match the buffer's layout, `valid` is not
            (N,), or N > capacity.
    """
    capacity = _capacity(state)
    num_rows = _check_items(state, items)
    if num_rows > capacity:
        raise ValueError(
            f"cannot insert {num_rows} rows into a buffer of capacity {capacity}: "
            "insert at most capacity rows per call"
        )
    valid = jnp.asarray(valid)
    if valid.shape != (num_rows,):
        raise ValueError(f"valid has shape {valid.shape}, expected ({num_rows},)")
    stored = valid.astype(bool) & _rows_without_nan(items, num_rows)
    rank = jnp.cumsum(stored.astype(jnp.int32)) - 1
    slots = jnp.where(stored, (state.insert_pos + rank) % capacity, capacity)
    data = jax.tree.map(lambda buf, item: buf.at[slots].set(item, mode="drop"), state.data, items)
    num_stored = jnp.sum(stored, dtype=jnp.int32)
    if has_tree(state):
        mass = prioritized.masses_of(state.max_priority, state.tree_alpha)
        tree_slots = jnp.where(stored, slots, -1)
        masses = jnp.broadcast_to(mass, slots.shape)
        state = state.replace(mass_tree=sum_tree.set_leaves(state.mass_tree, tree_slots, masses))
    return state.replace(
        data=data,
        priorities=state.priorities.at[slots].set(state.max_priority, mode="drop"),
        insert_pos=(state.insert_pos + num_stored) % capacity,
        size=jnp.minimum(state.size + num_stored, capacity),
    )


# ---------------------------------------------------------------------------------------------
# Sampling


def _gather(data: Transition, indices: jax.Array) -> Transition:
    return jax.tree.map(lambda leaf: leaf[indices], data)


def sample_uniform(state: BufferState, key: jax.Array, batch_size: int) -> ReplaySample:
    """Draw `batch_size` transitions uniformly, with replacement, from the filled slots.

    Args:
        state: The buffer; size must be >= 1 (an empty buffer returns slot 0's zeros).
        key: PRNG key.
        batch_size: Transitions to draw (static, 1 <= batch_size <= capacity).

    Returns:
        `ReplaySample` with indices uniform in [0, size) and weights all 1.

    Raises:
        ValueError: At trace time, if batch_size is not an int in [1, capacity].
    """
    _check_batch_size(batch_size, _capacity(state))
    indices = jax.random.randint(key, (batch_size,), 0, state.size, dtype=jnp.int32)
    return ReplaySample(
        items=_gather(state.data, indices),
        indices=indices,
        weights=jnp.ones((batch_size,), jnp.float32),
    )


def sample_prioritized(
    state: BufferState,
    key: jax.Array,
    batch_size: int,
    alpha: jax.Array | float,
    beta: jax.Array | float,
) -> ReplaySample:
    """Draw `batch_size` transitions with P(i) = p_i^alpha / sum_{j < size} p_j^alpha (PER).

    Stratified: one draw per equal-mass segment of the total (see the module docstring for the
    two-level CDF). Unfilled slots have probability 0. A buffer with a sum tree draws from it in
    O(B log C) at its own `tree_alpha`, and `alpha` is not used (`td3x.agent.prioritized` says
    why; set the tree's alpha with `with_tree_alpha`).

    Args:
        state: The buffer; size must be >= 1 (an empty buffer returns slot 0 and NaN weights).
        key: PRNG key.
        batch_size: Transitions to draw (static, 1 <= batch_size <= capacity).
        alpha: Priority exponent alpha >= 0; 0 is uniform (may be traced / vmapped).
        beta: Importance-sampling exponent beta in [0, 1] (may be traced / vmapped), usually
            annealed to 1 by `beta_schedule`.

    Returns:
        `ReplaySample` with importance weights w_i = (size P(i))^-beta normalised by their
        maximum over the batch (equal to `importance_weights(state, indices, alpha, beta)`).

    Raises:
        ValueError: At trace time, if batch_size is not an int in [1, capacity].
    """
    _check_batch_size(batch_size, _capacity(state))
    if has_tree(state):
        indices, weights = prioritized.tree_draw(state.mass_tree, state.size, key, batch_size, beta)
    else:
        indices, weights = prioritized.draw(
            state.priorities, state.size, key, batch_size, alpha, beta
        )
    return ReplaySample(items=_gather(state.data, indices), indices=indices, weights=weights)


def importance_weights(
    state: BufferState, indices: jax.Array, alpha: jax.Array | float, beta: jax.Array | float
) -> jax.Array:
    """PER importance weights of given slots, normalised by their maximum over `indices`.

    This is what `sample_prioritized` returns for the slots it draws, exposed so the weights can
    be checked for chosen indices: P(i) = p_i^alpha / sum_{j < size} p_j^alpha and
    w_i = (size * P(i))^-beta / max_{k in indices} (size * P(k))^-beta.

    Args:
        state: The buffer.
        indices: (B,) int filled slots (indices of unfilled slots give NaN).
        alpha: Priority exponent alpha >= 0 (may be traced).
        beta: Importance-sampling exponent beta in [0, 1] (may be traced).

    Returns:
        (B,) float32 weights in (0, 1], the largest exactly 1. A buffer with a sum tree gives
        them at its `tree_alpha` (alpha is not used), as `sample_prioritized` does.
    """
    if has_tree(state):
        return prioritized.tree_weights_of(state.mass_tree, indices, beta)
    return prioritized.weights_of(state.priorities, state.size, indices, alpha, beta)


def sample(
    state: BufferState,
    key: jax.Array,
    batch_size: int,
    prioritized: bool,
    alpha: jax.Array | float,
    beta: jax.Array | float,
) -> ReplaySample:
    """The trainer's entry point: `sample_prioritized` if `prioritized`, else `sample_uniform`.

    Args:
        state: The buffer (size >= 1).
        key: PRNG key.
        batch_size: Transitions to draw (static, 1 <= batch_size <= capacity).
        prioritized: Static switch between PER and uniform sampling.
        alpha: PER priority exponent (unused when uniform; may be traced).
        beta: PER importance-sampling exponent (unused when uniform; may be traced).

    Returns:
        The `ReplaySample`.
    """
    if prioritized:
        return sample_prioritized(state, key, batch_size, alpha, beta)
    return sample_uniform(state, key, batch_size)


# ---------------------------------------------------------------------------------------------
# Priorities


def update_priorities(
    state: BufferState,
    indices: jax.Array,
    td_errors: jax.Array,
    eps: jax.Array | float,
) -> BufferState:
    """Set p_i = |delta_i| + eps for the sampled slots and raise max_priority to their maximum.

    Duplicate indices in one batch: the last (finite) occurrence wins. Duplicates are resolved
    explicitly (a scatter-max of batch positions into a (capacity,) int32 scratch picks the last
    occurrence of each slot), so the priority write has unique indices and is deterministic on
    every backend; XLA leaves the order of duplicate scatter writes unspecified. (A stable sort of
    the indices does the same in O(B log B) but is ~20x slower on CPU at B = 32768.) A non-finite
    delta (a diverging critic) leaves that slot's priority unchanged, so one NaN cannot poison the
    sampling distribution of the whole buffer.

    Args:
        state: The buffer.
        indices: (B,) int slots, as returned by `sample`.
        td_errors: (B,) TD errors delta_i.
        eps: eps > 0, so that every filled slot keeps a nonzero probability (may be traced).

    Returns:
        The buffer with the new priorities and max_priority (and, with a sum tree, the slots'
        masses at tree_alpha, read back from the written priorities so duplicates agree).
    """
    priorities, max_priority = prioritized.updated(
        state.priorities, state.max_priority, indices, td_errors, eps
    )
    if has_tree(state):
        masses = prioritized.masses_of(priorities[indices], state.tree_alpha)
        state = state.replace(mass_tree=sum_tree.set_leaves(state.mass_tree, indices, masses))
    return state.replace(priorities=priorities, max_priority=max_priority)
