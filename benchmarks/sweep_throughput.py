r"""Sweep throughput: agents trained per hour by one vmapped population against P sequential runs.

One compiled group of `td3x.search.population` (the code path of ``td3x sweep``): the base run of a search
space (``--space``, default ``experiments/spaces/paper.yaml``), or of a ``td3x train`` config file
(``--config``), with this script's size flags applied, and P members whose hyperparameters are
sampled from the space's ``hparams`` dimensions (numpy seed ``--seed``; the space's ``train``,
``env`` and ``reward`` dimensions are left at the base values, so that every member falls in the
one group). For each P of ``--populations``, after `td3x.search.population.plan_memory` admits it (a P
that does not fit is skipped with the planner's reason), ``group.population`` (``jit(vmap(member))``:
the whole training run, then the held-out fitness evaluation) is lowered and compiled ahead of
time (``compile_s``, tracing included), then called and its results fetched (``run_s``, median of
``--repeats`` calls; ``--baseline-repeats`` for P = 1).

The sequential baseline is the P = 1 program of the same run: ``sequential_s`` = P x the P = 1
run time (one agent after another on the same device, each alone). ``--sequential-measured N``
also runs the P = 1 program P times, with each member's own hyperparameters, for every P <= N
(``sequential_measured_s``). The headline is ``ratio`` = agents/hour vmapped / agents/hour
sequential = P x run_s(P = 1) / run_s(P). Compile time is reported apart and counted in neither
(a sweep compiles each width once and reuses it every generation).

``env_steps_per_member`` counts training transitions (prefill included, `Trainer.env_steps_after`);
``eval_env_steps_per_member`` the evaluation steps on top (training-time evaluations and the
held-out one). ``peak_bytes_in_use`` is the process-wide peak of ``device.memory_stats()`` (None
where the backend keeps none, as on CPU); P runs in ascending order, so each row's peak is that of
the largest P so far. ``planned_bytes`` is the planner's estimate for the P members.
``--budget-s`` skips a P whose compile + run, predicted from the previous P's (the run time
scaled linearly in P: no vmapping gain, an upper bound once the device is busy), would end past
the budget; P = 1 always runs.

    python benchmarks/sweep_throughput.py --smoke --json /tmp/sweep.json               # CPU, tiny
    python benchmarks/sweep_throughput.py --scene shelf --num-envs 256 --total-env-steps 204800 \\
        --prefill-env-steps 51200 --eval-every 3 --buffer-capacity 262144 \\
        --populations 1 8 32 128 --budget-s 210 --json results/sweep_gpu.json        # GPU
    python benchmarks/sweep_throughput.py --config experiments/configs/shelf_gpu.yaml \\
        --num-envs 256 --prefill-env-steps 51200 --total-env-steps 204800 --eval-every 3 \\
        --buffer-capacity 262144 --populations 1 8 32 --json results/sweep_gpu_recipe.json
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from train_throughput import environment, peak_bytes, write_rows

from td3x.search import population
from td3x.search.members import group_members, load_space, member_spec
from td3x.search.space import BASE_KEYS, SearchSpace, check_space, sample_member
from td3x.sim.env_config import MODES
from td3x.training.config import Hparams, check_config, default_hparams
from td3x.training.settings import RunSpec, read_config_file

ROOT = Path(__file__).resolve().parents[1]
_TRAIN_FLAGS = (
    "num_envs",
    "total_env_steps",
    "steps_per_epoch",
    "prefill_env_steps",
    "updates_per_step",
    "batch_size",
    "buffer_capacity",
    "eval_every",
    "eval_envs",
    "actor_hidden",
    "critic_hidden",
)
"""`TrainConfig` fields this script takes as flags (``--num-envs`` ...), applied to the base run."""


SMOKE: dict[str, Any] = {
    "scene": "open",
    "num_envs": 4,
    "total_env_steps": 32,
    "steps_per_epoch": 2,
    "prefill_env_steps": 16,
    "updates_per_step": 1,
    "batch_size": 16,
    "buffer_capacity": 256,
    "eval_every": 1,
    "eval_envs": 4,
    "actor_hidden": [16],
    "critic_hidden": [16],
    "pool_size": 64,
    "max_episode_steps": 10,
    "heldout_episodes": 4,
    "heldout_pool_size": 64,
    "populations": [1, 2],
    "sequential_measured": 2,
}
"""``--smoke``: tiny CPU sizes on the open scene (2 epochs of 2 steps x 4 envs, P = 1 and 2).
Each population width traces and compiles the whole run anew: about a minute of CPU here."""


def make_space(args: argparse.Namespace) -> SearchSpace:
    """The space of the measured group: its ``hparams`` dimensions around the (overridden) base.

    Args:
        args: The parsed flags (``space``, ``config``, the size flags).

    Returns:
        A space whose every member shares one compiled program.
    """
    space = load_space(args.space)
    base = dict(space.base)
    if args.config:
        data = read_config_file(args.config)
        base = {k: data[k] for k in BASE_KEYS if k in data}
    sections = {s: dict(base.get(s) or {}) for s in ("train", "env", "reward")}
    for name in _TRAIN_FLAGS:
        value = getattr(args, name)
        if value is not None:
            sections["train"][name] = list(value) if isinstance(value, list) else value
    if args.pool_size is not None:
        sections["env"]["pool_size"] = args.pool_size
    if args.max_episode_steps is not None:
        sections["reward"]["max_steps_one_episode"] = args.max_episode_steps
    top = {k: v for k, v in (("scene", args.scene), ("mode", args.mode)) if v is not None}
    heldout = space.heldout
    if args.heldout_episodes is not None:
        heldout = dataclasses.replace(heldout, episodes=args.heldout_episodes)
    if args.heldout_pool_size is not None:
        heldout = dataclasses.replace(heldout, pool_size=args.heldout_pool_size)
    params = tuple(p for p in space.params if p.section == "hparams")
    space = dataclasses.replace(
        space, params=params, base={**base, **sections, **top}, heldout=heldout
    )
    check_space(space)
    return space


@dataclasses.dataclass(frozen=True)
class Members:
    """The stacked inputs of P members, as `td3x.search.population.evaluate_population` builds them."""

    keys: jax.Array
    """(P * seeds, 2) training keys: every member the same `population.member_keys`."""
    hparams: Hparams
    """Stacked hyperparameters, leaves of shape (P * seeds,)."""


def stack_members(specs: list[RunSpec], seeds: int) -> Members:
    """The keys and hyperparameters of members `specs`, each repeated over its seeds."""
    values = [default_hparams(**s.hparams) for s in specs for _ in range(seeds)]
    keys = [k for s in specs for k in population.member_keys(s, seeds)]
    return Members(keys=jnp.stack(keys), hparams=population.stack_hparams(values))


def timed_calls(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """Median seconds of `repeats` calls of `fn` (results fetched to the host), and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.device_get(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def compile_population(group: population.Group, members: Members) -> tuple[Any, float, Any]:
    """``group.population`` lowered and compiled for one width; (program, seconds, memory)."""
    t0 = time.perf_counter()
    compiled = group.population.lower(members.keys, members.hparams).compile()
    return compiled, time.perf_counter() - t0, compiled.memory_analysis()


def sequential_seconds(compiled_one: Any, specs: list[RunSpec], seeds: int) -> float:
    """Seconds to run the P = 1 program once per member, one after another (each its own values)."""
    inputs = [stack_members([spec], seeds) for spec in specs]
    t0 = time.perf_counter()
    for one in inputs:
        jax.device_get(compiled_one(one.keys, one.hparams))
    return time.perf_counter() - t0


def base_row(group: population.Group, space: SearchSpace, seeds: int) -> dict[str, Any]:
    """The settings shared by every row: scene, sizes, steps per member."""
    cfg, trainer = group.spec.train, group.trainer
    eval_steps = trainer.eval_steps * (trainer.num_evals * cfg.eval_envs + space.heldout.episodes)
    return {
        "impl": "td3x-population",
        "scene": group.spec.scene,
        "mode": group.spec.mode,
        "num_envs": cfg.num_envs,
        "batch_size": cfg.batch_size,
        "updates_per_step": cfg.updates_per_step,
        "buffer_capacity": cfg.buffer_capacity,
        "actor_hidden": list(cfg.actor_hidden),
        "critic_hidden": list(cfg.critic_hidden),
        "seeds_per_member": seeds,
        "epochs": trainer.num_epochs,
        "env_steps_per_member": trainer.env_steps_after(trainer.num_epochs),
        "eval_env_steps_per_member": eval_steps,
        "heldout_episodes": space.heldout.episodes,
    }


def measure(
    p: int, group: population.Group, specs: list[RunSpec], args: argparse.Namespace
) -> tuple[dict[str, Any], Any]:
    """Compiles and times the group at P = `p`; returns the row's measured fields and the program."""
    members = stack_members(specs[:p], args.seeds_per_member)
    check_config(group.spec.train, members.hparams, group.env)
    print(f"P {p:4d}: compiling ...", end=" ", flush=True)
    compiled, compile_s, memory = compile_population(group, members)
    repeats = args.baseline_repeats if p == 1 else args.repeats
    print(f"{compile_s:.1f} s; running x{repeats} ...", end=" ", flush=True)
    run_s, result = timed_calls(lambda: compiled(members.keys, members.hparams), repeats)
    print(f"{run_s:.2f} s", flush=True)
    success = np.asarray(result.heldout["eval/success_rate"], np.float64)
    return {
        "population": p,
        "members": p * args.seeds_per_member,
        "compile_s": round(compile_s, 2),
        "run_s": round(run_s, 4),
        "run_repeats": repeats,
        "peak_bytes_in_use": peak_bytes(),
        "program_temp_bytes": None if memory is None else int(memory.temp_size_in_bytes),
        "heldout_success_mean": round(float(success.mean()), 4),
    }, compiled


def rates(row: dict[str, Any], baseline_s: float) -> dict[str, Any]:
    """Agents per hour vmapped and sequential (P x the P = 1 run time), their ratio, env steps/s."""
    p, run_s = row["population"], row["run_s"]
    sequential_s = p * baseline_s
    out = {
        "sequential_s": round(sequential_s, 4),
        "sequential_source": "P x run_s(P=1)",
        "agents_per_hour_vmapped": round(3600.0 * p / run_s, 1),
        "agents_per_hour_sequential": round(3600.0 / baseline_s, 1),
        "ratio": round(sequential_s / run_s, 3),
        "env_steps_per_s": round(row["members"] * row["env_steps_per_member"] / run_s, 1),
    }
    measured = row.get("sequential_measured_s")
    if measured is not None:
        out["agents_per_hour_sequential_measured"] = round(3600.0 * p / measured, 1)
        out["ratio_measured"] = round(measured / run_s, 3)
    return out


_COLUMNS = (
    ("P", "population", 5, ""),
    ("runs", "members", 5, ""),
    ("env steps/run", "env_steps_per_member", 13, ","),
    ("compile s", "compile_s", 9, ".1f"),
    ("run s", "run_s", 9, ".3f"),
    ("seq s", "sequential_s", 9, ".3f"),
    ("seq meas s", "sequential_measured_s", 10, ".3f"),
    ("agents/h vmap", "agents_per_hour_vmapped", 13, ",.0f"),
    ("agents/h seq", "agents_per_hour_sequential", 12, ",.0f"),
    ("ratio", "ratio", 6, ".2f"),
    ("env steps/s", "env_steps_per_s", 12, ",.0f"),
    ("peak MiB", "peak_bytes_in_use", 9, ""),
)
"""The printed table: title, row key, width, format spec."""


def table_line(row: dict[str, Any] | None) -> str:
    """One line of the printed table: the header for None, the reason for a skipped P."""
    if row is None:
        return " ".join(f"{title:>{width}}" for title, _, width, _ in _COLUMNS)
    if "skipped" in row:
        return f"{row['population']:>5} skipped: {row['skipped']}"
    cells = []
    for _, key, width, spec in _COLUMNS:
        value = row.get(key)
        if value is None:
            value, spec = "-", ""
        elif key == "peak_bytes_in_use":
            value = f"{value / 2**20:.0f}"
        cells.append(f"{value:>{width}{spec}}")
    return " ".join(cells)


def _budget_reason(p: int, last: dict[str, Any] | None, left_s: float | None) -> str | None:
    """Why P = `p` is skipped under the time budget, or None (no budget or it fits)."""
    if left_s is None or last is None:
        return None
    predicted = last["compile_s"] + last["run_s"] * p / last["population"]
    if predicted <= left_s:
        return None
    return (
        f"predicted {predicted:.0f} s (P={last['population']}'s compile + run x {p}/"
        f"{last['population']}) > {left_s:.0f} s left of --budget-s"
    )


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """CLI: prints the table as it goes; returns (and with --json writes) one row per P."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--space", default=str(ROOT / "experiments/spaces/paper.yaml"))
    parser.add_argument("--config", help="a td3x train config file as the base run instead")
    parser.add_argument("--scene", help="override the base run's scene")
    parser.add_argument("--mode", choices=MODES, help="override the base run's mode")
    for name in _TRAIN_FLAGS:
        flag = "--" + name.replace("_", "-")
        if name.endswith("_hidden"):
            parser.add_argument(flag, nargs="+", type=int, help=f"override train.{name}")
        else:
            parser.add_argument(flag, type=int, help=f"override train.{name}")
    parser.add_argument("--pool-size", type=int, help="override env.pool_size")
    parser.add_argument("--max-episode-steps", type=int, help="reward.max_steps_one_episode")
    parser.add_argument("--heldout-episodes", type=int, help="override heldout.episodes")
    parser.add_argument("--heldout-pool-size", type=int, help="override heldout.pool_size")
    parser.add_argument("--populations", nargs="+", type=int, default=[1, 8, 32, 128])
    parser.add_argument("--seeds-per-member", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0, help="numpy seed of the sampled hparams")
    parser.add_argument("--repeats", type=int, default=1, help="timed calls per P > 1")
    parser.add_argument("--baseline-repeats", type=int, default=2, help="timed calls at P = 1")
    parser.add_argument(
        "--sequential-measured",
        type=int,
        default=0,
        metavar="MAX_P",
        help="also run the P=1 program P times in a row for every P <= MAX_P",
    )
    parser.add_argument("--memory-budget-gb", type=float, help="default: the device's limit")
    parser.add_argument(
        "--budget-s", type=float, help="skip a P predicted to end past this (P = 1 always runs)"
    )
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes on the open scene")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    if args.smoke:  # the smoke sizes, except for flags given explicitly
        vars(args).update(
            {k: v for k, v in SMOKE.items() if getattr(args, k) == parser.get_default(k)}
        )
    header, device = environment()
    print(header)
    started = time.perf_counter()
    space = make_space(args)
    seeds = args.seeds_per_member
    pops = sorted(set(args.populations) | {1})  # P = 1 is the sequential baseline
    rng = np.random.default_rng(args.seed)
    specs = [member_spec(space, sample_member(space, rng)) for _ in range(max(pops))]
    (key,) = group_members(specs)  # hparams only: one group
    groups = population.Groups(space.heldout)
    group = groups.group(key)
    common = base_row(group, space, seeds)
    print(
        f"group: {common['scene']} {common['mode']}, {common['num_envs']} envs, batch "
        f"{common['batch_size']}, UTD {common['updates_per_step']}, {common['epochs']} epochs, "
        f"{common['env_steps_per_member']:,} env steps + {common['eval_env_steps_per_member']:,} "
        f"eval steps per run; built in {time.perf_counter() - started:.1f} s"
    )
    print("sequential = P x the P=1 run time (the same program at width 1, one run after another)")
    print(table_line(None), flush=True)
    rows: list[dict[str, Any]] = []
    baseline_s, compiled_one, last = None, None, None
    for p in pops:
        row = {**common, "population": p, "device": device}
        left = None if args.budget_s is None else args.budget_s - (time.perf_counter() - started)
        try:
            plan = population.plan_memory(space, p, seeds, groups, args.memory_budget_gb)
            row["planned_bytes"] = plan.member_bytes * plan.members
            reason = "no P=1 baseline" if p > 1 and last is None else _budget_reason(p, last, left)
        except ValueError as error:
            reason = f"memory plan: {error}"
        if reason is not None:
            row["skipped"] = reason
            rows.append(row)
            print(table_line(row), flush=True)
            write_rows(args.json, header, args, rows)
            continue
        measured, compiled = measure(p, group, specs, args)
        row.update(measured)
        if p == 1:
            baseline_s, compiled_one = row["run_s"], compiled
        if p <= args.sequential_measured:
            row["sequential_measured_s"] = round(
                sequential_seconds(compiled_one, specs[:p], seeds), 4
            )
        row.update(rates(row, baseline_s))
        rows.append(row)
        last = row
        print(table_line(row), flush=True)
        write_rows(args.json, header, args, rows)
    print("\n" + table_line(None))
    for row in rows:
        print(table_line(row))
    return rows


if __name__ == "__main__":
    main()
