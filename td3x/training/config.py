"""What a trainer is built from: the static `TrainConfig`, the vmappable `Hparams`, their checks.

`TrainConfig` holds shapes, scan lengths and switches (changing one recompiles); `Hparams` holds
float32 arrays (learning rates, noise, PER exponents) that `jax.vmap` can stack for seeds or a
population. `check_config` refuses, in Python and before any tracing, a pair that cannot run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from td3x.agent import noise, replay, td3
from td3x.agent.networks import MATMUL_DTYPES, get_activation
from td3x.agent.td3 import TD3Hparams, Transition
from td3x.sim.wrappers import Env

GIB: int = 2**30
"""Bytes per unit of `TrainConfig.memory_budget_gb` (GiB)."""


# --- configuration ---


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static training settings: shapes, scan lengths and switches (changing one recompiles)."""

    num_envs: int = 64
    """Parallel environments stepped together (one vectorized env step = num_envs transitions)."""
    total_env_steps: int = 1_000_000
    """Environment transitions to collect in the whole run, prefill included (the run may go a
    little past it: see `Trainer.num_epochs`)."""
    steps_per_epoch: int = 50
    """Vectorized env steps per jitted epoch (num_envs * steps_per_epoch transitions)."""
    prefill_env_steps: int = 10_000
    """Transitions collected with uniform random actions before learning starts, >= batch_size
    (rounded up to a whole number of vectorized steps)."""
    updates_per_step: int = 4
    """Update-to-data ratio: TD3 gradient steps per vectorized env step, an int >= 1."""
    batch_size: int = 512
    """Transitions per sampled minibatch, <= buffer_capacity."""
    buffer_capacity: int = 1_000_000
    """Replay buffer slots; the oldest transitions are overwritten once it is full."""
    policy_delay: int = 2
    """Critic updates per actor (and target) update, TD3's d, an int >= 1. Keep updates_per_step
    a multiple of it: then each env step's updates are static groups of d critic steps ending in
    the actor step (`td3.has_static_schedule`), and a vmapped population runs the actor only on
    those steps; otherwise the delay follows the traced update count, which a vmap over stacked
    states (`compare.learners`' time-limited runs) turns into a select that runs the actor on
    every update."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden-layer widths of the actor pi(s)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden-layer widths of each twin critic Q_i(s, a)."""
    activation: str = "relu"
    """Hidden activation of all networks, a key of `td3x.agent.networks.ACTIVATIONS`."""
    matmul_dtype: str = "float32"
    """Operand dtype of every network matmul, one of `td3x.agent.networks.MATMUL_DTYPES`:
    "bfloat16" rounds the operands to bfloat16 and accumulates in float32 (parameters,
    optimizer state and gradients stay float32). Off by default: whether learning per env step
    holds under it is not measured yet (GPU work owed, issue 29)."""
    normalize_obs: bool = True
    """Standardize observations with running statistics (for acting and for updates)."""
    prioritized: bool = False
    """Prioritized experience replay (PER, proportional) instead of uniform sampling."""
    per_sum_tree: bool = False
    """With PER, draw from a sum tree of p^alpha kept in the buffer (O(batch log capacity) per
    draw) instead of re-deriving a two-level CDF over the whole buffer (O(capacity)); the same
    distribution. Alpha stays `Hparams.per_alpha`, set into the tree at every epoch's start
    (`td3x.agent.prioritized` says why), so it may change between epochs but not within one."""
    noise_schedule: str = "constant"
    """Exploration-noise decay ("dynamic noise attenuation"): one of `td3x.agent.noise.SCHEDULES`,
    "constant", "linear", "exponential" or "cosine", over env steps."""
    per_env_noise: bool = False
    """FastTD3-style per-environment noise: each env's sigma is drawn once in
    [Hparams.noise_low, Hparams.noise_high] and follows the schedule's relative decay."""
    tolerance_curriculum: bool = False
    """Tighten the env's task as training succeeds: the training envs start at the loosest task
    (the env's ``tightened`` at level 0) and go curriculum_step further after every epoch whose
    training success rate reaches curriculum_success, up to the env's own task (level 1).
    Evaluation always runs the env's own task. Needs an env with a ``tightened(params, level)``
    method and ``params`` (`td3x.sim.env.ArmReachEnv`)."""
    curriculum_success: float = 0.5
    """Training success rate (over the episodes that ended in an epoch) that moves the tolerance
    curriculum on, in (0, 1]."""
    curriculum_step: float = 0.1
    """How far one successful epoch tightens the task, in (0, 1] of the way."""
    eval_every: int = 10
    """Epochs between evaluations; the run is a whole number of such rounds."""
    eval_envs: int = 64
    """Fresh episodes (one per env) run by each evaluation."""
    eval_steps: int = 200
    """Evaluation episode length, used only when the env has no `max_steps` attribute."""
    memory_budget_gb: float = 8.0
    """Device memory (GiB) the replay buffer and one sampled batch may use; checked before jit."""
    seed: int = 0
    """Root seed for callers (the CLI): the run's key is `jax.random.PRNGKey(seed)`, given to
    `init` / `train`; the trainer itself never reads it."""


@flax.struct.dataclass
class Hparams:
    """Vmappable hyperparameters: every leaf a float32 scalar (or stacked for a population).

    Build with `default_hparams(**overrides)`; a population is a stack of them along axis 0.
    """

    td3: TD3Hparams
    """TD3's learning rates, gamma, tau and target smoothing noise."""
    noise_start: jax.Array
    """Exploration sigma at env step 0 (in units of the [-1, 1] action)."""
    noise_floor: jax.Array
    """Lowest exploration sigma, reached after noise_decay_steps (0 <= floor <= start)."""
    noise_decay_steps: jax.Array
    """Env steps (transitions, prefill included) over which the schedule decays, >= 1."""
    noise_low: jax.Array
    """Lower end of the per-env sigma range (used when TrainConfig.per_env_noise)."""
    noise_high: jax.Array
    """Upper end of the per-env sigma range (used when TrainConfig.per_env_noise)."""
    per_alpha: jax.Array
    """PER priority exponent alpha >= 0: P(i) ~ p_i^alpha (0 is uniform)."""
    per_beta0: jax.Array
    """PER importance-sampling exponent beta at env step 0, in [0, 1], annealed to 1."""
    per_eps: jax.Array
    """PER priority offset eps > 0: p_i = |delta_i| + eps."""
    per_beta_anneal_steps: jax.Array
    """Env steps over which beta rises linearly from per_beta0 to 1, >= 1."""
    env: Any = None
    """Per-run env parameters (the env's, e.g. `td3x.sim.env_state.EnvParams`: reward weights, filter
    coefficients) that `init` puts into every training env's state
    (`td3x.sim.wrappers.with_env_params`), so a population can vary them; None: the env steps
    with its own. Evaluation always runs on the env's own (its task is the yardstick)."""


_HPARAM_DEFAULTS: dict[str, float] = {
    "noise_start": 0.1,
    "noise_floor": 0.05,
    "noise_decay_steps": 1_000_000.0,
    "noise_low": noise.FASTTD3_SIGMA_LOW,
    "noise_high": noise.FASTTD3_SIGMA_HIGH,
    "per_alpha": 0.6,
    "per_beta0": 0.4,
    "per_eps": 1e-6,
    "per_beta_anneal_steps": 1_000_000.0,
}
_TD3_FIELDS: frozenset[str] = frozenset(f.name for f in dataclasses.fields(TD3Hparams))
HPARAM_FIELDS: tuple[str, ...] = tuple(_HPARAM_DEFAULTS)
"""The trainer's own float hyperparameters (a run's ``hparams`` section also takes TD3's)."""


def default_hparams(**overrides: Any) -> Hparams:
    """Hyperparameters as float32 scalars, with overrides.

    TD3 fields may be given by name (`actor_lr=1e-3`) or whole (`td3=td3.default_hparams(...)`);
    ``env`` takes the env's per-run parameters (default None: the env's own).
    Defaults: TD3's (`td3x.agent.td3.TD3Hparams`), sigma 0.1 (floor 0.05, decayed over 1e6 env steps
    when the schedule is not "constant"), FastTD3's per-env range [0.001, 0.4], PER alpha 0.6,
    beta0 0.4 (annealed over 1e6 env steps), eps 1e-6.

    Args:
        **overrides: Field values of `Hparams` or of `TD3Hparams`.

    Returns:
        An `Hparams` whose every leaf is a float32 array.

    Raises:
        ValueError: On a name that is neither an `Hparams` nor a `TD3Hparams` field.
    """
    unknown = sorted(set(overrides) - set(_HPARAM_DEFAULTS) - _TD3_FIELDS - {"td3", "env"})
    if unknown:
        known = sorted(set(_HPARAM_DEFAULTS) | _TD3_FIELDS)
        raise ValueError(f"unknown hyperparameter(s) {unknown}; known: {known}")
    td3_overrides = {k: v for k, v in overrides.items() if k in _TD3_FIELDS}
    td3_hparams = overrides.get("td3", td3.TD3Hparams())
    td3_hparams = td3.default_hparams(**{**dataclasses.asdict(td3_hparams), **td3_overrides})
    values = {**_HPARAM_DEFAULTS, **{k: v for k, v in overrides.items() if k in _HPARAM_DEFAULTS}}
    floats = {k: jnp.asarray(v, jnp.float32) for k, v in values.items()}
    return Hparams(td3=td3_hparams, env=overrides.get("env"), **floats)


# --- checks, in Python before jit ---


def _require_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"TrainConfig.{name} must be an int >= {minimum}, got {value!r}")


def _require_all(name: str, value: Any, ok: Callable[[np.ndarray], np.ndarray], rule: str) -> None:
    array = np.asarray(value, np.float64)
    if not np.all(np.isfinite(array)) or not np.all(ok(array)):
        raise ValueError(f"Hparams.{name} must be finite and {rule}, got {array}")


def example_transition(obs_size: int, action_size: int) -> Transition:
    """The shapes and dtypes of one stored transition (for buffer sizing).

    Args:
        obs_size: Observation dimension.
        action_size: Action dimension.

    Returns:
        A `Transition` of `jax.ShapeDtypeStruct`s.
    """
    f32 = jnp.float32
    return Transition(
        obs=jax.ShapeDtypeStruct((obs_size,), f32),
        action=jax.ShapeDtypeStruct((action_size,), f32),
        reward=jax.ShapeDtypeStruct((), f32),
        next_obs=jax.ShapeDtypeStruct((obs_size,), f32),
        discount=jax.ShapeDtypeStruct((), f32),
    )


def _check_curriculum(config: TrainConfig, env: Env) -> None:
    """Refuses a tolerance curriculum the env cannot run or whose rates make no sense."""
    if not (callable(getattr(env, "tightened", None)) and hasattr(env, "params")):
        raise ValueError(
            "TrainConfig.tolerance_curriculum needs an env with a tightened(params, level) method "
            f"and params (td3x.sim.env.ArmReachEnv); {type(env).__name__} has none"
        )
    for name in ("curriculum_success", "curriculum_step"):
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value <= 1:
            raise ValueError(f"TrainConfig.{name} must be in (0, 1], got {value!r}")


def check_config(config: TrainConfig, hparams: Hparams, env: Env) -> None:
    """Refuses, before any work starts, a configuration that cannot run.

    Checks the static sizes, the network settings, the TD3 hyperparameters
    (`td3.validate_hparams`), the noise schedule (`noise.validate_noise_schedule`), the PER and
    per-env noise ranges, the tolerance curriculum, and that the replay buffer plus one batch fit
    `memory_budget_gb` (`replay.check_buffer_fits`). A stacked population of hparams is checked whole; the memory
    check is per member (a population multiplies it).

    Args:
        config: Static settings.
        hparams: Hyperparameters (concrete values).
        env: The unbatched brax env.

    Raises:
        ValueError: Naming the offending field; the memory error says how many bytes are needed.
    """
    for name in ("num_envs", "total_env_steps", "steps_per_epoch", "updates_per_step"):
        _require_int(name, getattr(config, name), 1)
    for name in ("batch_size", "buffer_capacity", "policy_delay", "eval_every", "eval_envs"):
        _require_int(name, getattr(config, name), 1)
    _require_int("prefill_env_steps", config.prefill_env_steps, 0)
    if not hasattr(env, "max_steps"):
        _require_int("eval_steps", config.eval_steps, 1)
    if config.batch_size > config.buffer_capacity:
        raise ValueError(
            f"TrainConfig.batch_size ({config.batch_size}) must not exceed "
            f"TrainConfig.buffer_capacity ({config.buffer_capacity})"
        )
    if config.num_envs > config.buffer_capacity:
        raise ValueError(
            f"TrainConfig.num_envs ({config.num_envs}) must not exceed "
            f"TrainConfig.buffer_capacity ({config.buffer_capacity}): one step inserts num_envs rows"
        )
    if config.prefill_env_steps < config.batch_size:
        raise ValueError(
            f"TrainConfig.prefill_env_steps ({config.prefill_env_steps}) must be at least "
            f"TrainConfig.batch_size ({config.batch_size})"
        )
    if config.total_env_steps <= config.prefill_env_steps:
        raise ValueError(
            f"TrainConfig.total_env_steps ({config.total_env_steps}) must exceed "
            f"TrainConfig.prefill_env_steps ({config.prefill_env_steps})"
        )
    for name in ("actor_hidden", "critic_hidden"):
        sizes = getattr(config, name)
        if not isinstance(sizes, tuple) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in sizes
        ):
            raise ValueError(f"TrainConfig.{name} must be a tuple of positive ints, got {sizes!r}")
    try:
        get_activation(config.activation)
    except ValueError as err:
        raise ValueError(f"TrainConfig.activation: {err}") from err
    if config.matmul_dtype not in MATMUL_DTYPES:
        raise ValueError(
            f"TrainConfig.matmul_dtype must be one of {MATMUL_DTYPES}, got {config.matmul_dtype!r}"
        )
    try:
        noise.validate_noise_schedule(
            config.noise_schedule,
            hparams.noise_start,
            hparams.noise_floor,
            hparams.noise_decay_steps,
        )
    except ValueError as err:
        raise ValueError(
            f"TrainConfig.noise_schedule / Hparams.noise_start, noise_floor, noise_decay_steps: "
            f"{err}"
        ) from err
    td3.validate_hparams(hparams.td3)
    if config.per_env_noise:
        _require_all("noise_low", hparams.noise_low, lambda v: v >= 0, ">= 0")
        _require_all(
            "noise_high", hparams.noise_high - hparams.noise_low, lambda v: v >= 0, ">= noise_low"
        )
    if config.prioritized:
        _require_all("per_alpha", hparams.per_alpha, lambda v: v >= 0, ">= 0")
        _require_all("per_beta0", hparams.per_beta0, lambda v: (v >= 0) & (v <= 1), "in [0, 1]")
        _require_all("per_eps", hparams.per_eps, lambda v: v > 0, "> 0")
        _require_all(
            "per_beta_anneal_steps", hparams.per_beta_anneal_steps, lambda v: v >= 1, ">= 1"
        )
    if config.tolerance_curriculum:
        _check_curriculum(config, env)
    if not (isinstance(config.memory_budget_gb, int | float) and config.memory_budget_gb > 0):
        raise ValueError(
            f"TrainConfig.memory_budget_gb must be a number > 0, got {config.memory_budget_gb!r}"
        )
    item = example_transition(observation_size(env), env.action_size)
    try:
        replay.check_buffer_fits(
            config.buffer_capacity,
            config.batch_size,
            item,
            max(1, int(config.memory_budget_gb * GIB)),
            tree=config.prioritized and config.per_sum_tree,
        )
    except ValueError as err:
        raise ValueError(
            f"TrainConfig.buffer_capacity / memory_budget_gb ({config.memory_budget_gb} GiB): {err}"
        ) from err


def observation_size(env: Env) -> int:
    """The env's observation length, refusing an env whose observations are not flat vectors."""
    size = env.observation_size
    if not isinstance(size, int):
        raise ValueError(f"env.observation_size must be an int (a flat vector), got {size!r}")
    return size
