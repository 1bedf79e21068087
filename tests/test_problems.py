"""Problem sets: deterministic per seed, held out from the training pool, saved and loaded safely."""

import dataclasses
import functools
import json

import numpy as np
import pytest

import td3x
from td3x.evaluation import problems

NUM = 6


@functools.cache
def small_env(scene: str = "open", **overrides) -> td3x.ArmReachEnv:
    return td3x.make_env(scene, pool_size=64, **overrides)


@functools.cache
def drawn(seed: int, scene: str = "open", jitter: float = 0.0) -> problems.ProblemSet:
    return problems.make_problem_set(small_env(scene, obstacle_jitter=jitter), NUM, seed)


def leaves_equal(a, b) -> bool:
    fields = dataclasses.fields(a)
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields)


def test_set_is_deterministic_per_seed_and_valid():
    env = small_env()
    ps = drawn(0)
    assert ps.num_problems == NUM and ps.scene == "open" and ps.seed == 0
    assert ps.dt == pytest.approx(env.dt) and ps.r_T == pytest.approx(env.config.reward.r_T)
    again = problems.make_problem_set(env, NUM, 0)
    assert leaves_equal(again.problems, ps.problems)
    assert not np.array_equal(drawn(1).problems.start_q, ps.problems.start_q)
    # Starts are collision-free, targets the forward kinematics of their target_q.
    assert env.arm.configurations_free(ps.problems.start_q).all()
    pos, _ = env.arm.tool_poses(ps.problems.target_q)
    np.testing.assert_allclose(pos, ps.problems.target_pos, atol=1e-5)
    assert ps.obstacles.plane_point.shape == (NUM, *env.obstacles.plane_point.shape)


def test_set_is_distinct_from_the_training_pool():
    env, ps = small_env(), drawn(0)
    gap = np.abs(ps.problems.start_q[:, None] - np.asarray(env.pool.start_q)[None]).max(axis=-1)
    assert gap.min() > 1e-3  # no start of the set is a start of the pool
    with pytest.raises(ValueError, match="training pool_seed"):
        problems.make_problem_set(
            env, NUM, seed=env.config.pool_seed - problems.HELD_OUT_SEED_OFFSET
        )


def test_jittered_layouts_differ_per_problem_and_stay_within_the_jitter():
    env, ps = small_env("pillars", obstacle_jitter=0.02), drawn(0, "pillars", 0.02)
    shift = ps.obstacles.capsule_a - np.asarray(env.obstacles.capsule_a)[None]
    assert np.abs(shift).max() <= 0.02 + 1e-6
    assert np.abs(shift[0] - shift[1]).max() > 1e-4
    np.testing.assert_allclose(
        ps.obstacles.capsule_b - ps.obstacles.capsule_a,
        np.broadcast_to(env.obstacles.capsule_b - env.obstacles.capsule_a, shift.shape),
        atol=1e-5,
    )  # each capsule moves rigidly
    # Every start is still collision-free in its own jittered layout.
    for i in range(NUM):
        layout = problems.problem_obstacles(ps, i)
        assert env.arm.configurations_free(problems.problem(ps, i).start_q[None], layout).all()


def test_save_load_round_trip(tmp_path):
    ps = drawn(0)
    path = problems.save_problem_set(tmp_path / "open_eval", ps)
    assert path.exists() and path.name == "open_eval"  # written as given
    back = problems.load_problem_set(path, scene="open")
    assert leaves_equal(back.problems, ps.problems) and leaves_equal(back.obstacles, ps.obstacles)
    assert (back.scene, back.seed, back.settings()) == (ps.scene, ps.seed, ps.settings())
    row = problems.problem(back, 2)
    np.testing.assert_array_equal(row.target_pos, ps.problems.target_pos[2])
    with pytest.raises(IndexError, match="holds 6"):
        problems.problem(back, NUM)


def test_fingerprint_survives_saving_and_tells_sets_apart(tmp_path):
    ps = drawn(0)
    back = problems.load_problem_set(problems.save_problem_set(tmp_path / "set.npz", ps))
    assert problems.fingerprint(back) == problems.fingerprint(ps)
    assert problems.fingerprint(drawn(1)) != problems.fingerprint(ps)
    nudged = ps.problems.target_pos.copy()
    nudged[3, 0] += 1e-6
    moved = dataclasses.replace(ps, problems=ps.problems.replace(target_pos=nudged))
    assert problems.fingerprint(moved) != problems.fingerprint(ps)  # one coordinate of one row
    assert problems.fingerprint(dataclasses.replace(ps, r_T=0.02)) != problems.fingerprint(ps)


def test_load_rejects_other_scene_format_and_foreign_files(tmp_path):
    path = problems.save_problem_set(tmp_path / "set.npz", drawn(0))
    with pytest.raises(ValueError, match="scene 'open', not 'shelf'"):
        problems.load_problem_set(path, scene="shelf")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["header"]))
    arrays["header"] = np.asarray(json.dumps({**header, "format": 99}))
    future = tmp_path / "future.npz"
    np.savez(future, **arrays)
    with pytest.raises(ValueError, match="format 99; this td3x reads format 1"):
        problems.load_problem_set(future)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a td3x problem set"):
        problems.load_problem_set(foreign)


def test_check_compatible_names_each_mismatch():
    ps = drawn(0)
    problems.check_compatible(small_env(), ps)
    other = ps.replace(scene="shelf", r_D=0.02)
    with pytest.raises(ValueError, match=r"scene 'shelf'.*r_D 0.02"):
        problems.check_compatible(small_env(), other)
    # The tolerances are recorded, not checked: the scorer's criteria are its own.
    problems.check_compatible(small_env(), ps.replace(r_T=0.02, theta_T=3.0))
