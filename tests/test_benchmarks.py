"""Smoke runs of the benchmark scripts, and proof that the native baselines do td3x's job.

Each script runs its ``--smoke`` mode through ``main(argv)`` and must write JSON rows with the
expected keys (no speed thresholds: speed is measured, never asserted). The native MuJoCo and
PyBullet distance computations must agree with the env's own d_o and d_self.
"""

import functools
import importlib
import json
import math
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import td3x
from td3x.evaluation import problems
from td3x.sim import reward, scenes

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
native_baselines = importlib.import_module("native_baselines")


@functools.cache
def shelf_env():
    return td3x.make_env("shelf", pool_size=64)


@functools.cache
def shelf_configurations() -> np.ndarray:
    env = shelf_env()
    return np.concatenate([np.asarray(env.pool.start_q[:4]), np.asarray(env.pool.target_q[:4])])


@pytest.mark.parametrize("backend", native_baselines.BACKENDS)
def test_native_distances_agree_with_env(backend):
    env, qs = shelf_env(), shelf_configurations()
    d_o, d_self = env.arm.configuration_distances(qs)
    pos, quat = env.arm.tool_poses(qs)
    sim = native_baselines.make_backend(backend, scenes.load_scene("shelf"))
    out = [sim.evaluate(q) for q in qs]
    np.testing.assert_allclose([o[2] for o in out], d_o, atol=1e-4)
    np.testing.assert_allclose([o[3] for o in out], d_self, atol=1e-4)
    np.testing.assert_allclose([o[0] for o in out], pos, atol=1e-5)
    np.testing.assert_allclose([o[1] for o in out], quat, atol=1e-5)
    # The configurations span real gaps, so agreement is not a constant matching a constant.
    assert np.ptp(d_o) > 0.02 and np.ptp(d_self) > 0.001


def test_urdf_has_one_link_per_capsule_and_the_joints():
    scene = scenes.load_scene("shelf")
    text = native_baselines.urdf_text(scene)
    assert text.count('type="revolute"') == scene.num_joints
    assert text.count("<capsule ") == len(scene.capsule_geoms)
    assert '<link name="tcp">' in text and 'name="tcp_mount" type="fixed"' in text


@pytest.mark.parametrize(
    ("d_prev", "d_t", "d_o", "arrival"),
    [
        (0.30, 0.25, 1.0, {}),  # far
        (0.15, 0.10, 0.08, {"w_v": 0.5}),  # warning zone, inside d_v: R_v charges the speed
        (0.05, 0.005, 0.02, {}),  # collision, on target: no R_suc
        (0.05, 0.005, 0.5, {}),  # on target, clear: R_suc
        (0.05, 0.005, 0.5, {"v_T": 0.4, "w_v": 0.1}),  # on target, too fast: no R_suc
    ],
)
def test_reward_scalar_matches_composite_reward(d_prev, d_t, d_o, arrival):
    cfg = reward.RewardConfig(theta_T=0.5, **arrival)
    q, qd = np.linspace(-1.0, 1.0, 6), np.linspace(0.5, -0.5, 6)
    kwargs = dict(d_prev=d_prev, d_t=d_t, angle_prev=0.4, angle_t=0.3, step=7, path_length=0.6)
    expected, _ = reward.composite_reward(
        cfg, q=jnp.asarray(q), qdot=jnp.asarray(qd), d_o=d_o, **kwargs
    )
    got = native_baselines.reward_scalar(cfg, d_prev, d_t, 0.4, 0.3, q, qd, 7, 0.6, d_o)
    assert math.isclose(got, float(expected), rel_tol=1e-5, abs_tol=1e-3)


def test_orientation_error_of_a_quarter_turn():
    half = math.sqrt(0.5)
    angle = native_baselines.orientation_error(
        np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, half, half])
    )
    assert math.isclose(angle, math.pi / 2, rel_tol=1e-9)


def _rows(path: Path) -> list[dict]:
    data = json.loads(path.read_text())
    assert data["environment"].startswith("jax ")
    return data["rows"]


def test_env_throughput_times_the_fine_positioning_it_is_given(tmp_path):
    out = tmp_path / "servo.json"
    importlib.import_module("env_throughput").main(
        ["--smoke", "--servo", "clear_way", "--json", str(out)]
    )
    (row,) = _rows(out)
    assert row["servo"] == "clear_way" and row["env_steps_per_s"] > 0


def test_env_throughput_times_the_jerk_limits_side_by_side(tmp_path):
    out = tmp_path / "jerk.json"
    importlib.import_module("env_throughput").main(
        ["--smoke", "--jerk", "inf", "100", "--json", str(out)]
    )
    rows = _rows(out)
    assert [row["max_joint_jerk"] for row in rows] == [None, 100.0]  # inf: none, written as null
    assert all(row["env_steps_per_s"] > 0 for row in rows)


def test_env_throughput_smoke_writes_td3x_and_native_rows(tmp_path):
    out = tmp_path / "env.json"
    importlib.import_module("env_throughput").main(
        [
            "--smoke",
            "--kinematics",
            "tree",
            "mjx",
            "--native",
            "mujoco",
            "pybullet",
            "--json",
            str(out),
        ]
    )
    rows = _rows(out)
    assert [r["impl"] for r in rows] == ["td3x", "td3x", "native-mujoco", "native-pybullet"]
    assert [r["kinematics"] for r in rows[:2]] == ["tree", "mjx"]
    for row in rows:
        assert {"scene", "mode", "num_envs", "steps", "median_s", "env_steps_per_s"} <= set(row)
        assert row["scene"] == "open" and row["env_steps_per_s"] > 0
    # The plot script draws one line per td3x path and one dashed line per baseline.
    plot = importlib.import_module("plot_throughput")
    png = plot.main([str(out), "--out", str(tmp_path / "env.png")])
    assert png.stat().st_size > 0
    lines = plot.figure([plot.load(out)]).axes[0].get_lines()
    labels = [line.get_label().split(",")[0] for line in lines]
    assert labels == [
        "td3x open kinematic (tree)",
        "td3x open kinematic (mjx)",
        "native-mujoco open x1",
        "native-pybullet open x1",
    ]
    assert [line.get_linestyle() for line in lines] == ["-", "-", "--", "--"]
    assert lines[0].get_ydata()[0] == rows[0]["env_steps_per_s"]


def test_plot_throughput_rejects_a_file_without_rows(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"environment": "x"}')
    with pytest.raises(ValueError, match="bad.json: no 'rows' list; not a JSON file written by"):
        importlib.import_module("plot_throughput").main([str(bad)])


def test_train_throughput_smoke_writes_a_td3x_row(tmp_path):
    out = tmp_path / "train.json"
    importlib.import_module("train_throughput").main(["--smoke", "--json", str(out)])
    (row,) = _rows(out)
    expected = {
        "impl", "num_envs", "batch_size", "updates_per_step", "compile_s", "env_steps_per_s",
        "updates_per_s", "peak_bytes_in_use", "buffer_bytes_per_transition",
        "env_state_bytes_per_env", "epoch_temp_bytes",
    }  # fmt: skip
    assert expected <= set(row)
    assert row["impl"] == "td3x" and row["env_steps_per_s"] > 0
    # 4 envs x 1 update per step: updates/s is env steps/s / 4.
    assert math.isclose(row["updates_per_s"], row["env_steps_per_s"] / 4, rel_tol=1e-3)
    # One transition is obs + next_obs (20 floats each), 6 actions, reward, discount: 48 floats.
    assert row["buffer_bytes_per_transition"] >= 48 * 4


def test_score_throughput_smoke_scores_rest_to_rest_moves(tmp_path):
    out = tmp_path / "score.json"
    module = importlib.import_module("score_throughput")
    module.main(["--smoke", "--steps", "20", "--json", str(out)])
    (row,) = _rows(out)
    assert row["scene"] == "shelf" and row["problems"] == 32 and row["samples_per_trajectory"] == 21
    assert row["trajectories_per_s"] > 0 and 0.0 <= row["collision_rate"] <= 1.0
    # The scored moves go from each start to its target and are at rest at both ends.
    env = shelf_env()
    problem_set = problems.make_problem_set(env, 3, seed=0)
    q = module.straight_moves(problem_set, 20)
    np.testing.assert_allclose(q[:, 0], problem_set.problems.start_q, atol=1e-6)
    np.testing.assert_allclose(q[:, -1], problem_set.problems.target_q, atol=1e-6)
    np.testing.assert_allclose(q[:, 1] - q[:, 0], 0.0, atol=2e-3 * np.ptp(q, axis=1).max())
    assert np.abs(q[:, 11] - q[:, 10]).max() > np.abs(q[:, 1] - q[:, 0]).max()


def test_time_to_solve_smoke_writes_a_td3x_row(tmp_path):
    out = tmp_path / "tts.json"
    importlib.import_module("time_to_solve").main(
        ["--smoke", "--methods", "td3x", "--first-seed", "1", "--json", str(out)]
        + ["--total-env-steps", "512", "--eval-every", "4"]  # td3x train's flags, over --smoke's
    )
    (row,) = _rows(out)
    assert row["settings"]["total_env_steps"] == 512 and row["settings"]["num_envs"] == 4
    assert row["method"] == "td3x" and row["scene"] == "open" and row["seed"] == 1
    assert {"solved", "time_to_target_s", "env_steps_to_target", "wall_s", "evals"} <= set(row)
    # Every 4 epochs of 4 envs x 8 steps: an evaluation each 128 env steps.
    steps = [e[0] for e in row["evals"]]
    assert len(steps) >= 2 and set(np.diff(steps)) == {128}
    assert all(0.0 <= e[2] <= 1.0 for e in row["evals"])
    assert row["solved"] == (row["time_to_target_s"] is not None)
    # The plot script draws the run against seconds and against env steps, with the target.
    plot = importlib.import_module("plot_time_to_solve")
    assert plot.main([str(out), "--out", str(tmp_path / "tts.png")]).stat().st_size > 0
    by_time, by_steps = plot.figure([importlib.import_module("plot_throughput").load(out)]).axes
    run, target = by_time.get_lines()
    assert run.get_label().startswith("td3x seed 1, cpu")
    assert list(run.get_xdata()) == [e[1] for e in row["evals"]]
    assert list(run.get_ydata()) == [e[2] for e in row["evals"]]
    assert list(by_steps.get_lines()[0].get_xdata()) == [s / 1e6 for s in steps]
    assert list(target.get_ydata()) == [0.9, 0.9]


def test_plot_time_to_solve_refuses_files_without_evaluations(tmp_path, capsys):
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"environment": "x", "rows": [{"method": "sac", "seed": 0}]}))
    with pytest.raises(SystemExit):
        importlib.import_module("plot_time_to_solve").main([str(empty)])
    assert "no evaluations to plot in" in capsys.readouterr().err
    no_rows = tmp_path / "no_rows.json"
    no_rows.write_text('{"environment": "x"}')
    with pytest.raises(ValueError, match="not a JSON file written by time_to_solve.py"):
        importlib.import_module("plot_time_to_solve").main([str(no_rows)])


def test_sweep_throughput_smoke_writes_a_population_row(tmp_path):
    # P = 1 only (each width traces and compiles the whole run anew: about a minute of this CPU);
    # --budget-s 0 skips P = 2 on its predicted time, so the skip path is exercised for free.
    out = tmp_path / "sweep.json"
    importlib.import_module("sweep_throughput").main(
        ["--smoke", "--budget-s", "0", "--json", str(out)]
    )
    row, skipped = _rows(out)
    expected = {
        "population", "members", "env_steps_per_member", "eval_env_steps_per_member", "compile_s",
        "run_s", "sequential_s", "sequential_measured_s", "agents_per_hour_vmapped",
        "agents_per_hour_sequential", "ratio", "env_steps_per_s", "peak_bytes_in_use",
        "planned_bytes",
    }  # fmt: skip
    assert expected <= set(row)
    assert row["scene"] == "open" and row["population"] == row["members"] == 1
    assert row["run_s"] > 0 and row["compile_s"] > 0 and row["sequential_measured_s"] > 0
    # 4 envs x (4 prefill steps + 2 epochs x 2 steps) = 32 transitions per run.
    assert row["env_steps_per_member"] == 32
    # P = 1 is its own baseline: sequential = 1 x its run time.
    assert row["sequential_s"] == row["run_s"] and row["ratio"] == 1.0
    assert row["agents_per_hour_vmapped"] == row["agents_per_hour_sequential"]
    assert math.isclose(row["env_steps_per_s"], 32 / row["run_s"], rel_tol=1e-3)
    assert skipped["population"] == 2 and "--budget-s" in skipped["skipped"]
    assert "run_s" not in skipped


def test_profile_epoch_smoke_times_every_phase_and_passes_the_checks(tmp_path):
    out = tmp_path / "profile.json"
    importlib.import_module("profile_epoch").main(["--smoke", "--json", str(out)])
    (row,) = _rows(out)
    phases = ("env", "insert", "sample", "update")
    expected = {
        "impl", "scene", "num_envs", "batch_size", "updates_per_step", "kinematics",
        "epoch_ms_per_step", "env_steps_per_s", "phases_sum_share", "recompiles", "retraces",
        "donated", "donated_leaves", "state_64bit_leaves", "epoch_jaxpr_f64_eqns",
        "epoch_jaxpr_i64_eqns", "epoch_jaxpr_host_callbacks",
        *(f"{p}_{k}" for p in phases for k in ("ms_per_step", "ms_per_call", "share")),
    }  # fmt: skip
    assert expected <= set(row)
    assert row["scene"] == "open" and row["kinematics"] == "tree"
    assert all(row[f"{p}_ms_per_step"] > 0 for p in (*phases, "epoch"))
    # UTD 2: the sample and update phases run twice per vectorized step.
    assert math.isclose(
        row["update_ms_per_step"], 2 * row["update_ms_per_call"], rel_tol=1e-2, abs_tol=2e-4
    )
    assert row["recompiles"] == 0 and row["retraces"] == 0 and row["epoch_cache_size"] == 1
    assert row["donated"] is True and row["donated_largest_leaf"].startswith(".buffer.data")
    done, total = map(int, row["donated_leaves"].split("/"))
    assert done == total > 0
    assert row["state_64bit_leaves"] == [] and row["epoch_jaxpr_f64_eqns"] == 0
    assert row["epoch_jaxpr_host_callbacks"] == 0


def test_native_workers_that_die_raise_instead_of_hanging():
    # An unknown backend makes every spawned worker fail before the start barrier: measure must
    # stop the others and say so, not wait forever (a GPU host's 16 PyBullet workers once never reported).
    task = native_baselines.task_from_env(td3x.make_env("open", pool_size=8), "open")
    with pytest.raises(
        RuntimeError,
        match=r"native nowhere: 0 of 2 workers reported \(worker exit .*\); 0 had built their env",
    ):
        native_baselines.measure(task, "nowhere", steps=5, workers=2, timeout_s=120)


def test_shield_throughput_smoke_counts_the_fuzzed_steps_and_no_shielded_collision(tmp_path):
    out = tmp_path / "shield.json"
    importlib.import_module("shield_throughput").main(
        ["--smoke", "--jerk", "100", "--json", str(out)]
    )
    off, on = _rows(out)
    assert (off["shield"], on["shield"]) == (False, True)
    assert off["max_joint_jerk"] == on["max_joint_jerk"] == 100.0
    assert on["fuzzed_env_steps"] == 8 * 20 * 2  # --smoke: 8 envs, 20 steps, 2 timed rollouts
    assert on["collisions"] == 0 and off["shield_rate"] == 0
    assert on["env_steps_per_s"] > 0 and off["env_steps_per_s"] > 0


def test_shield_throughput_slide_adds_the_shield_with_its_slide_after_the_two(monkeypatch):
    module = importlib.import_module("shield_throughput")
    calls = []

    def fake_measure(scene, shield, num_envs, steps, repeats, jerk, slide=False):
        calls.append((scene, shield, slide, num_envs))
        return {
            "env_steps_per_s": 100.0 if not shield else 10.0,
            "shield_rate": 0.5,
            "collisions": 0,
            "shield": shield,
            "shield_slide": slide,
        }

    monkeypatch.setattr(module, "measure", fake_measure)
    rows = module.main(["--smoke", "--slide"])
    assert calls == [
        ("shelf", False, False, 8),
        ("shelf", True, False, 8),
        ("shelf", True, True, 8),
    ]
    assert [row["shield_slide"] for row in rows] == [False, False, True]
    assert module.main(["--smoke"]) and calls[3:] == [
        ("shelf", False, False, 8),
        ("shelf", True, False, 8),
    ]
