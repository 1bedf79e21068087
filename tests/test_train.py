"""Trainer tests: config checks, presets, transitions, determinism, vmap, compile-once, NaN
containment, and learning on a point-mass probe and on td3x's arm (open scene, kinematic)."""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import re
import time
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

import td3x
from td3x.agent import networks
from td3x.sim.wrappers import ENV_PARAMS_KEY
from td3x.training.config import Hparams, TrainConfig, check_config, default_hparams
from td3x.training.loop import Trainer, make_train
from td3x.training.presets import apply_preset

# --- probe environments ---


@flax.struct.dataclass
class PointState:
    """The probe's physics: 1-D position, goal, step counter, and the NaN variant's draws.

    Attributes:
        pos: Position.
        goal: Goal position.
        t: Steps taken in the episode (float32).
        cursed: The episode's physics blows up (NaN) at its 3rd step (`NanPointMass` only).
        raw_nan: Whether that blow-up is reported raw (NaN) or sanitized.
    """

    pos: jax.Array
    goal: jax.Array
    t: jax.Array
    cursed: jax.Array
    raw_nan: jax.Array


class PointMass(Env):
    """1-D point mass reaching a goal: obs = [pos, goal, t / max_steps], pos += 0.1 * a.

    reward = -|pos - goal|; termination with metrics["success"] = 1 when |pos - goal| < 0.05;
    truncation (info["truncation"]) at `max_steps`. Starts and goals are uniform in [-0.5, 0.5].
    """

    max_steps = 20
    dt = 0.1
    nan_probability = 0.0

    @property
    def observation_size(self) -> int:
        return 3

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "probe"

    def _obs(self, p: PointState) -> jax.Array:
        return jnp.stack([p.pos, p.goal, p.t / self.max_steps])

    def reset(self, rng: jax.Array) -> State:
        k_pos, k_goal, k_curse, k_raw = jax.random.split(rng, 4)
        p = PointState(
            pos=jax.random.uniform(k_pos, (), minval=-0.5, maxval=0.5),
            goal=jax.random.uniform(k_goal, (), minval=-0.5, maxval=0.5),
            t=jnp.zeros((), jnp.float32),
            cursed=jax.random.bernoulli(k_curse, self.nan_probability),
            raw_nan=jax.random.bernoulli(k_raw, 0.5),
        )
        zero = jnp.zeros(())
        return State(
            pipeline_state=p,
            obs=self._obs(p),
            reward=zero,
            done=zero,
            metrics={"success": zero, "collision": zero, "nan": zero},
            info={"termination": zero, "truncation": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        p = state.pipeline_state
        pos = jnp.clip(p.pos + 0.1 * jnp.clip(action[0], -1.0, 1.0), -1.0, 1.0)
        t = p.t + 1
        blown_up = p.cursed & (t == 3)  # NaN physics, in cursed episodes only
        pos = jnp.where(blown_up, jnp.nan, pos)
        p = p.replace(pos=pos, t=t)
        dist = jnp.abs(pos - p.goal)
        success = (dist < 0.05) & ~blown_up
        truncation = (t >= self.max_steps) & ~success & ~blown_up
        termination = success | blown_up
        obs, rew = self._obs(p), -dist
        # Half of the NaN steps report raw NaNs, half are sanitized as td3x's env does (previous
        # observation, reward 0): only the "nan" metric can keep those out of the buffer.
        sanitize = blown_up & ~p.raw_nan
        obs = jnp.where(sanitize, state.obs, obs)
        rew = jnp.where(sanitize, 0.0, rew)
        f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
        return state.replace(
            pipeline_state=p,
            obs=obs,
            reward=rew,
            done=f32(termination | truncation),
            metrics={"success": f32(success), "collision": jnp.zeros(()), "nan": f32(blown_up)},
            info={**state.info, "termination": f32(termination), "truncation": f32(truncation)},
        )


class NanPointMass(PointMass):
    """PointMass whose episodes blow up (NaN physics at step 3) with probability 0.3."""

    nan_probability = 0.3


class ThreeStepEnv(PointMass):
    """Every episode succeeds at its 3rd step with reward 1 per step (for `evaluate`)."""

    def step(self, state: State, action: jax.Array) -> State:
        state = super().step(state, action)
        t = state.pipeline_state.t
        one = jnp.ones(())
        success = (t == 3).astype(jnp.float32)
        return state.replace(
            reward=one,
            done=success,
            metrics={**state.metrics, "success": success},
            info={**state.info, "termination": success, "truncation": 0.0 * one},
        )


class ScaledPointMass(PointMass):
    """PointMass whose reward is scaled by the parameter its state carries (1 without one)."""

    def step(self, state: State, action: jax.Array) -> State:
        state = super().step(state, action)
        scale = state.info.get(ENV_PARAMS_KEY, jnp.ones(()))
        return state.replace(reward=state.reward * scale)


SMALL_NETS = {"actor_hidden": (32, 32), "critic_hidden": (32, 32)}

PROBE_CONFIG = TrainConfig(
    num_envs=16,
    total_env_steps=20_000,
    steps_per_epoch=25,
    prefill_env_steps=512,
    updates_per_step=2,
    batch_size=128,
    buffer_capacity=20_000,
    eval_every=10,
    eval_envs=64,
    **SMALL_NETS,
)
"""The probe's learning budget: 20k env steps (~1 s of training after compilation)."""

PROBE_HPARAMS = default_hparams(actor_lr=1e-3, critic_lr=1e-3)


@functools.cache
def probe_setup(preset: str) -> tuple[Trainer, Hparams]:
    config, hparams, _, _ = apply_preset(preset, PROBE_CONFIG, PROBE_HPARAMS)
    env = PointMass()
    check_config(config, hparams, env)
    return make_train(config, env), hparams


@functools.cache
def jitted_train(preset: str):
    trainer, _ = probe_setup(preset)
    return jax.jit(trainer.train)


@functools.cache
def probe_run(preset: str, seed: int):
    _, hparams = probe_setup(preset)
    return jax.block_until_ready(jitted_train(preset)(jax.random.PRNGKey(seed), hparams))


def leaves_with_paths(tree) -> list[tuple[str, np.ndarray]]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(jax.tree_util.keystr(path), np.asarray(leaf)) for path, leaf in flat]


# --- config, hparams and presets ---


def check(config: TrainConfig, hparams: Hparams | None = None) -> None:
    hparams = default_hparams() if hparams is None else hparams
    check_config(config, hparams, PointMass())


def test_default_config_and_probe_config_pass_checks():
    check(TrainConfig())
    check(PROBE_CONFIG, PROBE_HPARAMS)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"batch_size": 512, "buffer_capacity": 256, "prefill_env_steps": 512}, "batch_size"),
        ({"policy_delay": 0}, "policy_delay"),
        ({"updates_per_step": 0}, "updates_per_step"),
        ({"num_envs": 0}, "num_envs"),
        ({"prefill_env_steps": 10}, "prefill_env_steps"),
        ({"noise_schedule": "sawtooth"}, "noise_schedule"),
        ({"activation": "swish"}, "activation"),
        ({"matmul_dtype": "float16"}, "matmul_dtype"),
        ({"actor_hidden": (32, 0)}, "actor_hidden"),
    ],
)
def test_check_config_names_the_bad_field(changes, field):
    with pytest.raises(ValueError, match=field):
        check(dataclasses.replace(PROBE_CONFIG, **changes))


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"actor_lr": -1e-3}, "actor_lr"),
        ({"gamma": 1.5}, "gamma"),
        ({"noise_start": 0.1, "noise_floor": 0.2}, "noise_floor"),
    ],
)
def test_check_config_names_the_bad_hparam(overrides, field):
    with pytest.raises(ValueError, match=field):
        check(PROBE_CONFIG, default_hparams(**overrides))


def test_check_config_checks_per_ranges_only_when_prioritized():
    bad = default_hparams(per_beta0=1.5)
    check(PROBE_CONFIG, bad)
    with pytest.raises(ValueError, match="per_beta0"):
        check(dataclasses.replace(PROBE_CONFIG, prioritized=True), bad)


def test_memory_budget_refused_with_the_needed_size():
    # One probe transition: obs 3 + action 1 + reward 1 + next_obs 3 + discount 1 floats = 36 B,
    # plus a 4 B priority: 40 B a slot, so 1e8 slots need about 4e9 B = 3.7 GiB (plus scratch).
    config = dataclasses.replace(PROBE_CONFIG, buffer_capacity=100_000_000, memory_budget_gb=1.0)
    with pytest.raises(ValueError, match="memory_budget_gb") as err:
        check(config)
    needed = float(re.search(r"needs (\d+\.\d) GiB", str(err.value)).group(1))
    assert 40e8 / 2**30 < needed < 50e8 / 2**30
    check(dataclasses.replace(config, memory_budget_gb=8.0))


def test_default_hparams_are_float32_and_take_td3_fields():
    hparams = default_hparams(actor_lr=1e-3, noise_start=0.3)
    assert all(leaf.dtype == jnp.float32 and leaf.shape == () for leaf in jax.tree.leaves(hparams))
    assert float(hparams.td3.actor_lr) == pytest.approx(1e-3)
    assert float(hparams.td3.critic_lr) == pytest.approx(3e-4)
    assert float(hparams.noise_start) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="actor_learning_rate"):
        default_hparams(actor_learning_rate=1.0)


def test_presets():
    config = dataclasses.replace(PROBE_CONFIG, total_env_steps=100_000)
    paper, paper_hp, paper_env, _ = apply_preset("paper", config, PROBE_HPARAMS)
    assert paper.prioritized and paper.noise_schedule == "linear"
    assert float(paper_hp.noise_start) == pytest.approx(0.3)
    assert float(paper_hp.noise_floor) == pytest.approx(0.05)
    assert float(paper_hp.noise_decay_steps) == pytest.approx(60_000)
    assert float(paper_hp.per_alpha) == pytest.approx(0.6)
    assert float(paper_hp.per_beta0) == pytest.approx(0.4)
    assert float(paper_hp.per_beta_anneal_steps) == pytest.approx(100_000)
    assert paper_env == {"filter_order": 2}
    vanilla, vanilla_hp, vanilla_env, _ = apply_preset("vanilla", paper, paper_hp)
    assert not vanilla.prioritized and vanilla.noise_schedule == "constant"
    assert float(vanilla_hp.noise_start) == float(vanilla_hp.noise_floor) == pytest.approx(0.1)
    assert vanilla_env == {"filter_order": 0}
    assert float(vanilla_hp.td3.actor_lr) == pytest.approx(1e-3)  # untouched by presets
    executable, executable_hp, executable_env, executable_reward = apply_preset(
        "executable", config, PROBE_HPARAMS
    )
    assert executable.prioritized and executable.tolerance_curriculum
    assert float(executable_hp.noise_decay_steps) == pytest.approx(60_000)  # the paper's noise
    assert executable_env["filter_order"] == 2 and executable_env["filter_anti_windup"]
    assert executable_env["observation"] == ("markov", "joint_accelerations")
    assert executable_env["servo"] == {"law": "time_optimal"}
    assert executable_env["max_joint_jerk"] == 100.0
    assert executable_env["eval_shield"] is True and "shield" not in executable_env
    assert executable_reward == {
        "r_T": 0.01,
        "theta_T": 0.01,
        "v_T": 0.05,
        "precision_form": "potential",
    }
    with pytest.raises(ValueError, match=r"executable.*paper.*vanilla"):
        apply_preset("fast", config, PROBE_HPARAMS)


def test_run_lengths():
    # 512 prefill env steps = 32 vectorized steps of 16; (20000 - 512) / 400 = 48.7 -> 49 epochs,
    # rounded up to a multiple of eval_every = 10: 50 epochs, 5 evaluations.
    trainer, _ = probe_setup("vanilla")
    assert trainer.prefill_iterations == 32
    assert (trainer.num_epochs, trainer.num_evals) == (50, 5)
    assert trainer.env_steps_after(50) == 512 + 50 * 400
    assert trainer.eval_steps == PointMass.max_steps


# --- transitions and evaluation ---


def test_prefill_transitions_bootstrap_truncation_not_termination():
    trainer, hparams = probe_setup("vanilla")
    state = jax.jit(trainer.init)(jax.random.PRNGKey(3), hparams)
    size = int(state.buffer.size)
    assert size == trainer.prefill_iterations * PROBE_CONFIG.num_envs
    assert int(state.iterations) == trainer.prefill_iterations
    data = jax.tree.map(lambda x: np.asarray(x[:size]), state.buffer.data)
    # next_obs is the pre-reset final observation: same goal as obs, one step later.
    np.testing.assert_array_equal(data.next_obs[:, 1], data.obs[:, 1])
    np.testing.assert_allclose(
        data.next_obs[:, 2] - data.obs[:, 2], 1 / PointMass.max_steps, atol=1e-6
    )
    reached = np.abs(data.next_obs[:, 0] - data.next_obs[:, 1]) < 0.05
    truncated = np.isclose(data.next_obs[:, 2], 1.0) & ~reached
    np.testing.assert_array_equal(data.discount, np.where(reached, 0.0, 1.0))
    assert reached.any() and truncated.any()
    assert np.all(data.discount[truncated] == 1.0)
    assert np.all(np.abs(data.action) <= 1.0)
    # The normalizer saw every prefill observation.
    assert float(state.normalizer.count) == size


def test_evaluate_counts_each_env_first_episode_only():
    env = ThreeStepEnv()
    config = dataclasses.replace(PROBE_CONFIG, eval_envs=8)
    trainer = make_train(config, env)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    metrics = jax.jit(trainer.evaluate)(state, jax.random.PRNGKey(1))
    assert float(metrics["eval/success_rate"]) == 1.0
    assert float(metrics["eval/collision_rate"]) == 0.0
    assert float(metrics["eval/episode_length"]) == 3.0
    assert float(metrics["eval/episode_return"]) == 3.0
    assert float(metrics["eval/execution_time_s"]) == pytest.approx(3 * env.dt)


class ShieldedThreeStepEnv(ThreeStepEnv):
    """ThreeStepEnv whose "shield" changes the 2nd step of every episode and no other."""

    def reset(self, rng: jax.Array) -> State:
        state = super().reset(rng)
        return state.replace(metrics={**state.metrics, "shield_intervened": jnp.zeros(())})

    def step(self, state: State, action: jax.Array) -> State:
        state = super().step(state, action)
        second = (state.pipeline_state.t == 2).astype(jnp.float32)
        return state.replace(metrics={**state.metrics, "shield_intervened": second})


def test_shield_rates_count_the_steps_the_shield_changed():
    """eval/shield_rate: 1 of each first episode's 3 steps. train/shield_rate: the prefill's 32
    steps leave every env at t = 2, so the epoch's 25 steps run t = 3, 1, 2, 3, 1, 2, ...: the 2nd
    steps are epoch steps 2, 5, ..., 23, 8 of 25."""
    config = dataclasses.replace(PROBE_CONFIG, eval_envs=8)
    trainer = make_train(config, ShieldedThreeStepEnv())
    assert trainer.prefill_iterations == 32
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    evaluated = jax.jit(trainer.evaluate)(state, jax.random.PRNGKey(1))
    assert float(evaluated["eval/shield_rate"]) == pytest.approx(1 / 3)
    _, trained = jax.jit(trainer.epoch)(state, PROBE_HPARAMS)
    assert float(trained["train/shield_rate"]) == pytest.approx(8 / 25)
    # An env without the metric reports no shield at all.
    plain = make_train(config, ThreeStepEnv())
    state = jax.jit(plain.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    assert float(jax.jit(plain.evaluate)(state, jax.random.PRNGKey(1))["eval/shield_rate"]) == 0


class PointMassScoredAsThreeSteps(PointMass):
    """Trains as PointMass, is evaluated as ThreeStepEnv (the `evaluation_env` hook)."""

    evaluation_env = ThreeStepEnv()


def test_evaluate_runs_on_the_env_evaluation_env():
    config = dataclasses.replace(PROBE_CONFIG, eval_envs=8)
    trainer = make_train(config, PointMassScoredAsThreeSteps())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    metrics = jax.jit(trainer.evaluate)(state, jax.random.PRNGKey(1))
    assert float(metrics["eval/success_rate"]) == 1.0
    assert float(metrics["eval/episode_length"]) == 3.0


def test_hparams_env_reaches_every_training_env_and_survives_resets():
    """Per-run env parameters (`Hparams.env`) ride in the env states: two runs of one vmapped
    program that differ only in them store rewards in that ratio; auto-resets keep them."""
    trainer = make_train(PROBE_CONFIG, ScaledPointMass())
    hparams = jax.tree.map(
        lambda *xs: jnp.stack(xs),
        PROBE_HPARAMS.replace(env=jnp.float32(1.0)),
        PROBE_HPARAMS.replace(env=jnp.float32(3.0)),
    )
    keys = jnp.stack([jax.random.PRNGKey(0)] * 2)
    state = jax.jit(jax.vmap(trainer.init))(keys, hparams)
    carried = np.asarray(state.env_state.info[ENV_PARAMS_KEY])
    np.testing.assert_array_equal(carried, [[1.0] * 16, [3.0] * 16])
    rewards = np.asarray(state.buffer.data.reward)[:, : int(state.buffer.size[0])]
    assert trainer.prefill_iterations > PointMass.max_steps  # the prefill crossed auto-resets
    np.testing.assert_allclose(rewards[1], 3.0 * rewards[0], rtol=1e-6)
    assert np.abs(rewards[0]).max() > 0
    # Without them the env steps with its own (unit scale: the first run's rewards, up to the
    # float rounding vmap's batching may change).
    plain = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    assert ENV_PARAMS_KEY not in plain.env_state.info
    np.testing.assert_allclose(plain.buffer.data.reward, state.buffer.data.reward[0], rtol=1e-6)


# --- determinism, vmap, compile once ---


def test_same_seed_bit_identical_and_different_seed_differs():
    first_state, first_metrics = probe_run("paper", 0)
    again_state, again_metrics = jax.block_until_ready(
        jitted_train("paper")(jax.random.PRNGKey(0), probe_setup("paper")[1])
    )
    for (path, a), (_, b) in zip(
        leaves_with_paths((first_state, first_metrics)),
        leaves_with_paths((again_state, again_metrics)),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b, err_msg=path)
    # The run really used PER: priorities moved away from the initial max priority.
    priorities = np.asarray(first_state.buffer.priorities)
    assert len(np.unique(priorities)) > 100
    other_state, _ = probe_run("paper", 1)
    for field in ("agent", "buffer", "env_state", "key"):
        a, b = getattr(first_state, field), getattr(other_state, field)
        assert any(
            not np.array_equal(x, y)
            for (_, x), (_, y) in zip(leaves_with_paths(a), leaves_with_paths(b), strict=True)
        ), field


def test_vmapped_seeds_match_single_runs():
    # Not bitwise on CPU: under vmap XLA runs the networks' matmuls as batched dot_generals,
    # which round differently (relative differences ~1e-5 from the first update on), and over a
    # long run such differences flip discrete events (an episode ending one step earlier) and
    # trajectories diverge. So a short run (prefill, one epoch of 5 steps = 10 TD3 updates, one
    # evaluation) is compared: integer leaves (counters, buffer pointers, keys, episode
    # lengths) exactly, float leaves to rtol 1e-4 / atol 1e-5.
    config = dataclasses.replace(PROBE_CONFIG, total_env_steps=592, steps_per_epoch=5, eval_every=1)
    config, hparams, _, _ = apply_preset("paper", config, PROBE_HPARAMS)
    trainer = make_train(config, PointMass())
    assert trainer.num_epochs == 1
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    batched = jax.jit(jax.vmap(trainer.train, in_axes=(0, None)))(keys, hparams)
    single_train = jax.jit(trainer.train)
    for i in range(2):
        single = single_train(keys[i], hparams)
        member = jax.tree.map(lambda x, i=i: x[i], batched)
        for (path, a), (_, b) in zip(
            leaves_with_paths(member), leaves_with_paths(single), strict=True
        ):
            if np.issubdtype(a.dtype, np.floating):
                np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5, err_msg=path)
            else:
                np.testing.assert_array_equal(a, b, err_msg=path)
        assert int(member[0].agent.update_step) == 10


def test_epoch_compiles_once_and_hparams_are_traced():
    config = dataclasses.replace(PROBE_CONFIG, steps_per_epoch=5, prioritized=True)
    trainer = make_train(config, PointMass())
    traces = []

    def counted_epoch(state, hparams):
        traces.append(1)
        return trainer.epoch(state, hparams)

    epoch = jax.jit(counted_epoch, donate_argnums=0)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    losses = []
    for lr, sigma in ((1e-3, 0.1), (2e-3, 0.2), (5e-4, 0.3)):
        hparams = default_hparams(actor_lr=lr, noise_start=sigma, noise_floor=0.05, per_beta0=sigma)
        state, metrics = epoch(state, hparams)
        losses.append(float(metrics["train/critic_loss"]))
        assert float(metrics["train/noise_scale"]) == pytest.approx(sigma)
    assert len(traces) == 1
    assert epoch._cache_size() == 1
    assert int(state.epoch) == 3
    expected_iterations = trainer.prefill_iterations + 3 * config.steps_per_epoch
    assert int(state.iterations) == expected_iterations
    assert int(state.agent.update_step) == 3 * config.steps_per_epoch * config.updates_per_step


# --- the static schedule of delayed actor updates ---

SCHEDULE_CONFIG = dataclasses.replace(
    PROBE_CONFIG,
    num_envs=4,
    prefill_env_steps=128,
    steps_per_epoch=3,
    updates_per_step=4,
    batch_size=32,
    buffer_capacity=512,
    prioritized=True,
    actor_hidden=(24,),
    critic_hidden=(16,),
)
"""Four updates per env step with policy_delay 2: two static groups; actor width 24 only."""


def schedule_epoch(config: TrainConfig):
    trainer = make_train(config, PointMass())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(3), PROBE_HPARAMS)
    return jax.jit(trainer.epoch)(state, PROBE_HPARAMS)


def test_static_schedule_runs_the_traced_delay_updates(monkeypatch):
    # Same updates in the same order; under jit XLA fuses the critic step differently beside a
    # cond than beside the inlined actor step, so a few float leaves differ by an ulp or two
    # (run eagerly under jax.disable_jit() the two epochs are bit-identical, ~40 s on 2 cores).
    static = schedule_epoch(SCHEDULE_CONFIG)
    monkeypatch.setattr(td3x.agent.td3, "has_static_schedule", lambda *_: False)
    traced = schedule_epoch(SCHEDULE_CONFIG)
    for (path, a), (_, b) in zip(leaves_with_paths(static), leaves_with_paths(traced), strict=True):
        if np.issubdtype(a.dtype, np.floating) and "actor" not in path:
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7, err_msg=path)
        else:
            np.testing.assert_array_equal(a, b, err_msg=path)
    agent = static[0].agent
    assert int(agent.update_step) == 3 * 4
    assert int(agent.actor_opt_state.count) == 3 * 4 // 2


def vmapped_epoch_primitives(config: TrainConfig, members: int = 2) -> list:
    """(primitive name, output shapes) of every equation of vmap(epoch) over stacked states."""
    trainer = make_train(config, PointMass())
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(members)])
    states = jax.eval_shape(jax.vmap(trainer.init, in_axes=(0, None)), keys, PROBE_HPARAMS)
    vmapped = jax.vmap(trainer.epoch, in_axes=(0, None))
    found = []

    def walk(jaxpr) -> None:
        for eqn in jaxpr.eqns:
            found.append((eqn.primitive.name, [tuple(v.aval.shape) for v in eqn.outvars]))
            for param in eqn.params.values():
                for sub in param if isinstance(param, (tuple, list)) else (param,):
                    if isinstance(sub, jax.extend.core.ClosedJaxpr):
                        walk(sub.jaxpr)
                    elif isinstance(sub, jax.extend.core.Jaxpr):
                        walk(sub)

    walk(jax.make_jaxpr(vmapped)(states, PROBE_HPARAMS).jaxpr)
    return found


def test_vmapped_static_schedule_selects_no_actor_and_keeps_the_fallback_select():
    actor_kernel = (2, PointMass().observation_size, 24)
    selects = [
        shapes
        for name, shapes in vmapped_epoch_primitives(SCHEDULE_CONFIG)
        if name == "select_n" and actor_kernel in shapes
    ]
    assert selects == []
    names = {name for name, _ in vmapped_epoch_primitives(SCHEDULE_CONFIG)}
    assert "cond" not in names
    # Three updates per env step with policy_delay 2 keep the traced phase: a batched select.
    fallback = dataclasses.replace(SCHEDULE_CONFIG, updates_per_step=3)
    assert any(
        name == "select_n" and actor_kernel in shapes
        for name, shapes in vmapped_epoch_primitives(fallback)
    )


def test_sum_tree_trainer_follows_per_alpha_and_matches_the_cdf_trainer():
    tree_config = dataclasses.replace(SCHEDULE_CONFIG, per_sum_tree=True)
    trainer = make_train(tree_config, PointMass())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(3), PROBE_HPARAMS)
    assert state.buffer.mass_tree.shape == (2 * 512,)
    hparams = default_hparams(actor_lr=1e-3, critic_lr=1e-3, per_alpha=0.3)
    state, _ = jax.jit(trainer.epoch)(state, hparams)
    assert float(state.buffer.tree_alpha) == pytest.approx(0.3)
    rebuilt = td3x.agent.replay.with_tree_alpha(state.buffer, 0.3).mass_tree
    np.testing.assert_array_equal(state.buffer.mass_tree, rebuilt)
    # With the CDF sampler the same key draws the same slots; only float32 rounding differs.
    tree_run, cdf_run = schedule_epoch(tree_config), schedule_epoch(SCHEDULE_CONFIG)
    for (path, a), (_, b) in zip(
        leaves_with_paths(tree_run[0].agent), leaves_with_paths(cdf_run[0].agent), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=path)


# --- NaN containment ---


def test_nan_steps_never_reach_the_buffer():
    env = NanPointMass()
    config = dataclasses.replace(
        PROBE_CONFIG, total_env_steps=4_000, buffer_capacity=8_000, eval_every=2, prioritized=True
    )
    check_config(config, PROBE_HPARAMS, env)
    trainer = make_train(config, env)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), PROBE_HPARAMS)
    size_after_prefill = int(state.buffer.size)
    assert size_after_prefill < trainer.prefill_iterations * config.num_envs  # NaNs dropped
    epoch = jax.jit(trainer.epoch, donate_argnums=0)
    nan_episodes = 0.0
    num_epochs = 6
    for _ in range(num_epochs):
        state, metrics = epoch(state, PROBE_HPARAMS)
        nan_episodes += float(metrics["train/nan_episodes"])
    assert nan_episodes > 0
    inserted = int(state.buffer.size) - size_after_prefill
    offered = num_epochs * config.steps_per_epoch * config.num_envs
    assert inserted == offered - nan_episodes  # exactly the NaN-flagged steps are missing
    size = int(state.buffer.size)
    data = jax.tree.map(lambda x: np.asarray(x[:size]), state.buffer.data)
    for name, leaf in leaves_with_paths(data):
        assert np.all(np.isfinite(leaf)), name
    sanitized = (data.reward == 0.0) & np.all(data.next_obs == data.obs, axis=-1)
    assert not sanitized.any()  # the finite-looking NaN steps are out too
    assert np.all(np.isfinite(np.asarray(state.buffer.priorities)))
    for name, leaf in leaves_with_paths(state.agent):
        assert np.all(np.isfinite(leaf)), name


# --- learning ---


@pytest.mark.parametrize("preset", ["paper", "vanilla"])
def test_learns_point_mass(preset):
    """Both presets solve the probe (eval success >= 0.9) within 20k env steps."""
    _, metrics = probe_run(preset, 0)
    success = np.asarray(metrics.eval["eval/success_rate"])
    assert success[-1] >= 0.9, success
    assert np.asarray(metrics.train["train/success_rate"])[-1] >= 0.8
    assert np.all(np.isfinite(np.asarray(metrics.train["train/critic_loss"])))


# --- learning on td3x's arm ---


def _load_tool(name: str):
    """A script of experiments/tools/ as a module (its `main` does not run)."""
    path = Path(__file__).resolve().parents[1] / "experiments" / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ARM_SEED_BUDGET = _load_tool("arm_seed_budget")
ARM_ENV_STEPS = 150_000
"""Env-step budget of the arm learning test (prefill included): ~2-4 min alone on 2 CPU cores."""
ARM_SUCCESS = 0.7
"""Eval success (5 cm, orientation free, the policy alone) the arm test requires. Measured at this
budget, 128 eval episodes, seeds 0-3, by `python experiments/tools/arm_seed_budget.py 150000
fine=time_optimal` (seeds vmapped, 503 s on this project's 2-core CPU, 2026-12-21): 0.813, 0.781,
0.859, 0.930, mean 0.846 (the issue's 80 % is met on average, not by every seed); seeds 4-11
(`... seeds=4-11`, 222 s, 2026-12-22): 0.906, 0.867, 0.922, 0.898, 0.898, 0.898, 0.836, 0.836.
On 2026-12-17,
before later changes to the step's arithmetic, the same seeds gave 0.930, 0.859, 0.906, 0.914 with
4 updates per step (0.844, 0.883, 0.875, 0.953 with 8, so the test takes 4). A threshold of 0.8
sat inside that spread: a change of float rounding (another CPU's codegen, a reordered sum) is a
new draw, so the threshold keeps a margin below the lowest seed. Under the suite's fast-compile
settings (conftest's TEST_XLA_OPTIONS) the 2026-12-17 run gave 0.805, 0.859, 0.813, 0.914, a draw
of its own, so training compiles with XLA's defaults."""
ARM_FINE_EXECUTABLE = 0.5
"""Executable arrivals (1 cm, 0.01 rad, at rest <= 0.05 rad/s, no collision, no limit violation)
the same trained policy must reach with the fine positioning (the time-optimal servo taking over
at 5 cm; filter off, no shield), on 128 held-out problems (`arm_seed_budget.fine_positioning_rates`).
Measured with ARM_SUCCESS's run: 0.695, 0.820, 0.875, 0.812 for seeds 0-3 (seeds 4-11: 0.750,
0.812, 0.766, 0.789, 0.820, 0.836, 0.703, 0.773); untrained (`...
arm_seed_budget.py 2700 fine=time_optimal`: the prefill and one epoch) 0.008, 0.023, 0.000,
0.016. The executable preset's own learning is not what this tests: on `open` its learning curve
is flat to about 300,000 env steps (experiments/README.md), and at this budget seeds 0-3 gave
0.188, 0.313, 0.023, 0.055 (CI's seed 0 later 0.031), no threshold apart from untrained; it is
measured at 600,000 env steps on the CPU and on the GPU recipes instead."""


def test_arm_open_scene_learns_to_reach_and_with_fine_positioning_arrives_executable(
    xla_defaults,
):
    """Vanilla TD3 learns the open scene within 150k env steps; with the fine positioning its policy
    ends executable.

    Training and its eval: tolerances r_T = 0.05 m, orientation ignored (theta_T = pi); episodes
    of 100 steps (5 s); the robot's own velocity and acceleration limits; no action filter
    (vanilla). 32 envs, 4 updates per vectorized step, 128-128 networks. One evaluation at the
    end, 128 fresh episodes. A random policy succeeds in about 5-10 % of episodes. Then the
    executable criterion (1 cm, 0.01 rad, at rest) on 128 held-out problems with the time-optimal
    servo taking over at 5 cm, as `td3x eval` scores "policy + fine positioning".
    """
    trainer, hparams, env = ARM_SEED_BUDGET.arm_trainer("vanilla", ARM_ENV_STEPS)
    assert trainer.num_evals == 1
    assert trainer.env_steps_after(trainer.num_epochs) <= ARM_ENV_STEPS + 640
    start = time.perf_counter()
    # XLA's default optimization, as the thresholds were measured (the run is compute-bound, so
    # the suite's fast-compile settings would not shorten it).
    train = jax.jit(trainer.train, compiler_options=xla_defaults)
    state, metrics = jax.block_until_ready(train(jax.random.PRNGKey(0), hparams))
    result = {k: float(v[-1]) for k, v in metrics.eval.items()}
    result["seconds"] = round(time.perf_counter() - start)
    assert result["eval/success_rate"] >= ARM_SUCCESS, result
    policy = networks.ActorPolicy(
        trainer.networks, trainer.config.normalize_obs, state.agent.actor_params, state.normalizer
    )
    [fine] = ARM_SEED_BUDGET.fine_positioning_rates(env, [policy], "time_optimal")
    assert fine >= ARM_FINE_EXECUTABLE, (fine, result)
