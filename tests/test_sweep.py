"""Sweep tests: space parsing, the GA operators (hand-computed values and a toy optimum), memory
planning, the best-config file, a vmapped population member against the same run alone, and a
sweep killed after its first generation that resumes to the uninterrupted result.

The compile-heavy tests run child processes that share a persistent compilation cache (and
inherit conftest's `TEST_XLA_OPTIONS`). The env is a 1-D reach probe (the arm's compile alone
exceeds this file's time budget).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import Env, State

import td3x
from td3x import cli
from td3x.files import as_lists
from td3x.search import genetic, members, population, sweep
from td3x.search import space as search_space
from td3x.sim.reward import RewardConfig
from td3x.training.config import GIB, default_hparams
from td3x.training.settings import RunSpec

# --- the probe env ---


@flax.struct.dataclass
class ReachState:
    """Position, goal and step counter of the 1-D probe.

    Attributes:
        pos: Position.
        goal: Goal position.
        t: Steps taken (float32).
    """

    pos: jax.Array
    goal: jax.Array
    t: jax.Array


class Reach1D(Env):
    """1-D reach: obs [pos, goal, t / max_steps], pos += gain * a, success when |pos - goal| < 0.1."""

    max_steps = 10
    dt = 0.1

    def __init__(self, gain: float = 0.1):
        self.gain = gain

    @property
    def observation_size(self) -> int:
        return 3

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "probe"

    def _obs(self, p: ReachState) -> jax.Array:
        return jnp.stack([p.pos, p.goal, p.t / self.max_steps])

    def reset(self, rng: jax.Array) -> State:
        k_pos, k_goal = jax.random.split(rng)
        p = ReachState(
            pos=jax.random.uniform(k_pos, (), minval=-0.4, maxval=0.4),
            goal=jax.random.uniform(k_goal, (), minval=-0.4, maxval=0.4),
            t=jnp.zeros(()),
        )
        zero = jnp.zeros(())
        return State(
            pipeline_state=p,
            obs=self._obs(p),
            reward=zero,
            done=zero,
            metrics={"success": zero, "collision": zero},
            info={"termination": zero, "truncation": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        p = state.pipeline_state
        pos = jnp.clip(p.pos + self.gain * jnp.clip(action[0], -1.0, 1.0), -1.0, 1.0)
        p = p.replace(pos=pos, t=p.t + 1)
        dist = jnp.abs(pos - p.goal)
        success = (dist < 0.1).astype(jnp.float32)
        truncation = (p.t >= self.max_steps).astype(jnp.float32) * (1.0 - success)
        return state.replace(
            pipeline_state=p,
            obs=self._obs(p),
            reward=-dist,
            done=jnp.maximum(success, truncation),
            metrics={"success": success, "collision": jnp.zeros(())},
            info={**state.info, "termination": success, "truncation": truncation},
        )


def probe_env(spec: RunSpec) -> Reach1D:
    """The sweep's env builder for tests: the gain is the spec's env.max_increment (0.1)."""
    return Reach1D(gain=spec.env.get("max_increment") or 0.1)


PROBE_TRAIN = {
    "num_envs": 8,
    "total_env_steps": 1128,
    "steps_per_epoch": 5,
    "prefill_env_steps": 128,
    "updates_per_step": 1,
    "batch_size": 64,
    "buffer_capacity": 2048,
    "actor_hidden": [16, 16],
    "critic_hidden": [16, 16],
    "eval_every": 25,
    "eval_envs": 16,
}
"""One evaluation after 25 epochs of 5 steps x 8 envs (1000 env steps after a 128-step prefill)."""


def probe_space(ga: dict | None = None, **extra) -> search_space.SearchSpace:
    return members.space_from_mapping(
        {
            "scene": "open",
            "preset": "vanilla",
            "train": PROBE_TRAIN,
            "env": {"pool_seed": 0},
            "space": {
                "hparams": {
                    "actor_lr": {"low": 1e-4, "high": 1e-2, "log": True},
                    "critic_lr": {"low": 1e-4, "high": 1e-2, "log": True},
                }
            },
            "heldout": {"episodes": 32, "pool_seed": 1},
            "ga": ga or {},
            **extra,
        }
    )


RESUME_GA = {"elites": 0, "crossover_rate": 1.0, "mutation_rate": 1.0}
"""Every child is new (so every generation trains 2 runs: one compiled width)."""


# --- child processes (compile-heavy work) ---


def child_main(argv: list[str]) -> None:
    """Entry of the child processes: ``equality`` prints JSON; ``sweep OUT [stall]``, ``resume OUT``."""
    if argv[0] == "base":
        return base_sweeps(Path(argv[1]))
    if argv[0] == "equality":
        space = probe_space()
        values = [
            {"hparams.actor_lr": 1e-3, "hparams.critic_lr": 1e-3},
            {"hparams.actor_lr": 1e-2, "hparams.critic_lr": 2e-4},
        ]
        specs = [members.member_spec(space, v) for v in values]
        groups = population.Groups(space.heldout, probe_env)
        records = population.evaluate_population(specs, groups, 1, max_width=2)
        group = groups.group(members.static_key(specs[0]))
        alone = []
        for spec in specs:
            result = jax.device_get(
                jax.jit(group.member)(
                    population.member_keys(spec, 1)[0], default_hparams(**spec.hparams)
                )
            )
            batched = jax.tree.map(lambda x: np.asarray(x)[None], result)
            alone.append(population._scalar_metrics(batched, 0))
        print(json.dumps({"population": [r["metrics"] for r in records], "alone": alone}))
        return
    out = Path(argv[1])
    if argv[0] == "resume":
        sweep.Sweep.resume(out, probe_env).run()
        return
    if "stall" in argv:  # the second generation's training never ends: killed there
        measure = population.evaluate_population
        calls = []

        def stalling(*args, **kwargs):
            calls.append(1)
            if len(calls) == 2:
                time.sleep(600)
            return measure(*args, **kwargs)

        sweep.evaluate_population = stalling  # the name `Sweep` calls (imported into sweep)
    settings = sweep.SweepSettings(method="ga", population=2, generations=3, seed=3)
    sweep.Sweep.start(probe_space(RESUME_GA), settings, out, probe_env).run()


def child(args: list[str], cache: Path, wait: bool = True):
    code = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
        f"import test_sweep; test_sweep.child_main(sys.argv[1:])"
    )
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "JAX_COMPILATION_CACHE_DIR": str(cache),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    if not wait:
        return proc
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    return stdout


@pytest.fixture(scope="module")
def compile_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("xla_cache")


# --- the space ---


def test_space_parsing_and_refusals():
    space = members.load_space(Path(__file__).parents[1] / "experiments/spaces/paper.yaml")
    names = {p.name for p in space.params}
    assert {"hparams.actor_lr", "env.filter_cutoff_hz", "reward.w_a"} <= names
    assert members.vmapped_names(space) == {"env.filter_cutoff_hz", "reward.w_a"}
    assert space.base["scene"] == "shelf" and space.heldout.pool_seed != 0
    lr = next(p for p in space.params if p.name == "hparams.actor_lr")
    assert lr.log and (lr.low, lr.high) == (1e-5, 1e-3)
    bad = [
        ({"space": {"hparams": {"learning_rate": {"low": 0.1, "high": 1.0}}}}, "not a field"),
        ({"space": {"hparams": {"actor_lr": {"low": 0.0, "high": 1.0, "log": True}}}}, "low > 0"),
        ({"space": {"hparams": {"gamma": {"low": 0.9, "high": 0.9}}}}, "low < high"),
        ({"space": {"optim": {"x": {"choices": [1]}}}}, "unknown section"),
        ({"space": {"reward": {"w_a": {"choices": [1, 1]}}}}, "distinct"),
        ({"space": {"hparams": {"tau": {"low": 0.001, "high": 0.1}}}, "heldout": {"pool_seed": 0}},
         "held-out"),
        ({"space": {"hparams": {"tau": {"low": 0.001, "high": 0.1}}}, "ga": {"elites": -1}},
         "ga.elites"),
    ]  # fmt: skip
    for data, message in bad:
        with pytest.raises(ValueError, match=message):
            members.space_from_mapping(data)


def test_unit_encoding_rounding_and_grid():
    log = search_space.Param("hparams.actor_lr", low=1e-5, high=1e-1, log=True, points=3)
    lin = search_space.Param("hparams.gamma", low=0.0, high=2.0)
    assert search_space.from_unit(log, 0.5) == pytest.approx(1e-3, rel=1e-12)
    assert search_space.to_unit(log, 1e-4) == pytest.approx(0.25)
    assert search_space.from_unit(lin, 0.25) == 0.5
    assert search_space.from_unit(lin, 1.7) == 2.0  # clipped
    assert search_space.round_significant(0.00123456) == 0.001235
    assert search_space.round_significant(98765.4) == 98770.0
    space = search_space.SearchSpace(
        params=(log, search_space.Param("train.batch_size", choices=(64, 128))),
        base={"env": {"pool_seed": 0}},
    )
    grid = search_space.grid_members(space)
    assert [g["hparams.actor_lr"] for g in grid] == [1e-5, 1e-5, 0.001, 0.001, 0.1, 0.1]
    assert [g["train.batch_size"] for g in grid] == [64, 128] * 3


# --- the GA operators ---


def test_fitness_order_is_lexicographic_success_then_time():
    fitness = np.array([[0.5, -1.0], [0.5, -0.5], [0.8, -3.0], [0.8, -np.inf], [0.0, -np.inf]])
    np.testing.assert_array_equal(genetic.fitness_order(fitness), [2, 3, 1, 0, 4])
    np.testing.assert_array_equal(genetic.fitness_ranks(fitness), [3, 2, 0, 1, 4])


def test_selection_operators():
    np.testing.assert_allclose(genetic.rank_probabilities(5, 1.5), [0.3, 0.25, 0.2, 0.15, 0.1])
    np.testing.assert_allclose(genetic.rank_probabilities(4, 1.0), [0.25] * 4)
    fitness = np.array([[0.1, 0.0], [0.9, 0.0], [0.5, 0.0], [0.3, 0.0], [0.2, 0.0]])
    rng = np.random.default_rng(0)
    assert set(genetic.tournament_select(fitness, rng, 200, 64).tolist()) == {1}
    uniform = genetic.tournament_select(fitness, rng, 5000, 1)
    assert np.all(np.abs(np.bincount(uniform, minlength=5) / 5000 - 0.2) < 0.03)
    picks = genetic.rank_select(fitness, rng, 20000, 1.5)
    # ranks: member 1 -> 0, 2 -> 1, 3 -> 2, 4 -> 3, 0 -> 4
    expected = np.array([0.1, 0.3, 0.25, 0.2, 0.15])
    assert np.all(np.abs(np.bincount(picks, minlength=5) / 20000 - expected) < 0.015)


def toy_space(**ga) -> search_space.SearchSpace:
    return search_space.SearchSpace(
        params=(
            search_space.Param("hparams.actor_lr", low=1e-5, high=1e-1, log=True),
            search_space.Param("hparams.gamma", low=0.0, high=1.0),
            search_space.Param("reward.w_a", choices=("a", "b", "c")),
        ),
        base={"env": {"pool_seed": 0}},
        ga=search_space.GASettings(**ga),
    )


def test_mutation_moves_in_log_space_within_bounds():
    space = toy_space(mutation_rate=1.0, mutation_scale=0.1)
    rng = np.random.default_rng(1)
    member = {"hparams.actor_lr": 1e-3, "hparams.gamma": 0.5, "reward.w_a": "a"}
    children = [genetic.mutate(member, space, rng) for _ in range(2000)]
    logs = np.log10([c["hparams.actor_lr"] for c in children])
    assert logs.min() >= -5 and logs.max() <= -1
    assert np.median(logs) == pytest.approx(-3.0, abs=0.05)
    assert np.std(logs) == pytest.approx(0.4, rel=0.1)  # 0.1 of the 4-decade span
    assert np.std([c["hparams.gamma"] for c in children]) == pytest.approx(0.1, rel=0.1)
    assert all(c["reward.w_a"] in ("b", "c") for c in children)
    assert member == {"hparams.actor_lr": 1e-3, "hparams.gamma": 0.5, "reward.w_a": "a"}


def test_crossover_blends_ranges_and_inherits_choices():
    space = toy_space(crossover_rate=1.0, blend_alpha=0.5)
    rng = np.random.default_rng(2)
    a = {"hparams.actor_lr": 1e-4, "hparams.gamma": 0.2, "reward.w_a": "a"}
    b = {"hparams.actor_lr": 1e-2, "hparams.gamma": 0.4, "reward.w_a": "c"}
    children = [genetic.crossover(a, b, space, rng) for _ in range(2000)]
    logs = np.log10([c["hparams.actor_lr"] for c in children])
    assert logs.min() >= -5 and logs.max() <= -1  # [-4, -2] widened by 0.5 * 2 each side
    assert np.mean(logs) == pytest.approx(-3.0, abs=0.1)
    gammas = np.array([c["hparams.gamma"] for c in children])
    assert gammas.min() >= 0.1 and gammas.max() <= 0.5
    assert {c["reward.w_a"] for c in children} == {"a", "c"}
    copies = [genetic.crossover(a, b, toy_space(crossover_rate=0.0), rng) for _ in range(10)]
    assert all(c == a for c in copies)


def test_next_generation_keeps_the_elites_first():
    space = toy_space(elites=2)
    rng = np.random.default_rng(3)
    population = [search_space.sample_member(space, rng) for _ in range(6)]
    fitness = np.array([[0.1, -1], [0.7, -2], [0.7, -1], [0.2, -1], [0.0, -1], [0.5, -1]])
    nxt = genetic.next_generation(population, fitness, space, rng)
    assert len(nxt) == 6 and nxt[0] == population[2] and nxt[1] == population[1]


@pytest.mark.parametrize("selection", ["tournament", "rank"])
def test_ga_finds_the_optimum_of_a_toy_fitness(selection):
    """Optimum: actor_lr 1e-3, gamma 0.7, w_a "b" (success column); time breaks no ties here."""
    space = toy_space(selection=selection, elites=2)

    def fitness_of(m):
        score = (
            -((math.log10(m["hparams.actor_lr"]) + 3) ** 2)
            - 4 * (m["hparams.gamma"] - 0.7) ** 2
            - (m["reward.w_a"] != "b")
        )
        return [score, 0.0]

    rng = np.random.default_rng(4)
    population = [search_space.sample_member(space, rng) for _ in range(24)]
    bests = []
    for _ in range(40):
        fitness = np.array([fitness_of(m) for m in population])
        bests.append(fitness[:, 0].max())
        population = genetic.next_generation(population, fitness, space, rng)
    fitness = np.array([fitness_of(m) for m in population])
    best = population[int(genetic.fitness_order(fitness)[0])]
    assert abs(math.log10(best["hparams.actor_lr"]) + 3) < 0.1, best
    assert abs(best["hparams.gamma"] - 0.7) < 0.05, best
    assert best["reward.w_a"] == "b"
    assert np.all(np.diff(bests) >= 0)  # elitism: the best never gets worse


# --- members, groups, memory, the config file ---


def test_member_spec_groups_and_batch_width():
    space = probe_space()
    spec = members.member_spec(
        space, {"hparams.actor_lr": 2e-3, "hparams.noise_start": 0.1, "hparams.noise_floor": 0.3}
    )
    assert spec.hparams["actor_lr"] == 2e-3 and spec.train.num_envs == 8
    assert spec.hparams["noise_floor"] == 0.1  # repaired to <= noise_start
    specs = [
        members.member_spec(space, {"hparams.actor_lr": 1e-3}),
        members.member_spec(space, {"hparams.actor_lr": 1e-3, "env.max_increment": 0.2}),
        members.member_spec(space, {"hparams.actor_lr": 5e-3}),
        members.member_spec(space, {"train.batch_size": 32}),
    ]
    assert list(members.group_members(specs).values()) == [[0, 2], [1], [3]]
    assert [population.batch_width(n, 32) for n in (1, 2, 3, 5, 17, 32)] == [1, 2, 4, 8, 32, 32]
    assert population.batch_width(20, 24) == 24


def test_reward_weights_and_filter_cutoff_train_in_one_group_as_env_parameters():
    space = members.space_from_mapping(
        {
            "scene": "open",
            "reward": {"w_a": 500.0},
            "space": {
                "reward": {"w_a": {"low": 100.0, "high": 900.0}, "r_T": {"choices": [0.01, 0.05]}},
                "env": {"filter_cutoff_hz": {"low": 1.5, "high": 5.0}},
            },
            "heldout": {"pool_seed": 1},
        }
    )
    vmapped = members.vmapped_names(space)
    assert vmapped == {"reward.w_a", "env.filter_cutoff_hz"}  # r_T is the task: compiled in
    values = [
        {"reward.w_a": 200.0, "reward.r_T": 0.05, "env.filter_cutoff_hz": 2.0},
        {"reward.w_a": 800.0, "reward.r_T": 0.05, "env.filter_cutoff_hz": 4.0},
        {"reward.w_a": 800.0, "reward.r_T": 0.01, "env.filter_cutoff_hz": 4.0},
    ]
    specs = [members.member_spec(space, v) for v in values]
    assert list(members.group_members(specs, vmapped).values()) == [[0, 1], [2]]
    assert len(members.group_members(specs)) == 3  # without: each value its own program
    env = td3x.make_env("open", pool_size=16, reward=RewardConfig(r_T=0.05))
    group = types.SimpleNamespace(env=env)
    runs = [population.run_hparams(s, group, vmapped) for s in specs[:2]]
    stacked = population.stack_hparams(runs)
    np.testing.assert_array_equal(stacked.env.reward.w_a, [200.0, 800.0])
    np.testing.assert_array_equal(stacked.env.reward.r_T, np.float32([0.05, 0.05]))  # the task
    own = env.params_with({}, 2.0).filter.sos
    np.testing.assert_array_equal(stacked.env.filter.sos[0], own)
    assert population.run_hparams(specs[0], group, frozenset()).env is None


def test_memory_plan_refuses_with_the_numbers():
    space = probe_space()
    plan = population.plan_memory(
        space, 4, 1, population.Groups(space.heldout, probe_env), budget_gb=1.0
    )
    buffer = PROBE_TRAIN["buffer_capacity"] * ((3 + 1 + 1 + 3 + 1) * 4 + 4)
    assert plan.member_bytes > buffer  # buffer, networks, Adam, envs, batch...
    assert plan.max_population == GIB // plan.member_bytes
    budget_gb = 3.5 * plan.member_bytes / GIB
    with pytest.raises(ValueError, match="largest population that fits is 3"):
        population.plan_memory(
            space, 4, 1, population.Groups(space.heldout, probe_env), budget_gb=budget_gb
        )
    with pytest.raises(ValueError, match="largest population that fits is 1"):
        population.plan_memory(
            space, 2, 2, population.Groups(space.heldout, probe_env), budget_gb=budget_gb
        )


def test_best_config_file_is_what_td3x_train_reads(tmp_path):
    space = members.load_space(Path(__file__).parents[1] / "experiments/spaces/paper.yaml")
    values = search_space.sample_member(space, np.random.default_rng(5))
    spec = members.member_spec(space, values)
    path = tmp_path / "best.yaml"
    path.write_text(members.config_yaml(spec, ["a comment"]))
    args = cli.build_parser().parse_args(["train", "--config", str(path)])
    read, _ = cli._settings(args)
    assert read == spec
    assert read.train.critic_hidden == values["train.critic_hidden"]
    assert read.reward["w_a"] == values["reward.w_a"]


def test_cli_sweep_arguments_and_refusals(tmp_path, capsys):
    args = cli.build_parser().parse_args(
        ["sweep", "--space", "s.yaml", "--population", "32", "--generations", "10",
         "--scene", "shelf", "--out", "sweeps/x"]
    )  # fmt: skip
    assert (args.population, args.generations, args.scene, args.method) == (32, 10, "shelf", "ga")
    assert cli.main(["sweep", "--resume", str(tmp_path), "--space", "s.yaml"]) == 2
    assert cli.main(["sweep", "--resume", str(tmp_path)]) == 2
    assert "holds no sweep" in capsys.readouterr().err


# --- training: vmapped population, kill and resume ---


def test_vmapped_population_member_equals_the_same_run_alone(compile_cache):
    """Two members with different learning rates, trained as one vmapped program, against each
    run alone (same seed): equal to float tolerance (vmap batches the matmuls; see test_train)."""
    result = json.loads(child(["equality"], compile_cache).strip().splitlines()[-1])
    population, alone = result["population"], result["alone"]
    for member, single in zip(population, alone, strict=True):
        assert member.keys() == single.keys()
        for key in member:
            assert member[key] == pytest.approx(single[key], rel=1e-4, abs=1e-5), key
    norms = [m["final/actor_norm"] for m in population]
    assert norms[0] != pytest.approx(norms[1], rel=1e-3)  # the two members really differ
    assert norms[0] == pytest.approx(alone[0]["final/actor_norm"], rel=1e-4)


def test_killed_sweep_resumes_to_the_uninterrupted_result(tmp_path, compile_cache):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    child(["sweep", str(whole)], compile_cache)
    proc = child(["sweep", str(killed), "stall"], compile_cache, wait=False)
    first = killed / sweep.GENERATIONS_DIR / "gen_0000.json"
    deadline = time.monotonic() + 240
    while not first.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert first.exists(), proc.communicate()[1][-3000:] if proc.poll() is not None else "timeout"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    generations = sorted(p.name for p in (killed / sweep.GENERATIONS_DIR).glob("gen_*.json"))
    assert generations == ["gen_0000.json"]  # killed inside the second generation
    child(["resume", str(killed)], compile_cache)

    assert (killed / sweep.RESULTS_FILE).read_text() == (whole / sweep.RESULTS_FILE).read_text()
    for g in range(3):
        name = f"gen_{g:04d}.json"
        a, b = (json.loads((d / sweep.GENERATIONS_DIR / name).read_text()) for d in (whole, killed))
        a.pop("wall_s"), b.pop("wall_s")
        assert a == b, name

    def body(path):
        return [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]

    assert body(killed / sweep.BEST_FILE) == body(whole / sweep.BEST_FILE)
    rows = (whole / sweep.RESULTS_FILE).read_text().splitlines()
    assert len(rows) == 1 + 2 * 3
    assert (whole / sweep.PLOT_FILE).read_bytes()[:4] == b"\x89PNG"
    # The best member is the fittest row, and best.yaml trains exactly its run.
    search = sweep.Sweep.resume(whole, probe_env)
    records = search.completed()
    measured = [m for r in records for m in r["members"]]
    fitness = np.array([m["fitness"] for m in measured])
    best = measured[int(genetic.fitness_order(fitness)[0])]
    read, _ = cli._settings(
        cli.build_parser().parse_args(["train", "--config", str(whole / sweep.BEST_FILE)])
    )
    assert read == members.member_spec(search.space, best["values"])
    assert all(0.0 <= m["success_rate"] <= 1.0 for m in measured)


# --- the base configuration, measured by the sweep ---


def base_sweeps(out: Path) -> None:
    """Child: a GA sweep with the base configuration and one without (P = 2, 2 generations, the
    second all elites: cached, so only generation 0 trains); prints each `SweepResult`'s base and
    best as JSON."""
    space = probe_space({"elites": 2})
    results = {}
    for name, include in (("base", True), ("nobase", False)):
        settings = sweep.SweepSettings(
            method="ga", population=2, generations=2, seed=3, include_base=include
        )
        result = sweep.Sweep.start(space, settings, out / name, probe_env).run(console=False)
        results[name] = {"base": result.base, "best": result.best}
    print(json.dumps(results))


def test_base_member_is_the_base_run_and_breeds_within_bounds():
    space = members.load_space(Path(__file__).parents[1] / "experiments/spaces/paper.yaml")
    base = members.base_member(space)
    assert list(base) == [p.name for p in space.params]
    assert members.member_spec(space, base) == members.member_spec(space, {})
    spec = members.member_spec(space, {})
    assert base["hparams.actor_lr"] == spec.hparams["actor_lr"] == 3e-4
    assert base["hparams.noise_decay_steps"] == 0.6 * spec.train.total_env_steps  # the preset's
    assert base["reward.w_a"] == 600.0 and base["train.critic_hidden"] == (256, 256)
    assert base["env.filter_cutoff_hz"] == 3.0  # EnvConfig's default, not among [2.0, 4.0]
    # Off the ranges and the choices: the GA operators stay finite and within the bounds.
    toy = toy_space(mutation_rate=1.0, crossover_rate=1.0)
    odd = {"hparams.actor_lr": 0.0, "hparams.gamma": 7.0, "reward.w_a": "z"}
    assert search_space.to_unit(toy.params[0], 0.0) == 0.0
    assert search_space.to_unit(toy.params[1], 7.0) == 1.0
    rng = np.random.default_rng(6)
    other = search_space.sample_member(toy, rng)
    for _ in range(200):
        child_values = genetic.mutate(genetic.crossover(odd, other, toy, rng), toy, rng)
        assert 1e-5 <= child_values["hparams.actor_lr"] <= 1e-1
        assert 0.0 <= child_values["hparams.gamma"] <= 1.0
        assert child_values["reward.w_a"] in ("a", "b", "c")
    # The memory plan counts the base's shapes too.
    variants = population.shape_variants(space, [{**base, "train.critic_hidden": (64, 64)}])
    assert [v["train.critic_hidden"] for v in variants] == [(256, 256), (512, 512), (64, 64)]


def test_base_comparison_csv_column_and_plot_line(tmp_path, monkeypatch):
    def record(success, time_s, lr, base=False):
        return {
            "values": {"hparams.actor_lr": lr, "hparams.critic_lr": 1e-3},
            "success_rate": success,
            "execution_time_s": time_s,
            "fitness": [success, -time_s],
            "metrics": {},
            "member": 0,
            "cached": False,
            "base": base,
        }

    base = record(0.25, 3.0, 3e-4, base=True)
    line = sweep.base_comparison(record(0.5, 2.5, 1e-3), base)
    assert line == (
        "base configuration: held-out success 0.2500, execution time 3 s; "
        "best beats it by +0.2500 success rate (execution time -0.5 s)"
    )
    assert "by -0.5 s execution time at equal success" in sweep.base_comparison(
        record(0.25, 2.5, 1e-3), base
    )
    assert sweep.base_comparison(base, base).endswith("(the best is the base)")
    old = {k: v for k, v in record(0.5, 2.0, 1e-3).items() if k != "base"}  # an older sweep
    records = [{"generation": 0, "members": [base, {**old, "member": 1}]}]
    assert sweep.base_record(records) == base
    assert sweep.base_record([{"generation": 0, "members": [old]}]) is None
    rows = sweep.results_csv(records, probe_space()).splitlines()
    assert rows[0].split(",")[:4] == ["generation", "member", "cached", "base"]
    assert [r.split(",")[3] for r in rows[1:]] == ["1", "0"]
    import matplotlib.axes

    lines = []
    original = matplotlib.axes.Axes.axhline
    monkeypatch.setattr(
        matplotlib.axes.Axes,
        "axhline",
        lambda ax, y=0, *a, **k: lines.append((y, k.get("ls"))) or original(ax, y, *a, **k),
    )
    sweep.plot_fitness(records, tmp_path / "fitness.png")
    assert lines == [(0.25, "--"), (3.0, "--")]  # success rate, then execution time


def test_sweep_measures_the_base_as_member_0_of_generation_0(tmp_path, compile_cache):
    results = json.loads(child(["base", str(tmp_path)], compile_cache).strip().splitlines()[-1])
    space = probe_space({"elites": 2})

    def generation(name, g):
        path = tmp_path / name / sweep.GENERATIONS_DIR / f"gen_{g:04d}.json"
        return json.loads(path.read_text())

    with_base, without = generation("base", 0), generation("nobase", 0)
    first = with_base["members"][0]
    assert first["base"] and first["values"] == as_lists(members.base_member(space))
    assert not with_base["members"][1]["base"] and with_base["trained"] == 2
    assert results["base"]["base"] == first  # SweepResult.base
    assert 0.0 <= first["success_rate"] <= 1.0
    # The other P - 1 members are sampled as without the base (the same generator).
    assert without["members"][0]["values"] == with_base["members"][1]["values"]
    # The GA keeps it like any other member: generation 1 is the two elites, cached.
    again = generation("base", 1)
    assert again["trained"] == 0 and sum(m["base"] for m in again["members"]) == 1
    header = (tmp_path / "base" / sweep.BEST_FILE).read_text()
    assert (
        f"# base configuration: held-out success {first['success_rate']:.4f}, execution time "
        f"{first['execution_time_s']:.4g} s; " in header
    )
    rows = (tmp_path / "base" / sweep.RESULTS_FILE).read_text().splitlines()
    column = [r.split(",")[3] for r in rows]
    assert column[:3] == ["base", "1", "0"] and sorted(column[3:]) == ["0", "1"]
    # --no-base: no base member, no comparison.
    assert results["nobase"]["base"] is None
    assert not any(m["base"] for g in (0, 1) for m in generation("nobase", g)["members"])
    assert "base configuration" not in (tmp_path / "nobase" / sweep.BEST_FILE).read_text()


def test_cli_no_base_flag_and_old_sweep_files(tmp_path, monkeypatch):
    class StopRunError(Exception):
        pass

    settings = []

    def fake_run(self, console=True):
        settings.append(self.settings)
        raise StopRunError

    monkeypatch.setattr(sweep.Sweep, "run", fake_run)
    paper = str(Path(__file__).parents[1] / "experiments/spaces/paper.yaml")
    for flags, out in ((["--no-base"], "a"), ([], "b")):
        with pytest.raises(StopRunError):
            cli.main(["sweep", "--space", paper, "--out", str(tmp_path / out), *flags])
    assert [s.include_base for s in settings] == [False, True]
    written = json.loads((tmp_path / "a" / sweep.SWEEP_FILE).read_text())
    assert written["settings"]["include_base"] is False
    assert cli.main(["sweep", "--resume", str(tmp_path / "a"), "--no-base"]) == 2
    # A sweep.json written before the field resumes with the default (and a grid never has one).
    path = tmp_path / "b" / sweep.SWEEP_FILE
    data = json.loads(path.read_text())
    del data["settings"]["include_base"]
    path.write_text(json.dumps(data))
    resumed = sweep.Sweep.resume(tmp_path / "b")
    assert resumed.settings.include_base and resumed.base_values is not None
    grid = sweep.Sweep(probe_space(), sweep.SweepSettings(method="grid"), tmp_path / "c")
    assert grid.base_values is None


def test_fitness_reads_the_held_out_criterion():
    rows = [
        {
            "heldout/success_rate": 0.9,
            "heldout/execution_time_s": 1.0,
            "heldout/executable_rate": 0.25,
            "heldout/executable_time_s": 1.5,
            "heldout/eq17_rate": 0.5,
            "heldout/eq17_time_s": 1.2,
        }
    ]
    executable = population._reduce_seeds(rows, "executable")
    assert executable["fitness"] == [0.25, -1.5]
    assert population._reduce_seeds(rows, "eq17")["fitness"] == [0.5, -1.2]
    assert population._reduce_seeds(rows, "task")["fitness"] == [0.9, -1.0]
    assert search_space.HeldOut().criterion == "executable"
    with pytest.raises(ValueError, match="heldout.criterion must be one of"):
        members.space_from_mapping(
            {
                "space": {"hparams": {"gamma": {"low": 0.9, "high": 0.99}}},
                "heldout": {"criterion": "x"},
            }
        )
