"""What a comparison measured: `Comparison`, its files, and reusing them in another comparison.

`write_outputs` writes ``report.md`` (the tables), ``results.json`` (every score, per problem,
planner and seed, with summaries and reductions), ``problems.npz``, ``trajectories.npz`` (every
scored joint trajectory) and pictures; `load_results` and `load_reused` take a folder's planner
runs back (on its problem set), and `rescored` scores a reused run again with this version's code,
so every row of a report is scored alike.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from td3x.compare import registry
from td3x.compare.config import CompareConfig
from td3x.compare.registry import PLANNERS
from td3x.compare.runs import PlannerRun, score_planned
from td3x.compare.tables import Stat, aggregate, reductions, report_markdown, seed_summaries
from td3x.evaluation import plots as plots_lib
from td3x.evaluation import problems, tool_paths, trajectory
from td3x.evaluation.problems import ProblemSet
from td3x.sim import env as env_lib
from td3x.sim.criteria import EXECUTABLE

BAR_METRICS: tuple[str, ...] = (
    "success_rate",
    "collision_rate",
    "execution_time_s",
    "joint_path_length_rad",
    "jerk_max",
    "min_clearance_m",
)


@dataclasses.dataclass
class Comparison:
    """A finished comparison.

    Attributes:
      config: the settings it ran with.
      problem_set: the problems every planner was scored on.
      env: the scoring env (td3x's).
      runs: planner id -> its `PlannerRun`, in `PLANNERS` order.
      wall_time_s: seconds the whole comparison took.
    """

    config: CompareConfig
    problem_set: ProblemSet
    env: env_lib.ArmReachEnv
    runs: dict[str, PlannerRun]
    wall_time_s: float

    def scores(self) -> dict[str, list[list[dict]]]:
        """Planner id -> per seed -> per problem score dicts."""
        return {name: run.scores for name, run in self.runs.items()}

    def notes(self) -> dict[str, str]:
        """Planner id -> a note on how it was obtained or why it failed."""
        out = {}
        for name, run in self.runs.items():
            note = _run_note(run)
            if "device" in run.info:
                note = (f"{note}; " if note else "") + f"on {run.info['device']}"
            if "reused_from" in run.info:
                note = (f"{note}; " if note else "") + f"taken from {run.info['reused_from']}"
            if isinstance(run.info.get("servo"), Mapping):
                fields = ", ".join(f"{k}={v}" for k, v in run.info["servo"].items())
                note = (f"{note}; " if note else "") + f"fine positioning with {fields}"
            trained = trained_under_other_reward(run, self.config)
            if trained is not None:
                note += f"; trained under reward overrides {trained}, scored under this report's"
            if note:
                out[name] = note
        return out


def _run_note(run: PlannerRun) -> str | None:
    """How a run was obtained (trained, loaded, in how long) or why it failed; None if untold."""
    info = run.info
    if "error" in info:
        return info["error"]
    if "policies_of" in info:
        return f"{registry.name(info['policies_of'])}'s policies, rolled out again"
    if "run_dirs" in info:
        return f"loaded from {', '.join(info['run_dirs'])}"
    if "env_steps" in info:
        return (
            f"trained, {len(run.scores)} seeds vmapped, {info['env_steps']:,} env "
            f"steps per seed in {info['wall_time_s']:.0f} s"
        )
    if "seeds" in info:
        errors = [s["error"] for s in info["seeds"] if "error" in s]
        steps = [s["env_steps"] for s in info["seeds"] if "env_steps" in s]
        text = f"trained, {len(info['seeds'])} seeds one after another"
        text += f", {steps[0]:,} env steps each" if steps else ""
        return text + (f"; {len(errors)} failed: {errors[0]}" if errors else "")
    return None


def trained_under_other_reward(run: PlannerRun, config: CompareConfig) -> dict | None:
    """A reused learner's reward overrides when they are not ``config``'s (else None)."""
    trained = run.info.get("trained_reward")
    return None if trained is None or trained == dict(config.reward) else trained


def rescored(
    run: PlannerRun, env: env_lib.ArmReachEnv, ps: ProblemSet, scored_on: str
) -> PlannerRun:
    """A run from `load_results`, checked against the problem set and scored again here.

    Its trajectories, planning times and statuses are kept; every score is recomputed by this
    version's scoring code, so all rows of a report are scored alike even when the run was
    scored by an older one (a column added since, such as ``success_eq17``). ``scored_on`` is
    ``ps``'s `problems.fingerprint`; the run must carry the same.
    """
    if run.info.get("problem_set") != scored_on:
        raise ValueError(
            f"earlier results of {run.planner} were scored on other problems than this "
            f"comparison's ({run.info.get('problem_set')} vs {scored_on}): reuse "
            "them with the problems.npz they were scored on (`load_results` returns it)"
        )
    scores = [
        score_planned(
            env,
            ps,
            seed_scores[0]["seed"],
            [
                (q, score["planning_time_s"], score["status"])
                for score, q in zip(seed_scores, seed_q, strict=True)
            ],
        )
        for seed_scores, seed_q in zip(run.scores, run.trajectories, strict=True)
    ]
    return dataclasses.replace(run, scores=scores)


def _jsonable(value: Any) -> Any:
    """JSON-ready values: NaN and inf become None, numpy scalars Python numbers."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def results_json(comparison: Comparison) -> dict[str, Any]:
    """Everything measured, per problem, per planner, per seed, plus summaries and reductions.

    Args:
      comparison: the finished comparison.

    Returns:
      A JSON-ready dict (NaN written as null).
    """
    scores = comparison.scores()
    ps = comparison.problem_set
    planners = {}
    for name, run in comparison.runs.items():
        stats = aggregate(run.scores)
        planners[name] = {
            "name": registry.name(name),
            "info": run.info,
            "summary": {
                k: dataclasses.asdict(v) if isinstance(v, Stat) else v for k, v in stats.items()
            },
            "seed_summaries": seed_summaries(run.scores),
            "scores": run.scores,
        }
    return _jsonable(
        {
            "config": dataclasses.asdict(comparison.config),
            "problem_set": {"scene": ps.scene, "seed": ps.seed, "num_problems": ps.num_problems}
            | ps.settings(),
            "wall_time_s": comparison.wall_time_s,
            "planners": planners,
            "reductions": [dataclasses.asdict(r) for r in reductions(scores)],
        }
    )


def _problem0(run: PlannerRun) -> np.ndarray | None:
    """The first seed's trajectory on problem 0 that exists (None if no seed has one)."""
    for seed_q in run.trajectories:
        if seed_q[0] is not None:
            return seed_q[0]
    return None


def solved_by_both(
    runs: dict[str, PlannerRun], planners: tuple[str, ...]
) -> tuple[int, dict[str, np.ndarray]] | None:
    """The first problem every planner's first seed solved (executable), with their trajectories.

    None where a planner did not run or no problem was solved by all of them.
    """
    if any(p not in runs for p in planners):
        return None
    first_seeds = [runs[p].scores[0] for p in planners]
    for i in range(len(first_seeds[0])):
        if all(seed[i]["success"] for seed in first_seeds):
            return i, {p: runs[p].trajectories[0][i] for p in planners}
    return None


def write_outputs(comparison: Comparison, out_dir: str | Path, plots: bool = True) -> dict:
    """Writes the report, the raw results, the problem set, problem 0's trajectories and plots.

    Files: ``report.md`` (both tables), ``results.json`` (`results_json`), ``problems.npz``,
    ``trajectories.npz`` (every planner's joint trajectory of every seed and problem, for
    `load_results`), ``trajectories/<planner>_problem0.csv``, and with ``plots``:
    ``time_vs_success.png`` (execution time against executable success),
    ``td3x_and_rrt_problem<i>.png`` (side by side, the first problem both solved),
    ``comparison_bars.png``,
    ``tool_paths_problem0.png``, ``joints_<planner>_problem0.png`` for td3x and rrt.

    Args:
      comparison: the finished comparison.
      out_dir: the folder (created).
      plots: whether to draw the pictures (matplotlib).

    Returns:
      ``{what: path}`` of every file written.
    """
    out = Path(out_dir)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    ps, env = comparison.problem_set, comparison.env
    scores = comparison.scores()
    files: dict[str, Path] = {}
    files["problems"] = problems.save_problem_set(out / "problems.npz", ps)
    title = f"td3x comparison: {ps.scene}, {ps.num_problems} problems"
    files["report"] = out / "report.md"
    files["report"].write_text(report_markdown(scores, comparison.notes(), title))
    files["results"] = out / "results.json"
    files["results"].write_text(json.dumps(results_json(comparison), indent=1))
    files["trajectories"] = out / TRAJECTORIES_FILE
    np.savez_compressed(
        files["trajectories"],
        **{
            _trajectory_key(name, k, i): q
            for name, run in comparison.runs.items()
            for k, seed_q in enumerate(run.trajectories)
            for i, q in enumerate(seed_q)
            if q is not None
        },
    )
    first = {name: _problem0(run) for name, run in comparison.runs.items()}
    first = {name: q for name, q in first.items() if q is not None}
    for name, q in first.items():
        path = out / "trajectories" / f"{name}_problem0.csv"
        files[f"csv_{name}"] = trajectory.save_csv(
            path, trajectory.Trajectory.from_positions(q, ps.dt)
        )
    if not plots:
        return files
    table = {}
    for name, run in comparison.runs.items():
        stats = aggregate(run.scores)
        table[registry.name(name)] = {
            m: (stats[m].mean, stats[m].std) for m in BAR_METRICS if isinstance(stats.get(m), Stat)
        }
    files["bars"] = plots_lib.comparison_bars(
        table, out / "comparison_bars.png", metrics=BAR_METRICS, title=title
    )
    files["time_vs_success"] = plots_lib.time_against_success(
        table,
        out / "time_vs_success.png",
        criterion=f"executable: {EXECUTABLE.label()}",
        title=f"{title}: execution time against executable success",
    )
    if first:
        files["tool_paths"] = tool_paths.tool_path_3d(
            env,
            {registry.name(name): q for name, q in first.items()},
            out / "tool_paths_problem0.png",
            obstacles=problems.problem_obstacles(ps, 0),
            target_pos=np.asarray(ps.problems.target_pos[0]),
            title=f"problem 0 of {ps.scene}",
        )
    pair = solved_by_both(comparison.runs, ("td3x", "rrt"))
    if pair is not None:
        i, paths = pair
        files["td3x_and_rrt"] = tool_paths.tool_path_3d(
            env,
            {registry.name(name): q for name, q in paths.items()},
            out / f"td3x_and_rrt_problem{i}.png",
            obstacles=problems.problem_obstacles(ps, i),
            target_pos=np.asarray(ps.problems.target_pos[i]),
            title=f"problem {i} of {ps.scene}, an executable success of both",
            side_by_side=True,
        )
    for name in ("td3x", "rrt"):
        q = first.get(name)
        if q is not None and len(q) >= 2:
            files[f"joints_{name}"] = plots_lib.joint_plot(
                q,
                ps.dt,
                out / f"joints_{name}_problem0.png",
                limits=env.limits,
                title=f"{registry.name(name)}, problem 0",
            )
    return files


TRAJECTORIES_FILE = "trajectories.npz"


def _trajectory_key(planner: str, k: int, i: int) -> str:
    return f"{planner}/seed{k}/problem{i}"


def load_results(
    out_dir: str | Path, planners: Sequence[str] | None = None
) -> tuple[Path, dict[str, PlannerRun]]:
    """The planner runs a comparison wrote (`write_outputs`), to reuse in another one.

    Args:
      out_dir: the comparison's folder (``results.json``, ``trajectories.npz``, ``problems.npz``).
      planners: the planners to take (None: all it holds).

    Returns:
      ``(problems.npz path, {planner: PlannerRun})``: the scores as scored there (NaN restored
      where JSON holds null), the trajectories, and the run's info plus ``reused_from`` and, for
      the learners, ``trained_reward``: the reward overrides they were trained under.

    Raises:
      ValueError: a folder without results, or a planner it does not hold.
    """
    out = Path(out_dir)
    if not (out / "results.json").exists() or not (out / TRAJECTORIES_FILE).exists():
        raise ValueError(f"'{out}' holds no comparison results (results.json, {TRAJECTORIES_FILE})")
    saved_results = json.loads((out / "results.json").read_text())
    results, config = saved_results["planners"], saved_results["config"]
    names = list(results) if planners is None else [p for p in PLANNERS if p in planners]
    missing = sorted(set(planners or ()) - set(results))
    if missing:
        raise ValueError(f"'{out}' holds no results of {missing}; it has {sorted(results)}")
    scored_on = _file_fingerprint(out / "problems.npz")
    runs = {}
    with np.load(out / TRAJECTORIES_FILE) as saved:
        for name in names:
            scores = [
                [{k: math.nan if v is None else v for k, v in score.items()} for score in seed]
                for seed in results[name]["scores"]
            ]
            trajectories = [
                [saved.get(_trajectory_key(name, k, i)) for i in range(len(seed))]
                for k, seed in enumerate(scores)
            ]
            info = {"reused_from": str(out)}
            if PLANNERS[name].learner:
                info["trained_reward"] = config["reward"]
            info |= results[name]["info"]  # the first origin stays
            info["problem_set"] = scored_on  # this folder's trajectories belong to its set
            runs[name] = PlannerRun(name, scores, trajectories, info)
    return out / "problems.npz", runs


def _file_fingerprint(path: str | Path) -> str:
    return problems.fingerprint(problems.load_problem_set(path))


def load_reused(
    folders: Sequence[str | Path],
    rerun: Sequence[str] = (),
    problems_path: str | Path | None = None,
) -> tuple[Path | None, dict[str, PlannerRun]]:
    """The planner runs of several comparison folders, to reuse in one comparison.

    Args:
      folders: comparison folders (`write_outputs`); a planner is taken from the first that holds it.
      rerun: planners to leave out although a folder holds them (they run again).
      problems_path: the problem set the comparison is to run on (None: the first folder's).

    Returns:
      ``(problems_path, or the first folder's problems.npz, or None without either;
      {planner: PlannerRun})``.

    Raises:
      ValueError: a folder scored on another problem set than the others or ``problems_path``.
    """
    runs: dict[str, PlannerRun] = {}
    wanted = None if problems_path is None else _file_fingerprint(problems_path)
    for folder in folders:
        saved, held = load_results(folder)
        scored_on = _file_fingerprint(saved)
        if wanted is not None and scored_on != wanted:
            raise ValueError(
                f"'{folder}' was scored on other problems than {problems_path}: reuse only "
                "folders of the problem set the comparison runs on (each folder's problems.npz)"
            )
        problems_path, wanted = problems_path or saved, wanted or scored_on
        runs.update({n: run for n, run in held.items() if n not in runs and n not in rerun})
    return (None if problems_path is None else Path(problems_path)), runs
