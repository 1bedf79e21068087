"""Named starting points for a run's settings: the paper's TD3, plain TD3 and td3x's executable.

``executable`` is the paper's method trained to trajectories a controller can run.

A preset is applied after the defaults and before a config file and the flags
(`td3x.training.settings`); its values therefore lose to anything the user sets.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp

from td3x.sim import criteria
from td3x.training.config import Hparams, TrainConfig


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named bundle of overrides for the three layers of settings."""

    config: dict[str, Any]
    """`TrainConfig` fields to replace."""
    hparams: dict[str, float]
    """`Hparams` fields to replace (float values)."""
    env: dict[str, Any]
    """Keyword overrides for `td3x.make_env` (e.g. `filter_order`)."""
    reward: dict[str, Any] = dataclasses.field(default_factory=dict)
    """`td3x.sim.reward.RewardConfig` fields to replace (the task's tolerances, the reward's
    forms)."""


PAPER_NOISE_START: float = 0.3
"""Initial exploration sigma of the "paper" preset."""
PAPER_NOISE_FLOOR: float = 0.05
"""Final exploration sigma of the "paper" preset."""
PAPER_NOISE_DECAY_FRACTION: float = 0.6
"""Fraction of the run's env steps over which the "paper" preset's noise decays."""
EXECUTABLE_JERK: float = 100.0
"""Jerk limit of the "executable" preset (rad/s^3): full acceleration (10 rad/s^2) in 0.1 s."""
VANILLA_NOISE: float = 0.1
"""Constant exploration sigma of the "vanilla" preset (the TD3 paper's)."""


def paper_preset(config: TrainConfig) -> Preset:
    """The improved TD3: dynamic noise attenuation, PER and the Butterworth action filter.

    Noise decays linearly from 0.3 to 0.05 over 60% of total_env_steps (the paper publishes no
    schedule); PER with alpha 0.6 and beta 0.4 annealed to 1 over the whole run (Schaul et al.);
    a 2nd-order Butterworth filter on the action (env `filter_order=2`).

    Args:
        config: The config the preset is applied to (its total_env_steps sets the schedules).

    Returns:
        The overrides.
    """
    return Preset(
        config={"prioritized": True, "noise_schedule": "linear"},
        hparams={
            "noise_start": PAPER_NOISE_START,
            "noise_floor": PAPER_NOISE_FLOOR,
            "noise_decay_steps": PAPER_NOISE_DECAY_FRACTION * config.total_env_steps,
            "per_alpha": 0.6,
            "per_beta0": 0.4,
            "per_beta_anneal_steps": float(config.total_env_steps),
        },
        env={"filter_order": 2},
    )


def vanilla_preset(config: TrainConfig) -> Preset:
    """Plain TD3: constant Gaussian noise 0.1, uniform replay, no action filter, same reward.

    Args:
        config: The config the preset is applied to (unused: nothing depends on the run length).

    Returns:
        The overrides.
    """
    del config
    return Preset(
        config={"prioritized": False, "noise_schedule": "constant", "per_env_noise": False},
        hparams={"noise_start": VANILLA_NOISE, "noise_floor": VANILLA_NOISE},
        env={"filter_order": 0},
    )


def executable_preset(config: TrainConfig) -> Preset:
    """The paper's method made to end in trajectories a robot cell can run (`td3x.sim.criteria`).

    The env's task is the executable arrival (1 cm, 0.01 rad, at rest); the paper's noise, PER and
    Butterworth filter, with the filter's wind-up fixed; a jerk limit (`EXECUTABLE_JERK`), so
    accelerations ramp; the filter's state, the joint velocities and accelerations and the
    previous action observed (``"markov"`` and ``"joint_accelerations"``); eq. 12 as an exact
    potential difference; the terminal fine-positioning servo, under its time-optimal law (a
    hand-over settles sooner under the jerk limit, experiments/README.md); the tolerance
    curriculum, from (5 cm, 0.5 rad, 1 rad/s) to the task; and evaluation with the safety shield on (training
    without it: ``td3x train --shield`` adds it there too).

    Args:
        config: The config the preset is applied to (its total_env_steps sets the schedules).

    Returns:
        The overrides.
    """
    paper = paper_preset(config)
    return Preset(
        config={**paper.config, "tolerance_curriculum": True},
        hparams=paper.hparams,
        env={
            "filter_order": 2,
            "filter_anti_windup": True,
            "max_joint_jerk": EXECUTABLE_JERK,
            "observation": ("markov", "joint_accelerations"),
            "servo": {"law": "time_optimal"},
            "eval_shield": True,
        },
        reward={**criteria.EXECUTABLE.task(), "precision_form": "potential"},
    )


PRESETS: dict[str, Callable[[TrainConfig], Preset]] = {
    "paper": paper_preset,
    "vanilla": vanilla_preset,
    "executable": executable_preset,
}
"""Registry of presets by name: each maps a `TrainConfig` to its `Preset` overrides."""


def apply_preset(
    name: str, config: TrainConfig, hparams: Hparams
) -> tuple[TrainConfig, Hparams, dict[str, Any], dict[str, Any]]:
    """Applies a named preset to a config and hyperparameters (both returned as new objects).

    Args:
        name: A key of `PRESETS`.
        config: Base static config.
        hparams: Base hyperparameters.

    Returns:
        (config, hparams, env_overrides, reward_overrides): env_overrides go to
        `td3x.make_env(**env_overrides)`, reward_overrides into its `RewardConfig`.

    Raises:
        ValueError: If `name` is not a preset; the message lists the preset names.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(PRESETS)}")
    preset = PRESETS[name](config)
    hparam_values = {k: jnp.asarray(v, jnp.float32) for k, v in preset.hparams.items()}
    return (
        dataclasses.replace(config, **preset.config),
        hparams.replace(**hparam_values),
        dict(preset.env),
        dict(preset.reward),
    )
