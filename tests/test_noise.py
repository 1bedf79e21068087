"""Tests of td3x.agent.noise: decay schedules, per-env scales and exploration actions."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from td3x.agent.noise import (
    FASTTD3_SIGMA_HIGH,
    FASTTD3_SIGMA_LOW,
    SCHEDULES,
    exploration_action,
    exploration_sigma,
    noise_scale,
    per_env_noise_scales,
    validate_noise_schedule,
)

START, FLOOR, T = 0.4, 0.1, 100.0
GAP = START - FLOOR

# sigma at steps 0, T/4, T/2, T, 2T, computed by hand from the module docstring's formulas.
HAND_VALUES = {
    "constant": [0.4, 0.4, 0.4, 0.4, 0.4],
    "linear": [0.4, 0.325, 0.25, 0.1, 0.1],
    "cosine": [0.4, FLOOR + GAP * 0.5 * (1 + math.cos(math.pi / 4)), 0.25, 0.1, 0.1],
    "exponential": [
        0.4,
        FLOOR + GAP * math.exp(-1.25),
        FLOOR + GAP * math.exp(-2.5),
        FLOOR + GAP * math.exp(-5.0),
        FLOOR + GAP * math.exp(-10.0),
    ],
}
STEPS = [0, 25, 50, 100, 200]


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_schedule_hand_values(schedule):
    got = [float(noise_scale(schedule, START, FLOOR, T, s)) for s in STEPS]
    np.testing.assert_allclose(got, HAND_VALUES[schedule], rtol=1e-6, atol=1e-7)


def test_exponential_leaves_under_one_percent_of_gap_at_decay_steps():
    remaining = (float(noise_scale("exponential", START, FLOOR, T, T)) - FLOOR) / GAP
    assert 0.006 < remaining < 0.01


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_floor_respected_and_monotone(schedule):
    steps = jnp.arange(0, 1000, 7)
    sigma = jax.vmap(lambda s: noise_scale(schedule, START, FLOOR, T, s))(steps)
    assert np.all(np.asarray(sigma) >= FLOOR)
    assert np.all(np.diff(np.asarray(sigma)) <= 0)


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_start_below_floor_gives_floor(schedule):
    assert float(noise_scale(schedule, 0.05, 0.1, T, 10)) == pytest.approx(0.1)


def test_traced_arguments_under_jit_and_vmap():
    starts = jnp.array([0.4, 0.2, 0.3])
    floors = jnp.array([0.1, 0.0, 0.05])
    decays = jnp.array([100.0, 50.0, 10.0])
    steps = jnp.array([50, 25, 100])
    for schedule in SCHEDULES:
        fn = jax.jit(functools.partial(noise_scale, schedule))
        batched = jax.vmap(fn)(starts, floors, decays, steps)
        single = [
            float(noise_scale(schedule, float(a), float(b), float(c), int(d)))
            for a, b, c, d in zip(starts, floors, decays, steps, strict=True)
        ]
        np.testing.assert_allclose(np.asarray(batched), single, rtol=1e-6)
    # The linear schedule is halfway for every member: start + (floor - start) / 2.
    halfway = jax.vmap(functools.partial(noise_scale, "linear"))(starts, floors, decays, steps)
    np.testing.assert_allclose(halfway[:2], (starts[:2] + floors[:2]) / 2, rtol=1e-6)


def test_invalid_schedule_name():
    with pytest.raises(ValueError, match="noise schedule must be one of"):
        noise_scale("step", START, FLOOR, T, 0)
    with pytest.raises(ValueError, match="noise schedule"):
        validate_noise_schedule("Linear", START, FLOOR, T)


def test_validate_noise_schedule_values():
    validate_noise_schedule("cosine", jnp.array([0.4, 0.2]), jnp.array([0.1, 0.0]), 100)
    with pytest.raises(ValueError, match="start"):
        validate_noise_schedule("linear", -0.1, 0.0, 100)
    with pytest.raises(ValueError, match="floor"):
        validate_noise_schedule("linear", 0.1, 0.2, 100)
    with pytest.raises(ValueError, match="decay_steps"):
        validate_noise_schedule("linear", 0.4, 0.1, 0)


def test_per_env_scales_range_and_determinism():
    key = jax.random.key(3)
    scales = per_env_noise_scales(key, 4096)
    assert scales.shape == (4096,) and scales.dtype == jnp.float32
    assert float(scales.min()) >= FASTTD3_SIGMA_LOW and float(scales.max()) <= FASTTD3_SIGMA_HIGH
    # Uniform: the spread covers most of the range.
    assert float(scales.min()) < 0.01 and float(scales.max()) > 0.39
    np.testing.assert_array_equal(scales, per_env_noise_scales(key, 4096))
    assert not np.array_equal(scales, per_env_noise_scales(jax.random.key(4), 4096))
    narrow = per_env_noise_scales(key, 64, 0.2, 0.25)
    assert float(narrow.min()) >= 0.2 and float(narrow.max()) <= 0.25


def test_per_env_scales_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        per_env_noise_scales(jax.random.key(0), 0)
    with pytest.raises(ValueError, match="low <= high"):
        per_env_noise_scales(jax.random.key(0), 4, 0.5, 0.1)


def test_exploration_sigma_combines_relative_decay():
    per_env = jnp.array([0.01, 0.2, 0.4])
    # Linear, halfway: schedule value 0.25, relative factor 0.25 / 0.4 = 0.625.
    got = exploration_sigma("linear", START, FLOOR, T, 50, per_env)
    np.testing.assert_allclose(got, np.array([0.01, 0.2, 0.4]) * 0.625, rtol=1e-6)
    assert float(exploration_sigma("linear", START, FLOOR, T, 50)) == pytest.approx(0.25)
    zero = exploration_sigma("constant", 0.0, 0.0, T, 0, per_env)
    np.testing.assert_array_equal(zero, np.zeros(3))


def test_exploration_action_per_env_sigma():
    # num_envs == action_size, so a per-action broadcast would be caught.
    mean = jnp.array([[0.1, -0.2, 0.3], [0.0, 0.5, -0.5], [0.2, 0.2, 0.2]])
    sigma = jnp.array([0.0, 0.0, 0.1])
    action = exploration_action(jax.random.key(0), mean, sigma)
    np.testing.assert_array_equal(action[:2], mean[:2])
    assert not np.allclose(action[2], mean[2])


def test_exploration_action_clipped_and_scaled():
    mean = jnp.full((20000, 2), 0.9)
    wide = exploration_action(jax.random.key(1), mean, 5.0)
    assert float(wide.min()) >= -1.0 and float(wide.max()) <= 1.0
    assert float(jnp.mean(wide == 1.0)) > 0.4
    centred = exploration_action(jax.random.key(2), jnp.zeros((20000, 2)), 0.1)
    assert float(jnp.std(centred)) == pytest.approx(0.1, rel=0.03)
    np.testing.assert_array_equal(exploration_action(jax.random.key(2), mean, 0.0), mean)
