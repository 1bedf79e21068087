r"""Wall-clock time to a target success rate: td3x's TD3 against brax's SAC and PPO, N seeds each.

Every method trains on the same env (scene, reward, tolerances, problem pool: the config file's
``env`` and ``reward`` sections) and is evaluated on fresh episodes with its deterministic policy
at the same env-step spacing: every ``eval_every`` td3x epochs, i.e. every
num_envs * steps_per_epoch * eval_every env steps (brax: ``num_evals`` set to match). A run stops
at the first evaluation whose success rate reaches ``--target``, or at the first evaluation past
``--time-limit-s``, or at ``--total-env-steps``. The clock starts once the env is built (the problem
pool is shared work) and includes every compile and evaluation.

- td3x: the config file's preset and train/hparams sections (default
  ``experiments/configs/shelf_gpu.yaml``); `Trainer.init`, a jitted epoch (donated), and
  `Trainer.evaluate` on ``eval_envs`` episodes.
- sac: `td3x.baselines.brax_learners.train_sac` with td3x's num_envs, batch size, updates per env step,
  prefill, buffer capacity, gamma and tau; ``critic_hidden`` for its policy and Q networks;
  success = brax's ``eval/episode_success`` over ``eval_envs`` episodes.
- ppo: `td3x.baselines.brax_learners.train_ppo` with td3x's num_envs and gamma, the ``--ppo-*`` sizes,
  ``actor_hidden`` / ``critic_hidden`` for its policy / value networks.

    python benchmarks/time_to_solve.py --smoke --json /tmp/tts.json                 # CPU, tiny
    python benchmarks/time_to_solve.py --config experiments/configs/shelf_gpu.yaml --seeds 3 \\
        --time-limit-s 600 --json results/tts_gpu.json                            # GPU
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import jax
from train_throughput import environment, write_rows

from td3x.baselines import brax_learners as brax_baselines
from td3x.training import flags
from td3x.training.config import check_config, default_hparams
from td3x.training.loop import make_train
from td3x.training.settings import RunSpec, build_env, merge_sections, read_config_file, resolve

METHODS = ("td3x", "sac", "ppo")
# --smoke's sizes, under the flags given.
_SMOKE = {
    "train": {
        "total_env_steps": 1024,
        "eval_every": 2,
        "eval_envs": 4,
        "num_envs": 4,
        "steps_per_epoch": 8,
        "prefill_env_steps": 64,
        "batch_size": 32,
        "updates_per_step": 1,
        "buffer_capacity": 4096,
        "actor_hidden": (16,),
        "critic_hidden": (16,),
    },
    "hparams": {},
    "env": {"pool_size": 64},
    "reward": {"max_steps_one_episode": 10},
}
ROOT = Path(__file__).resolve().parents[1]


def make_spec(args: argparse.Namespace, seed: int) -> RunSpec:
    """The run settings: the config file, then the flags (td3x train's), then the seed."""
    data = read_config_file(args.config)
    sections = merge_sections(data, args.overrides)
    sections["train"].update(seed=seed)
    return resolve(
        data.get("preset", "paper"),
        scene=args.scene or data.get("scene", "shelf"),
        mode=data.get("mode", "kinematic"),
        train_overrides=sections["train"],
        hparam_overrides=sections["hparams"],
        env_overrides=sections["env"],
        reward_overrides=sections["reward"],
    )


class _Clock:
    """Evaluations of one run: (env steps, seconds since start, success rate), and the stop rule."""

    def __init__(self, target: float, time_limit_s: float):
        self.start = time.perf_counter()
        self.target, self.time_limit_s = target, time_limit_s
        self.evals: list[list[float]] = []

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def record(self, env_steps: int, success: float) -> bool:
        """Stores an evaluation; True when the run should stop (solved or out of time)."""
        self.evals.append([int(env_steps), round(self.elapsed(), 2), float(success)])
        return success >= self.target or self.elapsed() > self.time_limit_s

    def row(self, method: str, spec: RunSpec, seed: int, env_steps: int) -> dict[str, Any]:
        solved = next((e for e in self.evals if e[2] >= self.target), None)
        successes = [e[2] for e in self.evals]
        return {
            "method": method,
            "scene": Path(spec.scene).stem,
            "seed": seed,
            "target": self.target,
            "solved": solved is not None,
            "time_to_target_s": None if solved is None else solved[1],
            "env_steps_to_target": None if solved is None else solved[0],
            "best_success": max(successes, default=None),
            "final_success": successes[-1] if successes else None,
            "wall_s": round(self.elapsed(), 2),
            "env_steps": int(env_steps),
            "time_limit_s": self.time_limit_s,
            "evals": self.evals,
        }


def run_td3x(spec: RunSpec, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """One td3x run to the target; returns its row."""
    env = build_env(spec)
    hparams = default_hparams(**spec.hparams)
    check_config(spec.train, hparams, env)
    trainer = make_train(spec.train, env)
    clock = _Clock(args.target, args.time_limit_s)
    epoch = jax.jit(trainer.epoch, donate_argnums=0)
    evaluate = jax.jit(trainer.evaluate)
    key = jax.random.PRNGKey(seed)
    state = jax.jit(trainer.init)(key, hparams)
    eval_key = jax.random.fold_in(key, 1)
    done = 0
    for done in range(1, trainer.num_epochs + 1):
        state, _ = epoch(state, hparams)
        if done % spec.train.eval_every == 0:
            success = float(
                evaluate(state, jax.random.fold_in(eval_key, done))["eval/success_rate"]
            )
            if clock.record(trainer.env_steps_after(done), success):
                break
    row = clock.row("td3x", spec, seed, trainer.env_steps_after(done))
    row["settings"] = {"preset": spec.preset, **{k: v for k, v in vars(spec.train).items()}}
    return row


def _brax_run(method: str, spec: RunSpec, seed: int, args: argparse.Namespace) -> dict:
    env = build_env(spec)
    cfg = spec.train
    clock = _Clock(args.target, args.time_limit_s)
    steps_per_eval = cfg.num_envs * cfg.steps_per_epoch * cfg.eval_every
    num_evals = max(2, math.ceil(cfg.total_env_steps / steps_per_eval) + 1)
    gamma = float(spec.hparams["gamma"])

    def progress(step: int, metrics: dict[str, Any]) -> None:
        if step > 0 and clock.record(step, float(metrics["eval/episode_success"])):
            raise brax_baselines.StopTraining

    if method == "sac":
        settings = {
            "num_envs": cfg.num_envs,
            "batch_size": cfg.batch_size,
            "grad_updates_per_step": cfg.updates_per_step,
            "hidden_layer_sizes": cfg.critic_hidden,
            "learning_rate": args.sac_lr,
            "discounting": gamma,
            "tau": float(spec.hparams["tau"]),
            "min_replay_size": cfg.prefill_env_steps,
            "max_replay_size": cfg.buffer_capacity,
        }
        train_fn = brax_baselines.train_sac
    else:
        settings = {
            "num_envs": cfg.num_envs,
            "batch_size": args.ppo_batch_size,
            "num_minibatches": args.ppo_minibatches,
            "unroll_length": args.ppo_unroll,
            "num_updates_per_batch": args.ppo_updates_per_batch,
            "policy_hidden_layer_sizes": cfg.actor_hidden,
            "value_hidden_layer_sizes": cfg.critic_hidden,
            "learning_rate": args.ppo_lr,
            "entropy_cost": args.ppo_entropy,
            "discounting": gamma,
        }
        train_fn = brax_baselines.train_ppo
    result = train_fn(
        env,
        num_timesteps=cfg.total_env_steps,
        seed=seed,
        num_evals=num_evals,
        num_eval_envs=cfg.eval_envs,
        progress_fn=progress,
        **settings,
    )
    row = clock.row(method, spec, seed, result.env_steps)
    row["settings"] = {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}
    return row


def run(method: str, spec: RunSpec, seed: int, args: argparse.Namespace) -> dict:
    """One run of a method (one of `METHODS`) to the target; returns its row."""
    if method == "td3x":
        return run_td3x(spec, seed, args)
    return _brax_run(method, spec, seed, args)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """CLI: one row per (method, seed); returns (and with --json writes) the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "experiments/configs/shelf_gpu.yaml"))
    parser.add_argument("--scene", help="override the config's scene")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--seeds", type=int, default=3, help="seeds per method")
    parser.add_argument(
        "--first-seed", type=int, default=0, help="runs seeds first-seed ... first-seed+seeds-1"
    )
    parser.add_argument("--target", type=float, default=0.9, help="success rate to reach")
    parser.add_argument("--time-limit-s", type=float, default=600.0, help="per run")
    parser.add_argument("--sac-lr", type=float, default=3e-4)
    parser.add_argument("--ppo-batch-size", type=int, default=1024)
    parser.add_argument("--ppo-minibatches", type=int, default=32)
    parser.add_argument("--ppo-unroll", type=int, default=20)
    parser.add_argument("--ppo-updates-per-batch", type=int, default=4)
    parser.add_argument("--ppo-lr", type=float, default=3e-4)
    parser.add_argument("--ppo-entropy", type=float, default=1e-3)
    parser.add_argument(
        "--smoke", action="store_true", help="tiny CPU run: open scene, a few thousand steps"
    )
    parser.add_argument("--json", help="write the rows to this file")
    flags.add_run_flags(parser, exclude=("seed",))
    args = parser.parse_args(argv)
    args.overrides = flags.run_overrides(args)
    if args.smoke:
        args.config = str(ROOT / "experiments/configs/open_cpu.yaml")
        args.seeds, args.time_limit_s = 1, min(args.time_limit_s, 120.0)
        for section, smoke in _SMOKE.items():
            args.overrides[section] = smoke | args.overrides[section]
        args.ppo_batch_size, args.ppo_minibatches, args.ppo_unroll = 4, 2, 4
    header, device = environment()
    print(header)
    rows = []
    for method in args.methods:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            row = run(method, make_spec(args, seed), seed, args)
            row["device"] = device
            rows.append(row)
            print(
                f"{method:5s} seed {seed}  solved {row['solved']}  time {row['time_to_target_s']} s  "
                f"steps {row['env_steps_to_target']}  best {row['best_success']}  "
                f"wall {row['wall_s']} s",
                flush=True,
            )
            write_rows(args.json, header, args, rows)  # after every run
    return rows


if __name__ == "__main__":
    main()
