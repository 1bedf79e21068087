r"""td3x's epoch phase by phase (env, insert, sample, update) and whole, with compile/donation checks.

One run's settings come from ``--config`` (a ``td3x train --config`` file; default the shelf GPU
recipe, ``experiments/configs/shelf_gpu.yaml``); ``--num-envs``, ``--batch-sizes``, ``--utd``
(lists: one row per combination) and the other flags override it. After `Trainer.init` (the
prefill), each phase is jitted on its own as a ``lax.scan`` as long as the epoch's (so per-call
overhead is amortized as in the epoch), its carry donated, and called once to compile; then
``--repeats`` rounds call every phase and the epoch once each, in turn (so a change of load on a
shared machine hits them alike), and each figure is the median over the rounds:

(a) env: the acting policy forward + exploration noise + the vectorized ``env.step`` (auto-reset
    included) over num_envs, once per vectorized step;
(b) insert: `replay.insert` of num_envs rows, once per vectorized step;
(c) sample: a (PER or uniform) batch + `replay.update_priorities`, updates_per_step times per
    vectorized step;
(d) update: one `td3.update` (a critic step; the actor and targets every policy_delay-th call)
    on a fixed batch, updates_per_step times per vectorized step;
(e) epoch: the whole `Trainer.epoch`, jitted with its state donated.

Each phase is printed as ms per vectorized step and as its share of the epoch; the phases' sum
against the epoch shows what the epoch adds (batch normalization, the normalizer update,
bookkeeping) or saves by fusing them into one program. Checks: (f) compilations and traces during
the epoch calls after the first (3 calls at least; expect 0); (g) donation: after the first donated
epoch call the input state's largest buffer (the replay storage) must be deleted, and how many of
its leaves are; (h) float64 / int64 leaves of the train state, and equations with a 64-bit output
or a host callback in the epoch's jaxpr; (i) ``--trace DIR`` wraps the timed rounds (the phases'
and the epoch's calls, each program under its own name) in ``jax.profiler.trace`` (TensorBoard's
profile plugin or Perfetto). ``--kinematics tree mjx`` profiles both `EnvConfig.kinematics`
paths in one process, a row each; ``--replay cdf tree`` and ``--matmul-dtype float32 bfloat16``
do the same for the PER sampler (`TrainConfig.per_sum_tree`) and the matmul precision.

    python benchmarks/profile_epoch.py --smoke --json /tmp/profile.json                 # CPU, tiny
    python benchmarks/profile_epoch.py --num-envs 64 --batch-sizes 256 --utd 1 8 \\
        --buffer-capacity 100000 --prefill 4096 --pool-size 1024 --kinematics tree mjx \\
        --json /tmp/profile_cpu.json                                                    # CPU
    python3 benchmarks/profile_epoch.py --config experiments/configs/shelf_gpu.yaml --utd 1 8 \\
        --kinematics tree mjx --json results/profile_gpu.json --trace /tmp/profile_trace  # GPU
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from train_throughput import environment, peak_bytes, write_rows

from td3x.agent import noise, replay, td3
from td3x.agent.networks import normalize
from td3x.sim.wrappers import AutoResetWrapper, brax_training
from td3x.training.config import MATMUL_DTYPES, Hparams, check_config, default_hparams
from td3x.training.loop import Trainer, TrainState, make_train
from td3x.training.settings import RunSpec, build_env, read_config_file, resolve_settings

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "shelf_gpu.yaml"
PHASES = ("env", "insert", "sample", "update")
_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
_TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
_WIDE_DTYPES = ("float64", "int64", "uint64", "complex128")


# --- settings ---


def load_settings(path: str | None) -> dict[str, Any]:
    """A ``td3x train --config`` file as a mapping; the shelf GPU recipe if None."""
    return read_config_file(path or DEFAULT_CONFIG)


def make_spec(  # noqa: PLR0913
    settings: dict[str, Any],
    args: argparse.Namespace,
    num_envs: int,
    batch: int,
    utd: int,
    kinematics: str | None,
    per_sum_tree: bool | None = None,
    matmul_dtype: str | None = None,
) -> RunSpec:
    """The config file's run with the script's sizes (flags that are None keep the file's)."""
    spec = resolve_settings(settings)
    given = {
        "num_envs": num_envs,
        "batch_size": batch,
        "updates_per_step": utd,
        "steps_per_epoch": args.steps_per_epoch,
        "buffer_capacity": args.buffer_capacity,
        "prefill_env_steps": args.prefill,
        "actor_hidden": None if args.actor_hidden is None else tuple(args.actor_hidden),
        "critic_hidden": None if args.critic_hidden is None else tuple(args.critic_hidden),
        "per_sum_tree": per_sum_tree,
        "matmul_dtype": matmul_dtype,
    }
    cfg = dataclasses.replace(spec.train, **{k: v for k, v in given.items() if v is not None})
    cfg = dataclasses.replace(
        cfg,
        prefill_env_steps=max(cfg.prefill_env_steps, cfg.batch_size),
        buffer_capacity=max(cfg.buffer_capacity, cfg.num_envs, cfg.batch_size),
    )
    per_epoch = cfg.num_envs * cfg.steps_per_epoch
    cfg = dataclasses.replace(
        cfg,
        total_env_steps=max(cfg.total_env_steps, cfg.prefill_env_steps + 8 * per_epoch),
    )
    env = dict(spec.env)
    if args.pool_size is not None:
        env["pool_size"] = args.pool_size
    if kinematics is not None:
        env["kinematics"] = kinematics
    scene, mode = args.scene or spec.scene, args.mode or spec.mode
    return dataclasses.replace(spec, scene=scene, mode=mode, train=cfg, env=env)


# --- timing ---


def _copy(tree: Any) -> Any:
    """A fresh copy of every leaf (phases donate their input; the epoch needs the original)."""
    return jax.tree.map(jnp.copy, tree)


def phase_functions(
    trainer: Trainer, env: Any, hparams: Hparams
) -> dict[str, Callable[[Any], Any]]:
    """Each phase as ``carry -> carry``: a scan as long as the epoch's, jitted, carry donated."""
    cfg, networks = trainer.config, trainer.networks
    venv = AutoResetWrapper(brax_training.VmapWrapper(env))
    steps, updates = cfg.steps_per_epoch, cfg.steps_per_epoch * cfg.updates_per_step
    beta = hparams.per_beta0

    def obs_in(normalizer, obs):
        return normalize(normalizer, obs) if cfg.normalize_obs else obs

    def env_phase(carry):
        def body(c, _):
            env_state, key, actor, normalizer = c
            key, k_act = jax.random.split(key)
            mean = networks.policy(actor, obs_in(normalizer, env_state.obs))
            action = noise.exploration_action(k_act, mean, hparams.noise_start)
            return (venv.step(env_state, action), key, actor, normalizer), None

        return jax.lax.scan(body, carry, None, length=steps)[0]

    def insert_phase(carry):
        buffer, rows = carry
        valid = jnp.ones((cfg.num_envs,), bool)

        def body(b, _):
            return replay.insert(b, rows, valid), None

        return jax.lax.scan(body, buffer, None, length=steps)[0], rows

    def sample_phase(carry):
        def body(c, _):
            buffer, key = c
            key, k_sample, k_td = jax.random.split(key, 3)
            s = replay.sample(
                buffer, k_sample, cfg.batch_size, cfg.prioritized, hparams.per_alpha, beta
            )
            # A stand-in TD error that reads every gathered leaf (or XLA would drop the gather).
            leaves = jax.tree.leaves(s.items)
            read = sum(jnp.sum(x.reshape(cfg.batch_size, -1), axis=1) for x in leaves)
            td = jnp.abs(jax.random.normal(k_td, (cfg.batch_size,))) + 1e-6 * jnp.abs(read)
            if cfg.prioritized:
                buffer = replay.update_priorities(buffer, s.indices, td * s.weights, 1e-6)
            else:
                buffer = buffer.replace(max_priority=buffer.max_priority + 0.0 * jnp.sum(td))
            return (buffer, key), None

        return jax.lax.scan(body, carry, None, length=updates)[0]

    def update_phase(carry):
        def body(c, key):
            agent, batch, weights, total = c
            agent, _, td_error = td3.update(
                networks, hparams.td3, agent, batch, weights, key, cfg.policy_delay
            )
            return (agent, batch, weights, total + jnp.sum(td_error)), None

        keys = jax.random.split(jax.random.PRNGKey(2), updates)
        return jax.lax.scan(body, carry, keys)[0]

    fns = {
        "env": env_phase,
        "insert": insert_phase,
        "sample": sample_phase,
        "update": update_phase,
    }
    return {k: jax.jit(f, donate_argnums=0) for k, f in fns.items()}


def phase_inputs(trainer: Trainer, state: TrainState) -> dict[str, Any]:
    """Each phase's carry, copied from the prefilled train state."""
    cfg = trainer.config
    norm = state.normalizer
    key = jax.random.PRNGKey(1)
    rows = jax.tree.map(lambda x: x[: cfg.num_envs], state.buffer.data)
    batch = replay.sample(state.buffer, key, cfg.batch_size, False, 0.0, 0.0).items
    if cfg.normalize_obs:
        batch = batch.replace(
            obs=normalize(norm, batch.obs), next_obs=normalize(norm, batch.next_obs)
        )
    weights = jnp.ones((cfg.batch_size,), jnp.float32)
    return {
        "env": (state.env_state, key, state.agent.actor_params, norm),
        "insert": (state.buffer, rows),
        "sample": (state.buffer, key),
        "update": (state.agent, batch, weights, jnp.zeros((), jnp.float32)),
    }


# --- checks ---


@contextlib.contextmanager
def counting_compiles() -> Iterator[dict[str, int]]:
    """Counts XLA compilations and jaxpr traces (jax.monitoring events) inside the block."""
    counts = {"compiles": 0, "traces": 0}

    def listener(event: str, duration: float, **kwargs: Any) -> None:
        del duration, kwargs
        if event == _COMPILE_EVENT:
            counts["compiles"] += 1
        elif event == _TRACE_EVENT:
            counts["traces"] += 1

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield counts
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def wide_state_leaves(state: Any) -> list[str]:
    """Paths and dtypes of the 64-bit leaves of a pytree."""
    found = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        if str(getattr(leaf, "dtype", "")) in _WIDE_DTYPES:
            found.append(f"{jax.tree_util.keystr(path)}: {leaf.dtype}")
    return found


def _sub_jaxprs(value: Any) -> Iterator[Any]:
    items = value if isinstance(value, list | tuple) else [value]
    for item in items:
        if isinstance(item, jax.extend.core.ClosedJaxpr):
            yield item.jaxpr
        elif isinstance(item, jax.extend.core.Jaxpr):
            yield item


def jaxpr_dtype_counts(jaxpr: Any) -> dict[str, int]:
    """Equations (nested jaxprs included): in total, by 64-bit output dtype, host callbacks."""
    counts = {"eqns": 0, "callbacks": 0, **{d: 0 for d in _WIDE_DTYPES}}
    stack = [jaxpr]
    while stack:
        current = stack.pop()
        for eqn in current.eqns:
            counts["eqns"] += 1
            counts["callbacks"] += "callback" in eqn.primitive.name
            dtypes = {str(getattr(v.aval, "dtype", "")) for v in eqn.outvars}
            for d in dtypes & set(_WIDE_DTYPES):
                counts[d] += 1
            for value in eqn.params.values():
                stack.extend(_sub_jaxprs(value))
    return counts


def _largest_leaf(tree: Any) -> tuple[str, jax.Array]:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    path, leaf = max(leaves, key=lambda item: item[1].size * item[1].dtype.itemsize)
    return jax.tree_util.keystr(path), leaf


# --- one size ---


def _spec_row(spec: RunSpec) -> dict[str, Any]:
    cfg = spec.train
    return {
        "impl": "td3x",
        "scene": spec.scene,
        "mode": spec.mode,
        "num_envs": cfg.num_envs,
        "batch_size": cfg.batch_size,
        "updates_per_step": cfg.updates_per_step,
        "steps_per_epoch": cfg.steps_per_epoch,
        "buffer_capacity": cfg.buffer_capacity,
        "prioritized": cfg.prioritized,
        "policy_delay": cfg.policy_delay,
        "per_sum_tree": cfg.per_sum_tree,
        "matmul_dtype": cfg.matmul_dtype,
        "actor_hidden": list(cfg.actor_hidden),
        "critic_hidden": list(cfg.critic_hidden),
        "pool_size": spec.env.get("pool_size"),
    }


def _kinematics_used(env: Any) -> str | None:
    """Which forward kinematics the env's step runs ("tree" or "mjx"; None for other envs)."""
    if not hasattr(env, "config") or not hasattr(env.config, "kinematics"):
        return None
    if env.config.mode == "dynamic":
        return env.config.kinematics
    return "tree" if env.kinematics.tree is not None else "mjx"


def profile(spec: RunSpec, repeats: int, trace_dir: str | None, env: Any = None) -> dict[str, Any]:
    """Times the phases and the epoch at one size and runs the checks; returns its row.

    Every phase and the epoch is compiled and called once first; then ``repeats`` rounds call
    each phase and the epoch once in turn, so a change of load on a shared machine hits them
    alike; each figure is the median over the rounds.
    """
    env = env if env is not None else build_env(spec)
    hparams = default_hparams(**spec.hparams)
    check_config(spec.train, hparams, env)
    trainer = make_train(spec.train, env)
    cfg = trainer.config
    steps = cfg.steps_per_epoch
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.PRNGKey(0), hparams))
    row = _spec_row(spec)
    row.update(kinematics=_kinematics_used(env), init_s=round(time.perf_counter() - t0, 2))

    # (a)-(d): each phase on its own, on copies of the prefilled state; compiled by a first call.
    fns, carries = phase_functions(trainer, env, hparams), phase_inputs(trainer, state)
    for name in PHASES:
        t0 = time.perf_counter()
        carries[name] = jax.block_until_ready(fns[name](_copy(carries[name])))
        row[f"{name}_compile_s"] = round(time.perf_counter() - t0, 2)

    # (h) dtypes, before the state is donated; the epoch's first call reuses this trace.
    epoch = jax.jit(trainer.epoch, donate_argnums=0)
    counts = jaxpr_dtype_counts(epoch.trace(state, hparams).jaxpr.jaxpr)
    row.update(
        state_64bit_leaves=wide_state_leaves(state),
        epoch_jaxpr_eqns=counts["eqns"],
        epoch_jaxpr_f64_eqns=counts["float64"] + counts["complex128"],
        epoch_jaxpr_i64_eqns=counts["int64"] + counts["uint64"],
        epoch_jaxpr_host_callbacks=counts["callbacks"],
    )

    # (e) the epoch's first call, (g) donation of its input.
    largest_path, largest = _largest_leaf(state)
    inputs_leaves = jax.tree.leaves(state)
    t0 = time.perf_counter()
    state, metrics = jax.block_until_ready(epoch(state, hparams))
    row["epoch_compile_s"] = round(time.perf_counter() - t0, 2)
    row["donated_largest_leaf"] = largest_path
    row["donated"] = bool(largest.is_deleted())
    row["donated_leaves"] = f"{sum(x.is_deleted() for x in inputs_leaves)}/{len(inputs_leaves)}"
    del largest, inputs_leaves

    # Timed rounds; (f) compilations and traces during the epoch calls after the first.
    times: dict[str, list[float]] = {name: [] for name in (*PHASES, "epoch")}
    epoch_events = {"compiles": 0, "traces": 0}
    tracing = jax.profiler.trace(trace_dir) if trace_dir else contextlib.nullcontext()
    with counting_compiles() as events, tracing:
        for _ in range(max(2, repeats)):
            for name in PHASES:
                t0 = time.perf_counter()
                carries[name] = jax.block_until_ready(fns[name](carries[name]))
                times[name].append(time.perf_counter() - t0)
            before = dict(events)
            t0 = time.perf_counter()
            state, metrics = jax.block_until_ready(epoch(state, hparams))
            times["epoch"].append(time.perf_counter() - t0)
            for k in epoch_events:
                epoch_events[k] += events[k] - before[k]
    del carries
    per_step = {k: 1e3 * statistics.median(v) / steps for k, v in times.items()}
    per_call = {"env": 1, "insert": 1, "sample": cfg.updates_per_step}
    per_call["update"] = cfg.updates_per_step
    epoch_ms = per_step["epoch"]
    for name in PHASES:
        row[f"{name}_ms_per_step"] = round(per_step[name], 4)
        row[f"{name}_ms_per_call"] = round(per_step[name] / per_call[name], 4)
        row[f"{name}_share"] = round(per_step[name] / epoch_ms, 4)
    row.update(
        phases_sum_share=round(sum(per_step[name] for name in PHASES) / epoch_ms, 4),
        epoch_ms_per_step=round(epoch_ms, 4),
        env_steps_per_s=round(cfg.num_envs / epoch_ms * 1e3, 1),
        updates_per_s=round(cfg.updates_per_step / epoch_ms * 1e3, 1),
        recompiles=epoch_events["compiles"],
        retraces=epoch_events["traces"],
        epoch_cache_size=epoch._cache_size(),
        epoch_calls_checked=len(times["epoch"]),
        peak_bytes_in_use=peak_bytes(),
        final_buffer_size=int(state.buffer.size),
        finite_metrics=bool(all(np.isfinite(np.asarray(v)) for v in metrics.values())),
    )
    return row


def print_row(row: dict[str, Any]) -> None:
    """The row as a small table: ms per vectorized step and share of the epoch per phase."""
    print(
        f"{row['scene']} ({row['mode']}, {row['kinematics']} kinematics) envs {row['num_envs']} batch {row['batch_size']} utd "
        f"{row['updates_per_step']} capacity {row['buffer_capacity']} critic "
        f"{row['critic_hidden']} PER {'sum tree' if row['per_sum_tree'] else 'CDF'} matmul "
        f"{row['matmul_dtype']} (epoch compile {row['epoch_compile_s']} s)"
    )
    print(f"  {'phase':8s} {'ms/step':>10s} {'ms/call':>10s} {'share':>7s}")
    for name in PHASES:
        print(
            f"  {name:8s} {row[f'{name}_ms_per_step']:10.3f} {row[f'{name}_ms_per_call']:10.3f} "
            f"{100 * row[f'{name}_share']:6.1f}%"
        )
    print(
        f"  {'sum':8s} {sum(row[f'{n}_ms_per_step'] for n in PHASES):10.3f} {'':10s} "
        f"{100 * row['phases_sum_share']:6.1f}%"
    )
    print(f"  {'epoch':8s} {row['epoch_ms_per_step']:10.3f} {'':10s} {100.0:6.1f}%")
    print(
        f"  env steps/s {row['env_steps_per_s']:,.0f}  updates/s {row['updates_per_s']:,.0f}  "
        f"recompiles {row['recompiles']} (traces {row['retraces']}, cache {row['epoch_cache_size']})"
        f"  donated {row['donated']} ({row['donated_leaves']} leaves)  64-bit: state "
        f"{len(row['state_64bit_leaves'])}, jaxpr f64 {row['epoch_jaxpr_f64_eqns']} i64 "
        f"{row['epoch_jaxpr_i64_eqns']} of {row['epoch_jaxpr_eqns']} eqns, host callbacks "
        f"{row['epoch_jaxpr_host_callbacks']}",
        flush=True,
    )


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """CLI: prints one table per size; returns (and with --json writes) the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--config", help=f"a td3x train config file (default {DEFAULT_CONFIG.name})"
    )
    parser.add_argument("--scene", help="override the config's scene")
    parser.add_argument("--mode", choices=("kinematic", "dynamic"), help="override its mode")
    parser.add_argument("--num-envs", nargs="+", type=int)
    parser.add_argument("--batch-sizes", nargs="+", type=int)
    parser.add_argument("--utd", nargs="+", type=int, help="updates per vectorized env step")
    parser.add_argument("--steps-per-epoch", type=int, default=20)
    parser.add_argument("--buffer-capacity", type=int)
    parser.add_argument("--prefill", type=int, help="prefill transitions")
    parser.add_argument("--actor-hidden", nargs="+", type=int)
    parser.add_argument("--critic-hidden", nargs="+", type=int)
    parser.add_argument("--pool-size", type=int)
    parser.add_argument(
        "--kinematics",
        nargs="+",
        choices=("tree", "mjx"),
        help="EnvConfig.kinematics to profile, one row each (default: the config's)",
    )
    parser.add_argument(
        "--replay",
        nargs="+",
        choices=("cdf", "tree"),
        help="PER sampler to profile, one row each: the O(capacity) CDF or the sum tree "
        "(TrainConfig.per_sum_tree; default: the config's)",
    )
    parser.add_argument(
        "--matmul-dtype",
        nargs="+",
        choices=MATMUL_DTYPES,
        help="TrainConfig.matmul_dtype to profile, one row each (default: the config's)",
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds (median)")
    parser.add_argument("--trace", help="write a jax.profiler trace of the timed epochs here")
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes on the open scene")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    if args.smoke:
        args.scene, args.num_envs, args.batch_sizes, args.utd = "open", [4], [16], [2]
        args.steps_per_epoch, args.buffer_capacity, args.prefill, args.repeats = 2, 256, 16, 2
        args.actor_hidden, args.critic_hidden, args.pool_size = [16], [16], 64
    settings = load_settings(args.config)
    base = resolve_settings(settings).train
    header, device = environment()
    print(header)
    rows = []
    sizes = itertools.product(
        args.num_envs or [base.num_envs],
        args.batch_sizes or [base.batch_size],
        args.utd or [base.updates_per_step],
        [None] if args.replay is None else [r == "tree" for r in args.replay],
        args.matmul_dtype or [None],
        args.kinematics or [None],  # innermost: the variants of one size run back to back
    )
    envs: dict[str, Any] = {}  # the env does not depend on the sizes: one per env setting
    for n, batch, utd, tree, dtype, kinematics in sizes:
        spec = make_spec(settings, args, n, batch, utd, kinematics, tree, dtype)
        key = json.dumps([spec.scene, spec.mode, dict(spec.env)], sort_keys=True, default=str)
        if key not in envs:
            envs[key] = build_env(spec)
        row = profile(spec, args.repeats, args.trace, envs[key])
        row["device"] = device
        rows.append(row)
        print_row(row)
    write_rows(args.json, header, args, rows)
    return rows


if __name__ == "__main__":
    main()
