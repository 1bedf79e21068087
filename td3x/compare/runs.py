"""A planner's run on the problem set: its scores and trajectories, and how runners fill one.

Every planner's runner (`td3x.compare.registry`) gets a `Context` and returns a `PlannerRun`. The
helpers here score what it planned alike: `scored_run` for a planner that plans each problem,
`policy_run` for a learned deterministic policy rolled out on the set, `failed_run` for one whose
training failed. A problem without a trajectory is scored as a failure through
`td3x.evaluation.scoring.score_trajectories` itself (`score_planned`), never dropped.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from td3x.evaluation import scoring
from td3x.evaluation.problems import ProblemSet
from td3x.sim import env as env_lib

if TYPE_CHECKING:
    from td3x.compare.config import CompareConfig

Log = Callable[[str], None]
"""A progress sink, ``log(line)`` (``print`` on the console)."""


@dataclasses.dataclass
class PlannerRun:
    """One planner's scores on the problem set.

    Attributes:
      planner: the planner id.
      scores: per seed, one `score_trajectory` dict per problem (plus ``problem``, ``seed``,
        ``planned`` and ``status``).
      trajectories: per seed, per problem, the joint trajectory (T+1, n) it was scored on, or
        None where the planner found none.
      info: what the run reports besides the scores (training wall time, env steps, training's
        own final evaluation, errors).
      policies: a learner's policies, one per seed, while in memory (a planner that rolls them
        out again reads them; never saved, so a run taken from saved results has None).
    """

    planner: str
    scores: list[list[dict]]
    trajectories: list[list[np.ndarray | None]]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)
    policies: list[scoring.DeterministicPolicy] | None = None


def log_to(log: Log | None, began: float) -> Log:
    """A sink that prefixes each line with the seconds since ``began`` (silent for None)."""

    def emit(line: str) -> None:
        if log is not None:
            log(f"[compare {time.perf_counter() - began:7.1f}s] {line}")

    return emit


@dataclasses.dataclass
class Context:
    """What a planner's runner is given.

    Attributes:
      planner: the planner's id (a key of `td3x.compare.registry.PLANNERS`).
      name: its display name.
      config: the comparison's settings.
      problem_set: the problems every planner is scored on.
      envs: the envs built so far, by their settings (`td3x.compare.learners.env_key`); ``"score"``
        is the scoring env (td3x's). A runner may add the one it trains in.
      runs: the planners run before this one.
      run_dirs: ``td3x train`` run directories to load this planner from instead of training it
        (td3x and TD3 only), or None.
      log: the progress sink.
    """

    planner: str
    name: str
    config: CompareConfig
    problem_set: ProblemSet
    envs: dict[str, env_lib.ArmReachEnv]
    runs: Mapping[str, PlannerRun]
    run_dirs: Sequence[str | Path] | None
    log: Log

    @property
    def env(self) -> env_lib.ArmReachEnv:
        """The scoring env: its collision test, limits and tolerances judge every planner."""
        return self.envs["score"]


Planned = tuple[np.ndarray | None, float, str]
"""What a planner gave for one problem: its trajectory (None: it found none), seconds, status."""


def score_planned(
    env: env_lib.ArmReachEnv, ps: ProblemSet, seed: int, planned: Sequence[Planned]
) -> list[dict]:
    """Every problem's score of what a planner gave for it (problem i: ``planned[i]``), labelled.

    Scored together by `scoring.score_trajectories`. A problem without a trajectory is scored as
    a one-sample non-finite trajectory: every flag False (success 0), measured values NaN (so
    the means leave them out), its planning time as given. Beside `score_trajectory`'s keys:
    ``problem``, ``seed``, ``planned`` and ``status``.
    """
    nowhere = np.full((1, env.action_size), np.nan)
    scores = scoring.score_trajectories(
        env,
        ps,
        range(len(planned)),
        [nowhere if q is None else q for q, _, _ in planned],
        planning_time_s=[seconds for _, seconds, _ in planned],
    )
    for i, (score, (q, _, status)) in enumerate(zip(scores, planned, strict=True)):
        score.update(problem=i, seed=seed, planned=q is not None, status=status)
    return scores


Plan = Callable[[int, int, int], Planned]
"""``plan(k, seed, i) -> (q or None, seconds, status)`` for seed number k and problem i."""


def scored_run(ctx: Context, seeds: Sequence[int], plan: Plan) -> PlannerRun:
    """Plans every problem for every seed, then scores each seed's plans; logs its success rate."""
    env, ps = ctx.env, ctx.problem_set
    scores, trajectories = [], []
    for k, seed in enumerate(seeds):
        planned = [plan(k, seed, i) for i in range(ps.num_problems)]
        seed_scores = score_planned(env, ps, seed, planned)
        scores.append(seed_scores)
        trajectories.append([q for q, _, _ in planned])
        rate = np.mean([s["success"] for s in seed_scores])
        ctx.log(f"{ctx.name} seed {seed}: executable success {rate:.2f}")
    return PlannerRun(ctx.planner, scores, trajectories)


def failed_run(ctx: Context, seeds: Sequence[int], error: str) -> PlannerRun:
    """Every problem of every seed scored as a failure, with the reason kept."""
    env, ps = ctx.env, ctx.problem_set
    template = score_planned(env, ps, -1, [(None, math.nan, error)] * ps.num_problems)
    scores = [[dict(score, seed=seed) for score in template] for seed in seeds]
    trajectories = [[None] * ps.num_problems for _ in seeds]
    return PlannerRun(ctx.planner, scores, trajectories, {"error": error})


def policy_run(
    ctx: Context,
    rollout_env: env_lib.ArmReachEnv,
    policies: Sequence[scoring.DeterministicPolicy],
    seeds: Sequence[int],
    info: dict[str, Any],
) -> PlannerRun:
    """Rolls each seed's deterministic policy out on the set (in ``rollout_env``) and scores it."""
    ps = ctx.problem_set
    scores, trajectories = [], []
    for seed, policy in zip(seeds, policies, strict=True):
        qs, lengths, seconds = scoring.rollout_policy(rollout_env, ps, policy)
        per_problem = seconds / ps.num_problems
        seed_q = [np.asarray(q[: int(n) + 1], np.float64) for q, n in zip(qs, lengths, strict=True)]
        seed_scores = score_planned(
            ctx.env, ps, seed, [(q, per_problem, "rollout") for q in seed_q]
        )
        scores.append(seed_scores)
        trajectories.append(seed_q)
        rate = np.mean([s["success"] for s in seed_scores])
        ctx.log(
            f"{ctx.name} seed {seed}: executable success {rate:.2f} on {ps.num_problems} "
            f"problems ({scoring.conditions(rollout_env)})"
        )
    return PlannerRun(ctx.planner, scores, trajectories, info, list(policies))


def planner_seed(seed: int, problem: int) -> int:
    """The seed a sampling planner gets for one problem of one seed: its own random stream.

    Reseeding every problem with the same number would give every problem the same sample
    sequence, so a sequence that suits the scene badly would slow all of them at once (RRT-Connect
    on the shelf took 6x the collision checks on every problem with seed 1 alone).

    Args:
      seed: the comparison's seed.
      problem: the problem's index.

    Returns:
      A seed in [0, 2**32 - 1), fixed by (seed, problem).
    """
    return int(np.random.SeedSequence((seed, problem)).generate_state(1)[0]) % (2**32 - 1)
