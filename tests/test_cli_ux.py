"""What a user of the command line sees (issue 30): words, numbers, errors, help and pictures.

One test (or more) per point of the issue, each fast: most need no env at all; those that do use a
few envs and short episodes.
"""

from td3x import cli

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
