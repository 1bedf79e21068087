"""A run's settings, resolved in one place: defaults, then a preset, then a config file, then flags.

`RunSpec` is everything that defines a training run (scene, mode, preset, the static
`TrainConfig`, hyperparameters, env and reward overrides); `resolve` builds one layer by layer
(`td3x.training.presets` holds the presets), `resolve_settings` from the sections of a
``td3x train --config`` file, and `layered` from such a file with the command line's values on
top. `build_env` makes the run's env. The command line, the comparison and the sweep all resolve
their runs here, so a setting means the same everywhere.

A config file (YAML or JSON) holds the top-level keys `TOP_KEYS` and the sections `SECTIONS`::

    scene: shelf
    preset: paper
    train: {num_envs: 2048, batch_size: 8192}
    hparams: {critic_lr: 0.001}
    env: {start_curriculum: 0.5}
    reward: {r_T: 0.05}
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from td3x.agent.td3 import TD3Hparams
from td3x.files import as_tuples, read_mapping
from td3x.sim import env as env_lib
from td3x.sim import reward, servo
from td3x.training.config import HPARAM_FIELDS, Hparams, TrainConfig, default_hparams
from td3x.training.presets import PRESETS, apply_preset

TOP_KEYS: tuple[str, ...] = ("scene", "mode", "preset", "out", "checkpoint_every")
"""Top-level keys of a config file (``out``: the run directory)."""
SECTIONS: tuple[str, ...] = ("train", "hparams", "env", "reward")
"""Sections of a config file: `TrainConfig` fields, hyperparameters, `td3x.make_env` options and
`td3x.sim.reward.RewardConfig` fields."""
SECTION_FIELDS: dict[str, frozenset[str]] = {
    "hparams": frozenset(set(HPARAM_FIELDS) | {f.name for f in dataclasses.fields(TD3Hparams)}),
    "train": frozenset(f.name for f in dataclasses.fields(TrainConfig)),
    "env": frozenset(f.name for f in dataclasses.fields(env_lib.EnvConfig)) - {"mode", "reward"},
    "reward": frozenset(f.name for f in dataclasses.fields(reward.RewardConfig)),
}
"""The fields each section takes (the env's mode and reward are set by their own keys)."""
VMAPPED: frozenset[str] = frozenset(
    {*(f"reward.{name}" for name in reward.SHAPING_FIELDS), "env.filter_cutoff_hz"}
)
"""``env`` and ``reward`` settings a population may vary within one compiled program, as
``section.field``: the reward's shaping constants and the filter's cutoff, which a run's
env takes as arrays (`td3x.sim.env.ArmReachEnv.params_with`). The others are compiled in."""
_RUN_FORMAT = 1


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines a training run.

    Attributes:
      scene: bundled scene name or the absolute path of an MJCF file (`scene_reference`).
      mode: ``kinematic`` or ``dynamic``.
      preset: the preset the settings started from (`td3x.training.presets.PRESETS`), for the
        record.
      train: the static training settings.
      hparams: hyperparameter values by field name (TD3's and the trainer's).
      env: `td3x.make_env` overrides (filter, control period, pool, jitter...).
      reward: `td3x.sim.reward.RewardConfig` overrides.
      checkpoint_every: epochs between checkpoints (the last epoch always saves).
      keep_checkpoints: how many checkpoints to keep.
    """

    scene: str = "open"
    mode: str = "kinematic"
    preset: str = "paper"
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    hparams: Mapping[str, float] = dataclasses.field(default_factory=dict)
    env: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    reward: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    checkpoint_every: int = 10
    keep_checkpoints: int = 3

    def to_json(self) -> dict[str, Any]:
        """The spec as JSON-ready values."""
        out = dataclasses.asdict(self)
        out["format"] = _RUN_FORMAT
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunSpec:
        """Reads a spec written by `to_json`."""
        data = dict(data)
        data.pop("format", None)
        fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
        cfg = {k: tuple(v) if isinstance(v, list) else v for k, v in data.pop("train").items()}
        unknown = sorted(set(cfg) - set(fields))
        if unknown:
            raise ValueError(f"run.json: unknown train settings {unknown}")
        env = {k: tuple(v) if isinstance(v, list) else v for k, v in data.pop("env", {}).items()}
        return cls(train=TrainConfig(**cfg), env=env, **data)


def resolve(
    preset: str,
    *,
    scene: str = "open",
    mode: str = "kinematic",
    train_overrides: Mapping[str, Any] | None = None,
    hparam_overrides: Mapping[str, float] | None = None,
    env_overrides: Mapping[str, Any] | None = None,
    reward_overrides: Mapping[str, Any] | None = None,
    checkpoint_every: int = 10,
) -> RunSpec:
    """Builds a spec: defaults, then the preset, then the explicit overrides (which win).

    Args:
      preset: a name of `td3x.training.presets.PRESETS`.
      scene: bundled scene name or MJCF path.
      mode: ``kinematic`` or ``dynamic``.
      train_overrides: `TrainConfig` fields.
      hparam_overrides: `Hparams` / `TD3Hparams` fields.
      env_overrides: `td3x.make_env` keyword overrides.
      reward_overrides: `RewardConfig` fields.
      checkpoint_every: epochs between checkpoints.

    Returns:
      The resolved spec.

    Raises:
      ValueError: an unknown preset or field name.
    """
    train_overrides = dict(train_overrides or {})
    hparam_overrides = dict(hparam_overrides or {})
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(train_overrides) - known)
    if unknown:
        raise ValueError(f"unknown train setting(s) {unknown}; known: {sorted(known)}")
    base = TrainConfig(**train_overrides)
    config, hparams, preset_env, preset_reward = apply_preset(preset, base, default_hparams())
    config = dataclasses.replace(config, **train_overrides)
    values = _hparam_values(hparams)
    values.update({k: float(v) for k, v in hparam_overrides.items()})
    default_hparams(**values)  # rejects unknown names now, not at the first epoch
    return RunSpec(
        scene=scene_reference(scene),
        mode=mode,
        preset=preset,
        train=config,
        hparams=values,
        env=merge_env(preset_env, env_overrides or {}),
        reward={**preset_reward, **dict(reward_overrides or {})},
        checkpoint_every=checkpoint_every,
    )


def scene_reference(scene: str | os.PathLike) -> str:
    """A scene as a run records it: a bundled name as given, a file by its absolute path.

    A run's files (run.json, the policy's metadata) then name the same file wherever a later
    ``td3x train --resume`` or ``td3x eval`` runs from.
    """
    path = Path(scene)
    if path.suffix == ".xml" or path.exists():
        return str(path.resolve())
    return str(scene)


def resolve_settings(settings: Mapping[str, Any]) -> RunSpec:
    """`resolve` for settings in the layout of a ``td3x train --config`` file.

    Args:
      settings: top-level ``preset``, ``scene``, ``mode``, ``checkpoint_every`` and the sections
        ``train``, ``hparams``, ``env``, ``reward`` (each optional, lists read as tuples; other
        keys are ignored).

    Returns:
      The resolved spec.
    """
    sections = merge_sections(settings, {})
    return resolve(
        settings.get("preset", "paper"),
        scene=settings.get("scene", "open"),
        mode=settings.get("mode", "kinematic"),
        train_overrides=sections["train"],
        hparam_overrides=sections["hparams"],
        env_overrides=sections["env"],
        reward_overrides=sections["reward"],
        checkpoint_every=settings.get("checkpoint_every", 10),
    )


def _hparam_values(hparams: Hparams) -> dict[str, float]:
    """Flat field -> value, each float32 written as its shortest decimal (0.005, not 0.00499999)."""

    def short(v) -> float:
        return float(np.format_float_positional(np.float32(v), unique=True, trim="-"))

    flat = {k: short(v) for k, v in dataclasses.asdict(hparams.td3).items()}
    for name in HPARAM_FIELDS:
        flat[name] = short(getattr(hparams, name))
    return flat


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """A ``td3x train --config`` file's mapping, its keys checked.

    Raises:
      ValueError: the file holds no mapping, or a key other than `TOP_KEYS` and `SECTIONS`.
    """
    data = read_mapping(path, "config file")
    unknown = sorted(set(data) - set(TOP_KEYS) - set(SECTIONS))
    if unknown:
        raise ValueError(f"config file '{path}': unknown keys {unknown}")
    return data


def layered(
    data: Mapping[str, Any],
    top: Mapping[str, Any] | None = None,
    sections: Mapping[str, Mapping[str, Any]] | None = None,
) -> tuple[RunSpec, str]:
    """A run from a config file's mapping with the command line's values on top.

    Args:
      data: the config file's mapping (`read_config_file`), or empty.
      top: top-level values given on the command line (`TOP_KEYS`), which replace the file's.
      sections: section values given on the command line, which replace the file's field by field.

    Returns:
      ``(spec, out)``: the resolved run and its directory (the given ``out``, else
      ``runs/<scene>-<preset>-<seed>``).
    """
    merged = merge_sections(data, sections or {})
    values = {k: data[k] for k in TOP_KEYS if k in data} | dict(top or {})
    spec = resolve_settings({**values, **merged})
    out = values.get("out") or f"runs/{Path(str(spec.scene)).stem}-{spec.preset}-{spec.train.seed}"
    return spec, out


def merge_sections(
    data: Mapping[str, Any], overrides: Mapping[str, Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    """A config file's four sections (lists as tuples) with ``overrides`` on top, field by field.

    The env's ``servo`` merges field by field too (`merge_env`).
    """
    sections = {s: {k: as_tuples(v) for k, v in dict(data.get(s) or {}).items()} for s in SECTIONS}
    return {
        s: merge_env(sections[s], overrides.get(s, {}))
        if s == "env"
        else sections[s] | dict(overrides.get(s, {}))
        for s in SECTIONS
    }


def merge_env(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Env settings `over` on top of `base`; a ``servo`` in both merges (`td3x.sim.servo.merge`).

    So ``servo: {clear_path_nodes: 16}`` in a config file keeps the preset's ``law``, and a bare
    ``--servo`` keeps the file's fields.
    """
    merged = {**base, **over}
    if "servo" in base and "servo" in over:
        merged["servo"] = servo.merge(base["servo"], over["servo"])
    return merged


def build_env(spec: RunSpec) -> env_lib.ArmReachEnv:
    """The run's environment (`td3x.make_env` with the spec's scene, mode, env and reward)."""
    overrides = dict(spec.env)
    if spec.reward:
        overrides["reward"] = reward.RewardConfig(**spec.reward)
    return env_lib.make_env(spec.scene, mode=spec.mode, **overrides)


def default_words(section: str) -> dict[str, str]:
    """Each field's default in words, as every preset sets it: the help of ``td3x train``.

    A value the presets derive from ``total_env_steps`` is given as its fraction of it.

    Args:
      section: one of `SECTIONS`.

    Returns:
      field -> e.g. ``"256"``, ``"True with presets paper, executable; False with vanilla"``,
      ``"0.6 x total_env_steps with presets paper, executable; 1e+06 with vanilla"``.
    """
    steps = TrainConfig().total_env_steps
    specs = {name: (resolve(name), resolve(name, train_overrides={"total_env_steps": 2 * steps}))
             for name in PRESETS}  # fmt: skip
    out = {}
    for field in sorted(SECTION_FIELDS[section]):
        by_words: dict[str, list[str]] = {}
        for name, (spec, doubled) in specs.items():
            value, twice = _field_value(spec, section, field), _field_value(doubled, section, field)
            scaled = value != twice and field != "total_env_steps"
            words = f"{value / steps:g} x total_env_steps" if scaled else _value_words(value)
            by_words.setdefault(words, []).append(name)
        if len(by_words) == 1:
            out[field] = next(iter(by_words))
        else:
            out[field] = "; ".join(
                f"{words} with preset{'s' if len(names) > 1 else ''} {', '.join(names)}"
                for words, names in by_words.items()
            )
    return out


def _field_value(spec: RunSpec, section: str, field: str) -> Any:
    if section == "train":
        return getattr(spec.train, field)
    if section == "hparams":
        return spec.hparams[field]
    given = spec.env if section == "env" else spec.reward
    return given[field] if field in given else field_default(section, field)


def _value_words(value: Any) -> str:
    """A setting's value as one types it: ``128 128`` for a tuple, ``1e-06``, ``inf``, ``none``."""
    if isinstance(value, tuple):
        return " ".join(_value_words(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return "none" if value is None else str(value)


def field_default(section: str, field: str) -> Any:
    """The value an ``env`` or ``reward`` field takes when no override sets it.

    Args:
        section: ``env`` or ``reward``.
        field: A field of `td3x.sim.env.EnvConfig` or `td3x.sim.reward.RewardConfig`.

    Returns:
        The dataclass default.
    """
    cls = env_lib.EnvConfig if section == "env" else reward.RewardConfig
    return next(f.default for f in dataclasses.fields(cls) if f.name == field)
