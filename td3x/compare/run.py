"""The paper's comparison, reproducible: every planner on one `ProblemSet`, scored by the same code.

The paper reports that its improved TD3 cut the executed trajectory time against RRT (-57.03%),
manual teaching (-22.94%), plain TD3 (-26.05%) and SAC (-20.5%). This module re-runs that
comparison on a fixed, saved problem set, and every trajectory, whoever produced it, is judged by
`td3x.evaluation.scoring.score_trajectory` (the env's own forward kinematics, distances and success tests):

1. ``td3x``: TD3 with the "paper" preset, S seeds trained at once (`jax.vmap(trainer.train)`, one
   compiled program), or loaded from ``td3x train`` run directories; its deterministic policy
   pi(s) is rolled out by `td3x.evaluation.scoring.rollout_policy`.
2. ``td3``: plain TD3 (the "vanilla" preset), the same way.
3. ``sac``, 4. ``ppo``: brax's SAC and PPO (`td3x.baselines.brax_learners`) on the td3x env, S seeds.
5. ``rrt``: OMPL's RRT-Connect (`td3x.baselines.rrt`) start_q -> target_q, retimed by TOPP-RA
   (`td3x.baselines.retime.retime_toppra`) at env.dt under the env's joint limits.
6. ``teaching``: the teach-pendant via-point program (`td3x.baselines.teaching.plan_teaching`).
7. ``td3x_toppra``: td3x's own joint path (its recorded q up to the episode's end, every k-th
   sample plus the last) retimed by TOPP-RA, which separates path quality from timing quality.

A planner that finds no trajectory for a problem (or whose training failed) is scored as a failure
through `score_trajectory` itself (a non-finite trajectory: success 0, measured values NaN), never
dropped. The statistics over seeds and problems, the reductions and the markdown report are
`td3x.compare.tables`'s.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from td3x.agent import networks
from td3x.compare.tables import (
    PLANNERS,
    Stat,
    aggregate,
    reductions,
    report_markdown,
    seed_summaries,
)
from td3x.evaluation import problems, trajectory
from td3x.evaluation import scoring as evaluate
from td3x.evaluation.problems import ProblemSet
from td3x.search.space import as_tuples
from td3x.sim import env as env_lib
from td3x.sim import reward as reward_lib
from td3x.training import loop as train
from td3x.training import runner

BAR_METRICS: tuple[str, ...] = (
    "success_rate",
    "collision_rate",
    "execution_time_s",
    "joint_path_length_rad",
    "jerk_max",
    "min_clearance_m",
)
"""Metrics drawn by the comparison bar chart."""
_TD3_PRESETS = {"td3x": "paper", "td3": "vanilla"}
_BRAX_TRAINERS = {"sac": "train_sac", "ppo": "train_ppo"}

Log = Callable[[str], None]
"""A progress sink, ``log(line)`` (``print`` on the console)."""


# --- settings ---


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """Everything a comparison run depends on (YAML sections map one to one onto fields).

    Attributes:
      scene: bundled scene name or MJCF path.
      mode: env mode, ``kinematic`` or ``dynamic``.
      num_problems: P, problems drawn by `problems.make_problem_set` (unless a set is loaded).
      problem_seed: the problem set's seed (held out from the training pool).
      seeds: S, seeds per planner (seed_base .. seed_base + S - 1); td3x and TD3 train all S
        at once, the other planners run once per seed.
      seed_base: first seed.
      brax_seeds: seeds for SAC and PPO, which brax compiles afresh for each seed (None: S).
      planners: planner ids (keys of `PLANNERS`) to run, in any order.
      train: `train.TrainConfig` overrides shared by td3x and TD3 (the preset fills the rest).
      hparams: hyperparameter overrides shared by td3x and TD3.
      env: `td3x.make_env` overrides (pool, filter, jitter...), applied after the preset's.
      reward: `reward.RewardConfig` overrides (r_T, theta_T, max_steps_one_episode...).
      train_time_limit_s: None trains td3x and TD3 with one `jax.vmap(trainer.train)` program;
        a number instead loops a vmapped epoch until that many seconds have passed (or the run's
        epochs are done), for a wall-clock budget. The noise schedule still spans
        ``train.total_env_steps``.
      sac: `brax_baselines.train_sac` keyword arguments (num_timesteps, num_envs, ...).
      ppo: `brax_baselines.train_ppo` keyword arguments.
      rrt: `rrt.plan_rrt_connect` keyword arguments (time_limit_s, resolution, simplify).
      teaching: `teaching.plan_teaching` keyword arguments (resolution, random_tries).
      toppra: `retime.retime_toppra` keyword arguments (safety, spacing), for rrt and td3x_toppra.
      path_stride: k, td3x_toppra keeps every k-th sample of td3x's path plus the last.
    """

    scene: str = "shelf"
    mode: str = "kinematic"
    num_problems: int = 32
    problem_seed: int = 0
    seeds: int = 3
    seed_base: int = 0
    brax_seeds: int | None = None
    planners: tuple[str, ...] = tuple(PLANNERS)
    train: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    hparams: Mapping[str, float] = dataclasses.field(default_factory=dict)
    env: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    reward: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    train_time_limit_s: float | None = None
    sac: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    ppo: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    rrt: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    teaching: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    toppra: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    path_stride: int = 5

    def __post_init__(self):
        unknown = sorted(set(self.planners) - set(PLANNERS))
        if unknown:
            raise ValueError(f"unknown planner(s) {unknown}; planners: {list(PLANNERS)}")
        if self.seeds < 1 or self.num_problems < 1 or self.path_stride < 1:
            raise ValueError("seeds, num_problems and path_stride must each be at least 1")
        if self.brax_seeds is not None and not 1 <= self.brax_seeds <= self.seeds:
            raise ValueError(
                f"brax_seeds must lie in [1, seeds={self.seeds}], got {self.brax_seeds}"
            )
        if "td3x_toppra" in self.planners and "td3x" not in self.planners:
            raise ValueError("planner td3x_toppra retimes td3x's paths: add td3x to planners")

    @property
    def seed_list(self) -> list[int]:
        """The seeds, seed_base .. seed_base + S - 1."""
        return list(range(self.seed_base, self.seed_base + self.seeds))


def _tuples(section: Mapping[str, Any]) -> dict[str, Any]:
    """A settings section with its lists as tuples (hashable, as the dataclasses hold them)."""
    return {k: as_tuples(v) for k, v in dict(section or {}).items()}


def config_from_mapping(data: Mapping[str, Any]) -> CompareConfig:
    """Builds a `CompareConfig` from parsed YAML/JSON (lists become tuples).

    Args:
      data: a mapping with `CompareConfig` field names as keys.

    Returns:
      The config.

    Raises:
      ValueError: an unknown key.
    """
    names = {f.name for f in dataclasses.fields(CompareConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown comparison setting(s) {unknown}; known: {sorted(names)}")
    values = dict(data)
    for name in ("train", "hparams", "env", "reward", "sac", "ppo", "rrt", "teaching", "toppra"):
        if name in values:
            values[name] = _tuples(values[name])
    if "planners" in values:
        values["planners"] = tuple(values["planners"])
    return CompareConfig(**values)


def load_config(path: str | Path) -> CompareConfig:
    """Reads a comparison config from a YAML or JSON file.

    Args:
      path: the file (``.yaml``/``.yml`` or JSON).

    Returns:
      The config.
    """
    text = Path(path).read_text()
    if str(path).endswith((".yaml", ".yml")):
        import yaml

        data = yaml.safe_load(text) or {}
    else:
        data = json.loads(text)
    return config_from_mapping(data)


def run_spec(config: CompareConfig, planner: str) -> runner.RunSpec:
    """The `runner.RunSpec` of td3x (preset paper) or TD3 (preset vanilla) under ``config``.

    Args:
      config: the comparison settings.
      planner: ``td3x`` or ``td3``.

    Returns:
      The resolved spec (defaults, the preset, then the config's overrides).
    """
    return runner.resolve(
        _TD3_PRESETS[planner],
        scene=config.scene,
        mode=config.mode,
        train_overrides=config.train,
        hparam_overrides=config.hparams,
        env_overrides=config.env,
        reward_overrides=config.reward,
    )


# --- running the planners ---


@dataclasses.dataclass
class PlannerRun:
    """One planner's scores on the problem set.

    Attributes:
      planner: the planner id.
      scores: per seed, one `score_trajectory` dict per problem (plus ``problem``, ``seed``,
        ``planned`` and ``status``).
      trajectories: per seed, per problem, the joint trajectory (T+1, n) it was scored on, or
        None where the planner found none.
      info: what the run reports besides the scores (training wall time, env steps, training's
        own final evaluation, errors).
    """

    planner: str
    scores: list[list[dict]]
    trajectories: list[list[np.ndarray | None]]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


def _log_to(log: Log | None, began: float) -> Log:
    def emit(line: str) -> None:
        if log is not None:
            log(f"[compare {time.perf_counter() - began:7.1f}s] {line}")

    return emit


def failure_score(
    env: env_lib.ArmReachEnv, ps: ProblemSet, i: int, planning_time_s: float | None = None
) -> dict:
    """The score of "no trajectory" on problem i, by `score_trajectory` itself.

    A one-sample non-finite trajectory: every flag False (success 0), measured values NaN (so the
    means leave them out), ``planning_time_s`` as given.

    Args:
      env: the scoring env.
      ps: the problems.
      i: the problem's index.
      planning_time_s: the time spent before giving up.

    Returns:
      A score dict with the keys of a real one.
    """
    nowhere = np.full((1, env.action_size), np.nan)
    return evaluate.score_trajectory(env, ps, i, nowhere, planning_time_s=planning_time_s)


def _score(
    env: env_lib.ArmReachEnv,
    ps: ProblemSet,
    i: int,
    seed: int,
    q: np.ndarray | None,
    planning_time_s: float,
    status: str,
) -> dict:
    if q is None:
        score = failure_score(env, ps, i, planning_time_s)
    else:
        score = evaluate.score_trajectory(env, ps, i, q, planning_time_s=planning_time_s)
    score.update(
        problem=i,
        seed=seed,
        planned=q is not None,
        status=status,
        success_at_rest=bool(score["success"]) and bool(score_at_rest(env, ps, i, q)["success"]),
    )
    return score


def braked_to_rest(env: env_lib.ArmReachEnv, ps: ProblemSet, q: np.ndarray) -> np.ndarray:
    """The trajectory followed by its fastest stop at the acceleration limits (`braking_tail`).

    A learned policy may enter the tolerance at full speed (the paper's eq. 17 allows it); the
    planners end at rest. Scoring the braked trajectory says where the arm would really stop.
    """
    q = np.asarray(q, np.float64)
    return np.concatenate([q, trajectory.braking_tail(q, np.asarray(env.limits.qdd_max), ps.dt)])


def score_at_rest(env: env_lib.ArmReachEnv, ps: ProblemSet, i: int, q: np.ndarray) -> dict:
    """`evaluate.score_trajectory` of problem i's trajectory q braked to rest (`braked_to_rest`)."""
    return evaluate.score_trajectory(env, ps, i, braked_to_rest(env, ps, q))


Plan = Callable[[int, int, int], tuple[np.ndarray | None, float, str]]
"""``plan(k, seed, i) -> (q or None, seconds, status)`` for seed number k and problem i."""


def _scored_run(
    planner: str,
    env: env_lib.ArmReachEnv,
    ps: ProblemSet,
    seeds: Sequence[int],
    plan: Plan,
    log: Log,
) -> PlannerRun:
    """Plans and scores every problem for every seed; logs each seed's success rate."""
    scores, trajectories = [], []
    for k, seed in enumerate(seeds):
        seed_scores, seed_q = [], []
        for i in range(ps.num_problems):
            q, seconds, status = plan(k, seed, i)
            seed_scores.append(_score(env, ps, i, seed, q, seconds, status))
            seed_q.append(q)
        scores.append(seed_scores)
        trajectories.append(seed_q)
        rate = np.mean([s["success"] for s in seed_scores])
        log(f"{PLANNERS[planner]} seed {seed}: success {rate:.2f}")
    return PlannerRun(planner, scores, trajectories)


def _failed_run(
    planner: str, env: env_lib.ArmReachEnv, ps: ProblemSet, seeds: Sequence[int], error: str
) -> PlannerRun:
    """Every problem of every seed scored as a failure, with the reason kept."""
    template = [_score(env, ps, i, -1, None, math.nan, error) for i in range(ps.num_problems)]
    scores = [[dict(score, seed=seed) for score in template] for seed in seeds]
    trajectories = [[None] * ps.num_problems for _ in seeds]
    return PlannerRun(planner, scores, trajectories, {"error": error})


def _policy_run(
    planner: str,
    scoring_env: env_lib.ArmReachEnv,
    rollout_env: env_lib.ArmReachEnv,
    ps: ProblemSet,
    policies: Sequence[evaluate.DeterministicPolicy],
    seeds: Sequence[int],
    info: dict[str, Any],
    log: Log,
) -> PlannerRun:
    """Rolls each seed's deterministic policy out on the set and scores every episode."""
    scores, trajectories = [], []
    for seed, policy in zip(seeds, policies, strict=True):
        qs, lengths, seconds = evaluate.rollout_policy(rollout_env, ps, policy)
        per_problem = seconds / ps.num_problems
        seed_scores, seed_q = [], []
        for i in range(ps.num_problems):
            q = np.asarray(qs[i, : int(lengths[i]) + 1], np.float64)
            seed_scores.append(_score(scoring_env, ps, i, seed, q, per_problem, "rollout"))
            seed_q.append(q)
        scores.append(seed_scores)
        trajectories.append(seed_q)
        rate = np.mean([s["success"] for s in seed_scores])
        log(f"{PLANNERS[planner]} seed {seed}: success {rate:.2f} on {ps.num_problems} problems")
    return PlannerRun(planner, scores, trajectories, info)


def train_td3_seeds(
    spec: runner.RunSpec,
    env: env_lib.ArmReachEnv,
    seeds: Sequence[int],
    time_limit_s: float | None = None,
    log: Log | None = None,
) -> tuple[list[evaluate.DeterministicPolicy], dict[str, Any]]:
    """Trains one TD3 configuration for several seeds at once and returns each seed's policy.

    Without a time limit the whole run is ``jax.jit(jax.vmap(trainer.train))`` over the seeds'
    keys (one compiled program, the hparams shared); with one, ``vmap(trainer.init)`` and then
    a compiled ``vmap(trainer.epoch)`` loop that stops after the first epoch past the limit. The
    limit counts from the end of init, prefill and compilation (``setup_s``), so a variant that
    compiles slower (PER) gets the same training time.

    Args:
      spec: the run's settings (`run_spec`).
      env: the env built from them (`runner.build_env`).
      seeds: the seeds (``PRNGKey(seed)`` each).
      time_limit_s: the wall-clock budget, or None for the full run.
      log: progress sink.

    Returns:
      ``(policies, info)``: one deterministic policy per seed; info holds ``wall_time_s``,
      ``env_steps`` (per seed), ``epochs`` and, on the full run, each seed's final
      ``eval/success_rate`` from the trainer's own evaluation, with a limit ``setup_s``.
    """
    log = log or (lambda _line: None)
    hparams = train.default_hparams(**spec.hparams)
    train.check_config(spec.train, hparams, env)
    trainer = train.make_train(spec.train, env)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    began = time.perf_counter()
    info: dict[str, Any] = {"preset": spec.preset}
    if time_limit_s is None:
        state, metrics = jax.jit(jax.vmap(trainer.train, in_axes=(0, None)))(keys, hparams)
        state = jax.block_until_ready(state)
        epochs = trainer.num_epochs
        info["final_eval_success_rate"] = np.asarray(
            metrics.eval["eval/success_rate"][:, -1]
        ).tolist()
    else:
        state = jax.jit(jax.vmap(trainer.init, in_axes=(0, None)))(keys, hparams)
        epoch = jax.jit(jax.vmap(trainer.epoch, in_axes=(0, None)), donate_argnums=0)
        epoch = epoch.lower(state, hparams).compile()
        state = jax.block_until_ready(state)
        info["setup_s"] = time.perf_counter() - began
        deadline = time.perf_counter() + time_limit_s
        epochs = 0
        while epochs < trainer.num_epochs:
            state, metrics = epoch(state, hparams)
            epochs += 1
            if epochs % max(1, trainer.num_epochs // 10) == 0 or time.perf_counter() > deadline:
                rate = np.asarray(metrics["train/success_rate"]).round(2).tolist()
                log(f"  epoch {epochs}/{trainer.num_epochs}, train success per seed {rate}")
            if time.perf_counter() > deadline:
                break
        state = jax.block_until_ready(state)
    info.update(
        wall_time_s=time.perf_counter() - began,
        epochs=int(epochs),
        env_steps=trainer.env_steps_after(int(epochs)),
    )
    policies = [
        networks.ActorPolicy(
            trainer.networks,
            spec.train.normalize_obs,
            jax.tree.map(lambda x, k=k: x[k], state.agent.actor_params),
            jax.tree.map(lambda x, k=k: x[k], state.normalizer),
        )
        for k in range(len(seeds))
    ]
    return policies, info


def load_runs(
    run_dirs: Sequence[str | Path], ps: ProblemSet
) -> tuple[list[evaluate.DeterministicPolicy], env_lib.ArmReachEnv, dict[str, Any]]:
    """Policies exported by ``td3x train`` runs (one per directory, one seed each) and their env.

    Args:
      run_dirs: run directories (or ``policy.msgpack`` files), all of one scene and env.
      ps: the problems they will be scored on (`problems.check_compatible` is enforced).

    Returns:
      ``(policies, env, info)``: the env rebuilt from the first run's recorded settings.

    Raises:
      ValueError: no directory, runs with different env settings, or a set they cannot score.
    """
    if not run_dirs:
        raise ValueError("no run directories given")
    loaded = [runner.load_policy(d) for d in run_dirs]
    metas = [meta for _, meta in loaded]
    keys = ("scene", "mode", "env", "reward")
    if any({k: m[k] for k in keys} != {k: metas[0][k] for k in keys} for m in metas):
        raise ValueError(f"runs {list(map(str, run_dirs))} were trained with different settings")
    meta = metas[0]
    overrides = _tuples(meta["env"])
    if meta["reward"]:
        overrides["reward"] = reward_lib.RewardConfig(**meta["reward"])
    env = env_lib.make_env(meta["scene"], mode=meta["mode"], **overrides)
    problems.check_compatible(env, ps)
    info = {"run_dirs": [str(d) for d in run_dirs], "epochs": [m["epoch"] for m in metas]}
    return [policy for policy, _ in loaded], env, info


def run_brax(
    planner: str,
    config: CompareConfig,
    env: env_lib.ArmReachEnv,
    ps: ProblemSet,
    log: Log,
) -> PlannerRun:
    """Trains brax's SAC or PPO for each seed (one after the other) and scores its policy.

    Args:
      planner: ``sac`` or ``ppo``.
      config: the comparison settings (its ``sac`` / ``ppo`` section: the trainer's arguments).
      env: the td3x env both train and roll out in (td3x's own).
      ps: the problems.
      log: progress sink.

    Returns:
      The run; a seed whose training fails or returns no policy is scored as failures.
    """
    from td3x.baselines import brax_learners as brax_baselines

    trainer = getattr(brax_baselines, _BRAX_TRAINERS[planner])
    kwargs = dict(config.sac if planner == "sac" else config.ppo)
    scores, trajectories, info = [], [], {"seeds": []}
    count = config.seeds if config.brax_seeds is None else config.brax_seeds
    for seed in config.seed_list[:count]:
        log(f"{PLANNERS[planner]} seed {seed}: training {kwargs.get('num_timesteps')} steps")

        def progress(step: int, metrics: dict, seed: int = seed) -> None:
            value = metrics.get("eval/episode_success", math.nan)
            log(f"  {PLANNERS[planner]} seed {seed}: step {step}, eval success {float(value):.2f}")

        try:
            result = trainer(env, seed=seed, progress_fn=progress, **kwargs)
            error = None if result.policy is not None else "training returned no policy"
        except Exception as exc:  # noqa: BLE001 (a baseline's crash is scored, not fatal)
            result, error = None, f"training failed: {type(exc).__name__}: {exc}"
        if error is not None:
            log(f"{PLANNERS[planner]} seed {seed}: {error}")
            failed = _failed_run(planner, env, ps, [seed], error)
            scores += failed.scores
            trajectories += failed.trajectories
            info["seeds"].append({"seed": seed, "error": error})
            continue
        info["seeds"].append(
            {"seed": seed, "wall_time_s": result.wall_time_s, "env_steps": result.env_steps}
        )
        run = _policy_run(planner, env, env, ps, [result.policy], [seed], {}, log)
        scores += run.scores
        trajectories += run.trajectories
    return PlannerRun(planner, scores, trajectories, info)


def run_rrt(
    config: CompareConfig, env: env_lib.ArmReachEnv, ps: ProblemSet, log: Log
) -> PlannerRun:
    """RRT-Connect start_q -> target_q, retimed by TOPP-RA at env.dt, per seed and problem.

    OMPL is seeded with `planner_seed`. Planning time is RRT's (shortcutting included) plus the retiming's.

    Args:
      config: the comparison settings (``rrt`` and ``toppra`` sections).
      env: the scoring env (its collision test and limits).
      ps: the problems.
      log: progress sink.

    Returns:
      The run; a problem without a plan, or whose retiming fails, is a failure.
    """
    from td3x.baselines import retime, rrt

    limits = (np.asarray(env.limits.qd_max), np.asarray(env.limits.qdd_max))

    def plan(_k: int, seed: int, i: int) -> tuple[np.ndarray | None, float, str]:
        task = problems.problem(ps, i)
        result = rrt.plan_rrt_connect(
            env,
            task.start_q,
            task.target_q,
            obstacles=problems.problem_obstacles(ps, i),
            seed=planner_seed(seed, i),
            **config.rrt,
        )
        q, status, seconds = None, result.status, result.planning_time_s
        if result.success:
            began = time.perf_counter()
            try:
                q = retime.retime_toppra(result.path, *limits, env.dt, **config.toppra)
            except RuntimeError as exc:
                status = f"retiming failed: {exc}"
            seconds += time.perf_counter() - began
        return q, seconds, status

    return _scored_run("rrt", env, ps, config.seed_list, plan, log)


def planner_seed(seed: int, problem: int) -> int:
    """The seed a sampling planner gets for one problem of one seed: its own random stream.

    Reseeding every problem with the same number would give every problem the same sample
    sequence, so a sequence that suits the scene badly would slow all of them at once (RRT-Connect
    on the shelf took 6x the collision checks on every problem with seed 1 alone).

    Args:
      seed: the comparison's seed.
      problem: the problem's index.

    Returns:
      A seed in [0, 2**32 - 1), fixed by (seed, problem).
    """
    return int(np.random.SeedSequence((seed, problem)).generate_state(1)[0]) % (2**32 - 1)


def run_teaching(
    config: CompareConfig, env: env_lib.ArmReachEnv, ps: ProblemSet, log: Log
) -> PlannerRun:
    """The teach-pendant program (`teaching.plan_teaching`) per seed and problem.

    Args:
      config: the comparison settings (``teaching`` section; `planner_seed` picks the random via
        points).
      env: the scoring env.
      ps: the problems.
      log: progress sink.

    Returns:
      The run; a problem without a collision-free program is a failure.
    """
    from td3x.baselines import teaching

    def plan(_k: int, seed: int, i: int) -> tuple[np.ndarray | None, float, str]:
        task = problems.problem(ps, i)
        result = teaching.plan_teaching(
            env,
            task.start_q,
            task.target_q,
            obstacles=problems.problem_obstacles(ps, i),
            seed=planner_seed(seed, i),
            **config.teaching,
        )
        return (result.q if result.success else None), result.planning_time_s, result.status

    return _scored_run("teaching", env, ps, config.seed_list, plan, log)


def subsample_path(q: np.ndarray, stride: int) -> np.ndarray:
    """Every ``stride``-th sample of a joint path plus its last: the waypoints TOPP-RA retimes.

    Args:
      q: joint path (T+1, n).
      stride: k >= 1.

    Returns:
      ``q[::k]`` with ``q[-1]`` appended when it is not already the last row.
    """
    keep = q[::stride]
    if (len(q) - 1) % stride:
        keep = np.concatenate([keep, q[-1:]])
    return keep


def run_path_retimed(
    config: CompareConfig, env: env_lib.ArmReachEnv, ps: ProblemSet, source: PlannerRun, log: Log
) -> PlannerRun:
    """td3x's own joint paths, subsampled (`subsample_path`) and retimed by TOPP-RA.

    Planning time: td3x's inference time per problem plus the retiming's.

    Args:
      config: the comparison settings (``path_stride`` and ``toppra``).
      env: the scoring env.
      ps: the problems.
      source: td3x's run (its trajectories and scores).
      log: progress sink.

    Returns:
      The run; a path that TOPP-RA cannot retime is a failure.
    """
    from td3x.baselines import retime

    limits = (np.asarray(env.limits.qd_max), np.asarray(env.limits.qdd_max))

    def plan(k: int, _seed: int, i: int) -> tuple[np.ndarray | None, float, str]:
        origin, path = source.scores[k][i], source.trajectories[k][i]
        q, status, began = None, "retimed", time.perf_counter()
        if path is None:
            status = "td3x gave no path"
        else:
            try:
                waypoints = subsample_path(path, config.path_stride)
                q = retime.retime_toppra(waypoints, *limits, env.dt, **config.toppra)
            except RuntimeError as exc:
                status = f"retiming failed: {exc}"
        return q, float(origin["planning_time_s"]) + time.perf_counter() - began, status

    seeds = [row[0]["seed"] for row in source.scores]
    return _scored_run("td3x_toppra", env, ps, seeds, plan, log)


@dataclasses.dataclass
class Comparison:
    """A finished comparison.

    Attributes:
      config: the settings it ran with.
      problem_set: the problems every planner was scored on.
      env: the scoring env (td3x's).
      runs: planner id -> its `PlannerRun`, in `PLANNERS` order.
      wall_time_s: seconds the whole comparison took.
    """

    config: CompareConfig
    problem_set: ProblemSet
    env: env_lib.ArmReachEnv
    runs: dict[str, PlannerRun]
    wall_time_s: float

    def scores(self) -> dict[str, list[list[dict]]]:
        """Planner id -> per seed -> per problem score dicts."""
        return {name: run.scores for name, run in self.runs.items()}

    def notes(self) -> dict[str, str]:
        """Planner id -> a note on how it was obtained or why it failed."""
        out = {}
        for name, run in self.runs.items():
            note = _run_note(run)
            if "device" in run.info:
                note = (f"{note}; " if note else "") + f"on {run.info['device']}"
            if "reused_from" in run.info:
                note = (f"{note}; " if note else "") + f"taken from {run.info['reused_from']}"
            trained = _trained_under_other_reward(run, self.config)
            if trained is not None:
                note += f"; trained under reward overrides {trained}, scored under this report's"
            if note:
                out[name] = note
        return out


def _run_note(run: PlannerRun) -> str | None:
    """How a run was obtained (trained, loaded, in how long) or why it failed; None if untold."""
    info = run.info
    if "error" in info:
        return info["error"]
    if "run_dirs" in info:
        return f"loaded from {', '.join(info['run_dirs'])}"
    if "env_steps" in info:
        return (
            f"trained, {len(run.scores)} seeds vmapped, {info['env_steps']:,} env "
            f"steps per seed in {info['wall_time_s']:.0f} s"
        )
    if "seeds" in info:
        errors = [s["error"] for s in info["seeds"] if "error" in s]
        steps = [s["env_steps"] for s in info["seeds"] if "env_steps" in s]
        text = f"trained, {len(info['seeds'])} seeds one after another"
        text += f", {steps[0]:,} env steps each" if steps else ""
        return text + (f"; {len(errors)} failed: {errors[0]}" if errors else "")
    return None


def _trained_under_other_reward(run: PlannerRun, config: CompareConfig) -> dict | None:
    """A reused learner's reward overrides when they are not ``config``'s (else None)."""
    trained = run.info.get("trained_reward")
    return None if trained is None or trained == dict(config.reward) else trained


def _env_key(spec: runner.RunSpec) -> str:
    return json.dumps([spec.scene, spec.mode, spec.env, spec.reward], sort_keys=True, default=str)


def run_td3(
    planner: str,
    config: CompareConfig,
    ps: ProblemSet,
    envs: dict[str, env_lib.ArmReachEnv],
    run_dirs: Sequence[str | Path] | None,
    log: Log,
) -> PlannerRun:
    """td3x or TD3: trained here for every seed at once (`train_td3_seeds`), or loaded; scored.

    Args:
      planner: ``td3x`` (preset paper) or ``td3`` (preset vanilla).
      config: the comparison settings.
      ps: the problems.
      envs: built envs by settings (`_env_key`), ``"score"`` the scoring env; a new one is added.
      run_dirs: ``td3x train`` run directories to load instead of training (one seed each).
      log: progress sink.

    Returns:
      The run; a training that raises is scored as failures, with the error kept.
    """
    if run_dirs:
        policies, env, info = load_runs(run_dirs, ps)
        log(f"{PLANNERS[planner]}: loaded {len(policies)} runs")
        seeds = list(range(len(policies)))
        return _policy_run(planner, envs["score"], env, ps, policies, seeds, info, log)
    spec = run_spec(config, planner)
    key = _env_key(spec)
    if key not in envs:
        envs[key] = runner.build_env(spec)
    log(
        f"{PLANNERS[planner]}: training {config.seeds} seeds at once (preset {spec.preset}, "
        f"{spec.train.total_env_steps:,} env steps each)"
    )
    try:
        policies, info = train_td3_seeds(
            spec, envs[key], config.seed_list, config.train_time_limit_s, log
        )
    except Exception as exc:  # noqa: BLE001 (scored as failures, with the reason)
        error = f"training failed: {type(exc).__name__}: {exc}"
        log(f"{PLANNERS[planner]}: {error}")
        return _failed_run(planner, envs["score"], ps, config.seed_list, error)
    log(f"{PLANNERS[planner]}: trained in {info['wall_time_s']:.1f} s, {info['env_steps']:,} steps")
    return _policy_run(planner, envs["score"], envs[key], ps, policies, config.seed_list, info, log)


def run_comparison(
    config: CompareConfig,
    problems_path: str | Path | None = None,
    td3x_runs: Sequence[str | Path] | None = None,
    vanilla_runs: Sequence[str | Path] | None = None,
    log: Log | None = print,
    reuse: Mapping[str, PlannerRun] | None = None,
    after_each: Callable[[Comparison], None] | None = None,
) -> Comparison:
    """Runs every planner of ``config`` on one problem set and scores them all the same way.

    The scoring env is td3x's (preset paper with the config's overrides); TD3 rolls out in its own
    env (the vanilla preset's filter setting), SAC and PPO train and roll out in td3x's env, and
    the geometric planners use td3x's env's collision test and joint limits. The problem set is
    drawn from the scoring env (`problems.make_problem_set`) or loaded from ``problems_path``.

    Args:
      config: the settings.
      problems_path: a saved problem set to use instead of drawing one.
      td3x_runs: ``td3x train`` run directories (one seed each) to load td3x from instead of
        training it here.
      vanilla_runs: the same for TD3 (vanilla preset runs).
      log: progress sink (None: silent).
      reuse: planner runs measured before on the same problem set (`load_results`), taken as
        they are instead of running those planners again: a comparison split over machines
        (the learners on a GPU, the geometric planners on a CPU) or resumed after a cut.
      after_each: called with the comparison so far after every planner (e.g. `write_outputs`,
        so that a run cut off keeps what finished).

    Returns:
      The `Comparison`.
    """
    began = time.perf_counter()
    log = _log_to(log, began)
    envs: dict[str, env_lib.ArmReachEnv] = {}
    td3x_spec = run_spec(config, "td3x")
    log(f"building the {config.scene} env")
    envs[_env_key(td3x_spec)] = envs["score"] = runner.build_env(td3x_spec)
    env = envs["score"]
    if problems_path is not None:
        ps = problems.load_problem_set(problems_path, scene=env.scene.name)
        problems.check_compatible(env, ps)
        log(f"loaded {ps.num_problems} problems from {problems_path}")
    else:
        ps = problems.make_problem_set(env, config.num_problems, config.problem_seed)
        log(f"drew {ps.num_problems} problems (seed {config.problem_seed})")
    scored_on = problems.fingerprint(ps)
    runs: dict[str, PlannerRun] = {}
    chosen = [p for p in PLANNERS if p in config.planners]
    for planner in chosen:
        log(f"--- {PLANNERS[planner]}")
        if reuse and planner in reuse:
            runs[planner] = _reused(reuse[planner], env, ps, scored_on)
            log(
                f"{PLANNERS[planner]}: {len(runs[planner].scores)} seeds taken from earlier results"
            )
            trained = _trained_under_other_reward(reuse[planner], config)
            if trained is not None:
                log(
                    f"{PLANNERS[planner]}: trained under reward overrides {trained}, scored under "
                    f"{dict(config.reward)}"
                )
        elif planner in _TD3_PRESETS:
            dirs = td3x_runs if planner == "td3x" else vanilla_runs
            runs[planner] = run_td3(planner, config, ps, envs, dirs, log)
        elif planner in _BRAX_TRAINERS:
            runs[planner] = run_brax(planner, config, env, ps, log)
        elif planner == "rrt":
            runs[planner] = run_rrt(config, env, ps, log)
        elif planner == "teaching":
            runs[planner] = run_teaching(config, env, ps, log)
        else:
            runs[planner] = run_path_retimed(config, env, ps, runs["td3x"], log)
        if "reused_from" not in runs[planner].info:
            runs[planner].info["device"] = _device_name()
            runs[planner].info["problem_set"] = scored_on
        if after_each is not None:
            after_each(Comparison(config, ps, env, dict(runs), time.perf_counter() - began))
    wall = time.perf_counter() - began
    log(f"all planners done in {wall:.1f} s")
    return Comparison(config=config, problem_set=ps, env=env, runs=runs, wall_time_s=wall)


def _device_name() -> str:
    """Where a planner ran: the accelerator's kind, or the CPU and its core count."""
    device = jax.devices()[0]
    if device.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores)"
    return device.device_kind


def _reused(
    run: PlannerRun, env: env_lib.ArmReachEnv, ps: ProblemSet, scored_on: str
) -> PlannerRun:
    """A run from `load_results`, checked against the problem set and scored again here.

    Its trajectories, planning times and statuses are kept; every score is recomputed by this
    version's scoring code, so all rows of a report are scored alike even when the run was
    scored by an older one (a column added since, such as ``success_at_rest``). ``scored_on`` is
    ``ps``'s `problems.fingerprint`; the run must carry the same.
    """
    if run.info.get("problem_set") != scored_on:
        raise ValueError(
            f"earlier results of {run.planner} were scored on other problems than this "
            f"comparison's ({run.info.get('problem_set')} vs {scored_on}): reuse "
            "them with the problems.npz they were scored on (`load_results` returns it)"
        )
    scores = [
        [
            _score(env, ps, i, score["seed"], q, score["planning_time_s"], score["status"])
            for i, (score, q) in enumerate(zip(seed_scores, seed_q, strict=True))
        ]
        for seed_scores, seed_q in zip(run.scores, run.trajectories, strict=True)
    ]
    return dataclasses.replace(run, scores=scores)


# --- files ---


def _jsonable(value: Any) -> Any:
    """JSON-ready values: NaN and inf become None, numpy scalars Python numbers."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def results_json(comparison: Comparison) -> dict[str, Any]:
    """Everything measured, per problem, per planner, per seed, plus summaries and reductions.

    Args:
      comparison: the finished comparison.

    Returns:
      A JSON-ready dict (NaN written as null).
    """
    scores = comparison.scores()
    ps = comparison.problem_set
    planners = {}
    for name, run in comparison.runs.items():
        stats = aggregate(run.scores)
        planners[name] = {
            "name": PLANNERS[name],
            "info": run.info,
            "summary": {
                k: dataclasses.asdict(v) if isinstance(v, Stat) else v for k, v in stats.items()
            },
            "seed_summaries": seed_summaries(run.scores),
            "scores": run.scores,
        }
    return _jsonable(
        {
            "config": dataclasses.asdict(comparison.config),
            "problem_set": {"scene": ps.scene, "seed": ps.seed, "num_problems": ps.num_problems}
            | ps.settings(),
            "wall_time_s": comparison.wall_time_s,
            "planners": planners,
            "reductions": [dataclasses.asdict(r) for r in reductions(scores)],
        }
    )


def _problem0(run: PlannerRun) -> np.ndarray | None:
    """The first seed's trajectory on problem 0 that exists (None if no seed has one)."""
    for seed_q in run.trajectories:
        if seed_q[0] is not None:
            return seed_q[0]
    return None


def write_outputs(comparison: Comparison, out_dir: str | Path, plots: bool = True) -> dict:
    """Writes the report, the raw results, the problem set, problem 0's trajectories and plots.

    Files: ``report.md`` (both tables), ``results.json`` (`results_json`), ``problems.npz``,
    ``trajectories.npz`` (every planner's joint trajectory of every seed and problem, for
    `load_results`), ``trajectories/<planner>_problem0.csv``, and with ``plots``: ``comparison_bars.png``,
    ``tool_paths_problem0.png``, ``joints_<planner>_problem0.png`` for td3x and rrt.

    Args:
      comparison: the finished comparison.
      out_dir: the folder (created).
      plots: whether to draw the pictures (matplotlib).

    Returns:
      ``{what: path}`` of every file written.
    """
    out = Path(out_dir)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    ps, env = comparison.problem_set, comparison.env
    scores = comparison.scores()
    files: dict[str, Path] = {}
    files["problems"] = problems.save_problem_set(out / "problems.npz", ps)
    title = f"td3x comparison: {ps.scene}, {ps.num_problems} problems"
    files["report"] = out / "report.md"
    files["report"].write_text(report_markdown(scores, comparison.notes(), title))
    files["results"] = out / "results.json"
    files["results"].write_text(json.dumps(results_json(comparison), indent=1))
    files["trajectories"] = out / TRAJECTORIES_FILE
    np.savez_compressed(
        files["trajectories"],
        **{
            _trajectory_key(name, k, i): q
            for name, run in comparison.runs.items()
            for k, seed_q in enumerate(run.trajectories)
            for i, q in enumerate(seed_q)
            if q is not None
        },
    )
    first = {name: _problem0(run) for name, run in comparison.runs.items()}
    first = {name: q for name, q in first.items() if q is not None}
    for name, q in first.items():
        path = out / "trajectories" / f"{name}_problem0.csv"
        files[f"csv_{name}"] = trajectory.save_csv(
            path, trajectory.Trajectory.from_positions(q, ps.dt)
        )
    if not plots:
        return files
    from td3x.evaluation import plots as plots_lib

    table = {}
    for name, run in comparison.runs.items():
        stats = aggregate(run.scores)
        table[PLANNERS[name]] = {
            m: (stats[m].mean, stats[m].std) for m in BAR_METRICS if isinstance(stats.get(m), Stat)
        }
    files["bars"] = plots_lib.comparison_bars(
        table, out / "comparison_bars.png", metrics=BAR_METRICS, title=title
    )
    if first:
        files["tool_paths"] = plots_lib.tool_path_3d(
            env,
            {PLANNERS[name]: q for name, q in first.items()},
            out / "tool_paths_problem0.png",
            obstacles=problems.problem_obstacles(ps, 0),
            target_pos=np.asarray(ps.problems.target_pos[0]),
            title=f"problem 0 of {ps.scene}",
        )
    for name in ("td3x", "rrt"):
        q = first.get(name)
        if q is not None and len(q) >= 2:
            files[f"joints_{name}"] = plots_lib.joint_plot(
                q,
                ps.dt,
                out / f"joints_{name}_problem0.png",
                limits=env.limits,
                title=f"{PLANNERS[name]}, problem 0",
            )
    return files


TRAJECTORIES_FILE = "trajectories.npz"
"""Every scored joint trajectory of a comparison, keyed by `_trajectory_key`."""


def _trajectory_key(planner: str, k: int, i: int) -> str:
    return f"{planner}/seed{k}/problem{i}"


def load_results(
    out_dir: str | Path, planners: Sequence[str] | None = None
) -> tuple[Path, dict[str, PlannerRun]]:
    """The planner runs a comparison wrote (`write_outputs`), to reuse in another one.

    Args:
      out_dir: the comparison's folder (``results.json``, ``trajectories.npz``, ``problems.npz``).
      planners: the planners to take (None: all it holds).

    Returns:
      ``(problems.npz path, {planner: PlannerRun})``: the scores as scored there (NaN restored
      where JSON holds null), the trajectories, and the run's info plus ``reused_from`` and, for
      the learners, ``trained_reward``: the reward overrides they were trained under.

    Raises:
      ValueError: a folder without results, or a planner it does not hold.
    """
    out = Path(out_dir)
    if not (out / "results.json").exists() or not (out / TRAJECTORIES_FILE).exists():
        raise ValueError(f"'{out}' holds no comparison results (results.json, {TRAJECTORIES_FILE})")
    saved_results = json.loads((out / "results.json").read_text())
    results, config = saved_results["planners"], saved_results["config"]
    names = list(results) if planners is None else [p for p in PLANNERS if p in planners]
    missing = sorted(set(planners or ()) - set(results))
    if missing:
        raise ValueError(f"'{out}' holds no results of {missing}; it has {sorted(results)}")
    scored_on = _file_fingerprint(out / "problems.npz")
    runs = {}
    with np.load(out / TRAJECTORIES_FILE) as saved:
        for name in names:
            scores = [
                [{k: math.nan if v is None else v for k, v in score.items()} for score in seed]
                for seed in results[name]["scores"]
            ]
            trajectories = [
                [saved.get(_trajectory_key(name, k, i)) for i in range(len(seed))]
                for k, seed in enumerate(scores)
            ]
            info = {"reused_from": str(out)}
            if name in _TD3_PRESETS or name in _BRAX_TRAINERS:
                info["trained_reward"] = config["reward"]
            info |= results[name]["info"]  # the first origin stays
            info["problem_set"] = scored_on  # this folder's trajectories belong to its set
            runs[name] = PlannerRun(name, scores, trajectories, info)
    return out / "problems.npz", runs


def _file_fingerprint(path: str | Path) -> str:
    return problems.fingerprint(problems.load_problem_set(path))


def load_reused(
    folders: Sequence[str | Path],
    rerun: Sequence[str] = (),
    problems_path: str | Path | None = None,
) -> tuple[Path | None, dict[str, PlannerRun]]:
    """The planner runs of several comparison folders, to reuse in one comparison.

    Args:
      folders: comparison folders (`write_outputs`); a planner is taken from the first that holds it.
      rerun: planners to leave out although a folder holds them (they run again).
      problems_path: the problem set the comparison is to run on (None: the first folder's).

    Returns:
      ``(problems_path, or the first folder's problems.npz, or None without either;
      {planner: PlannerRun})``.

    Raises:
      ValueError: a folder scored on another problem set than the others or ``problems_path``.
    """
    runs: dict[str, PlannerRun] = {}
    wanted = None if problems_path is None else _file_fingerprint(problems_path)
    for folder in folders:
        saved, held = load_results(folder)
        scored_on = _file_fingerprint(saved)
        if wanted is not None and scored_on != wanted:
            raise ValueError(
                f"'{folder}' was scored on other problems than {problems_path}: reuse only "
                "folders of the problem set the comparison runs on (each folder's problems.npz)"
            )
        problems_path, wanted = problems_path or saved, wanted or scored_on
        runs.update({n: run for n, run in held.items() if n not in runs and n not in rerun})
    return (None if problems_path is None else Path(problems_path)), runs
