"""The tolerance curriculum: training starts on a loose task and tightens it as it succeeds;
evaluation always scores the env's own task."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_runner
from brax.envs.base import State
from test_train import PROBE_CONFIG, PROBE_HPARAMS, PointMass

import td3x
from td3x.sim.wrappers import ENV_PARAMS_KEY
from td3x.training import curriculum, runner
from td3x.training.config import TrainConfig, check_config
from td3x.training.loop import make_train


class TolerancePointMass(PointMass):
    """PointMass whose success radius is the parameter its state carries (0.05 without one).

    ``tightened`` runs linearly from ``loose`` at level 0 to the carried radius at level 1.
    """

    params = 0.05

    def __init__(self, loose: float):
        self.loose = loose

    def tightened(self, params, level):
        return self.loose + level * (params - self.loose)

    def step(self, state: State, action: jax.Array) -> State:
        state = super().step(state, action)
        p = state.pipeline_state
        radius = state.info.get(ENV_PARAMS_KEY, self.params)
        success = (jnp.abs(p.pos - p.goal) < radius).astype(jnp.float32)
        truncation = state.info["truncation"] * (1.0 - success)
        return state.replace(
            done=jnp.maximum(success, truncation),
            metrics={**state.metrics, "success": success},
            info={**state.info, "termination": success, "truncation": truncation},
        )


CONFIG = dataclasses.replace(
    PROBE_CONFIG, tolerance_curriculum=True, curriculum_success=0.5, curriculum_step=0.3
)


def run_epochs(env, epochs: int):
    trainer = make_train(CONFIG, env)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    levels, carried = [float(state.curriculum)], [np.asarray(state.env_state.info[ENV_PARAMS_KEY])]
    epoch = jax.jit(trainer.epoch)
    for _ in range(epochs):
        state, metrics = epoch(state, PROBE_HPARAMS)
        assert float(metrics["train/curriculum_level"]) == float(state.curriculum)
        levels.append(float(state.curriculum))
        carried.append(np.asarray(state.env_state.info[ENV_PARAMS_KEY]))
    return trainer, state, levels, carried


def test_a_succeeding_run_tightens_step_by_step_up_to_the_envs_own_task():
    # Every start is within 2.0 of its goal: each loose episode succeeds at its first step.
    env = TolerancePointMass(loose=2.0)
    _, _, levels, carried = run_epochs(env, 5)
    np.testing.assert_allclose(levels, [0.0, 0.3, 0.6, 0.9, 1.0, 1.0], atol=1e-6)
    assert levels[-1] == 1.0  # exactly the env's task, no float drift
    for level, radius in zip(levels, carried, strict=True):
        np.testing.assert_allclose(radius, env.tightened(env.params, level), rtol=1e-6)
        assert radius.shape == (CONFIG.num_envs,)


def test_a_failing_run_stays_at_the_loose_task():
    env = TolerancePointMass(loose=1e-9)  # nothing succeeds, even at level 0
    _, _, levels, carried = run_epochs(env, 2)
    assert levels == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(carried[-1], 1e-9)


def test_evaluation_scores_the_envs_own_task_whatever_the_level():
    loose = TolerancePointMass(loose=2.0)
    trainer, state, _, _ = run_epochs(loose, 1)
    assert float(state.curriculum) < 1.0
    own = make_train(dataclasses.replace(CONFIG, tolerance_curriculum=False), loose)
    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(
        jax.jit(trainer.evaluate)(state, key)["eval/success_rate"],
        jax.jit(own.evaluate)(state, key)["eval/success_rate"],
    )


def test_without_a_curriculum_the_level_is_one_and_no_metric_is_added():
    trainer = make_train(PROBE_CONFIG, TolerancePointMass(loose=2.0))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    assert float(state.curriculum) == 1.0
    assert ENV_PARAMS_KEY not in state.env_state.info
    _, metrics = jax.jit(trainer.epoch)(state, PROBE_HPARAMS)
    assert "train/curriculum_level" not in metrics


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"curriculum_success": 0.0}, "curriculum_success"),
        ({"curriculum_step": 1.5}, "curriculum_step"),
    ],
)
def test_check_config_refuses_bad_rates(changes, field):
    with pytest.raises(ValueError, match=field):
        check_config(dataclasses.replace(CONFIG, **changes), PROBE_HPARAMS, TolerancePointMass(2.0))


def test_check_config_refuses_an_env_without_tightened():
    with pytest.raises(ValueError, match="tightened"):
        check_config(CONFIG, PROBE_HPARAMS, PointMass())


def test_the_arm_env_tightens_geometrically_and_keeps_free_quantities_free():
    env = td3x.make_env("open", mode="kinematic", pool_size=64, curriculum_start=(0.05, 0.5, 1.0))
    params = env.params  # r_T 0.01 m, theta_T 0.01 rad, v_T inf
    for level, r_T, theta_T in [
        (0.0, 0.05, 0.5),
        (0.5, math.sqrt(0.05 * 0.01), math.sqrt(0.5 * 0.01)),
        (1.0, 0.01, 0.01),
    ]:
        task = jax.jit(env.tightened)(params, jnp.float32(level)).reward
        np.testing.assert_allclose([task.r_T, task.theta_T], [r_T, theta_T], rtol=1e-5)
        assert np.isinf(task.v_T)
        assert task.w_a == params.reward.w_a  # only the task's tolerances move
    rest = params.replace(reward=params.reward.replace(v_T=0.05, theta_T=math.inf))
    start = env.tightened(rest, jnp.float32(0.0)).reward
    np.testing.assert_allclose(start.v_T, 1.0)
    assert np.isinf(start.theta_T)
    # A start tighter than the final task is never used: the task only ever loosens from it.
    strict = params.replace(reward=params.reward.replace(r_T=0.1))
    np.testing.assert_allclose(env.tightened(strict, jnp.float32(0.0)).reward.r_T, 0.1)


def test_the_level_note_says_the_training_task_in_words():
    env = td3x.make_env(
        "open", mode="kinematic", pool_size=64, reward={"r_T": 0.01, "theta_T": 0.01, "v_T": 0.05}
    )
    hparams = PROBE_HPARAMS
    note = functools.partial(curriculum.level_note, env, hparams)
    assert note(0.0) == (
        "tolerance curriculum at level 0.00: training to 5 cm, 0.5 rad, at rest <= 1 rad/s"
    )
    # Halfway, each tolerance is the geometric mean of its ends: sqrt(5 cm * 1 cm) = 2.236 cm,
    # sqrt(0.5 * 0.01) = 0.0707 rad, sqrt(1 * 0.05) = 0.2236 rad/s.
    assert note(0.5).endswith("level 0.50: training to 2.24 cm, 0.0707 rad, at rest <= 0.224 rad/s")
    assert note(1.0).endswith("level 1.00: training to 1 cm, 0.01 rad, at rest <= 0.05 rad/s")


def test_a_run_with_a_curriculum_prints_its_training_task(tmp_path, capsys):
    spec = test_runner.tiny_spec(tmp_path, "--tolerance-curriculum")
    runner.Run.start(spec, tmp_path / "run").run(console=True, stop_after=2)
    lines = capsys.readouterr().out.splitlines()
    # The paper preset's task is eq. 17 (1 cm, 0.01 rad, speed free): the speed stays free.
    start = "  tolerance curriculum at level 0.00: training to 5 cm, 0.5 rad, speed free"
    assert lines.count(start) == 1, lines  # said once: after the first epoch, not again unchanged
    assert lines.index(start) == 1 + next(i for i, x in enumerate(lines) if x.startswith("step "))


@pytest.mark.parametrize("loose", [(0.05, 0.5), (0.05, -0.5, 1.0), (0.05, 0.5, math.inf)])
def test_a_malformed_curriculum_start_is_refused(loose):
    with pytest.raises(ValueError, match="curriculum_start"):
        td3x.make_env("open", mode="kinematic", pool_size=64, curriculum_start=loose)


@pytest.mark.parametrize(
    ("level", "episodes", "success", "expected"),
    [
        (0.0, 10, 0.6, 0.1),  # succeeded: one step up
        (0.3, 10, 0.49, 0.3),  # short of curriculum_success: stays
        (0.3, 0, 1.0, 0.3),  # no episode finished: stays
        (0.95, 10, 0.9, 1.0),  # capped at the full task
        (0.9 - 1e-7, 10, 0.5, 1.0),  # float drift short of 1 snaps to it (inclusive success)
    ],
)
def test_next_level_hand_computed(level, episodes, success, expected):
    config = TrainConfig(tolerance_curriculum=True, curriculum_success=0.5, curriculum_step=0.1)
    got = curriculum.next_level(
        config, jnp.float32(level), jnp.float32(episodes), jnp.float32(success)
    )
    assert float(got) == pytest.approx(expected, abs=1e-7)
