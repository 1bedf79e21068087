"""Pictures of td3x runs and trajectories, for people who would rather look than read.

Three figures, each written to a file (PNG, or whatever format the suffix names) whose path is
returned, parent folders created:

- `learning_curves`: metrics.jsonl of one or several runs against env steps, one panel per
  metric, one line per run, a mean +- std band over the runs of one label (seeds).
- `joint_plot`: a joint trajectory q (T+1, n) sampled every dt seconds, with its finite-difference
  velocities and accelerations and, optionally, the joint limits.
- `comparison_bars`: a planners x metrics table of (mean, std) as bars with error bars.

The 3D tool paths among the obstacles are `td3x.evaluation.tool_paths`'.

Every figure is built by a private ``_..._figure`` function on a `matplotlib.figure.Figure` of its
own (Agg canvas, no pyplot state), so tests can read back what was drawn. matplotlib is imported
inside the functions: ``import td3x.evaluation.plots`` costs nothing until a picture is made.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

PathLike = str | os.PathLike

DEFAULT_CURVE_KEYS = (
    "eval/success_rate",
    "eval/collision_rate",
    "eval/episode_return",
    "train/episode_return",
    "train/success_rate",
    "train/collision_rate",
    "train/critic_loss",
    "train/actor_loss",
)
"""Metrics `learning_curves` draws by default (those any run has a finite value of), in order."""

METRICS_FILE = "metrics.jsonl"
_DPI = 120


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def new_figure(width: float, height: float) -> Figure:
    """A figure on its own Agg canvas (no pyplot, nothing shared between calls)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, out_path: PathLike) -> Path:
    """Writes ``fig`` to ``out_path`` (format from the suffix), creating parent folders."""
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    return path


# ---------------------------------------------------------------------------------------------
# Learning curves
# ---------------------------------------------------------------------------------------------


def read_metrics(run_dir: PathLike) -> list[dict[str, Any]]:
    """Reads a run's metrics.jsonl: one dict per step, sorted by step, the last row of each step.

    A resumed run repeats the steps between its checkpoint and the kill (see
    `td3x.training.progress`); the later row wins. A last line cut short (a run still writing, or
    killed) is dropped.

    Args:
        run_dir: the run's output folder (holding ``metrics.jsonl``) or the file itself.

    Returns:
        The rows, each with ``"step"`` and the run's metric keys (NaN where not measured).

    Raises:
        FileNotFoundError: no metrics.jsonl there.
        ValueError: a line other than the last is not JSON, or a row has no ``"step"``.
    """
    path = Path(run_dir)
    if path.is_dir() or path.suffix != ".jsonl":
        path = path / METRICS_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"no {METRICS_FILE} at '{path}': pass a td3x run folder (the training --out "
            f"directory, which holds {METRICS_FILE}) or the file itself"
        )
    lines = path.read_text().splitlines()
    rows: dict[int, dict[str, Any]] = {}
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            if number == len(lines):
                break
            raise ValueError(f"'{path}' line {number} is not JSON: {err}") from err
        if "step" not in row:
            raise ValueError(f"'{path}' line {number} has no 'step' key")
        rows[int(row["step"])] = row
    return [rows[step] for step in sorted(rows)]


def _series(rows: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``key`` over the rows where it is a finite number."""
    steps, values = [], []
    for row in rows:
        value = row.get(key)
        if isinstance(value, int | float) and math.isfinite(value):
            steps.append(row["step"])
            values.append(float(value))
    return np.asarray(steps, np.float64), np.asarray(values, np.float64)


def _group_runs(
    run_dirs: PathLike | Sequence[PathLike] | Mapping[str, Sequence[PathLike]],
) -> dict[str, list[list[dict[str, Any]]]]:
    """Label -> the runs' rows. A path or a list labels each run by its folder name."""
    if isinstance(run_dirs, Mapping):
        groups = {str(label): list(dirs) for label, dirs in run_dirs.items()}
    else:
        dirs = [run_dirs] if isinstance(run_dirs, str | os.PathLike) else list(run_dirs)
        groups = {}
        for run_dir in dirs:
            path = Path(run_dir)
            label = path.parent.name if path.suffix == ".jsonl" else path.name
            groups.setdefault(label, []).append(run_dir)
    if not groups or any(not dirs for dirs in groups.values()):
        raise ValueError("learning_curves needs at least one run folder (and none empty)")
    return {label: [read_metrics(d) for d in dirs] for label, dirs in groups.items()}


def _mean_std(
    series: list[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and sample std (ddof=1) of several runs' curves on the union of their steps.

    Each curve is linearly interpolated onto the steps all curves span (the overlap of their
    ranges), so seeds that report at the same steps are averaged exactly.
    """
    low = max(s[0] for s, _ in series)
    high = min(s[-1] for s, _ in series)
    grid = np.unique(np.concatenate([s for s, _ in series]))
    grid = grid[(grid >= low) & (grid <= high)]
    stacked = np.stack([np.interp(grid, s, v) for s, v in series])
    return grid, stacked.mean(axis=0), stacked.std(axis=0, ddof=1)


def _default_keys(groups: dict[str, list[list[dict[str, Any]]]]) -> list[str]:
    """The DEFAULT_CURVE_KEYS any run measured, else every 'group/name' metric any run measured."""
    rows = [row for runs in groups.values() for run in runs for row in run]

    def measured(key: str) -> bool:
        return any(
            isinstance(row.get(key), int | float) and math.isfinite(row[key]) for row in rows
        )

    keys = [k for k in DEFAULT_CURVE_KEYS if measured(k)]
    if keys:
        return keys
    every = sorted({k for row in rows for k in row if "/" in k and not k.startswith("time/")})
    return [k for k in every if measured(k)]


def _curve_panel(ax: Axes, key: str, groups: dict, colors: list) -> None:
    """Draws one metric's curves, one line (or mean line + std band) per label."""
    positive = True
    for color, (label, runs) in zip(colors, groups.items(), strict=False):
        series = [s for s in (_series(run, key) for run in runs) if len(s[0])]
        if not series:
            continue
        if len(series) == 1:
            steps, mean = series[0]
            ax.plot(steps, mean, color=color, label=label, marker="." if len(steps) < 3 else "")
        else:
            steps, mean, std = _mean_std(series)
            ax.plot(steps, mean, color=color, label=f"{label} (n={len(series)})")
            ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.25, linewidth=0)
        positive = positive and bool(np.all(np.concatenate([v for _, v in series]) > 0))
    ax.set_title(key)
    ax.set_xlabel("env steps")
    ax.grid(alpha=0.3)
    if key.endswith("_rate"):
        ax.set_ylim(-0.05, 1.05)
    elif "loss" in key and positive and ax.lines:
        ax.set_yscale("log")


def _learning_curves_figure(
    groups: dict[str, list[list[dict[str, Any]]]], keys: Sequence[str]
) -> Figure:
    """The learning-curve figure: one panel per key, in ``keys`` order."""
    ncols = min(2, len(keys))
    nrows = math.ceil(len(keys) / ncols)
    fig = new_figure(5.2 * ncols, 3.2 * nrows + 0.4)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    colors = [f"C{i % 10}" for i in range(len(groups))]
    for ax, key in zip(axes, keys, strict=False):
        _curve_panel(ax, key, groups, colors)
    for ax in axes[len(keys) :]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1 : len(keys)]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    fig.legend(handles, labels, loc="outside upper center", ncols=min(4, len(labels)))
    return fig


def learning_curves(
    run_dirs: PathLike | Sequence[PathLike] | Mapping[str, Sequence[PathLike]],
    out_path: PathLike,
    keys: Sequence[str] | None = None,
) -> Path:
    """Plots runs' metrics against env steps: one panel per metric, one line per run.

    Rows where a metric is NaN (not measured that epoch, e.g. ``eval/...`` between evaluations)
    are skipped per metric, so sparse metrics still draw as lines. Rates get a [0, 1] axis, and
    losses a log axis when all positive.

    Args:
        run_dirs: a run folder (holding metrics.jsonl), a list of them (each its own line,
            labelled by its folder name; runs whose folders share a name are averaged), or a
            mapping label -> run folders (e.g. {"td3": [seed0, seed1, seed2]}): several runs of
            one label draw as their mean with a +-1 std band (sample std over the runs, on the
            steps they all span).
        out_path: the picture file to write (format from the suffix, e.g. ``.png``).
        keys: the metrics to draw, e.g. ``["eval/success_rate", "train/critic_loss"]``; None
            draws those of `DEFAULT_CURVE_KEYS` that any run measured.

    Returns:
        ``out_path`` as a Path.

    Raises:
        FileNotFoundError: a run folder has no metrics.jsonl.
        ValueError: no runs, or a requested key that no run has a finite value of.
    """
    groups = _group_runs(run_dirs)
    runs = [run for group in groups.values() for run in group]
    if keys is None:
        keys = _default_keys(groups)
        if not keys:
            raise ValueError("the runs' metrics.jsonl hold no finite 'group/name' metric to plot")
    missing = [k for k in keys if not any(len(_series(run, k)[0]) for run in runs)]
    if missing or not keys:
        known = sorted({k for run in runs for row in run for k in row} - {"step", "wall_time"})
        raise ValueError(
            f"no run has a finite value of {missing or keys}; keys in the runs: {known}"
        )
    return save(_learning_curves_figure(groups, list(keys)), out_path)


# ---------------------------------------------------------------------------------------------
# Joint trajectories
# ---------------------------------------------------------------------------------------------


def _limit_lines(ax: Axes, low: np.ndarray, high: np.ndarray, n: int) -> None:
    """Dashed limit lines: one grey pair when all joints share them, else one pair per joint."""
    if np.allclose(low, low[0]) and np.allclose(high, high[0]):
        for value in (low[0], high[0]):
            ax.axhline(value, color="0.4", linestyle="--", linewidth=1.0, gid="limit")
        return
    for j in range(n):
        for value in (low[j], high[j]):
            ax.axhline(value, color=f"C{j}", linestyle="--", linewidth=0.8, alpha=0.7, gid="limit")


def _joint_figure(q: np.ndarray, dt: float, limits: Any | None, title: str | None) -> Figure:
    """Angles at t dt, velocities at (t + 1/2) dt, accelerations at (t + 1) dt."""
    n = q.shape[1]
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(qd, axis=0) / dt
    times = (
        np.arange(len(q)) * dt,
        (np.arange(len(qd)) + 0.5) * dt,
        (np.arange(len(qdd)) + 1.0) * dt,
    )
    fig = new_figure(8.0, 7.5)
    axes = fig.subplots(3, 1, sharex=True)
    panels = (
        (q, "joint angle q (rad)"),
        (qd, "velocity q' (rad/s)"),
        (qdd, "acceleration q'' (rad/s$^2$)"),
    )
    for ax, t, (values, ylabel) in zip(axes, times, panels, strict=True):
        for j in range(n):
            ax.plot(t, values[:, j], color=f"C{j}", label=f"joint {j + 1}")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    if limits is not None:
        qd_max = np.broadcast_to(np.asarray(limits.qd_max, np.float64), (n,))
        qdd_max = np.broadcast_to(np.asarray(limits.qdd_max, np.float64), (n,))
        _limit_lines(axes[0], np.asarray(limits.q_min), np.asarray(limits.q_max), n)
        _limit_lines(axes[1], -qd_max, qd_max, n)
        _limit_lines(axes[2], -qdd_max, qdd_max, n)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(loc="upper right", ncols=min(n, 3), fontsize="small")
    fig.suptitle(title or f"joint trajectory: {len(q) - 1} steps of {dt:g} s")
    return fig


def joint_plot(
    q: np.ndarray,
    dt: float,
    out_path: PathLike,
    limits: Any | None = None,
    title: str | None = None,
) -> Path:
    """Plots joint angles, velocities and accelerations of a trajectory against time.

    Velocities are forward differences (q[t+1] - q[t]) / dt, drawn at the middle of their step,
    accelerations the differences of those, drawn at t + 1 (the project's trajectory
    convention).

    Args:
        q: joint trajectory (T+1, n) in rad, q[0] the start, sampled every ``dt``; T >= 1.
        dt: control period in seconds (``env.dt``).
        out_path: the picture file to write.
        limits: a `td3x.sim.limits.JointLimits`-like object (``q_min``, ``q_max``, ``qd_max``,
            ``qdd_max``); its bounds draw as dashed lines. None draws none.
        title: figure title; None says the number of steps and dt.

    Returns:
        ``out_path`` as a Path.

    Raises:
        ValueError: ``q`` is not (T+1, n) with T >= 1, or ``dt`` is not positive.
    """
    q = np.asarray(q, np.float64)
    if q.ndim != 2 or len(q) < 2:
        raise ValueError(f"q must have shape (T+1, n) with T >= 1, got {q.shape}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    return save(_joint_figure(q, float(dt), limits, title), out_path)


# ---------------------------------------------------------------------------------------------
# Comparison bars
# ---------------------------------------------------------------------------------------------


def _mean_and_std(cell: Any) -> tuple[float, float]:
    """(mean, std) from a (mean, std) pair or a bare number (std NaN: no error bar)."""
    if isinstance(cell, int | float | np.number):
        return float(cell), math.nan
    mean, std = cell
    return float(mean), float(std)


def _bars_figure(
    table: Mapping[str, Mapping[str, Any]], metrics: Sequence[str], title: str | None
) -> Figure:
    """One panel per metric, one bar per planner with a +-std error bar."""
    planners = list(table)
    ncols = min(3, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    fig = new_figure(max(3.2, 0.7 * len(planners) + 1.6) * ncols, 3.4 * nrows + 0.3)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    x = np.arange(len(planners))
    colors = [f"C{i % 10}" for i in range(len(planners))]
    for ax, metric in zip(axes, metrics, strict=False):
        cells = [table[p].get(metric) for p in planners]
        stats = [(math.nan, math.nan) if c is None else _mean_and_std(c) for c in cells]
        means = np.array([m for m, _ in stats])
        stds = np.array([s for _, s in stats])
        bars = ax.bar(x, np.nan_to_num(means), color=colors, gid="bars")
        labels = [f"{m:.3g}" if np.isfinite(m) else "n/a" for m in means]
        ax.bar_label(bars, labels, padding=2, fontsize="small")
        has_std = np.isfinite(means) & np.isfinite(stds)
        ax.errorbar(
            x[has_std], means[has_std], yerr=stds[has_std], fmt="none", ecolor="k", capsize=4
        )
        ax.set_xticks(
            x,
            planners,
            rotation=30 if len(planners) > 3 else 0,
            ha="right" if len(planners) > 3 else "center",
        )
        ax.set_title(metric)
        ax.grid(axis="y", alpha=0.3)
        ax.axhline(0.0, color="k", linewidth=0.6)
    for ax in axes[len(metrics) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return fig


def comparison_bars(
    table: Mapping[str, Mapping[str, Any]],
    out_path: PathLike,
    metrics: Sequence[str] | None = None,
    title: str | None = None,
) -> Path:
    """Bar chart of a planner comparison: one panel per metric, planners side by side.

    Args:
        table: planner -> metric -> (mean, std), e.g. ``{"td3": {"success_rate": (0.9, 0.05)}}``;
            a bare number is a mean without an error bar. A planner lacking a metric gets no bar
            and an "n/a" label in that panel.
        out_path: the picture file to write.
        metrics: the metrics to draw, in order; None draws every metric of the table, in the
            order first seen.
        title: figure title, or None.

    Returns:
        ``out_path`` as a Path.

    Raises:
        ValueError: an empty table, no metrics, or a requested metric no planner has.
    """
    if not table:
        raise ValueError("comparison_bars needs at least one planner")
    seen = list(dict.fromkeys(m for row in table.values() for m in row))
    chosen = seen if metrics is None else list(metrics)
    missing = [m for m in chosen if m not in seen]
    if missing or not chosen:
        raise ValueError(f"metrics {missing or chosen} not in the table; it has {seen}")
    return save(_bars_figure(table, chosen, title), out_path)


def _time_success_figure(
    table: Mapping[str, Mapping[str, Any]], criterion: str, title: str | None
) -> Figure:
    """One point per planner: success rate (x) against execution time (y), +-std bars."""
    fig = new_figure(7.0, 5.0)
    ax = fig.add_subplot()
    for j, (planner, row) in enumerate(table.items()):
        rate, rate_std = _mean_and_std(row["success_rate"])
        time_s, time_std = _mean_and_std(row.get("execution_time_s", (math.nan, math.nan)))
        if not np.isfinite(time_s):  # no success: drawn on the axis, marked hollow
            ax.scatter([rate], [0.0], s=60, facecolors="none", edgecolors=f"C{j % 10}")
            label, point = f"{planner} (no success)", (rate, 0.0)
        else:
            label, point = planner, (rate, time_s)
            marker = ax.errorbar(
                [rate],
                [time_s],
                xerr=[rate_std] if np.isfinite(rate_std) else None,
                yerr=[time_std] if np.isfinite(time_std) else None,
                fmt="o",
                color=f"C{j % 10}",
                capsize=3,
            )
            marker.lines[0].set_gid("planner")
        ax.annotate(label, point, fontsize="small", xytext=(4, 4), textcoords="offset points")
    ax.set_xlim(-0.05, 1.05)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel(f"success rate ({criterion})")
    ax.set_ylabel("execution time of the successes (s)")
    ax.grid(alpha=0.3)
    ax.set_title(title or "execution time against success")
    return fig


def time_against_success(
    table: Mapping[str, Mapping[str, Any]],
    out_path: PathLike,
    criterion: str,
    title: str | None = None,
) -> Path:
    """Scatter of planners: success rate against the mean execution time of their successes.

    The reader's first look at a comparison: down and to the right is better (faster and more
    often successful). A planner without a success is a hollow marker on the time axis.

    Args:
        table: planner -> ``{"success_rate": (mean, std), "execution_time_s": (mean, std)}``
            (std over seeds; bare numbers are means without error bars).
        out_path: the picture file to write.
        criterion: the success criterion in words, for the axis label.
        title: figure title, or None.

    Returns:
        ``out_path`` as a Path.

    Raises:
        ValueError: an empty table, or a planner without ``success_rate``.
    """
    if not table:
        raise ValueError("time_against_success needs at least one planner")
    missing = [p for p, row in table.items() if "success_rate" not in row]
    if missing:
        raise ValueError(f"planners {missing} have no success_rate")
    return save(_time_success_figure(table, criterion, title), out_path)
