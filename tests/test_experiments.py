"""The experiments' configs and ablation variants resolve to the runs they say they are."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import td3x
from td3x import cli
from td3x.compare.config import load_config
from td3x.evaluation import problems
from td3x.sim import criteria
from td3x.training.settings import read_config_file, resolve_settings

ROOT = Path(__file__).parents[1]
CONFIGS = sorted((ROOT / "experiments/configs").glob("*.yaml"))


def _tool(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / f"experiments/tools/{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _ablation():
    return _tool("ablation")


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_config_resolves(path):
    if path.name.startswith("compare_"):
        assert load_config(path).planners
    else:
        spec = resolve_settings(read_config_file(path))
        assert spec.scene in {"open", "shelf", "pillars", "overhead"}


def test_paper_configs_are_the_paper_as_printed():
    for name in ("open_paper_cpu.yaml", "shelf_paper_gpu.yaml"):
        spec = resolve_settings(read_config_file(ROOT / "experiments/configs" / name))
        assert spec.preset == "paper" and spec.env["filter_order"] == 2, name
        assert (spec.reward["r_T"], spec.reward["theta_T"]) == (
            criteria.EQ17.r_T,
            criteria.EQ17.theta_T,
        ), name


def _variant_spec(config: str, flags: list[str]):
    args = cli.build_parser().parse_args(["train", "--config", config, *flags])
    return cli._settings(args)[0]


def test_each_paper_variant_switches_off_its_improvement_alone(tmp_path):
    ablation = _ablation()
    config, variants = ablation.FAMILIES["paper"]
    config = str(ROOT / config)
    base = _variant_spec(config, [])
    changed = {}
    for name, flags in variants.items():
        source = (
            ablation.without_hparams(config, tmp_path)
            if name == ablation.DEFAULT_HPARAMS
            else config
        )
        spec = _variant_spec(source, flags)
        diff = {
            f"env.{k}"
            for k in base.env.keys() | spec.env.keys()
            if base.env.get(k) != spec.env.get(k)
        }
        diff |= {
            f"reward.{k}"
            for k in base.reward.keys() | spec.reward.keys()
            if base.reward.get(k) != spec.reward.get(k)
        }
        diff |= {f"hparams.{k}" for k in base.hparams if base.hparams[k] != spec.hparams[k]}
        diff |= {
            f"train.{k}"
            for k in vars(base.train)
            if getattr(base.train, k) != getattr(spec.train, k)
        }
        changed[name] = diff
    assert changed["paper preset"] == set()
    assert changed["filter off"] == {"env.filter_order"}
    assert changed["uniform replay"] == {"train.prioritized"}
    assert changed["no noise decay"] == {
        "train.noise_schedule",
        "hparams.noise_start",
        "hparams.noise_floor",
    }
    assert changed["distance-only reward"] == {"reward.w_s", "reward.w_t", "reward.w_l"}
    assert changed[ablation.DEFAULT_HPARAMS] == {"hparams.critic_lr"}  # the config's only one
    assert "env.filter_order" in changed["vanilla preset"]


def test_every_executable_variant_parses():
    ablation = _ablation()
    config, variants = ablation.FAMILIES["executable"]
    for flags in variants.values():
        assert _variant_spec(str(ROOT / config), flags).train.num_envs == 32


def test_the_shield_variants_train_with_the_shield_and_the_time_limit_reaches_td3x(
    tmp_path, monkeypatch
):
    ablation = _ablation()
    config, variants = ablation.FAMILIES["executable"]
    base = _variant_spec(str(ROOT / config), [])
    shield, slide = (
        _variant_spec(str(ROOT / config), variants[name]).env
        for name in ("shield in training", "shield with the slide in training")
    )
    assert not base.env.get("shield") and shield["shield"] and not shield.get("shield_slide")
    assert slide["shield"] and slide["shield_slide"]
    calls = []
    monkeypatch.setattr(ablation, "_td3x", lambda *args: calls.append(args))
    ablation.run_variant(tmp_path, "shield in training", ["--shield"], 0, config, 8, 2.5)
    train, evaluate = calls
    assert train[0] == "train" and train[-3:] == ("--shield", "--time-limit-min", "2.5")
    assert evaluate[0] == "eval" and "--time-limit-min" not in evaluate
    ablation.run_variant(tmp_path, "filter off", ["--filter-order", "0"], 0, config, 8)
    assert "--time-limit-min" not in calls[2]


def test_the_executable_comparison_keeps_each_learner_preset_task_and_filter():
    from td3x.compare.learners import run_spec

    config = load_config(ROOT / "experiments/configs/compare_executable_gpu.yaml")
    td3x_spec, paper, vanilla = (run_spec(config, p) for p in ("td3x", "td3x_paper", "td3"))
    assert td3x_spec.preset == "executable" and td3x_spec.env["eval_shield"]
    assert td3x_spec.reward["v_T"] == criteria.EXECUTABLE.v_rest
    assert paper.preset == "paper" and paper.env["filter_order"] == 2
    assert (paper.reward.get("r_T", 0.01), paper.reward.get("theta_T", 0.01)) == (0.01, 0.01)
    assert vanilla.env["filter_order"] == 0
    assert {"td3x_unshielded", "teaching_ruckig"} <= set(config.planners)
    # td3x scored with the shield's slide, as its held-out runs are.
    assert td3x_spec.env["shield_slide"] and td3x_spec.env["eval_shield"]
    assert not paper.env.get("shield") and not paper.env.get("eval_shield")


def test_heldout_vs_planner_pairs_the_problems_both_solved(tmp_path):
    """Three problems: td3x solves 0 and 1, the planner 1 and 2; only problem 1 is compared."""
    import csv
    import json

    evals, compare = tmp_path / "eval", tmp_path / "cmp"
    evals.mkdir()
    compare.mkdir()
    fields = ["success", "execution_time_s", "jerk_mean", "jerk_max", "jerk_integrated_sq"]
    with open(evals / "per_problem_fine_positioning.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(fields)
        writer.writerows(
            [["True", 9, 9, 9, 9], ["True", 3.0, 40, 120, 9e4], ["False", "", "", "", ""]]
        )
    scores = [
        {"problem": 2, "success": True, **dict.fromkeys(fields[1:], 1.0)},
        {"problem": 0, "success": False, **dict.fromkeys(fields[1:], None)},
        {
            "problem": 1,
            "success": True,
            "execution_time_s": 2.0,
            "jerk_mean": 20,
            "jerk_max": 200,
            "jerk_integrated_sq": 3e4,
        },
    ]
    saved = {"config": {"reward": {}}, "planners": {"rrt": {"scores": [scores], "info": {}}}}
    (compare / "results.json").write_text(json.dumps(saved))
    np.savez(compare / "trajectories.npz")  # as `compare.results.write_outputs` leaves it
    env = td3x.make_env("open", pool_size=8)
    for folder in (evals, compare):  # both scored the same three problems
        problems.save_problem_set(folder / "problems.npz", problems.make_problem_set(env, 3, 0))
    out = _tool("heldout_vs_planner").main([str(evals), str(compare)])
    assert out["td3x"] == pytest.approx(2 / 3) and out["rrt"] == pytest.approx(2 / 3)
    assert out["both"] == 1
    assert out["execution_time_s"] == {"td3x": 3.0, "rrt": 2.0}
    assert out["jerk_max"] == {"td3x": 120.0, "rrt": 200.0}
    with pytest.raises(SystemExit, match=r"holds no results of \['sac'\]"):
        _tool("heldout_vs_planner").main([str(evals), str(compare), "--planner", "sac"])
    problems.save_problem_set(evals / "problems.npz", problems.make_problem_set(env, 3, 1))
    with pytest.raises(SystemExit, match="hold different problems"):
        _tool("heldout_vs_planner").main([str(evals), str(compare)])
