"""Scores a comparison's learned trajectories as if the arm had to stop: each gets a braking tail.

    python experiments/tools/stopping_probe.py experiments/results/compare_shelf [PLANNER ...]

An episode of td3x (the paper's criterion) succeeds when the tool enters the tolerance, often at
full joint speed, while RRT, teaching and TOPP-RA trajectories come to rest on the target. Here
every successful trajectory of the given planners (default td3x and td3) is extended by the
fastest stop within the joint limits (`trajectory.braking_tail`: each joint brakes from its final
velocity at its acceleration limit until all are at rest). The extended trajectory is scored by
`evaluate.score_trajectory` on the same problem (so success needs the tool still within the
tolerance at rest, no collision and no limit violation along the tail) and the table prints, per
planner, success at speed and at rest and the mean execution time of the trajectories that
succeed both ways.
"""

import json
import sys
from pathlib import Path

import numpy as np

from td3x.compare.config import config_from_mapping
from td3x.compare.learners import run_spec
from td3x.compare.results import load_results
from td3x.evaluation import problems, trajectory
from td3x.evaluation import scoring as evaluate
from td3x.training.settings import build_env


def main(folder: str, planners: list[str]) -> None:
    """Prints the table for the planners of one comparison folder."""
    out = Path(folder)
    config = config_from_mapping(json.loads((out / "results.json").read_text())["config"])
    env = build_env(run_spec(config, "td3x"))  # the scoring env
    ps = problems.load_problem_set(out / "problems.npz", scene=config.scene)
    _, runs = load_results(out, planners)
    print("planner  success at speed  success at rest  exec. time s (both)  at rest  tail s")
    for name, run in runs.items():
        moving, stopped, times, tails = [], [], [], []
        for seed_scores, seed_q in zip(run.scores, run.trajectories, strict=True):
            for score, q in zip(seed_scores, seed_q, strict=True):
                moving.append(bool(score["success_task"]))
                if not score["success_task"]:
                    stopped.append(False)
                    continue
                tail = trajectory.braking_tail(q, np.asarray(env.limits.qdd_max), ps.dt)
                braked = np.concatenate([q, tail])
                at_rest = evaluate.score_trajectory(env, ps, score["problem"], braked)
                stopped.append(bool(at_rest["success_task"]))
                tails.append((len(braked) - len(q)) * ps.dt)
                if at_rest["success_task"]:
                    times.append((score["execution_time_s"], at_rest["execution_time_s"]))
        t = np.asarray(times).reshape(-1, 2)
        print(
            f"{name:8s} {np.mean(moving):16.3f} {np.mean(stopped):16.3f} "
            f"{t[:, 0].mean() if len(t) else float('nan'):20.3f} "
            f"{t[:, 1].mean() if len(t) else float('nan'):8.3f} {np.mean(tails):7.3f}"
        )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:] or ["td3x", "td3"])
