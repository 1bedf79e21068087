"""What scoring costs: trajectories scored per second by the one scorer (`td3x.evaluation.scoring`).

Scoring runs on the host CPU whatever the device of the rollout (native MuJoCo forward kinematics,
then the env's jitted distance and judgement functions), so a held-out evaluation of many problems
is bounded by it on a GPU host too. Each scene's trajectories are straight joint-space moves from
every problem's start to its target configuration with a quintic time scaling over ``--steps``
samples, the length of a typical episode; `scoring.score_record` scores them all once to compile,
then ``--repeats`` times timed (median).

    python benchmarks/score_throughput.py --scene shelf --problems 256 --steps 100
    python benchmarks/score_throughput.py --smoke --json /tmp/score.json   # ~1 min on a CPU
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np
from train_throughput import environment, write_rows

from td3x.evaluation import problems, scoring
from td3x.sim import env as env_lib


def straight_moves(problem_set: problems.ProblemSet, steps: int) -> np.ndarray:
    """Rest-to-rest joint-space lines start -> target, (P, steps + 1, n), quintic in time."""
    s = np.linspace(0.0, 1.0, steps + 1)[None, :, None]
    scale = 10 * s**3 - 15 * s**4 + 6 * s**5
    start = np.asarray(problem_set.problems.start_q, np.float64)[:, None]
    target = np.asarray(problem_set.problems.target_q, np.float64)[:, None]
    return start + scale * (target - start)


def measure(scene: str, num_problems: int, steps: int, repeats: int) -> dict:
    """Times `scoring.score_record` on one scene; returns its row of the results table."""
    env = env_lib.make_env(scene, pool_size=1024)
    problem_set = problems.make_problem_set(env, num_problems, seed=0)
    count = problem_set.num_problems
    record = scoring.EpisodeRecord(
        q=straight_moves(problem_set, steps),
        lengths=np.full(count, steps),
        env_success=np.zeros(count, bool),
        env_collision=np.zeros(count, bool),
        shielded=np.zeros(count, np.int32),
    )
    t0 = time.perf_counter()
    _, summary = scoring.score_record(env, problem_set, record, seconds=0.0)
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        scoring.score_record(env, problem_set, record, seconds=0.0)
        times.append(time.perf_counter() - t0)
    seconds = statistics.median(times)
    return {
        "scene": scene,
        "problems": count,
        "samples_per_trajectory": steps + 1,
        "first_call_s": round(first_s, 2),
        "median_s": round(seconds, 4),
        "trajectories_per_s": round(count / seconds, 1),
        "us_per_sample": round(1e6 * seconds / (count * (steps + 1)), 2),
        "collision_rate": round(summary["collision_rate"], 4),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    """CLI: prints the table, optionally writes the rows as JSON; returns the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", nargs="+", default=["shelf"])
    parser.add_argument("--problems", type=int, default=256)
    parser.add_argument("--steps", type=int, default=100, help="samples per trajectory, minus 1")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true", help="one scene, 32 problems, 2 repeats")
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args(argv)
    if args.smoke:
        args.scene, args.problems, args.repeats = ["shelf"], 32, 2
    header, _ = environment()
    print(f"{header}, {platform.node()}")
    print(f"{'scene':8s} {'problems':>8s} {'traj/s':>8s} {'us/sample':>10s} {'first call s':>13s}")
    rows = []
    for scene in args.scene:
        row = measure(scene, args.problems, args.steps, args.repeats)
        rows.append(row)
        write_rows(args.json, header, args, rows)
        print(
            f"{scene:8s} {row['problems']:8d} {row['trajectories_per_s']:8.1f} "
            f"{row['us_per_sample']:10.2f} {row['first_call_s']:13.2f}"
        )
    return rows


if __name__ == "__main__":
    main()
