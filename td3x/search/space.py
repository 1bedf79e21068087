"""Search spaces of a sweep: the dimensions, the base run, the held-out set and the GA's settings.

A space file (YAML or JSON; ``td3x sweep --help`` and ``experiments/spaces/paper.yaml`` show one)
maps the base run's keys (`BASE_KEYS`, those of a ``td3x train --config`` file), ``space``: the
dimensions by section (`SECTIONS`), each a range ``{low, high, log, points}`` or a list
``{choices: [...]}``, and optionally ``heldout`` (`HeldOut`, the problems fitness is measured on)
and ``ga`` (`GASettings`, the genetic algorithm's operators). `parse_space` builds one (the field
names checked against those the run settings take: `td3x.search.members.load_space` reads a file)
and `check_space` refuses a space that cannot be searched, before any work. Plain numpy: the GA
(`td3x.search.genetic`) works on these without JAX.

``hparams`` values, the reward's shaping constants and the filter's cutoff are arrays
(`td3x.training.settings.VMAPPED`): members that differ only in them train as one vmapped program.
The other ``train``, ``env`` and ``reward`` values are compiled in: each distinct combination of
them is its own compiled group (`td3x.search.population`), so declare those as a few discrete
``choices``.

A range value has a position in [0, 1] (`to_unit`, `from_unit`; in log10 space when ``log``), where
sampling, crossover and mutation work. Values made from a position are rounded to
`SIGNIFICANT_DIGITS` significant digits: readable, exactly reproducible in a config file, and
repeated configurations are recognized. `sample_member` draws a member uniformly; `grid_members`
lists every grid point.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

from td3x.files import as_lists, as_tuples

CRITERIA: tuple[str, ...] = ("executable", "eq17", "task")
"""The success criteria a held-out set may measure fitness under (`HeldOut.criterion`)."""
SELECTIONS: tuple[str, ...] = ("tournament", "rank")
"""GA parent selection: tournament, or linear ranking (roulette on ranks)."""
SECTIONS: tuple[str, ...] = ("hparams", "train", "env", "reward")
"""Sections of a run's settings that a search dimension may name."""
BASE_KEYS: tuple[str, ...] = ("scene", "mode", "preset", "checkpoint_every", *SECTIONS)
"""Keys of the base run in a space file (those of a ``td3x train --config`` file, less ``out``)."""
SIGNIFICANT_DIGITS: int = 4
"""Sampled range values are rounded to this many significant digits (readable, exactly
reproducible in a config file, and repeated configurations are recognized)."""
# --- the search space ---


@dataclasses.dataclass(frozen=True)
class Param:
    """One search dimension: a range (linear or log10) or a list of discrete choices."""

    name: str
    """Qualified name ``section.field``, e.g. ``hparams.actor_lr`` or ``env.filter_cutoff_hz``."""
    low: float | None = None
    """Lower bound of a range (None for choices)."""
    high: float | None = None
    """Upper bound of a range, > low (None for choices)."""
    log: bool = False
    """Sample, mutate and cross a range in log10 space (for values spanning decades); low > 0."""
    choices: tuple[Any, ...] | None = None
    """The discrete values (lists become tuples, e.g. network widths); None for a range."""
    points: int = 3
    """Grid search: evenly spaced points of a range (in log10 space when log), >= 1."""

    @property
    def section(self) -> str:
        """The settings section: ``hparams``, ``train``, ``env`` or ``reward``."""
        return self.name.partition(".")[0]

    @property
    def field(self) -> str:
        """The field name within the section."""
        return self.name.partition(".")[2]


@dataclasses.dataclass(frozen=True)
class HeldOut:
    """The held-out problem set on which fitness is measured."""

    episodes: int = 256
    """Fresh episodes (one per eval env) of the deterministic policy, >= 1."""
    pool_seed: int = 1
    """Seed of the held-out env's problem pool; must differ from the training pool's seed."""
    key_seed: int = 0
    """Seed of the episode draw (one key, the same for every member and generation)."""
    pool_size: int | None = None
    """Problems in the held-out pool; None: the training pool's ``env.pool_size``."""
    criterion: str = "executable"
    """What fitness counts as a success (`CRITERIA`): ``executable`` (the paper's tolerances, at
    rest: `td3x.sim.criteria.EXECUTABLE`), ``eq17`` (the paper's eq. 17) or ``task`` (each run's
    own training task, however loose)."""


@dataclasses.dataclass(frozen=True)
class GASettings:
    """Operators of the genetic algorithm."""

    selection: str = "tournament"
    """Parent selection: ``tournament`` or ``rank`` (one of `SELECTIONS`)."""
    tournament_size: int = 3
    """Members drawn (with replacement) per tournament; the fittest wins, >= 1."""
    rank_pressure: float = 1.7
    """Linear ranking's selection pressure s in [1, 2]: the best is picked with probability s/P,
    the worst with (2 - s)/P."""
    crossover_rate: float = 0.9
    """Probability that a child mixes two parents (else it copies the first), in [0, 1]."""
    blend_alpha: float = 0.5
    """BLX-alpha crossover of a range gene: uniform in the parents' interval widened by alpha
    times its width on both sides (in log10 space when log), clipped to the bounds, >= 0."""
    mutation_rate: float = 0.2
    """Probability that each gene of a child mutates, in [0, 1]."""
    mutation_scale: float = 0.1
    """Std of a range gene's Gaussian mutation as a fraction of the range (log10 span when log),
    reflected at the bounds; a choice gene mutates to another choice, > 0."""
    elites: int = 2
    """Fittest members copied unchanged into the next generation (not trained again), >= 0."""


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """What a sweep searches, around which base run, and how fitness is measured."""

    params: tuple[Param, ...]
    """The search dimensions, at least one, with distinct names."""
    base: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """The base run, in the format of a ``td3x train --config`` file (keys of `BASE_KEYS`)."""
    heldout: HeldOut = dataclasses.field(default_factory=HeldOut)
    """The held-out problem set."""
    ga: GASettings = dataclasses.field(default_factory=GASettings)
    """The genetic algorithm's operators."""

    def to_json(self) -> dict[str, Any]:
        """The space as JSON-ready values (the format `space_from_mapping` reads)."""
        space: dict[str, dict[str, Any]] = {}
        for p in self.params:
            if p.choices is not None:
                entry: dict[str, Any] = {"choices": [as_lists(c) for c in p.choices]}
            else:
                entry = {"low": p.low, "high": p.high, "log": p.log, "points": p.points}
            space.setdefault(p.section, {})[p.field] = entry
        return {
            **{k: as_lists(v) for k, v in self.base.items()},
            "space": space,
            "heldout": dataclasses.asdict(self.heldout),
            "ga": dataclasses.asdict(self.ga),
        }


def _parse_param(name: str, entry: Any) -> Param:
    if not isinstance(entry, Mapping):
        raise ValueError(f"space: {name} must be a mapping ({{low, high}} or {{choices}})")
    unknown = sorted(set(entry) - {"low", "high", "log", "choices", "points"})
    if unknown:
        raise ValueError(f"space: {name}: unknown keys {unknown}")
    if "choices" in entry:
        if set(entry) - {"choices"}:
            raise ValueError(f"space: {name}: choices take no low/high/log/points")
        choices = as_tuples(list(entry["choices"] or []))
        if not choices or len(set(choices)) != len(choices):
            raise ValueError(f"space: {name}: choices must be distinct and at least one")
        return Param(name=name, choices=choices)
    if "low" not in entry or "high" not in entry:
        raise ValueError(f"space: {name} needs low and high, or choices")
    low, high, log = float(entry["low"]), float(entry["high"]), bool(entry.get("log", False))
    points = entry.get("points", 3)
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f"space: {name}: need finite low < high, got {low}, {high}")
    if log and low <= 0:
        raise ValueError(f"space: {name}: a log range needs low > 0, got {low}")
    if isinstance(points, bool) or not isinstance(points, int) or points < 1:
        raise ValueError(f"space: {name}: points must be an int >= 1, got {points!r}")
    return Param(name=name, low=low, high=high, log=log, points=points)


def _settings_dataclass(cls: type, data: Any, what: str) -> Any:
    data = dict(data or {})
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"space: {what}: unknown keys {unknown}; known: {sorted(known)}")
    return cls(**data)


def parse_space(
    data: Mapping[str, Any], section_fields: Mapping[str, Collection[str]]
) -> SearchSpace:
    """Builds and checks a search space from a parsed space file.

    Args:
        data: The file's mapping: base-run keys (`BASE_KEYS`), ``space`` (dimensions by section),
            optional ``heldout`` (`HeldOut` fields) and ``ga`` (`GASettings` fields).
        section_fields: The fields each section's dimensions may name
            (`td3x.training.settings.SECTION_FIELDS`).

    Returns:
        The checked space.

    Raises:
        ValueError: On an unknown key, section or field, a malformed dimension, or bad settings.
    """
    unknown = sorted(set(data) - set(BASE_KEYS) - {"space", "heldout", "ga"})
    if unknown:
        raise ValueError(f"space file: unknown keys {unknown}")
    params = []
    for section, fields in dict(data.get("space") or {}).items():
        if section not in SECTIONS:
            raise ValueError(f"space: unknown section {section!r}; sections: {list(SECTIONS)}")
        for name, entry in dict(fields or {}).items():
            if name not in section_fields[section]:
                raise ValueError(
                    f"space: {section}.{name} is not a field; known: "
                    f"{sorted(section_fields[section])}"
                )
            params.append(_parse_param(f"{section}.{name}", entry))
    base = {k: data[k] for k in BASE_KEYS if k in data}
    space = SearchSpace(
        params=tuple(params),
        base=base,
        heldout=_settings_dataclass(HeldOut, data.get("heldout"), "heldout"),
        ga=_settings_dataclass(GASettings, data.get("ga"), "ga"),
    )
    check_space(space)
    return space


def check_space(space: SearchSpace) -> None:
    """Refuses a space that cannot be searched, before any work.

    Args:
        space: The space.

    Raises:
        ValueError: No dimension, repeated names, GA settings out of range, or a held-out pool
            seed equal to the training pool's.
    """
    names = [p.name for p in space.params]
    if not names:
        raise ValueError("space: no dimension to search")
    if len(set(names)) != len(names):
        raise ValueError(f"space: repeated dimensions in {names}")
    ga, heldout = space.ga, space.heldout
    if heldout.criterion not in CRITERIA:
        raise ValueError(f"heldout.criterion must be one of {CRITERIA}, got {heldout.criterion!r}")
    if ga.selection not in SELECTIONS:
        raise ValueError(f"ga.selection must be one of {SELECTIONS}, got {ga.selection!r}")
    checks = [
        ("ga.tournament_size", ga.tournament_size >= 1),
        ("ga.rank_pressure", 1.0 <= ga.rank_pressure <= 2.0),
        ("ga.crossover_rate", 0.0 <= ga.crossover_rate <= 1.0),
        ("ga.blend_alpha", ga.blend_alpha >= 0.0),
        ("ga.mutation_rate", 0.0 <= ga.mutation_rate <= 1.0),
        ("ga.mutation_scale", ga.mutation_scale > 0.0),
        ("ga.elites", ga.elites >= 0),
        ("heldout.episodes", heldout.episodes >= 1),
        ("heldout.pool_size", heldout.pool_size is None or heldout.pool_size >= 1),
    ]
    for name, ok in checks:
        if not ok:
            raise ValueError(f"{name} is out of range (see td3x.search.space.GASettings / HeldOut)")
    train_pool_seed = dict(space.base.get("env") or {}).get("pool_seed", 0)
    if heldout.pool_seed == train_pool_seed:
        raise ValueError(
            f"heldout.pool_seed ({heldout.pool_seed}) equals the training pool's seed: "
            "the held-out problems must be other problems"
        )


# --- values: encoding, sampling, grid ---


def round_significant(value: float, digits: int = SIGNIFICANT_DIGITS) -> float:
    """Rounds to a number of significant digits.

    Args:
        value: A finite float.
        digits: Significant digits to keep, >= 1.

    Returns:
        E.g. 0.00123456 -> 0.001235 for 4 digits; 0 stays 0.
    """
    if value == 0:
        return 0.0
    return float(f"{value:.{digits - 1}e}")


def to_unit(param: Param, value: float) -> float:
    """A range value's position in [0, 1] (in log10 space when `Param.log`).

    A value outside [low, high] (the base run's may be: `base_member`) sits at the nearer bound,
    so that crossover and mutation from it stay finite and within the range (a log range's
    value <= 0 included).

    Args:
        param: A range dimension.
        value: A value, normally within [low, high].

    Returns:
        0 at low (and below), 1 at high (and above).
    """
    if value <= param.low:
        return 0.0
    if value >= param.high:
        return 1.0
    if param.log:
        return math.log10(value / param.low) / math.log10(param.high / param.low)
    return (value - param.low) / (param.high - param.low)


def from_unit(param: Param, u: float) -> float:
    """The range value at position u (clipped to [0, 1]), rounded to `SIGNIFICANT_DIGITS`.

    Args:
        param: A range dimension.
        u: The position.

    Returns:
        A float within [low, high].
    """
    u = min(max(float(u), 0.0), 1.0)
    if param.log:
        value = param.low * (param.high / param.low) ** u
    else:
        value = param.low + u * (param.high - param.low)
    return min(max(round_significant(value), param.low), param.high)


def sample_member(space: SearchSpace, rng: np.random.Generator) -> dict[str, Any]:
    """One member drawn uniformly: ranges uniform (log-uniform when log), choices uniform.

    Args:
        space: The space.
        rng: The sweep's generator (advanced).

    Returns:
        Values by qualified name.
    """
    member: dict[str, Any] = {}
    for p in space.params:
        if p.choices is not None:
            member[p.name] = p.choices[int(rng.integers(len(p.choices)))]
        else:
            member[p.name] = from_unit(p, rng.random())
    return member


def grid_members(space: SearchSpace) -> list[dict[str, Any]]:
    """Every point of the grid: the Cartesian product of each dimension's values.

    A range contributes `Param.points` evenly spaced values (in log10 space when log; the midpoint
    for one point); choices contribute every choice.

    Args:
        space: The space.

    Returns:
        The members, the last dimension varying fastest.
    """
    axes = []
    for p in space.params:
        if p.choices is not None:
            axes.append(list(p.choices))
        elif p.points == 1:
            axes.append([from_unit(p, 0.5)])
        else:
            axes.append([from_unit(p, u) for u in np.linspace(0.0, 1.0, p.points)])
    names = [p.name for p in space.params]
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*axes)]
