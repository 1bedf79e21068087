r"""Env steps per second against the number of envs, from `env_throughput.py`'s JSON files.

One line per td3x configuration (mode and forward-kinematics path) and file, on log-log axes;
the native baselines of a file (native MuJoCo, PyBullet: one simulation per process) are
horizontal dashed lines at their all-process rate, labelled with their process count and the
host's cores. Each line names its device and file, so files from different machines can share one
picture without being mistaken for one run.

    python benchmarks/plot_throughput.py benchmarks/results/env_h200_kinematic.json \
        benchmarks/results/env_h200_same_run_native.json --out benchmarks/results/env_h200.png
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


def load(path: str | Path, producer: str = "env_throughput.py") -> tuple[str, list[dict[str, Any]]]:
    """The ``environment`` header (with the file's name) and the rows of one benchmark JSON file.

    Raises:
        ValueError: naming the file and the script it should come from, where it holds no
            ``rows`` list.
    """
    data = json.loads(Path(path).read_text())
    rows = data.get("rows") if isinstance(data, dict) else None
    if not isinstance(rows, list):
        raise ValueError(f"{path}: no 'rows' list; not a JSON file written by {producer}")
    return f"{data.get('environment', '')}, file {Path(path).stem}", rows


def header_field(header: str, name: str, default: str = "?") -> str:
    """One ``name value`` part of an environment header: ``header_field(h, "device")``."""
    for part in header.split(", "):
        if part.startswith(name + " "):
            return part.removeprefix(name + " ")
    return default


def series(rows: list[dict[str, Any]]) -> dict[str, list[tuple[int, float]]]:
    """td3x rows grouped into lines: label -> [(num_envs, env steps/s)], sorted by num_envs."""
    lines: dict[str, list[tuple[int, float]]] = {}
    for row in rows:
        if row.get("impl", "td3x") != "td3x":
            continue
        label = f"td3x {row['scene']} {row['mode']}" + (
            f" ({row['kinematics']})" if "kinematics" in row else ""
        )
        lines.setdefault(label, []).append((int(row["num_envs"]), float(row["env_steps_per_s"])))
    return {label: sorted(points) for label, points in lines.items()}


def baselines(rows: list[dict[str, Any]]) -> list[tuple[str, float]]:
    """Native rows as (label, env steps/s), e.g. ("native-mujoco shelf x16", 206017.3)."""
    return [
        (f"{row['impl']} {row['scene']} x{row.get('workers', 1)}", float(row["env_steps_per_s"]))
        for row in rows
        if row.get("impl", "td3x") != "td3x"
    ]


def figure(files: list[tuple[str, list[dict[str, Any]]]]):
    """The log-log throughput figure of (header, rows) pairs; a `matplotlib.figure.Figure`."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 6.0), layout="constrained")
    ax = fig.add_subplot()
    colors = iter(f"C{i}" for i in range(100))
    for header, rows in files:
        device, file = header_field(header, "device"), header_field(header, "file")
        host = f"host of {device}, {header_field(header, 'cpus')} CPU cores"
        for label, points in series(rows).items():
            envs, sps = zip(*points, strict=True)
            ax.plot(envs, sps, marker="o", color=next(colors), label=f"{label}, {device} [{file}]")
        for label, sps in baselines(rows):
            ax.axhline(sps, linestyle="--", color=next(colors), label=f"{label}, {host} [{file}]")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("parallel envs")
    ax.set_ylabel("env steps / s")
    ax.set_title("Env throughput")
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(loc="outside lower center", fontsize=7)  # below the axes: no line hidden
    return fig


def plot_files(
    argv: list[str] | None,
    *,
    description: str,
    producer: str,
    plottable: Callable[[list[dict[str, Any]]], Any],
    draw: Callable[[list[tuple[str, list[dict[str, Any]]]]], Any],
    what: str,
) -> Path:
    """The command line of the plot scripts: JSON files written by ``producer`` to one PNG.

    ``plottable(rows)`` says whether a file holds anything to draw; where none does, the command
    stops with "no {what} to plot in ...". ``draw(files)`` makes the figure of the (header, rows)
    pairs.
    """
    stem = Path(producer).stem
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("files", nargs="+", help=f"{producer} --json outputs")
    parser.add_argument("--out", default=f"{stem}.png", help="PNG to write")
    args = parser.parse_args(argv)
    files = [load(path, producer=producer) for path in args.files]
    if not any(plottable(rows) for _, rows in files):
        parser.error(f"no {what} to plot in " + ", ".join(args.files))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    draw(files).savefig(out, dpi=120)
    print(f"wrote {out}")
    return out


def main(argv: list[str] | None = None) -> Path:
    """CLI: writes the figure of the given files to ``--out``; returns its path."""
    return plot_files(
        argv,
        description=__doc__.splitlines()[0],
        producer="env_throughput.py",
        plottable=lambda rows: series(rows) or baselines(rows),
        draw=figure,
        what="rows",
    )


if __name__ == "__main__":
    main()
