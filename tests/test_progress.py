"""Tests for td3x.training.progress: console line, JSONL/CSV/TensorBoard contents, resume, bad input."""

import csv
import json
import math
import struct
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from tensorboardX.proto import event_pb2

from td3x.training.progress import ProgressReporter, format_duration


def _clock(times: Iterable[float]) -> Callable[[], float]:
    ticks = iter(times)
    return lambda: next(ticks)


def _jsonl(out_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (out_dir / "metrics.jsonl").read_text().splitlines()]


def _csv(out_dir: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(out_dir / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames), list(reader)


def _tb_scalars(tb_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Reads every TFRecord event file: u64 length, u32 crc, Event bytes, u32 crc."""
    scalars: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(tb_dir.glob("events.out.tfevents.*")):
        data, pos = path.read_bytes(), 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos : pos + 8])
            event = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + length])
            pos += 12 + length + 4
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
    return scalars


METRICS = {
    "train/zeta": 1,
    "eval/success_rate": 0.25,
    "train/actor_loss": 0.5,
    "train/success_rate": 0.75,
    "train/episode_return": 123.456789,
}


def test_console_line_has_step_percent_sps_eta_and_the_few_metrics(capsys):
    reporter = ProgressReporter(None, total_steps=10_000, clock=_clock([0.0, 10.0, 12.0]))
    reporter.report(1_000, METRICS)
    reporter.report(3_000, {**METRICS, "eval/success_rate": math.nan})
    reporter.close()
    assert capsys.readouterr().out.splitlines() == [
        "first epoch done in 10.0 s (its compilation included)",
        "step 1,000/10,000 (10.0%) | -- sps | eta -- | return 123.5, success 0.75",
        "  eval: success 0.25",
        # 2,000 steps in the 2 s since the first report; 7,000 steps left; no evaluation.
        "step 3,000/10,000 (30.0%) | 1,000 sps | eta 0:00:07 | return 123.5, success 0.75",
    ]


def test_console_lines_fit_100_columns_at_gpu_scale(capsys):
    metrics = {
        "train/episode_return": -123456.789,
        "train/success_rate": 0.123456,
        **{f"train/m{i}": float(i) for i in range(20)},
        "eval/success_rate": 0.987654,
        "eval/collision_rate": 0.0125,
        "eval/execution_time_s": 12.3456,
        "eval/episode_return": 1.0,
    }
    reporter = ProgressReporter(None, 20_000_000, clock=_clock([0.0, 10.0, 8000.0]))
    reporter.report(4_096, metrics)
    reporter.report(19_999_999, metrics)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5 and max(len(line) for line in lines) <= 100, lines
    assert lines[-1] == "  eval: success 0.9877, collisions 0.0125, time s 12.35"


def test_files_hold_every_row_with_nan_and_tensorboard_scalars(tmp_path):
    reporter = ProgressReporter(tmp_path, 100, console=False, clock=_clock([0.0, 1.0, 3.0, 5.0]))
    reporter.report(10, {"train/loss": jnp.float32(0.5), "eval/return": math.nan})
    reporter.report(20, {"train/loss": np.float64(0.25), "eval/return": 3.0})
    reporter.report(30, {"train/loss": 0.125, "eval/return": jnp.int32(4)})
    reporter.close()

    rows = _jsonl(tmp_path)
    assert [r["step"] for r in rows] == [10, 20, 30]
    assert [r["train/loss"] for r in rows] == [0.5, 0.25, 0.125]
    assert math.isnan(rows[0]["eval/return"]) and rows[2]["eval/return"] == 4
    assert isinstance(rows[2]["eval/return"], int)
    assert [r["time/elapsed_s"] for r in rows] == [1.0, 3.0, 5.0]
    assert math.isnan(rows[0]["time/sps"]) and [r["time/sps"] for r in rows[1:]] == [5.0, 5.0]
    assert rows[0]["time/compile_s"] == 1.0 and "time/compile_s" not in rows[1]

    header, csv_rows = _csv(tmp_path)
    assert header == [
        "step",
        "wall_time",
        "time/elapsed_s",
        "time/compile_s",
        "time/sps",
        "train/loss",
        "eval/return",
    ]
    assert [r["step"] for r in csv_rows] == ["10", "20", "30"]
    assert csv_rows[0]["eval/return"] == "nan" and csv_rows[1]["eval/return"] == "3.0"
    assert csv_rows[1]["time/compile_s"] == "" and csv_rows[2]["train/loss"] == "0.125"

    scalars = _tb_scalars(tmp_path / "tb")
    assert scalars["train/loss"] == [(10, 0.5), (20, 0.25), (30, 0.125)]
    assert scalars["eval/return"][0] == (20, 3.0)  # the NaN at step 10 is a gap, not a point
    assert scalars["time/sps"] == [(20, 5.0), (30, 5.0)]  # none at the first report


def test_resume_appends_keeps_header_and_drops_cut_lines(tmp_path):
    with ProgressReporter(tmp_path, 100, console=False) as first:
        first.report(10, {"train/a": 1.0, "train/b": 2.0})
        first.report(20, {"train/a": 1.5, "train/b": 2.5})
    # A kill in the middle of writing step 25: both files end in a partial line.
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 25, "train/a"')
    with open(tmp_path / "metrics.csv", "a") as f:
        f.write("25,17")

    second = ProgressReporter(tmp_path, 100, console=False)
    with pytest.warns(UserWarning, match="'train/c' is not in the header"):
        second.report(30, {"train/a": 3.0, "train/c": 4.0})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once per key, not on every report
        second.report(40, {"train/a": 5.0, "train/c": 6.0})
    second.close()

    rows = _jsonl(tmp_path)
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    assert rows[1]["train/b"] == 2.5 and rows[2]["train/c"] == 4.0 and "train/b" not in rows[2]
    header, csv_rows = _csv(tmp_path)
    assert header[-2:] == ["train/a", "train/b"] and "train/c" not in header
    assert [(r["step"], r["train/a"], r["train/b"]) for r in csv_rows] == [
        ("10", "1.0", "2.0"),
        ("20", "1.5", "2.5"),
        ("30", "3.0", ""),
        ("40", "5.0", ""),
    ]
    assert len(list((tmp_path / "tb").glob("events.out.tfevents.*"))) == 2
    assert sorted(_tb_scalars(tmp_path / "tb")["train/a"]) == [(10, 1), (20, 1.5), (30, 3), (40, 5)]


def test_every_throttles_the_console_not_the_files(tmp_path, capsys):
    reporter = ProgressReporter(tmp_path, total_steps=7, every=3, tensorboard=False)
    for step in range(1, 8):
        reporter.report(step, {"train/x": float(step)})
    reporter.close()
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("step ")]
    assert [line.split("/")[0] for line in lines] == ["step 1", "step 4", "step 7"]
    assert "(100.0%)" in lines[-1] and "eta 0:00:00" in lines[-1]
    assert len(_jsonl(tmp_path)) == 7


@pytest.mark.parametrize(
    ("metrics", "message"),
    [
        ({"loss": 1.0}, "must be 'group/name'"),
        ({"train/": 1.0}, "must be 'group/name'"),
        ({"time/sps": 1.0}, "reserved for the reporter"),
        ({"train/x": np.zeros(3)}, r"must be a scalar, got shape \(3,\)"),
        ({"train/x": "high"}, "must be a number"),
    ],
)
def test_bad_metrics_are_refused_before_anything_is_written(tmp_path, metrics, message):
    reporter = ProgressReporter(tmp_path, 10, console=False, tensorboard=False)
    with pytest.raises(ValueError, match=message):
        reporter.report(1, {"train/ok": 1.0, **metrics})
    reporter.close()
    assert (tmp_path / "metrics.jsonl").read_text() == ""
    assert (tmp_path / "metrics.csv").read_text() == ""


def test_bad_arguments_and_use_after_close(tmp_path):
    with pytest.raises(ValueError, match="total_steps must be a positive int"):
        ProgressReporter(None, 0)
    with pytest.raises(ValueError, match="every must be a positive int"):
        ProgressReporter(None, 10, every=0)
    reporter = ProgressReporter(None, 10, console=False)
    with pytest.raises(ValueError, match="step must be a non-negative int"):
        reporter.report(-1, {})
    reporter.close()
    reporter.close()
    with pytest.raises(RuntimeError, match="after close"):
        reporter.report(1, {})


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(0.0, "0:00:00"), (59.6, "0:01:00"), (3723.0, "1:02:03"), (90000.0, "25:00:00")],
)
def test_format_duration(seconds, text):
    assert format_duration(seconds) == text


def test_format_duration_of_unknown_is_dashes():
    assert format_duration(math.nan) == "--" and format_duration(math.inf) == "--"
