"""Files td3x reads and writes: settings mappings, atomic writes, the versions that wrote them.

A settings file (a run config, a search space, a comparison) is a YAML or JSON mapping; lists are
read as tuples (hashable, as the settings dataclasses hold them) and written back as lists. A file
written with `write_atomic` is either the old one or the new one after a kill, never a torn one.
Plain Python only: every layer may use this module.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import platform
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any


def read_mapping(path: str | os.PathLike, what: str = "settings file") -> dict[str, Any]:
    """A YAML (``.yaml``/``.yml``) or JSON file's top-level mapping.

    Args:
      path: the file.
      what: what the file is, for the error message.

    Returns:
      The mapping (empty for an empty YAML file).

    Raises:
      FileNotFoundError: no such file.
      ValueError: the file is not valid YAML or JSON (the message names the file and the line),
        or does not hold a mapping.
    """
    text = Path(path).read_text()
    if str(path).endswith((".yaml", ".yml")):
        import yaml

        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f", line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            problem = getattr(err, "problem", None) or str(err)
            raise ValueError(f"{what} '{path}' is not valid YAML{where}: {problem}") from None
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(
                f"{what} '{path}' is not valid JSON, line {err.lineno}, column {err.colno}: "
                f"{err.msg}"
            ) from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} '{path}' must hold a mapping")
    return data


def as_tuples(value: Any) -> Any:
    """Lists as tuples, recursively (hashable choices and config values)."""
    if isinstance(value, list | tuple):
        return tuple(as_tuples(v) for v in value)
    return value


def as_lists(value: Any) -> Any:
    """Tuples as lists, recursively, mappings copied (what JSON and YAML writers take)."""
    if isinstance(value, tuple | list):
        return [as_lists(v) for v in value]
    if isinstance(value, Mapping):
        return {k: as_lists(v) for k, v in value.items()}
    return value


def strict_json(
    data: Any, indent: int | None = 2, default: Callable[[Any], Any] | None = None
) -> str:
    """JSON text any reader takes: NaN and infinities written as ``null``, not Python's tokens.

    Args:
      data: mappings, sequences and scalars (numpy scalars as their Python values).
      indent: as `json.dumps`'s.
      default: as `json.dumps`'s: what to write for any other object (None: refuse it).

    Returns:
      The text (`json.dumps` with ``allow_nan=False``).
    """

    def finite(value: Any) -> Any:
        if isinstance(value, Mapping):
            return {k: finite(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [finite(v) for v in value]
        if hasattr(value, "item") and not isinstance(value, str):
            value = value.item()
        if isinstance(value, float) and not math.isfinite(value):
            return None
        return value

    return json.dumps(finite(data), indent=indent, allow_nan=False, default=default)


def write_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Writes a file so that a kill leaves either the old file or the new one.

    The bytes go to a temporary file beside ``path``, are fsynced, and replace ``path`` with
    ``os.replace``; the folder is fsynced too, so the rename survives a host crash.

    Args:
      path: the file (its folder must exist).
      data: the contents.

    Returns:
      The path.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
    return path


def fsync_dir(path: str | os.PathLike) -> None:
    """Flushes a folder's entries (a rename or a new file in it) to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def package_versions(packages: Iterable[str]) -> dict[str, str]:
    """Python's version and those of the installed ``packages`` (absent ones left out)."""
    versions = {"python": platform.python_version()}
    for package in packages:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            continue
    return versions
