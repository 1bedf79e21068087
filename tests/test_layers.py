"""The layering of td3x/: each module imports only its own layer and the layers below it.

The rule (ARCHITECTURE.md): `files` (plain Python) at the bottom; `sim` (the arm, the cell, the
MDP) and `agent` (TD3, any brax Env) side by side, neither importing the other; `evaluation`
above both; `baselines` and `training` above evaluation; `compare` and `search` above training;
`cli` on top. Every import counts, function-level and type-checking ones included.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "td3x"
BELOW: dict[str, set[str]] = {
    "files": set(),
    "sim": {"files"},
    "agent": {"files"},
    "evaluation": {"files", "sim", "agent"},
    "baselines": {"files", "sim", "agent", "evaluation"},
    "training": {"files", "sim", "agent", "evaluation"},
    "compare": {"files", "sim", "agent", "evaluation", "baselines", "training"},
    "search": {"files", "sim", "agent", "evaluation", "training"},
    "cli": {"files", "sim", "agent", "evaluation", "baselines", "training", "compare", "search"},
}
"""Each layer -> the layers its modules may import besides their own."""


def layer_of(module: str) -> str | None:
    """The layer of a dotted td3x module name (``td3x.sim.env`` -> ``sim``), None for the root."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def imported_td3x_modules(source: str) -> list[tuple[int, str]]:
    """(line, module) of every td3x import in a module's source, at any depth."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("td3x.")]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "td3x":  # from td3x import sim, files
                found += [(node.lineno, f"td3x.{a.name}") for a in node.names]
            elif node.module.startswith("td3x."):
                found.append((node.lineno, node.module))
    return found


def violations(modules: dict[str, str]) -> list[str]:
    """Every import that reaches a layer its module's layer may not use.

    Args:
      modules: dotted module name -> its source.

    Returns:
      ``"td3x.sim.env:12 imports td3x.training.loop (sim may import only ...)"`` lines.
    """
    found = []
    for module, source in sorted(modules.items()):
        layer = layer_of(module)
        if layer is None:
            continue
        for line, target in imported_td3x_modules(source):
            other = layer_of(target)
            if other is None or other == layer:
                continue
            if other not in BELOW[layer]:
                allowed = sorted(BELOW[layer]) or "nothing else"
                found.append(
                    f"{module}:{line} imports {target} ({layer} may import only {allowed})"
                )
    return found


def package_modules() -> dict[str, str]:
    """Every module of td3x/ by dotted name, with its source."""
    modules = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path.read_text()
    return modules


def test_every_module_belongs_to_a_known_layer():
    layers = {layer_of(m) for m in package_modules()} - {None}
    assert layers == set(BELOW), f"layers without a rule or without modules: {layers ^ set(BELOW)}"


def test_no_module_imports_from_a_layer_above_its_own():
    assert violations(package_modules()) == []


@pytest.mark.parametrize(
    ("module", "source", "reported"),
    [
        ("td3x.sim.env", "from td3x.training import loop\n", True),
        ("td3x.sim.env", "def f():\n    import td3x.evaluation.scoring\n", True),
        ("td3x.agent.td3", "from td3x.sim.wrappers import Env\n", True),  # peers
        ("td3x.evaluation.report", "from td3x import training\n", True),
        ("td3x.training.runner", "from td3x.evaluation import policy_file\n", False),
        ("td3x.sim.env", "from td3x.sim import filters\nfrom td3x.files import as_tuples\n", False),
    ],
)
def test_the_check_reports_an_import_that_reaches_up(module, source, reported):
    assert bool(violations({module: source})) is reported


def test_the_genetic_algorithm_imports_no_jax_and_no_simulator():
    probe = (
        "import sys, td3x.search.genetic; "
        "print(sorted(m for m in ('jax', 'mujoco', 'brax', 'flax') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
