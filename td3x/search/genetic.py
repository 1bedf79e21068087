"""The genetic algorithm of a sweep: fitness order, parent selection, crossover, mutation, elitism.

Pure functions of numpy arrays and a numpy ``Generator`` (the sweep's seeded one; no JAX).

Fitness is the pair (success rate, -mean execution time of the successful episodes in s), compared
lexicographically (`fitness_order`): a higher success rate wins; among equal rates, faster
trajectories win. `next_generation` keeps the ``ga.elites`` fittest members unchanged (elitism)
and breeds the others: two parents picked by tournament (`tournament_select`) or linear ranking
(`rank_select`), mixed by `crossover` (a choice gene from either parent, a range gene BLX-alpha),
then `mutate`d (a range gene by a Gaussian step reflected at the bounds, a choice gene to another
choice). The settings are the space's `td3x.search.space.GASettings`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from td3x.files import as_tuples
from td3x.search.space import SearchSpace, from_unit, to_unit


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
                others = [c for c in p.choices if c != as_tuples(member[p.name])]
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
