"""Brax's SAC and PPO trained on a td3x env: the baselines users would pick instead of td3x's TD3.

`train_sac` and `train_ppo` run `brax.training.agents.sac.train` / `ppo.train` on a td3x env
(`td3x.make_env(...)`) with the settings stated in their arguments and return a `BaselineResult`:
a deterministic, jittable policy ``policy(obs) -> action`` in [-1, 1] (one observation or a batch),
the metrics of every ``progress_fn`` call (env steps, wall-clock seconds, brax's ``training/sps``
and its evaluation), the wall time and the env steps taken.

Episode ends, made correct for brax's trainers (`wrap_for_brax`, used as brax's ``wrap_env_fn``):

- The td3x env sets ``done`` on termination (success, collision, NaN) *and* on its step limit, with
  ``info["termination"]`` and ``info["truncation"]`` apart. brax's ``EpisodeWrapper`` sets
  ``truncation = 1 - done`` where its own step count reaches ``episode_length``: fed the env's own
  ``done`` it would mark every time-limit end as a termination (truncation 0), and SAC would learn
  a zero value there. `TerminationDoneWrapper` therefore hands brax ``done = termination`` only, and
  ``EpisodeWrapper(episode_length=env.max_steps, action_repeat=1)`` adds the time limit back with
  the right flag: SAC masks the critic loss of truncated steps, PPO cuts its GAE there.
- brax's ``AutoResetWrapper`` restarts each env from its very first state forever (num_envs
  problems in all). `FreshAutoResetWrapper` (td3x's auto-reset, plus the episode step counter reset)
  draws a fresh problem from the pool at every episode end, as td3x's trainer does, so every method
  trains and is evaluated on the same distribution of problems.

brax's evaluator runs ``num_eval_envs`` fresh episodes with the deterministic policy; its
``eval/episode_success`` is the success rate (the env's ``success`` metric is 1 on the step that
ends a successful episode, and brax sums metrics over each env's first episode only).

Early stop: a ``progress_fn`` that raises `StopTraining` ends the run after that evaluation. PPO
then returns the policy of that evaluation (brax hands its parameters to ``policy_params_fn``);
brax's SAC exposes no parameters before it returns, so a SAC run stopped early has ``policy=None``.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from td3x.sim.wrappers import AutoResetWrapper, Env, State, Wrapper, brax_training

ProgressFn = Callable[[int, dict[str, Any]], None]
"""``progress_fn(env_steps, metrics)``, called by brax after each evaluation."""


def _replicate(value: Any, devices: Sequence[Any]) -> Any:
    """``jax.device_put_replicated``: ``value`` stacked once per device, sharded over them."""
    mesh = jax.sharding.Mesh(list(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))
    return jax.tree.map(
        lambda x: jax.device_put(jnp.stack([jnp.asarray(x)] * len(devices)), sharding), value
    )


def ensure_brax_compat() -> None:
    """Gives jax >= 0.10 back the ``jax.device_put_replicated`` that brax 0.14.2's trainers call.

    Only adds the function where this jax lacks it (jax 0.9 keeps its own). With the shim the
    CPU suite passes on jax 0.10.2, and brax SAC and PPO trained and evaluated on the GPU host's
    jax 0.11.2 (`experiments/README.md`, the shelf comparison).
    """
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = _replicate


class StopTraining(Exception):  # noqa: N818 (a control-flow signal, not an error)
    """Raised by a ``progress_fn`` to end a baseline run after the current evaluation."""


@dataclasses.dataclass(frozen=True)
class BaselineResult:
    """What a baseline run returns.

    Attributes:
      policy: deterministic ``policy(obs) -> action`` in [-1, 1], jittable, for one observation
        (obs_size,) or a batch (B, obs_size); None only for a SAC run stopped early.
      metrics: one dict per ``progress_fn`` call: ``step`` (env steps), ``wall_s`` (seconds since
        the call started, compiles included) and brax's metrics as floats.
      wall_time_s: seconds the whole call took, compiles included.
      env_steps: env steps (transitions) taken, the last reported step.
      stopped_early: a ``progress_fn`` raised `StopTraining`.
    """

    policy: Callable[[jax.Array], jax.Array] | None
    metrics: list[dict[str, float]]
    wall_time_s: float
    env_steps: int
    stopped_early: bool


class TerminationDoneWrapper(Wrapper):
    """Sets ``done`` to the env's ``info["termination"]``, leaving the time limit to brax.

    Metrics that wrappers outside added to the state (brax's evaluator adds ``reward``) are carried
    over, since the td3x env builds its metrics afresh each step and brax scans over steps.
    """

    def step(self, state: State, action: jax.Array) -> State:
        """Steps the env and keeps only true terminations in ``done``."""
        new = self.env.step(state, action)
        return new.replace(
            done=new.info["termination"].astype(new.done.dtype),
            metrics={**state.metrics, **new.metrics},
        )


class FreshAutoResetWrapper(AutoResetWrapper):
    """td3x's auto-reset (a fresh pool problem per episode) under brax's ``EpisodeWrapper``.

    Also zeroes the episode step counter ``info["steps"]`` of envs that ended at the previous step,
    as brax's own auto-reset does, so the time limit counts from each new episode.
    """

    def step(self, state: State, action: jax.Array) -> State:
        """Resets the step counters of ended episodes, then steps and auto-resets."""
        if "steps" in state.info:
            info = dict(state.info)
            info["steps"] = jnp.where(state.done > 0, 0.0, info["steps"])
            state = state.replace(info=info)
        return super().step(state, action)


def wrap_for_brax(
    env: Env,
    episode_length: int,
    action_repeat: int = 1,
    randomization_fn: Callable | None = None,
) -> Wrapper:
    """The brax training wrapper stack for a td3x env (pass as brax's ``wrap_env_fn``).

    FreshAutoReset(EpisodeWrapper(VmapWrapper(TerminationDone(env)), episode_length, 1)).

    Args:
      env: an unbatched td3x env (``info`` with ``termination``).
      episode_length: brax's time limit; give ``env.max_steps``.
      action_repeat: must be 1 (a td3x step is one control period).
      randomization_fn: must be None (td3x randomizes obstacles itself, ``obstacle_jitter``).

    Returns:
      The batched, auto-resetting env brax's trainers step.

    Raises:
      ValueError: action_repeat is not 1 or a randomization_fn is given.
    """
    if action_repeat != 1:
        raise ValueError(f"action_repeat must be 1 for a td3x env, got {action_repeat}")
    if randomization_fn is not None:
        raise ValueError("randomization_fn is not supported; use the env's obstacle_jitter")
    wrapped = brax_training.VmapWrapper(TerminationDoneWrapper(env))
    return FreshAutoResetWrapper(brax_training.EpisodeWrapper(wrapped, episode_length, 1))


def _deterministic_policy(make_policy: Callable, params: Any) -> Callable[[jax.Array], jax.Array]:
    inference = make_policy(params, deterministic=True)
    key = jax.random.PRNGKey(0)  # unused by the deterministic mode, required by brax's signature

    def policy(obs: jax.Array) -> jax.Array:
        action, _ = inference(obs, key)
        return jnp.clip(action, -1.0, 1.0)

    return policy


def _recorder(
    start: float, progress_fn: ProgressFn | None
) -> tuple[list[dict[str, float]], ProgressFn]:
    records: list[dict[str, float]] = []

    def record(step: int, metrics: dict[str, Any]) -> None:
        row = {"step": float(step), "wall_s": time.perf_counter() - start}
        row.update({k: float(v) for k, v in metrics.items() if jnp.ndim(v) == 0})
        records.append(row)
        if progress_fn is not None:
            progress_fn(int(step), metrics)

    return records, record


def _env_args(env: Env) -> dict[str, Any]:
    """How a td3x env goes into brax's trainers: our wrappers, its step limit, no repeat.

    brax evaluates on the env's `evaluation_env` (no start curriculum) where it has one.
    """
    return {
        "environment": env,
        "eval_env": getattr(env, "evaluation_env", env),
        "episode_length": env.max_steps,
        "wrap_env_fn": wrap_for_brax,
        "action_repeat": 1,
    }


def train_sac(  # noqa: PLR0913 (brax's settings, stated one by one)
    env: Env,
    num_timesteps: int,
    seed: int = 0,
    num_envs: int = 128,
    batch_size: int = 256,
    grad_updates_per_step: int = 1,
    hidden_layer_sizes: Sequence[int] = (256, 256),
    learning_rate: float = 3e-4,
    discounting: float = 0.99,
    tau: float = 0.005,
    reward_scaling: float = 1.0,
    min_replay_size: int = 8192,
    max_replay_size: int = 1_000_000,
    normalize_observations: bool = True,
    num_evals: int = 10,
    num_eval_envs: int = 128,
    progress_fn: ProgressFn | None = None,
) -> BaselineResult:
    """Trains brax's SAC on a td3x env (episode_length = env.max_steps, action_repeat 1).

    Args:
      env: an unbatched td3x env (`td3x.make_env`).
      num_timesteps: env steps to train for, prefill included.
      seed: brax's seed.
      num_envs: parallel envs (one actor step = num_envs transitions).
      batch_size: transitions per gradient update.
      grad_updates_per_step: gradient updates per actor step (the update-to-data ratio, as td3x's
        ``updates_per_step``).
      hidden_layer_sizes: hidden widths of both the policy and the Q networks.
      learning_rate: Adam step of the policy and Q networks.
      discounting: gamma.
      tau: Polyak coefficient of the target Q networks.
      reward_scaling: factor on rewards in the critic target.
      min_replay_size: transitions collected by the random-free prefill before learning.
      max_replay_size: replay capacity.
      normalize_observations: running-statistics observation normalization.
      num_evals: evaluations (brax splits training into num_evals - 1 epochs).
      num_eval_envs: fresh episodes per evaluation.
      progress_fn: called as ``progress_fn(env_steps, metrics)`` after each evaluation; it may
        raise `StopTraining`.

    Returns:
      The `BaselineResult`.
    """
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    ensure_brax_compat()

    start = time.perf_counter()
    records, record = _recorder(start, progress_fn)
    policy, stopped = None, False
    try:
        make_policy, params, _ = sac.train(
            **_env_args(env),
            num_timesteps=num_timesteps,
            num_envs=num_envs,
            num_eval_envs=num_eval_envs,
            learning_rate=learning_rate,
            discounting=discounting,
            seed=seed,
            batch_size=batch_size,
            num_evals=num_evals,
            normalize_observations=normalize_observations,
            reward_scaling=reward_scaling,
            tau=tau,
            min_replay_size=min_replay_size,
            max_replay_size=max_replay_size,
            grad_updates_per_step=grad_updates_per_step,
            deterministic_eval=True,
            network_factory=functools.partial(
                sac_networks.make_sac_networks, hidden_layer_sizes=tuple(hidden_layer_sizes)
            ),
            progress_fn=record,
        )
        policy = _deterministic_policy(make_policy, params)
    except StopTraining:
        stopped = True
    return BaselineResult(
        policy=policy,
        metrics=records,
        wall_time_s=time.perf_counter() - start,
        env_steps=int(records[-1]["step"]) if records else 0,
        stopped_early=stopped,
    )


def train_ppo(  # noqa: PLR0913 (brax's settings, stated one by one)
    env: Env,
    num_timesteps: int,
    seed: int = 0,
    num_envs: int = 256,
    batch_size: int = 256,
    num_minibatches: int = 8,
    unroll_length: int = 10,
    num_updates_per_batch: int = 4,
    policy_hidden_layer_sizes: Sequence[int] = (256, 256),
    value_hidden_layer_sizes: Sequence[int] = (256, 256),
    learning_rate: float = 3e-4,
    entropy_cost: float = 1e-3,
    discounting: float = 0.99,
    reward_scaling: float = 1.0,
    normalize_observations: bool = True,
    num_evals: int = 10,
    num_eval_envs: int = 128,
    progress_fn: ProgressFn | None = None,
) -> BaselineResult:
    """Trains brax's PPO on a td3x env (episode_length = env.max_steps, action_repeat 1).

    One PPO iteration collects batch_size * num_minibatches * unroll_length env steps
    (batch_size * num_minibatches must be a multiple of num_envs) and makes
    num_updates_per_batch passes of num_minibatches gradient steps over them.

    Args:
      env: an unbatched td3x env (`td3x.make_env`).
      num_timesteps: env steps to train for.
      seed: brax's seed.
      num_envs: parallel envs.
      batch_size: trajectories (of unroll_length steps) per minibatch.
      num_minibatches: minibatches per pass.
      unroll_length: steps per trajectory.
      num_updates_per_batch: passes over each collected batch.
      policy_hidden_layer_sizes: hidden widths of the policy network.
      value_hidden_layer_sizes: hidden widths of the value network.
      learning_rate: Adam step.
      entropy_cost: weight of the entropy bonus.
      discounting: gamma.
      reward_scaling: factor on rewards.
      normalize_observations: running-statistics observation normalization.
      num_evals: evaluations (brax splits training into num_evals - 1 epochs).
      num_eval_envs: fresh episodes per evaluation.
      progress_fn: called as ``progress_fn(env_steps, metrics)`` after each evaluation; it may
        raise `StopTraining`.

    Returns:
      The `BaselineResult` (after an early stop, the policy of the last evaluation).
    """
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    ensure_brax_compat()

    start = time.perf_counter()
    records, record = _recorder(start, progress_fn)
    latest: dict[str, Any] = {}

    def keep_params(step: int, make_policy: Callable, params: Any) -> None:
        latest.update(make_policy=make_policy, params=params)

    stopped = False
    try:
        ppo.train(
            **_env_args(env),
            num_timesteps=num_timesteps,
            num_envs=num_envs,
            learning_rate=learning_rate,
            entropy_cost=entropy_cost,
            discounting=discounting,
            unroll_length=unroll_length,
            batch_size=batch_size,
            num_minibatches=num_minibatches,
            num_updates_per_batch=num_updates_per_batch,
            normalize_observations=normalize_observations,
            reward_scaling=reward_scaling,
            seed=seed,
            num_evals=num_evals,
            num_eval_envs=num_eval_envs,
            deterministic_eval=True,
            network_factory=functools.partial(
                ppo_networks.make_ppo_networks,
                policy_hidden_layer_sizes=tuple(policy_hidden_layer_sizes),
                value_hidden_layer_sizes=tuple(value_hidden_layer_sizes),
            ),
            progress_fn=record,
            policy_params_fn=keep_params,
        )
    except StopTraining:
        stopped = True
    policy = (
        _deterministic_policy(latest["make_policy"], latest["params"])
        if "params" in latest
        else None
    )
    return BaselineResult(
        policy=policy,
        metrics=records,
        wall_time_s=time.perf_counter() - start,
        env_steps=int(records[-1]["step"]) if records else 0,
        stopped_early=stopped,
    )
