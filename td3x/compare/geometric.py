"""The comparison's geometric planners: RRT-Connect, manual teaching, td3x's path, retimed.

Manual teaching runs with trapezoidal moves and with Ruckig's jerk-limited ones.

Each plans every problem of the set for every seed with the scoring env's collision test and
joint limits, and is scored alike (`td3x.compare.runs.scored_run`). Their packages (OMPL,
TOPP-RA) are the optional ``baselines`` extra, imported when a planner runs.
"""

from __future__ import annotations

import time

import numpy as np

from td3x.compare.runs import Context, PlannerRun, planner_seed, scored_run
from td3x.evaluation import problems


def run_rrt(ctx: Context) -> PlannerRun:
    """RRT-Connect start_q -> target_q, retimed by TOPP-RA at env.dt, per seed and problem.

    OMPL is seeded with `planner_seed`. Planning time is RRT's (shortcutting included) plus the
    retiming's.

    Args:
      ctx: the comparison (its ``rrt`` and ``toppra`` sections; the scoring env's collision test
        and limits).

    Returns:
      The run; a problem without a plan, or whose retiming fails, is a failure.
    """
    from td3x.baselines import retime, rrt

    config, env, ps = ctx.config, ctx.env, ctx.problem_set
    limits = (np.asarray(env.limits.qd_max), np.asarray(env.limits.qdd_max))

    def plan(_k: int, seed: int, i: int) -> tuple[np.ndarray | None, float, str]:
        task = problems.problem(ps, i)
        result = rrt.plan_rrt_connect(
            env,
            task.start_q,
            task.target_q,
            obstacles=problems.problem_obstacles(ps, i),
            seed=planner_seed(seed, i),
            **config.rrt,
        )
        q, status, seconds = None, result.status, result.planning_time_s
        if result.success:
            began = time.perf_counter()
            try:
                q = retime.retime_toppra(result.path, *limits, env.dt, **config.toppra)
            except RuntimeError as exc:
                status = f"retiming failed: {exc}"
            seconds += time.perf_counter() - began
        return q, seconds, status

    return scored_run(ctx, config.seed_list, plan)


def run_teaching(ctx: Context) -> PlannerRun:
    """The teach-pendant program (`teaching.plan_teaching`), trapezoidal moves, per seed and problem.

    Args:
      ctx: the comparison (its ``teaching`` section; `planner_seed` picks the random via points).

    Returns:
      The run; a problem without a collision-free program is a failure.
    """
    return _teaching_run(ctx, jerk_max=None)


def run_teaching_jerk_limited(ctx: Context) -> PlannerRun:
    """The same program with Ruckig's jerk-limited S-curve moves (``teaching_jerk_max``).

    As a controller with a jerk limit plays it back.

    Args:
      ctx: the comparison (its ``teaching`` section and ``teaching_jerk_max``).

    Returns:
      The run; a problem without a collision-free program is a failure.
    """
    return _teaching_run(ctx, jerk_max=ctx.config.teaching_jerk_max)


def _teaching_run(ctx: Context, jerk_max: float | None) -> PlannerRun:
    """`teaching.plan_teaching` with the given move profile for every seed and problem."""
    from td3x.baselines import teaching

    config, env, ps = ctx.config, ctx.env, ctx.problem_set

    def plan(_k: int, seed: int, i: int) -> tuple[np.ndarray | None, float, str]:
        task = problems.problem(ps, i)
        result = teaching.plan_teaching(
            env,
            task.start_q,
            task.target_q,
            obstacles=problems.problem_obstacles(ps, i),
            seed=planner_seed(seed, i),
            jerk_max=jerk_max,
            **config.teaching,
        )
        return (result.q if result.success else None), result.planning_time_s, result.status

    return scored_run(ctx, config.seed_list, plan)


def subsample_path(q: np.ndarray, stride: int) -> np.ndarray:
    """Every ``stride``-th sample of a joint path plus its last: the waypoints TOPP-RA retimes.

    Args:
      q: joint path (T+1, n).
      stride: k >= 1.

    Returns:
      ``q[::k]`` with ``q[-1]`` appended when it is not already the last row.
    """
    keep = q[::stride]
    if (len(q) - 1) % stride:
        keep = np.concatenate([keep, q[-1:]])
    return keep


def run_path_retimed(ctx: Context) -> PlannerRun:
    """td3x's own joint paths, subsampled (`subsample_path`) and retimed by TOPP-RA.

    Planning time: td3x's inference time per problem plus the retiming's.

    Args:
      ctx: the comparison (``path_stride`` and ``toppra``) with td3x's run among its runs.

    Returns:
      The run; a path that TOPP-RA cannot retime is a failure.
    """
    from td3x.baselines import retime

    config, env, source = ctx.config, ctx.env, ctx.runs["td3x"]
    limits = (np.asarray(env.limits.qd_max), np.asarray(env.limits.qdd_max))

    def plan(k: int, _seed: int, i: int) -> tuple[np.ndarray | None, float, str]:
        origin, path = source.scores[k][i], source.trajectories[k][i]
        q, status, began = None, "retimed", time.perf_counter()
        if path is None:
            status = "td3x gave no path"
        else:
            try:
                waypoints = subsample_path(path, config.path_stride)
                q = retime.retime_toppra(waypoints, *limits, env.dt, **config.toppra)
            except RuntimeError as exc:
                status = f"retiming failed: {exc}"
        return q, float(origin["planning_time_s"]) + time.perf_counter() - began, status

    seeds = [row[0]["seed"] for row in source.scores]
    return scored_run(ctx, seeds, plan)
