"""brax's SAC on a td3x env through td3x.baselines.brax_learners: the wrappers' episode ends and a tiny run."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

import td3x
from td3x.baselines import brax_learners as brax_baselines
from td3x.sim import reward

MAX_STEPS = 3


@functools.cache
def open_env():
    return td3x.make_env(
        "open", pool_size=64, reward=reward.RewardConfig(max_steps_one_episode=MAX_STEPS)
    )


def test_time_limit_is_a_truncation_and_the_episode_restarts():
    env = open_env()
    venv = brax_baselines.wrap_for_brax(env, episode_length=env.max_steps)
    state = jax.jit(venv.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    step = jax.jit(venv.step)
    still = jnp.zeros((2, env.action_size))
    flags = []
    for _ in range(MAX_STEPS + 1):
        state = step(state, still)
        flags.append(
            (state.done.tolist(), state.info["truncation"].tolist(), state.info["steps"].tolist())
        )
    # Holding still neither succeeds nor collides: the step limit ends the episode as a truncation
    # (brax's own wrap would report truncation 0 here, since the env's done already includes it).
    assert flags[MAX_STEPS - 1] == ([1.0, 1.0], [1.0, 1.0], [3.0, 3.0])
    assert flags[0][:2] == ([0.0, 0.0], [0.0, 0.0])
    # The next step starts a fresh episode: the counter restarts and nothing is done.
    assert flags[MAX_STEPS] == ([0.0, 0.0], [0.0, 0.0], [1.0, 1.0])


def test_train_sac_returns_a_bounded_deterministic_policy():
    env = open_env()
    result = brax_baselines.train_sac(
        env,
        num_timesteps=128,
        num_envs=4,
        batch_size=16,
        hidden_layer_sizes=(16,),
        min_replay_size=32,
        max_replay_size=512,
        num_evals=1,
        num_eval_envs=2,
    )
    assert result.policy is not None and not result.stopped_early
    assert result.env_steps >= 128 and result.wall_time_s > 0
    assert "training/sps" in result.metrics[-1] and "eval/episode_success" in result.metrics[-1]
    policy = jax.jit(result.policy)
    obs = np.random.default_rng(0).normal(size=(3, env.observation_size)).astype(np.float32)
    single, batch = policy(jnp.asarray(obs[0])), policy(jnp.asarray(obs))
    assert single.shape == (env.action_size,) and batch.shape == (3, env.action_size)
    assert bool(jnp.all(jnp.abs(batch) <= 1.0))
    np.testing.assert_allclose(single, batch[0], atol=1e-5)  # deterministic, batch-independent
    np.testing.assert_array_equal(policy(jnp.asarray(obs)), batch)


def test_replicate_stacks_the_value_once_per_device_and_shards_it_over_them():
    # Checked against what jax.device_put_replicated did (jax <= 0.9), not against jax's own:
    # from jax 0.10 on, that name is this very shim.
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "step": jnp.asarray(3)}
    devices = jax.local_devices()
    out = brax_baselines._replicate(tree, devices)
    for leaf, value in zip(jax.tree.leaves(out), jax.tree.leaves(tree), strict=True):
        np.testing.assert_array_equal(leaf, np.stack([np.asarray(value)] * len(devices)))
        assert [s.device for s in leaf.addressable_shards] == devices
        for shard in leaf.addressable_shards:
            np.testing.assert_array_equal(shard.data, np.asarray(value)[None])
