"""The comparison's learners: td3x, the paper's TD3, plain TD3, brax SAC and PPO.

td3x trains with the ``executable`` preset, the paper's TD3 with ``paper``, TD3 with ``vanilla``.
Each is trained here for S seeds (a TD3 variant's all at once, one vmapped program) or loaded
from ``td3x train`` run directories, and its deterministic policy pi(s) is rolled out on the
problem set by `td3x.evaluation.scoring.rollout_policy`, in its env as runs are scored
(`ArmReachEnv.evaluation_env`: td3x with the safety shield on). ``td3x_unshielded`` rolls td3x's
own policies out again with the shield off.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from td3x.agent import networks
from td3x.compare.runs import Context, Log, PlannerRun, failed_run, policy_run
from td3x.evaluation import policy_file, problems, scoring
from td3x.evaluation.problems import ProblemSet
from td3x.sim import env as env_lib
from td3x.sim import servo as servo_lib
from td3x.training.config import check_config, default_hparams
from td3x.training.loop import make_train
from td3x.training.settings import RunSpec, build_env, resolve

if TYPE_CHECKING:
    from td3x.compare.config import CompareConfig

PRESETS: dict[str, str] = {"td3x": "executable", "td3x_paper": "paper", "td3": "vanilla"}
"""The TD3 learners by planner id: the preset each trains with."""
_BRAX_TRAINERS = {"sac": "train_sac", "ppo": "train_ppo"}


def run_spec(config: CompareConfig, planner: str) -> RunSpec:
    """The `RunSpec` of a TD3 learner (`PRESETS`) under ``config``.

    Args:
      config: the comparison settings.
      planner: a key of `PRESETS`.

    Returns:
      The resolved spec (defaults, the preset, then the config's overrides).
    """
    spec = resolve(
        PRESETS[planner],
        scene=config.scene,
        mode=config.mode,
        train_overrides=config.train,
        hparam_overrides=config.hparams,
        env_overrides=config.env,
        reward_overrides=config.reward,
    )
    if planner != "td3x" or not config.td3x_servo:
        return spec
    return dataclasses.replace(
        spec,
        env={**spec.env, "servo": servo_lib.with_fields(spec.env.get("servo"), config.td3x_servo)},
    )


def train_td3_seeds(
    spec: RunSpec,
    env: env_lib.ArmReachEnv,
    seeds: Sequence[int],
    time_limit_s: float | None = None,
    log: Log | None = None,
) -> tuple[list[scoring.DeterministicPolicy], dict[str, Any]]:
    """Trains one TD3 configuration for several seeds at once and returns each seed's policy.

    Without a time limit the whole run is ``jax.jit(jax.vmap(trainer.train))`` over the seeds'
    keys (one compiled program, the hparams shared); with one, ``vmap(trainer.init)`` and then
    a compiled ``vmap(trainer.epoch)`` loop that stops after the first epoch past the limit. The
    limit counts from the end of init, prefill and compilation (``setup_s``), so a variant that
    compiles slower (PER) gets the same training time.

    Args:
      spec: the run's settings (`run_spec`).
      env: the env built from them (`build_env`).
      seeds: the seeds (``PRNGKey(seed)`` each).
      time_limit_s: the wall-clock budget, or None for the full run.
      log: progress sink.

    Returns:
      ``(policies, info)``: one deterministic policy per seed; info holds ``wall_time_s``,
      ``env_steps`` (per seed), ``epochs`` and, on the full run, each seed's final
      ``eval/success_rate`` from the trainer's own evaluation, with a limit ``setup_s``.
    """
    log = log or (lambda _line: None)
    hparams = default_hparams(**spec.hparams)
    check_config(spec.train, hparams, env)
    trainer = make_train(spec.train, env)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    began = time.perf_counter()
    info: dict[str, Any] = {"preset": spec.preset}
    if time_limit_s is None:
        state, metrics = jax.jit(jax.vmap(trainer.train, in_axes=(0, None)))(keys, hparams)
        state = jax.block_until_ready(state)
        epochs = trainer.num_epochs
        info["final_eval_success_rate"] = np.asarray(
            metrics.eval["eval/success_rate"][:, -1]
        ).tolist()
    else:
        state = jax.jit(jax.vmap(trainer.init, in_axes=(0, None)))(keys, hparams)
        epoch = jax.jit(jax.vmap(trainer.epoch, in_axes=(0, None)), donate_argnums=0)
        epoch = epoch.lower(state, hparams).compile()
        state = jax.block_until_ready(state)
        info["setup_s"] = time.perf_counter() - began
        deadline = time.perf_counter() + time_limit_s
        epochs = 0
        while epochs < trainer.num_epochs:
            state, metrics = epoch(state, hparams)
            epochs += 1
            if epochs % max(1, trainer.num_epochs // 10) == 0 or time.perf_counter() > deadline:
                rate = np.asarray(metrics["train/success_rate"]).round(2).tolist()
                log(f"  epoch {epochs}/{trainer.num_epochs}, train success per seed {rate}")
            if time.perf_counter() > deadline:
                break
        state = jax.block_until_ready(state)
    info.update(
        wall_time_s=time.perf_counter() - began,
        epochs=int(epochs),
        env_steps=trainer.env_steps_after(int(epochs)),
    )
    policies = networks.ActorPolicy.per_seed(
        trainer.networks, spec.train.normalize_obs, state.agent.actor_params, state.normalizer
    )
    return policies, info


def load_runs(
    run_dirs: Sequence[str | Path], ps: ProblemSet, servo: Mapping[str, Any] | None = None
) -> tuple[list[scoring.DeterministicPolicy], env_lib.ArmReachEnv, dict[str, Any]]:
    """Policies exported by ``td3x train`` runs (one per directory, one seed each) and their env.

    Args:
      run_dirs: run directories (or ``policy.msgpack`` files), all of one scene and env.
      ps: the problems they will be scored on (`problems.check_compatible` is enforced).
      servo: `ServoConfig` fields replacing the runs' own fine positioning (None: theirs).

    Returns:
      ``(policies, env, info)``: the env rebuilt from the first run's recorded settings.

    Raises:
      ValueError: no directory, runs with different env settings, or a set they cannot score.
    """
    if not run_dirs:
        raise ValueError("no run directories given")
    loaded = [policy_file.load_policy(d) for d in run_dirs]
    metas = [meta for _, meta in loaded]
    keys = ("scene", "mode", "env", "reward")
    if any({k: m[k] for k in keys} != {k: metas[0][k] for k in keys} for m in metas):
        raise ValueError(f"runs {list(map(str, run_dirs))} were trained with different settings")
    own = {"servo": servo_lib.with_fields(metas[0]["env"].get("servo"), servo)} if servo else {}
    env = policy_file.env_for_policy(metas[0], **own)
    problems.check_compatible(env, ps)
    info = {"run_dirs": [str(d) for d in run_dirs], "epochs": [m["epoch"] for m in metas], **own}
    return [policy for policy, _ in loaded], env, info


def env_key(spec: RunSpec) -> str:
    """The settings an env is built from, as a string (`Context.envs` keys)."""
    return json.dumps([spec.scene, spec.mode, spec.env, spec.reward], sort_keys=True, default=str)


def cached_env(envs: dict[str, env_lib.ArmReachEnv], spec: RunSpec) -> env_lib.ArmReachEnv:
    """The spec's env from the comparison's envs (`Context.envs`), built there the first time."""
    key = env_key(spec)
    if key not in envs:
        envs[key] = build_env(spec)
    return envs[key]


def run_td3(ctx: Context) -> PlannerRun:
    """td3x or TD3: trained here for every seed at once (`train_td3_seeds`), or loaded; scored.

    Args:
      ctx: the planner (a key of `PRESETS`), the comparison, and the run directories to load
        instead of training (one seed each).

    Returns:
      The run; a training that raises is scored as failures, with the error kept.
    """
    config, envs, log = ctx.config, ctx.envs, ctx.log
    if ctx.run_dirs:
        servo = config.td3x_servo if ctx.planner == "td3x" else None
        policies, env, info = load_runs(ctx.run_dirs, ctx.problem_set, servo)
        log(f"{ctx.name}: loaded {len(policies)} runs")
        return policy_run(ctx, env, policies, list(range(len(policies))), info)
    spec = run_spec(config, ctx.planner)
    env = cached_env(envs, spec)
    log(
        f"{ctx.name}: training {config.seeds} seeds at once (preset {spec.preset}, "
        f"{spec.train.total_env_steps:,} env steps each)"
    )
    try:
        policies, info = train_td3_seeds(
            spec, env, config.seed_list, config.train_time_limit_s, log
        )
    except Exception as exc:  # noqa: BLE001 (scored as failures, with the reason)
        error = f"training failed: {type(exc).__name__}: {exc}"
        log(f"{ctx.name}: {error}")
        return failed_run(ctx, config.seed_list, error)
    log(f"{ctx.name}: trained in {info['wall_time_s']:.1f} s, {info['env_steps']:,} steps")
    if config.td3x_servo and ctx.planner == "td3x":
        info["servo"] = spec.env["servo"]
    return policy_run(ctx, env.evaluation_env, policies, config.seed_list, info)


def run_unshielded(ctx: Context) -> PlannerRun:
    """td3x's own policies (its run just before) rolled out again with the safety shield off.

    Args:
      ctx: the comparison, with td3x's run among its runs.

    Returns:
      The run; every problem a failure, with the reason, when td3x's policies are not in memory
      (td3x taken from saved results: run td3x here, or load it with its run directories).
    """
    source = ctx.runs["td3x"]
    seeds = [row[0]["seed"] for row in source.scores]
    if source.policies is None:
        return failed_run(
            ctx, seeds, "td3x's policies are not in memory (its run was taken from saved results)"
        )
    spec = run_spec(ctx.config, "td3x")
    spec = dataclasses.replace(spec, env={**spec.env, "shield": False, "eval_shield": False})
    info = {"policies_of": "td3x", "preset": source.info.get("preset")}
    if "servo" in source.info:
        info["servo"] = source.info["servo"]
    env = cached_env(ctx.envs, spec).evaluation_env
    return policy_run(ctx, env, source.policies, seeds, info)


def run_brax(ctx: Context) -> PlannerRun:
    """Brax's SAC or PPO, trained for each seed (one after the other) in td3x's env; scored.

    Args:
      ctx: the planner (``sac`` or ``ppo``) and the comparison (its ``sac`` / ``ppo`` section:
        the trainer's arguments).

    Returns:
      The run; a seed whose training fails or returns no policy is scored as failures.
    """
    from td3x.baselines import brax_learners

    config, env, log, name = ctx.config, ctx.env, ctx.log, ctx.name
    trainer = getattr(brax_learners, _BRAX_TRAINERS[ctx.planner])
    kwargs = dict(config.sac if ctx.planner == "sac" else config.ppo)
    scores, trajectories, info = [], [], {"seeds": []}
    count = config.seeds if config.brax_seeds is None else config.brax_seeds
    for seed in config.seed_list[:count]:
        log(f"{name} seed {seed}: training {kwargs.get('num_timesteps')} steps")

        def progress(step: int, metrics: dict, seed: int = seed) -> None:
            value = metrics.get("eval/episode_success", math.nan)
            log(f"  {name} seed {seed}: step {step}, eval success {float(value):.2f}")

        try:
            result = trainer(env, seed=seed, progress_fn=progress, **kwargs)
            error = None if result.policy is not None else "training returned no policy"
        except Exception as exc:  # noqa: BLE001 (a baseline's crash is scored, not fatal)
            result, error = None, f"training failed: {type(exc).__name__}: {exc}"
        if error is not None:
            log(f"{name} seed {seed}: {error}")
            failed = failed_run(ctx, [seed], error)
            scores += failed.scores
            trajectories += failed.trajectories
            info["seeds"].append({"seed": seed, "error": error})
            continue
        info["seeds"].append(
            {"seed": seed, "wall_time_s": result.wall_time_s, "env_steps": result.env_steps}
        )
        run = policy_run(ctx, env, [result.policy], [seed], {})
        scores += run.scores
        trajectories += run.trajectories
    return PlannerRun(ctx.planner, scores, trajectories, info)
