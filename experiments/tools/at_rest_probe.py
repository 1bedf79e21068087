"""Success of trained policies when the arm must stop: each success is braked to rest and rescored.

    python experiments/tools/at_rest_probe.py RUN_DIR [RUN_DIR ...] [--problems 128] [--seed 123]

Each run's policy is rolled out on a fresh problem set of its own env (its scene, tolerances and
v_T) and scored (`evaluate.record_episodes`, `evaluate.score_record`); every trajectory that
succeeds under its env's own task is extended by the fastest stop within the joint limits and
scored again: success "at rest" needs the tool still within that tolerance once the arm has
stopped. One line per run: its v_T and w_v, success, success at rest, execution time of the
at-rest successes and the mean final joint speed (max over joints) of the successes.
"""

import argparse

import numpy as np

from td3x.evaluation import policy_file, problems, trajectory
from td3x.evaluation import scoring as evaluate


def probe(run: str, num_problems: int, seed: int) -> str:
    """The report line of one run directory."""
    policy, meta = policy_file.load_policy(run)
    env = policy_file.env_for_policy(meta)
    ps = problems.make_problem_set(env, num_problems, seed=seed)
    record, seconds = evaluate.record_episodes(env, ps, policy)
    per_problem, summary = evaluate.score_record(env, ps, record, seconds)
    at_rest, times, speeds = 0, [], []
    for score in per_problem:
        if not score["success_task"]:
            continue
        i = score["problem"]
        q = record.q[i, : int(record.lengths[i]) + 1]
        speeds.append(np.abs(np.diff(q[-2:], axis=0) / ps.dt).max())
        tail = trajectory.braking_tail(q, np.asarray(env.limits.qdd_max), ps.dt)
        braked = evaluate.score_trajectory(env, ps, i, np.concatenate([q, tail]))
        if braked["success_task"]:
            at_rest += 1
            times.append(braked["execution_time_s"])
    rw = meta["reward"] or {}
    return (
        f"{run}: v_T {rw.get('v_T', 'inf')} w_v {rw.get('w_v', 0.0)}: "
        f"success (its task) {summary['success_task_rate']:.3f}  at rest {at_rest / ps.num_problems:.3f}  "
        f"exec. time at rest {np.mean(times) if times else float('nan'):.2f} s  "
        f"final joint speed {np.mean(speeds) if speeds else float('nan'):.2f} rad/s"
    )


def main(argv: list[str] | None = None) -> None:
    """CLI: one line per run directory."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories (or policy.msgpack files)")
    parser.add_argument("--problems", type=int, default=128, help="problems per run")
    parser.add_argument("--seed", type=int, default=123, help="seed of the problem draw")
    args = parser.parse_args(argv)
    for run in args.runs:
        print(probe(run, args.problems, args.seed), flush=True)


if __name__ == "__main__":
    main()
