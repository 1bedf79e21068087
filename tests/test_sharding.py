"""Data-parallel training on 4 simulated CPU devices equals one device; checkpoints move between them.

XLA's device count is fixed when jax starts, so the checks run in a child process started with
``XLA_FLAGS=--xla_force_host_platform_device_count=4``; this file is also that child's script.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest

DEVICES = 4


def _child(tmp: Path) -> None:
    import jax
    import numpy as np

    import td3x
    from td3x.training import checkpoint, sharding
    from td3x.training.config import TrainConfig, default_hparams
    from td3x.training.loop import make_train

    assert len(jax.devices()) == DEVICES, jax.devices()
    config = TrainConfig(
        num_envs=8,
        total_env_steps=1024,
        steps_per_epoch=4,
        prefill_env_steps=128,
        updates_per_step=2,
        batch_size=32,
        buffer_capacity=512,
        actor_hidden=(32, 32),
        critic_hidden=(32, 32),
        eval_envs=8,
    )
    hparams = default_hparams()
    env = td3x.make_env("open", pool_size=64, filter_order=0)
    trainer = make_train(config, env)
    key = jax.random.PRNGKey(3)

    def two_epochs(init, epoch, evaluate):
        state = init(key, hparams)
        for _ in range(2):
            state, metrics = epoch(state, hparams)
        return state, metrics, evaluate(state, jax.random.PRNGKey(1))

    single = two_epochs(
        jax.jit(trainer.init), jax.jit(trainer.epoch, donate_argnums=0), jax.jit(trainer.evaluate)
    )
    mesh = sharding.make_mesh(DEVICES)
    sharded = sharding.shard_trainer(trainer, config, hparams, mesh)
    multi = two_epochs(sharded.init, sharded.epoch, sharded.evaluate)

    # The env batch and the buffer rows really are split over the 4 devices.
    obs = multi[0].env_state.obs
    assert len(obs.sharding.device_set) == DEVICES
    assert obs.addressable_shards[0].data.shape[0] == config.num_envs // DEVICES
    assert multi[0].buffer.priorities.addressable_shards[0].data.shape == (512 // DEVICES,)
    # Same numbers as one device (float sums may be reordered across devices).
    for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(multi), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)

    # A checkpoint written from 4 devices restores on 1, and the other way round.
    checkpoint.save(tmp / "four", 2, multi[0], {})
    one_target = jax.eval_shape(trainer.init, key, hparams)
    restored_one, _ = checkpoint.restore(tmp / "four", 2, one_target)
    assert len(restored_one.env_state.obs.sharding.device_set) == 1
    for a, b in zip(jax.tree.leaves(multi[0]), jax.tree.leaves(restored_one), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    checkpoint.save(tmp / "one", 2, single[0], {})
    four_target = sharding.abstract_state(sharded, trainer, hparams)
    restored_four, _ = checkpoint.restore(tmp / "one", 2, four_target)
    assert len(restored_four.env_state.obs.sharding.device_set) == DEVICES
    for a, b in zip(jax.tree.leaves(single[0]), jax.tree.leaves(restored_four), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # And training continues from the restored sharded state.
    state, metrics = sharded.epoch(restored_four, hparams)
    assert np.isfinite(float(metrics["train/critic_loss"]))

    # A population (a vmapped train over 4 seeds) split along its member axis equals one device.
    # (4 epochs: float differences of reordered sums grow with the length of the run.) On
    # test_train's 1-D probe, as the sweep's own population tests: the split is the trainer's, and
    # the arm's whole-run compile, twice (one device, then four), would double this child's time.
    from test_train import PointMass

    short = make_train(dataclasses.replace(config, total_env_steps=256, eval_every=4), PointMass())
    population = jax.jit(jax.vmap(short.train, in_axes=(0, None)))
    keys = jax.vmap(jax.random.PRNGKey)(jax.numpy.arange(DEVICES))
    alone = population(keys, hparams)
    split_keys = sharding.shard_leading(keys, mesh)
    together = population(split_keys, hparams)
    assert len(together[0].key.sharding.device_set) == DEVICES
    # Ints (counters, buffer pointers, keys) exactly; floats to float32 noise (1 of ~2k network
    # weights differed by 4e-5 after 4 epochs in the trial run).
    for a, b in zip(jax.tree.leaves(alone), jax.tree.leaves(together), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4)
        else:
            np.testing.assert_array_equal(a, b)

    try:
        sharding.shard_trainer(
            trainer, TrainConfig(**{**config.__dict__, "num_envs": 6}), hparams, mesh
        )
    except ValueError as err:
        assert "num_envs=6" in str(err) and "4 devices" in str(err), err
    else:
        raise AssertionError("num_envs=6 on 4 devices was accepted")
    print("SHARDING-OK")


def test_four_devices_equal_one_and_checkpoints_move_between_them(tmp_path):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={DEVICES}"
    )
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, __file__, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0 and "SHARDING-OK" in proc.stdout, proc.stdout + proc.stderr[-4000:]


def test_mesh_larger_than_the_devices_is_a_clear_error():
    from td3x.training import sharding

    with pytest.raises(ValueError, match="num_devices must be an int in"):
        sharding.make_mesh(10_000)


if __name__ == "__main__":
    _child(Path(sys.argv[1]))
