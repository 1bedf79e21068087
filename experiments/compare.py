"""The paper's comparison on one problem set: td3x, TD3, SAC, PPO, RRT-Connect, manual teaching.

A thin wrapper over `td3x.compare`: reads a config, runs every planner, writes report.md (the
tables), results.json, problems.npz, trajectories.npz, trajectory CSVs and plots into --out. The
outputs are rewritten after every planner, so a run cut off keeps what finished, and
``--reuse DIR`` takes the planners DIR holds (on DIR's problems) instead of running them again
(their trajectories, scored again by this version, so every row is scored alike):
resume a cut run into the same --out, or split one comparison over machines (``--rerun P``
runs planner P again all the same). The reward flags of ``td3x train`` (``--reward-v-T 1.0``:
success only on arrival at rest) change the reward every planner is trained and scored under.

    python experiments/compare.py --config experiments/configs/compare_cpu.yaml --out /tmp/cmp
    # the learners on a GPU host, then the geometric planners here, on the same problems:
    python experiments/compare.py --config experiments/configs/compare_gpu.yaml --scene pillars \
        --planners td3x td3 sac ppo --train-minutes 2 --out gpu/pillars
    python experiments/compare.py --config experiments/configs/compare_gpu.yaml --scene pillars \
        --reuse gpu/pillars --out results/compare_pillars
    # td3x's runs scored again under another fine positioning, the other planners reused:
    python experiments/compare.py --config experiments/configs/compare_executable_open_cpu.yaml \
        --td3x-runs RUN0 RUN1 --td3x-servo law=time_optimal --reuse results/compare_executable_open \
        --rerun td3x td3x_unshielded td3x_toppra --out /tmp/cmp_open_time_optimal
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from td3x.compare.comparison import run_comparison
from td3x.compare.config import CompareConfig, load_config
from td3x.compare.registry import PLANNERS
from td3x.compare.results import load_reused, write_outputs
from td3x.sim import servo
from td3x.training import flags


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", required=True, help="YAML or JSON comparison settings")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--problems", metavar="FILE", help="a saved problem set (.npz) to score on")
    p.add_argument("--td3x-runs", nargs="+", metavar="DIR", help="load td3x from these runs")
    p.add_argument("--vanilla-runs", nargs="+", metavar="DIR", help="load TD3 from these runs")
    p.add_argument("--scene", help="override the config's scene")
    p.add_argument("--seeds", type=int, help="override the number of seeds S")
    p.add_argument("--brax-seeds", type=int, help="override the number of SAC and PPO seeds")
    p.add_argument("--num-problems", type=int, help="override the number of problems P")
    p.add_argument("--planners", nargs="+", choices=list(PLANNERS), help="override the planners")
    p.add_argument(
        "--skip",
        nargs="+",
        default=[],
        choices=list(PLANNERS),
        help="planners to leave out",
    )
    p.add_argument(
        "--train-minutes",
        type=float,
        help="wall-clock budget of each TD3 variant's training (td3x, TD3), minutes",
    )
    p.add_argument(
        "--reuse",
        nargs="+",
        default=[],
        metavar="DIR",
        help="earlier comparison folders whose planners are taken as they are (their problems.npz "
        "is the problem set; each planner from the first folder holding it)",
    )
    p.add_argument(
        "--rerun",
        nargs="+",
        default=[],
        choices=list(PLANNERS),
        help="planners to run again although a --reuse folder holds them",
    )
    p.add_argument(
        "--td3x-servo",
        nargs="+",
        default=[],
        metavar="FIELD=VALUE",
        help="td3x's fine positioning with these td3x.sim.servo.ServoConfig fields replaced "
        "(the config's td3x_servo), e.g. --td3x-servo law=time_optimal",
    )
    p.add_argument("--no-plots", action="store_true", help="write no pictures")
    flags.add_reward_flags(
        p.add_argument_group(
            "reward overrides, as in td3x train (every planner is scored under them)"
        )
    )
    return p


def settings(args: argparse.Namespace) -> CompareConfig:
    """The config file with the flags' overrides; exits with the reason where they do not fit.

    ``--seeds S`` alone also caps the config's SAC and PPO seeds at S.
    """
    config = load_config(args.config)
    changes = {}
    rewards = flags.run_overrides(args)["reward"]
    if rewards:
        changes["reward"] = {**config.reward, **rewards}
    if args.scene:
        changes["scene"] = args.scene
    if args.seeds:
        changes["seeds"] = args.seeds
        if config.brax_seeds is not None and not args.brax_seeds:  # fewer seeds for all
            changes["brax_seeds"] = min(config.brax_seeds, args.seeds)
    if args.brax_seeds:
        changes["brax_seeds"] = args.brax_seeds
    if args.num_problems:
        changes["num_problems"] = args.num_problems
    if args.train_minutes is not None:
        changes["train_time_limit_s"] = 60.0 * args.train_minutes
    try:
        servo_fields = servo.parse_fields(args.td3x_servo)
    except ValueError as err:
        raise SystemExit(f"compare.py: --td3x-servo: {err}") from None
    if servo_fields:
        changes["td3x_servo"] = {**config.td3x_servo, **servo_fields}
    planners = tuple(args.planners or config.planners)
    changes["planners"] = tuple(p for p in planners if p not in args.skip)
    try:
        return dataclasses.replace(config, **changes)
    except ValueError as err:  # before any work
        raise SystemExit(f"compare.py: {err}") from None


def main(argv: list[str] | None = None) -> int:
    """Runs the comparison the flags describe; prints the report."""
    args = _parser().parse_args(argv)
    config = settings(args)
    try:
        problems_path, reuse = load_reused(args.reuse, args.rerun, args.problems)
    except ValueError as err:  # before any work
        raise SystemExit(f"compare.py: {err}") from None
    comparison = run_comparison(
        config,
        problems_path=problems_path,
        td3x_runs=args.td3x_runs,
        vanilla_runs=args.vanilla_runs,
        reuse=reuse,
        after_each=lambda partial: write_outputs(partial, args.out, plots=False),
    )
    files = write_outputs(comparison, args.out, plots=not args.no_plots)
    print(files["report"].read_text())
    print("wrote", ", ".join(str(p) for p in files.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
