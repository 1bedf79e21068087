"""Tests for td3x.training.checkpoint: bitwise round trip, structure checks, kills mid-save, pruning,
device-count portability and the policy file."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization, struct

from td3x.evaluation import policy_file
from td3x.training import checkpoint


@struct.dataclass
class Inner:
    kernel: jax.Array
    count: jax.Array


@struct.dataclass
class State:
    params: dict
    inner: Inner
    key: jax.Array
    raw_key: jax.Array
    flags: jax.Array
    buffer: tuple


def _random_bits(seed: int, shape: tuple[int, ...], dtype) -> np.ndarray:
    """Arrays whose bytes are uniform random: float32 ones include NaN payloads and denormals."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, 2**32, size=shape, dtype=np.uint32).view(dtype)


def _state(seed: int = 0) -> State:
    bits = _random_bits(seed, (4, 3), np.float32)
    bits.flat[:3] = [np.nan, -0.0, np.float32(1e-42)]
    return State(
        params={"actor": {"w": jnp.asarray(bits)}, "critic": {"b": jnp.arange(5, dtype=jnp.int32)}},
        inner=Inner(
            kernel=jnp.asarray(_random_bits(seed + 1, (2, 2), np.float32)),
            count=jnp.int32(-7),
        ),
        key=jax.random.key(seed + 3),
        raw_key=jax.random.key_data(jax.random.key(seed + 4)),
        flags=jnp.array([True, False, True]),
        buffer=(
            _random_bits(seed + 2, (6,), np.uint32),
            np.zeros((0, 4), np.float32),
            np.float32(2.5),
        ),
    )


def _assert_bitwise(actual, expected) -> None:
    leaves_a, tree_a = jax.tree_util.tree_flatten(actual)
    leaves_e, tree_e = jax.tree_util.tree_flatten(expected)
    assert tree_a == tree_e
    for a, e in zip(leaves_a, leaves_e, strict=True):
        assert isinstance(a, jax.Array) == isinstance(e, jax.Array)
        if jax.dtypes.issubdtype(e.dtype, jax.dtypes.prng_key):
            assert a.dtype == e.dtype
            a, e = jax.random.key_data(a), jax.random.key_data(e)
        a, e = np.asarray(a), np.asarray(e)
        assert a.dtype == e.dtype and a.shape == e.shape
        assert a.tobytes() == e.tobytes()


def test_round_trip_is_bitwise_with_metadata(tmp_path):
    state = _state()
    config = {"lr": 3e-4, "hidden": [256, 256], "scene": "shelf"}
    path = checkpoint.save(tmp_path, 12, state, {"config": config})

    assert path == tmp_path / "step_0000000012"
    assert checkpoint.latest_step(tmp_path) == 12
    for target in (_state(seed=9), jax.eval_shape(lambda: _state(seed=9))):
        restored, metadata = checkpoint.restore(tmp_path, 12, target)
        _assert_bitwise(restored.params, state.params)
        _assert_bitwise(restored.inner, state.inner)
        _assert_bitwise(restored.key, state.key)
        _assert_bitwise(restored.raw_key, state.raw_key)
        _assert_bitwise(restored.flags, state.flags)
        assert restored.key.dtype == state.key.dtype  # typed key stays typed
        assert metadata["config"] == config and metadata["step"] == 12
        assert metadata["versions"]["jax"] == jax.__version__
    # A concrete numpy target leaf comes back as numpy, scalars as numpy scalars.
    restored, _ = checkpoint.restore(tmp_path, None, _state(seed=9))
    _assert_bitwise(restored.buffer, state.buffer)
    assert isinstance(restored.buffer[0], np.ndarray) and isinstance(restored.buffer[2], np.float32)


@pytest.mark.parametrize(
    ("make_target", "message"),
    [
        (
            lambda s: s.replace(params={**s.params, "target": {"w": jnp.zeros(2)}}),
            r"missing leaf .params['target']['w']: the target has float32[2], checkpoint step 1 "
            r"has none",
        ),
        (
            lambda s: s.replace(params={"actor": s.params["actor"]}),
            r"extra leaf .params['critic']['b']: checkpoint step 1 has int32[5], the target has "
            r"none",
        ),
        (
            lambda s: s.replace(inner=s.inner.replace(kernel=jnp.zeros((2, 3)))),
            r"leaf .inner.kernel: checkpoint step 1 has float32[2,2], the target expects "
            r"float32[2,3]",
        ),
        (
            lambda s: s.replace(inner=s.inner.replace(count=jnp.uint32(0))),
            r"leaf .inner.count: checkpoint step 1 has int32[], the target expects uint32[]",
        ),
        (
            lambda s: s.replace(key=jax.random.key_data(s.key)),
            r"leaf .key: checkpoint step 1 has key<fry>[], the target expects uint32[2]",
        ),
    ],
    ids=["missing", "extra", "shape", "dtype", "typed-key-vs-raw"],
)
def test_restore_refuses_structure_mismatch_naming_the_leaf(tmp_path, make_target, message):
    checkpoint.save(tmp_path, 1, _state(), {})
    with pytest.raises(ValueError, match=re.escape(message)):
        checkpoint.restore(tmp_path, 1, make_target(_state(seed=5)))


def test_restore_lists_every_mismatch_at_once(tmp_path):
    checkpoint.save(tmp_path, 1, {"a": jnp.zeros(2), "b": jnp.zeros(3)}, {})
    with pytest.raises(ValueError) as info:
        checkpoint.restore(tmp_path, 1, {"a": jnp.zeros(4), "c": jnp.zeros(3)})
    text = str(info.value)
    assert "leaf ['a']:" in text and "missing leaf ['c']" in text and "extra leaf ['b']" in text


def test_bad_inputs_write_nothing(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(TypeError, match=r"leaf \['steps'\] is a int"):
        checkpoint.save(run, 1, {"w": jnp.zeros(2), "steps": 3}, {})
    with pytest.raises(ValueError, match="not JSON-serializable"):
        checkpoint.save(run, 1, {"w": jnp.zeros(2)}, {"config": object()})
    with pytest.raises(ValueError, match="step must be a non-negative int"):
        checkpoint.save(run, -1, {"w": jnp.zeros(2)}, {})
    with pytest.raises(ValueError, match="max_to_keep"):
        checkpoint.save(run, 1, {"w": jnp.zeros(2)}, {}, max_to_keep=0)
    assert not run.exists()

    checkpoint.save(run, 5, {"w": jnp.ones(2)}, {"tag": "first"})
    before = sorted(p.relative_to(run) for p in run.rglob("*"))
    for step in (5, 4):
        with pytest.raises(ValueError, match="not above the latest committed step 5"):
            checkpoint.save(run, step, {"w": jnp.zeros(2)}, {"tag": "second"})
    assert sorted(p.relative_to(run) for p in run.rglob("*")) == before
    restored, metadata = checkpoint.restore(run, 5, {"w": jnp.zeros(2)})
    assert metadata["tag"] == "first" and np.array_equal(restored["w"], np.ones(2))
    with pytest.raises(FileNotFoundError, match=r"committed steps: \[5\]"):
        checkpoint.restore(run, 6, {"w": jnp.zeros(2)})


def test_max_to_keep_prunes_lowest_steps(tmp_path):
    for step in (1, 2, 3, 4, 5):
        checkpoint.save(tmp_path / "two", step, {"x": jnp.int32(step)}, {}, max_to_keep=2)
        checkpoint.save(tmp_path / "all", step, {"x": jnp.int32(step)}, {}, max_to_keep=None)
    assert sorted(os.listdir(tmp_path / "two")) == ["step_0000000004", "step_0000000005"]
    assert len(os.listdir(tmp_path / "all")) == 5
    restored, _ = checkpoint.restore(tmp_path / "two", 4, {"x": jnp.int32(0)})
    assert int(restored["x"]) == 4


def test_uncommitted_directories_are_never_loaded(tmp_path):
    checkpoint.save(tmp_path, 3, {"x": jnp.int32(3)}, {})
    complete = tmp_path / "step_0000000003"
    # A full copy without COMMIT (e.g. a manual copy cut short) and a finished-but-unrenamed tmp.
    no_commit = tmp_path / "step_0000000009"
    unrenamed = tmp_path / "step_0000000008.tmp"
    for fake in (no_commit, unrenamed):
        shutil.copytree(complete, fake)
    (no_commit / "COMMIT").unlink()
    assert (unrenamed / "COMMIT").exists()

    assert checkpoint.latest_step(tmp_path) == 3
    assert checkpoint.latest_step(tmp_path / "absent") is None
    with pytest.raises(FileNotFoundError):
        checkpoint.restore(tmp_path, 9, {"x": jnp.int32(0)})
    with pytest.raises(FileExistsError, match="holds no COMMIT"):
        checkpoint.save(tmp_path, 9, {"x": jnp.int32(9)}, {})
    checkpoint.save(tmp_path, 4, {"x": jnp.int32(4)}, {})
    assert not unrenamed.exists() and no_commit.exists()  # ours cleaned, foreign left alone


# ---------------------------------------------------------------- kill during save

_KILL_CHILD = """
import os, sys, time
from pathlib import Path
import jax.numpy as jnp
import importlib.util
spec = importlib.util.spec_from_file_location("checkpoint", os.environ["TD3X_CHECKPOINT_PY"])
checkpoint = importlib.util.module_from_spec(spec)
spec.loader.exec_module(checkpoint)

directory, phase, signal_file = sys.argv[1:4]

def block(*args, **kwargs):
    Path(signal_file).write_text(phase)
    time.sleep(600)

checkpoint.save(directory, 1, {"w": jnp.arange(6.0), "n": jnp.int32(1)}, {"s": 1}, max_to_keep=1)
if phase == "orbax":  # orbax wrote the arrays into its own tmp dir and is about to rename it
    from orbax.checkpoint._src.path import async_path
    async_path.rename = block
else:  # "commit": step_2.tmp is complete, COMMIT included, just not renamed yet
    replace = os.replace
    os.replace = lambda s, d, **k: block() if str(d).endswith("_0000000002") else replace(s, d, **k)
checkpoint.save(directory, 2, {"w": jnp.full((1_000_000,), 2.0), "n": jnp.int32(2)}, {"s": 2})
print("save finished without being killed", flush=True)
"""


def _child_env(**extra: str) -> dict[str, str]:
    # Children load checkpoint.py by path: it imports nothing from td3x, and the package
    # __init__ would import the whole env stack (brax, MJX) for nothing.
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.update(TD3X_CHECKPOINT_PY=checkpoint.__file__, JAX_PLATFORMS="cpu", **extra)
    return env


def test_sigkill_during_save_keeps_previous_checkpoint(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(_KILL_CHILD)
    children = {}
    for phase in ("orbax", "commit"):  # run concurrently: the cost is one jax import, not two
        children[phase] = subprocess.Popen(
            [sys.executable, str(script), str(tmp_path / phase), phase, f"{tmp_path}/{phase}.sig"],
            cwd=tmp_path,
            env=_child_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
    deadline = time.monotonic() + 300.0  # a hang guard: two jax imports on a loaded 2-core CPU
    for phase, child in children.items():
        # The child signals when it reaches its blocking point; the kill is never a timing race.
        while not (tmp_path / f"{phase}.sig").exists():
            assert child.poll() is None, child.stdout.read().decode()
            assert time.monotonic() < deadline, f"child {phase} never reached its blocking point"
            time.sleep(0.02)
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL

    target = {"w": jnp.zeros(6), "n": jnp.int32(0)}
    for phase in children:
        directory = tmp_path / phase
        partial = directory / "step_0000000002.tmp"
        assert partial.is_dir()
        if phase == "orbax":
            assert any(".orbax-checkpoint-tmp" in p.name for p in partial.iterdir())
        else:
            assert (partial / "COMMIT").exists()  # complete yet never renamed: still not loaded
        assert checkpoint.latest_step(directory) == 1
        restored, metadata = checkpoint.restore(directory, None, target)
        assert np.array_equal(restored["w"], np.arange(6.0)) and int(restored["n"]) == 1
        assert metadata["s"] == 1
        with pytest.raises(FileNotFoundError, match=r"committed steps: \[1\]"):
            checkpoint.restore(directory, 2, {"w": jnp.zeros(1_000_000), "n": jnp.int32(0)})
        # The next save removes what the kill left behind.
        checkpoint.save(directory, 2, target, {}, max_to_keep=1)
        assert os.listdir(directory) == ["step_0000000002"]


def test_interrupted_prune_leaves_newest_checkpoint(tmp_path, monkeypatch):
    checkpoint.save(tmp_path, 1, {"x": jnp.int32(1)}, {}, max_to_keep=1)

    def interrupted(path, **kwargs):  # save has no cleanup around the prune: same state as a kill
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint.shutil, "rmtree", interrupted)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save(tmp_path, 2, {"x": jnp.int32(2)}, {}, max_to_keep=1)
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["step_0000000001.deleting", "step_0000000002"]
    assert checkpoint.latest_step(tmp_path) == 2
    assert int(checkpoint.restore(tmp_path, None, {"x": jnp.int32(0)})[0]["x"]) == 2
    checkpoint.save(tmp_path, 3, {"x": jnp.int32(3)}, {}, max_to_keep=1)
    assert os.listdir(tmp_path) == ["step_0000000003"]


# ---------------------------------------------------------------- device counts

_SHARDED_SAVE = """
import os, sys
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
import importlib.util
spec = importlib.util.spec_from_file_location("checkpoint", os.environ["TD3X_CHECKPOINT_PY"])
checkpoint = importlib.util.module_from_spec(spec)
spec.loader.exec_module(checkpoint)

assert jax.device_count() == 4
mesh = Mesh(np.array(jax.devices()), ("d",))
rows = NamedSharding(mesh, P("d"))
state = {
    "x": jax.device_put(jnp.arange(32, dtype=jnp.float32).reshape(8, 4), rows),
    "keys": jax.device_put(jax.random.split(jax.random.key(1), 4), rows),
    "n": jax.device_put(jnp.int32(7), NamedSharding(mesh, P())),
}
assert len(state["x"].sharding.device_set) == 4
checkpoint.save(sys.argv[1], 1, state, {"devices": 4})
"""

_SHARDED_RESTORE = """
import json, os, sys
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
import importlib.util
spec = importlib.util.spec_from_file_location("checkpoint", os.environ["TD3X_CHECKPOINT_PY"])
checkpoint = importlib.util.module_from_spec(spec)
spec.loader.exec_module(checkpoint)

mesh = Mesh(np.array(jax.devices()), ("d",))
rows = NamedSharding(mesh, P("d"))
target = {
    "x": jax.ShapeDtypeStruct((8, 4), jnp.float32, sharding=rows),
    "keys": jax.ShapeDtypeStruct((4,), jax.random.key(0).dtype, sharding=rows),
    "n": jax.ShapeDtypeStruct((), jnp.int32, sharding=NamedSharding(mesh, P())),
}
state, _ = checkpoint.restore(sys.argv[1], 1, target)
print(json.dumps({
    "x": np.asarray(state["x"]).tolist(),
    "keys": np.asarray(jax.random.key_data(state["keys"])).tolist(),
    "n": int(state["n"]),
    "x_devices": len(state["x"].sharding.device_set),
    "x_shards": len(state["x"].addressable_shards),
}))
"""


def _expected_sharded_state() -> dict:
    return {
        "x": np.arange(32, dtype=np.float32).reshape(8, 4),
        "keys": np.asarray(jax.random.key_data(jax.random.split(jax.random.key(1), 4))),
        "n": 7,
    }


def test_checkpoints_move_between_device_counts(tmp_path):
    expected = _expected_sharded_state()
    one_device = tmp_path / "one"
    checkpoint.save(
        one_device,
        1,
        {
            "x": jnp.asarray(expected["x"]),
            "keys": jax.random.split(jax.random.key(1), 4),
            "n": jnp.int32(7),
        },
        {},
    )
    env = _child_env(XLA_FLAGS="--xla_force_host_platform_device_count=4")
    writer = subprocess.Popen(
        [sys.executable, "-c", _SHARDED_SAVE, str(tmp_path / "four")],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    reader = subprocess.run(
        [sys.executable, "-c", _SHARDED_RESTORE, str(one_device)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert writer.wait(timeout=120) == 0, writer.stdout.read().decode()
    assert reader.returncode == 0, reader.stderr

    # 1 device -> 4 devices, restored sharded over all four.
    result = json.loads(reader.stdout.strip().splitlines()[-1])
    assert result["x_devices"] == 4 and result["x_shards"] == 4
    assert np.array_equal(result["x"], expected["x"])
    assert np.array_equal(result["keys"], expected["keys"]) and result["n"] == 7

    # 4 devices -> this process, restored whole onto its default device.
    target = {
        "x": jax.ShapeDtypeStruct((8, 4), jnp.float32),
        "keys": jax.ShapeDtypeStruct((4,), jax.random.key(0).dtype),
        "n": jax.ShapeDtypeStruct((), jnp.int32),
    }
    state, metadata = checkpoint.restore(tmp_path / "four", 1, target)
    assert metadata["devices"] == 4
    for leaf in jax.tree_util.tree_leaves(state):
        assert isinstance(leaf.sharding, jax.sharding.SingleDeviceSharding)
        assert leaf.sharding.device_set == {jax.devices()[0]}
    assert np.array_equal(state["x"], expected["x"])
    assert np.array_equal(jax.random.key_data(state["keys"]), expected["keys"])
    assert int(state["n"]) == 7


# ---------------------------------------------------------------- policy files


class Actor(nn.Module):
    hidden_sizes: tuple[int, ...]
    action_dim: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        for width in self.hidden_sizes:
            obs = nn.relu(nn.Dense(width)(obs))
        return jnp.tanh(nn.Dense(self.action_dim)(obs))


def test_policy_file_round_trip_rebuilds_the_actor(tmp_path):
    actor = Actor(hidden_sizes=(16, 8), action_dim=3)
    obs = jax.random.normal(jax.random.key(0), (4, 5))
    params = actor.init(jax.random.key(1), obs)
    path = tmp_path / "policy" / "actor.msgpack"
    meta = {"hidden_sizes": [16, 8], "obs_dim": 5, "action_dim": 3, "activation": "relu"}
    policy_file.export_policy(path, {"stale": jnp.zeros(1)}, {})  # replaced below
    assert policy_file.export_policy(path, params, meta) == path
    assert os.listdir(path.parent) == ["actor.msgpack"]

    loaded, metadata = policy_file.read_policy(path)
    _assert_bitwise(jax.tree_util.tree_map(np.asarray, params), loaded)
    assert {k: metadata[k] for k in meta} == meta
    assert metadata["param_shapes"] == {
        "params/Dense_0/bias": [16],
        "params/Dense_0/kernel": [5, 16],
        "params/Dense_1/bias": [8],
        "params/Dense_1/kernel": [16, 8],
        "params/Dense_2/bias": [3],
        "params/Dense_2/kernel": [8, 3],
    }
    rebuilt = Actor(tuple(metadata["hidden_sizes"]), metadata["action_dim"])
    assert np.array_equal(rebuilt.apply(loaded, obs), actor.apply(params, obs))


def test_load_policy_rejects_other_files(tmp_path):
    other = tmp_path / "other.msgpack"
    other.write_bytes(serialization.msgpack_serialize({"params": {"w": np.zeros(2)}}))
    with pytest.raises(ValueError, match="is not a td3x-policy/1 policy file"):
        policy_file.read_policy(other)
    with pytest.raises(TypeError, match="is a PRNG key"):
        policy_file.export_policy(tmp_path / "p.msgpack", {"k": jax.random.key(0)}, {})
