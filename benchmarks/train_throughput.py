r"""Training throughput: env steps/s and gradient updates/s of td3x's jitted epoch, and brax SAC.

For every combination of ``--num-envs``, ``--batch-sizes`` and ``--utd`` (TD3 updates per
vectorized env step), td3x's `Trainer.epoch` (the paper preset: PER, decaying noise) is jitted
with its state donated, lowered and compiled ahead of time (``compile_s``), run once to warm up,
then timed over ``--epochs`` calls; the row gives the median epoch's env steps/s and updates/s.
Memory: ``peak_bytes_in_use`` from ``device.memory_stats()`` (None where the backend keeps no
statistics, as on CPU; process-wide, so run one size per process for per-size peaks), the epoch's
XLA temporary bytes, and the state's bytes per replay transition and per env.

``--impls brax-sac`` runs brax's SAC (`td3x.baselines.brax_learners.train_sac`) on the same env with matched
settings: num_envs, batch size, gradient updates per env step, prefill, buffer capacity, hidden
widths (``--critic-hidden`` for both its networks) and as many env steps per brax epoch as a td3x
epoch. Its figure is the median of brax's own ``training/sps`` (env steps over the epoch's
seconds, evaluation excluded) over the epochs after the first (which compiles); ``compile_s`` is
estimated as the first epoch's seconds minus its steps at that rate.

    python benchmarks/train_throughput.py --smoke --json /tmp/train.json          # CPU, tiny
    python benchmarks/train_throughput.py --scene shelf --num-envs 1024 4096 --batch-sizes 8192 \\
        --utd 1 8 --impls td3x brax-sac --json results/train_gpu.json           # GPU
"""

from __future__ import annotations

import argparse
import itertools
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import jax
import mujoco

from td3x.baselines import brax_learners as brax_baselines
from td3x.files import strict_json
from td3x.training.config import check_config, default_hparams
from td3x.training.loop import make_train
from td3x.training.presets import PRESETS
from td3x.training.settings import RunSpec, build_env, resolve


def _bytes(tree: Any) -> int:
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))


def environment() -> tuple[str, str]:
    """What a benchmark prints above its table and writes with its rows, and the device's name.

    Returns:
      The versions and devices (``"jax ..., mujoco ..., python ..., device cpu:cpu x1"``), and
      the first device as each row names it (``"cpu:cpu"``).
    """
    device = jax.devices()[0]
    name = f"{device.platform}:{device.device_kind}"
    header = (
        f"jax {jax.__version__}, mujoco {mujoco.__version__}, python {platform.python_version()}, "
        f"device {name} x{jax.device_count()}"
    )
    return header, name


def write_rows(path: str | None, header: str, args: argparse.Namespace, rows: list) -> None:
    """Writes ``{"environment": header, "args": vars(args), "rows": rows}`` to ``path`` as JSON.

    Nothing where ``path`` is None. The scripts call it after every row where a run is long, so a
    run cut off keeps what finished. Infinities (``--jerk inf``) and NaN are written as null.
    """
    if path:
        data = {"environment": header, "args": vars(args), "rows": rows}
        Path(path).write_text(strict_json(data, default=str))


def peak_bytes() -> int | None:
    """``peak_bytes_in_use`` of the first device, None where the backend reports no statistics."""
    stats = jax.devices()[0].memory_stats()
    return None if not stats else int(stats.get("peak_bytes_in_use", 0)) or None


def make_spec(args: argparse.Namespace, num_envs: int, batch_size: int, utd: int) -> RunSpec:
    """The run settings of one measured size (paper preset plus the script's sizes)."""
    prefill = max(args.prefill, batch_size)
    return resolve(
        args.preset,
        scene=args.scene,
        train_overrides={
            "num_envs": num_envs,
            "batch_size": batch_size,
            "updates_per_step": utd,
            "steps_per_epoch": args.steps_per_epoch,
            "prefill_env_steps": prefill,
            "total_env_steps": prefill + num_envs * args.steps_per_epoch * (args.epochs + 2),
            "buffer_capacity": max(args.buffer_capacity, num_envs, batch_size),
            "actor_hidden": tuple(args.actor_hidden),
            "critic_hidden": tuple(args.critic_hidden),
            "memory_budget_gb": args.memory_budget_gb,
        },
        env_overrides={"pool_size": args.pool_size},
    )


def _row(spec: RunSpec, impl: str) -> dict[str, Any]:
    cfg = spec.train
    return {
        "impl": impl,
        "scene": spec.scene,
        "num_envs": cfg.num_envs,
        "batch_size": cfg.batch_size,
        "updates_per_step": cfg.updates_per_step,
        "steps_per_epoch": cfg.steps_per_epoch,
        "buffer_capacity": cfg.buffer_capacity,
        "actor_hidden": list(cfg.actor_hidden),
        "critic_hidden": list(cfg.critic_hidden),
    }


def measure_td3x(spec: RunSpec, epochs: int) -> dict[str, Any]:
    """Times td3x's jitted epoch at one size; returns its row."""
    env = build_env(spec)
    hparams = default_hparams(**spec.hparams)
    check_config(spec.train, hparams, env)
    trainer = make_train(spec.train, env)
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.PRNGKey(0), hparams))
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = jax.jit(trainer.epoch, donate_argnums=0).lower(state, hparams).compile()
    compile_s = time.perf_counter() - t0
    memory = compiled.memory_analysis()
    state_bytes = {"buffer": _bytes(state.buffer), "env": _bytes(state.env_state)}
    state, metrics = compiled(state, hparams)
    jax.block_until_ready((state, metrics))
    times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        state, metrics = compiled(state, hparams)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - t0)
    seconds = statistics.median(times)
    cfg = spec.train
    row = _row(spec, "td3x")
    row.update(
        init_s=round(init_s, 2),
        compile_s=round(compile_s, 2),
        median_epoch_s=round(seconds, 4),
        env_steps_per_s=round(cfg.num_envs * cfg.steps_per_epoch / seconds, 1),
        updates_per_s=round(cfg.updates_per_step * cfg.steps_per_epoch / seconds, 1),
        peak_bytes_in_use=peak_bytes(),
        epoch_temp_bytes=None if memory is None else int(memory.temp_size_in_bytes),
        buffer_bytes=state_bytes["buffer"],
        buffer_bytes_per_transition=round(state_bytes["buffer"] / cfg.buffer_capacity, 1),
        env_state_bytes_per_env=round(state_bytes["env"] / cfg.num_envs, 1),
    )
    return row


def measure_brax_sac(spec: RunSpec, epochs: int) -> dict[str, Any]:
    """Times brax's SAC with settings matched to one td3x size; returns its row."""
    env = build_env(spec)
    cfg = spec.train
    epoch_steps = cfg.num_envs * cfg.steps_per_epoch
    num_evals = epochs + 2  # the initial evaluation, one compiling epoch, `epochs` timed ones
    result = brax_baselines.train_sac(
        env,
        num_timesteps=cfg.prefill_env_steps + (num_evals - 1) * epoch_steps,
        num_envs=cfg.num_envs,
        batch_size=cfg.batch_size,
        grad_updates_per_step=cfg.updates_per_step,
        hidden_layer_sizes=cfg.critic_hidden,
        discounting=float(spec.hparams["gamma"]),
        tau=float(spec.hparams["tau"]),
        min_replay_size=cfg.prefill_env_steps,
        max_replay_size=cfg.buffer_capacity,
        num_evals=num_evals,
        num_eval_envs=16,
    )
    timed = [m for m in result.metrics if "training/sps" in m]
    steady = statistics.median(m["training/sps"] for m in timed[1:]) if len(timed) > 1 else None
    first = timed[0]["training/walltime"] if timed else None
    row = _row(spec, "brax-sac")
    row["actor_hidden"] = list(cfg.critic_hidden)
    row.update(
        init_s=None,
        compile_s=None if steady is None else round(first - epoch_steps / steady, 2),
        median_epoch_s=None if steady is None else round(epoch_steps / steady, 4),
        env_steps_per_s=None if steady is None else round(steady, 1),
        updates_per_s=None
        if steady is None
        else round(steady / cfg.num_envs * cfg.updates_per_step, 1),
        peak_bytes_in_use=peak_bytes(),
        epoch_temp_bytes=None,
        buffer_bytes=None,
        buffer_bytes_per_transition=None,
        env_state_bytes_per_env=None,
        wall_s=round(result.wall_time_s, 2),
    )
    return row


MEASURES = {"td3x": measure_td3x, "brax-sac": measure_brax_sac}


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """CLI: prints one line per measured size; returns (and with --json writes) the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="shelf")
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    parser.add_argument("--num-envs", nargs="+", type=int, default=[64, 256])
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[512])
    parser.add_argument("--utd", nargs="+", type=int, default=[1, 4], help="updates per env step")
    parser.add_argument("--steps-per-epoch", type=int, default=20)
    parser.add_argument("--epochs", type=int, default=3, help="timed epochs (after a warm-up)")
    parser.add_argument("--prefill", type=int, default=8192)
    parser.add_argument("--buffer-capacity", type=int, default=1_000_000)
    parser.add_argument("--actor-hidden", nargs="+", type=int, default=[256, 256])
    parser.add_argument("--critic-hidden", nargs="+", type=int, default=[256, 256])
    parser.add_argument("--pool-size", type=int, default=4096)
    parser.add_argument("--memory-budget-gb", type=float, default=40.0)
    parser.add_argument("--impls", nargs="+", default=["td3x"], choices=sorted(MEASURES))
    parser.add_argument("--smoke", action="store_true", help="tiny CPU sizes on the open scene")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    if args.smoke:
        args.scene, args.num_envs, args.batch_sizes, args.utd = "open", [4], [16], [1]
        args.steps_per_epoch, args.epochs, args.prefill, args.buffer_capacity = 2, 1, 16, 256
        args.actor_hidden, args.critic_hidden, args.pool_size = [16], [16], 64
    header, device = environment()
    print(header)
    rows = []
    for impl, n, batch, utd in itertools.product(
        args.impls, args.num_envs, args.batch_sizes, args.utd
    ):
        spec = make_spec(args, n, batch, utd)
        row = MEASURES[impl](spec, args.epochs)
        row["device"] = device
        rows.append(row)
        print(
            f"{impl:9s} envs {n:6d} batch {batch:6d} utd {utd:2d}  compile {row['compile_s']} s  "
            f"env steps/s {row['env_steps_per_s']}  updates/s {row['updates_per_s']}  "
            f"peak bytes {row['peak_bytes_in_use']}",
            flush=True,
        )
    write_rows(args.json, header, args, rows)
    return rows


if __name__ == "__main__":
    main()
