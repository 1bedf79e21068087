"""When a motion counts as a success: the executable arrival, and the paper's eq. 17.

A robot controller is handed a trajectory as it is: it cannot stop an arm that arrives at 3 rad/s,
and a looser tolerance is another task. So td3x's one definition of success is the **executable
arrival** (`EXECUTABLE`): the trajectory ends with the tool within r_T and theta_T of the target
(the paper's 0.01 m and 0.01 rad) with every joint at rest (speed at most `V_REST`), with no
collision and no limit violation anywhere on it. The paper's own criterion (`EQ17`) asks for the
tolerances at the end and nothing of the speed: an arm passing through the target at full speed
meets it. Both are reported, named, wherever a success rate is.

An env terminates on its own task (`td3x.sim.reward.RewardConfig`'s r_T, theta_T, v_T);
`of_task` names it: an env built with ``EXECUTABLE.task()`` terminates exactly on an executable
arrival (collisions end the episode, eq. 3's projection keeps every limit).
"""

from __future__ import annotations

import dataclasses
import math

V_REST: float = 0.05
"""Joint speed (rad/s) at or below which a joint is at rest: braking from it at the FR5's
10-15 rad/s^2 takes at most 5 ms and 0.1 mrad, well inside the 0.01 m / 0.01 rad tolerances."""


@dataclasses.dataclass(frozen=True)
class Criterion:
    """Tolerances a trajectory's end must meet, with no collision and no limit violation on it.

    Attributes:
      name: how reports name it.
      r_T: the tool's distance to the target position (m).
      theta_T: the orientation error (rad).
      v_rest: every joint's speed at the end (rad/s); inf: the speed is free.
    """

    name: str
    r_T: float
    theta_T: float
    v_rest: float

    def task(self) -> dict[str, float]:
        """The `RewardConfig` fields of an env that terminates on this criterion."""
        return {"r_T": self.r_T, "theta_T": self.theta_T, "v_T": self.v_rest}

    def label(self) -> str:
        """The criterion in words, e.g. ``executable (1 cm, 0.01 rad, at rest <= 0.05 rad/s)``."""
        return f"{self.name} ({describe(self.r_T, self.theta_T, self.v_rest)})"


def describe(r_T: float, theta_T: float, v_rest: float) -> str:
    """Tolerances in words: ``1 cm, 0.01 rad, at rest <= 0.05 rad/s``; a free quantity says so."""
    position = f"{100 * r_T:g} cm" if r_T < 1 else f"{r_T:g} m"
    orientation = "orientation free" if theta_T >= math.pi else f"{theta_T:g} rad"
    speed = "speed free" if math.isinf(v_rest) else f"at rest <= {v_rest:g} rad/s"
    return f"{position}, {orientation}, {speed}"


EXECUTABLE = Criterion("executable", 0.01, 0.01, V_REST)
"""td3x's success: the paper's tolerances, at rest."""
EQ17 = Criterion("eq. 17", 0.01, 0.01, math.inf)
"""The paper's success (eq. 17): its tolerances at the end, whatever the speed."""


def of_task(r_T: float, theta_T: float, v_T: float) -> Criterion:
    """An env task's tolerances as a criterion: `EXECUTABLE` or `EQ17` when they are those.

    Args:
      r_T: the env's position tolerance (m).
      theta_T: its orientation tolerance (rad).
      v_T: its arrival speed tolerance (rad/s; inf: free).

    Returns:
      The named criterion, or one named ``the env's own task``.
    """
    for criterion in (EXECUTABLE, EQ17):
        if (criterion.r_T, criterion.theta_T, criterion.v_rest) == (r_T, theta_T, v_T):
            return criterion
    return Criterion(TASK, float(r_T), float(theta_T), float(v_T))


TASK = "the env's own task"
"""The name of an env task that is neither `EXECUTABLE` nor `EQ17`."""
