"""The code reads one way: ruff's lint rules and formatter (pyproject.toml) pass on every file."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORMATTED = ("td3x", "tests", "benchmarks", "experiments")
"""The folders the formatter keeps (the lint covers the whole tree)."""


@pytest.mark.parametrize(
    "command", [("check", "."), ("format", "--check", *FORMATTED)], ids=["lint", "format"]
)
def test_ruff_passes(command):
    pytest.importorskip("ruff", reason="ruff comes with the dev extra: pip install -e '.[dev]'")
    done = subprocess.run(
        [sys.executable, "-m", "ruff", *command], cwd=ROOT, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stdout + done.stderr
