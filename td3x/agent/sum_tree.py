"""A float32 sum tree over a replay buffer's sampling masses, updated without drift.

The tree is one flat array in heap order: node 1 is the root, node k has children 2k and 2k + 1,
and the P leaves (P, the capacity rounded up to a power of two) are nodes [P, 2P), leaf P + i
holding slot i's mass (0 for padding slots). Node 0 is unused and stays 0.

Every internal node is always fl(left child + right child) of its current children: `build`
computes the levels bottom-up, and `set_leaves` writes leaves and then recomputes each touched
ancestor from its two children, level by level, rather than adding a delta. So after any
sequence of writes the tree is bit-identical to `build` of its leaves: float32 rounding never
accumulates (flashbax's delta-updated tree drifts; `td3x.agent.prioritized` says how far).

`descend` walks from given nodes towards the leaves, O(levels) gathers per draw.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def num_leaves(capacity: int) -> int:
    """P, the power of two at or above capacity: the tree's leaf count."""
    return 1 << math.ceil(math.log2(max(capacity, 1)))


def build(masses: jax.Array) -> jax.Array:
    """The sum tree of (capacity,) nonnegative masses, shape (2P,).

    Args:
        masses: (capacity,) float32 masses of the slots.

    Returns:
        (2P,) float32 heap array: tree[1] is the total, tree[P + i] is masses[i].
    """
    leaves = num_leaves(masses.shape[0])
    level = jnp.pad(masses.astype(jnp.float32), (0, leaves - masses.shape[0]))
    levels = [level]
    while level.shape[0] > 1:
        level = level[0::2] + level[1::2]
        levels.append(level)
    return jnp.concatenate([jnp.zeros((1,), jnp.float32), *reversed(levels)])


def set_leaves(tree: jax.Array, slots: jax.Array, masses: jax.Array) -> jax.Array:
    """The tree with leaf `slots[j]` set to `masses[j]` and every ancestor recomputed.

    Slots outside [0, P) are dropped (the callers' out-of-range index for rows not written).
    Duplicate slots must carry equal masses (they do in `td3x.agent.replay`, which reads the
    masses back from the written priorities), so the unordered scatter stays deterministic.

    Args:
        tree: (2P,) sum tree.
        slots: (N,) int slots.
        masses: (N,) float32 masses.

    Returns:
        The updated (2P,) tree, bit-identical to `build` of its new leaves.
    """
    leaves = tree.shape[0] // 2
    outside = 2 * leaves
    valid = (slots >= 0) & (slots < leaves)
    nodes = jnp.where(valid, slots + leaves, outside)
    tree = tree.at[nodes].set(masses.astype(jnp.float32), mode="drop")
    for _ in range(int(math.log2(leaves))):
        nodes = jnp.where(valid, nodes // 2, outside)
        sums = (
            tree[jnp.minimum(2 * nodes, outside - 2)]
            + tree[jnp.minimum(2 * nodes + 1, outside - 1)]
        )
        tree = tree.at[nodes].set(sums, mode="drop")
    return tree


def descend(tree: jax.Array, nodes: jax.Array, targets: jax.Array, levels: int) -> jax.Array:
    """Walk `levels` levels down from `nodes`, each time into the child holding `targets`.

    At a node with children of masses L and R the walk goes right, with target - L, when
    target >= L, and left otherwise; a child of mass 0 is never entered while its sibling has
    mass (float32 rounding of the target cannot reach an empty subtree). With targets uniform
    in [0, mass of the start node) a node is reached with probability its mass / the start
    node's mass.

    Args:
        tree: (2P,) sum tree.
        nodes: (B,) int32 start nodes.
        targets: (B,) float32 targets in [0, mass of each start node).
        levels: Levels to walk (static).

    Returns:
        (B,) int32 nodes `levels` below the start nodes.
    """

    def step(_: int, carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        node, target = carry
        left, right = tree[2 * node], tree[2 * node + 1]
        go_right = ((target >= left) & (right > 0.0)) | (left <= 0.0)
        return 2 * node + go_right.astype(jnp.int32), jnp.where(go_right, target - left, target)

    node, _ = jax.lax.fori_loop(0, levels, step, (nodes.astype(jnp.int32), targets))
    return node
