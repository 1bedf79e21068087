"""What a user of the command line sees (issue 30): words, numbers, errors, help and pictures.

One test (or more) per point of the issue, each fast: most need no env at all; those that do use a
few envs and short episodes.
"""

import contextlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
import test_runner

from td3x import cli, files
from td3x.evaluation import report, tool_paths
from td3x.search import members, population, sweep
from td3x.training import flags, runner, settings

TINY = [a for a in test_runner.TINY if a != "--quiet"]
"""test_runner's tiny run, printing its progress (the same compiled programs, shared through the
XLA cache: this file is in the cli-runs group, tests/conftest.py)."""


@pytest.fixture(scope="module")
def trained(tmp_path_factory, xla_cache):
    """The tiny run trained through ``td3x train``, with what it printed."""
    out = tmp_path_factory.mktemp("ux") / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(["train", *TINY, "--out", str(out)]) == 0
    return out, printed.getvalue()


# -- 1. the end of td3x train says which policy each score is of, on how many episodes, under what -


def test_end_of_training_names_policy_episodes_and_criterion(trained):
    out, printed = trained
    tail = printed.split("\ndone in ")[1]
    best = f"best evaluation ({out / 'policy_best.msgpack'}, at "
    assert best in tail and "of 4 episodes\n  under eq. 17 (1 cm, 0.01 rad, speed free); " in tail
    assert f"the final policy ({out / 'policy.msgpack'}) on 16 fresh problems" in tail
    for line in tail.splitlines():
        if "success" in line and line.strip()[0].isdigit():
            assert "success, " in line and "(" in line, line  # a rate with its criterion


# -- 2. no long silence before the first progress line ---------------------------------------------


def test_training_says_what_it_compiles_before_each_long_wait(trained):
    _, printed = trained
    lines = printed.splitlines()
    assert lines[2].startswith("  success: ")
    assert lines[3] == "compiling and running the prefill (64 random env steps)..."
    assert (
        lines[4].startswith("  done in ")
        and "compiling the training epoch (4 steps of 4" in lines[4]
    )
    assert lines[5].startswith("first epoch done in ") and lines[6].startswith("step 80/256 ")
    # The first evaluation compiles too: said once, before its result.
    said = [i for i, line in enumerate(lines) if line.startswith("compiling and running the eval")]
    first_eval = next(i for i, line in enumerate(lines) if line.startswith("  eval: success "))
    assert len(said) == 1 and said[0] < first_eval, lines
    assert (
        lines[said[0]]
        == "compiling and running the evaluation (4 episodes of at most 200 steps)..."
    )


# -- 3. short progress lines -----------------------------------------------------------------------


def test_progress_lines_fit_a_terminal(trained):
    _, printed = trained
    progress = printed.split("  success: ")[1].split("\ndone in ")[0].splitlines()[1:]
    steps = [line for line in progress if line.startswith("step ")]
    assert len(steps) == 12 and max(len(line) for line in progress) <= 100
    assert printed.count("\n  eval: success ") == 4  # an evaluation every 3 epochs


# -- 7. the run's length says how --total-env-steps was rounded ------------------------------------


def test_the_plan_says_how_total_env_steps_was_rounded(tmp_path, trained):
    _, printed = trained
    exact = "4 envs, 12 epochs of 16 env steps after a 64-step prefill: 256 env steps"
    assert printed.splitlines()[1] == f"  {exact}"
    spec = test_runner.tiny_spec(tmp_path, "--total-env-steps", "200")
    assert runner.Run(spec, tmp_path / "x").plan() == (
        "4 envs, 9 epochs of 16 env steps after a 64-step prefill: 208 env steps\n"
        "  (200 asked, rounded up to whole epochs and to an evaluation every 3 epochs)"
    )


# -- 4. a malformed config file names the file and the line ---------------------------------------


def test_malformed_yaml_config_names_the_file_and_line(tmp_path, capsys):
    config = tmp_path / "broken.yaml"
    config.write_text("scene: open\ntrain:\n  num_envs: 32\n bad: [1\n")
    assert cli.main(["train", "--config", str(config), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "line 4" in err and "Traceback" not in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_malformed_json_config_names_the_file_and_line(tmp_path, capsys):
    config = tmp_path / "broken.json"
    config.write_text('{"scene": "open",\n "train": {"num_envs": }}\n')
    assert cli.main(["train", "--config", str(config), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "line 2" in err


# -- 5, 6, 11. td3x eval: one evaluator, strict JSON, the files its help names, titled pictures ----


def _scores(printed: str) -> list[str]:
    """The success and collision lines of a printed evaluation (both phases)."""
    return [
        line for line in printed.splitlines() if "success, " in line or "collision rate" in line
    ]


def test_quick_eval_and_report_agree_and_write_strict_json(trained, tmp_path, capsys, monkeypatch):
    out, _ = trained
    assert cli.main(["eval", str(out), "--episodes", "4"]) == 0
    quick = capsys.readouterr().out
    titles = []
    draw = tool_paths.tool_path_3d
    monkeypatch.setattr(
        tool_paths, "tool_path_3d", lambda *a, **k: titles.append(k["title"]) or draw(*a, **k)
    )
    folder = tmp_path / "report"
    assert (
        cli.main(["eval", str(out), "--episodes", "4", "--out", str(folder), "--export", "2"]) == 0
    )
    full = capsys.readouterr().out
    assert "4 fresh problems (rates: fractions of them)" in quick
    assert "4 problems of scene 'open' (rates: fractions of them)" in full
    # 6: the same problems, scores and words with or without --out.
    assert len(_scores(quick)) == 8 and _scores(quick) == _scores(full)
    # 5: strict JSON, no bare NaN; an undefined mean (no success to time) is null.
    text = (folder / "summary.json").read_text()

    def refuse(token):
        raise AssertionError(f"summary.json holds {token}")

    summary = json.loads(text, parse_constant=refuse)
    assert summary["num_success"] == 0 and summary["execution_time_s_mean"] is None
    # 11: every tool-path picture names its problem and outcome.
    assert len(titles) == 2 and all(re.fullmatch(r"problem [01]: .+", t) for t in titles), titles


def test_eval_scores_the_fine_positioning_with_the_servo_settings_given(trained, capsys):
    out, _ = trained
    argv = ["eval", str(out), "--episodes", "4", "--servo", "law=time_optimal", "gain=6"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "fine positioning on (time-optimal)" in printed
    assert "fine positioning off" in printed  # the policy alone, beside it
    for wrong, says in [("law=fast", "law must be one of"), ("speed=2", "FIELD in")]:
        with pytest.raises(SystemExit) as exit_info:
            cli.main(["eval", str(out), "--servo", wrong])
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and says in err and "Traceback" not in err


def test_eval_passes_the_shield_and_its_slide_to_both_ways_of_scoring(monkeypatch, capsys):
    """``--shield-slide`` reaches `policy_file.score_policy` (no ``--out``) and
    `report.evaluate_run` (with it); left out, both score as the run evaluated (None)."""
    from td3x.evaluation import policy_file

    asked = []
    monkeypatch.setattr(policy_file, "score_policy", lambda *a, **k: asked.append(k) or {})
    monkeypatch.setattr(report, "print_phases", lambda *a, **k: None)
    monkeypatch.setattr(report, "evaluate_run", lambda *a, **k: asked.append(k) or 0)
    assert cli.main(["eval", "run", "--shield", "--shield-slide"]) == 0
    assert cli.main(["eval", "run", "--no-shield-slide", "--out", "report"]) == 0
    assert cli.main(["eval", "run"]) == 0
    capsys.readouterr()
    assert [(k["shield"], k["shield_slide"]) for k in asked] == [
        (True, True),
        (None, False),
        (None, None),
    ]


def test_eval_help_names_the_files_it_writes(capsys):
    with pytest.raises(SystemExit):
        cli.main(["eval", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "summary.json" in text and "metrics.json" not in text


def test_problem_titles_name_the_outcome():
    score = {"success": False, "success_eq17": True, "success_task": True, "collision": False}
    assert report.problem_title(3, score) == "problem 3: eq. 17 only (not executable)"
    assert report.problem_title(0, {**score, "success": True}) == "problem 0: executable"
    failed = {**score, "success_eq17": False, "success_task": False}
    assert report.problem_title(1, failed) == "problem 1: missed"
    assert report.problem_title(1, {**failed, "collision": True}) == "problem 1: collision"


def test_strict_json_writes_null_for_nan():
    text = files.strict_json({"a": float("nan"), "b": [np.float32(np.inf), 1.5], "c": np.int64(2)})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": 2}


# -- 8. a run names its scene file so that it is found from any folder -----------------------------


def test_a_scene_given_by_relative_path_is_recorded_absolute(tmp_path, monkeypatch):
    (tmp_path / "cell").mkdir()
    scene = tmp_path / "cell" / "my_scene.xml"
    scene.write_text("<mujoco/>")
    monkeypatch.chdir(tmp_path)
    spec, out = settings.layered({"scene": "cell/my_scene.xml"})
    assert spec.scene == str(scene) and out == "runs/my_scene-paper-0"
    assert settings.layered({"scene": "shelf"})[0].scene == "shelf"
    monkeypatch.chdir(tmp_path / "cell")
    assert settings.RunSpec.from_json(spec.to_json()).scene == str(scene)


# -- 10. errors name the flag and the config key the user typed ------------------------------------


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--num-envs", "0"], "--num-envs (config file: train.num_envs) must be an int >= 1"),
        (["--batch-size", "4096"], "--batch-size (config file: train.batch_size) (4096) must"),
        (["--actor-lr", "-1"], "--actor-lr (config file: hparams.actor_lr) must be finite"),
        (["--pool-size", "0"], "--pool-size (config file: env.pool_size) must be at least 1"),
        (["--reward-r-T", "-1"], "--reward-r-T (config file: reward.r_T) must be"),
    ],
)
def test_errors_name_the_flag_and_config_key(flags, words, tmp_path, capsys):
    assert cli.main(["train", *TINY, *flags, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert words in err and "Config." not in err and "Hparams." not in err, err
    assert not (tmp_path / "run").exists()


def test_servo_flags_add_fields_to_what_the_preset_and_the_config_file_set(tmp_path, capsys):
    def servo_of(argv, data=None):
        args = cli.build_parser().parse_args(["train", *argv])
        top = {k: v for k, v in vars(args).items() if k in settings.TOP_KEYS}
        return settings.layered(data or {}, top, flags.run_overrides(args))[0].env.get("servo")

    executable = ["--preset", "executable"]
    assert servo_of(executable) == {"law": "time_optimal"}  # the preset's
    assert servo_of([*executable, "--servo"]) == {"law": "time_optimal"}  # on, as it was
    assert servo_of([*executable, "--servo", "clear_path_nodes=16", "gain=6"]) == {
        "law": "time_optimal",
        "clear_path_nodes": 16,
        "gain": 6.0,
    }
    assert servo_of([*executable, "--no-servo"]) is False
    assert servo_of(["--preset", "paper", "--servo"]) is True  # on with ServoConfig's defaults
    # A config file's fields land on the preset's, and the flag's on the file's.
    data = {"preset": "executable", "env": {"servo": {"ik_iterations": 12}}}
    assert servo_of([], data) == {"law": "time_optimal", "ik_iterations": 12}
    assert servo_of(["--servo", "braking=0.5"], data) == {
        "law": "time_optimal",
        "ik_iterations": 12,
        "braking": 0.5,
    }
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", *TINY, "--servo", "law=fast", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "law must be one of" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_a_setting_without_a_flag_is_named_by_its_config_key():
    message = "curriculum_start must be three positive finite numbers (r_T m, theta_T rad, ...)"
    assert flags.in_user_words(message).startswith("env.curriculum_start in a config file must")


# -- 9. the help reads as a user's manual; demo prints numbers as a person writes them -------------


def _help(capsys, *command) -> str:
    with pytest.raises(SystemExit):
        cli.main([*command, "--help"])
    return " ".join(capsys.readouterr().out.split())


def test_train_help_gives_every_default_as_the_presets_set_it(capsys):
    text = _help(capsys, "train")
    assert "--noise-start X Exploration sigma" in text
    assert "(default: 0.3 with presets paper, executable; 0.1 with preset vanilla)" in text
    assert "--per-alpha X PER priority exponent" in text and "(default: 0.6)" in text
    assert "(default: True with presets paper, executable; False with preset vanilla)" in text
    assert "(default: 0.6 x total_env_steps with presets paper, executable; 1e+06" in text
    assert "--total-steps" not in text and "``" not in text and "`td3x." not in text
    parser = cli.build_parser()
    train = next(a for a in parser._actions if a.dest == "command").choices["train"]
    for action in train._actions:
        if action.dest.startswith(("train.", "hparams.", "env.", "reward.")):
            assert "default: " in action.help, action.option_strings


def test_sweep_help_speaks_to_users(capsys):
    text = _help(capsys, "sweep")
    assert "open_cpu.yaml" in text and "best.yaml" in text
    for internal in ("vmap", "SweepSettings", "member axis", "`", "generation 0's member 0"):
        assert internal not in text, internal


def test_demo_prints_short_numbers(capsys):
    assert cli.main(["demo", "--num-envs", "2", "--steps", "3", "--pool-size", "8"]) == 0
    printed = capsys.readouterr().out
    assert "max velocity (rad/s) [3.15, 3.15, 3.15, 3.2, 3.2, 3.2]" in printed
    assert not re.search(r"\d\.\d{7,}", printed), printed


# -- 12. every result the READMEs state names its criterion, tolerances and the filter -------------

REPO = Path(__file__).resolve().parents[1]
RESULT = re.compile(
    r"(success|held[- ]out|holds? the target)[^.|]*?(?<![\w.])(0\.\d{2,}|\d{1,3}(\.\d)? ?%)", re.I
)
"""A success rate stated in prose: "success 0.871", "held out ... 87 %", "holds the target ... 0.84"."""


def unqualified_results(text: str) -> list[str]:
    """Paragraphs that state a success rate without a tolerance (N cm, eq. 17, executable) or
    without saying whether the Butterworth filter was on."""
    found = []
    for paragraph in re.split(r"\n\s*\n", text):
        if RESULT.search(paragraph) and not (
            re.search(r"\d+ ?cm|eq\. 17|executabl", paragraph) and "filter" in paragraph
        ):
            found.append(paragraph[:160])
    return found


@pytest.mark.parametrize("name", ["README.md", "experiments/README.md"])
def test_every_stated_result_names_its_criterion_and_filter(name):
    assert unqualified_results((REPO / name).read_text()) == []


def test_the_result_check_flags_a_bare_success_rate():
    assert unqualified_results("The shelf policy held out: success 0.871.\n") != []
    assert unqualified_results("Success 0.871 (within 5 cm; filter off).\n") == []


# -- a sweep a laptop runs: experiments/spaces/open_cpu.yaml ---------------------------------------


def test_the_cpu_sweep_space_is_laptop_sized_and_names_its_success(tmp_path):
    space = members.load_space(REPO / "experiments/spaces/open_cpu.yaml")
    spec = members.member_spec(space, members.base_member(space))
    assert spec.scene == "open" and spec.train.num_envs <= 16
    assert spec.train.total_env_steps <= 12_000 and space.heldout.episodes <= 64
    # Every dimension is a hyperparameter: the whole population is one compiled program.
    assert {p.section for p in space.params} == {"hparams"}
    assert population.shape_variants(space) == [{}]
    settings = sweep.SweepSettings(method="ga", population=4, generations=2)
    words = sweep.Sweep(space, settings, tmp_path / "sweep").success_words()
    assert words == (
        "each member's own task (the base's: the env's own task (5 cm, orientation free, speed "
        "free)); filter off, fine positioning off, no shield (the base run's), on 64 held-out "
        "problems (pool seed 1)"
    )
