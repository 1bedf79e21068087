"""Populations of TD3 runs trained together in vmapped groups, their fitness and their memory.

A member's run comes from `td3x.search.members.member_spec`. How a population trains: values in
`td3x.training.config.Hparams` (learning rates, gamma, tau, exploration noise, target noise, PER
exponents) are arrays, and so are the reward's shaping constants and the filter's cutoff when the
space searches them (`td3x.training.settings.VMAPPED`: each run's env parameters,
`td3x.sim.env.ArmReachEnv.params_with`, ride in ``Hparams.env``). Members that differ only in
those share one compiled program: their `Hparams` are stacked along a leading axis and the whole
group runs as ``jax.jit(jax.vmap(member))`` on one device, ``member`` being ``trainer.train``
followed by the fitness evaluation. Other ``train``, ``env`` and ``reward`` values are static
(shapes, scan lengths, the task's tolerances), so each distinct combination of them is its own
compiled group, trained after the previous one. Declare those as a few discrete ``choices``: a
continuous range would make nearly every member its own group and compile.

Fitness is measured on held-out problems, never on training return: each trained policy runs
deterministically (`Trainer.evaluate`, the trainer's own evaluation) on ``heldout.episodes`` fresh
episodes of the env rebuilt with another problem pool (``heldout.pool_seed``, distinct from the
training pool's seed), all members with the same episode key. Fitness is the pair (success rate,
-mean execution time of the successful episodes in s), compared lexicographically
(`td3x.search.genetic.fitness_order`). A member with no success has execution time +inf. This module
does not use `td3x.evaluation.problems` / `td3x.evaluation.scoring`.

Every member trains with the same seeds (``seeds_per_member`` keys from the base run's
``train.seed``: common random numbers), so a configuration's fitness is a deterministic function of
its values.

Before any training the bytes one member needs (its `TrainState`, exactly, from
``jax.eval_shape(trainer.init)``, plus the replay sampler's batch and scratch, evaluation env
states and network activations) are compared with the memory budget; a population that does not
fit is refused with the numbers and the largest population that fits.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from td3x.agent import replay
from td3x.files import as_lists, as_tuples
from td3x.search.members import group_members, member_spec, static_key
from td3x.search.space import HeldOut, SearchSpace, sample_member
from td3x.training import sharding
from td3x.training.config import (
    GIB,
    Hparams,
    TrainConfig,
    check_config,
    default_hparams,
    example_transition,
)
from td3x.training.loop import Trainer, make_train
from td3x.training.settings import RunSpec, build_env, field_default

# --- training a population ---

EnvBuilder = Callable[[RunSpec], Any]
"""Builds a run's (unbatched brax) env from its spec (`td3x.training.settings.build_env`)."""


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
    trainer: Trainer, heldout_trainer: Trainer, heldout_key: jax.Array
) -> Callable[[jax.Array, Hparams], MemberResult]:
    """One member's whole run and its fitness evaluation, as one pure function.

    Args:
        trainer: The group's trainer (training env).
        heldout_trainer: A trainer of the same networks on the held-out env, whose
            `Trainer.evaluate` (``eval_envs`` = held-out episodes) measures fitness.
        heldout_key: The held-out episode key (shared by all members).

    Returns:
        ``member(key, hparams) -> MemberResult``; ``jax.vmap`` it over keys and stacked hparams.
    """

    def member(key: jax.Array, hparams: Hparams) -> MemberResult:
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

    spec: RunSpec
    """The group's settings (its hyperparameters are the base run's)."""
    env: Any
    """The training env."""
    trainer: Trainer
    """The trainer on the training env."""
    heldout_trainer: Trainer
    """The trainer on the held-out env (only its `evaluate` is used)."""
    member: Callable[[jax.Array, Hparams], MemberResult]
    """`make_member_train` of the two trainers."""
    population: Callable[[jax.Array, Hparams], MemberResult]
    """``jax.jit(jax.vmap(member))``: keys (M, 2) and hparams stacked to (M,)."""
    member_bytes: int
    """`member_nbytes` of one member."""


def heldout_spec(spec: RunSpec, heldout: HeldOut) -> RunSpec:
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


class Groups:
    """The compiled groups of one sweep, each built once: its envs, trainers and population program.

    A sweep owns one (its groups live as long as it does); envs whose settings are equal are shared
    between groups. The ``vmapped`` env and reward settings (`td3x.search.members.vmapped_names`)
    are left out of the groups' keys and given to each run as env parameters instead.
    """

    def __init__(
        self,
        heldout: HeldOut,
        build_env: EnvBuilder = build_env,
        vmapped: frozenset[str] = frozenset(),
    ):
        """An empty cache.

        Args:
            heldout: The held-out settings every group measures fitness with.
            build_env: The env builder.
            vmapped: The `td3x.training.settings.VMAPPED` settings runs vary within a group.
        """
        self.heldout = heldout
        self.build_env = build_env
        self.vmapped = vmapped
        self._envs: dict[str, Any] = {}
        self._groups: dict[str, Group] = {}

    def env(self, spec: RunSpec) -> Any:
        """`build_env(spec)`, built once per distinct (scene, mode, env, reward)."""
        data = {"scene": spec.scene, "mode": spec.mode, "env": spec.env, "reward": spec.reward}
        key = json.dumps(as_lists(data), sort_keys=True)
        if key not in self._envs:
            env = {k: as_tuples(v) for k, v in spec.env.items()}
            self._envs[key] = self.build_env(dataclasses.replace(spec, env=env))
        return self._envs[key]

    def group_of(self, spec: RunSpec) -> Group:
        """The group a run trains in."""
        return self.group(static_key(spec, self.vmapped))

    def group(self, key: str) -> Group:
        """The group of a `static_key`: its envs, trainers and jitted population function."""
        if key not in self._groups:
            self._groups[key] = self._build(key)
        return self._groups[key]

    def _build(self, key: str) -> Group:
        spec = RunSpec.from_json(json.loads(key))
        env = self.env(spec)
        heldout_env = self.env(heldout_spec(spec, self.heldout))
        trainer = make_train(spec.train, env)
        heldout_config = dataclasses.replace(spec.train, eval_envs=self.heldout.episodes)
        heldout_trainer = make_train(heldout_config, heldout_env)
        member = make_member_train(
            trainer, heldout_trainer, jax.random.PRNGKey(self.heldout.key_seed)
        )
        hparams = default_hparams(**spec.hparams)
        return Group(
            spec=spec,
            env=env,
            trainer=trainer,
            heldout_trainer=heldout_trainer,
            member=member,
            population=jax.jit(jax.vmap(member)),
            member_bytes=member_nbytes(trainer, hparams, env.action_size, self.heldout.episodes),
        )


def run_hparams(spec: RunSpec, group: Group, vmapped: frozenset[str]) -> Hparams:
    """A run's hyperparameters, with its values of the ``vmapped`` settings as env parameters.

    Args:
        spec: The run.
        group: Its group (whose env turns the values into parameters).
        vmapped: The `td3x.training.settings.VMAPPED` settings the group varies per run.

    Returns:
        ``default_hparams(**spec.hparams)``, its ``env`` set when ``vmapped`` is not empty.
    """
    hparams = default_hparams(**spec.hparams)
    if not vmapped:
        return hparams
    fields = {name.partition(".")[2] for name in vmapped if name.startswith("reward.")}
    rewards = {f: spec.reward.get(f, field_default("reward", f)) for f in sorted(fields)}
    cutoff = None
    if "env.filter_cutoff_hz" in vmapped and group.env.config.filter_order > 0:
        cutoff = spec.env.get("filter_cutoff_hz", field_default("env", "filter_cutoff_hz"))
    return hparams.replace(env=group.env.params_with(rewards, cutoff))


def stack_hparams(runs: Sequence[Hparams]) -> Hparams:
    """Hyperparameters of several runs stacked along a new leading axis.

    Args:
        runs: Each run's `Hparams` (`run_hparams`).

    Returns:
        An `Hparams` whose leaves have shape (len(runs),).
    """
    return jax.tree.map(lambda *xs: jnp.stack(xs), *runs)


def member_keys(spec: RunSpec, seeds: int) -> list[jax.Array]:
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
    trainer: Trainer, hparams: Hparams, action_size: int, heldout_episodes: int
) -> int:
    """Estimated device bytes of one trained member (a population of M needs M times this).

    Counted: the whole `TrainState` (exact, ``jax.eval_shape(trainer.init)``: buffer, networks,
    targets, Adam moments, env states, normalizer), one sampled batch and the PER sampler's
    scratch (`td3x.agent.replay.check_buffer_fits`), the states of the training evaluation's and the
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
    item = example_transition(trainer.networks.obs_size, action_size)
    replay_bytes = replay.check_buffer_fits(
        cfg.buffer_capacity, cfg.batch_size, item, 2**62, cfg.prioritized and cfg.per_sum_tree
    )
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
        return int(budget_gb * GIB), f"--memory-budget-gb {budget_gb}"
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"]), f"{jax.devices()[0].device_kind} bytes_limit"
    gb = dict(space.base.get("train") or {}).get("memory_budget_gb", TrainConfig.memory_budget_gb)
    return int(gb * GIB), f"train.memory_budget_gb {gb}"


def shape_variants(
    space: SearchSpace, extra: Sequence[Mapping[str, Any]] = ()
) -> list[dict[str, Any]]:
    """Every combination of the ``train`` choices (the values that change array shapes).

    Args:
        space: The space.
        extra: Members whose ``train`` values join the choices (the base configuration, whose
            values may be off the list and are inherited by the GA's children).

    Returns:
        Partial members (values of the ``train.*`` dimensions only; one empty dict if none).
    """
    params = [p for p in space.params if p.section == "train"]
    axes = []
    for p in params:
        if p.choices is None:
            raise ValueError(
                f"space: {p.name} is compiled in (shapes, scan lengths): declare it as choices"
            )
        values = list(p.choices)
        for member in extra:
            value = as_tuples(member[p.name])
            if value not in values:
                values.append(value)
        axes.append(values)
    names = [p.name for p in params]
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*axes)]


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


def plan_memory(  # noqa: PLR0913
    space: SearchSpace,
    population: int,
    seeds: int,
    groups: Groups,
    budget_gb: float | None = None,
    extra: Sequence[Mapping[str, Any]] = (),
) -> MemoryPlan:
    """Checks that a population fits the device, for the largest of its shape variants.

    The worst case is the whole population in one group: every member in the same shapes.

    Args:
        space: The space.
        population: Members per generation P.
        seeds: Seeds per member.
        groups: The sweep's groups (the variants' groups are built there, for their sizes).
        budget_gb: Explicit budget in GiB, or None (see `memory_budget_bytes`).
        extra: Members whose ``train`` values count as further choices (`shape_variants`): the
            base configuration when the sweep measures it.

    Returns:
        The plan.

    Raises:
        ValueError: When P * seeds members do not fit; the message gives the bytes per member,
            the total, the budget and the largest population that fits.
    """
    budget, source = memory_budget_bytes(space, budget_gb)
    worst = 0
    reference = sample_member(space, np.random.default_rng(0))
    for variant in shape_variants(space, extra):
        spec = member_spec(space, {**reference, **variant})
        worst = max(worst, groups.group_of(spec).member_bytes)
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
            f"{replay.format_bytes(members * worst)} ({replay.format_bytes(worst)} each: training state, "
            f"replay batch and scratch, eval envs, activations), more than the budget "
            f"{replay.format_bytes(budget)} ({source}); the largest population that fits is "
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


FITNESS_METRICS: dict[str, tuple[str, str]] = {
    "executable": ("heldout/executable_rate", "heldout/executable_time_s"),
    "eq17": ("heldout/eq17_rate", "heldout/eq17_time_s"),
    "task": ("heldout/success_rate", "heldout/execution_time_s"),
}
"""`HeldOut.criterion` -> the held-out (success rate, execution time) metrics fitness reads."""


def _reduce_seeds(rows: Sequence[dict[str, float]], criterion: str) -> dict[str, Any]:
    """One member's record from its seeds: mean metrics; fitness from the held-out metrics."""
    metrics = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    rate, time_key = FITNESS_METRICS[criterion]
    success = [r[rate] for r in rows]
    times = [r[time_key] for r in rows if r[rate] > 0]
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
    specs: Sequence[RunSpec],
    groups: Groups,
    seeds: int = 1,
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
        groups: The sweep's groups (built here when new; fitness on their held-out problems).
        seeds: Seeds per member (metrics averaged over them).
        budget: (bytes, source) to check each group against, or None for no check.
        max_width: The largest vmapped batch (population * seeds), or None for no padding.
        mesh: Devices to split each group's runs over (`td3x.training.sharding.make_mesh`);
            None: one.

    Returns:
        One record per member, in order: ``success_rate``, ``execution_time_s`` (mean over
        seeds with a success; inf if none), ``fitness`` [success, -time], ``metrics`` (held-out
        and final training-evaluation metrics, seed means).

    Raises:
        ValueError: A group whose settings `td3x.training.config.check_config` refuses, or that
            exceeds the budget.
    """
    records: list[dict[str, Any] | None] = [None] * len(specs)
    for key, indices in group_members(specs, groups.vmapped).items():
        group = groups.group(key)
        values = [
            run_hparams(specs[i], group, groups.vmapped) for i in indices for _ in range(seeds)
        ]
        keys = [k for i in indices for k in member_keys(specs[i], seeds)]
        width = len(values) if max_width is None else batch_width(len(values), max_width)
        devices = 1 if mesh is None else mesh.devices.size
        width = -(-width // devices) * devices
        values += [values[0]] * (width - len(values))
        keys += [keys[0]] * (width - len(keys))
        hparams = stack_hparams(values)
        check_config(group.spec.train, hparams, group.env)
        per_device = group.member_bytes * width // devices
        if budget is not None and per_device > budget[0]:
            raise ValueError(
                f"a group of {width} runs needs {replay.format_bytes(per_device)} per device "
                f"({devices}), more than the budget {replay.format_bytes(budget[0])} ({budget[1]})"
            )
        keys = jnp.stack(keys)
        if mesh is not None:
            keys, hparams = sharding.shard_leading((keys, hparams), mesh)
        result = jax.device_get(group.population(keys, hparams))
        for n, i in enumerate(indices):
            rows = [_scalar_metrics(result, n * seeds + s) for s in range(seeds)]
            records[i] = _reduce_seeds(rows, groups.heldout.criterion)
    return records  # type: ignore[return-value]
