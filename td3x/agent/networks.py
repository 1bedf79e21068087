"""Actor and twin-critic networks for TD3, and a running observation normalizer.

The agent layer knows only array shapes: an observation is a float vector of `obs_size`, an action
a float vector of `action_size` in [-1, 1] (the environment maps it to joint-angle increments).

- `MLP`, `Actor` (tanh-squashed deterministic policy pi(s)) and `Critic` (scalar Q(s, a)) are
  flax.linen modules; the activation is named by a string from `ACTIVATIONS`, the matmuls' operand
  dtype by one of `MATMUL_DTYPES`: "bfloat16" runs every Dense layer's matmul on bfloat16
  operands with float32 accumulation and a float32 result, while parameters, biases,
  activations and gradients stay float32 (the parameter tree is the same either way).
- `make_networks(...) -> Networks` bundles the modules with pure init/apply helpers. `Networks` is a
  frozen (hashable) dataclass, static under jit, not a pytree. The twin critics follow rejax: their
  parameters come from `jax.vmap(critic.init)` over two keys, so every leaf is stacked on a leading
  axis of size 2, and they are applied with `jax.vmap(critic.apply, in_axes=(0, None, None))`.
- `ObsNormalizer` holds running mean/variance statistics (parallel Welford / Chan et al. merge).
  It is carried in the trainer's state; whether it is used (the `enabled` switch) is the trainer's
  choice. The replay buffer stores raw observations; the trainer normalizes `obs` and `next_obs` of
  a sampled batch with the current statistics before calling the TD3 update, and normalizes the
  observations it feeds the policy when acting.
- `ActorPolicy` is one trained actor as a deterministic policy pi(s), a pytree whose parameters
  the evaluation rollouts trace (one compile for every seed of an architecture).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "silu": nn.silu,
    "elu": nn.elu,
    "tanh": nn.tanh,
    "gelu": nn.gelu,
}
"""Registry of hidden-layer activations, by the name used in configs."""

NUM_CRITICS: int = 2
"""TD3's twin critics (clipped double Q-learning)."""

MATMUL_DTYPES: tuple[str, ...] = ("float32", "bfloat16")
"""Operand dtypes of the Dense layers' matmuls, by the name used in configs."""


def bf16_dot_general(
    lhs: jax.Array,
    rhs: jax.Array,
    dimension_numbers: jax.lax.DotDimensionNumbers,
    precision: jax.lax.PrecisionLike = None,
    preferred_element_type: jnp.dtype | None = None,
) -> jax.Array:
    """`lax.dot_general` on bfloat16-rounded operands, accumulated and returned in float32.

    A drop-in for `nn.Dense(dot_general=...)`; preferred_element_type is always float32.
    """
    del preferred_element_type
    return jax.lax.dot_general(
        lhs.astype(jnp.bfloat16),
        rhs.astype(jnp.bfloat16),
        dimension_numbers,
        precision=precision,
        preferred_element_type=jnp.float32,
    )


def dense(features: int, matmul_dtype: str, name: str | None = None) -> nn.Dense:
    """A float32 `nn.Dense` layer whose matmul runs in `matmul_dtype` (see `MATMUL_DTYPES`)."""
    dot_general = bf16_dot_general if matmul_dtype == "bfloat16" else None
    return nn.Dense(features, dot_general=dot_general, name=name)


def get_activation(name: str) -> Callable[[jax.Array], jax.Array]:
    """Looks up an activation function by name.

    Args:
        name: One of the keys of `ACTIVATIONS`.

    Returns:
        The activation function.

    Raises:
        ValueError: If `name` is not registered; the message lists the registered names.
    """
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


class MLP(nn.Module):
    """A stack of Dense layers, each followed by the activation (no output layer)."""

    hidden_sizes: tuple[int, ...]
    """Widths of the hidden layers, input to output."""
    activation: str = "relu"
    """Name of the activation, a key of `ACTIVATIONS`."""
    matmul_dtype: str = "float32"
    """Operand dtype of the matmuls, one of `MATMUL_DTYPES`."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Applies the hidden layers.

        Args:
            x: Input of shape (..., in_features).

        Returns:
            Features of shape (..., hidden_sizes[-1]) (x itself when there are no hidden layers).
        """
        act = get_activation(self.activation)
        for size in self.hidden_sizes:
            x = act(dense(size, self.matmul_dtype)(x))
        return x


class Actor(nn.Module):
    """Deterministic policy pi(s): an MLP followed by a tanh-squashed linear head in [-1, 1]."""

    action_size: int
    """Dimension of the action vector."""
    hidden_sizes: tuple[int, ...]
    """Widths of the hidden layers."""
    activation: str = "relu"
    """Name of the hidden activation, a key of `ACTIVATIONS`."""
    matmul_dtype: str = "float32"
    """Operand dtype of the matmuls, one of `MATMUL_DTYPES`."""

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Computes the action.

        Args:
            obs: Observations of shape (..., obs_size).

        Returns:
            Actions of shape (..., action_size), each component in [-1, 1].
        """
        x = MLP(self.hidden_sizes, self.activation, self.matmul_dtype)(obs)
        return jnp.tanh(dense(self.action_size, self.matmul_dtype, "action_head")(x))


class Critic(nn.Module):
    """Action-value Q(s, a): an MLP on the concatenated (s, a) followed by a scalar linear head."""

    hidden_sizes: tuple[int, ...]
    """Widths of the hidden layers."""
    activation: str = "relu"
    """Name of the hidden activation, a key of `ACTIVATIONS`."""
    matmul_dtype: str = "float32"
    """Operand dtype of the matmuls, one of `MATMUL_DTYPES`."""

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Computes Q(s, a).

        Args:
            obs: Observations of shape (..., obs_size).
            action: Actions of shape (..., action_size).

        Returns:
            Q values of shape (...).
        """
        obs_action = jnp.concatenate([obs, action], axis=-1)
        x = MLP(self.hidden_sizes, self.activation, self.matmul_dtype)(obs_action)
        return dense(1, self.matmul_dtype, "q_head")(x)[..., 0]


@flax.struct.dataclass
class AgentParams:
    """Freshly initialized parameters of the actor and of the twin critics."""

    actor: dict
    """Actor parameters (a flax variables dict)."""
    critic: dict
    """Twin critic parameters: every leaf stacked on a leading axis of size `NUM_CRITICS`."""


@dataclasses.dataclass(frozen=True)
class Networks:
    """The TD3 modules and pure helpers to initialize and apply them.

    Static (frozen and hashable, so usable as a static jit argument), not a pytree. Build with
    `make_networks`.
    """

    obs_size: int
    """Dimension of the observation vector."""
    action_size: int
    """Dimension of the action vector."""
    actor: Actor
    """The policy module pi(s)."""
    critic: Critic
    """One critic module Q(s, a); the twins share it and differ by their parameters."""

    def init_actor(self, key: jax.Array) -> dict:
        """Initializes actor parameters.

        Args:
            key: PRNG key, consumed.

        Returns:
            Actor parameters.
        """
        return self.actor.init(key, jnp.zeros((1, self.obs_size), jnp.float32))

    def init_critics(self, key: jax.Array) -> dict:
        """Initializes the twin critics from two independent keys (rejax's `vmap(critic.init)`).

        Args:
            key: PRNG key, consumed.

        Returns:
            Critic parameters, every leaf stacked on a leading axis of size `NUM_CRITICS`.
        """
        obs = jnp.zeros((1, self.obs_size), jnp.float32)
        action = jnp.zeros((1, self.action_size), jnp.float32)
        keys = jax.random.split(key, NUM_CRITICS)
        return jax.vmap(self.critic.init, in_axes=(0, None, None))(keys, obs, action)

    def init(self, key: jax.Array) -> AgentParams:
        """Initializes the actor and the twin critics.

        Args:
            key: PRNG key, consumed.

        Returns:
            The actor and twin-critic parameters.
        """
        k_actor, k_critic = jax.random.split(key)
        return AgentParams(actor=self.init_actor(k_actor), critic=self.init_critics(k_critic))

    def policy(self, actor_params: dict, obs: jax.Array) -> jax.Array:
        """Applies the actor: a = pi(s).

        Args:
            actor_params: Actor parameters.
            obs: Observations of shape (..., obs_size).

        Returns:
            Actions of shape (..., action_size) in [-1, 1].
        """
        return self.actor.apply(actor_params, obs)

    def q_values(self, critic_params: dict, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Applies both critics: Q_i(s, a) for i = 0, 1.

        Args:
            critic_params: Stacked twin critic parameters.
            obs: Observations of shape (..., obs_size).
            action: Actions of shape (..., action_size).

        Returns:
            Q values of shape (NUM_CRITICS, ...).
        """
        return jax.vmap(self.critic.apply, in_axes=(0, None, None))(critic_params, obs, action)


def make_networks(
    obs_size: int,
    action_size: int,
    actor_hidden: Sequence[int] = (256, 256),
    critic_hidden: Sequence[int] = (256, 256),
    activation: str = "relu",
    matmul_dtype: str = "float32",
) -> Networks:
    """Builds the actor and critic modules (sizes checked here, before any tracing).

    Args:
        obs_size: Dimension of the observation vector, >= 1.
        action_size: Dimension of the action vector, >= 1.
        actor_hidden: Hidden-layer widths of the actor (cleanrl/TD3 paper default: 256, 256).
        critic_hidden: Hidden-layer widths of each critic.
        activation: Hidden activation name, a key of `ACTIVATIONS`.
        matmul_dtype: Operand dtype of every matmul, one of `MATMUL_DTYPES` ("bfloat16":
            float32 accumulation, float32 parameters).

    Returns:
        The `Networks` bundle.

    Raises:
        ValueError: On a non-positive size, an unknown activation or matmul dtype, naming the
            argument.
    """
    for name, size in (("obs_size", obs_size), ("action_size", action_size)):
        if not isinstance(size, int) or size < 1:
            raise ValueError(f"{name} must be a positive int, got {size!r}")
    actor_hidden, critic_hidden = tuple(actor_hidden), tuple(critic_hidden)
    for name, sizes in (("actor_hidden", actor_hidden), ("critic_hidden", critic_hidden)):
        if not all(isinstance(s, int) and s >= 1 for s in sizes):
            raise ValueError(f"{name} must hold positive ints, got {sizes!r}")
    get_activation(activation)
    if matmul_dtype not in MATMUL_DTYPES:
        raise ValueError(f"matmul_dtype must be one of {MATMUL_DTYPES}, got {matmul_dtype!r}")
    return Networks(
        obs_size=obs_size,
        action_size=action_size,
        actor=Actor(action_size, actor_hidden, activation, matmul_dtype),
        critic=Critic(critic_hidden, activation, matmul_dtype),
    )


# --- running observation normalization ---

NORMALIZER_EPS: float = 1e-8
"""Added to the variance before the square root in `normalize`."""


@flax.struct.dataclass
class ObsNormalizer:
    """Running per-dimension statistics of the observations seen so far."""

    mean: jax.Array
    """Running mean, float32 of shape (obs_size,)."""
    var: jax.Array
    """Running population variance, float32 of shape (obs_size,); 1 before any data."""
    count: jax.Array
    """Number of observations merged so far, a float32 scalar (exact up to 2**24, then rounded)."""


def init_normalizer(obs_size: int) -> ObsNormalizer:
    """Creates empty statistics (mean 0, variance 1, count 0): `normalize` is then the identity.

    Args:
        obs_size: Dimension of the observation vector.

    Returns:
        The initial normalizer.
    """
    return ObsNormalizer(
        mean=jnp.zeros((obs_size,), jnp.float32),
        var=jnp.ones((obs_size,), jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def update_normalizer(
    norm: ObsNormalizer, batch_obs: jax.Array, mask: jax.Array | None = None
) -> ObsNormalizer:
    """Merges a batch into the statistics (Chan et al.'s parallel mean/variance update).

    The batch's own mean and centred second moment are computed first and then merged, which stays
    accurate in float32 when the mean is large compared with the spread.

    Args:
        norm: Current statistics.
        batch_obs: Observations of shape (..., obs_size); all leading axes are batch axes.
        mask: Optional boolean/0-1 array of shape batch_obs.shape[:-1]; rows where it is false are
            left out (use it to keep NaN or otherwise invalid observations out of the statistics).

    Returns:
        The updated statistics; unchanged if the batch holds no valid row.
    """
    x = batch_obs.reshape(-1, batch_obs.shape[-1]).astype(jnp.float32)
    valid = jnp.ones(x.shape[0], bool) if mask is None else mask.reshape(-1).astype(bool)
    x = jnp.where(valid[:, None], x, 0.0)
    w = valid.astype(jnp.float32)

    b_count = jnp.sum(w)
    safe_b_count = jnp.maximum(b_count, 1.0)
    b_mean = jnp.sum(x * w[:, None], axis=0) / safe_b_count
    b_m2 = jnp.sum(jnp.square(x - b_mean) * w[:, None], axis=0)

    total = norm.count + b_count
    safe_total = jnp.maximum(total, 1.0)
    delta = b_mean - norm.mean
    mean = norm.mean + delta * (b_count / safe_total)
    m2 = norm.var * norm.count + b_m2 + jnp.square(delta) * (norm.count * b_count / safe_total)
    var = m2 / safe_total

    has_data = b_count > 0
    return ObsNormalizer(
        mean=jnp.where(has_data, mean, norm.mean),
        var=jnp.where(has_data, var, norm.var),
        count=total,
    )


def normalize(norm: ObsNormalizer, obs: jax.Array, clip: float = 10.0) -> jax.Array:
    """Standardizes observations with the running statistics and clips them.

    Args:
        norm: Statistics from `update_normalizer`.
        obs: Observations of shape (..., obs_size).
        clip: Symmetric bound applied after standardization.

    Returns:
        clip((obs - mean) / sqrt(var + 1e-8), -clip, clip), same shape as obs.
    """
    z = (obs - norm.mean) / jnp.sqrt(norm.var + NORMALIZER_EPS)
    return jnp.clip(z, -clip, clip)


class ActorPolicy(flax.struct.PyTreeNode):
    """The deterministic TD3 policy pi(s) of one actor, its observation normalizer applied.

    A pytree: the networks and the switch are static, the parameters and statistics are data. A
    jitted rollout that takes it as an argument traces them, so the policies of every seed of one
    architecture share one compiled program (a closure over them compiles once per seed).
    """

    nets: Networks = flax.struct.field(pytree_node=False)
    """The trainer's networks (equal for equal architectures)."""
    normalize_obs: bool = flax.struct.field(pytree_node=False)
    """Whether the trainer normalized observations."""
    actor_params: dict
    """The actor's parameters (one seed's)."""
    normalizer: ObsNormalizer
    """The observation statistics (one seed's)."""

    def __call__(self, obs: jax.Array) -> jax.Array:
        """The action pi(normalize(s)) in [-1, 1] for observations of shape (..., obs_size)."""
        x = normalize(self.normalizer, obs) if self.normalize_obs else obs
        return self.nets.policy(self.actor_params, x)

    @classmethod
    def per_seed(
        cls, nets: Networks, normalize_obs: bool, actor_params: dict, normalizer: ObsNormalizer
    ) -> list[ActorPolicy]:
        """One policy per seed of actors and statistics stacked over seeds (a vmapped training's).

        Args:
          nets: the trainer's networks.
          normalize_obs: whether the trainer normalized observations.
          actor_params: the actors' parameters, every leaf with a leading seed axis.
          normalizer: their observation statistics, stacked the same way.
        """
        count = jax.tree.leaves(actor_params)[0].shape[0]
        return [
            cls(
                nets,
                normalize_obs,
                jax.tree.map(lambda x, k=k: x[k], actor_params),
                jax.tree.map(lambda x, k=k: x[k], normalizer),
            )
            for k in range(count)
        ]
