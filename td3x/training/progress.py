"""Training progress out: short console lines, metrics.jsonl, metrics.csv, TensorBoard.

The console gets one line per report (within 100 columns: progress, speed, ETA and the few metrics
of `CONSOLE_METRICS`), plus one indented line per other group reported (an evaluation); every
metric goes to the files.

``ProgressReporter.report(step, metrics)`` is the brax-style ``progress_fn``: call it once per
epoch with the metrics dict that left the device (keys ``"train/..."``, ``"eval/..."``, any
``group/name``). Files under ``out_dir``:

- ``metrics.jsonl``: the source of truth, one JSON object per report with every key given
  (NaN and infinities written as the ``NaN``/``Infinity`` tokens Python's json reads back).
- ``metrics.csv``: a convenience view with a fixed header, taken from the file when it already
  exists, else from the first report's keys. Keys missing from a later report are left empty;
  keys not in the header are dropped from the CSV (a warning once per key) but kept in JSONL.
- ``tb/``: TensorBoard scalars (tensorboardX), one tag per key.

Each row also holds ``step``, ``wall_time`` (Unix seconds) and the reporter's own ``time/...``
keys: ``time/elapsed_s`` (since construction), ``time/sps`` (env steps per second since the
first report, so excluding JIT compilation; NaN at the first report) and, in the first row of a
process only, ``time/compile_s`` (construction to first report: compilation plus the first
epoch). Reopening the same ``out_dir`` (a resumed run) appends; a last line cut short by a kill
is dropped first. Rows are never rewritten: after a resume the steps between the checkpoint and
the kill appear twice, and readers should keep the last row of each step.
"""

import csv
import json
import math
import time
import uuid
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TextIO

import numpy as np

CONSOLE_METRICS: tuple[tuple[str, str], ...] = (
    ("train/episode_return", "return"),
    ("train/success_rate", "success"),
    ("eval/success_rate", "success"),
    ("eval/collision_rate", "collisions"),
    ("eval/execution_time_s", "time s"),
)
"""(key, label) of the few metrics a console line shows; every key is in the files. The first
group's (``train/``) follow the progress on its line; each other group present (not NaN) gets an
indented line of its own (``  eval: success 0.64, collisions 0.12, time s 1.2``)."""

_RESERVED_KEYS = ("step", "wall_time")
_RESERVED_GROUP = "time/"


def _to_scalar(key: str, value: Any) -> int | float:
    """Converts a metric value (Python, numpy or jax scalar) to an int or a float."""
    array = np.asarray(value)
    if array.ndim != 0:
        raise ValueError(f"metric {key!r} must be a scalar, got shape {array.shape}")
    if array.dtype.kind in "biu":
        return int(array)
    if array.dtype.kind == "f":
        return float(array)
    raise ValueError(f"metric {key!r} must be a number, got dtype {array.dtype}")


def _check_key(key: Any) -> None:
    if not isinstance(key, str) or "/" not in key.strip("/"):
        raise ValueError(f"metric key {key!r} must be 'group/name', e.g. 'train/episode_return'")
    if key in _RESERVED_KEYS or key.startswith(_RESERVED_GROUP):
        raise ValueError(f"metric key {key!r} is reserved for the reporter")


def format_duration(seconds: float) -> str:
    """Formats a duration as ``H:MM:SS``, or ``--`` when it is not finite.

    Args:
        seconds: duration in seconds (rounded to the nearest second).

    Returns:
        E.g. ``"1:02:03"`` for 3723 s.
    """
    if not math.isfinite(seconds):
        return "--"
    total = max(round(seconds), 0)
    return f"{total // 3600}:{total // 60 % 60:02d}:{total % 60:02d}"


def _drop_partial_line(path: Path) -> None:
    """Truncates ``path`` after its last newline: a line a kill cut short is not a record."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as f:
        data = f.read()
        if not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


class ProgressReporter:
    """Reports training progress to the console, metrics.jsonl, metrics.csv and TensorBoard.

    Attributes:
        out_dir: directory of the metric files, or None for console only.
        total_steps: env steps of the whole run, for the percentage and the ETA.
        every: a console line is printed for every ``every``-th report (and always for the first
            and for any at or past ``total_steps``); files get every report.
        console_metrics: (key, label) of the few metrics the console lines show.
    """

    def __init__(
        self,
        out_dir: str | Path | None,
        total_steps: int,
        every: int = 1,
        tensorboard: bool = True,
        console: bool = True,
        *,
        console_metrics: tuple[tuple[str, str], ...] = CONSOLE_METRICS,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Opens (appending) the metric files.

        Args:
            out_dir: directory for ``metrics.jsonl``, ``metrics.csv`` and ``tb/`` (created if
                missing; existing files are appended to), or None to write no files.
            total_steps: env steps of the whole run (positive).
            every: print a console line every ``every`` reports (positive).
            tensorboard: write TensorBoard scalars under ``out_dir/tb`` (needs ``out_dir``).
            console: print progress lines to stdout.
            console_metrics: (key, label) of the metrics the console lines show
                (`CONSOLE_METRICS`); the files hold every key.
            clock: monotonic clock in seconds, for SPS and ETA (replaceable in tests).

        Raises:
            ValueError: ``total_steps`` or ``every`` not a positive int.
        """
        for name, value in (("total_steps", total_steps), ("every", every)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        self.out_dir = None if out_dir is None else Path(out_dir)
        self.total_steps = int(total_steps)
        self.every = int(every)
        self._console = console
        self.console_metrics = tuple(console_metrics)
        self._clock = clock
        self._start = clock()
        self._first: tuple[int, float] | None = None
        self._count = 0
        self._closed = False
        self._warned: set[str] = set()
        self._jsonl: TextIO | None = None
        self._csv: TextIO | None = None
        self._header: list[str] | None = None
        self._tb = None
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        jsonl_path, csv_path = self.out_dir / "metrics.jsonl", self.out_dir / "metrics.csv"
        _drop_partial_line(jsonl_path)
        _drop_partial_line(csv_path)
        if csv_path.exists() and csv_path.stat().st_size > 0:
            with open(csv_path, newline="", encoding="utf-8") as f:
                self._header = next(csv.reader(f))
        self._jsonl = open(jsonl_path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self._csv = open(csv_path, "a", newline="", encoding="utf-8")  # noqa: SIM115
        if tensorboard:
            from tensorboardX import SummaryWriter

            # tensorboardX names event files by whole second + host and opens them with "wb":
            # a unique suffix keeps a reopen within the same second from truncating the last one.
            self._tb = SummaryWriter(
                logdir=str(self.out_dir / "tb"), filename_suffix=f".{uuid.uuid4().hex[:12]}"
            )

    def report(self, step: int, metrics: Mapping[str, Any]) -> None:
        """Records the metrics of one epoch.

        Args:
            step: env steps done so far (a non-negative int).
            metrics: ``{"group/name": scalar}``; Python, numpy or jax scalars; NaN allowed.

        Raises:
            ValueError: a bad step, a key not of the form ``group/name`` or reserved
                (``step``, ``wall_time``, ``time/...``), or a value that is not a scalar.
            RuntimeError: the reporter was closed.
        """
        if self._closed:
            raise RuntimeError("ProgressReporter.report() called after close()")
        if isinstance(step, bool) or not isinstance(step, int | np.integer) or step < 0:
            raise ValueError(f"step must be a non-negative int, got {step!r}")
        step = int(step)
        for key in metrics:
            _check_key(key)
        values = {key: _to_scalar(key, value) for key, value in metrics.items()}
        now = self._clock()
        row: dict[str, int | float] = {
            "step": step,
            "wall_time": time.time(),
            "time/elapsed_s": now - self._start,
        }
        if self._first is None:
            self._first = (step, now)
            row["time/compile_s"] = now - self._start
        first_step, first_time = self._first
        row["time/sps"] = (step - first_step) / (now - first_time) if now > first_time else math.nan
        row.update(values)
        self._write_files(row)
        if self._console and (self._count % self.every == 0 or step >= self.total_steps):
            self._print(row, values)
        self._count += 1

    def _write_files(self, row: dict[str, int | float]) -> None:
        if self._jsonl is not None:
            self._jsonl.write(json.dumps(row) + "\n")
            self._jsonl.flush()
        if self._csv is not None:
            writer = csv.writer(self._csv, lineterminator="\n")
            if self._header is None:
                self._header = list(row)
                writer.writerow(self._header)
            for key in row.keys() - set(self._header) - self._warned:
                warnings.warn(
                    f"metric {key!r} is not in the header of {self._csv.name}; it is written to "
                    "metrics.jsonl only",
                    stacklevel=3,
                )
                self._warned.add(key)
            writer.writerow([row.get(key, "") for key in self._header])
            self._csv.flush()
        if self._tb is not None:
            step, wall = int(row["step"]), float(row["wall_time"])
            for key, value in row.items():
                if key in _RESERVED_KEYS or math.isnan(value):
                    continue  # NaN (no SPS yet, no evaluation this epoch) is a gap in the plot
                self._tb.add_scalar(key, value, global_step=step, walltime=wall)
            self._tb.flush()

    def _print(self, row: dict[str, int | float], values: dict[str, int | float]) -> None:
        step, sps = int(row["step"]), float(row["time/sps"])
        if "time/compile_s" in row:
            print(
                f"first epoch done in {row['time/compile_s']:.1f} s (its compilation included)",
                flush=True,
            )
        if step >= self.total_steps:
            eta = 0.0
        else:
            eta = (self.total_steps - step) / sps if sps > 0 else math.nan
        sps_text = f"{sps:,.0f}" if math.isfinite(sps) else "--"
        parts = [
            f"step {step:,}/{self.total_steps:,} ({100.0 * step / self.total_steps:.1f}%)",
            f"{sps_text} sps",
            f"eta {format_duration(eta)}",
        ]
        groups: dict[str, list[str]] = {}
        for key, label in self.console_metrics:
            value = values.get(key, math.nan)
            if not math.isnan(value):
                groups.setdefault(key.partition("/")[0], []).append(f"{label} {value:.4g}")
        first = self.console_metrics[0][0].partition("/")[0] if self.console_metrics else ""
        if first in groups:
            parts.append(", ".join(groups.pop(first)))
        print(" | ".join(parts), flush=True)
        for group, shown in groups.items():
            print(f"  {group}: {', '.join(shown)}", flush=True)

    def close(self) -> None:
        """Flushes and closes the files; further ``report`` calls raise. Idempotent."""
        if self._closed:
            return
        self._closed = True
        for f in (self._jsonl, self._csv):
            if f is not None:
                f.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> "ProgressReporter":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
