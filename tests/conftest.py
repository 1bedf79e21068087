"""The suite's XLA:CPU settings (`TEST_XLA_OPTIONS`), and how pytest-xdist spreads the suite over
its workers: whole files, the longest first.

``addopts`` runs ``--dist loadgroup``. Here every test gets an ``xdist_group`` named after its file
(unless it already has one), so each file runs in one process and keeps its cached envs and
compiled functions there, as ``--dist loadfile`` would. Unlike loadfile, the groups are handed out
in the order below, longest first (xdist's ``--no-loadscope-reorder``, set in `pytest_configure`):
xdist's own order, most tests first, started the two-test sharding file last, and the suite then
waited on one worker. The arm learning test is a group of its own (it shares nothing with the
rest of test_train.py), so it starts first and the rest of its file runs behind it;
test_report.py, test_runner.py and test_cli_ux.py make one group, whose later files load the first
one's compiles from `xla_cache`.

`HEAVY_FIRST` comes from ``pytest --durations=0`` on a 2-core CPU machine (2 workers, with
`TEST_XLA_OPTIONS`: 193 s for the arm test down to 15 s for test_geometry.py); groups not
listed follow in file order. Update it when a file's time changes a lot.
"""

from __future__ import annotations

import os
from pathlib import Path

TEST_XLA_OPTIONS = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
"""XLA:CPU settings for the tests, this process and the children it starts (they inherit
``XLA_FLAGS``): most tests spend most of their time compiling, and these cut XLA's compile
time about threefold (the arm trainer's init, epoch and evaluate on one core: 44 s -> 14 s;
test_benchmarks.py + test_sweep.py on 2 cores, interleaved: 292 and 287 s -> 128 and 142 s;
2026-12-17) for programs that run about 2.5x slower. A flag already in ``XLA_FLAGS`` keeps the
caller's value; the `xla_defaults` fixture undoes them for one program. Training and benchmarks
run with XLA's defaults."""


def _with_test_flags(flags: str) -> str:
    given = {flag.partition("=")[0].lstrip("-") for flag in flags.split()}
    ours = [
        f"--{name}={str(value).lower()}"
        for name, value in TEST_XLA_OPTIONS.items()
        if name not in given
    ]
    return " ".join([*ours, flags]).strip()


os.environ["XLA_FLAGS"] = _with_test_flags(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402  (after XLA_FLAGS, which XLA reads when jax starts its CPU backend)
import pytest  # noqa: E402

ARM_TESTS = {
    "tests/test_train.py::"
    "test_arm_open_scene_learns_to_reach_and_with_fine_positioning_arrives_executable": "arm",
}
"""The arm learning test (~4 min in the suite): a group of its own, started first, so it runs on
one worker while the rest of the suite fills in behind it on both."""
OWN_GROUPS = {
    **ARM_TESTS,
    # One tiny CLI run each, with the same settings: on one worker they share `xla_cache`, so
    # the second file loads the first one's compiled programs.
    "tests/test_report.py": "cli-runs",
    "tests/test_runner.py": "cli-runs",
    "tests/test_cli_ux.py": "cli-runs",
}
"""Node id (or file) -> xdist group, for tests that do not make a group of their own file."""
HEAVY_FIRST = (
    "arm",
    "tests/test_env.py",
    "tests/test_benchmarks.py",
    "cli-runs",
    "tests/test_train.py",
    "tests/test_sweep.py",
    "tests/test_sharding.py",
    "tests/test_compare.py",
    "tests/test_brax_baselines.py",
    "tests/test_td3.py",
    "tests/test_replay.py",
    "tests/test_evaluate.py",
    "tests/test_geometry.py",
)
"""Groups started first, in this order (longest first; times in the module docstring's setting)."""


def _group(item: pytest.Item) -> str:
    for mark in item.iter_markers("xdist_group"):
        return str(mark.args[0] if mark.args else mark.kwargs.get("name", "default"))
    path = item.nodeid.split("::", 1)[0]
    return OWN_GROUPS.get(item.nodeid, OWN_GROUPS.get(path, path))


def pytest_configure(config: pytest.Config) -> None:
    """Keeps the groups in `HEAVY_FIRST` order (pytest-xdist >= 3.8; older ones sort by size)."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Puts every test in its xdist group and orders the groups longest first."""
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    groups = {}
    for item in items:
        groups[item.nodeid] = name = _group(item)
        if not any(True for _ in item.iter_markers("xdist_group")):
            item.add_marker(pytest.mark.xdist_group(name))
    # A stable sort: the tests of one group stay together and in their file's order.
    items.sort(key=lambda item: rank.get(groups[item.nodeid], len(rank)))


@pytest.fixture(scope="session")
def xla_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """This process's persistent XLA compilation cache (give it to child processes too, as
    ``JAX_COMPILATION_CACHE_DIR``), for tests that compile the same programs more than once.

    JAX sets its persistent cache up once per process, with the directory configured at the first
    compile after one is set, and keeps it for the life of the process; so there is one per session
    (per xdist worker), shared by every test that asks for it. It stores compiles slower than
    ``jax_persistent_cache_min_compile_time_secs`` (1 s unless a test lowers it).
    """
    cache = tmp_path_factory.mktemp("xla-cache")
    jax.config.update("jax_compilation_cache_dir", str(cache))
    return cache


@pytest.fixture
def xla_defaults() -> dict[str, object]:
    """XLA's own values of `TEST_XLA_OPTIONS`, as ``jax.jit(f, compiler_options=...)``: for a test
    whose result was measured outside the tests."""
    return {"xla_backend_optimization_level": 3, "xla_cpu_use_fusion_emitters": True}
