"""The TD3 training loop: `make_train(config, env) -> Trainer` of pure, jittable functions.

Built like purejaxrl's `make_train` and brax SAC's `train.py`: a static `TrainConfig` (shapes and
scan lengths) and a vmappable `Hparams` pytree (learning rates, noise, PER exponents) go in, and
out come pure functions of arrays:

- `init(key, hparams) -> TrainState`: networks, optimizer, buffer, env reset, then a prefill scan
  of uniform random actions (transitions stored, no learning).
- `epoch(state, hparams) -> (state, metrics)`: a `lax.scan` over `steps_per_epoch` vectorized env
  steps; each acts with exploration noise, steps the env, stores the transition (unless the env
  flagged NaN), updates the observation statistics and runs `updates_per_step` TD3 updates.
- `evaluate(state, key) -> metrics`: the deterministic policy on `eval_envs` fresh episodes.
- `train(key, hparams) -> (state, RunMetrics)`: the whole run, `init` then `num_evals` rounds of
  [`eval_every` epochs, `evaluate`], one pure function to `jax.jit` or `jax.vmap` (seeds, a
  population of hparams).

The agent layer stays env-agnostic: any brax `Env` is batched with
`td3x.sim.wrappers.AutoResetWrapper(VmapWrapper(env))`, which supplies `info["final_obs"]` (the last
observation before an automatic reset). Termination is `info.get("termination", done)`; the
metrics "success", "collision" and "nan" are read when the env provides them and are zero
otherwise. A truncated episode bootstraps (discount 1); a termination does not (discount 0); a
step flagged NaN is never stored.

Compile once: every value that may change between calls is an array in `TrainState` or `Hparams`;
shapes come only from `TrainConfig`. Jit an epoch with its input donated, so the buffer is updated
in place rather than copied: `epoch = jax.jit(trainer.epoch, donate_argnums=0)` (the state passed
in must not be used afterwards). `jax.jit(trainer.train)` needs no donation (it owns its state).

PRNG: the key given to `init` is split once into named keys (networks, env reset, per-env noise,
prefill, the carried key); every step splits the carried key again, and no key is used twice.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from td3x.agent import noise, prioritized, replay, td3
from td3x.agent.networks import (
    Networks,
    ObsNormalizer,
    init_normalizer,
    make_networks,
    normalize,
    update_normalizer,
)
from td3x.agent.td3 import Transition
from td3x.sim.wrappers import AutoResetWrapper, Env, State, brax_training, with_env_params
from td3x.training import curriculum, evaluation
from td3x.training.config import (
    Hparams,
    TrainConfig,
    check_config,
    default_hparams,
    example_transition,
    observation_size,
)
from td3x.training.evaluation import metric, safe_div
from td3x.training.state import RunMetrics, TrainState

__all__ = [
    "Hparams",
    "RunMetrics",
    "TrainConfig",
    "TrainState",
    "Trainer",
    "check_config",
    "default_hparams",
    "make_train",
]


@flax.struct.dataclass
class _StepStats:
    """Sums over the envs of one vectorized step (reduced into an epoch's metrics).

    Attributes:
        episodes: Episodes that ended at this step.
        episode_return: Sum of their undiscounted returns.
        episode_length: Sum of their lengths.
        successes: How many of them ended in success.
        collisions: How many of them ended in a collision.
        nans: How many of them ended because the env flagged NaN.
        shielded: How many envs' steps the env's safety shield changed (its "shield_intervened"
            metric; 0 without a shield).
        sigma: Mean exploration sigma over the envs.
        critic_loss: Mean critic loss over this step's TD3 updates.
        actor_loss: Mean of the latest actor loss over this step's updates.
        q_mean: Mean Q(s, a) over this step's updates.
    """

    episodes: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    successes: jax.Array
    collisions: jax.Array
    nans: jax.Array
    shielded: jax.Array
    sigma: jax.Array
    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array


@flax.struct.dataclass
class _Collected:
    """The outcome of one vectorized env step, after storage and bookkeeping.

    Attributes:
        state: The train state after the step (buffer, normalizer, episodes, counters).
        finished: (num_envs,) bool, the episode ended at this step.
        success: (num_envs,) float32 env "success" metric of this step (0 if not reported).
        collision: (num_envs,) float32 env "collision" metric (0 if not reported).
        nan: (num_envs,) float32 env "nan" metric (0 if not reported).
        shielded: (num_envs,) float32 env "shield_intervened" metric (0 if not reported).
        finished_return: (num_envs,) return of the episode that ended here, else 0.
        finished_length: (num_envs,) length of the episode that ended here, else 0.
    """

    state: TrainState
    finished: jax.Array
    success: jax.Array
    collision: jax.Array
    nan: jax.Array
    shielded: jax.Array
    finished_return: jax.Array
    finished_length: jax.Array


@dataclasses.dataclass(frozen=True)
class _Setup:
    """Static pieces shared by the trainer's functions.

    Attributes:
        config: The static settings.
        networks: Actor and critic modules.
        venv: The batched env, AutoResetWrapper(VmapWrapper(env)).
        eval_venv: The same for evaluation, over ``env.evaluation_env`` where the env has one (a
            training-only start curriculum is off there), else over env.
        eval_steps: Steps per evaluation episode.
        dt: Seconds per env step (env.dt, else 1.0) for eval/execution_time_s.
        prefill_iterations: Vectorized prefill steps.
        task_at: ``task_at(hparams, level)``, the training envs' parameters at a tolerance
            curriculum level (`TrainConfig.tolerance_curriculum`); None without a curriculum.
    """

    config: TrainConfig
    networks: Networks
    venv: Env
    eval_venv: Env
    eval_steps: int
    dt: float
    prefill_iterations: int
    task_at: Callable[[Hparams, jax.Array], Any] | None


# --- pieces of a step ---


def _env_steps(state: TrainState, num_envs: int) -> jax.Array:
    """Env steps so far as float32 (for schedules; exact up to 2**24)."""
    return state.iterations.astype(jnp.float32) * num_envs


def _policy_input(setup: _Setup, normalizer: ObsNormalizer, obs: jax.Array) -> jax.Array:
    """Observations as the networks see them: normalized when TrainConfig.normalize_obs."""
    return normalize(normalizer, obs) if setup.config.normalize_obs else obs


def _collect(setup: _Setup, state: TrainState, action: jax.Array) -> _Collected:
    """Steps the envs with `action`, stores valid transitions, updates statistics and episodes."""
    prev = state.env_state
    env_state = setup.venv.step(prev, action)
    termination = env_state.info.get("termination", env_state.done).astype(jnp.float32)
    nan = metric(env_state, "nan")
    transition = Transition(
        obs=prev.obs,
        action=action,
        reward=env_state.reward.astype(jnp.float32),
        next_obs=env_state.info["final_obs"],
        discount=1.0 - termination,
    )
    valid = nan == 0
    buffer = replay.insert(state.buffer, transition, valid)
    normalizer = state.normalizer
    if setup.config.normalize_obs:
        finite = jnp.all(jnp.isfinite(prev.obs), axis=-1)
        normalizer = update_normalizer(normalizer, prev.obs, mask=valid & finite)
    finished = env_state.done.astype(bool)
    episode_return = state.episode_return + jnp.where(valid, transition.reward, 0.0)
    episode_length = state.episode_length + 1
    new_state = state.replace(
        buffer=buffer,
        env_state=env_state,
        normalizer=normalizer,
        iterations=state.iterations + 1,
        episode_return=jnp.where(finished, 0.0, episode_return),
        episode_length=jnp.where(finished, 0, episode_length),
    )
    return _Collected(
        state=new_state,
        finished=finished,
        success=metric(env_state, "success"),
        collision=metric(env_state, "collision"),
        nan=nan,
        shielded=metric(env_state, "shield_intervened"),
        finished_return=jnp.where(finished, episode_return, 0.0),
        finished_length=jnp.where(finished, episode_length, 0),
    )


def _prefill_step(setup: _Setup, state: TrainState, _: None) -> tuple[TrainState, None]:
    """One vectorized step with uniform random actions in [-1, 1]; stores, never learns."""
    key, k_action = jax.random.split(state.key)
    shape = (setup.config.num_envs, setup.networks.action_size)
    action = jax.random.uniform(k_action, shape, jnp.float32, minval=-1.0, maxval=1.0)
    return _collect(setup, state.replace(key=key), action).state, None


def _sgd_step(
    setup: _Setup, hparams: Hparams, actor_step: bool | None, state: TrainState, key: jax.Array
) -> tuple[TrainState, dict[str, jax.Array]]:
    """Samples a batch (PER or uniform), normalizes it and runs one TD3 update.

    `actor_step` is `td3.update`'s: True or False fixes the delayed actor step statically, None
    leaves it to the traced update count.
    """
    config = setup.config
    k_sample, k_update = jax.random.split(key)
    beta = prioritized.beta_schedule(
        hparams.per_beta0, _env_steps(state, config.num_envs), hparams.per_beta_anneal_steps
    )
    sample = replay.sample(
        state.buffer, k_sample, config.batch_size, config.prioritized, hparams.per_alpha, beta
    )
    batch = sample.items.replace(
        obs=_policy_input(setup, state.normalizer, sample.items.obs),
        next_obs=_policy_input(setup, state.normalizer, sample.items.next_obs),
    )
    agent, metrics, td_error = td3.update(
        setup.networks,
        hparams.td3,
        state.agent,
        batch,
        sample.weights,
        k_update,
        config.policy_delay,
        actor_step,
    )
    buffer = state.buffer
    if config.prioritized:
        buffer = replay.update_priorities(buffer, sample.indices, td_error, hparams.per_eps)
    return state.replace(agent=agent, buffer=buffer), metrics


def _updates(
    setup: _Setup, hparams: Hparams, state: TrainState, keys: jax.Array
) -> tuple[TrainState, dict[str, jax.Array]]:
    """One env step's updates_per_step TD3 updates, one key each, in TD3's delayed order.

    Where `td3.has_static_schedule` holds, a scan over updates_per_step / policy_delay groups,
    each policy_delay - 1 critic steps and then one critic, actor and target step, every
    `actor_step` static: no traced predicate, so under `jax.vmap` the actor runs only on its own
    steps. Otherwise a scan of `td3.update`'s traced delay (a select under a batched vmap).
    """
    config = setup.config
    delay = config.policy_delay
    if not td3.has_static_schedule(config.updates_per_step, delay):
        return jax.lax.scan(functools.partial(_sgd_step, setup, hparams, None), state, keys)

    def group(state: TrainState, group_keys: jax.Array) -> tuple[TrainState, dict]:
        critic_only = functools.partial(_sgd_step, setup, hparams, False)
        state, first = jax.lax.scan(critic_only, state, group_keys[:-1])
        state, last = _sgd_step(setup, hparams, True, state, group_keys[-1])
        return state, jax.tree.map(lambda f, x: jnp.concatenate([f, x[None]]), first, last)

    grouped = keys.reshape(-1, delay, *keys.shape[1:])
    state, losses = jax.lax.scan(group, state, grouped)
    return state, jax.tree.map(lambda x: x.reshape(-1), losses)


def _sigma(setup: _Setup, state: TrainState, hparams: Hparams) -> jax.Array:
    """Exploration sigma per env, shape (num_envs,), at the current env-step count."""
    config = setup.config
    sigma = noise.exploration_sigma(
        config.noise_schedule,
        hparams.noise_start,
        hparams.noise_floor,
        hparams.noise_decay_steps,
        _env_steps(state, config.num_envs),
        state.noise_scales if config.per_env_noise else None,
    )
    return jnp.broadcast_to(sigma, (config.num_envs,))


def _train_step(
    setup: _Setup, hparams: Hparams, state: TrainState, _: None
) -> tuple[TrainState, _StepStats]:
    """Act with noise, step the envs, store, then updates_per_step TD3 updates."""
    key, k_act, k_update = jax.random.split(state.key, 3)
    sigma = _sigma(setup, state, hparams)
    obs = _policy_input(setup, state.normalizer, state.env_state.obs)
    mean_action = setup.networks.policy(state.agent.actor_params, obs)
    action = noise.exploration_action(k_act, mean_action, sigma)
    out = _collect(setup, state.replace(key=key), action)
    update_keys = jax.random.split(k_update, setup.config.updates_per_step)
    state, losses = _updates(setup, hparams, out.state, update_keys)
    finished = out.finished.astype(jnp.float32)
    stats = _StepStats(
        episodes=jnp.sum(finished),
        episode_return=jnp.sum(out.finished_return),
        episode_length=jnp.sum(out.finished_length).astype(jnp.float32),
        successes=jnp.sum(out.success * finished),
        collisions=jnp.sum(out.collision * finished),
        nans=jnp.sum(out.nan * finished),
        shielded=jnp.sum(out.shielded),
        sigma=jnp.mean(sigma),
        critic_loss=jnp.mean(losses["critic_loss"]),
        actor_loss=jnp.mean(losses["actor_loss"]),
        q_mean=jnp.mean(losses["q_mean"]),
    )
    return state, stats


# --- the trainer's functions ---


def _reset(setup: _Setup, key: jax.Array, hparams: Hparams, level: jax.Array) -> State:
    """The training envs' first states, carrying ``hparams.env`` (at the curriculum ``level``)."""
    state = setup.venv.reset(jax.random.split(key, setup.config.num_envs))
    if setup.task_at is not None:
        return with_env_params(state, setup.task_at(hparams, level))
    return state if hparams.env is None else with_env_params(state, hparams.env)


def _advance_curriculum(
    setup: _Setup, state: TrainState, hparams: Hparams, episodes: jax.Array, success: jax.Array
) -> TrainState:
    """The tolerance curriculum's next level (`curriculum.next_level`), put into the envs."""
    level = curriculum.next_level(setup.config, state.curriculum, episodes, success)
    env_state = with_env_params(state.env_state, setup.task_at(hparams, level))
    return state.replace(curriculum=level, env_state=env_state)


def _init(setup: _Setup, key: jax.Array, hparams: Hparams) -> TrainState:
    """`Trainer.init`: fresh networks, buffer, envs and per-env noise, then the prefill scan."""
    config, networks = setup.config, setup.networks
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    k_net, k_reset, k_noise, k_run = jax.random.split(key, 4)
    if config.per_env_noise:
        scales = noise.per_env_noise_scales(
            k_noise, config.num_envs, hparams.noise_low, hparams.noise_high
        )
    else:
        scales = jnp.ones((config.num_envs,), jnp.float32)
    level = jnp.float32(0.0 if setup.task_at is not None else 1.0)
    state = TrainState(
        agent=td3.init_td3_state(networks, k_net),
        buffer=replay.init_buffer(
            config.buffer_capacity,
            example_transition(networks.obs_size, networks.action_size),
            hparams.per_alpha if config.prioritized and config.per_sum_tree else None,
        ),
        env_state=_reset(setup, k_reset, hparams, level),
        normalizer=init_normalizer(networks.obs_size),
        noise_scales=scales,
        key=k_run,
        iterations=jnp.zeros((), jnp.int32),
        epoch=jnp.zeros((), jnp.int32),
        episode_return=jnp.zeros((config.num_envs,), jnp.float32),
        episode_length=jnp.zeros((config.num_envs,), jnp.int32),
        curriculum=level,
    )
    state, _ = jax.lax.scan(
        functools.partial(_prefill_step, setup), state, None, length=setup.prefill_iterations
    )
    return state


def _epoch(
    setup: _Setup, state: TrainState, hparams: Hparams
) -> tuple[TrainState, dict[str, jax.Array]]:
    """`Trainer.epoch`: steps_per_epoch training steps, reduced into "train/..." metrics.

    A buffer with a sum tree gets this epoch's `Hparams.per_alpha` first (one O(capacity)
    rebuild per epoch).
    """
    if replay.has_tree(state.buffer):
        state = state.replace(buffer=replay.with_tree_alpha(state.buffer, hparams.per_alpha))
    state, stats = jax.lax.scan(
        functools.partial(_train_step, setup, hparams),
        state,
        None,
        length=setup.config.steps_per_epoch,
    )
    total = jax.tree.map(jnp.sum, stats)
    beta = prioritized.beta_schedule(
        hparams.per_beta0,
        _env_steps(state, setup.config.num_envs),
        hparams.per_beta_anneal_steps,
    )
    metrics = {
        "train/episodes": total.episodes,
        "train/episode_return": safe_div(total.episode_return, total.episodes),
        "train/episode_length": safe_div(total.episode_length, total.episodes),
        "train/success_rate": safe_div(total.successes, total.episodes),
        "train/collision_rate": safe_div(total.collisions, total.episodes),
        "train/nan_episodes": total.nans,
        "train/shield_rate": total.shielded
        / (setup.config.steps_per_epoch * setup.config.num_envs),
        "train/critic_loss": jnp.mean(stats.critic_loss),
        "train/actor_loss": jnp.mean(stats.actor_loss),
        "train/q_mean": jnp.mean(stats.q_mean),
        "train/noise_scale": jnp.mean(stats.sigma),
        "train/per_beta": beta if setup.config.prioritized else jnp.zeros((), jnp.float32),
        "train/buffer_size": state.buffer.size.astype(jnp.float32),
    }
    if setup.task_at is not None:
        state = _advance_curriculum(
            setup, state, hparams, total.episodes, metrics["train/success_rate"]
        )
        metrics["train/curriculum_level"] = state.curriculum
    metrics = {k: v.astype(jnp.float32) for k, v in metrics.items()}
    return state.replace(epoch=state.epoch + 1), metrics


def _evaluate(setup: _Setup, state: TrainState, key: jax.Array) -> dict[str, jax.Array]:
    """`Trainer.evaluate`: eval_envs fresh episodes of the deterministic policy."""

    def policy(obs: jax.Array) -> jax.Array:
        return setup.networks.policy(
            state.agent.actor_params, _policy_input(setup, state.normalizer, obs)
        )

    return evaluation.evaluate(
        setup.eval_venv, policy, setup.config.eval_envs, setup.eval_steps, setup.dt, key
    )


def _eval_round(
    setup: _Setup, hparams: Hparams, state: TrainState, _: None
) -> tuple[TrainState, tuple[dict[str, jax.Array], dict[str, jax.Array]]]:
    """eval_every epochs, then an evaluation with a key split off the carried key."""
    state, train_metrics = jax.lax.scan(
        lambda s, _: _epoch(setup, s, hparams), state, None, length=setup.config.eval_every
    )
    key, k_eval = jax.random.split(state.key)
    state = state.replace(key=key)
    return state, (train_metrics, _evaluate(setup, state, k_eval))


def _train(
    setup: _Setup, num_evals: int, key: jax.Array, hparams: Hparams
) -> tuple[TrainState, RunMetrics]:
    """`Trainer.train`: init, then num_evals rounds of [eval_every epochs, evaluate]."""
    state = _init(setup, key, hparams)
    state, (train_metrics, eval_metrics) = jax.lax.scan(
        functools.partial(_eval_round, setup, hparams), state, None, length=num_evals
    )
    train_metrics = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), train_metrics)
    return state, RunMetrics(train=train_metrics, eval=eval_metrics)


# --- the public builder ---


@dataclasses.dataclass(frozen=True)
class Trainer:
    """Pure functions of one (config, env) pair, plus the run's derived lengths.

    Every function is jittable and vmappable: `jax.jit(trainer.train)`,
    `jax.vmap(trainer.train)(keys, hparams)` over seeds or a population,
    `jax.jit(trainer.epoch, donate_argnums=0)` for a loop that reports and checkpoints between
    epochs, `jax.jit(trainer.evaluate)`.
    """

    config: TrainConfig
    """The static settings the functions were built for."""
    networks: Networks
    """The actor and critic modules (apply the policy with `networks.policy`)."""
    init: Callable[[jax.Array, Hparams], TrainState]
    """`init(key, hparams) -> TrainState`: fresh state after the prefill."""
    epoch: Callable[[TrainState, Hparams], tuple[TrainState, dict[str, jax.Array]]]
    """`epoch(state, hparams) -> (state, metrics)`: steps_per_epoch steps with learning. Metrics,
    float32 scalars: "train/episodes" (episodes that ended in the epoch) and, over those (0 when
    none ended), "train/episode_return", "train/episode_length", "train/success_rate",
    "train/collision_rate"; "train/nan_episodes" (episodes ended by an env NaN flag; their
    last step is not stored); means over the epoch's updates of "train/critic_loss",
    "train/actor_loss" (latest actor step), "train/q_mean"; "train/noise_scale" (mean sigma
    over envs and steps); "train/per_beta" (beta at the epoch's end, 0 without PER);
    "train/buffer_size"; "train/shield_rate" (the fraction of env steps the env's safety shield
    changed, its "shield_intervened" metric; 0 without one); with a tolerance curriculum,
    "train/curriculum_level" (the level after the epoch; its success rate is at the level it ran at). Jit it as `jax.jit(trainer.epoch, donate_argnums=0)`."""
    evaluate: Callable[[TrainState, jax.Array], dict[str, jax.Array]]
    """`evaluate(state, key) -> metrics`: the deterministic policy pi(s) on eval_envs fresh
    episodes for eval_steps steps, each env's first episode only (masked after it ends).
    Metrics, float32 scalars: "eval/success_rate" (the env's "success" metric: its own task),
    "eval/collision_rate", "eval/episode_return", "eval/episode_length" (episodes still running
    at the end count eval_steps), "eval/execution_time_s" (mean length * env.dt over successful
    episodes, 0 if none; env.dt defaults to 1.0 when the env has none), and from the env's
    "executable" and "eq17" metrics at each first episode's end (zeros for an env without them,
    `td3x.sim.criteria`): "eval/executable_rate", "eval/executable_time_s" (as
    execution_time_s, over the executable arrivals), "eval/eq17_rate", "eval/eq17_time_s";
    "eval/shield_rate" (the fraction of first-episode steps the env's safety shield changed)."""
    train: Callable[[jax.Array, Hparams], tuple[TrainState, RunMetrics]]
    """`train(key, hparams) -> (state, RunMetrics)`: the whole run."""
    prefill_iterations: int
    """Vectorized prefill steps: ceil(prefill_env_steps / num_envs)."""
    num_epochs: int
    """Epochs in `train`: ceil((total_env_steps - prefill_iterations * num_envs) /
    (num_envs * steps_per_epoch)), rounded up to a multiple of eval_every (so the run may collect
    up to eval_every epochs' worth of steps more than total_env_steps)."""
    num_evals: int
    """Evaluations in `train`: num_epochs // eval_every."""
    eval_steps: int
    """Steps each evaluation runs: env.max_steps if the env has it, else config.eval_steps."""

    def env_steps_after(self, epochs: int) -> int:
        """Env steps (transitions) collected after a number of epochs, prefill included.

        Args:
            epochs: Completed epochs (e.g. `int(state.epoch)`).

        Returns:
            (prefill_iterations + epochs * steps_per_epoch) * num_envs, a Python int.
        """
        config = self.config
        return (self.prefill_iterations + epochs * config.steps_per_epoch) * config.num_envs


def make_train(config: TrainConfig, env: Env) -> Trainer:
    """Builds the trainer's pure functions for one static config and one env.

    Call `check_config(config, hparams, env)` first to get clear errors before any tracing.

    Args:
        config: Static settings.
        env: An unbatched brax Env with flat observations; it is batched here with
            `td3x.sim.wrappers.AutoResetWrapper(brax VmapWrapper(env))`. Evaluation runs on its
            ``evaluation_env`` attribute where it has one (`ArmReachEnv`), else on env.

    Returns:
        The `Trainer`.
    """
    networks = make_networks(
        observation_size(env),
        env.action_size,
        config.actor_hidden,
        config.critic_hidden,
        config.activation,
        config.matmul_dtype,
    )
    prefill_iterations = math.ceil(config.prefill_env_steps / config.num_envs)
    per_epoch = config.num_envs * config.steps_per_epoch
    remaining = config.total_env_steps - prefill_iterations * config.num_envs
    num_epochs = max(1, -(-remaining // per_epoch))
    num_evals = -(-num_epochs // config.eval_every)
    eval_steps = int(getattr(env, "max_steps", config.eval_steps))
    setup = _Setup(
        config=config,
        networks=networks,
        venv=AutoResetWrapper(brax_training.VmapWrapper(env)),
        eval_venv=AutoResetWrapper(brax_training.VmapWrapper(getattr(env, "evaluation_env", env))),
        eval_steps=eval_steps,
        dt=float(getattr(env, "dt", 1.0)),
        prefill_iterations=prefill_iterations,
        task_at=curriculum.task_at(env) if config.tolerance_curriculum else None,
    )
    return Trainer(
        config=config,
        networks=networks,
        init=functools.partial(_init, setup),
        epoch=functools.partial(_epoch, setup),
        evaluate=functools.partial(_evaluate, setup),
        train=functools.partial(_train, setup, num_evals),
        prefill_iterations=prefill_iterations,
        num_epochs=num_evals * config.eval_every,
        num_evals=num_evals,
        eval_steps=eval_steps,
    )
