"""Runs a comparison: every chosen planner on one problem set, in the registry's order."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax

from td3x.compare import registry
from td3x.compare.config import CompareConfig
from td3x.compare.learners import cached_env, run_spec
from td3x.compare.registry import PLANNERS
from td3x.compare.results import Comparison, rescored, trained_under_other_reward
from td3x.compare.runs import Context, Log, PlannerRun, log_to
from td3x.evaluation import problems
from td3x.sim import env as env_lib


def run_comparison(
    config: CompareConfig,
    problems_path: str | Path | None = None,
    td3x_runs: Sequence[str | Path] | None = None,
    vanilla_runs: Sequence[str | Path] | None = None,
    log: Log | None = print,
    reuse: Mapping[str, PlannerRun] | None = None,
    after_each: Callable[[Comparison], None] | None = None,
) -> Comparison:
    """Runs every planner of ``config`` on one problem set and scores them all the same way.

    The scoring env is td3x's (preset executable with the config's overrides); each TD3 variant
    rolls out in its own env as its runs are scored (td3x with the shield on, by the preset's
    ``eval_shield``), SAC and PPO train and roll out in td3x's training env, and
    the geometric planners use td3x's env's collision test and joint limits. The problem set is
    drawn from the scoring env (`problems.make_problem_set`) or loaded from ``problems_path``.

    Args:
      config: the settings.
      problems_path: a saved problem set to use instead of drawing one.
      td3x_runs: ``td3x train`` run directories (one seed each) to load td3x from instead of
        training it here.
      vanilla_runs: the same for TD3 (vanilla preset runs).
      log: progress sink (None: silent).
      reuse: planner runs measured before on the same problem set (`load_results`), taken as
        they are instead of running those planners again: a comparison split over machines
        (the learners on a GPU, the geometric planners on a CPU) or resumed after a cut.
      after_each: called with the comparison so far after every planner (e.g. `write_outputs`,
        so that a run cut off keeps what finished).

    Returns:
      The `Comparison`.
    """
    began = time.perf_counter()
    log = log_to(log, began)
    run_dirs = {"td3x": td3x_runs, "td3": vanilla_runs}
    envs: dict[str, env_lib.ArmReachEnv] = {}
    td3x_spec = run_spec(config, "td3x")
    log(f"building the {config.scene} env")
    envs["score"] = cached_env(envs, td3x_spec)
    env = envs["score"]
    if problems_path is not None:
        ps = problems.load_problem_set(problems_path, scene=env.scene.name)
        problems.check_compatible(env, ps)
        log(f"loaded {ps.num_problems} problems from {problems_path}")
    else:
        ps = problems.make_problem_set(env, config.num_problems, config.problem_seed)
        log(f"drew {ps.num_problems} problems (seed {config.problem_seed})")
    scored_on = problems.fingerprint(ps)
    runs: dict[str, PlannerRun] = {}
    chosen = [p for p in PLANNERS if p in config.planners]
    for planner in chosen:
        name = registry.name(planner)
        log(f"--- {name}")
        if reuse and planner in reuse:
            runs[planner] = rescored(reuse[planner], env, ps, scored_on)
            log(f"{name}: {len(runs[planner].scores)} seeds taken from earlier results")
            trained = trained_under_other_reward(reuse[planner], config)
            if trained is not None:
                log(
                    f"{name}: trained under reward overrides {trained}, scored under "
                    f"{dict(config.reward)}"
                )
        else:
            ctx = Context(planner, name, config, ps, envs, dict(runs), run_dirs.get(planner), log)
            runs[planner] = PLANNERS[planner].run(ctx)
        if "reused_from" not in runs[planner].info:
            runs[planner].info["device"] = device_name()
            runs[planner].info["problem_set"] = scored_on
        if after_each is not None:
            after_each(Comparison(config, ps, env, dict(runs), time.perf_counter() - began))
    wall = time.perf_counter() - began
    log(f"all planners done in {wall:.1f} s")
    return Comparison(config=config, problem_set=ps, env=env, runs=runs, wall_time_s=wall)


def device_name() -> str:
    """Where a planner ran: the accelerator's kind, or the CPU and its core count."""
    device = jax.devices()[0]
    if device.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores)"
    return device.device_kind
