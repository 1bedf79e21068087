"""Env steps per second against the number of envs, kinematic and dynamic modes.

Each measurement is one jitted rollout (random actions, auto-reset, reward and distances included),
timed after a warm-up call that compiles it; the figure is the median over ``--repeats`` calls.

    python benchmarks/env_throughput.py --scene shelf --num-envs 1 8 64 256 1024
    python benchmarks/env_throughput.py --num-envs 1024 8192 65536 --steps 100 --json out.json  # GPU
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import jax
import mujoco

from td3x import env as env_lib
from td3x import rollout


def measure(scene: str, mode: str, num_envs: int, steps: int, repeats: int) -> dict:
    """Times one configuration; returns its row of the results table."""
    env = env_lib.make_env(scene, mode=mode, pool_size=1024)
    run = rollout.make_rollout(env, rollout.random_policy(env.action_size), num_envs, steps)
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
        "scene": scene,
        "mode": mode,
        "num_envs": num_envs,
        "steps": steps,
        "compile_s": round(compile_s, 2),
        "median_s": round(seconds, 4),
        "env_steps_per_s": round(num_envs * steps / seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="shelf")
    parser.add_argument("--modes", nargs="+", default=list(env_lib.MODES), choices=env_lib.MODES)
    parser.add_argument("--num-envs", nargs="+", type=int, default=[1, 8, 64, 256])
    parser.add_argument("--steps", type=int, default=50, help="control steps per timed rollout")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()
    device = jax.devices()[0]
    header = (
        f"jax {jax.__version__}, mujoco {mujoco.__version__}, python {platform.python_version()}, "
        f"device {device.platform}:{device.device_kind} x{jax.device_count()}"
    )
    print(header)
    print(f"{'mode':10s} {'envs':>7s} {'compile s':>10s} {'median s':>10s} {'env steps/s':>14s}")
    rows = []
    for mode in args.modes:
        for n in args.num_envs:
            row = measure(args.scene, mode, n, args.steps, args.repeats)
            rows.append(row)
            print(
                f"{mode:10s} {n:7d} {row['compile_s']:10.2f} {row['median_s']:10.4f} "
                f"{row['env_steps_per_s']:14,.0f}",
                flush=True,
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"environment": header, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
