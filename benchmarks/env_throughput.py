"""Env steps per second against the number of envs, kinematic and dynamic modes, and natively.

Each td3x measurement is one jitted rollout (random actions, auto-reset, reward and distances
included), timed after a warm-up call that compiles it; the figure is the median over ``--repeats``
calls. ``--native mujoco pybullet`` also times, in the same run and on the same machine, what users
would pick instead: one native MuJoCo or PyBullet simulation per process doing the same job as a
kinematic td3x step on the same scene and problems (`native_baselines.py`), with one process and
with ``--native-workers`` processes at once. Rows carry ``impl`` ("td3x", "native-mujoco",
"native-pybullet").

    python benchmarks/env_throughput.py --scene shelf --num-envs 1 8 64 256 1024
    python benchmarks/env_throughput.py --modes kinematic --native mujoco pybullet --native-workers 1 2
    python benchmarks/env_throughput.py --num-envs 1024 8192 65536 --steps 100 --json out.json  # GPU
    python benchmarks/env_throughput.py --modes dynamic --num-envs 8192 --auto-reset on off  # its cost
    python benchmarks/env_throughput.py --scene open --modes kinematic --servo off proportional \
        time_optimal clear_way  # the fine positioning's cost per step
    python benchmarks/env_throughput.py --modes kinematic --num-envs 1024 --jerk inf 100 \
        --repeats 10  # the jerk limit's cost per step (its position brakes included)
    python benchmarks/env_throughput.py --smoke --json /tmp/env.json  # CPU, seconds
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import mujoco
import native_baselines

from td3x.evaluation import rollout
from td3x.files import strict_json
from td3x.sim import env as env_lib
from td3x.sim import env_config
from td3x.sim.kinematics import KINEMATICS

SERVOS: dict[str, dict | None] = {
    "off": None,
    "proportional": {},
    "time_optimal": {"law": "time_optimal"},
    "clear_way": {"law": "time_optimal", "clear_path_nodes": 16, "ik_iterations": 12},
}
"""The fine positioning (`EnvConfig.servo`) each ``--servo`` name times; its law runs every step."""


def measure(  # noqa: PLR0913
    scene: str,
    mode: str,
    num_envs: int,
    steps: int,
    repeats: int,
    kinematics: str = "tree",
    physics: str = "auto",
    auto_reset: bool = True,
    servo: str = "off",
    jerk: float = math.inf,
) -> dict:
    """Times one configuration; returns its row of the results table."""
    env = env_lib.make_env(
        scene,
        mode=mode,
        pool_size=1024,
        kinematics=kinematics,
        physics=physics,
        servo=SERVOS[servo] if SERVOS[servo] is not None else False,
        max_joint_jerk=jerk,
    )
    policy = rollout.random_policy(env.action_size)
    run = rollout.make_rollout(env, policy, num_envs, steps, auto_reset)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    jax.block_until_ready(run(key))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(jax.random.fold_in(key, i + 1)))
        times.append(time.perf_counter() - t0)
    seconds = statistics.median(times)
    return {
        "impl": "td3x",
        "scene": scene,
        "mode": mode,
        "kinematics": kinematics,
        "physics": env.physics,
        "auto_reset": auto_reset,
        "servo": servo,
        "max_joint_jerk": jerk,
        "num_envs": num_envs,
        "steps": steps,
        "compile_s": round(compile_s, 2),
        "median_s": round(seconds, 4),
        "env_steps_per_s": round(num_envs * steps / seconds, 1),
    }


def main(argv: list[str] | None = None) -> list[dict]:
    """CLI: prints the table, optionally writes the rows as JSON; returns the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="shelf")
    parser.add_argument(
        "--modes", nargs="+", default=list(env_config.MODES), choices=env_config.MODES
    )
    parser.add_argument("--num-envs", nargs="+", type=int, default=[1, 8, 64, 256])
    parser.add_argument("--steps", type=int, default=50, help="control steps per timed rollout")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--kinematics",
        nargs="+",
        default=["tree"],
        choices=KINEMATICS,
        help="forward kinematics paths to time side by side (EnvConfig.kinematics)",
    )
    parser.add_argument(
        "--physics",
        nargs="+",
        default=["auto"],
        choices=env_config.PHYSICS,
        help="dynamic mode's MJX implementations to time side by side (EnvConfig.physics)",
    )
    parser.add_argument(
        "--auto-reset",
        nargs="+",
        default=["on"],
        choices=["on", "off"],
        help="time with the auto-reset (on) and, side by side, without it (off: what it costs)",
    )
    parser.add_argument(
        "--servo",
        nargs="+",
        default=["off"],
        choices=list(SERVOS),
        help="time with these fine-positioning settings side by side (SERVOS; off: none)",
    )
    parser.add_argument(
        "--jerk",
        nargs="+",
        type=float,
        default=[math.inf],
        help="time with these jerk limits side by side (EnvConfig.max_joint_jerk, rad/s^3; inf: none)",
    )
    parser.add_argument(
        "--native",
        nargs="*",
        default=[],
        choices=native_baselines.BACKENDS,
        help="also time these native simulators doing the same job (kinematic)",
    )
    parser.add_argument(
        "--native-workers",
        nargs="+",
        type=int,
        default=[1, os.cpu_count() or 1],
        help="processes for the native baselines (one simulation each)",
    )
    parser.add_argument("--native-steps", type=int, default=20_000, help="env steps per worker")
    parser.add_argument(
        "--native-timeout-s",
        type=float,
        default=300.0,
        help="a native row whose workers take longer than this (start-up included) is skipped",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny CPU run: open scene, kinematic, 4 envs x 5 steps, natives 200 steps x 1 worker",
    )
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args(argv)
    if args.smoke:
        args.scene, args.modes, args.num_envs, args.steps, args.repeats = (
            "open",
            ["kinematic"],
            [4],
            5,
            1,
        )
        args.native_steps, args.native_workers = 200, [1]
    device = jax.devices()[0]
    native = native_baselines.versions()
    header = (
        f"jax {jax.__version__}, mujoco {mujoco.__version__}, pybullet {native['pybullet']}, "
        f"python {platform.python_version()}, device {device.platform}:{device.device_kind} "
        f"x{jax.device_count()}, cpus {os.cpu_count()}"
    )
    print(header)
    print(
        f"{'impl':22s} {'mode':10s} {'envs':>7s} {'compile s':>10s} {'median s':>10s} {'env steps/s':>14s}"
    )
    rows = []
    for mode in args.modes:
        physics_impls = args.physics if mode == "dynamic" else ["auto"]
        for n in args.num_envs:
            for kinematics in args.kinematics:
                for physics, reset, servo, jerk in itertools.product(
                    physics_impls, args.auto_reset, args.servo, args.jerk
                ):
                    row = measure(
                        args.scene,
                        mode,
                        n,
                        args.steps,
                        args.repeats,
                        kinematics,
                        physics,
                        reset == "on",
                        servo,
                        jerk,
                    )
                    rows.append(row)
                    write(args.json, header, rows)
                    impl = "td3x-" + kinematics + (f"-{row['physics']}" if row["physics"] else "")
                    impl += "" if row["auto_reset"] else "-noreset"
                    impl += "" if servo == "off" else f"-{servo}"
                    impl += "" if jerk == math.inf else f"-jerk{jerk:g}"
                    print(
                        f"{impl:22s} {mode:10s} {n:7d} {row['compile_s']:10.2f} "
                        f"{row['median_s']:10.4f} {row['env_steps_per_s']:14,.0f}",
                        flush=True,
                    )
    if args.native:
        pool = 64 if args.smoke else 1024
        task = native_baselines.task_from_env(
            env_lib.make_env(args.scene, pool_size=pool), args.scene
        )
        for backend in args.native:
            if not native_baselines.available(backend):
                print(f"{backend} is not installed: skipped")
                continue
            for workers in args.native_workers:
                try:
                    row = native_baselines.measure(
                        task, backend, args.native_steps, workers, args.native_timeout_s
                    )
                except RuntimeError as err:  # a broken backend costs its row, not the run's
                    print(f"{backend} with {workers} workers failed: {err}", flush=True)
                    continue
                rows.append(row)
                write(args.json, header, rows)
                print(
                    f"{row['impl']:22s} {'kinematic':10s} {workers:7d} {'-':>10s} "
                    f"{row['median_s']:10.4f} {row['env_steps_per_s']:14,.0f}",
                    flush=True,
                )
    return rows


def write(path: str | None, header: str, rows: list[dict]) -> None:
    """Writes ``{"environment": header, "rows": rows}`` to ``path``; nothing where it is None.

    Called after every row, so a run cut off keeps what finished. Infinities (``--jerk inf``) are
    written as null.
    """
    if path:
        Path(path).write_text(strict_json({"environment": header, "rows": rows}))


if __name__ == "__main__":
    main()
