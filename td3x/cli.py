"""The ``td3x`` command line."""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np

from td3x import env as env_lib
from td3x import rollout, scenes


def _demo(args: argparse.Namespace) -> int:
    """Random-policy rollout: prints what the env is and what it does."""
    t0 = time.perf_counter()
    env = env_lib.make_env(args.scene, mode=args.mode, pool_size=args.pool_size)
    scene, lim = env.scene, env.limits
    obstacles = scene.obstacles
    print(
        f"scene '{scene.name}' ({scene.path}), mode {args.mode}, built in {time.perf_counter() - t0:.1f} s"
    )
    print(
        f"  obstacles: {len(obstacles.box_pos)} boxes, {len(obstacles.sphere_pos)} spheres, "
        f"{len(obstacles.capsule_a)} capsules/cylinders, {len(obstacles.plane_point)} planes; "
        f"{len(scene.capsule_geoms)} arm capsules, {len(scene.self_pairs)} self-collision pairs"
    )
    print(
        f"  control period {env.dt} s, episode limit {env.max_steps} steps, problem pool {len(env.pool.start_q)}"
    )
    print(
        f"  joint limits (deg): {np.round(np.degrees(np.stack([lim.q_min, lim.q_max], 1)), 0).tolist()}"
    )
    print(
        f"  max velocity (rad/s) {np.asarray(lim.qd_max).tolist()}, acceleration {np.asarray(lim.qdd_max).tolist()}"
    )
    print(
        f"  observation {env.observation_size} floats (eq. 1), action {env.action_size} increments (eq. 2)"
    )
    run = rollout.make_rollout(
        env, rollout.random_policy(env.action_size), args.num_envs, args.steps
    )
    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    jax.block_until_ready(run(key))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _, metrics = jax.block_until_ready(run(jax.random.fold_in(key, 1)))
    run_s = time.perf_counter() - t0
    sps = args.num_envs * args.steps / run_s
    print(
        f"random policy, {args.num_envs} envs x {args.steps} steps: compile {compile_s:.1f} s, {sps:,.0f} env steps/s"
    )
    for name, value in rollout.episode_summary(metrics).items():
        print(f"  {name:16s} {value:12.4g}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``td3x`` subcommand."""
    parser = argparse.ArgumentParser(prog="td3x", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="roll out a random policy and print what the env does")
    demo.add_argument(
        "--scene", default="open", help=f"one of {scenes.list_scenes()} or an MJCF path"
    )
    demo.add_argument("--mode", default="kinematic", choices=env_lib.MODES)
    demo.add_argument("--num-envs", type=int, default=64, help="simulations stepped together")
    demo.add_argument("--steps", type=int, default=200, help="control steps per simulation")
    demo.add_argument("--pool-size", type=int, default=1024, help="(start, target) problems drawn")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``td3x`` command."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"td3x: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
