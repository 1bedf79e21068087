"""Replay-buffer cycle time: td3x's two-level-CDF PER buffer against flashbax's sum-tree buffer.

One cycle is what the trainer does per update: insert `--insert-size` rows, draw a batch with
importance weights, write back new priorities |delta| + eps (delta is a stand-in computed from the
sampled batch, so nothing is optimised away). Each implementation's cycle is jitted with the
buffer state donated (updated in place), warmed up twice, then timed `--repeats` times with
`block_until_ready`; the table shows the median milliseconds per cycle and the ratio of each
implementation to td3x-per (> 1: td3x-per is faster). Both buffers start empty: the work of every operation
depends on the capacity, not on how full the buffer is.

Implementations:
    td3x-per      td3x.agent.replay: insert (all rows valid) + sample_prioritized + update_priorities
    td3x-tree     the same with the buffer's sum tree (`init_buffer(..., tree_alpha=ALPHA)`)
    fbx-scan      flashbax.make_prioritised_item_buffer, device="cpu" (sum tree set by lax.scan)
    fbx-bincount  the same with device="gpu" (sum tree set by bincount, flashbax's GPU/TPU path)
    td3x-uniform  td3x.agent.replay: insert + sample_uniform, no priorities (reference)

    PYTHONPATH=. python benchmarks/replay_sampling.py --capacities 10000 100000 1000000 \
        --batch-sizes 256 4096 --insert-size 1024 --repeats 10
"""

from __future__ import annotations

import argparse
import importlib.metadata
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any
from unittest import mock

import jax
import jax.numpy as jnp

from td3x.agent import replay

EPS = 1e-6
ALPHA = 0.6
BETA = 0.4

Cycle = Callable[[Any, jax.Array, Any], tuple[Any, jax.Array]]


def example_transition(obs_dim: int, act_dim: int) -> dict[str, jax.Array]:
    """One unbatched TD3 transition (s, a, r, discount, s')."""
    return {
        "obs": jnp.zeros((obs_dim,)),
        "action": jnp.zeros((act_dim,)),
        "reward": jnp.zeros(()),
        "discount": jnp.zeros(()),
        "next_obs": jnp.zeros((obs_dim,)),
    }


def stand_in_td(items: dict[str, jax.Array], weights: jax.Array) -> jax.Array:
    """A TD-error stand-in that depends on the sampled batch and its weights."""
    return jnp.sum(items["obs"], axis=-1) * weights + items["reward"]


def td3x_cycle(
    capacity: int, batch_size: int, example: Any, prioritized: bool, tree: bool = False
) -> tuple[Any, Cycle]:
    state = replay.init_buffer(capacity, example, ALPHA if tree else None)

    def cycle(state: replay.BufferState, key: jax.Array, items: Any) -> tuple[Any, jax.Array]:
        valid = jnp.ones(jax.tree.leaves(items)[0].shape[:1], bool)
        state = replay.insert(state, items, valid)
        batch = replay.sample(state, key, batch_size, prioritized, ALPHA, BETA)
        if prioritized:
            td = stand_in_td(batch.items, batch.weights)
            state = replay.update_priorities(state, batch.indices, td, EPS)
        return state, jnp.sum(batch.weights) + jnp.sum(batch.items["reward"])

    return state, cycle


def flashbax_cycle(capacity: int, batch_size: int, example: Any, device: str) -> tuple[Any, Cycle]:
    # Imported here so that `--impls td3x-per td3x-uniform` runs where flashbax is not installed.
    import flashbax
    from flashbax.buffers import prioritised_item_buffer, prioritised_trajectory_buffer

    # flashbax falls back to its "cpu" path when the named device is absent; accept any device
    # so that its GPU/TPU path (bincount) can be timed here too.
    with (
        mock.patch.object(prioritised_item_buffer, "validate_device", lambda _: True),
        mock.patch.object(prioritised_trajectory_buffer, "validate_device", lambda _: True),
    ):
        buffer = flashbax.make_prioritised_item_buffer(
            max_length=capacity,
            min_length=1,
            sample_batch_size=batch_size,
            add_batches=True,
            priority_exponent=ALPHA,
            device=device,
        )
    state = buffer.init(example)

    def cycle(state: Any, key: jax.Array, items: Any) -> tuple[Any, jax.Array]:
        state = buffer.add(state, items)
        batch = buffer.sample(state, key)
        probs = batch.probabilities
        weights = (jnp.min(probs) / probs) ** BETA
        td = stand_in_td(batch.experience, weights)
        state = buffer.set_priorities(state, batch.indices, jnp.abs(td) + EPS)
        return state, jnp.sum(weights) + jnp.sum(batch.experience["reward"])

    return state, cycle


IMPLEMENTATIONS: dict[str, Callable[[int, int, Any], tuple[Any, Cycle]]] = {
    "td3x-per": lambda c, b, e: td3x_cycle(c, b, e, prioritized=True),
    "td3x-tree": lambda c, b, e: td3x_cycle(c, b, e, prioritized=True, tree=True),
    "fbx-scan": lambda c, b, e: flashbax_cycle(c, b, e, device="cpu"),
    "fbx-bincount": lambda c, b, e: flashbax_cycle(c, b, e, device="gpu"),
    "td3x-uniform": lambda c, b, e: td3x_cycle(c, b, e, prioritized=False),
}


def time_cycle(name: str, capacity: int, batch_size: int, args: argparse.Namespace) -> float:
    """Median ms per cycle of one implementation at one size (after two warm-up calls)."""
    example = example_transition(args.obs_dim, args.act_dim)
    state, cycle = IMPLEMENTATIONS[name](capacity, batch_size, example)
    step = jax.jit(cycle, donate_argnums=0)
    key = jax.random.key(0)
    k_items, key = jax.random.split(key)
    items = jax.tree.map(
        lambda x: jax.random.normal(k_items, (args.insert_size, *x.shape), x.dtype), example
    )
    keys = jax.random.split(key, args.repeats + 2)
    for i in range(2):
        state, out = step(state, keys[i], items)
    jax.block_until_ready((state, out))
    times = []
    for i in range(args.repeats):
        t0 = time.perf_counter()
        state, out = step(state, keys[i + 2], items)
        jax.block_until_ready((state, out))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacities", nargs="+", type=int, default=[10_000, 100_000])
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[256, 4096])
    parser.add_argument("--insert-size", type=int, default=1024, help="rows inserted per cycle")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--obs-dim", type=int, default=32)
    parser.add_argument("--act-dim", type=int, default=6)
    parser.add_argument(
        "--impls", nargs="+", default=list(IMPLEMENTATIONS), choices=list(IMPLEMENTATIONS)
    )
    args = parser.parse_args()
    device = jax.devices()[0]
    uses_flashbax = any(n.startswith("fbx") for n in args.impls)
    flashbax_version = importlib.metadata.version("flashbax") if uses_flashbax else "unused"
    print(
        f"jax {jax.__version__}, flashbax {flashbax_version}, python "
        f"{platform.python_version()}, device {device.platform}: {device.device_kind}"
    )
    print(
        f"insert {args.insert_size} rows/cycle, obs_dim {args.obs_dim}, act_dim {args.act_dim}, "
        f"alpha {ALPHA}, beta {BETA}; median ms per insert+sample+update cycle "
        f"over {args.repeats} repeats"
    )
    header = f"{'capacity':>9} {'batch':>6} " + " ".join(f"{n:>12}" for n in args.impls)
    ratios = [n for n in args.impls if n != "td3x-per" and "td3x-per" in args.impls]
    header += "".join(f" {n + '/td3x':>17}" for n in ratios)
    print(header)
    for capacity in args.capacities:
        for batch_size in args.batch_sizes:
            if batch_size > capacity:
                continue
            ms = {n: time_cycle(n, capacity, batch_size, args) for n in args.impls}
            row = f"{capacity:>9} {batch_size:>6} " + " ".join(
                f"{ms[n]:>12.2f}" for n in args.impls
            )
            row += "".join(f" {ms[n] / ms['td3x-per']:>17.1f}" for n in ratios)
            print(row, flush=True)


if __name__ == "__main__":
    main()
