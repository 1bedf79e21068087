"""Ablations, one lever removed at a time, every variant scored on the same held-out problems.

    python experiments/tools/ablation.py OUT [--family executable|paper] [--config FILE]
        [--only NAME ...] [--episodes N] [--seeds N] [--train-minutes M]
    e.g. python experiments/tools/ablation.py /tmp/ablation   (~30 min on 2 CPU cores)
         python experiments/tools/ablation.py /tmp/paper --family paper --seeds 3
         python experiments/tools/ablation.py $OUT/pillars --config \
             experiments/configs/pillars_executable_gpu.yaml --only executable "filter off" \
             --train-minutes 2.5 --episodes 512        # one GPU call

Two families: ``executable``, the executable preset's levers (`EXECUTABLE_VARIANTS`, from
experiments/configs/open_executable_cpu.yaml); ``paper``, the paper's improvements each switched
off alone from the ``paper`` preset as printed (`PAPER_VARIANTS`, from
experiments/configs/open_paper_cpu.yaml; on a GPU use shelf_paper_gpu.yaml): what the paper's
-26 % against TD3 is made of. Each variant is `td3x train --config FILE` with its flags, then
`td3x eval` (no shield) on EPISODES problems drawn with seed 9137; runs go to
OUT/<variant>[-s<seed>], finished ones are reused; ``--train-minutes`` stops each training at that
wall-clock limit (`td3x train --time-limit-min`), so several variants fit one device call. The table (markdown, printed and written to
OUT/ablation.md) gives, for the policy alone and with the fine-positioning phase, the executable
success rate and the paper's eq. 17 rate (both at 1 cm / 0.01 rad), the collision rate, the mean
execution time of the executable successes, and the mean and max joint jerk over all problems
(rad/s^3, policy alone): it names the criteria and the filter, servo and shield state of each row.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

EVAL_SEED = 9137
"""Seed of the held-out problem draw (the same problems for every variant)."""
DEFAULT_HPARAMS = "default hyperparameters"
"""The variant that trains with the config file's ``hparams`` section left out (td3x's defaults):
against a config holding a sweep's best (`td3x sweep`'s best.yaml), the GA's contribution."""
EXECUTABLE_VARIANTS: dict[str, list[str]] = {
    "executable": [],
    "filter off": ["--filter-order", "0"],
    "no jerk limit": ["--max-joint-jerk", "inf"],
    "filter off, no jerk limit": ["--filter-order", "0", "--max-joint-jerk", "inf"],
    "observation eq. 1": ["--observation", "eq1"],
    "observation without the accelerations": ["--observation", "markov"],
    "eq. 12 as printed": ["--reward-precision-form", "paper"],
    "no servo in training": ["--no-servo"],
    "no tolerance curriculum": ["--no-tolerance-curriculum"],
    "no eq. 14/15 terms": ["--reward-w-t", "0", "--reward-w-l", "0"],
    # The direction of the orientation error (D has only its angle), and the problem's goal
    # configuration: which inverse-kinematics branch to arrive in (the pillars' failures at rest).
    "observation + rotation error": [
        "--observation",
        "markov",
        "joint_accelerations",
        "rotation_error",
    ],
    "observation + goal joint error": [
        "--observation",
        "markov",
        "joint_accelerations",
        "goal_joint_error",
    ],
    # The shield in training too, so a step into an obstacle is never taken nor paid for.
    "shield in training": ["--shield"],
    "shield with the slide in training": ["--shield", "--shield-slide"],
    "paper preset, executable task": [
        "--preset",
        "paper",
        "--reward-r-T",
        "0.01",
        "--reward-theta-T",
        "0.01",
        "--reward-v-T",
        "0.05",
    ],
}
"""Variant name -> the `td3x train` flags that make it from the executable preset."""
PAPER_VARIANTS: dict[str, list[str]] = {
    "paper preset": [],
    "filter off": ["--filter-order", "0"],
    # Plain TD3's exploration (the vanilla preset's constant 0.1) instead of 0.3 decaying to 0.05.
    "no noise decay": [
        "--noise-schedule", "constant", "--noise-start", "0.1", "--noise-floor", "0.1",
    ],
    "uniform replay": ["--no-prioritized"],
    # Eq. 12's distance and orientation progress, eq. 16 and R_suc only: no eq. 13-15 terms.
    "distance-only reward": ["--reward-w-s", "0", "--reward-w-t", "0", "--reward-w-l", "0"],
    DEFAULT_HPARAMS: [],
    "vanilla preset": ["--preset", "vanilla"],
}  # fmt: skip
"""Variant name -> the `td3x train` flags that make it from the paper preset as printed."""
FAMILIES: dict[str, tuple[str, dict[str, list[str]]]] = {
    "executable": ("experiments/configs/open_executable_cpu.yaml", EXECUTABLE_VARIANTS),
    "paper": ("experiments/configs/open_paper_cpu.yaml", PAPER_VARIANTS),
}
"""Family -> (its default config, its variants)."""


def _td3x(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "td3x.cli", *args], check=True)


def without_hparams(config: str, out: Path) -> str:
    """The config file with its ``hparams`` section left out, written to OUT; returns its path."""
    import yaml

    data = yaml.safe_load(Path(config).read_text())
    data.pop("hparams", None)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config_default_hparams.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


def run_variant(  # noqa: PLR0913
    root: Path,
    name: str,
    flags: list[str],
    seed: int,
    config: str,
    episodes: int,
    train_minutes: float | None = None,
) -> Path:
    """Trains and scores one variant (skipped where its report exists); returns its report dir."""
    slug = name.replace(" ", "_").replace(".", "").replace(",", "").replace("/", "")
    run = root / (slug if seed == 0 else f"{slug}-s{seed}")
    report = run / "eval"
    if (report / "summary.json").exists():
        return report
    if name == DEFAULT_HPARAMS:
        config = without_hparams(config, root)
    print(f"[ablation] {name}, seed {seed}: training into {run}", flush=True)
    if train_minutes is not None:
        flags = [*flags, "--time-limit-min", str(train_minutes)]
    _td3x(
        "train", "--config", config, "--out", str(run), "--seed", str(seed), "--quiet", *flags,
    )  # fmt: skip
    _td3x(
        "eval", str(run), "--episodes", str(episodes), "--seed", str(EVAL_SEED), "--no-shield",
        "--out", str(report), "--export", "0",
    )  # fmt: skip
    return report


def _jerk_all(report: Path) -> tuple[float, float]:
    """Mean over all problems (policy alone) of each trajectory's mean and max |jerk|."""
    with open(report / "per_problem.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return tuple(float(np.mean([float(r[key]) for r in rows])) for key in ("jerk_mean", "jerk_max"))


def table(rows: list[tuple[str, list[Path]]]) -> str:
    """The markdown table of the variants' reports (mean over seeds where there are several)."""
    first = json.loads((rows[0][1][0] / "summary.json").read_text())
    criteria = first["criteria"]
    lines = [
        f"Executable: {criteria['success']}; eq. 17: {criteria['success_eq17']}. No shield. "
        "Jerk: per trajectory, then the mean over all problems (policy alone). "
        "Mean over the seeds run.",
        "",
        "| variant | filter, jerk limit | servo in training | executable alone | eq. 17 alone "
        "| executable + fine pos. | eq. 17 + fine pos. | collisions alone | collisions + fine pos. "
        "| exec. time s alone / + fine pos. | mean / max jerk rad/s^3 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, reports in rows:
        summaries = [json.loads((r / "summary.json").read_text()) for r in reports]
        servo = [s["with_fine_positioning"] for s in summaries]
        trained_with_servo = json.loads((reports[0].parent / "run.json").read_text())["env"].get(
            "servo"
        )

        def mean(items, key):
            return float(np.mean([item[key] for item in items]))

        def time_s(items) -> str:
            values = [s["execution_time_s_mean"] for s in items if s["num_success"] > 0]
            return f"{np.mean(values):.2f}" if values else "-"

        jerk_mean, jerk_max = np.mean([_jerk_all(r) for r in reports], axis=0)
        lines.append(
            f"| {name} | {summaries[0]['conditions'].split(', fine positioning')[0]} "
            f"| {'on' if trained_with_servo else 'off'} "
            f"| {mean(summaries, 'success_rate'):.3f} | {mean(summaries, 'success_eq17_rate'):.3f} "
            f"| {mean(servo, 'success_rate'):.3f} | {mean(servo, 'success_eq17_rate'):.3f} "
            f"| {mean(summaries, 'collision_rate'):.3f} | {mean(servo, 'collision_rate'):.3f} "
            f"| {time_s(summaries)} / {time_s(servo)} | {jerk_mean:.0f} / {jerk_max:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Runs the variants asked for and prints (and writes) their table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--family", choices=list(FAMILIES), default="executable")
    parser.add_argument("--config", help="the base config (default: the family's)")
    parser.add_argument("--only", nargs="+", metavar="VARIANT", help="variants (default: all)")
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument(
        "--train-minutes", type=float, help="wall-clock limit of each training (default: none)"
    )
    args = parser.parse_args(argv)
    default_config, variants = FAMILIES[args.family]
    config = args.config or default_config
    unknown = sorted(set(args.only or ()) - set(variants))
    if unknown:
        parser.error(f"unknown {args.family} variant(s) {unknown}; variants: {list(variants)}")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.only or list(variants):
        reports = [
            run_variant(
                args.out, name, variants[name], seed, config, args.episodes, args.train_minutes
            )
            for seed in range(args.seeds)
        ]
        rows.append((name, reports))
        text = table(rows)
        (args.out / "ablation.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
