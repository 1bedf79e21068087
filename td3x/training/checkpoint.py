"""Checkpoints of the whole training state: atomic, checked on restore, portable across devices.

The module is generic: ``save`` takes any pytree of arrays (``jax.Array``, ``numpy.ndarray`` or
numpy scalars; int, uint32 and bool leaves included) and ``restore`` puts it back into the
structure of a target pytree. A checkpoint directory, written by one process at a time, looks
like::

    directory/
      step_0000001000/            committed checkpoint; the only kind that is ever loaded
        arrays/                   the non-empty leaves, written by orbax (one entry per leaf)
        manifest.json             one entry per leaf: path, shape, dtype, PRNG impl
        metadata.json             the caller's metadata plus "step" and "versions"
        COMMIT                    written last, just before the rename below
      step_0000002000.tmp/        a save in progress, or one a kill cut short: ignored
      step_0000000500.deleting/   a pruned checkpoint being removed: ignored

Atomicity. orbax 0.12's synchronous ``Checkpointer`` writes ``arrays`` into
``arrays.orbax-checkpoint-tmp`` and renames it on finalize (``AtomicRenameTemporaryPath``, the
default on local file systems), but that covers only the arrays, not the manifest and metadata
written beside them, and it does not fsync. So ``save`` adds its own commit: everything is
written into ``step_N.tmp``, every file and directory is fsynced, ``COMMIT`` is written, and
the directory is renamed to ``step_N`` with ``os.replace`` (atomic on POSIX). A process killed
at any moment (SIGKILL, OOM kill, preemption) leaves either no ``step_N`` or a complete one;
``latest_step`` and ``restore`` consider only directories named ``step_N`` that hold ``COMMIT``.
Leftover ``.tmp`` and ``.deleting`` directories are removed by the next ``save``. Saves are
synchronous: no background thread can be cut off without the caller knowing.

PRNG keys. Typed keys (``jax.random.key``) are supported: their ``key_data`` is stored with the
impl name and they come back as typed keys when the target leaf is a typed key. Raw uint32 key
data (``jax.random.PRNGKey``, ``jax.random.key_data(key)``) is an ordinary uint32 leaf.

Device portability. Leaves are restored with the sharding of the target leaf when it has one (a
``jax.Array``, or a ``jax.ShapeDtypeStruct`` with ``sharding``), else on ``jax.devices()[0]`` of
the restoring process; ``numpy`` target leaves come back as numpy arrays. The device count or
sharding that wrote a checkpoint does not matter.
"""

import dataclasses
import json
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from td3x import files

MANIFEST_FORMAT = 1
"""Version of ``manifest.json``; ``restore`` refuses any other."""

_ARRAYS = "arrays"
_MANIFEST = "manifest.json"
_METADATA = "metadata.json"
_COMMIT = "COMMIT"
_TMP = ".tmp"
_DELETING = ".deleting"
_STEP_RE = re.compile(r"step_(\d+)")
_STALE_RE = re.compile(r"step_\d+(\.tmp|\.deleting)")
_MAX_LISTED = 20
_VERSIONED_PACKAGES = ("jax", "jaxlib", "numpy", "orbax-checkpoint", "flax")


@dataclasses.dataclass(frozen=True)
class _LeafSpec:
    """What a leaf of a pytree is, as far as a checkpoint is concerned.

    Attributes:
        path: ``jax.tree_util.keystr`` of the leaf's key path, e.g. ``".params['actor']"``.
        dtype: dtype name, e.g. ``"float32"``, or ``"key<fry>"`` for a typed PRNG key.
        shape: shape of the leaf (for a typed key, the shape of the key array).
        prng_impl: PRNG impl name of a typed key leaf, else None.
        data_shape: shape of the stored array (``key_data`` shape for a typed key).
        data_dtype: dtype of the stored array (uint32 for a typed key).
    """

    path: str
    dtype: str
    shape: tuple[int, ...]
    prng_impl: str | None
    data_shape: tuple[int, ...]
    data_dtype: np.dtype

    @property
    def size(self) -> int:
        """Number of elements of the stored array."""
        return int(np.prod(self.data_shape, dtype=np.int64))

    def describe(self) -> str:
        """Returns ``dtype[shape]``, as used in error messages."""
        return f"{self.dtype}[{','.join(map(str, self.shape))}]"


# ---------------------------------------------------------------- leaves


def _is_prng_key(leaf: Any) -> bool:
    return jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def _leaf_spec(path: str, leaf: Any, *, abstract_ok: bool) -> _LeafSpec:
    """Describes one leaf; raises TypeError naming ``path`` for anything that is not an array."""
    allowed: tuple[type, ...] = (jax.Array, np.ndarray, np.generic)
    if abstract_ok:
        allowed += (jax.ShapeDtypeStruct,)
    if not isinstance(leaf, allowed) or (
        isinstance(leaf, np.ndarray | np.generic) and leaf.dtype == object
    ):
        raise TypeError(
            f"leaf {path} is a {type(leaf).__name__}; checkpoint leaves must be jax or numpy "
            "arrays (store a Python number as e.g. jnp.asarray(x, jnp.int32))"
        )
    shape = tuple(int(d) for d in np.shape(leaf))
    if _is_prng_key(leaf):
        data = jax.eval_shape(jax.random.key_data, jax.ShapeDtypeStruct(shape, leaf.dtype))
        impl = str(jax.random.key_impl(leaf)) if isinstance(leaf, jax.Array) else None
        return _LeafSpec(path, str(leaf.dtype), shape, impl, tuple(data.shape), data.dtype)
    dtype = np.dtype(leaf.dtype)
    return _LeafSpec(path, str(dtype), shape, None, shape, dtype)


def _flatten(tree: Any, *, abstract_ok: bool) -> tuple[list[tuple[_LeafSpec, Any]], Any]:
    """Flattens ``tree`` into (spec, leaf) pairs in tree order, and its treedef."""
    pairs, treedef = jax.tree_util.tree_flatten_with_path(tree)
    specs = [
        (_leaf_spec(jax.tree_util.keystr(p), leaf, abstract_ok=abstract_ok), leaf)
        for p, leaf in pairs
    ]
    return specs, treedef


def _store_name(index: int) -> str:
    return f"leaf_{index:06d}"


# ---------------------------------------------------------------- files


def _write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _fsync_tree(root: Path) -> None:
    """Calls fsync on every file and directory under ``root`` (a commit survives a host crash)."""
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        files.fsync_dir(Path(dirpath))


def _to_json(obj: Any, what: str) -> str:
    try:
        return json.dumps(obj, indent=2, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} is not JSON-serializable: {e}") from e


def _step_dir(directory: Path, step: int) -> Path:
    return directory / f"step_{step:010d}"


def _committed_steps(directory: Path) -> dict[int, Path]:
    """Maps each committed step in ``directory`` to its checkpoint directory."""
    if not directory.is_dir():
        return {}
    steps = {}
    for path in directory.iterdir():
        match = _STEP_RE.fullmatch(path.name)
        if match and (path / _COMMIT).is_file():
            steps[int(match.group(1))] = path
    return steps


def _remove_stale(directory: Path) -> None:
    """Removes ``step_N.tmp`` (cut-short saves) and ``step_N.deleting`` (cut-short prunes)."""
    for path in directory.iterdir():
        if _STALE_RE.fullmatch(path.name) and path.is_dir():
            shutil.rmtree(path)


def _prune(directory: Path, max_to_keep: int | None) -> None:
    """Deletes all but the ``max_to_keep`` highest committed steps (rename first, then rmtree)."""
    if max_to_keep is None:
        return
    steps = sorted(_committed_steps(directory).items())
    for _, path in steps[: max(len(steps) - max_to_keep, 0)]:
        doomed = path.with_name(path.name + _DELETING)
        os.replace(path, doomed)
        shutil.rmtree(doomed)


def _commit(tmp: Path, final: Path, step: int) -> None:
    """Writes ``COMMIT`` into the fully written ``tmp`` and renames it to ``final``."""
    _write_text(tmp / _COMMIT, f"{step}\n")
    files.fsync_dir(tmp)
    os.replace(tmp, final)
    files.fsync_dir(final.parent)


def _orbax_checkpointer() -> ocp.Checkpointer:
    # The synchronous Checkpointer: save() returns only after orbax finalized (renamed) its dir.
    return ocp.Checkpointer(ocp.StandardCheckpointHandler())


# ---------------------------------------------------------------- checkpoints


def _check_step(step: Any) -> None:
    if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
        raise ValueError(f"step must be a non-negative int, got {step!r}")


def save(
    directory: str | os.PathLike,
    step: int,
    state_pytree: Any,
    metadata: Mapping[str, Any],
    *,
    max_to_keep: int | None = 3,
) -> Path:
    """Atomically writes a checkpoint of the whole training state.

    Everything is validated before anything is written. The checkpoint becomes visible to
    ``latest_step``/``restore`` only once complete (see the module docstring); leftovers of
    earlier cut-short saves are removed first, and after the commit all but the
    ``max_to_keep`` highest steps are deleted.

    Args:
        directory: checkpoint directory of the run (created if missing). One writer at a time.
        step: training step of the state (a non-negative int), greater than every step already
            committed in ``directory``; saving at or below the latest step is refused, since
            ``latest_step`` would otherwise return a checkpoint of a different run history.
        state_pytree: any pytree (dicts, lists, flax struct dataclasses, NamedTuples) whose
            leaves are ``jax.Array`` (typed PRNG keys and sharded arrays included),
            ``numpy.ndarray`` or numpy scalars.
        metadata: JSON-serializable dict (e.g. the config). The keys "step" and "versions" are
            set by ``save`` (the step, and Python/jax/jaxlib/numpy/orbax/flax versions).
        max_to_keep: number of committed checkpoints kept, highest steps first; None keeps all.

    Returns:
        The committed checkpoint directory ``directory/step_<step:010d>``.

    Raises:
        ValueError: bad ``step``/``max_to_keep``, metadata not JSON-serializable, or ``step``
            not above the latest committed step.
        TypeError: a leaf that is not an array (message names its path), or metadata that is
            not a mapping.
        FileExistsError: ``step_<step>`` exists without ``COMMIT`` (not written by ``save``).
    """
    directory = Path(directory)
    _check_step(step)
    step = int(step)
    if max_to_keep is not None and (
        isinstance(max_to_keep, bool) or not isinstance(max_to_keep, int) or max_to_keep < 1
    ):
        raise ValueError(f"max_to_keep must be a positive int or None, got {max_to_keep!r}")
    if not isinstance(metadata, Mapping):
        raise TypeError(f"metadata must be a mapping, got {type(metadata).__name__}")
    leaves, _ = _flatten(state_pytree, abstract_ok=False)
    metadata_text = _to_json(
        {**metadata, "step": step, "versions": files.package_versions(_VERSIONED_PACKAGES)},
        "metadata",
    )
    latest = latest_step(directory)
    if latest is not None and step <= latest:
        raise ValueError(
            f"step {step} is not above the latest committed step {latest} in {directory}; "
            "use a new directory (or remove the later checkpoints) to branch a run"
        )

    entries, arrays = [], {}
    for index, (spec, leaf) in enumerate(leaves):
        key = _store_name(index) if spec.size else None
        if key is not None:
            arrays[key] = jax.random.key_data(leaf) if spec.prng_impl else leaf
        entries.append(
            {
                "path": spec.path,
                "key": key,
                "dtype": spec.dtype,
                "shape": list(spec.shape),
                "prng_impl": spec.prng_impl,
            }
        )
    manifest_text = _to_json({"format": MANIFEST_FORMAT, "leaves": entries}, "manifest")

    final = _step_dir(directory, step)
    if final.exists():
        raise FileExistsError(f"{final} exists but holds no {_COMMIT}; it is not ours to replace")
    directory.mkdir(parents=True, exist_ok=True)
    _remove_stale(directory)
    tmp = final.with_name(final.name + _TMP)
    tmp.mkdir()
    try:
        if arrays:  # orbax refuses zero-size arrays; those live in the manifest only
            _orbax_checkpointer().save(
                (tmp / _ARRAYS).absolute(), args=ocp.args.StandardSave(arrays)
            )
        _write_text(tmp / _MANIFEST, manifest_text)
        _write_text(tmp / _METADATA, metadata_text)
        _fsync_tree(tmp)
        _commit(tmp, final, step)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _prune(directory, max_to_keep)
    return final


def latest_step(directory: str | os.PathLike) -> int | None:
    """Returns the highest committed step in ``directory``.

    Args:
        directory: checkpoint directory of a run; it need not exist.

    Returns:
        The step, or None if there is no committed checkpoint (partial saves never count).
    """
    steps = _committed_steps(Path(directory))
    return max(steps) if steps else None


def _describe_entry(entry: dict[str, Any]) -> str:
    return f"{entry['dtype']}[{','.join(map(str, entry['shape']))}]"


def _mismatches(saved: dict[str, dict], target: list[_LeafSpec], where: str) -> list[str]:
    """Lists every difference between the saved manifest and the target's leaves."""
    problems = []
    target_paths = {spec.path for spec in target}
    for spec in target:
        entry, want = saved.get(spec.path), spec.describe()
        if entry is None:
            problems.append(f"missing leaf {spec.path}: the target has {want}, {where} has none")
        elif (got := _describe_entry(entry)) != want:
            problems.append(f"leaf {spec.path}: {where} has {got}, the target expects {want}")
    for path, entry in saved.items():
        if path not in target_paths:
            got = _describe_entry(entry)
            problems.append(f"extra leaf {path}: {where} has {got}, the target has none")
    return problems


def _placement(leaf: Any) -> jax.sharding.Sharding | None:
    """Sharding for a restored leaf: the target's own, else the default device; None = numpy."""
    if isinstance(leaf, np.ndarray | np.generic):
        return None
    sharding = getattr(leaf, "sharding", None)
    return sharding if sharding is not None else jax.sharding.SingleDeviceSharding(jax.devices()[0])


def restore(
    directory: str | os.PathLike, step: int | None, target_pytree: Any
) -> tuple[Any, dict[str, Any]]:
    """Restores a committed checkpoint into the structure of ``target_pytree``.

    The whole structure is checked before any array is read: every leaf path, shape and dtype
    must match exactly (no casting, no partial restore). Values come back bit for bit.

    Args:
        directory: checkpoint directory of a run.
        step: the step to restore, or None for ``latest_step(directory)``.
        target_pytree: an example of the state, concrete or abstract (e.g. the freshly
            initialized state, or ``jax.eval_shape`` of the init). A ``jax.Array`` leaf, or a
            ``jax.ShapeDtypeStruct`` with a sharding, is restored with that sharding; one without
            a sharding on ``jax.devices()[0]``; a numpy leaf as numpy. A typed-key leaf gets a
            typed key back.

    Returns:
        ``(state, metadata)``: the state with the target's structure, and the saved metadata
        (the caller's keys plus "step" and "versions").

    Raises:
        FileNotFoundError: no committed checkpoint for ``step`` (the message lists the
            committed ones).
        ValueError: missing leaf, extra leaf, wrong shape or wrong dtype, each named by its
            path (all differences listed), or an unknown manifest format.
        TypeError: a target leaf that is not an array (named by its path).
    """
    directory = Path(directory)
    committed = _committed_steps(directory)
    if step is None and committed:
        step = max(committed)
    if step not in committed:
        raise FileNotFoundError(
            f"no committed checkpoint for step {step} in {directory}; "
            f"committed steps: {sorted(committed)}"
        )
    path = committed[step]
    manifest = json.loads((path / _MANIFEST).read_text(encoding="utf-8"))
    if manifest.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{path / _MANIFEST} has format {manifest.get('format')!r}, expected 1")
    saved = {entry["path"]: entry for entry in manifest["leaves"]}
    leaves, treedef = _flatten(target_pytree, abstract_ok=True)
    problems = _mismatches(saved, [spec for spec, _ in leaves], f"checkpoint step {step}")
    if problems:
        shown = problems[:_MAX_LISTED] + (
            [f"... and {len(problems) - _MAX_LISTED} more"] if len(problems) > _MAX_LISTED else []
        )
        raise ValueError(
            f"checkpoint {path} does not match the target structure:\n  " + "\n  ".join(shown)
        )

    placements = [_placement(leaf) for _, leaf in leaves]
    requests = {}
    for (spec, _), sharding in zip(leaves, placements, strict=True):
        key = saved[spec.path]["key"]
        if key is None:
            continue
        if sharding is None:
            requests[key] = np.empty(spec.data_shape, spec.data_dtype)
        else:
            requests[key] = jax.ShapeDtypeStruct(
                spec.data_shape, spec.data_dtype, sharding=sharding
            )
    arrays = {}
    if requests:
        arrays = _orbax_checkpointer().restore(
            (path / _ARRAYS).absolute(), args=ocp.args.StandardRestore(requests)
        )

    out = []
    for (spec, leaf), sharding in zip(leaves, placements, strict=True):
        entry = saved[spec.path]
        if entry["key"] is not None:
            value = arrays[entry["key"]]
        elif sharding is None:
            value = np.zeros(spec.data_shape, spec.data_dtype)
        else:
            value = jax.device_put(np.zeros(spec.data_shape, spec.data_dtype), sharding)
        if entry["prng_impl"] is not None:
            value = jax.random.wrap_key_data(value, impl=entry["prng_impl"])
        elif isinstance(leaf, np.generic):
            value = np.asarray(value)[()]
        out.append(value)
    metadata = json.loads((path / _METADATA).read_text(encoding="utf-8"))
    return jax.tree_util.tree_unflatten(treedef, out), metadata
