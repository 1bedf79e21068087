"""A training run on disk: settings, the epoch loop, checkpoints, resume, progress, policy export.

`RunSpec` holds everything a run needs (scene, preset, the static `TrainConfig`, hyperparameters,
env and reward overrides) and is written to ``<out>/run.json`` before the first epoch, so
``td3x train --resume <out>`` rebuilds the very same run. The loop jits `Trainer.epoch` once, reports
metrics once per epoch and saves the whole `TrainState` every ``checkpoint_every`` epochs; a resumed
run continues from the latest complete checkpoint and ends bit-identical (on CPU) to one that was
never interrupted.

Layout of a run directory::

    run.json          the resolved settings
    checkpoints/      step_<epoch>/ with the whole training state (td3x.training.checkpoint)
    metrics.jsonl     one row per epoch (also metrics.csv and tb/ for TensorBoard)
    policy.msgpack    actor + observation normalizer for inference, written whenever a call ends
    policy_best.msgpack  the same for the evaluation with the highest success rate so far (ties go to
                      the shorter execution time); a run's success can fall late as it speeds up
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from td3x.evaluation import rollout
from td3x.sim import env as env_lib
from td3x.sim import reward
from td3x.training import checkpoint, progress, sharding
from td3x.training import loop as train

RUN_FILE = "run.json"
POLICY_FILE = "policy.msgpack"
BEST_POLICY_FILE = "policy_best.msgpack"
CHECKPOINT_DIR = "checkpoints"
_RUN_FORMAT = 1


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that defines a training run.

    Attributes:
      scene: bundled scene name or MJCF path.
      mode: ``kinematic`` or ``dynamic``.
      preset: the preset the settings started from (``paper`` or ``vanilla``), for the record.
      train: the static training settings.
      hparams: hyperparameter values by field name (TD3's and the trainer's).
      env: `td3x.make_env` overrides (filter, control period, pool, jitter...).
      reward: `td3x.sim.reward.RewardConfig` overrides.
      checkpoint_every: epochs between checkpoints (the last epoch always saves).
      keep_checkpoints: how many checkpoints to keep.
    """

    scene: str = "open"
    mode: str = "kinematic"
    preset: str = "paper"
    train: train.TrainConfig = dataclasses.field(default_factory=train.TrainConfig)
    hparams: Mapping[str, float] = dataclasses.field(default_factory=dict)
    env: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    reward: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    checkpoint_every: int = 10
    keep_checkpoints: int = 3

    def to_json(self) -> dict[str, Any]:
        """The spec as JSON-ready values."""
        out = dataclasses.asdict(self)
        out["format"] = _RUN_FORMAT
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunSpec:
        """Reads a spec written by `to_json`."""
        data = dict(data)
        data.pop("format", None)
        fields = {f.name: f for f in dataclasses.fields(train.TrainConfig)}
        cfg = {k: tuple(v) if isinstance(v, list) else v for k, v in data.pop("train").items()}
        unknown = sorted(set(cfg) - set(fields))
        if unknown:
            raise ValueError(f"run.json: unknown train settings {unknown}")
        env = {k: tuple(v) if isinstance(v, list) else v for k, v in data.pop("env", {}).items()}
        return cls(train=train.TrainConfig(**cfg), env=env, **data)


def resolve(
    preset: str,
    *,
    scene: str = "open",
    mode: str = "kinematic",
    train_overrides: Mapping[str, Any] | None = None,
    hparam_overrides: Mapping[str, float] | None = None,
    env_overrides: Mapping[str, Any] | None = None,
    reward_overrides: Mapping[str, Any] | None = None,
    checkpoint_every: int = 10,
) -> RunSpec:
    """Builds a spec: defaults, then the preset, then the explicit overrides (which win).

    Args:
      preset: ``paper`` or ``vanilla`` (`td3x.training.loop.PRESETS`).
      scene: bundled scene name or MJCF path.
      mode: ``kinematic`` or ``dynamic``.
      train_overrides: `TrainConfig` fields.
      hparam_overrides: `Hparams` / `TD3Hparams` fields.
      env_overrides: `td3x.make_env` keyword overrides.
      reward_overrides: `RewardConfig` fields.
      checkpoint_every: epochs between checkpoints.

    Returns:
      The resolved spec.

    Raises:
      ValueError: an unknown preset or field name.
    """
    train_overrides = dict(train_overrides or {})
    hparam_overrides = dict(hparam_overrides or {})
    known = {f.name for f in dataclasses.fields(train.TrainConfig)}
    unknown = sorted(set(train_overrides) - known)
    if unknown:
        raise ValueError(f"unknown train setting(s) {unknown}; known: {sorted(known)}")
    base = train.TrainConfig(**train_overrides)
    config, hparams, preset_env = train.apply_preset(preset, base, train.default_hparams())
    config = dataclasses.replace(config, **train_overrides)
    values = _hparam_values(hparams)
    values.update({k: float(v) for k, v in hparam_overrides.items()})
    train.default_hparams(**values)  # rejects unknown names now, not at the first epoch
    return RunSpec(
        scene=str(scene),
        mode=mode,
        preset=preset,
        train=config,
        hparams=values,
        env={**preset_env, **dict(env_overrides or {})},
        reward=dict(reward_overrides or {}),
        checkpoint_every=checkpoint_every,
    )


def resolve_settings(settings: Mapping[str, Any]) -> RunSpec:
    """`resolve` for settings in the layout of a ``td3x train --config`` file.

    Args:
      settings: top-level ``preset``, ``scene``, ``mode``, ``checkpoint_every`` and the sections
        ``train``, ``hparams``, ``env``, ``reward`` (each optional; other keys are ignored).

    Returns:
      The resolved spec.
    """
    return resolve(
        settings.get("preset", "paper"),
        scene=settings.get("scene", "open"),
        mode=settings.get("mode", "kinematic"),
        train_overrides=settings.get("train"),
        hparam_overrides=settings.get("hparams"),
        env_overrides=settings.get("env"),
        reward_overrides=settings.get("reward"),
        checkpoint_every=settings.get("checkpoint_every", 10),
    )


def _hparam_values(hparams: train.Hparams) -> dict[str, float]:
    """Flat field -> value, each float32 written as its shortest decimal (0.005, not 0.00499999)."""

    def short(v) -> float:
        return float(np.format_float_positional(np.float32(v), unique=True, trim="-"))

    flat = {k: short(v) for k, v in dataclasses.asdict(hparams.td3).items()}
    for f in dataclasses.fields(hparams):
        if f.name != "td3":
            flat[f.name] = short(getattr(hparams, f.name))
    return flat


def build_env(spec: RunSpec) -> env_lib.ArmReachEnv:
    """The run's environment."""
    overrides = dict(spec.env)
    if spec.reward:
        overrides["reward"] = reward.RewardConfig(**spec.reward)
    return env_lib.make_env(spec.scene, mode=spec.mode, **overrides)


class Run:
    """One training run bound to its output directory."""

    def __init__(self, spec: RunSpec, out: str | os.PathLike, num_devices: int | None = 1):
        """Builds the env and the trainer and checks every size before any work.

        Args:
          spec: the run's settings.
          out: the run directory.
          num_devices: devices to split the env batch and the buffer over (`td3x.training.sharding`);
            None means all. The results do not depend on it (up to float summation order), so a
            run may be resumed on another device count.
        """
        self.spec = spec
        self.out = Path(out)
        self.env = build_env(spec)
        self.hparams = train.default_hparams(**spec.hparams)
        train.check_config(spec.train, self.hparams, self.env)
        self.trainer = train.make_train(spec.train, self.env)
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

    @property
    def checkpoints(self) -> Path:
        """The checkpoint folder."""
        return self.out / CHECKPOINT_DIR

    def initial_state(self) -> train.TrainState:
        """The latest checkpoint's state, or a fresh one (prefilled) from the run's seed."""
        key = jax.random.PRNGKey(self.spec.train.seed)
        step = checkpoint.latest_step(self.checkpoints)
        if step is None:
            return self._init(key, self.hparams)
        target = sharding.abstract_state(self._sharded, self.trainer, self.hparams)
        state, _ = checkpoint.restore(self.checkpoints, step, target)
        return state

    def run(
        self,
        *,
        console: bool = True,
        stop_after: int | None = None,
        time_limit_s: float | None = None,
    ) -> train.TrainState:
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
        state = self.initial_state()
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
            for epoch in range(first, last):
                state, metrics = self._epoch(state, self.hparams)
                done = epoch + 1
                if done % cfg.eval_every == 0 or done == trainer.num_epochs:
                    metrics.update(self._evaluate(state, jax.random.fold_in(eval_key, done)))
                    self._keep_best(state, jax.device_get(metrics))
                else:
                    metrics.update(no_eval)
                reporter.report(trainer.env_steps_after(done), jax.device_get(metrics))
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
        return checkpoint.load_policy(path)[1]["evaluation"] if path.exists() else None

    def _keep_best(self, state: train.TrainState, metrics: Mapping[str, Any]) -> None:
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
        state: train.TrainState,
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
        return checkpoint.export_policy(self.out / name, jax.device_get(params), meta)


def _rank(evaluation: Mapping[str, float]) -> tuple[float, float]:
    """Orders evaluations: higher success first, then shorter execution time."""
    return evaluation["success_rate"], -evaluation["execution_time_s"]


def load_policy(path: str | os.PathLike):
    """Loads an exported policy (a ``policy.msgpack`` or a run directory holding one).

    Args:
      path: the policy file or its run directory.

    Returns:
      ``(policy, metadata)`` where ``policy(obs) -> action`` is the deterministic actor, jittable.
    """
    from td3x.agent import networks

    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.exists():
        raise ValueError(f"no exported policy at '{path}' (runs write it when they finish)")
    params, meta = checkpoint.load_policy(path)
    nets = networks.make_networks(
        meta["obs_size"],
        meta["action_size"],
        tuple(meta["actor_hidden"]),
        activation=meta["activation"],
    )
    norm = networks.ObsNormalizer(**{k: jnp.asarray(v) for k, v in params["normalizer"].items()})
    actor = jax.tree.map(jnp.asarray, params["actor"])
    return networks.ActorPolicy(nets, bool(meta["normalize_obs"]), actor, norm), meta


def evaluate_policy(path: str | os.PathLike, episodes: int = 64, seed: int = 0) -> dict[str, float]:
    """Scores an exported policy on fresh episodes of its own scene.

    Args:
      path: the policy file or its run directory.
      episodes: episodes to run, one per env, all at once.
      seed: key of the problem draw.

    Returns:
      success and collision rates, mean episode length and execution time of successes (s),
      mean final position (m) and orientation (rad) errors.
    """
    policy, meta = load_policy(path)
    env = env_for_policy(meta)
    return rollout.first_episode_stats(env, lambda obs, _key: policy(obs), episodes, seed)


def env_for_policy(meta: Mapping[str, Any], **overrides) -> env_lib.ArmReachEnv:
    """The env an exported policy was trained on, from its metadata (`load_policy`), for scoring.

    Its start curriculum, if any, is off: scoring uses the scene's own starts.

    Args:
      meta: the policy's metadata.
      **overrides: env options to replace (e.g. ``pool_size``).
    """
    options = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["env"].items()}
    options["start_curriculum"] = 0.0  # scoring uses the scene's own starts
    if meta["reward"]:
        options["reward"] = reward.RewardConfig(**meta["reward"])
    options.update(overrides)
    return env_lib.make_env(meta["scene"], mode=meta["mode"], **options)
