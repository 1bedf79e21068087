"""The ``td3x`` command line: ``train``, ``eval``, ``demo`` and ``sweep``.

``td3x train`` takes every setting of a run as a flag (`td3x.training.flags`). Settings resolve
as: defaults, then ``--preset``, then ``--config FILE`` (YAML or JSON with sections ``train``,
``hparams``, ``env``, ``reward`` and top-level ``scene``, ``mode``, ``preset``, ``out``,
``checkpoint_every``), then flags. What a user reads is in their words: errors name the flag and
the config key they wrote, and every printed success rate names its criterion and conditions.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import numpy as np

from td3x.evaluation import policy_file, report, rollout, scoring
from td3x.search import members, sweep
from td3x.sim import env as env_lib
from td3x.sim import env_config, scenes
from td3x.training import checkpoint, flags, runner, sharding
from td3x.training.presets import PRESETS
from td3x.training.settings import TOP_KEYS, RunSpec, layered, read_config_file


def _add_train_parser(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train TD3 on a scene (or resume a run)",
        description="Train TD3 on a scene, or resume a run. Settings resolve in this order: "
        "the defaults, then --preset, then --config FILE (YAML or JSON, see "
        "experiments/configs/: top-level scene, mode, preset, out, checkpoint_every, and the "
        "sections train, hparams, env, reward), then the flags. Where the presets differ, each "
        "flag's help gives the value under each preset; the default preset is paper.",
    )
    p.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="continue the run in this directory from its latest checkpoint",
    )
    p.add_argument(
        "--config", metavar="FILE", help="YAML or JSON settings (see experiments/configs/)"
    )
    p.add_argument(
        "--preset",
        default=argparse.SUPPRESS,
        choices=sorted(PRESETS),
        help="starting point: paper (the paper's improved TD3), vanilla (plain TD3) or executable "
        "(td3x's: trained to the executable arrival); default paper",
    )
    p.add_argument(
        "--scene",
        default=argparse.SUPPRESS,
        help=f"one of {scenes.list_scenes()} or an MJCF path; default open",
    )
    p.add_argument(
        "--mode", default=argparse.SUPPRESS, choices=env_config.MODES, help="default kinematic"
    )
    p.add_argument(
        "--out",
        default=argparse.SUPPRESS,
        help="run directory; default runs/<scene>-<preset>-<seed>",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=argparse.SUPPRESS,
        help="epochs between checkpoints; default 10",
    )
    p.add_argument("--quiet", action="store_true", help="no console line per epoch")
    p.add_argument(
        "--devices",
        default="1",
        metavar="N|all",
        help="devices to split the envs and the replay buffer over (td3x.training.sharding); "
        "num_envs and buffer_capacity must divide by it; default 1",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="multi-host: join the cluster with jax.distributed.initialize() first (one process "
        "per host; the cluster is read from the environment, see README)",
    )
    p.add_argument(
        "--time-limit-min",
        type=float,
        metavar="X",
        help="stop (checkpointed, policy exported, resumable) after the first epoch past X minutes",
    )
    flags.add_run_flags(p)
    p.set_defaults(func=_train)


def _settings(args: argparse.Namespace) -> tuple[RunSpec, str]:
    """The run ``td3x train`` asks for: its config file with the flags on top (`layered`)."""
    data = read_config_file(args.config) if args.config else {}
    top = {k: v for k, v in vars(args).items() if k in TOP_KEYS}
    return layered(data, top, flags.run_overrides(args))


def _num_devices(text: str) -> int | None:
    if text == "all":
        return None
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"--devices takes a positive number or 'all', got '{text}'")
    return int(text)


def _train(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.distributed:
        sharding.initialize_distributed()
    devices = _num_devices(args.devices)
    if args.resume:
        extra = [k for k in vars(args) if "." in k or k in TOP_KEYS]
        if extra or args.config:
            raise ValueError(
                "--resume takes no other settings: the run continues as recorded in its run.json"
            )
        run = runner.Run.resume(args.resume, devices)
        latest = checkpoint.latest_step(run.checkpoints) or 0
        print(f"resuming '{args.resume}' after epoch {latest} of {run.trainer.num_epochs}")
    else:
        spec, out = _settings(args)
        print(f"training '{spec.scene}' ({spec.mode}, preset {spec.preset}) into {out}", flush=True)
        run = runner.Run.start(spec, out, devices)
        print(f"  {run.plan()}")
    task = scoring.task_criterion(run.env).label()
    looser = (
        " (training starts looser: tolerance curriculum)"
        if run.spec.train.tolerance_curriculum
        else ""
    )
    print(f"  success: {task}{looser}; {scoring.conditions(run.env)}")
    limit = None if args.time_limit_min is None else 60.0 * args.time_limit_min
    state = run.run(console=not args.quiet, time_limit_s=limit)
    print(
        f"done in {time.perf_counter() - t0:.0f} s: epoch {int(state.epoch)}; "
        f"policy in {run.out / policy_file.POLICY_FILE}"
    )
    best = run.best_evaluation()
    if best is not None:
        print(
            f"best evaluation ({run.out / runner.BEST_POLICY_FILE}, at {best['env_steps']:,} env "
            f"steps): success {best['success_rate']:.4f} of {run.spec.train.eval_envs} episodes\n"
            f"  under {task}; {scoring.conditions(run.env.evaluation_env)}"
        )
    episodes = min(256, max(16, run.spec.train.eval_envs))
    print(
        f"the final policy ({run.out / policy_file.POLICY_FILE}) on {episodes} fresh problems "
        "(rates: fractions of them):"
    )
    report.print_phases(policy_file.score_policy(run.out, num_problems=episodes), _SCORES)
    return 0


_SCORES = (
    ("collision_rate", "collision rate"),
    ("execution_time_s_mean", "execution time s (executable successes)"),
    ("execution_time_eq17_s_mean", "execution time s (eq. 17 successes)"),
    ("final_position_error_m_mean", "final position error m"),
    ("final_orientation_error_rad_mean", "final orientation error rad"),
    ("final_joint_speed_mean", "final joint speed rad/s"),
    ("shield_rate", "steps the shield changed"),
)
"""What the quick scores print beside the success rates (`report.print_phases`)."""


def _eval(args: argparse.Namespace) -> int:
    servo_fields = {k: v for field in args.servo or () for k, v in field.items()} or None
    if args.out is None and args.problems is None:
        scores = policy_file.score_policy(
            args.policy,
            num_problems=args.episodes,
            seed=args.seed,
            shield=args.shield,
            servo=servo_fields,
            shield_slide=args.shield_slide,
        )
        print(f"{args.policy}: {args.episodes} fresh problems (rates: fractions of them)")
        report.print_phases(scores, _SCORES)
        return 0
    return report.evaluate_run(
        args.policy,
        out=args.out,
        problems=args.problems,
        num_problems=args.episodes,
        seed=args.seed,
        export=args.export,
        video=args.video,
        shield=args.shield,
        servo=servo_fields,
        shield_slide=args.shield_slide,
    )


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
    ranges = ", ".join(
        f"[{low:.0f}, {high:.0f}]"
        for low, high in zip(*np.degrees([lim.q_min, lim.q_max]), strict=True)
    )
    print(f"  joint limits (deg): {ranges}")
    print(
        f"  max velocity (rad/s) {_numbers(lim.qd_max)}, "
        f"acceleration (rad/s^2) {_numbers(lim.qdd_max)}"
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
    sps = args.num_envs * args.steps / (time.perf_counter() - t0)
    print(
        f"random policy, {args.num_envs} envs x {args.steps} steps: compile {compile_s:.1f} s, {sps:,.0f} env steps/s"
    )
    for name, value in rollout.episode_summary(metrics).items():
        print(f"  {name:16s} {value:12.4g}")
    return 0


def _numbers(values) -> str:
    """A vector as a person reads it: ``[3.15, 3.15, 3.15]``, not float32's 3.1500000953674316."""
    return "[" + ", ".join(f"{float(v):.4g}" for v in np.asarray(values).ravel()) + "]"


def _add_sweep_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="hyperparameter search (grid, random, genetic algorithm) over TD3 runs",
        description="Search TD3's hyperparameters: a grid, random search or the paper's "
        "genetic algorithm. A space file holds the run every configuration starts from (as a "
        "td3x train --config file) and the settings to search (experiments/spaces/; open_cpu.yaml "
        "runs on a laptop in minutes). Configurations that differ only in learning rates, noise, "
        "PER exponents, reward weights or the filter cutoff train together as one program. Each "
        "is scored on problems it never trained on: its success rate under the criterion the "
        "space file names, then its execution time. The sweep folder gets results.csv, "
        "fitness.png and best.yaml, the winner as a td3x train --config file.",
    )
    p.add_argument("--space", metavar="FILE", help="the space file (experiments/spaces/)")
    p.add_argument("--resume", metavar="SWEEP_DIR", help="continue the sweep in this folder")
    p.add_argument(
        "--method",
        choices=sweep.METHODS,
        default="ga",
        help="ga: the genetic algorithm, random: random search, grid: every combination; "
        "default ga",
    )
    p.add_argument(
        "--population",
        type=int,
        default=32,
        metavar="N",
        help="configurations per generation; default 32",
    )
    p.add_argument(
        "--generations", type=int, default=10, metavar="N", help="generations; default 10"
    )
    p.add_argument("--scene", help="train on this scene instead of the space file's")
    p.add_argument(
        "--mode", choices=env_config.MODES, help="simulate in this mode instead of the space file's"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of drawing and breeding configurations; default 0"
    )
    p.add_argument(
        "--seeds-per-member",
        type=int,
        default=1,
        metavar="N",
        help="training runs (seeds) per configuration, their scores averaged; default 1",
    )
    p.add_argument(
        "--memory-budget-gb",
        type=float,
        metavar="X",
        help="GPU/CPU memory the configurations trained at once may use; default all of it",
    )
    p.add_argument(
        "--devices",
        default="1",
        metavar="N|all",
        help="devices to spread the configurations over; default 1",
    )
    p.add_argument(
        "--no-base",
        dest="include_base",
        action="store_false",
        help="do not score the space file's own run (by default it is the first configuration, "
        "so the results say how much the best beats it; random and ga only)",
    )
    p.add_argument("--out", help="sweep folder; default sweeps/<space>-<method>-<seed>")
    p.add_argument("--quiet", action="store_true", help="no console line per generation")
    p.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if args.resume:
        if args.space or args.scene or args.mode or args.out or not args.include_base:
            raise ValueError(
                "--resume takes no --space, --scene, --mode, --out or --no-base: the sweep "
                "continues as recorded in its sweep.json"
            )
        search = sweep.Sweep.resume(args.resume)
    else:
        if not args.space:
            raise ValueError("td3x sweep needs --space FILE (or --resume SWEEP_DIR)")
        space = members.load_space(args.space)
        base = dict(space.base)
        if args.scene:
            base["scene"] = args.scene
        if args.mode:
            base["mode"] = args.mode
        space = dataclasses.replace(space, base=base)
        settings = sweep.SweepSettings(
            method=args.method,
            population=args.population,
            generations=args.generations,
            seed=args.seed,
            seeds_per_member=args.seeds_per_member,
            memory_budget_gb=args.memory_budget_gb,
            devices=_num_devices(args.devices),
            include_base=args.include_base,
        )
        out = args.out or f"sweeps/{Path(args.space).stem}-{args.method}-{args.seed}"
        search = sweep.Sweep.start(space, settings, out)
    result = search.run(console=not args.quiet)
    best = result.best
    print(
        f"done in {time.perf_counter() - t0:.0f} s: best held-out success "
        f"{best['success_rate']:.4f}, execution time {best['execution_time_s']:.4g} s\n"
        f"  success: {search.success_words()}"
    )
    if result.base is not None:
        print(f"  {sweep.base_comparison(best, result.base)}")
    for name, value in best["values"].items():
        print(f"  {name:28s} {value}")
    print(f"  results {search.out / sweep.RESULTS_FILE}, plot {search.out / sweep.PLOT_FILE}")
    print(f"  train it: td3x train --config {search.out / sweep.BEST_FILE}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every ``td3x`` subcommand."""
    parser = argparse.ArgumentParser(
        prog="td3x", description="td3x: jitted TD3 for robot-arm trajectories on MJX"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train_parser(sub)
    ev = sub.add_parser(
        "eval",
        help="score an exported policy: quick stats, or with --out every trajectory metric on a "
        "saved problem set, trajectory files and pictures",
    )
    ev.add_argument("policy", help="a run directory or its policy.msgpack")
    ev.add_argument(
        "--episodes", type=int, default=64, help="episodes (or problems drawn for --out)"
    )
    ev.add_argument("--seed", type=int, default=0, help="seed of the episode / problem draw")
    ev.add_argument(
        "--out",
        help="write the report here: summary.json, per_problem.csv, problems.npz, "
        "trajectories and plots (default RUN_DIR/eval when --problems is given)",
    )
    ev.add_argument(
        "--problems",
        metavar="FILE",
        help="a problem set (.npz from td3x.evaluation.problems); made and saved to --out when "
        "absent",
    )
    ev.add_argument(
        "--export", type=int, default=4, metavar="K", help="trajectories exported and plotted"
    )
    ev.add_argument(
        "--video", action="store_true", help="also render problem 0 (needs EGL or OSMesa)"
    )
    ev.add_argument(
        "--shield",
        default=None,
        action=argparse.BooleanOptionalAction,
        help="score with the safety shield (td3x.sim.shield) on or off; default: as the run "
        "evaluated (on where it trained with --shield or --eval-shield)",
    )
    ev.add_argument(
        "--shield-slide",
        default=None,
        action=argparse.BooleanOptionalAction,
        help="with the shield, also try the slide: the proposal less its part that closes in on "
        "the nearest obstacle, at the run's shield_slide_fractions (EnvConfig.shield_slide); "
        "default: as the run evaluated",
    )
    ev.add_argument(
        "--servo",
        nargs="+",
        type=flags.servo_field,
        metavar="FIELD=VALUE",
        help="score the fine-positioning phase with these td3x.sim.servo.ServoConfig fields "
        "replacing the run's, e.g. --servo law=time_optimal clear_path_nodes=16",
    )
    ev.set_defaults(func=_eval)
    demo = sub.add_parser("demo", help="roll out a random policy and print what the env does")
    demo.add_argument(
        "--scene", default="open", help=f"one of {scenes.list_scenes()} or an MJCF path"
    )
    demo.add_argument("--mode", default="kinematic", choices=env_config.MODES)
    demo.add_argument("--num-envs", type=int, default=64, help="simulations stepped together")
    demo.add_argument("--steps", type=int, default=200, help="control steps per simulation")
    demo.add_argument("--pool-size", type=int, default=1024, help="(start, target) problems drawn")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
    _add_sweep_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``td3x`` command."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"td3x: error: {flags.in_user_words(str(err))}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
