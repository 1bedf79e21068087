"""Hyperparameter search over TD3 runs: grid search, random search and a genetic algorithm.

A search space (a YAML file, see ``experiments/spaces/paper.yaml``) holds a base run, written in the
sections of a ``td3x train --config`` file (``scene``, ``mode``, ``preset``, ``train``, ``hparams``,
``env``, ``reward``), and the dimensions to search under ``space``, by section::

    space:
      hparams:
        actor_lr: {low: 1.0e-5, high: 1.0e-3, log: true}   # a range, sampled in log10 space
        gamma: {low: 0.95, high: 0.995}                     # a range, sampled linearly
      env:
        filter_cutoff_hz: {low: 1.5, high: 5.0}             # vmapped too (an env parameter)
      train:
        batch_size: {choices: [4096, 8192]}                 # a discrete choice: compiled in

Members that differ only in `td3x.training.config.Hparams` values (learning rates, gamma, tau,
noise, PER exponents), the reward's shaping constants or the filter's cutoff
(`td3x.training.settings.VMAPPED`) share one compiled program, the whole group vmapped on one
device; each distinct combination of the other ``train``, ``env`` and ``reward`` values is compiled
in, its own group, so declare those as a few discrete ``choices``. Fitness is measured on held-out
problems (another problem pool), never on training return: the pair (success rate, -mean execution
time of the successful episodes in s), compared lexicographically. Every member trains with the same
seeds, so configurations already measured (GA elites, repeated children) are not trained again. A
population that does not fit the memory budget is refused before any training.

The base configuration is measured too (`SweepSettings.include_base`, ``td3x sweep --no-base`` to
leave it out): for the random search and the GA, generation 0's member 0 is the space's base run
itself (`td3x.search.members.base_member`), trained with the same seeds and judged on the same
held-out problems as every other member, so a sweep says by how much its best beats the default
(`SweepResult.base`, the console, ``best.yaml``'s header, ``results.csv``'s ``base`` column and a
dashed line in ``fitness.png``). The GA selects and breeds it like any other member.

The pieces: `td3x.search.space` (the space file, value encoding, sampling, the grid),
`td3x.search.genetic` (fitness order and the GA operators), `td3x.search.population` (members as
runs, training a population in vmapped groups, held-out fitness, the memory check). This module runs
the generations, writes the outputs and resumes.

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
import io
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from td3x.agent.replay import format_bytes
from td3x.evaluation import scoring
from td3x.files import as_lists, write_atomic
from td3x.search.genetic import fitness_order, next_generation
from td3x.search.members import (
    base_member,
    config_yaml,
    member_spec,
    space_from_mapping,
    vmapped_names,
)
from td3x.search.population import (
    EnvBuilder,
    Groups,
    evaluate_population,
    memory_budget_bytes,
    plan_memory,
)
from td3x.search.space import SearchSpace, check_space, grid_members, sample_member
from td3x.sim.criteria import EQ17, EXECUTABLE
from td3x.sim.env import ArmReachEnv
from td3x.training import progress, sharding
from td3x.training.settings import RunSpec, build_env

METHODS: tuple[str, ...] = ("grid", "random", "ga")
"""Search methods: every grid point, independent random samples, or the genetic algorithm."""
SWEEP_FILE = "sweep.json"
GENERATIONS_DIR = "generations"
RESULTS_FILE = "results.csv"
PLOT_FILE = "fitness.png"
BEST_FILE = "best.yaml"
_FORMAT = 1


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
    """Devices the population is split over along its member axis (`td3x.training.sharding`);
    None: all. Each group's width is padded to a multiple of it; the budget applies per device."""
    include_base: bool = True
    """Random search and GA: generation 0's member 0 is the base configuration
    (`td3x.search.members.base_member`), the other P - 1 sampled; its record is marked ``base``.
    No effect on the grid."""


def _check_settings(settings: SweepSettings) -> None:
    if settings.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {settings.method!r}")
    for name in ("population", "generations", "seeds_per_member"):
        value = getattr(settings, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    if not isinstance(settings.include_base, bool):
        raise ValueError(f"include_base must be a bool, got {settings.include_base!r}")


def _generation_path(out: Path, generation: int) -> Path:
    return out / GENERATIONS_DIR / f"gen_{generation:04d}.json"


def _member_key(values: Mapping[str, Any]) -> str:
    return json.dumps(as_lists(dict(values)), sort_keys=True)


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """The outcome of a sweep."""

    generations: list[dict[str, Any]]
    """Every generation's record (as in ``generations/gen_NNNN.json``)."""
    best: dict[str, Any]
    """The fittest member over all generations (earliest on ties): its record with ``values``."""
    best_spec: RunSpec
    """The best member's run (written to ``best.yaml``)."""
    base: dict[str, Any] | None = None
    """The base configuration's record (generation 0's member 0, with ``values``), or None when
    the sweep does not measure it (grid, ``include_base`` off, a sweep from before the field)."""


class Sweep:
    """A sweep bound to its output directory."""

    def __init__(
        self,
        space: SearchSpace,
        settings: SweepSettings,
        out: str | os.PathLike,
        build_env: EnvBuilder = build_env,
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
        self.groups = Groups(space.heldout, build_env, vmapped_names(space))
        # The base configuration's values when the sweep measures it (`measures_base`).
        self.base_values = base_member(space) if self.measures_base() else None

    def success_words(self) -> str:
        """What fitness counts as a success, in words, with the base run's conditions.

        E.g. ``each member's own task (the base's: the env's own task (5 cm, orientation free,
        speed free)); filter off, fine positioning off, no shield (the base run's), on 64
        held-out problems (pool seed 1)``.
        """
        heldout = self.space.heldout
        env = self.groups.env(member_spec(self.space, base_member(self.space)))
        problems = f"on {heldout.episodes} held-out problems (pool seed {heldout.pool_seed})"
        if not isinstance(env, ArmReachEnv):  # any brax Env: its own success metric
            return f"the env's own success metric, {problems}"
        if heldout.criterion == "task":
            criterion = (
                f"each member's own task (the base's: {scoring.task_criterion(env).label()})"
            )
        else:
            criterion = {"executable": EXECUTABLE, "eq17": EQ17}[heldout.criterion].label()
        return f"{criterion}; {scoring.conditions(env)} (the base run's), {problems}"

    @classmethod
    def start(
        cls,
        space: SearchSpace,
        settings: SweepSettings,
        out: str | os.PathLike,
        build_env: EnvBuilder = build_env,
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
        write_atomic(out / SWEEP_FILE, json.dumps(data, indent=2).encode())
        return sweep

    @classmethod
    def resume(cls, out: str | os.PathLike, build_env: EnvBuilder = build_env) -> Sweep:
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

    def measures_base(self) -> bool:
        """Whether generation 0's member 0 is the base configuration (random search, GA)."""
        return self.settings.include_base and self.settings.method in ("random", "ga")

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
            first = (
                [dict(self.base_values)] if generation == 0 and self.base_values is not None else []
            )
            return first + [sample_member(self.space, rng) for _ in range(size - len(first))]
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
            self.groups,
            settings.memory_budget_gb,
            extra=() if self.base_values is None else (self.base_values,),
        )
        if console:
            base = (
                "the base configuration"
                if self.base_values is not None
                else "no base configuration"
            )
            print(
                f"sweep {settings.method}: {settings.population} members x {total} generations "
                f"({base} in generation 0), {format_bytes(plan.member_bytes)} per member, budget "
                f"{format_bytes(plan.budget_bytes)} ({plan.budget_source}): at most "
                f"{plan.max_population} members fit",
                flush=True,
            )
            print(f"  success: {self.success_words()}", flush=True)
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
            write_atomic(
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
            self.groups,
            seeds,
            budget,
            max_width=self.settings.population * seeds,
            mesh=None if self.settings.devices == 1 else sharding.make_mesh(self.settings.devices),
        )
        for key, values, rec in zip(new, new.values(), measured, strict=True):
            cache[key] = {"values": as_lists(values), **rec}
        base_key = None if self.base_values is None else _member_key(self.base_values)
        members = []
        for i, key in enumerate(keys):
            flags = {"member": i, "cached": key not in new, "base": key == base_key}
            members.append({**cache[key], **flags})
        return {"generation": generation, "trained": len(new), "members": members}

    def _write_outputs(self, records: list[dict[str, Any]]) -> SweepResult:
        """results.csv, fitness.png and best.yaml from the generations so far."""
        everything = [m for r in records for m in r["members"]]
        fitness = np.array([m["fitness"] for m in everything], np.float64)
        best = everything[int(fitness_order(fitness)[0])]
        best_spec = member_spec(self.space, best["values"])
        base = base_record(records)
        write_atomic(self.out / RESULTS_FILE, results_csv(records, self.space).encode())
        header = [
            f"Best of sweep '{self.out}' ({self.settings.method}), first measured in "
            f"{_generation_path(self.out, _first_generation(records, best)).name}:",
            f"held-out success rate {best['success_rate']:.4f}, execution time "
            f"{best['execution_time_s']:.4g} s ({self.space.heldout.episodes} episodes, "
            f"pool_seed {self.space.heldout.pool_seed}).",
        ]
        if base is not None:
            header.append(base_comparison(best, base) + ".")
        header.append(f"td3x train --config {self.out / BEST_FILE}")
        write_atomic(self.out / BEST_FILE, config_yaml(best_spec, header).encode())
        plot_fitness(records, self.out / PLOT_FILE)
        return SweepResult(generations=records, best=best, best_spec=best_spec, base=base)


def base_record(records: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The base configuration's record: the first member marked ``base``, or None.

    Args:
        records: Generation records (those of sweeps from before the mark have none).

    Returns:
        The member's record (``values``, ``success_rate``, ``fitness``...), or None.
    """
    return next((dict(m) for r in records for m in r["members"] if m.get("base")), None)


def base_comparison(best: Mapping[str, Any], base: Mapping[str, Any]) -> str:
    """One line: the base configuration's held-out fitness and how the best compares.

    Args:
        best: The best member's record.
        base: The base configuration's record.

    Returns:
        E.g. ``base configuration: held-out success 0.4102, execution time 3.21 s; best beats it
        by +0.2305 success rate (execution time -0.42 s)``.
    """
    line = (
        f"base configuration: held-out success {base['success_rate']:.4f}, execution time "
        f"{base['execution_time_s']:.4g} s; "
    )
    if _member_key(best["values"]) == _member_key(base["values"]):
        return line + "no member beats it (the best is the base)"
    gain = best["success_rate"] - base["success_rate"]
    time_s = best["execution_time_s"] - base["execution_time_s"]
    faster = f"{time_s:+.3g} s" if math.isfinite(time_s) else "n/a"
    if gain > 0:
        return line + f"best beats it by {gain:+.4f} success rate (execution time {faster})"
    return line + f"best beats it by {faster} execution time at equal success rate"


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

    Columns: generation, member, cached, base (1 for the base configuration), success_rate,
    execution_time_s, then the values by qualified name, then the metrics (``heldout/...``,
    ``final/...``).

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
        ["generation", "member", "cached", "base", "success_rate", "execution_time_s"]
        + value_names
        + metric_names
    )
    for generation, m in members:
        writer.writerow(
            [
                generation,
                m["member"],
                int(m["cached"]),
                int(m.get("base", False)),
                repr(m["success_rate"]),
                repr(m["execution_time_s"]),
            ]
            + [_csv_value(m["values"][n]) for n in value_names]
            + [repr(m["metrics"].get(k, math.nan)) for k in metric_names]
        )
    return buffer.getvalue()


def _csv_value(value: Any) -> Any:
    """A value as a CSV cell: sequences (network widths) as JSON lists."""
    return json.dumps(as_lists(value)) if isinstance(value, list | tuple) else value


def plot_fitness(records: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> None:
    """Plots fitness over generations (matplotlib, Agg backend, imported here).

    Top: held-out success rate, the generation's best and mean and the best so far; bottom:
    execution time of each generation's best member. The base configuration's (`base_record`),
    when measured, is a dashed horizontal line on both.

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
    ax_t.plot(gens, [t if math.isfinite(t) else np.nan for t in time_s], "o-", label="best")
    base = base_record(records)
    if base is not None:
        ax_s.axhline(base["success_rate"], color="gray", ls="--", label="base configuration")
        if math.isfinite(base["execution_time_s"]):
            ax_t.axhline(base["execution_time_s"], color="gray", ls="--", label="base")
            ax_t.legend(loc="upper right")
    ax_s.set_ylabel("held-out success rate")
    ax_s.set_ylim(-0.02, 1.02)
    ax_s.legend(loc="lower right")
    ax_t.set_ylabel("execution time of best (s)")
    ax_t.set_xlabel("generation")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    write_atomic(Path(path), buffer.getvalue())
