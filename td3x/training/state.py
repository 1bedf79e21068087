"""What a training run carries: `TrainState` between epochs, and the `RunMetrics` of a whole run.

`TrainState` is everything a checkpoint holds (`td3x.training.checkpoint`): a run resumed from it
continues bit for bit.
"""

from __future__ import annotations

import flax.struct
import jax

from td3x.agent import replay
from td3x.agent.networks import ObsNormalizer
from td3x.agent.td3 import TD3State
from td3x.sim.wrappers import State


@flax.struct.dataclass
class TrainState:
    """Everything a run carries from one epoch to the next (checkpoint this to resume)."""

    agent: TD3State
    """Networks, target networks, optimizer states and the TD3 update counter."""
    buffer: replay.BufferState
    """Replay buffer of raw (unnormalized) transitions, with PER priorities."""
    env_state: State
    """Batched brax state of the num_envs training envs (auto-reset wrapper, with final_obs)."""
    normalizer: ObsNormalizer
    """Running observation statistics (updated only when TrainConfig.normalize_obs)."""
    noise_scales: jax.Array
    """(num_envs,) float32 per-env exploration sigmas at step 0 (ones when per-env noise is
    off; then the schedule alone sets sigma)."""
    key: jax.Array
    """Raw uint32 PRNG key data of shape (2,) (`jax.random.PRNGKey` style), split every step."""
    iterations: jax.Array
    """int32 count of vectorized env steps taken, prefill included; env steps are
    iterations * num_envs (kept as iterations so that counts beyond 2**31 env steps fit)."""
    epoch: jax.Array
    """int32 count of epochs completed."""
    episode_return: jax.Array
    """(num_envs,) float32 undiscounted return of each env's current episode so far."""
    episode_length: jax.Array
    """(num_envs,) int32 steps of each env's current episode so far."""
    curriculum: jax.Array
    """float32 level of the tolerance curriculum in [0, 1] (`TrainConfig.tolerance_curriculum`;
    1, the env's own task, when the curriculum is off)."""


@flax.struct.dataclass
class RunMetrics:
    """What `train` returns besides the final state (device arrays; fetch once at the end)."""

    train: dict[str, jax.Array]
    """Per-epoch training metrics, each of shape (num_epochs,) (keys "train/...")."""
    eval: dict[str, jax.Array]
    """Per-evaluation metrics, each of shape (num_evals,) (keys "eval/..."); evaluation k runs
    after epoch (k + 1) * eval_every."""
