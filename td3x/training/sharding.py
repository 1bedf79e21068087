"""Data-parallel training over several devices with JAX's own sharding (GSPMD), no home-made runtime.

One `Mesh` with a single axis ``"data"`` spans the devices. The per-env arrays of a `TrainState`
(the env states, per-env noise scales, running episode sums) and the replay buffer's rows are split
along their leading axis; the networks, optimizer states, normalizer, PRNG key, counters and the
buffer's PER sum tree (where it keeps one) are replicated (`shard_trainer`). A population of runs
(`td3x.search.population`) splits along its member axis instead (`shard_leading`). The trainer's
functions are unchanged: jitted with these shardings as in- and output shardings, XLA partitions the
env step across devices, gathers each sampled batch and all-reduces the gradients, so an N-device
run computes the same numbers as the one-device run with the same total batch (up to the order of
floating-point sums).

Multi-host: call `initialize_distributed()` first in every process (one per host); then
``jax.devices()`` spans all hosts and the same mesh shards over all of them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from td3x.training.config import Hparams, TrainConfig
from td3x.training.loop import Trainer, TrainState

AXIS = "data"
"""The mesh axis the env batch and the buffer rows are split along."""


def make_mesh(num_devices: int | None = None) -> Mesh:
    """A one-axis mesh over the first ``num_devices`` devices (all of them when None).

    Raises:
      ValueError: ``num_devices`` is below 1 or above the number of devices present.
    """
    devices = jax.devices()
    n = len(devices) if num_devices is None else num_devices
    if not isinstance(n, int) or n < 1 or n > len(devices):
        raise ValueError(
            f"num_devices must be an int in [1, {len(devices)}] (devices present: "
            f"{len(devices)} {devices[0].platform}), got {num_devices!r}"
        )
    return Mesh(np.asarray(devices[:n]), (AXIS,))


def check_divisible(config: TrainConfig, mesh: Mesh) -> None:
    """Refuses a config whose env batch or buffer does not split evenly over the mesh.

    Raises:
      ValueError: naming the field and the nearest sizes that would split.
    """
    n = mesh.devices.size
    for name in ("num_envs", "buffer_capacity"):
        value = getattr(config, name)
        if value % n:
            lower, upper = value - value % n, value + n - value % n
            raise ValueError(
                f"TrainConfig.{name}={value} does not split over {n} devices; use a multiple of "
                f"{n}, e.g. {lower or upper} or {upper}"
            )


def state_shardings(state: TrainState, mesh: Mesh) -> TrainState:
    """The sharding of every leaf of a `TrainState` (concrete or from `jax.eval_shape`)."""
    split = NamedSharding(mesh, PartitionSpec(AXIS))
    whole = NamedSharding(mesh, PartitionSpec())

    def like(tree, sharding):
        return jax.tree.map(lambda _: sharding, tree)

    return state.replace(
        agent=like(state.agent, whole),
        buffer=state.buffer.replace(
            data=like(state.buffer.data, split),
            priorities=split,
            insert_pos=whole,
            size=whole,
            max_priority=whole,
            mass_tree=whole,
            tree_alpha=whole,
        ),
        env_state=like(state.env_state, split),
        normalizer=like(state.normalizer, whole),
        noise_scales=split,
        key=whole,
        iterations=whole,
        epoch=whole,
        episode_return=split,
        episode_length=split,
        curriculum=whole,
    )


@dataclasses.dataclass(frozen=True)
class ShardedTrainer:
    """A trainer's init, epoch and evaluate, jitted for a mesh.

    Attributes:
      init: ``init(key, hparams) -> TrainState``, laid out over the mesh.
      epoch: ``epoch(state, hparams) -> (state, metrics)``; the state passed in is donated.
      evaluate: ``evaluate(state, key) -> metrics``.
      shardings: the `TrainState` of shardings (pass it to `checkpoint.restore` targets).
      mesh: the mesh.
    """

    init: Callable
    epoch: Callable
    evaluate: Callable
    shardings: TrainState
    mesh: Mesh


def shard_trainer(
    trainer: Trainer, config: TrainConfig, hparams: Hparams, mesh: Mesh
) -> ShardedTrainer:
    """Jits a trainer's functions with the state split over ``mesh`` (see the module docstring).

    Args:
      trainer: from `make_train(config, env)`.
      config: its config (checked to split evenly).
      hparams: an example of the hyperparameters (only shapes are used).
      mesh: from `make_mesh`.

    Returns:
      The jitted functions and the state's shardings.
    """
    check_divisible(config, mesh)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), hparams)
    shardings = state_shardings(abstract, mesh)
    whole = NamedSharding(mesh, PartitionSpec())
    return ShardedTrainer(
        init=jax.jit(trainer.init, out_shardings=shardings),
        epoch=jax.jit(trainer.epoch, donate_argnums=0, out_shardings=(shardings, whole)),
        evaluate=jax.jit(trainer.evaluate, out_shardings=whole),
        shardings=shardings,
        mesh=mesh,
    )


def abstract_state(sharded: ShardedTrainer, trainer: Trainer, hparams: Hparams):
    """`jax.ShapeDtypeStruct`s of the state with the mesh's shardings (a checkpoint restore target)."""
    shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), hparams)
    return jax.tree.map(
        lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
        shapes,
        sharded.shardings,
    )


def shard_leading(tree, mesh: Mesh):
    """Places every leaf split along its leading axis over the mesh (e.g. a stacked population).

    A jitted, vmapped function called on such arrays runs each device's slice of the population on
    that device (GSPMD follows the input shardings).

    Raises:
      ValueError: a leading axis does not divide by the number of devices.
    """
    n = mesh.devices.size
    split = NamedSharding(mesh, PartitionSpec(AXIS))

    def put(leaf):
        if leaf.shape[0] % n:
            raise ValueError(
                f"a leading axis of {leaf.shape[0]} does not split over {n} devices; use a "
                f"multiple of {n}"
            )
        return jax.device_put(leaf, split)

    return jax.tree.map(put, tree)


def initialize_distributed(**kwargs) -> None:
    """Joins this process to a multi-host run (`jax.distributed.initialize`), before any jax work.

    With no arguments JAX reads the cluster from the environment (SLURM, Open MPI, TPU pods, or
    ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID``); keyword arguments go
    to `jax.distributed.initialize` as they are (``coordinator_address``, ``num_processes``,
    ``process_id``, ``local_device_ids``).
    """
    jax.distributed.initialize(**kwargs)
