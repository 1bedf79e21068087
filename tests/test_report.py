"""`td3x eval RUN --out DIR`: the report's files, reproducible on the saved problem set, refusals."""

import csv
import json
import re

import jax
import numpy as np
import pytest
import test_runner

from td3x import cli
from td3x.evaluation import problems, report, trajectory

TINY = [*test_runner.TINY, "--checkpoint-every", "12"]
"""test_runner's tiny run (the same compiled programs: both files run on one worker and share its
XLA cache, tests/conftest.py), with one checkpoint at the end."""


@pytest.fixture(scope="module")
def run(tmp_path_factory, xla_cache):
    """One tiny trained run shared by the tests (training and its compile dominate their time).

    Every compile of the module goes into the cache: the run's, which test_runner's identical run
    loads instead of compiling (or the other way round), and the rollout that each `td3x eval`
    below would compile again for its freshly loaded policy.
    """
    name = "jax_persistent_cache_min_compile_time_secs"
    before = getattr(jax.config, name)
    jax.config.update(name, 0.0)
    out = tmp_path_factory.mktemp("report") / "run"
    assert cli.main(["train", *TINY, "--out", str(out)]) == 0
    yield out
    jax.config.update(name, before)


def test_eval_report_files_and_reproducible_problem_set(run, tmp_path, capsys):
    report = tmp_path / "report"
    args = ["eval", str(run), "--out", str(report), "--episodes", "5", "--export", "2"]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "success, executable (1 cm, 0.01 rad, at rest <= 0.05 rad/s)" in printed
    assert "success, eq. 17 (1 cm, 0.01 rad, speed free)" in printed and "problem 0:" in printed
    summary = json.loads((report / "summary.json").read_text())
    assert summary["criteria"]["success_task"].startswith("the env's own task = eq. 17")
    # Always both: the policy alone and with the fine-positioning servo, on the same problems.
    # Each phase names the filter, the fine positioning and the shield it ran with.
    conditions = "Butterworth filter order 2 at 3 Hz, fine positioning {}, no shield"
    alone, fine = conditions.format("off"), conditions.format("on")
    assert f"policy alone ({alone}):" in printed
    assert f"policy + fine positioning ({fine}):" in printed
    # Each phase says how long its rollout and its scoring took (a large set takes minutes).
    assert re.search(r"policy alone: rolled out in \d+\.\d s .*, scored in \d+\.\d s", printed)
    servo = summary["with_fine_positioning"]
    assert summary["conditions"] == alone and servo["conditions"] == fine
    assert servo["num_problems"] == 5 and set(servo["criteria"]) == set(summary["criteria"])
    assert (report / "per_problem_fine_positioning.csv").exists()
    assert summary["num_problems"] == 5 and summary["env_agreement_rate"] == 1.0
    with open(report / "per_problem.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["problem"]) for r in rows] == [0, 1, 2, 3, 4]
    saved = problems.load_problem_set(report / "problems.npz", scene="open")
    exported = trajectory.load_trajectory(report / "trajectories" / "problem_001.csv")
    np.testing.assert_allclose(exported.q[0], saved.problems.start_q[1], atol=1e-6)
    assert len(exported.q) - 1 == int(float(rows[1]["steps"]))
    assert (report / "validation.txt").read_text().count("problem ") == 2
    for name in ("joints_000.png", "tool_path_001.png", "learning_curves.png"):
        assert (report / name).stat().st_size > 1000, name
    assert not (report / "trajectories" / "problem_002.csv").exists()

    # The saved set reproduces the same scores.
    again = tmp_path / "again"
    problem_file = str(report / "problems.npz")
    assert cli.main(["eval", str(run), "--problems", problem_file, "--out", str(again)]) == 0
    assert (
        json.loads((again / "summary.json").read_text())["success_rate"] == summary["success_rate"]
    )
    assert not (again / "problems.npz").exists()


def test_eval_refuses_a_problem_set_of_another_scene(run, tmp_path, capsys):
    import td3x

    env = td3x.make_env("shelf", pool_size=16)
    other = problems.save_problem_set(tmp_path / "shelf.npz", problems.make_problem_set(env, 4, 0))
    code = cli.main(["eval", str(run), "--problems", str(other), "--out", str(tmp_path / "r")])
    assert code == 2
    assert "shelf" in capsys.readouterr().err


def test_devices_flag_is_checked(tmp_path, capsys):
    assert cli.main(["train", *TINY, "--out", str(tmp_path / "x"), "--devices", "zero"]) == 2
    assert "--devices takes a positive number or 'all'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_printed_scores_keep_one_column_whatever_their_size(capsys):
    summary = {"conditions": "filter off, no shield", "success_rate": 0.5, "shield_rate": 0.0003125}
    summary.update(execution_time_s_mean=1.964, tool_path=12345678.0)
    shown = (("execution_time_s_mean", "time s"), ("shield_rate", "shield"))
    report.print_phases({"policy alone": (summary, {"success": "executable"})}, shown)
    report.print_phases({"p": (summary, {})}, (("tool_path", "m"), ("missing", "none")))
    lines = capsys.readouterr().out.splitlines()
    assert lines[1:4] == [
        "     0.5000  success, executable",
        "      1.964  time s",
        "    3.1e-04  shield",
    ]
    assert lines[5:] == ["    1.2e+07  m", "          -  none"]
