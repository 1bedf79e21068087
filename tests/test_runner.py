"""Training runs on disk: CLI settings, kill and resume bit for bit, refusals, export and eval."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from td3x import cli
from td3x.evaluation import policy_file
from td3x.sim import env as env_lib
from td3x.sim import reward
from td3x.training import checkpoint, flags, runner
from td3x.training.settings import build_env

TINY = [
    "--scene", "open", "--num-envs", "4", "--total-env-steps", "256", "--steps-per-epoch", "4",
    "--prefill-env-steps", "64", "--batch-size", "32", "--buffer-capacity", "512",
    "--updates-per-step", "1", "--actor-hidden", "16", "16", "--critic-hidden", "16", "16",
    "--eval-every", "3", "--eval-envs", "4", "--checkpoint-every", "1", "--pool-size", "32",
    "--reward-max-steps-one-episode", "12", "--quiet",
]  # fmt: skip
"""12 epochs of 16 env steps after a 64-step prefill, a checkpoint after each: the kill after the
second leaves ten to resume (each epoch saves, ~0.3 s, so the kill cannot miss the end)."""


def tiny_spec(tmp_path, *extra):
    args = cli.build_parser().parse_args(["train", *TINY, "--out", str(tmp_path / "x"), *extra])
    return cli._settings(args)[0]


def leaves_equal(a, b) -> list[str]:
    """Paths of the leaves that differ bitwise."""
    flat_a = jax.tree_util.tree_flatten_with_path(a)[0]
    flat_b = jax.tree.leaves(b)
    return [
        jax.tree_util.keystr(path)
        for (path, x), y in zip(flat_a, flat_b, strict=True)
        if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
    ]


def test_settings_resolve_defaults_preset_file_and_flags(tmp_path):
    config = tmp_path / "c.json"
    config.write_text(
        json.dumps({"scene": "shelf", "train": {"batch_size": 64}, "hparams": {"gamma": 0.9}})
    )
    args = cli.build_parser().parse_args(
        [
            "train",
            "--config",
            str(config),
            "--preset",
            "vanilla",
            "--batch-size",
            "128",
            "--actor-lr",
            "1e-3",
        ]
    )
    spec, out = cli._settings(args)
    assert spec.scene == "shelf" and spec.preset == "vanilla"
    assert spec.train.batch_size == 128  # the flag beats the file
    assert spec.hparams["gamma"] == pytest.approx(0.9) and spec.hparams[
        "actor_lr"
    ] == pytest.approx(1e-3)
    assert spec.train.prioritized is False and spec.env["filter_order"] == 0  # vanilla
    assert out == "runs/shelf-vanilla-0"
    paper = cli._settings(cli.build_parser().parse_args(["train"]))[0]
    assert paper.train.prioritized is True and paper.env["filter_order"] == 2


def test_bad_settings_are_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["train", *TINY, "--out", str(out), "--batch-size", "4096"])
    assert code == 2
    assert "batch_size" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(["train", *TINY, "--out", str(out), "--actor-lr", "-1"]) == 2
    assert "actor_lr" in capsys.readouterr().err
    assert cli.main(["train", *TINY, "--out", str(out), "--policy-delay", "0"]) == 2
    assert "policy_delay" in capsys.readouterr().err
    assert not out.exists()


def test_kinematics_from_a_yaml_config_or_a_flag_and_a_bad_value_is_a_clear_error(tmp_path, capsys):
    config = tmp_path / "c.yaml"
    config.write_text("scene: open\nenv:\n  kinematics: mjx\n  pool_size: 16\n")
    spec = cli._settings(cli.build_parser().parse_args(["train", "--config", str(config)]))[0]
    assert spec.env["kinematics"] == "mjx"
    env = build_env(spec)
    assert env.config.kinematics == "mjx" and env.kinematics.tree is None  # the former MJX path
    assert tiny_spec(tmp_path, "--kinematics", "mjx").env["kinematics"] == "mjx"
    assert "kinematics" not in tiny_spec(tmp_path).env  # EnvConfig's default, "tree"
    config.write_text("env:\n  kinematics: fast\n")
    out = tmp_path / "run"
    assert cli.main(["train", *TINY, "--config", str(config), "--out", str(out)]) == 2
    assert (
        "--kinematics (config file: env.kinematics) must be one of ('tree', 'mjx'), got 'fast'"
        in capsys.readouterr().err
    )
    assert not out.exists()


def run_cli(args, cache=None, **kwargs):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if cache is not None:  # reuse the parent's compiled programs instead of compiling them again
        env.update(
            JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0"
        )
    return subprocess.Popen([sys.executable, "-m", "td3x.cli", "train", *args], env=env, **kwargs)


def committed(directory: Path, step: int) -> bool:
    return (directory / f"step_{step:010d}" / "COMMIT").exists()


@pytest.fixture
def compile_cache(xla_cache):
    """The persistent XLA cache (tests/conftest.py), shared with the subprocesses; every compile
    of the test goes into it."""
    name = "jax_persistent_cache_min_compile_time_secs"
    before = getattr(jax.config, name)
    jax.config.update(name, 0.0)
    yield xla_cache
    jax.config.update(name, before)


def test_kill_and_resume_equals_uninterrupted_run(tmp_path, compile_cache):
    # The uninterrupted run, in this process.
    spec = tiny_spec(tmp_path)
    whole = runner.Run.start(spec, tmp_path / "whole")
    final = whole.run(console=False)
    epochs = whole.trainer.num_epochs
    assert epochs >= 4
    # The same run in a subprocess, SIGKILLed once its second checkpoint is on disk.
    out = tmp_path / "killed"
    proc = run_cli(
        [*TINY, "--out", str(out)],
        compile_cache,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 240
    while not committed(out / runner.CHECKPOINT_DIR, 2):
        assert proc.poll() is None, "training ended before it could be killed"
        assert time.monotonic() < deadline, "no second checkpoint within 240 s"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    latest = checkpoint.latest_step(out / runner.CHECKPOINT_DIR)
    assert 2 <= latest < epochs, "the kill must land before the end of training"
    resumed = run_cli(["--resume", str(out)], compile_cache)
    assert resumed.wait(timeout=300) == 0
    run = runner.Run.resume(out)
    restored = run.initial_state()
    assert int(restored.epoch) == epochs
    assert leaves_equal(final, restored) == []
    # The best evaluation's policy is kept, the same one whether or not the run was killed.
    rows = [json.loads(line) for line in (tmp_path / "whole" / "metrics.jsonl").open()]
    evals = [r for r in rows if not np.isnan(r["eval/success_rate"])]
    assert len(evals) >= 2
    best = whole.best_evaluation()
    assert best["success_rate"] == pytest.approx(max(r["eval/success_rate"] for r in evals))
    assert best == run.best_evaluation()
    kept = [
        policy_file.read_policy(d / runner.BEST_POLICY_FILE)[0] for d in (tmp_path / "whole", out)
    ]
    assert leaves_equal(*kept) == []
    # The export is there and `td3x eval` scores it.
    scores = policy_file.score_policy(out, num_problems=4)
    assert list(scores) == ["policy alone", "policy + fine positioning"]
    stats, labels = scores["policy alone"]
    assert set(labels) == {"success", "success_eq17", "success_task"}
    assert labels["success"].startswith("executable (1 cm, 0.01 rad, at rest <= 0.05 rad/s)")
    assert labels["success_task"] == "the env's own task = eq. 17 (1 cm, 0.01 rad, speed free)"
    assert {"success_rate", "success_eq17_rate", "collision_rate"} <= set(stats)
    assert 0.0 <= stats["success_task_rate"] <= 1.0 and stats["num_problems"] == 4
    servo_stats, _ = scores["policy + fine positioning"]
    assert servo_stats["num_problems"] == 4


def test_start_refuses_an_existing_run_and_resume_takes_no_settings(tmp_path, capsys):
    spec = tiny_spec(tmp_path)
    out = tmp_path / "run"
    out.mkdir()
    (out / runner.RUN_FILE).write_text(json.dumps(spec.to_json()))
    before = (out / runner.RUN_FILE).read_text()
    with pytest.raises(ValueError, match="already holds a run"):
        runner.Run.start(spec, out)
    assert (out / runner.RUN_FILE).read_text() == before
    assert cli.main(["train", "--resume", str(out), "--num-envs", "8"]) == 2
    assert "--resume takes no other settings" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(tmp_path / "nothing")]) == 2


def test_flag_help_comes_from_attribute_sections_and_field_docstrings():
    env_docs = flags.field_docs(env_lib.EnvConfig)
    assert env_docs["pool_seed"] == "seed of that draw."
    assert env_docs["observation"].startswith("the fields of the observation, in order")
    assert env_docs["observation"].endswith("so a policy cannot tell how to stop.")
    assert "Paper: 0.01 m." in flags.field_docs(reward.RewardConfig)["r_T"]
