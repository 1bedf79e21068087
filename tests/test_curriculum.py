"""The start curriculum: near-target starts for training, the scene's own starts for scoring."""

import functools

import jax
import numpy as np
import pytest

import td3x
from td3x.baselines import brax_learners as brax_baselines
from td3x.evaluation import policy_file, problems

POOL = 512
FRACTION = 0.5


@functools.cache
def envs():
    """The shelf scene without and with the curriculum (same pool seed)."""
    return (
        td3x.make_env("shelf", pool_size=POOL),
        td3x.make_env("shelf", pool_size=POOL, start_curriculum=FRACTION),
    )


def pools():
    return [jax.tree.map(np.asarray, env.pool) for env in envs()]


def test_only_the_chosen_starts_move_and_targets_stay():
    plain, moved_pool = pools()
    moved = np.any(plain.start_q != moved_pool.start_q, axis=1)
    # Half the rows are chosen; a few find no eligible point on their ray and keep their start.
    assert 0.3 < moved.mean() <= 0.6
    for name in ("target_q", "target_pos", "target_quat"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(moved_pool, name))
    np.testing.assert_array_equal(plain.start_q[~moved], moved_pool.start_q[~moved])


def test_moved_starts_are_free_near_their_target_and_joined_to_it():
    plain, pool = pools()
    env = envs()[1]
    moved = np.any(plain.start_q != pool.start_q, axis=1)
    start_q, target_q = pool.start_q[moved], pool.target_q[moved]
    assert env.arm.configurations_free(start_q).all()
    pos, quat = env.arm.tool_poses(start_q)
    np.testing.assert_allclose(pos, pool.start_pos[moved], atol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(quat * pool.start_quat[moved], -1)), 1, atol=1e-5)
    gap = np.linalg.norm(pool.start_pos - pool.target_pos, axis=-1)
    far = np.linalg.norm(plain.start_pos - plain.target_pos, axis=-1)
    assert gap[moved].min() >= env.config.min_target_distance
    assert np.median(gap[moved]) < 0.4 * np.median(far[moved])
    # The ray was checked every 0.06 rad; checked four times finer, almost every path stays free.
    u = np.linspace(0.0, 1.0, 41)[:, None, None]
    path = target_q[None] + u * (start_q - target_q)[None]
    free = env.arm.configurations_free(path.reshape(-1, 6)).reshape(41, -1).all(axis=0)
    assert free.mean() >= 0.95


def test_scoring_uses_the_scene_starts():
    plain, env = envs()
    assert plain.evaluation_env is plain
    assert env.evaluation_env.config.start_curriculum == 0
    np.testing.assert_array_equal(env.evaluation_env.pool.start_q, plain.pool.start_q)
    held_out = problems.make_problem_set(env, 16, seed=1)
    reference = problems.make_problem_set(plain, 16, seed=1)
    np.testing.assert_array_equal(held_out.problems.start_q, reference.problems.start_q)
    assert brax_baselines._env_args(env)["eval_env"] is env.evaluation_env


@pytest.mark.parametrize("fraction", [-0.1, 1.5])
def test_fraction_outside_unit_interval_is_an_error(fraction):
    with pytest.raises(ValueError, match="start_curriculum"):
        td3x.make_env("open", pool_size=16, start_curriculum=fraction)


def test_an_exported_policy_is_scored_without_its_curriculum():
    meta = {"scene": "open", "mode": "kinematic", "env": {"pool_size": 16, "start_curriculum": 0.5}}
    env = policy_file.env_for_policy({**meta, "reward": {}})
    assert env.config.start_curriculum == 0 and env.config.pool_size == 16
