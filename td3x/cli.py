"""The ``td3x`` command line: ``train``, ``eval``, ``demo`` and ``sweep``.

``td3x train`` takes every `td3x.training.config.TrainConfig` field, every hyperparameter, the env
options and the reward constants as flags (``--num-envs 4096``, ``--actor-lr 1e-3``,
``--filter-cutoff-hz 2``, ``--reward-r-T 0.05``); their help text is the field's docstring. Settings
resolve as: defaults, then ``--preset``, then ``--config FILE`` (YAML or JSON with sections
``train``, ``hparams``, ``env``, ``reward`` and top-level ``scene``, ``mode``, ``preset``, ``out``,
``checkpoint_every``), then flags.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import sys
import textwrap
import time
from pathlib import Path
from typing import Any, get_type_hints

import jax
import numpy as np

from td3x.agent import td3
from td3x.evaluation import policy_file, report, rollout, scoring
from td3x.files import as_tuples
from td3x.search import members, sweep
from td3x.sim import env as env_lib
from td3x.sim import env_config, reward, scenes
from td3x.training import checkpoint, runner, sharding
from td3x.training.config import HPARAM_FIELDS, Hparams, TrainConfig
from td3x.training.presets import PRESETS
from td3x.training.settings import SECTIONS, TOP_KEYS, RunSpec, layered, read_config_file

_ENV_FLAGS = (
    "control_dt",
    "max_increment",
    "max_joint_jerk",
    "filter_order",
    "filter_cutoff_hz",
    "self_collision_margin",
    "min_target_distance",
    "obstacle_jitter",
    "observation",
    "filter_anti_windup",
    "pool_size",
    "pool_seed",
    "start_curriculum",
    "kinematics",
    "shield",
    "eval_shield",
    "shield_fractions",
)


def field_docs(cls: type) -> dict[str, str]:
    """The docs of a dataclass's fields by name: its ``Attributes:`` section, then field docstrings."""
    docs = _attribute_section(inspect.getdoc(cls) or "")
    for klass in reversed(cls.__mro__):
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in zip(body, body[1:], strict=False):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _attribute_section(doc: str) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Attributes:`` section, continuation lines joined."""
    docs: dict[str, str] = {}
    lines = doc.split("Attributes:", 1)[1].splitlines() if "Attributes:" in doc else []
    name = None
    for line in lines:
        entry = re.match(r"^  (\w+): (.*)$", line)
        if entry:
            name, docs[entry[1]] = entry[1], entry[2]
        elif name and line.startswith("    "):
            docs[name] += " " + line.strip()
        elif line.strip():
            break
    return docs


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_dataclass_flags(
    group, cls: type, dest_prefix: str, names=None, flag_prefix: str = ""
) -> None:
    """One flag per field; only flags the user gives land in the namespace."""
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for name in names or [f.name for f in dataclasses.fields(cls)]:
        if name not in hints:
            continue
        hint, doc = hints[name], docs.get(name, "")
        default = defaults.get(name, dataclasses.MISSING)
        kwargs: dict[str, Any] = {"dest": f"{dest_prefix}{name}", "default": argparse.SUPPRESS}
        shown = "" if default is dataclasses.MISSING else f" (default: {default})"
        if hint is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif "tuple[str" in str(hint):
            kwargs.update(nargs="+", type=str, metavar="NAME")
        elif "tuple" in str(hint):
            kwargs.update(nargs="+", type=float if "float" in str(hint) else int, metavar="N")
        elif hint is int:
            kwargs.update(type=int, metavar="N")
        elif hint is str:
            kwargs.update(type=str, metavar="NAME")
        else:
            kwargs.update(type=float, metavar="X")
        group.add_argument(
            _flag(flag_prefix + name), help=(doc + shown).replace("%", "%%"), **kwargs
        )


def _add_train_parser(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train TD3 on a scene (or resume a run)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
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
    p.add_argument(
        "--total-steps",
        dest="train.total_env_steps",
        type=int,
        default=argparse.SUPPRESS,
        help="alias of --total-env-steps",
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
    add_run_flags(p)
    p.set_defaults(func=_train)


def add_run_flags(parser: argparse.ArgumentParser, exclude: tuple[str, ...] = ()) -> None:
    """td3x train's flags of a run's settings: training, hyperparameters, env and reward groups.

    Args:
      parser: the parser to add them to.
      exclude: training fields the caller sets itself (e.g. ``("seed",)``), left without a flag.
    """
    names = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in exclude]
    group = parser.add_argument_group("training (static)")
    add_dataclass_flags(group, TrainConfig, "train.", names)
    hp = parser.add_argument_group("hyperparameters (vmappable)")
    add_dataclass_flags(hp, td3.TD3Hparams, "hparams.")
    add_dataclass_flags(hp, Hparams, "hparams.", HPARAM_FIELDS)
    group = parser.add_argument_group("environment")
    add_dataclass_flags(group, env_config.EnvConfig, "env.", _ENV_FLAGS)
    group.add_argument(
        "--servo",
        dest="env.servo",
        default=argparse.SUPPRESS,
        action=argparse.BooleanOptionalAction,
        help="the terminal fine-positioning phase (td3x.sim.servo) with its default capture "
        "region and gain; a config file's env.servo may set its fields",
    )
    add_reward_flags(parser.add_argument_group("reward (eqs. 9-17)"))


def add_reward_flags(group) -> None:
    """td3x train's reward flags (``--reward-v-T 1.0`` ...) on an argument group."""
    add_dataclass_flags(group, reward.RewardConfig, "reward.", flag_prefix="reward_")


def run_overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The settings the user gave through `add_run_flags`: ``{"train": {...}, "hparams": ...}``."""
    sections: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for key, value in vars(args).items():
        section, _, name = key.partition(".")
        if name and section in sections:
            sections[section][name] = as_tuples(value)
    return sections


def _settings(args: argparse.Namespace) -> tuple[RunSpec, str]:
    """The run ``td3x train`` asks for: its config file with the flags on top (`layered`)."""
    data = read_config_file(args.config) if args.config else {}
    top = {k: v for k, v in vars(args).items() if k in TOP_KEYS}
    return layered(data, top, run_overrides(args))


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
        run = runner.Run.start(spec, out, devices)
        print(
            f"training '{spec.scene}' ({spec.mode}, preset {spec.preset}) into {out}: "
            f"{spec.train.num_envs} envs, {run.trainer.num_epochs} epochs, "
            f"{run.trainer.env_steps_after(run.trainer.num_epochs):,} env steps"
        )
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
            f"best evaluation: success {best['success_rate']:.4f} under {task} "
            f"({scoring.conditions(run.env.evaluation_env)}), at "
            f"{best['env_steps']:,} env steps; that policy in {run.out / runner.BEST_POLICY_FILE}"
        )
    episodes = min(256, max(16, run.spec.train.eval_envs))
    print(f"the final policy ({policy_file.POLICY_FILE}) on {episodes} fresh problems:")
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
    if args.out is None and args.problems is None:
        scores = policy_file.score_policy(
            args.policy, num_problems=args.episodes, seed=args.seed, shield=args.shield
        )
        print(f"{args.policy}: {args.episodes} fresh problems")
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
    print(
        f"  joint limits (deg): {np.round(np.degrees(np.stack([lim.q_min, lim.q_max], 1)), 0).tolist()}"
    )
    print(
        f"  max velocity (rad/s) {np.round(lim.qd_max, 3).tolist()}, acceleration (rad/s^2) {np.round(lim.qdd_max, 3).tolist()}"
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


def _add_sweep_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="hyperparameter search (grid, random, genetic algorithm) over vmapped TD3 runs",
        description=sweep.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--space", metavar="FILE", help="search space YAML (experiments/spaces/)")
    p.add_argument("--resume", metavar="SWEEP_DIR", help="continue the sweep in this directory")
    p.add_argument("--method", choices=sweep.METHODS, default="ga", help="default ga")
    p.add_argument("--population", type=int, default=32, metavar="N", help="members per generation")
    p.add_argument("--generations", type=int, default=10, metavar="N", help="default 10")
    p.add_argument("--scene", help="replaces the space file's scene")
    p.add_argument("--mode", choices=env_config.MODES, help="replaces the space file's mode")
    p.add_argument("--seed", type=int, default=0, help="seed of sampling and breeding")
    p.add_argument(
        "--seeds-per-member",
        type=int,
        default=1,
        metavar="N",
        help="training seeds per configuration (fitness averaged)",
    )
    p.add_argument(
        "--memory-budget-gb",
        type=float,
        metavar="X",
        help="device memory for the population; default the device's limit",
    )
    p.add_argument(
        "--devices",
        default="1",
        metavar="N|all",
        help="devices the population is split over (its member axis); default 1",
    )
    p.add_argument(
        "--no-base",
        dest="include_base",
        action="store_false",
        help="leave the base configuration out (by default generation 0's member 0 is the "
        "space's base run, so the best is compared with it; random and ga only)",
    )
    p.add_argument("--out", help="sweep directory; default sweeps/<space>-<method>-<seed>")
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
        f"{best['success_rate']:.4f}, execution time {best['execution_time_s']:.4g} s"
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
        help="write metrics.json, per_problem.csv, trajectories and plots here (default "
        "RUN_DIR/eval when --problems is given)",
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
        print(f"td3x: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
