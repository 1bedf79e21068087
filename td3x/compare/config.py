"""A comparison's settings: `CompareConfig`, read from a YAML or JSON file."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from td3x.compare.registry import PLANNERS
from td3x.files import as_tuples, read_mapping
from td3x.sim.servo import ServoConfig
from td3x.training.presets import EXECUTABLE_JERK


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """Everything a comparison run depends on (YAML sections map one to one onto fields).

    Attributes:
      scene: bundled scene name or MJCF path.
      mode: env mode, ``kinematic`` or ``dynamic``.
      num_problems: P, problems drawn by `problems.make_problem_set` (unless a set is loaded).
      problem_seed: the problem set's seed (held out from the training pool).
      seeds: S, seeds per planner (seed_base .. seed_base + S - 1); td3x and TD3 train all S
        at once, the other planners run once per seed.
      seed_base: first seed.
      brax_seeds: seeds for SAC and PPO, which brax compiles afresh for each seed (None: S).
      planners: planner ids (keys of `PLANNERS`) to run, in any order.
      train: `TrainConfig` overrides shared by the TD3 learners (each preset fills the rest).
      hparams: hyperparameter overrides shared by the TD3 learners.
      env: `td3x.make_env` overrides (pool, filter, jitter...), applied after the preset's.
      reward: `reward.RewardConfig` overrides (r_T, theta_T, max_steps_one_episode...).
      train_time_limit_s: None trains td3x and TD3 with one `jax.vmap(trainer.train)` program;
        a number instead loops a vmapped epoch until that many seconds have passed (or the run's
        epochs are done), for a wall-clock budget. The noise schedule still spans
        ``train.total_env_steps``.
      sac: `brax_baselines.train_sac` keyword arguments (num_timesteps, num_envs, ...).
      ppo: `brax_baselines.train_ppo` keyword arguments.
      rrt: `rrt.plan_rrt_connect` keyword arguments (time_limit_s, resolution, simplify).
      teaching: `teaching.plan_teaching` keyword arguments (resolution, random_tries), for
        teaching and teaching_ruckig.
      teaching_jerk_max: the jerk limit of teaching_ruckig's moves, rad/s^3 (default: the
        `executable` preset's, `td3x.training.presets.EXECUTABLE_JERK`).
      toppra: `retime.retime_toppra` keyword arguments (safety, spacing), for rrt and td3x_toppra.
      path_stride: k, td3x_toppra keeps every k-th sample of td3x's path plus the last.
      td3x_servo: `td3x.sim.servo.ServoConfig` fields that replace those of td3x's fine
        positioning, trained here or loaded, shielded or not (e.g. ``law: time_optimal``, to
        score runs trained with the proportional law under the time-optimal one); empty (the
        default): the preset's or the runs' own.
    """

    scene: str = "shelf"
    mode: str = "kinematic"
    num_problems: int = 32
    problem_seed: int = 0
    seeds: int = 3
    seed_base: int = 0
    brax_seeds: int | None = None
    planners: tuple[str, ...] = tuple(PLANNERS)
    train: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    hparams: Mapping[str, float] = dataclasses.field(default_factory=dict)
    env: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    reward: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    train_time_limit_s: float | None = None
    sac: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    ppo: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    rrt: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    teaching: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    teaching_jerk_max: float = EXECUTABLE_JERK
    toppra: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    path_stride: int = 5
    td3x_servo: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        unknown = sorted(set(self.planners) - set(PLANNERS))
        if unknown:
            raise ValueError(f"unknown planner(s) {unknown}; planners: {list(PLANNERS)}")
        if not self.teaching_jerk_max > 0:
            raise ValueError(f"teaching_jerk_max must be > 0, got {self.teaching_jerk_max}")
        if self.seeds < 1 or self.num_problems < 1 or self.path_stride < 1:
            raise ValueError("seeds, num_problems and path_stride must each be at least 1")
        if self.brax_seeds is not None and not 1 <= self.brax_seeds <= self.seeds:
            raise ValueError(
                f"brax_seeds must lie in [1, seeds={self.seeds}], got {self.brax_seeds}"
            )
        try:
            ServoConfig(**self.td3x_servo)
        except TypeError as exc:
            raise ValueError(f"td3x_servo: {exc}") from None
        for planner in self.planners:
            missing = [p for p in PLANNERS[planner].needs if p not in self.planners]
            if missing:
                raise ValueError(f"planner {planner} reads the runs of {missing}: add them")

    @property
    def seed_list(self) -> list[int]:
        """The seeds, seed_base .. seed_base + S - 1."""
        return list(range(self.seed_base, self.seed_base + self.seeds))


def _tuples(section: Mapping[str, Any]) -> dict[str, Any]:
    """A settings section with its lists as tuples (hashable, as the dataclasses hold them)."""
    return {k: as_tuples(v) for k, v in dict(section or {}).items()}


def config_from_mapping(data: Mapping[str, Any]) -> CompareConfig:
    """Builds a `CompareConfig` from parsed YAML/JSON (lists become tuples).

    Args:
      data: a mapping with `CompareConfig` field names as keys.

    Returns:
      The config.

    Raises:
      ValueError: an unknown key.
    """
    names = {f.name for f in dataclasses.fields(CompareConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown comparison setting(s) {unknown}; known: {sorted(names)}")
    values = dict(data)
    sections = ("train", "hparams", "env", "reward", "sac", "ppo", "rrt", "teaching", "toppra")
    for name in (*sections, "td3x_servo"):
        if name in values:
            values[name] = _tuples(values[name])
    if "planners" in values:
        values["planners"] = tuple(values["planners"])
    return CompareConfig(**values)


def load_config(path: str | Path) -> CompareConfig:
    """Reads a comparison config from a YAML or JSON file.

    Args:
      path: the file (``.yaml``/``.yml`` or JSON).

    Returns:
      The config.
    """
    return config_from_mapping(read_mapping(path, "comparison config"))
