"""Prioritized experience replay (PER): the paper's improvement 3, as array functions.

The proportional variant of Schaul et al. (2016):
    p_i = |delta_i| + eps                      (stored in `BufferState.priorities`)
    P(i) = p_i^alpha / sum_{j < size} p_j^alpha (0 for unfilled slots)
    w_i = (size * P(i))^-beta / max_{j in batch} (size * P(j))^-beta
The stored value is p_i *before* the alpha exponent, so alpha can be a traced, vmapped value
(a sweep or GA gene, even a schedule) without rewriting the priorities. The weights are
normalised by their maximum over the sampled batch (as Schaul et al. do in practice), so the
largest weight in every batch is exactly 1 and the weights only scale updates down. New rows get
`max_priority`, the largest p ever written (1.0 before any update), so they are likely to be
replayed before their TD error is known.

Sampling is stratified: the total mass is cut into `batch_size` equal segments and one draw is
taken per segment. It uses a two-level cumulative sum instead of one flat CDF: the capacity is cut
into blocks of K ~ sqrt(capacity) slots (K a power of two); a block is picked by `jnp.searchsorted`
of the stratified draw in the CDF of block masses, then a slot inside the block by a binary search
of a fresh uniform draw in that block's own CDF. A flat float32 CDF over 1e6 slots quantises
every slot's mass to ulp(sum) (~6% of a typical slot, and a slot lighter than ulp/2 is never
drawn); in two levels the error is ~ulp relative to a block sum, about sqrt(capacity) times
smaller. The expected count of slot i in a batch is still batch_size * P(i) (up to float32
rounding); only the stratification is at block rather than slot granularity.

The sum-tree sampler (`tree_draw`, for a buffer built with a tree: `td3x.agent.replay`) draws
the same distribution in O(B log C) instead of O(C). It stores the masses p_i^alpha, which a
traced alpha at sample time forbids, so alpha moves into the buffer state instead: a float32
leaf (`BufferState.tree_alpha`; per member under vmap, so still traced and vmappable) whose
tree is rebuilt in O(C) only when alpha is set (`replay.with_tree_alpha`; the trainer does it
at every epoch's start, so a change of `Hparams.per_alpha` between epochs takes effect and
alpha is constant within one). Inserts and priority writes set their leaves' masses and
recompute the touched ancestors from their children (`td3x.agent.sum_tree`: no drift, the
tree is always bit-identical to a rebuild). The draw keeps the two-level precision and
stratification above: the stratified draw walks the tree's upper levels down to a block of
`cdf_block_size` slots (the same blocks as the CDF's), and a fresh uniform draw times the
block's mass walks the rest, so with the same key it returns the CDF sampler's slots except
where float32 rounding puts a draw on the other side of a boundary. A blocked two-level
structure with incrementally kept block sums was the other option; it needs O(B sqrt C) per
draw (one in-block CDF per drawn slot), more than O(C) once B > sqrt C (the shelf recipe's
batch of 8192 against sqrt(4M) = 2048), so the tree it is. Not kept: the per-draw choice of
alpha, and alpha schedules within an epoch.

Why our own implementation and not flashbax's prioritised buffer (flashbax 0.1.3, sum tree). Speed
does not decide it on CPU: flashbax is as fast at capacity 1e4-1e5 and 2-10x faster at 1e6, because
its sum tree is updated incrementally (O((N + B) log C) per cycle) while this sampler re-derives
p^alpha and both CDF levels from all C priorities on every draw (O(C): ~8 ms at 1e6 on 2 CPU cores;
`benchmarks/RESULTS.md`, "Replay buffer cycle", has the table). On a GPU the O(C) passes are
memory-bound elementwise and scan work (4 MB each at 1e6) while flashbax's tree walk is 20 dependent
gather levels; not measured yet: rerun the script there with `--impls td3x-per td3x-uniform`
(flashbax is not on the
GPU host) before tuning. What decides it is what td3x needs and flashbax 0.1.3 cannot give:

- Masked insert: flashbax's `add` writes and advances by all N rows. NaN-flagged rows could at
  best get priority 0, but would still evict valid rows, stay in the buffer and its checkpoints,
  and be drawn by uniform sampling.
- alpha as a vmappable hyperparameter: flashbax closes over `priority_exponent` (a Python float)
  in `set_priorities` and stores p^alpha in the tree, so alpha can be neither traced (sweeps,
  GA genes) nor changed without rewriting every priority. Here alpha is a sampling argument.
- Correctness, checked here with 0.1.3: new items get the max priority rounded to an integer
  (2.7 -> 2.0; `jnp.full_like` on the int index array, fixed upstream after 0.1.3), and the
  float32 tree accumulates update deltas: root - sum(leaves) grew 0.05 -> 0.12 within 3000
  updates of 256 at capacity 4096 (flashbax issue #52: long runs end up sampling all-zero
  experiences; the upstream fix is a float64 tree, i.e. jax_enable_x64, which td3x does not
  enable). Recomputing from the priorities each draw has no drift.
- A flat state of plain arrays with no static fields for orbax, deterministic duplicate
  handling in `update_priorities`, and no extra package to bring to the GPU host.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from td3x.agent import sum_tree


def cdf_block_size(capacity: int) -> int:
    """Slots per block of the two-level CDF: the power of two at or above sqrt(capacity)."""
    return 1 << math.ceil(math.log2(math.sqrt(capacity)))


def masses_of(priorities: jax.Array, alpha: jax.Array | float) -> jax.Array:
    """p^alpha where p > 0, else 0 (also when alpha = 0), elementwise.

    Computed as exp(alpha * log p): with a traced alpha, XLA's `pow` is ~6x slower on CPU.

    Args:
        priorities: Stored p, any shape.
        alpha: The priority exponent (may be traced).
    """
    alpha = jnp.asarray(alpha, jnp.float32)
    positive = priorities > 0.0
    return jnp.where(positive, jnp.exp(alpha * jnp.log(jnp.where(positive, priorities, 1.0))), 0.0)


def sampling_masses(priorities: jax.Array, size: jax.Array, alpha: jax.Array | float) -> jax.Array:
    """(capacity,) p_i^alpha on filled slots with p_i > 0, else 0 (also when alpha = 0).

    Args:
        priorities: (capacity,) stored p_i.
        size: the number of filled slots [0, size).
        alpha: the priority exponent (may be traced).
    """
    filled = jnp.arange(priorities.shape[0]) < size
    return masses_of(jnp.where(filled, priorities, 0.0), alpha)


def _normalized_weights(probs: jax.Array, beta: jax.Array | float) -> jax.Array:
    """w_i = (N P_i)^-beta / max_j (N P_j)^-beta = (min_j P_j / P_i)^beta over the batch."""
    return (jnp.min(probs) / probs) ** jnp.asarray(beta, jnp.float32)


def search_rows(cdf_rows: jax.Array, rows: jax.Array, targets: jax.Array) -> jax.Array:
    """For each j, the smallest column k with cdf_rows[rows[j], k] > targets[j] (binary search).

    Args:
        cdf_rows: (R, K) rows of non-decreasing values.
        rows: (B,) int row of each search.
        targets: (B,) values to search for.

    Returns:
        (B,) int32 columns in [0, K - 1] (K - 1 when no column exceeds the target).
    """
    num_cols = cdf_rows.shape[1]

    def halve(_: int, bounds: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        low, high = bounds
        mid = (low + high) // 2
        go_right = cdf_rows[rows, mid] <= targets
        return jnp.where(go_right, mid + 1, low), jnp.where(go_right, high, mid)

    low = jnp.zeros(rows.shape, jnp.int32)
    high = jnp.full(rows.shape, num_cols - 1, jnp.int32)
    low, _ = jax.lax.fori_loop(0, math.ceil(math.log2(num_cols)), halve, (low, high))
    return low


class MassCDFs(NamedTuple):
    """Two-level cumulative sums of the sampling masses (see the module docstring)."""

    in_block: jax.Array
    """(num_blocks, block) CDF of the masses inside each block."""

    blocks: jax.Array
    """(num_blocks,) CDF of the block masses; its last entry is the total mass."""


def mass_cdfs(masses: jax.Array) -> MassCDFs:
    """Cut the (capacity,) masses into blocks of `cdf_block_size` slots and cumulate both levels."""
    capacity = masses.shape[0]
    block = cdf_block_size(capacity)
    num_blocks = math.ceil(capacity / block)
    padded = jnp.pad(masses, (0, num_blocks * block - capacity)).reshape(num_blocks, block)
    in_block = jnp.cumsum(padded, axis=1)
    return MassCDFs(in_block=in_block, blocks=jnp.cumsum(in_block[:, -1]))


def stratified_indices(
    cdfs: MassCDFs, size: jax.Array, key: jax.Array, batch_size: int
) -> jax.Array:
    """Draw slots with probability mass_i / total mass, one draw per equal-mass stratum.

    Two levels (see the module docstring): a block by the stratified draw in the CDF of block
    masses, then a slot by a fresh uniform draw in the block's own CDF. Zero-mass slots are never
    returned; the result is also clipped to the filled prefix [0, size) (slot 0 when empty).
    """
    block = cdfs.in_block.shape[1]
    k_stratum, k_in_block = jax.random.split(key)
    strata = jnp.arange(batch_size, dtype=jnp.float32)
    fractions = (strata + jax.random.uniform(k_stratum, (batch_size,))) / batch_size
    last_slot = jnp.maximum(size, 1) - 1
    block_idx = jnp.searchsorted(cdfs.blocks, fractions * cdfs.blocks[-1], side="right")
    block_idx = jnp.minimum(block_idx, last_slot // block).astype(jnp.int32)
    targets = jax.random.uniform(k_in_block, (batch_size,)) * cdfs.in_block[block_idx, -1]
    slots = block_idx * block + search_rows(cdfs.in_block, block_idx, targets)
    return jnp.minimum(slots, last_slot)


def draw(  # noqa: PLR0913
    priorities: jax.Array,
    size: jax.Array,
    key: jax.Array,
    batch_size: int,
    alpha: jax.Array | float,
    beta: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """``batch_size`` slots with P(i) = p_i^alpha / sum_{j < size} p_j^alpha, and their weights.

    Stratified: one draw per equal-mass segment of the total, through the two-level CDF.

    Args:
        priorities: (capacity,) stored p_i.
        size: the number of filled slots.
        key: PRNG key.
        batch_size: slots to draw (static).
        alpha: priority exponent alpha >= 0; 0 is uniform (may be traced / vmapped).
        beta: importance-sampling exponent in [0, 1] (may be traced / vmapped).

    Returns:
        (indices, weights): (B,) int32 slots and (B,) float32 w_i = (size P(i))^-beta normalised
        by their maximum over the batch.
    """
    masses = sampling_masses(priorities, size, alpha)
    cdfs = mass_cdfs(masses)
    indices = stratified_indices(cdfs, size, key, batch_size)
    return indices, _normalized_weights(masses[indices] / cdfs.blocks[-1], beta)


def tree_draw(
    tree: jax.Array, size: jax.Array, key: jax.Array, batch_size: int, beta: jax.Array | float
) -> tuple[jax.Array, jax.Array]:
    """`draw` from a sum tree of the masses (`td3x.agent.sum_tree`), in O(B log C).

    The stratified draw walks the upper levels to a block of `cdf_block_size` slots, a fresh
    uniform draw the block's own levels (the module docstring says why), with the same keys as
    `stratified_indices`; the result is clipped to the filled prefix [0, size).

    Args:
        tree: (2P,) sum tree of the masses p_i^alpha.
        size: the number of filled slots.
        key: PRNG key.
        batch_size: slots to draw (static).
        beta: importance-sampling exponent in [0, 1] (may be traced / vmapped).

    Returns:
        (indices, weights) as `draw`'s.
    """
    leaves = tree.shape[0] // 2
    block = cdf_block_size(leaves)  # = cdf_block_size(capacity) for every capacity in (P/2, P]
    top_levels, block_levels = int(math.log2(leaves // block)), int(math.log2(block))
    k_stratum, k_in_block = jax.random.split(key)
    strata = jnp.arange(batch_size, dtype=jnp.float32)
    fractions = (strata + jax.random.uniform(k_stratum, (batch_size,))) / batch_size
    roots = jnp.ones((batch_size,), jnp.int32)
    blocks = sum_tree.descend(tree, roots, fractions * tree[1], top_levels)
    targets = jax.random.uniform(k_in_block, (batch_size,)) * tree[blocks]
    slots = sum_tree.descend(tree, blocks, targets, block_levels) - leaves
    indices = jnp.minimum(slots, jnp.maximum(size, 1) - 1)
    return indices, _normalized_weights(tree[leaves + indices] / tree[1], beta)


def tree_weights_of(tree: jax.Array, indices: jax.Array, beta: jax.Array | float) -> jax.Array:
    """The importance weights `tree_draw` gives the slots ``indices`` (normalised over them)."""
    return _normalized_weights(tree[tree.shape[0] // 2 + indices] / tree[1], beta)


def weights_of(
    priorities: jax.Array,
    size: jax.Array,
    indices: jax.Array,
    alpha: jax.Array | float,
    beta: jax.Array | float,
) -> jax.Array:
    """The importance weights `draw` gives the slots ``indices`` (normalised over them)."""
    masses = sampling_masses(priorities, size, alpha)
    return _normalized_weights(masses[indices] / mass_cdfs(masses).blocks[-1], beta)


def updated(
    priorities: jax.Array,
    max_priority: jax.Array,
    indices: jax.Array,
    td_errors: jax.Array,
    eps: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """The priorities with p_i = |delta_i| + eps at ``indices``, and the raised max_priority.

    Duplicate indices in one batch: the last (finite) occurrence wins, written deterministically;
    a non-finite delta leaves that slot's priority unchanged (`td3x.agent.replay.update_priorities`
    says why).
    """
    capacity = priorities.shape[0]
    new_p = jnp.abs(td_errors).astype(jnp.float32) + jnp.asarray(eps, jnp.float32)
    finite = jnp.isfinite(new_p)
    position = jnp.arange(indices.shape[0], dtype=jnp.int32)
    last_position = (
        jnp.full((capacity,), -1, jnp.int32)
        .at[indices]
        .max(jnp.where(finite, position, -1), mode="drop")
    )
    write = finite & (last_position[indices] == position)
    slots = jnp.where(write, indices, capacity)
    return (
        priorities.at[slots].set(new_p, mode="drop"),
        jnp.maximum(max_priority, jnp.max(jnp.where(write, new_p, 0.0))),
    )


def beta_schedule(
    beta0: jax.Array | float, step: jax.Array | int, anneal_steps: jax.Array | int
) -> jax.Array:
    """PER's importance-sampling exponent, annealed linearly from beta0 to 1.

    beta(t) = beta0 + (1 - beta0) * min(t / T, 1), T = anneal_steps (values below 1 are treated
    as 1, as in `td3x.agent.noise`).

    Args:
        beta0: beta at step 0 (Schaul et al. use 0.4 to 0.5).
        step: Current step t >= 0 (may be traced).
        anneal_steps: T, steps until beta reaches 1 (may be traced).

    Returns:
        float32 beta(t).
    """
    beta0 = jnp.asarray(beta0, jnp.float32)
    t = jnp.asarray(step, jnp.float32) / jnp.maximum(jnp.asarray(anneal_steps, jnp.float32), 1.0)
    return beta0 + (1.0 - beta0) * jnp.clip(t, 0.0, 1.0)
