"""What the safety shield costs: env steps per second with and without it, in the same run.

Each measurement is one jitted rollout of random actions with auto-reset (`rollout.make_rollout`),
timed after a warm-up call that compiles it; the figure is the median over ``--repeats`` calls.
For every scene and batch size the env without the shield and with it (`EnvConfig.shield`) run
one after the other on the same machine and problems; each row also reports how often the shield
changed a step of the random policy and how many collisions ended an episode over all timed
rollouts (``fuzzed_env_steps`` steps: with the shield on, a fuzz of that many steps).

    python benchmarks/shield_throughput.py --scene shelf pillars --num-envs 8 64 256
    python benchmarks/shield_throughput.py --num-envs 4096 65536 --steps 100 --json out.json  # GPU
    python benchmarks/shield_throughput.py --smoke --json /tmp/shield.json  # CPU, ~1 min
    python benchmarks/shield_throughput.py --num-envs 256 --jerk 100  # the jerk-limited brake
    python benchmarks/shield_throughput.py --num-envs 256 --jerk 100 --slide  # and with the slide

With ``--slide`` a third configuration follows the two: the shield with its slide
(`EnvConfig.shield_slide`, at the default fractions), priced against the same env without the shield.
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import time

import jax
import numpy as np
from train_throughput import environment, write_rows

from td3x.evaluation import rollout
from td3x.sim import env as env_lib


def measure(
    scene: str,
    shield: bool,
    num_envs: int,
    steps: int,
    repeats: int,
    jerk: float = math.inf,
    slide: bool = False,
) -> dict:
    """Times one configuration; returns its row of the results table."""
    env = env_lib.make_env(
        scene, pool_size=1024, shield=shield, shield_slide=slide, max_joint_jerk=jerk
    )
    run = rollout.make_rollout(env, rollout.random_policy(env.action_size), num_envs, steps)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    jax.block_until_ready(run(key))
    compile_s = time.perf_counter() - t0
    times, collisions, rates = [], 0, []
    for i in range(repeats):
        t0 = time.perf_counter()
        _, metrics = jax.block_until_ready(run(jax.random.fold_in(key, i + 1)))
        times.append(time.perf_counter() - t0)
        done = np.asarray(metrics["done"]) > 0
        collisions += int(np.sum(np.asarray(metrics["collision"])[done]))
        rates.append(float(np.mean(metrics["shield_intervened"])))
    seconds = statistics.median(times)
    return {
        "scene": scene,
        "shield": shield,
        "shield_slide": slide,
        "max_joint_jerk": jerk,
        "num_envs": num_envs,
        "steps": steps,
        "compile_s": round(compile_s, 2),
        "median_s": round(seconds, 4),
        "env_steps_per_s": round(num_envs * steps / seconds, 1),
        "shield_rate": round(float(np.mean(rates)), 4),
        "fuzzed_env_steps": num_envs * steps * repeats,
        "collisions": collisions,
    }


def main(argv: list[str] | None = None) -> list[dict]:
    """CLI: prints the table, optionally writes the rows as JSON; returns the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", nargs="+", default=["shelf"])
    parser.add_argument("--num-envs", nargs="+", type=int, default=[8, 64, 256])
    parser.add_argument("--steps", type=int, default=50, help="control steps per timed rollout")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--jerk",
        type=float,
        default=math.inf,
        help="the env's jerk limit (EnvConfig.max_joint_jerk, rad/s^3; the shield's brake keeps it)",
    )
    parser.add_argument(
        "--slide",
        action="store_true",
        help="also time the shield with its slide (EnvConfig.shield_slide) after the two",
    )
    parser.add_argument("--smoke", action="store_true", help="one scene, 8 envs, 20 steps")
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args(argv)
    if args.smoke:
        args.scene, args.num_envs, args.steps, args.repeats = ["shelf"], [8], 20, 2
    rows = []
    header, _ = environment()
    print(f"{header}, {platform.node()}")
    slides = [False] + [True] * args.slide
    print(
        f"{'scene':8s} {'envs':>6s} {'shield':>12s} {'steps/s':>12s} {'cost':>6s} rate  collisions"
    )
    for scene in args.scene:
        for num_envs in args.num_envs:
            off = measure(scene, False, num_envs, args.steps, args.repeats, args.jerk)
            rows.append(off)
            write_rows(args.json, header, args, rows)  # after every row: a cut run keeps them
            print(
                f"{scene:8s} {num_envs:6d} {'off':>12s} {off['env_steps_per_s']:12,.0f} "
                f"{'':6s} {'':5s} {off['collisions']}"
            )
            for slide in slides:
                on = measure(scene, True, num_envs, args.steps, args.repeats, args.jerk, slide)
                rows.append(on)
                write_rows(args.json, header, args, rows)
                cost = off["env_steps_per_s"] / on["env_steps_per_s"]
                print(
                    f"{scene:8s} {num_envs:6d} {'on (slide)' if slide else 'on':>12s} "
                    f"{on['env_steps_per_s']:12,.0f} {cost:5.1f}x {on['shield_rate']:.3f} "
                    f"{on['collisions']}"
                )
    return rows


if __name__ == "__main__":
    main()
