"""td3x.compare: seeds, settings, and a tiny end-to-end comparison with reuse of its results."""

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from test_train import PointMass

from td3x.compare.comparison import run_comparison
from td3x.compare.config import config_from_mapping
from td3x.compare.geometric import subsample_path
from td3x.compare.learners import run_spec, train_td3_seeds
from td3x.compare.results import (
    TRAJECTORIES_FILE,
    Comparison,
    load_results,
    load_reused,
    solved_by_both,
    write_outputs,
)
from td3x.compare.runs import PlannerRun, planner_seed
from td3x.evaluation import problems
from td3x.sim import servo


def test_planner_seeds_are_fixed_and_differ_between_problems_and_seeds():
    seeds = {planner_seed(s, i) for s in range(3) for i in range(32)}
    assert len(seeds) == 96 and all(0 <= x < 2**32 - 1 for x in seeds)
    assert planner_seed(1, 4) == planner_seed(1, 4)


def test_subsample_path_keeps_the_last_sample():
    q = np.arange(12.0)[:, None] * np.ones((1, 6))
    np.testing.assert_array_equal(subsample_path(q, 5)[:, 0], [0, 5, 10, 11])
    np.testing.assert_array_equal(subsample_path(q[:11], 5)[:, 0], [0, 5, 10])


def test_solved_by_both_takes_the_first_problem_both_first_seeds_solved():
    def run(name, flags):
        scores = [[{"success": f} for f in flags], [{"success": True} for _ in flags]]
        trajectories = [[np.full((2, 6), float(i)) for i in range(len(flags))]] * 2
        return PlannerRun(name, scores, trajectories)

    runs = {"td3x": run("td3x", [False, True, True]), "rrt": run("rrt", [True, False, True])}
    i, paths = solved_by_both(runs, ("td3x", "rrt"))
    assert i == 2 and sorted(paths) == ["rrt", "td3x"] and paths["td3x"][0, 0] == 2.0
    runs["rrt"] = run("rrt", [True, False, False])
    assert solved_by_both(runs, ("td3x", "rrt")) is None
    assert solved_by_both({"td3x": runs["td3x"]}, ("td3x", "rrt")) is None


def test_config_rejects_unknown_settings():
    with pytest.raises(ValueError, match="unknown comparison setting"):
        config_from_mapping({"scenes": "shelf"})
    with pytest.raises(ValueError, match="unknown planner"):
        config_from_mapping({"planners": ["td3x", "chomp"]})
    with pytest.raises(ValueError, match="td3x_toppra reads the runs of"):
        config_from_mapping({"planners": ["td3x_toppra"]})


TINY = {
    "scene": "open",
    "num_problems": 4,
    "seeds": 2,
    "planners": ["td3x", "td3x_unshielded", "rrt", "teaching", "teaching_ruckig", "td3x_toppra"],
    "train": {
        "num_envs": 8,
        "total_env_steps": 256,
        "steps_per_epoch": 8,
        "prefill_env_steps": 64,
        "updates_per_step": 1,
        "batch_size": 32,
        "buffer_capacity": 512,
        "actor_hidden": [16],
        "critic_hidden": [16],
        "eval_every": 2,
        "eval_envs": 4,
    },
    "env": {"pool_size": 64, "filter_order": 0},
    "reward": {"r_T": 0.05, "theta_T": 3.2, "max_steps_one_episode": 20},
    "rrt": {"time_limit_s": 1.0},
    "teaching": {"random_tries": 8},
}


def test_tiny_comparison_writes_tables_results_and_plots(tmp_path):
    lines = []
    comparison = run_comparison(config_from_mapping(TINY), log=lines.append)
    files = write_outputs(comparison, tmp_path)
    results = json.loads((tmp_path / "results.json").read_text())
    assert list(results["planners"]) == TINY["planners"]
    for name, planner in results["planners"].items():
        # Failures are scored, never dropped: every seed holds all four problems.
        assert planner["summary"]["num_problems"] == 4, name
        assert [len(seed) for seed in planner["scores"]] == [4, 4], name
    # Two seeds trained in one vmapped program, then each rolled out.
    assert results["planners"]["td3x"]["info"]["env_steps"] >= 256
    assert len(results["planners"]["td3x"]["info"]["final_eval_success_rate"]) == 2
    # RRT-Connect has no obstacle to avoid in the open scene and lands on target_q exactly, at
    # rest: an executable arrival, so eq. 17's success too; every executable success is one.
    assert results["planners"]["rrt"]["summary"]["success_rate"]["mean"] == 1.0
    assert results["planners"]["rrt"]["summary"]["success_eq17_rate"]["mean"] == 1.0
    for name, planner in results["planners"].items():
        for seed in planner["scores"]:
            assert all(s["success_eq17"] or not s["success"] for s in seed), name
    report = (tmp_path / "report.md").read_text()
    for name in ("td3x", "RRT-Connect + TOPP-RA", "Manual teaching", "td3x path + TOPP-RA"):
        assert f"| {name} | 2 | 4 |" in report
    assert "| Manual teaching, jerk-limited (Ruckig) | 2 | 4 |" in report
    assert "| td3x, shield off | 2 | 4 |" in report
    # td3x ran with the executable preset, scored with the shield on; the same policies again
    # without it.
    assert results["planners"]["td3x"]["info"]["preset"] == "executable"
    assert any("td3x seed 0: executable success" in line and "shield on" in line for line in lines)
    assert any("shield off seed 0" in line and "no shield" in line for line in lines)
    shielded = results["planners"]["td3x"]["scores"]
    assert not any(s["collision"] for seed in shielded for s in seed)
    # The same teach-pendant programs, played back within the executable preset's jerk limit.
    smooth, sharp = (results["planners"][p]["scores"] for p in ("teaching_ruckig", "teaching"))
    for smooth_seed, sharp_seed in zip(smooth, sharp, strict=True):
        for a, b in zip(smooth_seed, sharp_seed, strict=True):
            assert a["success"] and b["success"]
            assert a["jerk_max"] <= 100.0 * (1 + 1e-6) < b["jerk_max"]
            assert a["execution_time_s"] > b["execution_time_s"]
    assert "-57.03%" in report and "-22.94%" in report
    for picture in ("bars", "time_vs_success", "tool_paths", "joints_td3x", "joints_rrt"):
        assert files[picture].stat().st_size > 1000, picture
    header = (tmp_path / "trajectories" / "rrt_problem0.csv").read_text().splitlines()[0]
    assert header.split(",")[:2] == ["t", "q1"]
    assert any("td3x seed 1" in line for line in lines)
    # Saved runs are taken up again on the same problems (a GPU's learners, a CPU's planners):
    # td3x reused, its paths retimed here as in the first comparison...
    problems_path, saved = load_results(tmp_path, ["td3x"])
    # ... and scored again by this code: a score that is wrong or lacks a column is recomputed.
    for score in saved["td3x"].scores[0]:
        score["success"] = not score["success"]
        del score["success_eq17"]
    partials = []
    again = run_comparison(
        config_from_mapping({**TINY, "planners": ["td3x", "td3x_toppra"]}),
        problems_path=problems_path,
        reuse=saved,
        log=None,
        after_each=lambda c: partials.append(list(c.runs)),
    )
    assert partials == [["td3x"], ["td3x", "td3x_toppra"]]
    for name in ("td3x", "td3x_toppra"):
        for ours, theirs in zip(again.runs[name].scores, comparison.runs[name].scores, strict=True):
            for a, b in zip(ours, theirs, strict=True):
                for key in (
                    "success",
                    "success_eq17",
                    "execution_time_s",
                    "joint_path_length_rad",
                    "jerk_max",
                    *(["planning_time_s"] if name == "td3x" else []),  # reused: kept as measured
                ):
                    np.testing.assert_equal(a[key], b[key], err_msg=f"{name} {key}")
    assert "taken from" in again.notes()["td3x"] and "env steps per seed" in again.notes()["td3x"]
    # A run is reused only on the problem set it was scored on, even called from Python.
    ps = problems.load_problem_set(problems_path)
    other = problems.save_problem_set(tmp_path / "other.npz", dataclasses.replace(ps, seed=7))
    with pytest.raises(ValueError, match="scored on other problems"):
        run_comparison(again.config, problems_path=other, reuse=saved, log=None)
    # A learner scored under another reward than it was trained under says so in the report.
    assert saved["td3x"].info["trained_reward"] == TINY["reward"]
    assert "trained under" not in again.notes()["td3x"]
    rescored = dataclasses.replace(
        again, config=config_from_mapping({**TINY, "reward": {"v_T": 1.0}})
    )
    assert "trained under reward overrides {'r_T': 0.05" in rescored.notes()["td3x"]
    assert "trained under" not in rescored.notes()["td3x_toppra"]
    # Where each planner ran stays with it: td3x was reused (its first origin is kept), the
    # retiming ran here.
    assert again.runs["td3x"].info["device"] == results["planners"]["td3x"]["info"]["device"]
    assert again.runs["td3x_toppra"].info["device"].startswith("cpu")
    assert "on cpu" in again.notes()["td3x_toppra"]
    with pytest.raises(ValueError, match="holds no results of"):
        load_results(tmp_path, ["sac"])
    # Several folders: each planner from the first holding it; --rerun's planners are left out.
    _, runs = load_reused([tmp_path, tmp_path], rerun=["rrt"])
    assert sorted(runs) == [
        "td3x",
        "td3x_toppra",
        "td3x_unshielded",
        "teaching",
        "teaching_ruckig",
    ]
    assert all(run.info["reused_from"] == str(tmp_path) for run in runs.values())


def test_a_training_time_limit_stops_after_the_first_epoch_past_it():
    # The limit is the trainer's loop, not the env's: test_train's 1-D probe compiles in a few
    # seconds where the arm's vmapped init and epoch take half a minute on a CPU. (The comparison
    # above trains on the arm.)
    config = config_from_mapping(TINY)
    spec = run_spec(config, "td3")
    env = PointMass()
    policies, info = train_td3_seeds(spec, env, [0, 1], time_limit_s=0.0)
    # Prefill of ceil(64 / 8) = 8 vectorized steps, then one epoch of 8: (8 + 8) * 8 env steps.
    assert info["epochs"] == 1 and info["env_steps"] == 128 and info["setup_s"] > 0
    obs = np.zeros(env.observation_size, np.float32)
    actions = [np.asarray(p(obs)) for p in policies]
    assert actions[0].shape == (env.action_size,) and not np.allclose(actions[0], actions[1])


def _compare_script():
    path = Path(__file__).parents[1] / "experiments/compare.py"
    spec = importlib.util.spec_from_file_location("compare_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_compare_script_reward_flag_changes_how_every_planner_is_scored(tmp_path, capsys):
    script = _compare_script()
    config = str(Path(__file__).parents[1] / "experiments/configs/compare_cpu.yaml")
    args = ["--config", config, "--scene", "open", "--planners", "rrt", "--seeds", "1"]
    args += ["--num-problems", "2", "--no-plots", "--out", str(tmp_path)]
    assert script.main([*args, "--reward-v-T", "1.0"]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["config"]["reward"]["v_T"] == 1.0
    assert results["config"]["reward"]["r_T"] == 0.05  # the config's own overrides stay
    # RRT + TOPP-RA ends at rest on the target: it succeeds under v_T = 1 as under the paper's.
    assert results["planners"]["rrt"]["summary"]["success_rate"]["mean"] == 1.0
    with pytest.raises(SystemExit):
        script.main([*args, "--reward-v-t", "1.0"])  # a misspelt field: refused before any work
    assert "--reward-v-t" in capsys.readouterr().err
    # Reusing the folder on another problem set than its own is refused before any work.
    ps = problems.load_problem_set(tmp_path / "problems.npz")
    other = problems.save_problem_set(tmp_path / "other.npz", dataclasses.replace(ps, seed=7))
    with pytest.raises(SystemExit, match="scored on other problems than"):
        script.main([*args, "--reuse", str(tmp_path), "--problems", str(other)])
    # ... and so are folders of different problem sets reused together.
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for name in ("results.json", TRAJECTORIES_FILE):
        (mixed / name).write_bytes((tmp_path / name).read_bytes())
    (mixed / "problems.npz").write_bytes(other.read_bytes())
    with pytest.raises(ValueError, match="scored on other problems"):
        load_reused([tmp_path, mixed])


def test_compare_script_seeds_cap_the_brax_seeds_and_bad_counts_exit_cleanly():
    script = _compare_script()
    config = str(Path(__file__).parents[1] / "experiments/configs/compare_executable_gpu.yaml")

    def settings(*flags):
        return script.settings(
            script._parser().parse_args(["--config", config, "--out", "x", *flags])
        )

    assert (settings().seeds, settings().brax_seeds) == (3, 3)
    assert (settings("--seeds", "1").seeds, settings("--seeds", "1").brax_seeds) == (1, 1)
    assert settings("--seeds", "5", "--brax-seeds", "2").brax_seeds == 2
    with pytest.raises(
        SystemExit, match=r"compare.py: brax_seeds must lie in \[1, seeds=1\], got 2"
    ):
        settings("--seeds", "1", "--brax-seeds", "2")


def test_td3x_servo_replaces_the_fine_positioning_of_td3x_alone():
    plain = config_from_mapping(TINY)
    assert run_spec(plain, "td3x").env["servo"] == {"law": "time_optimal"}  # the preset's
    config = config_from_mapping({**TINY, "td3x_servo": {"clear_path_nodes": 16}})
    assert run_spec(config, "td3x").env["servo"] == {"law": "time_optimal", "clear_path_nodes": 16}
    assert run_spec(config, "td3").env == run_spec(plain, "td3").env
    assert servo.with_fields({"gain": 8.0}, {"law": "time_optimal"}) == {
        "gain": 8.0,
        "law": "time_optimal",
    }
    loaded = PlannerRun("td3x", [], [], info={"servo": {"law": "time_optimal"}})
    notes = Comparison(config, None, None, {"td3x": loaded}, 0.0).notes()
    assert "fine positioning with law=time_optimal" in notes["td3x"]
    with pytest.raises(ValueError, match="td3x_servo: .*'speed'"):
        config_from_mapping({**TINY, "td3x_servo": {"speed": 1.0}})
    with pytest.raises(ValueError, match="law must be one of"):
        config_from_mapping({**TINY, "td3x_servo": {"law": "fast"}})
