"""The statistics and markdown tables of a comparison (`td3x.compare`): pure functions of scores.

Statistics: for each seed, `td3x.evaluation.scoring.summarize` over the problem set (execution time
and jerk over successes only); a table cell is the mean over seeds of those per-seed means, +- their
standard deviation over seeds (numpy's, ddof 0). Execution-time reductions of td3x against a
baseline use only the problems both solved (by at least one seed each): per problem, the mean
execution time over the seeds that solved it; the reduction is 100 (T_td3x - T_base) / T_base of the
means over those problems, negative when td3x is faster, as the paper's figures are.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from td3x.compare import registry
from td3x.evaluation import scoring as evaluate
from td3x.sim.criteria import EQ17, EXECUTABLE

PAPER_REDUCTIONS_PERCENT: dict[str, float] = {
    "rrt": -57.03,
    "teaching": -22.94,
    "td3": -26.05,
    "sac": -20.5,
}
"""The paper's execution-time change of its method against each baseline, percent."""
REDUCTION_BASELINES: tuple[str, ...] = (
    "rrt",
    "teaching",
    "td3",
    "sac",
    "ppo",
    "teaching_ruckig",
    "td3x_paper",
    "td3x_unshielded",
    "td3x_toppra",
)
"""Planners td3x's execution time is compared against, in table order (the paper's four first)."""
TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("success_rate", "executable success"),
    ("success_eq17_rate", "eq. 17 success"),
    ("collision_rate", "collision"),
    ("execution_time_s", "exec. time s (n)"),
    ("joint_path_length_rad", "joint path rad"),
    ("cartesian_path_length_m", "tool path m"),
    ("jerk_mean", "jerk mean"),
    ("jerk_max", "jerk max"),
    ("jerk_integrated_sq", "int. jerk^2"),
    ("min_clearance_m", "min clearance m"),
    ("final_position_error_m", "final pos. err m"),
    ("final_orientation_error_rad", "final ori. err rad"),
    ("planning_time_s", "plan/infer s"),
)
"""(metric, column header) of the main table; metric names as `aggregate` writes them."""
_LABELS = ("seed", "status")


@dataclasses.dataclass(frozen=True)
class Stat:
    """One metric of one planner over seeds.

    Attributes:
      mean: mean over seeds of the per-seed means (seeds where the metric is defined).
      std: standard deviation over those seeds of the per-seed means (ddof 0).
      seeds: how many seeds the metric is defined on (a success-only metric needs a success).
    """

    mean: float
    std: float
    seeds: int


def seed_summaries(scores: Sequence[Sequence[dict]]) -> list[dict[str, float]]:
    """`evaluate.summarize` of each seed's scores.

    Args:
      scores: per seed, one score dict per problem.

    Returns:
      One summary per seed.
    """
    return [
        evaluate.summarize([{k: v for k, v in d.items() if k not in _LABELS} for d in per_problem])
        for per_problem in scores
    ]


def aggregate(scores: Sequence[Sequence[dict]]) -> dict[str, Stat | int]:
    """Mean +- std over seeds of every per-seed summary value.

    Args:
      scores: per seed, one score dict per problem (`score_trajectory` output, or any dicts with
        at least ``success``).

    Returns:
      ``{metric: Stat}`` for every rate and every ``*_mean`` of the summaries (keyed without the
      ``_mean`` suffix, e.g. ``execution_time_s``), plus the ints ``num_problems`` (per seed),
      ``num_seeds`` and ``num_success`` (over all seeds).
    """
    summaries = seed_summaries(scores)
    out: dict[str, Stat | int] = {
        "num_problems": int(summaries[0]["num_problems"]),
        "num_seeds": len(summaries),
        "num_success": int(sum(s["num_success"] for s in summaries)),
    }
    for key in summaries[0]:
        if key.endswith("_rate"):
            name = key
        elif key.endswith("_mean"):
            name = key[: -len("_mean")]
        else:
            continue
        values = np.asarray([s[key] for s in summaries], np.float64)
        finite = values[np.isfinite(values)]
        if finite.size:
            out[name] = Stat(float(finite.mean()), float(finite.std()), int(finite.size))
        else:
            out[name] = Stat(math.nan, math.nan, 0)
    return out


def _format(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}" if abs(value) < 1e4 else f"{value:.3e}"


def _cell(stat: Stat | None, count: int | None = None) -> str:
    if stat is None or stat.seeds == 0:
        text = "n/a"
    else:
        text = f"{_format(stat.mean)} ± {_format(stat.std)}"
    return text if count is None else f"{text} (n={count})"


def metrics_table(results: Mapping[str, Sequence[Sequence[dict]]]) -> str:
    """The main markdown table: one row per planner, mean +- std over seeds.

    Args:
      results: planner id (or any name) -> per seed -> per problem score dicts.

    Returns:
      Markdown: planner, seeds, problems, then the `TABLE_COLUMNS` (execution time with the
      number of successful (problem, seed) pairs it rests on).
    """
    header = ["planner", "seeds", "problems"] + [title for _, title in TABLE_COLUMNS]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for planner, scores in results.items():
        stats = aggregate(scores)
        row = [registry.name(planner), str(stats["num_seeds"]), str(stats["num_problems"])]
        for metric, _ in TABLE_COLUMNS:
            count = stats["num_success"] if metric == "execution_time_s" else None
            row.append(_cell(stats.get(metric), count))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class Reduction:
    """td3x's execution time against one baseline, on the problems both solved.

    Attributes:
      baseline: the baseline's planner id.
      problems: indices of the problems both solved (each by at least one seed).
      time_s: td3x's mean execution time over those problems (per problem: mean over its seeds
        that solved it), s; NaN if none.
      baseline_time_s: the baseline's, the same way, s; NaN if none.
      percent: 100 (time_s - baseline_time_s) / baseline_time_s; negative when td3x is faster.
      paper_percent: the paper's figure for this baseline, NaN where it gives none.
    """

    baseline: str
    problems: tuple[int, ...]
    time_s: float
    baseline_time_s: float
    percent: float
    paper_percent: float


def solved_times(scores: Sequence[Sequence[dict]]) -> dict[int, float]:
    """Per problem solved by at least one seed: mean execution time over the seeds that solved it.

    Args:
      scores: per seed, one score dict per problem (index = position in the list).

    Returns:
      ``{problem index: seconds}``.
    """
    times: dict[int, list[float]] = {}
    for per_problem in scores:
        for i, score in enumerate(per_problem):
            if score["success"]:
                times.setdefault(i, []).append(float(score["execution_time_s"]))
    return {i: float(np.mean(t)) for i, t in sorted(times.items())}


def execution_time_reduction(
    ours: Sequence[Sequence[dict]], baseline: Sequence[Sequence[dict]], name: str
) -> Reduction:
    """td3x's execution-time change against one baseline, on the problems both solved.

    Args:
      ours: td3x's scores, per seed, per problem.
      baseline: the baseline's, per seed, per problem (same problem order).
      name: the baseline's planner id (for the paper's figure).

    Returns:
      The `Reduction` (NaN times and percent when no problem was solved by both).
    """
    mine, theirs = solved_times(ours), solved_times(baseline)
    common = tuple(sorted(set(mine) & set(theirs)))
    if common:
        t_ours = float(np.mean([mine[i] for i in common]))
        t_base = float(np.mean([theirs[i] for i in common]))
        percent = 100.0 * (t_ours - t_base) / t_base if t_base > 0 else math.nan
    else:
        t_ours = t_base = percent = math.nan
    return Reduction(
        baseline=name,
        problems=common,
        time_s=t_ours,
        baseline_time_s=t_base,
        percent=percent,
        paper_percent=PAPER_REDUCTIONS_PERCENT.get(name, math.nan),
    )


def reductions(
    results: Mapping[str, Sequence[Sequence[dict]]], reference: str = "td3x"
) -> list[Reduction]:
    """`execution_time_reduction` of ``reference`` against each `REDUCTION_BASELINES` present.

    Args:
      results: planner id -> per seed -> per problem score dicts.
      reference: the planner compared (td3x).

    Returns:
      One `Reduction` per baseline present in ``results``, in `REDUCTION_BASELINES` order; empty
      when ``reference`` is absent.
    """
    if reference not in results:
        return []
    return [
        execution_time_reduction(results[reference], results[name], name)
        for name in REDUCTION_BASELINES
        if name in results and name != reference
    ]


def _percent(value: float) -> str:
    return f"{value:+.2f}%" if math.isfinite(value) else "n/a"


def reduction_table(rows: Sequence[Reduction], num_problems: int) -> str:
    """Markdown table of td3x's execution-time reductions, with the paper's figures beside them.

    Args:
      rows: the reductions (`reductions`).
      num_problems: P, for the "both solved" column.

    Returns:
      Markdown, one row per baseline; without rows, a sentence saying why there is no table.
    """
    if not rows:
        return "None here: the comparison has no td3x row, or no baseline beside it."
    header = (
        "| td3x vs | both solved | td3x exec. time s | baseline exec. time s | change | paper |"
    )
    lines = [header, "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {registry.name(r.baseline)} | {len(r.problems)}/{num_problems} | "
            f"{_format(r.time_s)} | {_format(r.baseline_time_s)} | {_percent(r.percent)} | "
            f"{_percent(r.paper_percent)} |"
        )
    return "\n".join(lines)


def report_markdown(
    results: Mapping[str, Sequence[Sequence[dict]]],
    notes: Mapping[str, str] | None = None,
    title: str = "td3x comparison",
) -> str:
    """The whole markdown report: the metrics table, the reduction table, and how to read them.

    Args:
      results: planner id -> per seed -> per problem score dicts.
      notes: planner id -> a note (e.g. why its training failed), listed under the tables.
      title: the heading.

    Returns:
      Markdown text.
    """
    num_problems = len(next(iter(results.values()))[0]) if results else 0
    parts = [
        f"# {title}",
        "",
        "Each cell: mean over seeds of the per-seed mean over the problem set ± the standard "
        "deviation over seeds. Executable success: " + EXECUTABLE.label() + ", no collision and "
        "no limit violation anywhere on the trajectory; eq. 17 success: the paper's criterion, "
        + EQ17.label()
        + ", no collision, no limit violation. Execution time (until the "
        "executable arrival) and jerk are over the executable successes only; n is the number of "
        "those (problem, seed) pairs. A planner that found no trajectory is scored as a failure "
        "(success 0, its measured values left out).",
        "",
        metrics_table(results),
        "",
        "## Execution time of td3x against each baseline",
        "",
        "On the problems both solved (each by at least one seed; per problem the mean over the "
        "seeds that solved it). Change = (td3x - baseline) / baseline; negative: td3x is faster.",
        "",
        reduction_table(reductions(results), num_problems),
    ]
    if notes:
        parts += ["", "## Notes", ""] + [
            f"- {registry.name(k)}: {v}" for k, v in notes.items() if v
        ]
    return "\n".join(parts) + "\n"
