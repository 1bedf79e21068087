"""A `td3x eval` report against a planner of `experiments/compare.py`, problem by problem.

    python experiments/tools/heldout_vs_planner.py EVAL_DIR COMPARE_DIR [--planner rrt]
    e.g. python experiments/tools/heldout_vs_planner.py \
        experiments/results/shelf_h100_executable/heldout_best_512_shield \
        experiments/results/compare_executable_heldout_shelf

Both must have scored the same problems (the comparison run with ``--problems EVAL_DIR/problems.npz``;
checked on the problems' starts and targets where the eval folder kept its problems.npz). An eval of
more problems is cut to the comparison's count, its first problems: on shelf, pillars and overhead
`td3x eval --seed 9137` drew the same first 512 for 512 and 10,000 episodes (checked 2026-12-24);
where the eval folder has no problems.npz this is not checked, and the tool says so. Reads the eval's
``per_problem_fine_positioning.csv`` (or ``.csv.gz``; ``--phase alone``: ``per_problem.csv``) and
the planner's first seed from the comparison's ``results.json``. Prints each one's executable
success and, on the problems both solved under the executable criterion, the mean execution time,
the change (td3x - planner) / planner, and the jerk measures (the mean of each trajectory's mean,
of its maximum, the highest, the mean integrated squared jerk), with how many problems td3x wins.
"""

from __future__ import annotations

import argparse
import csv
import gzip
from pathlib import Path

import numpy as np

from td3x.compare import results
from td3x.evaluation import problems

MEASURES = ("execution_time_s", "jerk_mean", "jerk_max", "jerk_integrated_sq")


def eval_rows(folder: Path, phase: str) -> list[dict]:
    """The per-problem rows of a `td3x eval` report folder, as floats (booleans as 0/1)."""
    name = "per_problem.csv" if phase == "alone" else "per_problem_fine_positioning.csv"
    path = folder / name
    text = (
        path.read_text()
        if path.exists()
        else gzip.decompress(Path(f"{path}.gz").read_bytes()).decode()
    )
    rows = list(csv.DictReader(text.splitlines()))

    def value(text: str) -> float:
        if text in ("True", "False"):
            return float(text == "True")
        return float(text) if text else np.nan

    return [{k: value(v) for k, v in row.items()} for row in rows]


def planner_rows(folder: Path, planner: str) -> tuple[Path, list[dict]]:
    """The comparison's problems.npz and the planner's first-seed scores, one per problem."""
    try:
        problems_path, runs = results.load_results(folder, [planner])
    except ValueError as err:
        raise SystemExit(f"heldout_vs_planner.py: {err}") from None
    return problems_path, sorted(runs[planner].scores[0], key=lambda s: s["problem"])


def same_problems(eval_path: Path, compare_path: Path) -> None:
    """Exits unless the comparison's problems are the eval's (or its first ones)."""
    mine, theirs = (problems.load_problem_set(p).problems for p in (eval_path, compare_path))
    for name in ("start_q", "target_pos", "target_quat"):
        a, b = getattr(mine, name), getattr(theirs, name)
        if len(a) < len(b) or not np.allclose(a[: len(b)], b):
            raise SystemExit(f"{eval_path} and {compare_path} hold different problems ({name})")


def main(argv: list[str] | None = None) -> dict:
    """CLI: prints the pairing; returns its numbers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("eval_dir", type=Path)
    parser.add_argument("compare_dir", type=Path)
    parser.add_argument("--planner", default="rrt")
    parser.add_argument(
        "--phase", choices=("fine_positioning", "alone"), default="fine_positioning"
    )
    args = parser.parse_args(argv)
    compare_problems, theirs = planner_rows(args.compare_dir, args.planner)
    if (args.eval_dir / "problems.npz").exists():
        same_problems(args.eval_dir / "problems.npz", compare_problems)
    else:
        print(
            f"(not checked that both scored the same problems: {args.eval_dir} has no problems.npz)"
        )
    mine = eval_rows(args.eval_dir, args.phase)
    if len(mine) < len(theirs):
        raise SystemExit(f"{len(mine)} problems in {args.eval_dir}, {len(theirs)} in the planner's")
    if len(mine) > len(theirs):  # a pool seed's first problems are the same for every count
        print(f"the eval's first {len(theirs)} of its {len(mine)} problems")
        mine = mine[: len(theirs)]
    ok_mine = np.array([r["success"] > 0 for r in mine])
    ok_theirs = np.array([bool(s["success"]) for s in theirs])
    both = ok_mine & ok_theirs
    out = {
        "td3x": float(ok_mine.mean()),
        args.planner: float(ok_theirs.mean()),
        "both": int(both.sum()),
    }
    print(
        f"executable success (1 cm, 0.01 rad, at rest <= 0.05 rad/s): td3x {out['td3x']:.3f}, "
        f"{args.planner} {out[args.planner]:.3f}; both solved {out['both']} of {len(mine)}"
    )
    if not both.any():
        return out
    for key in MEASURES:
        a = np.array([r[key] for r in mine])[both]
        b = np.array([s[key] for s in theirs])[both]
        out[key] = {"td3x": float(a.mean()), args.planner: float(b.mean())}
        line = f"  {key:20s} td3x {a.mean():10.4g}  {args.planner} {b.mean():10.4g}"
        line += f"  change {(a.mean() - b.mean()) / b.mean():+7.1%}  td3x lower on {(a < b).sum()}"
        if key == "jerk_max":
            line += f"; highest td3x {a.max():.0f}, {args.planner} {b.max():.0f}"
        print(line)
    return out


if __name__ == "__main__":
    main()
