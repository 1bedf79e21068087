"""The evaluation report of a trained policy (``td3x eval RUN --out DIR``): files a person reads.

Scores the exported policy on a saved problem set with `td3x.evaluation.scoring` (every trajectory
metric, the env's own checks), then writes into the output directory:

- ``problems.npz``: the problem set (when it was made here), so other planners score the same ones;
- ``summary.json`` (strict JSON: a metric with no value, e.g. the execution time when nothing
  succeeded, is ``null``) and ``per_problem.csv``: the summary of the policy alone (with ``criteria``:
  what each success rate means; ``conditions``: the filter, servo and shield it ran with;
  ``with_fine_positioning``: the same with the terminal
  fine-positioning servo, `td3x.sim.servo`) and one row per problem
  (``per_problem_fine_positioning.csv`` for the servo's); both are printed;
- ``trajectories/problem_NNN.csv`` and ``.json``: timestamped joint positions, velocities and
  accelerations of the first K problems, each checked by `trajectory.validate` against the robot's
  limits (the verdict is printed and stored in ``validation.txt``);
- ``joints_NNN.png`` and ``tool_path_NNN.png`` for those problems, ``learning_curves.png`` when the
  policy's run directory holds a ``metrics.jsonl``, and ``problem_000.mp4``/``.gif`` with ``video``
  (skipped with the reason where no OpenGL context can be made).
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from td3x.evaluation import plots, policy_file, problems, render, tool_paths, trajectory
from td3x.evaluation import scoring as evaluate
from td3x.files import strict_json

PROBLEM_FILE = "problems.npz"
"""The problem set written next to the report when none was given."""
SHOWN: tuple[tuple[str, str], ...] = (
    ("collision_rate", "collision rate"),
    ("limit_violation_rate", "limit violation rate"),
    ("execution_time_s_mean", "execution time s (executable successes)"),
    ("fine_positioning_time_s_mean", "of it fine positioning s (executable successes)"),
    ("execution_time_eq17_s_mean", "execution time s (eq. 17 successes)"),
    ("joint_path_length_rad_mean", "joint path length rad"),
    ("cartesian_path_length_m_mean", "tool path length m"),
    ("jerk_mean_mean", "mean jerk rad/s^3 (executable successes)"),
    ("jerk_max_mean", "per-trajectory max jerk rad/s^3 (mean over executable successes)"),
    ("jerk_integrated_sq_mean", "integrated squared jerk rad^2/s^5 (executable successes)"),
    ("jerk_integrated_sq_fine_positioning_mean", "of it fine positioning (executable successes)"),
    ("min_clearance_m_mean", "least clearance m"),
    ("final_position_error_m_mean", "final position error m"),
    ("final_orientation_error_rad_mean", "final orientation error rad"),
    ("final_joint_speed_mean", "final joint speed rad/s"),
    ("inference_time_s", "inference time s (all problems)"),
    ("env_agreement_rate", "agreement with the env's own verdicts"),
)
"""(summary key, what it is) printed under each phase by `print_phases`."""


def print_phases(
    scores: dict[str, tuple[dict[str, float], dict[str, str]]],
    shown: tuple[tuple[str, str], ...] = SHOWN,
) -> None:
    """Prints, per phase (`policy_file.PHASES`), the three success rates with their criteria.

    Each phase's header names its conditions (``summary["conditions"]``, `scoring.conditions`:
    the filter, the fine positioning, the shield); the ``shown`` numbers follow its rates.

    Args:
      scores: phase -> (summary, criteria labels), as `policy_file.score_policy` returns.
      shown: (summary key, label) pairs printed after the rates.
    """
    for phase, (summary, labels) in scores.items():
        print(f"  {phase} ({summary['conditions']}):")
        for flag, label in labels.items():
            print(f"    {summary[f'{flag}_rate']:7.4f}  success, {label}")
        for key, label in shown:
            print(f"    {_cell(summary.get(key, math.nan))}  {label}")


def _cell(value: float) -> str:
    """A number in the rates' 7 columns (``-`` for none).

    4 significant digits, or 2 in exponent form where those need more room (``0.0003125`` ->
    ``3.1e-04``).
    """
    if math.isnan(value):
        return f"{'-':>7s}"
    text = f"{value:.4g}"
    return f"{text if len(text) <= 7 else f'{value:.1e}':>7s}"


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def evaluate_run(  # noqa: PLR0913 (td3x eval's options, one each)
    policy_path: str | os.PathLike,
    out: str | os.PathLike | None = None,
    problems: str | os.PathLike | None = None,
    num_problems: int = 64,
    seed: int = 0,
    export: int = 4,
    video: bool = False,
    shield: bool | None = None,
    servo: Mapping[str, Any] | None = None,
    shield_slide: bool | None = None,
) -> int:
    """Scores a policy on a problem set and writes the report (see the module docstring).

    Args:
      policy_path: a run directory or its ``policy.msgpack``.
      out: the report directory; None means ``<run dir>/eval``.
      problems: a saved problem set; None draws ``num_problems`` with ``seed`` and saves them.
      num_problems: problems to draw when ``problems`` is None.
      seed: seed of that draw.
      export: how many problems' trajectories are exported and plotted.
      video: also render problem 0.
      shield: the safety shield on or off (`EnvConfig.shield`); None scores as the run evaluated.
      servo: `td3x.sim.servo.ServoConfig` fields replacing the run's fine positioning.
      shield_slide: the shield's slide candidate on or off (`EnvConfig.shield_slide`); None
        scores as the run evaluated.

    Returns:
      0 (a CLI exit status).

    Raises:
      ValueError: the problem set is for another scene or other env settings.
    """
    policy_path = Path(policy_path)
    run_dir = policy_path if policy_path.is_dir() else policy_path.parent
    out = Path(out) if out is not None else run_dir / "eval"
    out.mkdir(parents=True, exist_ok=True)
    policy, meta = policy_file.load_policy(policy_path)
    env = policy_file.phase_env(meta, servo=False, shield=shield, shield_slide=shield_slide)
    problem_set = _problem_set(env, problems, num_problems, seed, out)
    print(
        f"{policy_path}: {problem_set.num_problems} problems of scene '{problem_set.scene}' "
        "(rates: fractions of them)"
    )
    summaries, records, scores = {}, {}, {}
    for phase, with_servo in policy_file.PHASES.items():
        setting = (servo or True) if with_servo else False
        phase_env = policy_file.phase_env(meta, setting, shield, shield_slide)
        began = time.perf_counter()
        record, seconds = evaluate.record_episodes(phase_env, problem_set, policy)
        rolled = time.perf_counter()
        scores[phase], summaries[phase] = evaluate.score_record(
            phase_env, problem_set, record, seconds
        )
        print(
            f"  {phase}: rolled out in {rolled - began:.1f} s (compile included), "
            f"scored in {time.perf_counter() - rolled:.1f} s",
            flush=True,
        )
        records[phase] = record
        summaries[phase]["criteria"] = evaluate.criteria_labels(phase_env)
        summaries[phase]["conditions"] = evaluate.conditions(phase_env)
    print_phases({phase: (s, s["criteria"]) for phase, s in summaries.items()})
    alone, servo_phase = policy_file.PHASES
    summary = {**summaries[alone], "with_fine_positioning": summaries[servo_phase]}
    (out / "summary.json").write_text(strict_json(summary))
    _write_csv(out / "per_problem.csv", scores[alone])
    _write_csv(out / "per_problem_fine_positioning.csv", scores[servo_phase])
    record, per_problem = records[alone], scores[alone]
    _export(env, problem_set, record, per_problem, out, min(export, problem_set.num_problems))
    if (run_dir / "metrics.jsonl").exists():
        plots.learning_curves([run_dir], out / "learning_curves.png")
    if video:
        _video(env, problem_set, record, out)
    print(f"report in {out}")
    return 0


def _problem_set(env, path, num_problems: int, seed: int, out: Path) -> problems.ProblemSet:
    if path is not None:
        problem_set = problems.load_problem_set(path, scene=env.scene.name)
        problems.check_compatible(env, problem_set)
        return problem_set
    problem_set = problems.make_problem_set(env, num_problems, seed)
    problems.save_problem_set(out / PROBLEM_FILE, problem_set)
    return problem_set


def problem_title(i: int, score: dict) -> str:
    """A picture's title: the problem and its outcome under the strictest criterion it meets.

    Args:
      i: the problem's index.
      score: its `scoring.score_trajectory` dict.

    Returns:
      E.g. ``problem 3: executable``, ``problem 3: eq. 17 only (not at rest)``,
      ``problem 3: the env's own task only``, ``problem 3: collision`` or ``problem 3: missed``.
    """
    if score["success"]:
        outcome = "executable"
    elif score["success_eq17"]:
        outcome = "eq. 17 only (not executable)"
    elif score["success_task"]:
        outcome = "the env's own task only (not eq. 17)"
    else:
        outcome = "collision" if score["collision"] else "missed"
    return f"problem {i}: {outcome}"


def _export(env, problem_set, record, per_problem, out: Path, count: int) -> None:
    folder = out / "trajectories"
    folder.mkdir(exist_ok=True)
    verdicts = []
    for i in range(count):
        q = np.asarray(record.q[i, : int(record.lengths[i]) + 1], np.float64)
        traj = trajectory.Trajectory.from_positions(q, env.dt)
        trajectory.save_csv(folder / f"problem_{i:03d}.csv", traj)
        trajectory.save_json(folder / f"problem_{i:03d}.json", traj, meta={"problem": i})
        check = trajectory.validate(traj, env.limits)
        verdicts.append(f"problem {i}: {check}")
        title = problem_title(i, per_problem[i])
        plots.joint_plot(q, env.dt, out / f"joints_{i:03d}.png", env.limits, title)
        tool_paths.tool_path_3d(
            env,
            {"policy": q},
            out / f"tool_path_{i:03d}.png",
            obstacles=problems.problem_obstacles(problem_set, i),
            target_pos=np.asarray(problem_set.problems.target_pos[i]),
            title=title,
        )
    (out / "validation.txt").write_text("\n".join(verdicts) + "\n")
    print("\n".join(f"  {v}" for v in verdicts))


def _video(env, problem_set, record, out: Path) -> None:
    q = np.asarray(record.q[0, : int(record.lengths[0]) + 1])
    try:
        path = render.render_trajectory(
            env,
            q,
            out / "problem_000.mp4",
            target_pos=np.asarray(problem_set.problems.target_pos[0]),
        )
    except render.RenderUnavailable as err:
        print(f"  video skipped: {err}")
        return
    print(f"  video: {path}")
