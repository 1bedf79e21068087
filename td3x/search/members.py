"""A sweep's members as runs: the space file, the base run as a member, each member's run spec.

A member becomes a `td3x.training.settings.RunSpec`, grouped with the runs it compiles with and
written back as a config file.
`load_space` reads a space file (`td3x.search.space.parse_space`, every dimension's field checked
against `td3x.training.settings.SECTION_FIELDS`). A member's values applied to the space's base
run make its run (`member_spec`, written back as a ``td3x train --config`` file by `config_yaml`);
`base_member` spells out the base run itself as a member (the reference a sweep measures beside
its samples), whose values may lie outside the ranges and choices. Runs that differ only in
hyperparameters share one compiled group (`static_key`, `group_members`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

from td3x.files import as_lists, as_tuples, read_mapping
from td3x.search.space import SECTIONS, SearchSpace, parse_space
from td3x.training.settings import (
    SECTION_FIELDS,
    VMAPPED,
    RunSpec,
    field_default,
    resolve_settings,
)


def space_from_mapping(data: Mapping[str, Any]) -> SearchSpace:
    """A search space from a parsed space file, its fields checked against the run settings.

    Raises:
        ValueError: As `td3x.search.space.parse_space`.
    """
    return parse_space(data, SECTION_FIELDS)


def load_space(path: str | os.PathLike) -> SearchSpace:
    """Reads a search-space YAML (or JSON) file.

    Args:
        path: The file.

    Returns:
        The checked space.

    Raises:
        ValueError: As `space_from_mapping`, or when the file holds no mapping.
        FileNotFoundError: When the file does not exist.
    """
    return space_from_mapping(read_mapping(path, "space file"))


def base_member(space: SearchSpace) -> dict[str, Any]:
    """The base run's own value of every dimension: the base configuration as a member.

    ``hparams`` values come from the resolved base run (preset included; ``noise_floor`` lowered to
    ``noise_start`` as `td3x.search.members.member_spec` does), ``train`` values from its
    `td3x.training.config.TrainConfig`, ``env`` and ``reward`` values from its resolved overrides
    (the preset's ``env`` included), else the `td3x.sim.env.EnvConfig` /
    `td3x.sim.reward.RewardConfig` default. ``member_spec(space, base_member(space))`` is the base
    run, ``member_spec(space, {})``.

    The values need not lie within a range or among the choices (the base is a reference, not a
    sample): `to_unit` puts an out-of-range value at the nearer bound, and a choice gene off the
    list mutates to one of the choices. Children that copy such a gene from the base carry it (a
    compiled-in one is then another group; `td3x.search.population.plan_memory` counts its shapes).

    Args:
        space: The space.

    Returns:
        Values by qualified name, in the order of ``space.params``.
    """
    sections = {
        s: {k: as_tuples(v) for k, v in dict(space.base.get(s) or {}).items()} for s in SECTIONS
    }
    spec = resolve_settings({**space.base, **sections})
    hparams = dict(spec.hparams)
    hparams["noise_floor"] = min(hparams["noise_floor"], hparams["noise_start"])
    member: dict[str, Any] = {}
    for p in space.params:
        if p.section == "hparams":
            value = hparams[p.field]
        elif p.section == "train":
            value = getattr(spec.train, p.field)
        else:
            overrides = spec.env if p.section == "env" else spec.reward
            value = overrides.get(p.field, field_default(p.section, p.field))
        member[p.name] = as_tuples(value)
    return member


def member_spec(space: SearchSpace, values: Mapping[str, Any]) -> RunSpec:
    """The run of one member: the base run with the member's values, resolved like ``td3x train``.

    One repair: ``hparams.noise_floor`` is lowered to ``noise_start`` when it exceeds it (the
    schedule requires floor <= start; ranges sampled independently may cross). One
    normalization: an ``env`` or ``reward`` value equal to the field's default, where the base
    run sets no override, is left out of the overrides (the run is the same), so that the base
    configuration spelled out (`base_member`) is the base run and shares its
    compiled group.

    Args:
        space: The space (its base run).
        values: The member's values by qualified name.

    Returns:
        The resolved `td3x.training.settings.RunSpec`.

    Raises:
        ValueError: On a value the run refuses (unknown name).
    """
    base = space.base
    sections = {s: {k: as_tuples(v) for k, v in dict(base.get(s) or {}).items()} for s in SECTIONS}
    reference = {**base, **{s: dict(v) for s, v in sections.items()}}
    for name, value in values.items():
        section, _, field = name.partition(".")
        sections[section][field] = as_tuples(value)
    spec = resolve_settings({**base, **sections})
    hparams = dict(spec.hparams)
    hparams["noise_floor"] = min(hparams["noise_floor"], hparams["noise_start"])
    spec = dataclasses.replace(spec, hparams=hparams)
    defaults = [
        (section, field)
        for section, _, field in (name.partition(".") for name in values)
        if section in ("env", "reward")
        and field in getattr(spec, section)
        and getattr(spec, section)[field] == field_default(section, field)
    ]
    if not defaults:
        return spec
    base_spec = resolve_settings(reference)
    overrides = {"env": dict(spec.env), "reward": dict(spec.reward)}
    for section, field in defaults:
        if field not in getattr(base_spec, section):
            del overrides[section][field]
    return dataclasses.replace(spec, **overrides)


def vmapped_names(space: SearchSpace) -> frozenset[str]:
    """The space's ``env`` and ``reward`` dimensions a group varies in one program (`VMAPPED`)."""
    return frozenset(p.name for p in space.params) & VMAPPED


def static_key(spec: RunSpec, vmapped: frozenset[str] = frozenset()) -> str:
    """The group of a run: its settings less the hyperparameters and ``vmapped``, as JSON.

    Args:
        spec: The run.
        vmapped: ``section.field`` names of `VMAPPED` settings the group varies per run
            (`vmapped_names`); left out of the key.

    Returns:
        Runs with equal keys share one compiled program.
    """
    data = {**spec.to_json(), "hparams": {}}
    for name in vmapped:
        section, _, field = name.partition(".")
        data[section] = {k: v for k, v in data[section].items() if k != field}
    return json.dumps(data, sort_keys=True)


def group_members(
    specs: Sequence[RunSpec], vmapped: frozenset[str] = frozenset()
) -> dict[str, list[int]]:
    """Members by compiled group, groups in order of first appearance.

    Args:
        specs: The members' runs.
        vmapped: The settings the groups vary per run (`static_key`).

    Returns:
        `static_key` -> indices into `specs`.
    """
    groups: dict[str, list[int]] = {}
    for i, spec in enumerate(specs):
        groups.setdefault(static_key(spec, vmapped), []).append(i)
    return groups


def config_yaml(spec: RunSpec, header: Sequence[str] = ()) -> str:
    """A run as a ``td3x train --config`` YAML file holding every resolved setting.

    Args:
        spec: The run.
        header: Comment lines written first (without ``#``).

    Returns:
        The file's text; ``td3x train --config FILE`` rebuilds exactly `spec`.
    """
    import yaml

    data = {
        "scene": spec.scene,
        "mode": spec.mode,
        "preset": spec.preset,
        "checkpoint_every": spec.checkpoint_every,
        "train": as_lists(dataclasses.asdict(spec.train)),
        "hparams": {k: float(v) for k, v in spec.hparams.items()},
        "env": as_lists(dict(spec.env)),
        "reward": as_lists(dict(spec.reward)),
    }
    comments = "".join(f"# {line}\n" for line in header)
    return comments + yaml.safe_dump(data, sort_keys=False)
