r"""Eval success against wall-clock and env steps, from `time_to_solve.py`'s JSON files.

Two panels sharing the success axis: success against seconds since the run began (compiles and
evaluations included, as `time_to_solve.py` clocks it) and against env steps. One line per
method and seed, a colour per method, markers at the evaluations (a line starts at its first one:
nothing is drawn where nothing was measured); the target is a dashed line. Each line names its
device and file, so files from different cards can share one picture without being mistaken for
one run.

    python benchmarks/plot_time_to_solve.py benchmarks/results/tts_h200_td3x_3seeds.json \
        benchmarks/results/tts_h200_sac_seed0.json benchmarks/results/tts_h200_sac_seed1.json \
        --out benchmarks/results/tts_h200.png
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from plot_throughput import header_field, plot_files

METHOD_COLORS = {"td3x": "C0", "sac": "C1", "ppo": "C2"}
LINE_STYLES = ("-", "--", ":", "-.")


def curves(rows: list[dict[str, Any]]) -> list[tuple[str, int, list[list[float]]]]:
    """(method, seed, evals) per row with evaluations; evals are [env_steps, seconds, success]."""
    return [(row["method"], int(row["seed"]), row["evals"]) for row in rows if row.get("evals")]


def figure(files: list[tuple[str, list[dict[str, Any]]]]):
    """The two-panel time-to-solve figure of (header, rows) pairs; a `matplotlib.figure.Figure`."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 5.0), layout="constrained")
    by_time, by_steps = fig.subplots(1, 2, sharey=True)
    targets = set()
    for header, rows in files:
        device, file = header_field(header, "device"), header_field(header, "file")
        targets.update(float(row["target"]) for row in rows if row.get("evals"))
        for method, seed, evals in curves(rows):
            steps, seconds, success = zip(*evals, strict=True)
            style = {
                "color": METHOD_COLORS.get(method, "C7"),
                "linestyle": LINE_STYLES[seed % len(LINE_STYLES)],
                "marker": "o",
            }
            by_time.plot(
                seconds, success, label=f"{method} seed {seed}, {device} [{file}]", **style
            )
            by_steps.plot([s / 1e6 for s in steps], success, **style)
    for ax in (by_time, by_steps):
        for target in sorted(targets):
            ax.axhline(target, color="k", linestyle="--", linewidth=0.8)
        ax.grid(True, alpha=0.3)
    by_time.set_xlabel("wall clock since start, s (compiles and evaluations included)")
    by_steps.set_xlabel("env steps, millions")
    by_time.set_ylabel("eval success rate")
    fig.suptitle("Time to solve" + "".join(f" (target {t:g}, dashed)" for t in sorted(targets)))
    fig.legend(loc="outside lower center", fontsize=7, ncols=2)  # below the axes: no line hidden
    return fig


def main(argv: list[str] | None = None) -> Path:
    """CLI: writes the figure of the given files to ``--out``; returns its path."""
    return plot_files(
        argv,
        description=__doc__.splitlines()[0],
        producer="time_to_solve.py",
        plottable=curves,
        draw=figure,
        what="evaluations",
    )


if __name__ == "__main__":
    main()
