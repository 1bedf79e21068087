"""A training run on disk: the epoch loop, checkpoints, resume, progress, policy export.

A run's `td3x.training.settings.RunSpec` is written to ``<out>/run.json`` before the first epoch, so
``td3x train --resume <out>`` rebuilds the very same run. The loop jits `Trainer.epoch` once,
reports metrics once per epoch and saves the whole `TrainState` every ``checkpoint_every`` epochs; a
resumed run continues from the latest complete checkpoint and ends bit-identical (on CPU) to one
that was never interrupted.

Layout of a run directory::

    run.json          the resolved settings
    checkpoints/      step_<epoch>/ with the whole training state (td3x.training.checkpoint)
    metrics.jsonl     one row per epoch (also metrics.csv and tb/ for TensorBoard)
    policy.msgpack    actor + observation normalizer for inference, written whenever a call ends
    policy_best.msgpack  the same for the evaluation with the highest success rate so far (ties go to
                      the shorter execution time); a run's success can fall late as it speeds up
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax

from td3x.evaluation import policy_file
from td3x.evaluation.policy_file import POLICY_FILE
from td3x.training import checkpoint, curriculum, progress, sharding
from td3x.training.config import check_config, default_hparams
from td3x.training.loop import TrainState, make_train
from td3x.training.settings import RunSpec, build_env

RUN_FILE = "run.json"
BEST_POLICY_FILE = "policy_best.msgpack"
CHECKPOINT_DIR = "checkpoints"


class Run:
    """One training run bound to its output directory."""

    def __init__(self, spec: RunSpec, out: str | os.PathLike, num_devices: int | None = 1):
        """Builds the env and the trainer and checks every size before any work.

        Args:
          spec: the run's settings.
          out: the run directory.
          num_devices: devices to split the env batch and the buffer over
            (`td3x.training.sharding`); None means all. The results do not depend on it (up to
            float summation order), so a run may be resumed on another device count.
        """
        self.spec = spec
        self.out = Path(out)
        self.env = build_env(spec)
        self.hparams = default_hparams(**spec.hparams)
        check_config(spec.train, self.hparams, self.env)
        self.trainer = make_train(spec.train, self.env)
        mesh = sharding.make_mesh(num_devices)
        self._sharded = sharding.shard_trainer(self.trainer, spec.train, self.hparams, mesh)
        self._init = self._sharded.init
        self._epoch = self._sharded.epoch
        self._evaluate = self._sharded.evaluate

    @classmethod
    def start(cls, spec: RunSpec, out: str | os.PathLike, num_devices: int | None = 1) -> Run:
        """A new run; refuses an output directory that already holds one (nothing is overwritten)."""
        out = Path(out)
        if (out / RUN_FILE).exists():
            raise ValueError(
                f"'{out}' already holds a run; resume it with --resume {out} or pick another --out"
            )
        run = cls(spec, out, num_devices)
        out.mkdir(parents=True, exist_ok=True)
        (out / RUN_FILE).write_text(json.dumps(spec.to_json(), indent=2))
        return run

    @classmethod
    def resume(cls, out: str | os.PathLike, num_devices: int | None = 1) -> Run:
        """Reopens a run from its ``run.json`` (on any device count)."""
        path = Path(out) / RUN_FILE
        if not path.exists():
            raise ValueError(f"'{out}' holds no run (no {RUN_FILE})")
        return cls(RunSpec.from_json(json.loads(path.read_text())), out, num_devices)

    def plan(self) -> str:
        """The run's length in words, saying how the asked ``total_env_steps`` was rounded.

        E.g. ``32 envs, 75 epochs of 640 env steps after a 2,048-step prefill: 50,048 env steps
        (48,000 asked, rounded up to whole epochs and to an evaluation every 5 epochs)``.
        """
        cfg, trainer = self.spec.train, self.trainer
        total = trainer.env_steps_after(trainer.num_epochs)
        words = (
            f"{cfg.num_envs} envs, {trainer.num_epochs} epochs of "
            f"{cfg.num_envs * cfg.steps_per_epoch:,} env steps after a "
            f"{trainer.env_steps_after(0):,}-step prefill: {total:,} env steps"
        )
        if total == cfg.total_env_steps:
            return words
        evals = f" and to an evaluation every {cfg.eval_every} epochs" if cfg.eval_every > 1 else ""
        return f"{words}\n  ({cfg.total_env_steps:,} asked, rounded up to whole epochs{evals})"

    @property
    def checkpoints(self) -> Path:
        """The checkpoint folder."""
        return self.out / CHECKPOINT_DIR

    def initial_state(self, console: bool = False) -> TrainState:
        """The latest checkpoint's state, or a fresh one (prefilled) from the run's seed.

        Args:
          console: say what is being done before it starts and how long it took: compiling and
            running the prefill is the first long wait of a run.
        """
        key = jax.random.PRNGKey(self.spec.train.seed)
        step = checkpoint.latest_step(self.checkpoints)
        t0 = time.perf_counter()
        if step is None:
            prefill = self.trainer.env_steps_after(0)
            _say(console, f"compiling and running the prefill ({prefill:,} random env steps)...")
            state = jax.block_until_ready(self._init(key, self.hparams))
        else:
            _say(console, f"restoring the checkpoint of epoch {step}...")
            target = sharding.abstract_state(self._sharded, self.trainer, self.hparams)
            state, _ = checkpoint.restore(self.checkpoints, step, target)
        _say(
            console,
            f"  done in {time.perf_counter() - t0:.1f} s; compiling the training epoch "
            f"({self.spec.train.steps_per_epoch} steps of {self.spec.train.num_envs} envs)...",
        )
        return state

    def run(
        self,
        *,
        console: bool = True,
        stop_after: int | None = None,
        time_limit_s: float | None = None,
    ) -> TrainState:
        """Trains until the last epoch, reporting and checkpointing on the way.

        Args:
          console: print one line per epoch.
          stop_after: stop after this many epochs of this call (for tests and staged runs).
          time_limit_s: stop after the first epoch that ends past this wall-clock budget; the state
            is checkpointed and the policy exported, and ``--resume`` continues the run.

        Returns:
          The final training state.
        """
        deadline = None if time_limit_s is None else time.monotonic() + time_limit_s
        cfg, trainer = self.spec.train, self.trainer
        state = self.initial_state(console)
        first = int(state.epoch)
        eval_key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1)
        # Rows between evaluations carry the eval keys as NaN, so every row has the same columns.
        no_eval = {k: float("nan") for k in jax.eval_shape(self._evaluate, state, eval_key)}
        total = trainer.env_steps_after(trainer.num_epochs)
        with progress.ProgressReporter(self.out, total_steps=total, console=console) as reporter:
            last = (
                trainer.num_epochs
                if stop_after is None
                else min(trainer.num_epochs, first + stop_after)
            )
            compiled_eval, level_shown = False, None
            for epoch in range(first, last):
                state, metrics = self._epoch(state, self.hparams)
                done = epoch + 1
                evaluated = done % cfg.eval_every == 0 or done == trainer.num_epochs
                if evaluated:
                    if not compiled_eval:  # its first call compiles: a wait of its own
                        _say(
                            console,
                            f"compiling and running the evaluation ({cfg.eval_envs} episodes of "
                            f"at most {cfg.eval_steps} steps)...",
                        )
                        compiled_eval = True
                    metrics.update(self._evaluate(state, jax.random.fold_in(eval_key, done)))
                else:
                    metrics.update(no_eval)
                metrics = jax.device_get(metrics)
                if evaluated:
                    self._keep_best(state, metrics)
                reporter.report(trainer.env_steps_after(done), metrics)
                level = metrics.get("train/curriculum_level")
                if level is not None and float(level) != level_shown:
                    level_shown = float(level)  # at the start, then wherever it rises
                    _say(console, "  " + curriculum.level_note(self.env, self.hparams, level_shown))
                out_of_time = deadline is not None and time.monotonic() > deadline
                if done % self.spec.checkpoint_every == 0 or done == last or out_of_time:
                    checkpoint.save(
                        self.checkpoints,
                        done,
                        state,
                        {"run": self.spec.to_json(), "env_steps": trainer.env_steps_after(done)},
                        max_to_keep=self.spec.keep_checkpoints,
                    )
                if out_of_time:
                    break
        self.export_policy(state)
        return state

    def best_evaluation(self) -> dict[str, float] | None:
        """The metrics of the best policy so far (`BEST_POLICY_FILE`), or None before any evaluation."""
        path = self.out / BEST_POLICY_FILE
        return policy_file.read_policy(path)[1]["evaluation"] if path.exists() else None

    def _keep_best(self, state: TrainState, metrics: Mapping[str, Any]) -> None:
        """Exports the policy to `BEST_POLICY_FILE` when this evaluation beats the best so far."""
        score = {
            "env_steps": self.trainer.env_steps_after(int(state.epoch)),
            "success_rate": float(metrics["eval/success_rate"]),
            "execution_time_s": float(metrics["eval/execution_time_s"]),
        }
        best = self.best_evaluation()
        if best is None or _rank(score) > _rank(best):
            self.export_policy(state, BEST_POLICY_FILE, evaluation=score)

    def export_policy(
        self,
        state: TrainState,
        name: str = POLICY_FILE,
        evaluation: Mapping[str, float] | None = None,
    ) -> Path:
        """Writes the actor and the observation normalizer for inference.

        Args:
          state: the training state to export.
          name: the file name in the run directory.
          evaluation: the evaluation metrics that chose this policy, kept in its metadata.
        """
        cfg = self.spec.train
        meta = {
            "scene": self.spec.scene,
            "mode": self.spec.mode,
            "env": dict(self.spec.env),
            "reward": dict(self.spec.reward),
            "obs_size": self.env.observation_size,
            "action_size": self.env.action_size,
            "actor_hidden": list(cfg.actor_hidden),
            "activation": cfg.activation,
            "normalize_obs": cfg.normalize_obs,
            "epoch": int(state.epoch),
        }
        if evaluation is not None:
            meta["evaluation"] = dict(evaluation)
        params = {"actor": state.agent.actor_params, "normalizer": state.normalizer}
        return policy_file.export_policy(self.out / name, jax.device_get(params), meta)


def _say(console: bool, line: str) -> None:
    if console:
        print(line, flush=True)


def _rank(evaluation: Mapping[str, float]) -> tuple[float, float]:
    """Orders evaluations: higher success first, then shorter execution time."""
    return evaluation["success_rate"], -evaluation["execution_time_s"]
