"""Hyperparameter search over TD3 runs: grid search, random search and a genetic algorithm.

A search space (a YAML file, see ``experiments/spaces/paper.yaml``) holds a base run, written in the
sections of a ``td3x train --config`` file (``scene``, ``mode``, ``preset``, ``train``, ``hparams``,
``env``, ``reward``), and the dimensions to search under ``space``, by section::

    space:
      hparams:
        actor_lr: {low: 1.0e-5, high: 1.0e-3, log: true}   # a range, sampled in log10 space
        gamma: {low: 0.95, high: 0.995}                     # a range, sampled linearly
      env:
        filter_cutoff_hz: {choices: [1.5, 3.0, 5.0]}        # a discrete choice
      train:
        batch_size: {choices: [4096, 8192]}

How a population trains. Values in `td3x.train.Hparams` (learning rates, gamma, tau, exploration
noise, target noise, PER exponents) are arrays, so members that differ only in them share one
compiled program: their `Hparams` are stacked along a leading axis and the whole group runs as
``jax.jit(jax.vmap(member))`` on one device, ``member`` being ``trainer.train`` followed by the
fitness evaluation. Values in the ``train``, ``env`` and ``reward`` sections are static (shapes, scan
lengths, and constants the env closes over: the Butterworth cutoff ``env.filter_cutoff_hz`` and the
reward weights ``reward.w_a``... are compiled into the env today), so each distinct combination of
them is its own compiled group, trained after the previous one. Declare those as a few discrete
``choices``: a continuous range would make nearly every member its own group and compile.

Fitness is measured on held-out problems, never on training return: each trained policy runs
deterministically (`Trainer.evaluate`, the trainer's own evaluation) on ``heldout.episodes`` fresh
episodes of the env rebuilt with another problem pool (``heldout.pool_seed``, distinct from the
training pool's seed), all members with the same episode key. Fitness is the pair
(success rate, -mean execution time of the successful episodes in s), compared lexicographically:
a higher success rate wins; among equal rates, faster trajectories win. A member with no success
has execution time +inf. This module does not use `td3x.problems` / `td3x.evaluate`.

Every member of a sweep trains with the same seeds (``seeds_per_member`` keys from the base run's
``train.seed``: common random numbers), so a configuration's fitness is a deterministic function of
its values: configurations already measured (GA elites, repeated children) are not trained again.

Before any training the bytes one member needs (its `TrainState`, exactly, from
``jax.eval_shape(trainer.init)``, plus the replay sampler's batch and scratch, evaluation env
states and network activations) are compared with the memory budget; a population that does not
fit is refused with the numbers and the largest population that fits.

Layout of a sweep directory::

    sweep.json                the space and settings (``td3x sweep --resume DIR`` reads them)
    generations/gen_NNNN.json  one per generation: members, values, fitness, metrics, RNG state
    results.csv               every member of every generation
    fitness.png               success rate and execution time over generations
    best.yaml                 the best configuration, a ``td3x train --config`` file

Each generation file is written atomically (temporary file, fsync, ``os.replace``) once the
generation is measured; a killed sweep resumes after the last complete generation and ends with the
same results as one never interrupted (on CPU; all randomness is a seeded numpy ``Generator`` whose
state is stored with each generation, and the training keys are fixed).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from td3x import env as env_lib
from td3x import progress, replay, reward, runner, sharding, td3, train

METHODS: tuple[str, ...] = ("grid", "random", "ga")
"""Search methods: every grid point, independent random samples, or the genetic algorithm."""
SELECTIONS: tuple[str, ...] = ("tournament", "rank")
"""GA parent selection: tournament, or linear ranking (roulette on ranks)."""
SECTIONS: tuple[str, ...] = ("hparams", "train", "env", "reward")
"""Sections of a run's settings that a search dimension may name."""
STATIC_SECTIONS: tuple[str, ...] = ("train", "env", "reward")
"""Sections whose values are compiled in: each distinct combination is a separate group."""
BASE_KEYS: tuple[str, ...] = ("scene", "mode", "preset", "checkpoint_every", *SECTIONS)
"""Keys of the base run in a space file (those of a ``td3x train --config`` file, less ``out``)."""
SIGNIFICANT_DIGITS: int = 4
"""Sampled range values are rounded to this many significant digits (readable, exactly
reproducible in a config file, and repeated configurations are recognized)."""
SWEEP_FILE = "sweep.json"
GENERATIONS_DIR = "generations"
RESULTS_FILE = "results.csv"
PLOT_FILE = "fitness.png"
BEST_FILE = "best.yaml"
_FORMAT = 1
_HPARAM_FIELDS: frozenset[str] = frozenset(
    {f.name for f in dataclasses.fields(train.Hparams) if f.name != "td3"}
    | {f.name for f in dataclasses.fields(td3.TD3Hparams)}
)
_SECTION_FIELDS: dict[str, frozenset[str]] = {
    "hparams": _HPARAM_FIELDS,
    "train": frozenset(f.name for f in dataclasses.fields(train.TrainConfig)),
    "env": frozenset(f.name for f in dataclasses.fields(env_lib.EnvConfig)) - {"mode", "reward"},
    "reward": frozenset(f.name for f in dataclasses.fields(reward.RewardConfig)),
}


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

    @property
    def static(self) -> bool:
        """Whether the value is compiled in (each distinct value is a separate group)."""
        return self.section in STATIC_SECTIONS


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
                entry: dict[str, Any] = {"choices": [_jsonable(c) for c in p.choices]}
            else:
                entry = {"low": p.low, "high": p.high, "log": p.log, "points": p.points}
            space.setdefault(p.section, {})[p.field] = entry
        return {
            **{k: _jsonable(v) for k, v in self.base.items()},
            "space": space,
            "heldout": dataclasses.asdict(self.heldout),
            "ga": dataclasses.asdict(self.ga),
        }


def _jsonable(value: Any) -> Any:
    """Tuples as lists, recursively (JSON and YAML writers)."""
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def _tuples(value: Any) -> Any:
    """Lists as tuples, recursively (hashable choices and config values)."""
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    return value


def _parse_param(name: str, entry: Any) -> Param:
    if not isinstance(entry, Mapping):
        raise ValueError(f"space: {name} must be a mapping ({{low, high}} or {{choices}})")
    unknown = sorted(set(entry) - {"low", "high", "log", "choices", "points"})
    if unknown:
        raise ValueError(f"space: {name}: unknown keys {unknown}")
    if "choices" in entry:
        if set(entry) - {"choices"}:
            raise ValueError(f"space: {name}: choices take no low/high/log/points")
        choices = _tuples(list(entry["choices"] or []))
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


def space_from_mapping(data: Mapping[str, Any]) -> SearchSpace:
    """Builds and checks a search space from a parsed space file.

    Args:
        data: The file's mapping: base-run keys (`BASE_KEYS`), ``space`` (dimensions by section),
            optional ``heldout`` (`HeldOut` fields) and ``ga`` (`GASettings` fields).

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
            if name not in _SECTION_FIELDS[section]:
                raise ValueError(
                    f"space: {section}.{name} is not a field; known: "
                    f"{sorted(_SECTION_FIELDS[section])}"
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
    text = Path(path).read_text()
    if str(path).endswith((".yaml", ".yml")):
        import yaml

        data = yaml.safe_load(text) or {}
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise ValueError(f"space file '{path}' must hold a mapping")
    return space_from_mapping(data)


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
            raise ValueError(f"{name} is out of range (see td3x.sweep.GASettings / HeldOut)")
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

    Args:
        param: A range dimension.
        value: A value within [low, high].

    Returns:
        0 at low, 1 at high.
    """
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


# --- fitness and the GA operators (pure functions of numpy arrays and a Generator) ---


def fitness_order(fitness: np.ndarray) -> np.ndarray:
    """Indices from the fittest to the least fit, comparing lexicographically.

    Args:
        fitness: (P, 2) rows (success rate, -execution time); -inf is allowed in column 1.

    Returns:
        (P,) int indices; the higher column 0 first, then the higher column 1; exact ties keep
        their index order.
    """
    fitness = np.asarray(fitness, np.float64)
    return np.lexsort((-fitness[:, 1], -fitness[:, 0]))


def fitness_ranks(fitness: np.ndarray) -> np.ndarray:
    """Each member's rank, 0 for the fittest.

    Args:
        fitness: (P, 2) fitness rows.

    Returns:
        (P,) int ranks, the inverse permutation of `fitness_order`.
    """
    order = fitness_order(fitness)
    ranks = np.empty(len(order), np.int64)
    ranks[order] = np.arange(len(order))
    return ranks


def tournament_select(
    fitness: np.ndarray, rng: np.random.Generator, num: int, size: int
) -> np.ndarray:
    """Tournament selection: each pick is the fittest of `size` members drawn with replacement.

    Args:
        fitness: (P, 2) fitness rows.
        rng: The generator.
        num: Picks to make.
        size: Tournament size, >= 1.

    Returns:
        (num,) indices of the winners.
    """
    ranks = fitness_ranks(fitness)
    entrants = rng.integers(len(ranks), size=(num, size))
    return entrants[np.arange(num), np.argmin(ranks[entrants], axis=1)]


def rank_probabilities(num: int, pressure: float) -> np.ndarray:
    """Linear-ranking selection probabilities by rank (0 fittest).

    Args:
        num: Population size P >= 1.
        pressure: s in [1, 2].

    Returns:
        (P,) probabilities summing to 1, falling linearly from s/P (rank 0) to (2 - s)/P.
    """
    if num == 1:
        return np.ones(1)
    ranks = np.arange(num)
    return (pressure - (2.0 * pressure - 2.0) * ranks / (num - 1)) / num


def rank_select(
    fitness: np.ndarray, rng: np.random.Generator, num: int, pressure: float
) -> np.ndarray:
    """Linear-ranking selection: member of rank r is picked with `rank_probabilities`[r].

    Args:
        fitness: (P, 2) fitness rows.
        rng: The generator.
        num: Picks to make.
        pressure: s in [1, 2].

    Returns:
        (num,) indices.
    """
    order = fitness_order(fitness)
    picks = rng.choice(len(order), size=num, p=rank_probabilities(len(order), pressure))
    return order[picks]


def crossover(
    a: Mapping[str, Any],
    b: Mapping[str, Any],
    space: SearchSpace,
    rng: np.random.Generator,
) -> dict[str, Any]:
    """One child of two parents.

    With probability ``ga.crossover_rate`` the parents mix: a choice gene comes from either
    parent (probability 1/2 each); a range gene is BLX-alpha, uniform in the parents' interval
    widened by ``ga.blend_alpha`` times its width each side, in log10 space when log, clipped to
    the bounds. Otherwise the child copies `a`.

    Args:
        a: First parent's values.
        b: Second parent's values.
        space: The space.
        rng: The generator.

    Returns:
        The child's values.
    """
    child = dict(a)
    if rng.random() >= space.ga.crossover_rate:
        return child
    alpha = space.ga.blend_alpha
    for p in space.params:
        if p.choices is not None:
            child[p.name] = a[p.name] if rng.random() < 0.5 else b[p.name]
        else:
            ua, ub = to_unit(p, a[p.name]), to_unit(p, b[p.name])
            lo, hi = min(ua, ub), max(ua, ub)
            width = hi - lo
            child[p.name] = from_unit(p, rng.uniform(lo - alpha * width, hi + alpha * width))
    return child


def _reflect(u: float) -> float:
    """Folds a position back into [0, 1] (reflecting at both bounds)."""
    u = abs(u) % 2.0
    return 2.0 - u if u > 1.0 else u


def mutate(member: Mapping[str, Any], space: SearchSpace, rng: np.random.Generator) -> dict:
    """Mutates each gene with probability ``ga.mutation_rate``.

    A range gene moves by N(0, ``ga.mutation_scale``) in unit (log10 when log) space, reflected
    into the bounds; a choice gene becomes another choice, uniformly.

    Args:
        member: The values.
        space: The space.
        rng: The generator.

    Returns:
        The mutated values (a new dict).
    """
    out = dict(member)
    for p in space.params:
        if rng.random() >= space.ga.mutation_rate:
            continue
        if p.choices is not None:
            if len(p.choices) > 1:
                others = [c for c in p.choices if c != _tuples(member[p.name])]
                out[p.name] = others[int(rng.integers(len(others)))]
        else:
            u = to_unit(p, member[p.name]) + rng.normal(0.0, space.ga.mutation_scale)
            out[p.name] = from_unit(p, _reflect(u))
    return out


def select_parents(
    fitness: np.ndarray, space: SearchSpace, rng: np.random.Generator, num: int
) -> np.ndarray:
    """Parent indices by the space's selection scheme.

    Args:
        fitness: (P, 2) fitness rows.
        space: The space (its ``ga.selection`` and parameters).
        rng: The generator.
        num: Picks to make.

    Returns:
        (num,) indices.
    """
    if space.ga.selection == "rank":
        return rank_select(fitness, rng, num, space.ga.rank_pressure)
    return tournament_select(fitness, rng, num, space.ga.tournament_size)


def next_generation(
    population: Sequence[Mapping[str, Any]],
    fitness: np.ndarray,
    space: SearchSpace,
    rng: np.random.Generator,
) -> list[dict[str, Any]]:
    """The GA's next population of the same size.

    The ``ga.elites`` fittest members come first, unchanged (elitism); each other child is the
    `crossover` of two selected parents (`select_parents`), then `mutate`d.

    Args:
        population: The current members' values.
        fitness: (P, 2) their fitness rows.
        space: The space.
        rng: The generator.

    Returns:
        P members.
    """
    size = len(population)
    order = fitness_order(fitness)
    elites = [dict(population[i]) for i in order[: min(space.ga.elites, size)]]
    children = []
    for _ in range(size - len(elites)):
        i, j = select_parents(fitness, space, rng, 2)
        children.append(mutate(crossover(population[i], population[j], space, rng), space, rng))
    return elites + children


# --- members as runs ---


def member_spec(space: SearchSpace, values: Mapping[str, Any]) -> runner.RunSpec:
    """The run of one member: the base run with the member's values, resolved like ``td3x train``.

    One repair: ``hparams.noise_floor`` is lowered to ``noise_start`` when it exceeds it (the
    schedule requires floor <= start; ranges sampled independently may cross).

    Args:
        space: The space (its base run).
        values: The member's values by qualified name.

    Returns:
        The resolved `td3x.runner.RunSpec`.

    Raises:
        ValueError: On a value the run refuses (unknown name).
    """
    base = space.base
    sections = {s: {k: _tuples(v) for k, v in dict(base.get(s) or {}).items()} for s in SECTIONS}
    for name, value in values.items():
        section, _, field = name.partition(".")
        sections[section][field] = _tuples(value)
    spec = runner.resolve_settings({**base, **sections})
    hparams = dict(spec.hparams)
    hparams["noise_floor"] = min(hparams["noise_floor"], hparams["noise_start"])
    return dataclasses.replace(spec, hparams=hparams)


def static_key(spec: runner.RunSpec) -> str:
    """The group of a run: its settings less the hyperparameters, as canonical JSON.

    Args:
        spec: The run.

    Returns:
        Runs with equal keys share one compiled program.
    """
    return json.dumps({**spec.to_json(), "hparams": {}}, sort_keys=True)


def group_members(specs: Sequence[runner.RunSpec]) -> dict[str, list[int]]:
    """Members by compiled group, groups in order of first appearance.

    Args:
        specs: The members' runs.

    Returns:
        `static_key` -> indices into `specs`.
    """
    groups: dict[str, list[int]] = {}
    for i, spec in enumerate(specs):
        groups.setdefault(static_key(spec), []).append(i)
    return groups


def config_yaml(spec: runner.RunSpec, header: Sequence[str] = ()) -> str:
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
        "train": _jsonable(dataclasses.asdict(spec.train)),
        "hparams": {k: float(v) for k, v in spec.hparams.items()},
        "env": _jsonable(dict(spec.env)),
        "reward": _jsonable(dict(spec.reward)),
    }
    comments = "".join(f"# {line}\n" for line in header)
    return comments + yaml.safe_dump(data, sort_keys=False)


# --- training a population ---

EnvBuilder = Callable[[runner.RunSpec], Any]
"""Builds a run's (unbatched brax) env from its spec; `td3x.runner.build_env` by default."""


@flax.struct.dataclass
class MemberResult:
    """What one trained member returns (small arrays only; its training state stays on device).

    Attributes:
        heldout: `Trainer.evaluate` metrics on the held-out problems ("eval/success_rate",
            "eval/execution_time_s", ...): the fitness.
        final_eval: The last training-time evaluation (the training pool), for the record.
        actor_norm: sqrt of the sum of squares of the trained actor's parameters (a fingerprint
            of the weights).
    """

    heldout: dict[str, jax.Array]
    final_eval: dict[str, jax.Array]
    actor_norm: jax.Array


def make_member_train(
    trainer: train.Trainer, heldout_trainer: train.Trainer, heldout_key: jax.Array
) -> Callable[[jax.Array, train.Hparams], MemberResult]:
    """One member's whole run and its fitness evaluation, as one pure function.

    Args:
        trainer: The group's trainer (training env).
        heldout_trainer: A trainer of the same networks on the held-out env, whose
            `Trainer.evaluate` (``eval_envs`` = held-out episodes) measures fitness.
        heldout_key: The held-out episode key (shared by all members).

    Returns:
        ``member(key, hparams) -> MemberResult``; ``jax.vmap`` it over keys and stacked hparams.
    """

    def member(key: jax.Array, hparams: train.Hparams) -> MemberResult:
        state, metrics = trainer.train(key, hparams)
        leaves = jax.tree.leaves(state.agent.actor_params)
        return MemberResult(
            heldout=heldout_trainer.evaluate(state, heldout_key),
            final_eval={k: v[-1] for k, v in metrics.eval.items()},
            actor_norm=jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves)),
        )

    return member


@dataclasses.dataclass(frozen=True)
class Group:
    """The compiled pieces of one group of members (one static configuration)."""

    spec: runner.RunSpec
    """The group's settings (its hyperparameters are the base run's)."""
    env: Any
    """The training env."""
    trainer: train.Trainer
    """The trainer on the training env."""
    heldout_trainer: train.Trainer
    """The trainer on the held-out env (only its `evaluate` is used)."""
    member: Callable[[jax.Array, train.Hparams], MemberResult]
    """`make_member_train` of the two trainers."""
    population: Callable[[jax.Array, train.Hparams], MemberResult]
    """``jax.jit(jax.vmap(member))``: keys (M, 2) and hparams stacked to (M,)."""
    member_bytes: int
    """`member_nbytes` of one member."""


def heldout_spec(spec: runner.RunSpec, heldout: HeldOut) -> runner.RunSpec:
    """The run whose env draws the held-out problems (another pool seed).

    Args:
        spec: A member's run.
        heldout: The held-out settings.

    Returns:
        `spec` with ``env.pool_seed`` = ``heldout.pool_seed`` (and ``env.pool_size`` =
        ``heldout.pool_size`` when given).
    """
    env = {**dict(spec.env), "pool_seed": heldout.pool_seed}
    if heldout.pool_size is not None:
        env["pool_size"] = heldout.pool_size
    return dataclasses.replace(spec, env=env)


@functools.lru_cache(maxsize=16)
def _cached_env(key: str, build_env: EnvBuilder) -> Any:
    """An env by its JSON settings (scene, mode, env, reward), built once per process."""
    data = json.loads(key)
    env = {k: _tuples(v) for k, v in data["env"].items()}
    spec = runner.RunSpec(scene=data["scene"], mode=data["mode"], env=env, reward=data["reward"])
    return build_env(spec)


def _env_of(spec: runner.RunSpec, build_env: EnvBuilder) -> Any:
    """`build_env(spec)`, shared by the groups whose env settings are equal."""
    data = {"scene": spec.scene, "mode": spec.mode, "env": spec.env, "reward": spec.reward}
    return _cached_env(json.dumps(_jsonable(data), sort_keys=True), build_env)


@functools.lru_cache(maxsize=16)
def build_group(key: str, heldout: HeldOut, build_env: EnvBuilder = runner.build_env) -> Group:
    """The envs, trainers and jitted population function of a group (cached per process).

    Args:
        key: The group's `static_key`.
        heldout: The held-out settings.
        build_env: The env builder.

    Returns:
        The group.
    """
    spec = runner.RunSpec.from_json(json.loads(key))
    env = _env_of(spec, build_env)
    heldout_env = _env_of(heldout_spec(spec, heldout), build_env)
    trainer = train.make_train(spec.train, env)
    heldout_config = dataclasses.replace(spec.train, eval_envs=heldout.episodes)
    heldout_trainer = train.make_train(heldout_config, heldout_env)
    member = make_member_train(trainer, heldout_trainer, jax.random.PRNGKey(heldout.key_seed))
    hparams = train.default_hparams(**spec.hparams)
    return Group(
        spec=spec,
        env=env,
        trainer=trainer,
        heldout_trainer=heldout_trainer,
        member=member,
        population=jax.jit(jax.vmap(member)),
        member_bytes=member_nbytes(trainer, hparams, env.action_size, heldout.episodes),
    )


def stack_hparams(values: Sequence[Mapping[str, float]]) -> train.Hparams:
    """Hyperparameters of several runs stacked along a new leading axis.

    Args:
        values: Each run's `RunSpec.hparams`.

    Returns:
        An `Hparams` whose leaves have shape (len(values),).
    """
    members = [train.default_hparams(**v) for v in values]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *members)


def member_keys(spec: runner.RunSpec, seeds: int) -> list[jax.Array]:
    """The training keys of every member: seeds ``train.seed`` .. ``train.seed + seeds - 1``.

    Args:
        spec: A member's run.
        seeds: Seeds per member.

    Returns:
        `seeds` keys (`jax.random.PRNGKey`), the same for every member.
    """
    return [jax.random.PRNGKey(spec.train.seed + s) for s in range(seeds)]


def tree_nbytes(tree: Any) -> int:
    """Bytes of every array (or ShapeDtypeStruct) leaf of a pytree.

    Args:
        tree: The pytree.

    Returns:
        The sum of size * itemsize.
    """
    return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree))


def member_nbytes(
    trainer: train.Trainer, hparams: train.Hparams, action_size: int, heldout_episodes: int
) -> int:
    """Estimated device bytes of one trained member (a population of M needs M times this).

    Counted: the whole `TrainState` (exact, ``jax.eval_shape(trainer.init)``: buffer, networks,
    targets, Adam moments, env states, normalizer), one sampled batch and the PER sampler's
    scratch (`td3x.replay.check_buffer_fits`), the states of the training evaluation's and the
    held-out evaluation's envs, and the networks' activations for a batch (forward, backward and
    target passes, float32).

    Args:
        trainer: The member's trainer.
        hparams: Its hyperparameters (unstacked).
        action_size: The env's action dimension.
        heldout_episodes: Episodes of the held-out evaluation.

    Returns:
        Bytes.
    """
    cfg = trainer.config
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), hparams)
    item = train.example_transition(trainer.networks.obs_size, action_size)
    replay_bytes = replay.check_buffer_fits(cfg.buffer_capacity, cfg.batch_size, item, 2**62)
    env_bytes = tree_nbytes(state.env_state) // cfg.num_envs
    widths = sum(cfg.actor_hidden) + 2 * sum(cfg.critic_hidden)
    activations = 3 * 4 * cfg.batch_size * widths
    return (
        tree_nbytes(state)
        - tree_nbytes(state.buffer)
        + replay_bytes
        + (cfg.eval_envs + heldout_episodes) * env_bytes
        + activations
    )


def memory_budget_bytes(space: SearchSpace, budget_gb: float | None) -> tuple[int, str]:
    """The bytes a population may use on the device, and where the number came from.

    Args:
        space: The space (its base run's ``train.memory_budget_gb`` is the last fallback).
        budget_gb: An explicit budget in GiB, or None.

    Returns:
        (bytes, source): the explicit budget; else the device's ``memory_stats()["bytes_limit"]``
        (GPUs); else the base run's ``TrainConfig.memory_budget_gb``.
    """
    if budget_gb is not None:
        return int(budget_gb * train.GIB), f"--memory-budget-gb {budget_gb}"
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]), f"{jax.devices()[0].device_kind} bytes_limit"
    gb = dict(space.base.get("train") or {}).get(
        "memory_budget_gb", train.TrainConfig.memory_budget_gb
    )
    return int(gb * train.GIB), f"train.memory_budget_gb {gb}"


def _format_bytes(num: int) -> str:
    return f"{num / train.GIB:.2f} GiB" if num >= 2**28 else f"{num / 2**20:.1f} MiB"


def shape_variants(space: SearchSpace) -> list[dict[str, Any]]:
    """Every combination of the ``train`` choices (the values that change array shapes).

    Args:
        space: The space.

    Returns:
        Partial members (values of the ``train.*`` dimensions only; one empty dict if none).
    """
    params = [p for p in space.params if p.section == "train"]
    for p in params:
        if p.choices is None:
            raise ValueError(
                f"space: {p.name} is compiled in (shapes, scan lengths): declare it as choices"
            )
    names = [p.name for p in params]
    return [
        dict(zip(names, combo, strict=True))
        for combo in itertools.product(*(p.choices for p in params))
    ]


@dataclasses.dataclass(frozen=True)
class MemoryPlan:
    """The population's memory check, made before any training."""

    member_bytes: int
    """Estimated bytes of one member of the largest shape variant (`member_nbytes`)."""
    members: int
    """Members trained together at most: population * seeds_per_member."""
    budget_bytes: int
    """The budget (`memory_budget_bytes`)."""
    budget_source: str
    """Where the budget came from."""
    max_population: int
    """The largest population that fits: budget // (member_bytes * seeds_per_member)."""


def plan_memory(
    space: SearchSpace,
    population: int,
    seeds: int,
    budget_gb: float | None = None,
    build_env: EnvBuilder = runner.build_env,
) -> MemoryPlan:
    """Checks that a population fits the device, for the largest of its shape variants.

    The worst case is the whole population in one group: every member in the same shapes.

    Args:
        space: The space.
        population: Members per generation P.
        seeds: Seeds per member.
        budget_gb: Explicit budget in GiB, or None (see `memory_budget_bytes`).
        build_env: The env builder.

    Returns:
        The plan.

    Raises:
        ValueError: When P * seeds members do not fit; the message gives the bytes per member,
            the total, the budget and the largest population that fits.
    """
    budget, source = memory_budget_bytes(space, budget_gb)
    worst = 0
    reference = sample_member(space, np.random.default_rng(0))
    for variant in shape_variants(space):
        spec = member_spec(space, {**reference, **variant})
        worst = max(worst, build_group(static_key(spec), space.heldout, build_env).member_bytes)
    members = population * seeds
    plan = MemoryPlan(
        member_bytes=worst,
        members=members,
        budget_bytes=budget,
        budget_source=source,
        max_population=budget // (worst * seeds),
    )
    if members * worst > budget:
        raise ValueError(
            f"population {population} x {seeds} seed(s) = {members} members need "
            f"{_format_bytes(members * worst)} ({_format_bytes(worst)} each: training state, "
            f"replay batch and scratch, eval envs, activations), more than the budget "
            f"{_format_bytes(budget)} ({source}); the largest population that fits is "
            f"{plan.max_population}: "
            f"lower --population, the buffer capacity, num_envs or the batch size"
        )
    return plan


def _scalar_metrics(result: MemberResult, row: int) -> dict[str, float]:
    out = {f"heldout/{k.partition('/')[2]}": float(v[row]) for k, v in result.heldout.items()}
    out.update(
        {f"final/{k.partition('/')[2]}": float(v[row]) for k, v in result.final_eval.items()}
    )
    out["final/actor_norm"] = float(result.actor_norm[row])
    return out


def _reduce_seeds(rows: Sequence[dict[str, float]]) -> dict[str, Any]:
    """One member's record from its seeds: mean metrics; fitness from the held-out metrics."""
    metrics = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    success = [r["heldout/success_rate"] for r in rows]
    times = [r["heldout/execution_time_s"] for r in rows if r["heldout/success_rate"] > 0]
    execution_time = float(np.mean(times)) if times else math.inf
    return {
        "success_rate": float(np.mean(success)),
        "execution_time_s": execution_time,
        "fitness": [float(np.mean(success)), -execution_time],
        "metrics": metrics,
    }


def batch_width(runs: int, max_width: int) -> int:
    """The padded vmap width of a group: the next power of two, capped at max_width.

    Args:
        runs: Runs in the group, >= 1.
        max_width: The cap (population * seeds), >= runs.

    Returns:
        E.g. 5 -> 8 for a cap of 32; 20 -> 24 for a cap of 24.
    """
    return min(1 << (runs - 1).bit_length(), max(max_width, runs))


def evaluate_population(
    specs: Sequence[runner.RunSpec],
    heldout: HeldOut,
    seeds: int = 1,
    build_env: EnvBuilder = runner.build_env,
    budget: tuple[int, str] | None = None,
    max_width: int | None = None,
    mesh: Mesh | None = None,
) -> list[dict[str, Any]]:
    """Trains every member and measures its fitness, one vmapped program per group.

    A group of M runs (members x seeds) is padded to `batch_width` (M, max_width) runs by
    repeating its first run (the copies' results are dropped), so a group compiles for at most
    log2(max_width) + 2 widths however its size varies between generations.

    Args:
        specs: The members' runs.
        heldout: The held-out settings.
        seeds: Seeds per member (metrics averaged over them).
        build_env: The env builder.
        budget: (bytes, source) to check each group against, or None for no check.
        max_width: The largest vmapped batch (population * seeds), or None for no padding.
        mesh: Devices to split each group's runs over (`td3x.sharding.make_mesh`); None: one.

    Returns:
        One record per member, in order: ``success_rate``, ``execution_time_s`` (mean over
        seeds with a success; inf if none), ``fitness`` [success, -time], ``metrics`` (held-out
        and final training-evaluation metrics, seed means).

    Raises:
        ValueError: A group whose settings `td3x.train.check_config` refuses, or that exceeds
            the budget.
    """
    records: list[dict[str, Any] | None] = [None] * len(specs)
    for key, indices in group_members(specs).items():
        group = build_group(key, heldout, build_env)
        values = [specs[i].hparams for i in indices for _ in range(seeds)]
        keys = [k for i in indices for k in member_keys(specs[i], seeds)]
        width = len(values) if max_width is None else batch_width(len(values), max_width)
        devices = 1 if mesh is None else mesh.devices.size
        width = -(-width // devices) * devices
        values += [values[0]] * (width - len(values))
        keys += [keys[0]] * (width - len(keys))
        hparams = stack_hparams(values)
        train.check_config(group.spec.train, hparams, group.env)
        per_device = group.member_bytes * width // devices
        if budget is not None and per_device > budget[0]:
            raise ValueError(
                f"a group of {width} runs needs {_format_bytes(per_device)} per device "
                f"({devices}), more than the budget {_format_bytes(budget[0])} ({budget[1]})"
            )
        keys = jnp.stack(keys)
        if mesh is not None:
            keys, hparams = sharding.shard_leading((keys, hparams), mesh)
        result = jax.device_get(group.population(keys, hparams))
        for n, i in enumerate(indices):
            rows = [_scalar_metrics(result, n * seeds + s) for s in range(seeds)]
            records[i] = _reduce_seeds(rows)
    return records  # type: ignore[return-value]


# --- the sweep: generations, checkpoints, resume, outputs ---


@dataclasses.dataclass(frozen=True)
class SweepSettings:
    """How a sweep runs (the space says what it searches)."""

    method: str = "ga"
    """One of `METHODS`."""
    population: int = 32
    """Members per generation P, >= 1 (grid: grid points per generation)."""
    generations: int = 10
    """Generations to run, >= 1 (grid: at most ceil(points / P), fewer if this is smaller)."""
    seed: int = 0
    """Seed of the numpy Generator that samples and breeds members."""
    seeds_per_member: int = 1
    """Training seeds per configuration (fitness averaged over them), >= 1."""
    memory_budget_gb: float | None = None
    """Device memory (GiB) the population may use; None: the device's limit, else the base
    run's ``train.memory_budget_gb``."""
    devices: int | None = 1
    """Devices the population is split over along its member axis (`td3x.sharding`); None: all.
    Each group's width is padded to a multiple of it; the budget applies per device."""


def _check_settings(settings: SweepSettings) -> None:
    if settings.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {settings.method!r}")
    for name in ("population", "generations", "seeds_per_member"):
        value = getattr(settings, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")


def _write_atomic(path: Path, data: bytes) -> None:
    """Writes a file so that a kill leaves either the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _generation_path(out: Path, generation: int) -> Path:
    return out / GENERATIONS_DIR / f"gen_{generation:04d}.json"


def _member_key(values: Mapping[str, Any]) -> str:
    return json.dumps(_jsonable(dict(values)), sort_keys=True)


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """The outcome of a sweep."""

    generations: list[dict[str, Any]]
    """Every generation's record (as in ``generations/gen_NNNN.json``)."""
    best: dict[str, Any]
    """The fittest member over all generations (earliest on ties): its record with ``values``."""
    best_spec: runner.RunSpec
    """The best member's run (written to ``best.yaml``)."""


class Sweep:
    """A sweep bound to its output directory."""

    def __init__(
        self,
        space: SearchSpace,
        settings: SweepSettings,
        out: str | os.PathLike,
        build_env: EnvBuilder = runner.build_env,
    ):
        """Checks the space and the settings (no training, no memory check yet).

        Args:
            space: The space.
            settings: The settings.
            out: The sweep directory.
            build_env: The env builder.
        """
        check_space(space)
        _check_settings(settings)
        self.space = space
        self.settings = settings
        self.out = Path(out)
        self.build_env = build_env

    @classmethod
    def start(
        cls,
        space: SearchSpace,
        settings: SweepSettings,
        out: str | os.PathLike,
        build_env: EnvBuilder = runner.build_env,
    ) -> Sweep:
        """A new sweep; refuses a directory that already holds one.

        Args:
            space: The space.
            settings: The settings.
            out: The sweep directory.
            build_env: The env builder.

        Returns:
            The sweep, its ``sweep.json`` written.
        """
        out = Path(out)
        if (out / SWEEP_FILE).exists():
            raise ValueError(
                f"'{out}' already holds a sweep; resume it with --resume {out} or pick another --out"
            )
        sweep = cls(space, settings, out, build_env)
        (out / GENERATIONS_DIR).mkdir(parents=True, exist_ok=True)
        data = {
            "format": _FORMAT,
            "space": space.to_json(),
            "settings": dataclasses.asdict(settings),
        }
        _write_atomic(out / SWEEP_FILE, json.dumps(data, indent=2).encode())
        return sweep

    @classmethod
    def resume(cls, out: str | os.PathLike, build_env: EnvBuilder = runner.build_env) -> Sweep:
        """Reopens a sweep from its ``sweep.json``.

        Args:
            out: The sweep directory.
            build_env: The env builder.

        Returns:
            The sweep; `run` continues after its last complete generation.
        """
        path = Path(out) / SWEEP_FILE
        if not path.exists():
            raise ValueError(f"'{out}' holds no sweep (no {SWEEP_FILE})")
        data = json.loads(path.read_text())
        space = space_from_mapping(data["space"])
        return cls(space, SweepSettings(**data["settings"]), out, build_env)

    def num_generations(self) -> int:
        """Generations this sweep runs (grid: enough for every point, capped by the setting)."""
        if self.settings.method == "grid":
            points = len(grid_members(self.space))
            return min(self.settings.generations, -(-points // self.settings.population))
        return self.settings.generations

    def completed(self) -> list[dict[str, Any]]:
        """The generation records on disk, 0, 1, ... up to the first missing one."""
        records = []
        while _generation_path(self.out, len(records)).exists():
            records.append(json.loads(_generation_path(self.out, len(records)).read_text()))
        return records

    def _population(
        self, generation: int, previous: dict[str, Any] | None, rng: np.random.Generator
    ) -> list[dict[str, Any]]:
        size, method = self.settings.population, self.settings.method
        if method == "grid":
            return grid_members(self.space)[generation * size : (generation + 1) * size]
        if method == "random" or previous is None:
            return [sample_member(self.space, rng) for _ in range(size)]
        members = previous["members"]
        fitness = np.array([m["fitness"] for m in members], np.float64)
        return next_generation([m["values"] for m in members], fitness, self.space, rng)

    def run(self, console: bool = True) -> SweepResult:
        """Runs (or continues) the sweep to its last generation.

        Args:
            console: Print one line per generation.

        Returns:
            The result; ``results.csv``, ``fitness.png`` and ``best.yaml`` are written after
            every generation.
        """
        settings = self.settings
        total = self.num_generations()
        budget = memory_budget_bytes(self.space, settings.memory_budget_gb)
        plan = plan_memory(
            self.space,
            settings.population,
            settings.seeds_per_member,
            settings.memory_budget_gb,
            self.build_env,
        )
        if console:
            print(
                f"sweep {settings.method}: {settings.population} members x {total} generations, "
                f"{_format_bytes(plan.member_bytes)} per member, budget "
                f"{_format_bytes(plan.budget_bytes)} ({plan.budget_source}): at most "
                f"{plan.max_population} members fit",
                flush=True,
            )
        records = self.completed()
        rng = np.random.default_rng(settings.seed)
        cache: dict[str, dict[str, Any]] = {}
        for record in records:
            for m in record["members"]:
                cache.setdefault(_member_key(m["values"]), m)
        if records:
            rng.bit_generator.state = records[-1]["rng_state"]
            if console:
                print(f"resuming '{self.out}' after generation {len(records)} of {total}")
        started, first = time.monotonic(), len(records)
        for generation in range(first, total):
            t0 = time.monotonic()
            previous = records[-1] if records else None
            population = self._population(generation, previous, rng)
            record = self._measure(generation, population, cache, budget)
            record["rng_state"] = rng.bit_generator.state
            record["wall_s"] = time.monotonic() - t0
            _write_atomic(
                _generation_path(self.out, generation), json.dumps(record, indent=1).encode()
            )
            records.append(record)
            result = self._write_outputs(records)
            if console:
                per_generation = (time.monotonic() - started) / (generation + 1 - first)
                eta = per_generation * (total - generation - 1)
                print(_generation_line(record, total, result.best, eta), flush=True)
        return self._write_outputs(records)

    def _measure(
        self,
        generation: int,
        population: Sequence[dict[str, Any]],
        cache: dict[str, dict[str, Any]],
        budget: tuple[int, str],
    ) -> dict[str, Any]:
        """Trains the members not measured before; returns the generation's record."""
        keys = [_member_key(v) for v in population]
        new: dict[str, dict[str, Any]] = {}
        for key, values in zip(keys, population, strict=True):
            if key not in cache and key not in new:
                new[key] = dict(values)
        specs = [member_spec(self.space, v) for v in new.values()]
        seeds = self.settings.seeds_per_member
        measured = evaluate_population(
            specs,
            self.space.heldout,
            seeds,
            self.build_env,
            budget,
            max_width=self.settings.population * seeds,
            mesh=None if self.settings.devices == 1 else sharding.make_mesh(self.settings.devices),
        )
        for key, values, rec in zip(new, new.values(), measured, strict=True):
            cache[key] = {"values": _jsonable(values), **rec}
        members = []
        for i, key in enumerate(keys):
            members.append({**cache[key], "member": i, "cached": key not in new})
        return {"generation": generation, "trained": len(new), "members": members}

    def _write_outputs(self, records: list[dict[str, Any]]) -> SweepResult:
        """results.csv, fitness.png and best.yaml from the generations so far."""
        everything = [m for r in records for m in r["members"]]
        fitness = np.array([m["fitness"] for m in everything], np.float64)
        best = everything[int(fitness_order(fitness)[0])]
        best_spec = member_spec(self.space, best["values"])
        _write_atomic(self.out / RESULTS_FILE, results_csv(records, self.space).encode())
        header = [
            f"Best of sweep '{self.out}' ({self.settings.method}), first measured in "
            f"{_generation_path(self.out, _first_generation(records, best)).name}:",
            f"held-out success rate {best['success_rate']:.4f}, execution time "
            f"{best['execution_time_s']:.4g} s ({self.space.heldout.episodes} episodes, "
            f"pool_seed {self.space.heldout.pool_seed}).",
            f"td3x train --config {self.out / BEST_FILE}",
        ]
        _write_atomic(self.out / BEST_FILE, config_yaml(best_spec, header).encode())
        plot_fitness(records, self.out / PLOT_FILE)
        return SweepResult(generations=records, best=best, best_spec=best_spec)


def _first_generation(records: list[dict[str, Any]], member: Mapping[str, Any]) -> int:
    key = _member_key(member["values"])
    return next(
        r["generation"]
        for r in records
        if any(_member_key(m["values"]) == key for m in r["members"])
    )


def _generation_line(record: dict[str, Any], total: int, best: dict[str, Any], eta_s: float) -> str:
    members = record["members"]
    fitness = np.array([m["fitness"] for m in members], np.float64)
    top = members[int(fitness_order(fitness)[0])]
    return (
        f"gen {record['generation'] + 1}/{total}: best success {top['success_rate']:.3f} "
        f"time {top['execution_time_s']:.3g} s, mean success {np.mean(fitness[:, 0]):.3f} | "
        f"overall best {best['success_rate']:.3f} / {best['execution_time_s']:.3g} s | "
        f"trained {record['trained']} in {record['wall_s']:.0f} s | "
        f"ETA {progress.format_duration(eta_s)}"
    )


def results_csv(records: Sequence[Mapping[str, Any]], space: SearchSpace) -> str:
    """Every member of every generation as CSV text.

    Columns: generation, member, cached, success_rate, execution_time_s, then the values by
    qualified name, then the metrics (``heldout/...``, ``final/...``).

    Args:
        records: Generation records.
        space: The space (the value columns).

    Returns:
        The CSV text.
    """
    members = [(r["generation"], m) for r in records for m in r["members"]]
    metric_names = sorted({k for _, m in members for k in m["metrics"]})
    value_names = [p.name for p in space.params]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        ["generation", "member", "cached", "success_rate", "execution_time_s"]
        + value_names
        + metric_names
    )
    for generation, m in members:
        writer.writerow(
            [
                generation,
                m["member"],
                int(m["cached"]),
                repr(m["success_rate"]),
                repr(m["execution_time_s"]),
            ]
            + [_csv_value(m["values"][n]) for n in value_names]
            + [repr(m["metrics"].get(k, math.nan)) for k in metric_names]
        )
    return buffer.getvalue()


def _csv_value(value: Any) -> Any:
    """A value as a CSV cell: sequences (network widths) as JSON lists."""
    return json.dumps(_jsonable(value)) if isinstance(value, list | tuple) else value


def plot_fitness(records: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> None:
    """Plots fitness over generations (matplotlib, Agg backend, imported here).

    Top: held-out success rate, the generation's best and mean and the best so far; bottom:
    execution time of each generation's best member.

    Args:
        records: Generation records.
        path: The PNG to write (atomically).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gens, best, mean, time_s = [], [], [], []
    for r in records:
        fitness = np.array([m["fitness"] for m in r["members"]], np.float64)
        top = int(fitness_order(fitness)[0])
        gens.append(r["generation"])
        best.append(fitness[top, 0])
        mean.append(float(np.mean(fitness[:, 0])))
        time_s.append(-fitness[top, 1])
    fig, (ax_s, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
    ax_s.plot(gens, best, "o-", label="generation best")
    ax_s.plot(gens, mean, "s--", label="generation mean")
    ax_s.plot(gens, np.maximum.accumulate(best), "k:", label="best so far")
    ax_s.set_ylabel("held-out success rate")
    ax_s.set_ylim(-0.02, 1.02)
    ax_s.legend(loc="lower right")
    ax_t.plot(gens, [t if math.isfinite(t) else np.nan for t in time_s], "o-")
    ax_t.set_ylabel("execution time of best (s)")
    ax_t.set_xlabel("generation")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    _write_atomic(Path(path), buffer.getvalue())
