"""The planners of the comparison, one table: id -> display name, runner, and what it needs.

A runner takes a `td3x.compare.runs.Context` and returns a `td3x.compare.runs.PlannerRun`; the
comparison runs the chosen planners in this table's order (which is also the tables' order), so a
planner that reads another's run (``td3x_toppra`` retimes td3x's paths) comes after it. A new
planner is one row here and a runner.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from td3x.compare import geometric, learners
from td3x.compare.runs import Context, PlannerRun


@dataclasses.dataclass(frozen=True)
class Planner:
    """One planner of the comparison.

    Attributes:
      name: the name shown in tables and plots.
      run: its runner.
      learner: whether it is trained (its reward overrides are recorded with its results).
      needs: planners whose runs it reads (they must be chosen too).
    """

    name: str
    run: Callable[[Context], PlannerRun]
    learner: bool = False
    needs: tuple[str, ...] = ()


PLANNERS: dict[str, Planner] = {
    "td3x": Planner("td3x", learners.run_td3, learner=True),
    "td3x_unshielded": Planner(
        "td3x, shield off", learners.run_unshielded, learner=True, needs=("td3x",)
    ),
    "td3x_paper": Planner("Paper's TD3 (preset paper)", learners.run_td3, learner=True),
    "td3": Planner("TD3", learners.run_td3, learner=True),
    "sac": Planner("SAC", learners.run_brax, learner=True),
    "ppo": Planner("PPO", learners.run_brax, learner=True),
    "rrt": Planner("RRT-Connect + TOPP-RA", geometric.run_rrt),
    "teaching": Planner("Manual teaching", geometric.run_teaching),
    "teaching_ruckig": Planner(
        "Manual teaching, jerk-limited (Ruckig)", geometric.run_teaching_jerk_limited
    ),
    "td3x_toppra": Planner("td3x path + TOPP-RA", geometric.run_path_retimed, needs=("td3x",)),
}
"""Planner id (config and command line) -> its `Planner`, in run and table order."""


def name(planner: str) -> str:
    """A planner's display name (the id itself for one not in the table)."""
    return PLANNERS[planner].name if planner in PLANNERS else planner
