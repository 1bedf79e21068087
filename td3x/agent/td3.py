"""TD3 (Fujimoto et al., 2018): losses and one jittable update step, on arrays only.

Read top to bottom, as in cleanrl's `td3_continuous_action_jax.py`:

1. `smoothed_target_action`: target policy smoothing,
   a' = clip(pi_targ(s') + clip(eps, -c, c), -1, 1) with eps ~ N(0, target_noise^2).
2. `td_target`: y = r + gamma * discount * min_i Q_targ_i(s', a') (clipped double Q-learning).
3. `critic_loss`: mean_b w_b * sum_i (Q_i(s_b, a_b) - y_b)^2, with importance weights w (PER).
4. `actor_loss`: -mean_b Q_1(s_b, pi(s_b)) (the first of the twin critics).
5. `update`: one critic step; every `policy_delay`-th critic step also one actor step and the Polyak
   target updates target <- tau * online + (1 - tau) * target. A caller that scans the updates in
   groups of `policy_delay` (`has_static_schedule`) fixes that choice statically (`actor_step`),
   so that under `jax.vmap` no select runs the actor on every step.

Hyperparameters that a population may vmap over (learning rates, gamma, tau, noise) are leaves of
`TD3Hparams`; shape-defining settings (network sizes, `policy_delay`) are static. The optimizer is
Adam without a learning rate (`optax.scale_by_adam`); the step -lr * (adam_update + wd * param)
(AdamW's decoupled weight decay) is applied here, so lr and wd may be traced values.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from td3x.agent.networks import Networks


@flax.struct.dataclass
class TD3Hparams:
    """TD3 hyperparameters; every field is a pytree leaf (a float32 scalar, or stacked for vmap).

    Build with `default_hparams(**overrides)`, which converts every field to a float32 array; the
    Python defaults below are the TD3 paper's / cleanrl's.
    """

    actor_lr: jax.Array | float = 3e-4
    """Actor learning rate (Adam step size), >= 0."""
    critic_lr: jax.Array | float = 3e-4
    """Critic learning rate (Adam step size), >= 0."""
    gamma: jax.Array | float = 0.99
    """Discount factor gamma of the MDP, in [0, 1]."""
    tau: jax.Array | float = 0.005
    """Polyak coefficient of the target updates, in (0, 1]; 1 copies the online networks."""
    target_noise: jax.Array | float = 0.2
    """Std of the target policy smoothing noise, >= 0 (in units of the [-1, 1] action)."""
    target_noise_clip: jax.Array | float = 0.5
    """Bound c of the smoothing noise, clip(eps, -c, c), >= 0."""
    weight_decay: jax.Array | float = 0.0
    """Decoupled (AdamW) weight decay for actor and critics, >= 0; 0 gives plain Adam."""


def default_hparams(**overrides: float) -> TD3Hparams:
    """TD3 hyperparameters as float32 scalars (vmappable and never a cause of recompilation).

    Args:
        **overrides: Field values replacing the defaults, e.g. `actor_lr=1e-3`.

    Returns:
        A `TD3Hparams` whose every leaf is a float32 array.
    """
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), TD3Hparams(**overrides))


_HPARAM_RULES: tuple[tuple[str, str], ...] = (
    ("actor_lr", ">= 0"),
    ("critic_lr", ">= 0"),
    ("gamma", "in [0, 1]"),
    ("tau", "in (0, 1]"),
    ("target_noise", ">= 0"),
    ("target_noise_clip", ">= 0"),
    ("weight_decay", ">= 0"),
)


def _hparam_ok(rule: str, value: np.ndarray) -> bool:
    if rule == "in [0, 1]":
        return bool(np.all((value >= 0) & (value <= 1)))
    if rule == "in (0, 1]":
        return bool(np.all((value > 0) & (value <= 1)))
    return bool(np.all(value >= 0))


def validate_hparams(hparams: TD3Hparams) -> None:
    """Checks concrete hyperparameter values (outside jit; a stacked population is checked whole).

    Args:
        hparams: Hyperparameters, scalars or stacked arrays.

    Raises:
        ValueError: Naming the first field that is not finite or breaks its range.
    """
    for name, rule in _HPARAM_RULES:
        value = np.asarray(getattr(hparams, name), np.float64)
        if not np.all(np.isfinite(value)) or not _hparam_ok(rule, value):
            raise ValueError(f"TD3Hparams.{name} must be finite and {rule}, got {value}")


@flax.struct.dataclass
class Transition:
    """A batch of transitions (s, a, r, s', discount); leading axes are batch axes.

    `discount` is the continuation mask, not gamma: 0 for a true termination (a collision or a
    success, after which nothing is bootstrapped) and 1 otherwise. A time-limit truncation keeps
    discount 1 and bootstraps from s'; for it the trainer stores the final observation from before
    the automatic reset as `next_obs`.
    """

    obs: jax.Array
    """s, observations of shape (B, obs_size) (normalized if the trainer normalizes)."""
    action: jax.Array
    """a, actions taken, shape (B, action_size), in [-1, 1]."""
    reward: jax.Array
    """r, rewards of shape (B,)."""
    next_obs: jax.Array
    """s', next observations of shape (B, obs_size)."""
    discount: jax.Array
    """Continuation mask of shape (B,): 0 at a termination, 1 otherwise (including truncation)."""


@flax.struct.dataclass
class TD3State:
    """Everything TD3 learns and carries between updates."""

    actor_params: dict
    """Online actor parameters (pi)."""
    critic_params: dict
    """Online twin critic parameters, every leaf stacked on a leading axis of size 2."""
    target_actor_params: dict
    """Target actor parameters (pi_targ), Polyak-averaged."""
    target_critic_params: dict
    """Target twin critic parameters (Q_targ_1, Q_targ_2), Polyak-averaged, stacked."""
    actor_opt_state: optax.OptState
    """Adam moments of the actor."""
    critic_opt_state: optax.OptState
    """Adam moments of the twin critics."""
    update_step: jax.Array
    """Number of critic updates done so far (int32 scalar)."""
    last_actor_loss: jax.Array
    """Actor loss at the most recent actor step (float32 scalar; 0 before the first one)."""


@flax.struct.dataclass
class CriticAux:
    """Side outputs of `critic_loss`."""

    td_error: jax.Array
    """Per-sample mean over the twin critics of |Q_i(s, a) - y|, shape (B,): PER priorities."""
    q_mean: jax.Array
    """Mean of Q_i(s, a) over the batch and both critics (scalar)."""


def make_optimizer() -> optax.GradientTransformation:
    """Adam without a learning rate (b1 = 0.9, b2 = 0.999, eps = 1e-8); `update` scales by -lr.

    Returns:
        The optax transformation shared by actor and critics.
    """
    return optax.scale_by_adam()


def init_td3_state(networks: Networks, key: jax.Array) -> TD3State:
    """Initializes online networks, identical target networks and optimizer states.

    Args:
        networks: The modules from `make_networks`.
        key: PRNG key, consumed.

    Returns:
        The initial state, with update_step 0.
    """
    params = networks.init(key)
    tx = make_optimizer()
    return TD3State(
        actor_params=params.actor,
        critic_params=params.critic,
        target_actor_params=jax.tree.map(jnp.copy, params.actor),
        target_critic_params=jax.tree.map(jnp.copy, params.critic),
        actor_opt_state=tx.init(params.actor),
        critic_opt_state=tx.init(params.critic),
        update_step=jnp.zeros((), jnp.int32),
        last_actor_loss=jnp.zeros((), jnp.float32),
    )


# --- losses ---


def smoothed_target_action(
    networks: Networks,
    target_actor_params: dict,
    next_obs: jax.Array,
    key: jax.Array,
    target_noise: jax.Array | float,
    target_noise_clip: jax.Array | float,
) -> jax.Array:
    """Target policy smoothing: a' = clip(pi_targ(s') + clip(eps, -c, c), -1, 1).

    Args:
        networks: The modules.
        target_actor_params: Target actor parameters.
        next_obs: s', shape (B, obs_size).
        key: PRNG key, consumed.
        target_noise: Std of eps ~ N(0, target_noise^2).
        target_noise_clip: c.

    Returns:
        a' of shape (B, action_size), in [-1, 1].
    """
    action = networks.policy(target_actor_params, next_obs)
    eps = target_noise * jax.random.normal(key, action.shape, action.dtype)
    eps = jnp.clip(eps, -target_noise_clip, target_noise_clip)
    return jnp.clip(action + eps, -1.0, 1.0)


def td_target(
    networks: Networks,
    hparams: TD3Hparams,
    state: TD3State,
    batch: Transition,
    key: jax.Array,
) -> jax.Array:
    """Clipped double-Q target y = r + gamma * discount * min_i Q_targ_i(s', a'), gradient-free.

    Where discount is 0 nothing is bootstrapped: y = r exactly, even if s' is not finite.

    Args:
        networks: The modules.
        hparams: Hyperparameters (gamma, target_noise, target_noise_clip).
        state: Supplies the target actor and target critics.
        batch: Transitions.
        key: PRNG key for the smoothing noise, consumed.

    Returns:
        y of shape (B,), under stop_gradient.
    """
    next_action = smoothed_target_action(
        networks,
        state.target_actor_params,
        batch.next_obs,
        key,
        hparams.target_noise,
        hparams.target_noise_clip,
    )
    next_q = jnp.min(networks.q_values(state.target_critic_params, batch.next_obs, next_action), 0)
    bootstrap = jnp.where(batch.discount > 0, hparams.gamma * batch.discount * next_q, 0.0)
    return jax.lax.stop_gradient(batch.reward + bootstrap)


def critic_loss(
    critic_params: dict,
    networks: Networks,
    hparams: TD3Hparams,
    state: TD3State,
    batch: Transition,
    weights: jax.Array,
    key: jax.Array,
) -> tuple[jax.Array, CriticAux]:
    """Importance-weighted TD loss of the twin critics.

    loss = mean_b w_b * sum_{i=1,2} (Q_i(s_b, a_b) - y_b)^2.

    Args:
        critic_params: Online twin critic parameters (the argument differentiated).
        networks: The modules.
        hparams: Hyperparameters.
        state: Supplies the target networks.
        batch: Transitions, batch size B.
        weights: Importance-sampling weights w of shape (B,) (ones without PER).
        key: PRNG key for the target smoothing noise, consumed.

    Returns:
        (loss, aux) with the per-sample TD errors and the mean Q.
    """
    y = td_target(networks, hparams, state, batch, key)
    q = networks.q_values(critic_params, batch.obs, batch.action)
    loss = jnp.mean(weights * jnp.sum(jnp.square(q - y), axis=0))
    td_error = jnp.mean(jnp.abs(q - y), axis=0)
    return loss, CriticAux(td_error=jax.lax.stop_gradient(td_error), q_mean=jnp.mean(q))


def actor_loss(
    actor_params: dict, networks: Networks, critic_params: dict, obs: jax.Array
) -> jax.Array:
    """Deterministic policy gradient loss -mean_b Q_1(s_b, pi(s_b)), with the first twin critic.

    Args:
        actor_params: Online actor parameters (the argument differentiated).
        networks: The modules.
        critic_params: Online twin critic parameters (only the first is used).
        obs: s, shape (B, obs_size).

    Returns:
        The scalar loss.
    """
    q1_params = jax.tree.map(lambda leaf: leaf[0], critic_params)
    return -jnp.mean(networks.critic.apply(q1_params, obs, networks.policy(actor_params, obs)))


# --- update ---


def has_static_schedule(updates_per_step: int, policy_delay: int) -> bool:
    """Whether one env step's updates form static groups of policy_delay critic steps.

    When updates_per_step is a multiple of policy_delay, and the update count starts at 0 (as a
    fresh `TD3State` does), every env step's updates fall into updates_per_step / policy_delay
    groups of policy_delay critic steps whose last one also runs the actor and target update:
    exactly the steps `update`'s traced count picks, so a caller may scan over the groups with
    `actor_step` static. Otherwise the delay's phase moves from env step to env step
    (updates_per_step 3, policy_delay 2: the actor runs after updates 2, 4, 6, ...) and only the
    traced count (`actor_step` None) keeps it.

    Args:
        updates_per_step: Critic updates per env step, an int >= 1.
        policy_delay: Critic updates per actor update, an int >= 1.

    Returns:
        True when updates_per_step is a multiple of policy_delay.
    """
    return updates_per_step % policy_delay == 0


def _adam_step(
    params: dict,
    grads: dict,
    opt_state: optax.OptState,
    lr: jax.Array,
    weight_decay: jax.Array,
) -> tuple[dict, optax.OptState]:
    """One AdamW step: params - lr * (adam(grads) + weight_decay * params)."""
    updates, opt_state = make_optimizer().update(grads, opt_state)
    params = jax.tree.map(lambda p, u: p - lr * (u + weight_decay * p), params, updates)
    return params, opt_state


def _polyak(online: dict, target: dict, tau: jax.Array) -> dict:
    """Polyak average: tau * online + (1 - tau) * target."""
    return jax.tree.map(lambda o, t: tau * o + (1.0 - tau) * t, online, target)


def update(
    networks: Networks,
    hparams: TD3Hparams,
    state: TD3State,
    batch: Transition,
    weights: jax.Array,
    key: jax.Array,
    policy_delay: int,
    actor_step: bool | None = None,
) -> tuple[TD3State, dict[str, jax.Array], jax.Array]:
    """One TD3 step: a critic update, and on every policy_delay-th one an actor and target update.

    With `actor_step` None the delayed step happens when the critic update count after this
    step, state.update_step + 1, is a multiple of policy_delay (steps policy_delay,
    2 * policy_delay, ...), decided by a `lax.cond` on that traced count. Under `jax.vmap` with
    a batched `state` that cond becomes a select: both branches run on every step. A caller
    that knows the schedule statically (`has_static_schedule`) passes `actor_step` True or False
    instead, and no predicate is traced. On steps without the actor step the actor, its
    optimizer state and both target networks are returned bit-for-bit unchanged. The actor step
    uses the critics just updated, and the targets follow the new online networks.

    Jit with `networks`, `policy_delay` and `actor_step` static, e.g.
    `jax.jit(update, static_argnames=("networks", "policy_delay", "actor_step"))`.

    Args:
        networks: The modules (static).
        hparams: Hyperparameters (may be traced / vmapped).
        state: Current TD3 state.
        batch: Transitions of batch size B.
        weights: Importance-sampling weights of shape (B,) (ones without PER).
        key: PRNG key, consumed by the target smoothing noise.
        policy_delay: Critic updates per actor update, a Python int >= 1 (static).
        actor_step: Static override of the delayed step: True runs the actor and target update,
            False skips it, None decides from state.update_step and policy_delay.

    Returns:
        (new_state, metrics, td_error): metrics holds scalars "critic_loss", "actor_loss" (the
        most recent actor step's) and "q_mean"; td_error of shape (B,) gives PER priorities.

    Raises:
        ValueError: If policy_delay is not an int >= 1.
    """
    if isinstance(policy_delay, bool) or not isinstance(policy_delay, int) or policy_delay < 1:
        raise ValueError(f"policy_delay must be an int >= 1, got {policy_delay!r}")

    # Critic step.
    (c_loss, aux), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params, networks, hparams, state, batch, weights, key
    )
    critic_params, critic_opt_state = _adam_step(
        state.critic_params,
        c_grads,
        state.critic_opt_state,
        hparams.critic_lr,
        hparams.weight_decay,
    )
    state = state.replace(
        critic_params=critic_params,
        critic_opt_state=critic_opt_state,
        update_step=state.update_step + 1,
    )

    # Delayed actor step and Polyak target updates.
    def actor_and_targets(s: TD3State) -> TD3State:
        a_loss, a_grads = jax.value_and_grad(actor_loss)(
            s.actor_params, networks, s.critic_params, batch.obs
        )
        actor_params, actor_opt_state = _adam_step(
            s.actor_params, a_grads, s.actor_opt_state, hparams.actor_lr, hparams.weight_decay
        )
        return s.replace(
            actor_params=actor_params,
            actor_opt_state=actor_opt_state,
            target_actor_params=_polyak(actor_params, s.target_actor_params, hparams.tau),
            target_critic_params=_polyak(s.critic_params, s.target_critic_params, hparams.tau),
            last_actor_loss=a_loss,
        )

    if actor_step is None:
        is_delayed_step = state.update_step % policy_delay == 0
        state = jax.lax.cond(is_delayed_step, actor_and_targets, lambda s: s, state)
    elif actor_step:
        state = actor_and_targets(state)

    metrics = {"critic_loss": c_loss, "actor_loss": state.last_actor_loss, "q_mean": aux.q_mean}
    return state, metrics, aux.td_error
