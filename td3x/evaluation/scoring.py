"""One scorer for every planner: joint trajectories on a fixed `ProblemSet`, judged by the env's checks.

`score_trajectory` replays a joint trajectory q (T+1, n), sampled at the set's dt, on one problem:
forward kinematics and distances come from the env itself (its arm's native forward kinematics,
then its jitted `Arm.distances` against that problem's obstacle layout), and the collision
comparison is `td3x.sim.reward`'s, so a planner's path and the learned policy's are judged by the
very tests the MDP uses. Success is judged three ways (`td3x.sim.criteria`): ``success``, the
executable arrival (the paper's tolerances, at rest, no collision or limit violation anywhere);
``success_eq17``, the paper's eq. 17; ``success_task``, the env's own task (what its episodes end
on). It returns every metric of DOMAIN.md's "Trajectory quality".
`rollout_policy` records the learned policy's deterministic episodes on the whole set at once (vmap
over ``env.reset_to_problem``, ``lax.scan`` over ``env.step``), and `evaluate_policy` scores them
(`score_trajectories`, batched) and cross-checks the scores against the env's own step metrics.

Replay accuracy: the env's step runs forward kinematics in float32
(`td3x.sim.env.EnvConfig.kinematics`: its joint-tree recursion or MJX), the replay in native MuJoCo
(float64, rounded to float32); they agree to float32 rounding (measured on pillars: d_o and d_t
within 3e-7 m, the velocities of `trajectory` within 3e-6 rad/s of the env's qd), so only a sample
that close to r_T, theta_T or r_D could be judged differently.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from td3x.evaluation import problems, trajectory
from td3x.evaluation.problems import ProblemSet
from td3x.sim import criteria, geometry, reward, rotations
from td3x.sim.arm import Arm, padded_size
from td3x.sim.criteria import EQ17, EXECUTABLE, Criterion
from td3x.sim.env import ArmReachEnv
from td3x.sim.problem_pool import Problem
from td3x.sim.wrappers import State

DeterministicPolicy = Callable[[jax.Array], jax.Array]
"""``policy(obs (obs_size,)) -> action (n,)`` in [-1, 1], jittable (`policy_file.load_policy`'s).
A pytree of arrays (`networks.ActorPolicy`, `jax.tree_util.Partial`) is traced by the rollouts, so
one compile serves every policy of its structure; any other callable is compiled in, once per
object."""

_SUCCESSES = ("success", "success_eq17", "success_task")
START_TOL = 1e-5
"""A trajectory must start within this (rad, per joint) of the problem's start_q."""
SUCCESS_ONLY: dict[str, str] = {
    "execution_time_s": "success",
    "execution_time_eq17_s": "success_eq17",
    "jerk_mean": "success",
    "jerk_max": "success",
    "jerk_integrated_sq": "success",
    "fine_positioning_time_s": "success",
    "jerk_integrated_sq_policy": "success",
    "jerk_integrated_sq_fine_positioning": "success",
}
"""Metrics `summarize` averages over the successful problems only, and which success counts.

The phase columns of `score_record` follow the whole they split: the fine-positioning time as
the execution time, the jerk parts as ``jerk_integrated_sq`` (successes only); the joint path
parts, as ``joint_path_length_rad``, over every problem."""
_NOT_SUMMARIZED = ("problem",)
_MEASURED = (
    "execution_time_s", "execution_time_eq17_s", "joint_path_length_rad", "cartesian_path_length_m", "jerk_mean",
    "jerk_max", "jerk_integrated_sq", "min_clearance_m", "min_self_distance_m",
    "first_collision_time_s", "final_position_error_m", "final_orientation_error_rad",
    "final_joint_speed", "velocity_max_ratio", "acceleration_max_ratio",
)  # fmt: skip


@struct.dataclass
class SampleChecks:
    """The env's per-sample measures along a replayed trajectory, each of shape (T+1,).

    Attributes:
      d_t: tool-to-target distance d_t, m (eq. 4).
      angle: orientation error theta, rad (eqs. 5-7).
      collision: d_o <= r_D, or the self-distance <= the env's self-collision margin.
    """

    d_t: np.ndarray
    angle: np.ndarray
    collision: np.ndarray


_SAMPLES_PER_CALL = 1 << 13
"""Samples (configurations) per batched distance call of `score_trajectories`: bounds its memory."""


def _judge(
    cfg: reward.RewardConfig,
    margin: jax.Array,
    task: Problem,
    tool_pos: jax.Array,
    tool_quat: jax.Array,
    d_o: jax.Array,
    d_self: jax.Array,
) -> SampleChecks:
    """The step's measures (td3x.sim.reward, td3x.sim.rotations) on a batch of samples."""
    d_t = jnp.linalg.norm(tool_pos - task.target_pos, axis=-1)
    angle = rotations.orientation_error(tool_quat, task.target_quat)
    collision = reward.in_collision(cfg, jnp.where(d_self <= margin, 0.0, d_o))
    return SampleChecks(d_t=d_t, angle=angle, collision=collision)


@functools.partial(jax.jit, static_argnames=("arm",))
def _batch_checks(
    arm: Arm,
    cfg: reward.RewardConfig,
    margin: jax.Array,
    tasks: Problem,
    layouts: geometry.Obstacles,
    tool_pos: jax.Array,
    tool_quat: jax.Array,
    caps: geometry.Capsules,
) -> tuple[jax.Array, jax.Array, SampleChecks]:
    """d_o, self-distance and `_judge` for a batch of samples, each with its own task and layout."""
    d_o, d_self = jax.vmap(arm.distances)(caps, layouts)
    judge = jax.vmap(_judge, in_axes=(None, None, 0, 0, 0, 0, 0))
    return d_o, d_self, judge(cfg, margin, tasks, tool_pos, tool_quat, d_o, d_self)


@struct.dataclass
class _Samples:
    """Per-sample measures of trajectories laid end to end: tool position, d_o, self-distance, checks."""

    tool_pos: np.ndarray
    d_o: np.ndarray
    d_self: np.ndarray
    checks: SampleChecks


def _trajectory_samples(
    env: ArmReachEnv, problem_set: ProblemSet, indices: Sequence[int], qs: Sequence[np.ndarray]
) -> list[_Samples]:
    """Each trajectory's `_Samples`, computed for all of their samples together.

    The samples are laid end to end, each with its problem's task and obstacle layout, and go
    through native forward kinematics and one jitted distance-and-check call per block of
    `_SAMPLES_PER_CALL`, the last block padded (`arm.padded_size`), so that any mix of
    lengths and counts compiles a few times only and padding costs less than the last block.
    """
    if not qs:
        return []
    lengths = [len(q) for q in qs]
    flat = np.concatenate(qs).astype(np.float32)
    rows = np.repeat(np.asarray(indices), lengths)
    total = len(flat)
    cfg, margin = env.config.reward, np.float32(env.config.self_collision_margin)
    parts = []
    for first in range(0, total, _SAMPLES_PER_CALL):
        # A last, shorter block is filled up (`padded_size`) with its first sample, dropped after.
        kept = min(_SAMPLES_PER_CALL, total - first)
        take = np.arange(first, first + padded_size(kept))
        take[take >= total] = first
        kin = env.arm.kinematics.native(flat[take])
        tasks, layouts = _rows((problem_set.problems, problem_set.obstacles), rows[take])
        d_o, d_self, checks = _batch_checks(
            env.arm, cfg, margin, tasks, layouts, kin.tool_pos, kin.tool_quat, kin.capsules
        )
        block = _Samples(tool_pos=kin.tool_pos, d_o=d_o, d_self=d_self, checks=checks)
        parts.append(_rows(block, slice(kept)))
    samples = jax.tree.map(lambda *x: np.concatenate(x), *parts)
    ends = np.cumsum(lengths)
    return [_rows(samples, slice(end - n, end)) for n, end in zip(lengths, ends, strict=True)]


def _rows(tree: Any, which: np.ndarray | slice) -> Any:
    """Every leaf of ``tree`` indexed by ``which`` along its first axis, as numpy arrays."""
    return jax.tree.map(lambda x: np.asarray(x)[which], tree)


def _arrived(checks: SampleChecks, speed: np.ndarray, criterion: Criterion) -> np.ndarray:
    """Per sample: inside the criterion's tolerances and speed (float32, inclusive as eq. 17)."""
    f32 = np.float32
    return (
        (checks.d_t.astype(f32) <= f32(criterion.r_T))
        & (checks.angle.astype(f32) <= f32(criterion.theta_T))
        & (speed.astype(f32) <= f32(criterion.v_rest))
    )


def score_trajectory(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    i: int,
    q: np.ndarray,
    *,
    planning_time_s: float | None = None,
    limit_tol: float = 1e-3,
) -> dict[str, bool | int | float]:
    """Scores one joint trajectory on problem i with the env's own checks.

    Success (`td3x.sim.criteria`): the final sample meets the criterion's tolerances (d_t, theta
    and every joint's finite-difference speed), no sample is in collision (d_o <= r_D, or
    self-distance <= the env's margin), no joint breaks a position, velocity or acceleration limit
    (`trajectory.limit_violations` with ``limit_tol``), q[0] is the problem's start and every value
    is finite; ``success`` under `EXECUTABLE`, ``success_eq17`` under `EQ17`, ``success_task``
    under the env's own task (`criteria.of_task`).

    Args:
      env: the env the set was made for (`problems.check_compatible` is enforced).
      problem_set: the problems.
      i: the problem's index.
      q: joint angles (T+1, n) sampled every ``problem_set.dt`` s, q[0] the start.
      planning_time_s: time the planner (or policy) took to produce q, recorded as given.
      limit_tol: relative slack on the velocity and acceleration limits.

    Returns:
      Flags ``success``, ``success_eq17``, ``success_task``, ``collision`` (any sample),
      ``position_reached`` and ``pose_reached`` (final sample, the paper's tolerances),
      ``limit_violation``, ``starts_at_start``, ``finite``; counts ``steps`` (T) and
      ``position/velocity/acceleration_violations``; and ``execution_time_s`` (with success: the
      time of the first sample from which the executable arrival holds to the end; else T dt),
      ``execution_time_eq17_s`` (the same under eq. 17), ``duration_s`` (T dt),
      ``joint_path_length_rad``, ``cartesian_path_length_m``, ``jerk_mean``, ``jerk_max``
      (rad/s^3), ``jerk_integrated_sq`` (rad^2/s^5), ``min_clearance_m`` (min d_o),
      ``min_self_distance_m``, ``first_collision_time_s`` (NaN if none),
      ``final_position_error_m`` (d_t), ``final_orientation_error_rad`` (theta),
      ``final_joint_speed`` (max |qd| at the end, rad/s), ``velocity_max_ratio``,
      ``acceleration_max_ratio`` (max |qd| / qd_max, |qdd| / qdd_max) and ``planning_time_s``
      (NaN if not given).

    Raises:
      ValueError: q is not (T+1, n), or the set does not match the env.
    """
    (score,) = score_trajectories(
        env, problem_set, [i], [q], planning_time_s=planning_time_s, limit_tol=limit_tol
    )
    return score


def score_trajectories(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    indices: Sequence[int],
    qs: Sequence[np.ndarray],
    *,
    planning_time_s: float | Sequence[float] | None = None,
    limit_tol: float = 1e-3,
) -> list[dict[str, bool | int | float]]:
    """Scores trajectory k on problem ``indices[k]``, each exactly as `score_trajectory` does.

    The forward kinematics, distances and per-sample checks of all of them run batched (native
    kinematics in one pass per batch, one jitted call for the distances and checks), which is
    what makes scoring thousands of episodes take seconds rather than minutes.

    Args:
      env: the env the set was made for.
      problem_set: the problems.
      indices: each trajectory's problem index.
      qs: the joint trajectories, each (T_k+1, n), lengths free.
      planning_time_s: one time for all, one per trajectory, or None (NaN).
      limit_tol: relative slack on the velocity and acceleration limits.

    Returns:
      One `score_trajectory` dict per trajectory, in order.

    Raises:
      ValueError: a trajectory is not (T+1, n), the counts differ, or the set does not match.
    """
    problems.check_compatible(env, problem_set)
    if len(indices) != len(qs):
        raise ValueError(f"{len(indices)} problem indices for {len(qs)} trajectories")
    if planning_time_s is None or np.ndim(planning_time_s) == 0:
        planning = [float("nan") if planning_time_s is None else float(planning_time_s)] * len(qs)
    else:
        planning = [float(t) for t in planning_time_s]
    n = env.action_size
    qs = [np.asarray(q, np.float64) for q in qs]
    for i, q in zip(indices, qs, strict=True):
        problems.problem(problem_set, i)  # checks the index
        if q.ndim != 2 or q.shape[0] < 1 or q.shape[1] != n:
            raise ValueError(f"q must have shape (T+1, {n}), got {q.shape}")
    finite = [k for k, q in enumerate(qs) if np.isfinite(q).all()]
    samples = dict(
        zip(
            finite,
            _trajectory_samples(
                env, problem_set, [indices[k] for k in finite], [qs[k] for k in finite]
            ),
            strict=True,
        )
    )
    return [
        _score(env, problem_set, i, q, samples.get(k), planning[k], limit_tol)
        for k, (i, q) in enumerate(zip(indices, qs, strict=True))
    ]


def _score(  # noqa: PLR0913
    env: ArmReachEnv,
    problem_set: ProblemSet,
    i: int,
    q: np.ndarray,
    samples: _Samples | None,
    planning: float,
    limit_tol: float,
) -> dict[str, bool | int | float]:
    """`score_trajectory`'s dict from the trajectory and its samples (None: it is not finite)."""
    task = problems.problem(problem_set, i)
    dt, steps = problem_set.dt, q.shape[0] - 1
    duration = trajectory.execution_time(steps, dt)
    traj = trajectory.Trajectory.from_positions(q, dt)
    violations = trajectory.limit_violations(traj, env.limits, limit_tol)
    counts = {"steps": steps, **{k: v for k, v in violations.items() if k.endswith("violations")}}
    starts = bool(np.abs(q[0] - np.asarray(task.start_q)).max() <= START_TOL)
    limit_violation = any(counts[k] > 0 for k in counts if k.endswith("violations"))
    if samples is None:
        flags = dict.fromkeys(_SUCCESSES, False)
        flags.update(collision=False, position_reached=False, pose_reached=False)
        flags.update(limit_violation=limit_violation, starts_at_start=starts, finite=False)
        values = dict.fromkeys(_MEASURED, float("nan"))
        values.update(duration_s=duration, planning_time_s=planning)
        return {**flags, **counts, **values}

    checks, d_o = samples.checks, samples.d_o
    speed = np.abs(traj.qd).max(axis=1)
    collision = bool(checks.collision.any())
    clean = not collision and not limit_violation and starts
    judged = {
        "success": EXECUTABLE,
        "success_eq17": EQ17,
        "success_task": task_criterion(env),
    }
    arrived = {flag: _arrived(checks, speed, c) for flag, c in judged.items()}
    flags = {flag: bool(a[-1]) and clean for flag, a in arrived.items()}
    jerk = trajectory.jerk_stats(q, dt)
    flags.update(
        collision=collision,
        position_reached=bool(np.float32(checks.d_t[-1]) <= np.float32(EXECUTABLE.r_T)),
        pose_reached=bool(np.float32(checks.angle[-1]) <= np.float32(EXECUTABLE.theta_T)),
        limit_violation=limit_violation,
        starts_at_start=starts,
        finite=True,
    )
    values = {
        "execution_time_s": _settled_time(arrived["success"], dt, duration, flags["success"]),
        "execution_time_eq17_s": _settled_time(
            arrived["success_eq17"], dt, duration, flags["success_eq17"]
        ),
        "duration_s": duration,
        "joint_path_length_rad": trajectory.joint_path_length(q),
        "cartesian_path_length_m": trajectory.cartesian_path_length(samples.tool_pos),
        "jerk_mean": jerk.mean,
        "jerk_max": jerk.max,
        "jerk_integrated_sq": jerk.integrated_sq,
        "min_clearance_m": float(d_o.min()),
        "min_self_distance_m": float(samples.d_self.min()),
        "first_collision_time_s": float(np.argmax(checks.collision) * dt)
        if collision
        else float("nan"),
        "final_position_error_m": float(checks.d_t[-1]),
        "final_orientation_error_rad": float(checks.angle[-1]),
        "final_joint_speed": float(speed[-1]),
        "velocity_max_ratio": violations["velocity_max_ratio"],
        "acceleration_max_ratio": violations["acceleration_max_ratio"],
        "planning_time_s": planning,
    }
    return {**flags, **counts, **values}


def task_criterion(env: ArmReachEnv) -> Criterion:
    """The env's own task (its episodes end on it) as a criterion (`criteria.of_task`)."""
    cfg = env.config.reward
    return criteria.of_task(cfg.r_T, cfg.theta_T, cfg.v_T)


def criteria_labels(env: ArmReachEnv) -> dict[str, str]:
    """What each success flag of `score_trajectory` means, in words, for this env."""
    task = task_criterion(env)
    own = task.label() if task.name == criteria.TASK else f"{criteria.TASK} = {task.label()}"
    return {"success": EXECUTABLE.label(), "success_eq17": EQ17.label(), "success_task": own}


def conditions(env: ArmReachEnv) -> str:
    """What acted between the policy and the arm in this env, in words.

    E.g. ``Butterworth filter order 2 at 3 Hz, jerk limit 100 rad/s^3, fine positioning on, no
    shield`` (the jerk limit only where there is one; the servo's law and capture where they are
    not the defaults, ``fine positioning on (time-optimal, clear-way capture)``; ``shield on``
    with `EnvConfig.shield`, ``shield on (slide)`` with its ``shield_slide`` too):
    every printed success rate names these beside its criterion.
    """
    config = env.config
    action_filter = (
        f"Butterworth filter order {config.filter_order} at {config.filter_cutoff_hz:g} Hz"
        if config.filter_order > 0
        else "filter off"
    )
    jerk = (
        f", jerk limit {config.max_joint_jerk:g} rad/s^3"
        if config.max_joint_jerk < math.inf
        else ""
    )
    servo = "off"
    if config.servo:
        kinds = [
            *(["time-optimal"] if config.servo.law == "time_optimal" else []),
            *(["clear-way capture"] if config.servo.clear_path_nodes else []),
        ]
        servo = f"on ({', '.join(kinds)})" if kinds else "on"
    shield = "no shield"
    if config.shield:
        shield = "shield on (slide)" if config.shield_slide else "shield on"
    return f"{action_filter}{jerk}, fine positioning {servo}, {shield}"


def _settled_time(arrived: np.ndarray, dt: float, duration: float, success: bool) -> float:
    """With success, the time of the first sample from which ``arrived`` holds to the end."""
    if not success:
        return duration
    misses = np.flatnonzero(~arrived)
    return trajectory.execution_time(int(misses[-1]) + 1 if misses.size else 0, dt)


# -- policy rollouts -------------------------------------------------------------------------------


@struct.dataclass
class EpisodeRecord:
    """The first episode of each problem, as recorded by `rollout_policy`.

    Attributes:
      q: joint angles (P, T+1, n), rad; after an episode's end, its last value repeated.
      lengths: steps until and including each episode's first ``done`` (T if none), (P,).
      env_success: the env's ``success`` metric at that step, (P,) bool.
      env_collision: the env's ``collision`` metric at that step, (P,) bool.
      shielded: steps of the episode the env's safety shield changed (`EnvConfig.shield`), (P,).
      servo_start: steps before the first one the fine-positioning servo commanded (the env's
        ``servo`` metric, `EnvConfig.servo`), so the policy commanded q[1..s] and the servo
        q[s+1..]; the episode's length where it never did, (P,). None (a record made without
        it) reads as never.
    """

    q: jax.Array
    lengths: jax.Array
    env_success: jax.Array
    env_collision: jax.Array
    shielded: jax.Array
    servo_start: jax.Array | None = None


@struct.dataclass
class _Carry:
    """Scan carry of `_record_episodes`: the batched env state and what is recorded so far."""

    state: State
    alive: jax.Array
    length: jax.Array
    q: jax.Array
    success: jax.Array
    collision: jax.Array
    shielded: jax.Array
    servo_start: jax.Array


def _traced(policy: DeterministicPolicy) -> DeterministicPolicy:
    """The policy as a jit argument: itself if a pytree of arrays, else a `Partial` holding it."""
    leaves = jax.tree.leaves(policy)
    if all(isinstance(leaf, jax.Array | np.ndarray | np.generic | int | float) for leaf in leaves):
        return policy
    return jax.tree_util.Partial(policy)


@functools.partial(jax.jit, static_argnames=("env", "num_steps"))
def _record_episodes(
    env: ArmReachEnv,
    policy: DeterministicPolicy,
    num_steps: int,
    tasks: Problem,
    layouts: geometry.Obstacles,
) -> EpisodeRecord:
    """Steps every problem's episode ``num_steps`` times, recording it until its first done."""
    state = jax.vmap(env.reset_to_problem)(tasks, layouts)
    count = tasks.start_q.shape[0]
    off = jnp.zeros(count, bool)
    start = _Carry(
        state=state,
        alive=jnp.ones(count, bool),
        length=jnp.zeros(count, jnp.int32),
        q=state.pipeline_state.q,
        success=off,
        collision=off,
        shielded=jnp.zeros(count, jnp.int32),
        servo_start=jnp.full(count, jnp.iinfo(jnp.int32).max, jnp.int32),
    )

    def body(carry: _Carry, _) -> tuple[_Carry, jax.Array]:
        state = jax.vmap(env.step)(carry.state, jax.vmap(policy)(carry.state.obs))
        ends = carry.alive & (state.done > 0)
        q = jnp.where(carry.alive[:, None], state.pipeline_state.q, carry.q)
        nxt = _Carry(
            state=state,
            alive=carry.alive & ~ends,
            length=carry.length + carry.alive.astype(jnp.int32),
            q=q,
            success=jnp.where(ends, state.metrics["success"] > 0, carry.success),
            collision=jnp.where(ends, state.metrics["collision"] > 0, carry.collision),
            shielded=carry.shielded
            + (carry.alive & (state.metrics["shield_intervened"] > 0)).astype(jnp.int32),
            # The first servo step sets it to the steps before it; later ones find it smaller.
            servo_start=jnp.where(
                carry.alive & (state.metrics["servo"] > 0),
                jnp.minimum(carry.servo_start, carry.length),
                carry.servo_start,
            ),
        )
        return nxt, q

    final, qs = jax.lax.scan(body, start, None, length=num_steps)
    path = jnp.concatenate([start.q[None], qs]).swapaxes(0, 1)
    return EpisodeRecord(
        q=path,
        lengths=final.length,
        env_success=final.success,
        env_collision=final.collision,
        shielded=final.shielded,
        servo_start=jnp.minimum(final.servo_start, final.length),
    )


def record_episodes(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    policy: DeterministicPolicy,
    max_steps: int | None = None,
    chunk: int | None = None,
) -> tuple[EpisodeRecord, float]:
    """Records the policy's deterministic episodes on every problem, timed.

    The jitted rollout is cached per (env, policy structure, steps, batch size): policies that are
    pytrees (`networks.ActorPolicy`) of one architecture share it, other callables compile once per
    object. It runs twice, once to compile and once timed. The episodes run ``chunk`` problems at a
    time (all at once if None; the last batch padded with repeats of the last problem); where the
    device runs out of memory the batch is halved and the recording starts over, with a warning,
    so a set too large for the card still gets its record. Each problem's episode depends on its
    problem alone, so the record is the same for every batch size.

    Args:
      env: the env the set was made for.
      problem_set: the problems (each with its own obstacle layout).
      policy: ``policy(obs) -> action`` for one observation, jittable.
      max_steps: steps to run (the env's ``max_steps`` if None).
      chunk: problems per jitted rollout (None: the whole set).

    Returns:
      The record (numpy arrays) and the wall-clock seconds of the compiled batched rollouts.

    Raises:
      ValueError: the set does not match the env, max_steps < 1 or chunk < 1.
    """
    problems.check_compatible(env, problem_set)
    num_steps = env.max_steps if max_steps is None else int(max_steps)
    if num_steps < 1:
        raise ValueError(f"max_steps must be at least 1, got {num_steps}")
    count = problem_set.num_problems
    chunk = count if chunk is None else int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    chunk = min(chunk, count)
    while True:
        try:
            return _record_in_batches(env, problem_set, _traced(policy), num_steps, chunk)
        except jax.errors.JaxRuntimeError as error:
            if "RESOURCE_EXHAUSTED" not in str(error) or chunk == 1:
                raise
            tried, chunk = chunk, (chunk + 1) // 2
            warnings.warn(
                f"out of device memory recording {tried} episodes at once; "
                f"recording them {chunk} at a time",
                stacklevel=2,
            )


def _record_in_batches(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    policy: DeterministicPolicy,
    num_steps: int,
    batch: int,
) -> tuple[EpisodeRecord, float]:
    """`record_episodes` in batches of ``batch`` problems: one compile, the batches timed."""
    count = problem_set.num_problems
    inputs = (problem_set.problems, problem_set.obstacles)

    def rows(begin: int):
        index = np.minimum(np.arange(begin, begin + batch), count - 1)
        return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[index]), inputs)

    jax.block_until_ready(_record_episodes(env, policy, num_steps, *rows(0)))
    parts, seconds = [], 0.0
    for begin in range(0, count, batch):
        tasks, layouts = rows(begin)
        began = time.perf_counter()
        part = jax.block_until_ready(_record_episodes(env, policy, num_steps, tasks, layouts))
        seconds += time.perf_counter() - began
        parts.append(jax.tree.map(np.asarray, part))
    record = jax.tree.map(lambda *xs: np.concatenate(xs)[:count], *parts)
    return record, seconds


def rollout_policy(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    policy: DeterministicPolicy,
    max_steps: int | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Vectorized deterministic rollouts of a policy over the whole set.

    Args:
      env: the env the set was made for.
      problem_set: the problems.
      policy: ``policy(obs) -> action`` for one observation, jittable.
      max_steps: steps to run (the env's ``max_steps`` if None).

    Returns:
      ``(q_trajs, lengths, inference_time_s)``: joint trajectories (P, T+1, n), each stopped at its
      first done and padded with its last value after; steps per episode (P,), so problem i's
      trajectory is ``q_trajs[i, : lengths[i] + 1]``; wall-clock seconds of the whole batch.
    """
    record, seconds = record_episodes(env, problem_set, policy, max_steps)
    return record.q, record.lengths, seconds


def evaluate_policy(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    policy: DeterministicPolicy,
    max_steps: int | None = None,
    limit_tol: float = 1e-3,
) -> tuple[list[dict], dict[str, float]]:
    """Rolls a policy out on every problem and scores each episode with `score_trajectory`.

    Each problem's ``planning_time_s`` is the batch's wall-clock time divided by P (amortised over
    the batch, which favours the policy against planners timed one problem at a time).

    Args:
      env: the env the set was made for.
      problem_set: the problems.
      policy: ``policy(obs) -> action`` for one observation, jittable.
      max_steps: steps to run (the env's ``max_steps`` if None).
      limit_tol: relative slack on the velocity and acceleration limits.

    Returns:
      ``(per_problem, summary)``: one score dict per problem, plus ``problem`` (its index),
      ``env_success`` and ``env_collision`` (the env's step metrics at the episode's end) and
      the phase columns of `phase_columns` (policy against fine-positioning servo); and
      `summarize` of those, plus ``env_agreement_rate`` (fraction of problems where the score's
      success under the env's task and its collision equal the env's) and ``inference_time_s`` (the whole batch).
    """
    record, seconds = record_episodes(env, problem_set, policy, max_steps)
    return score_record(env, problem_set, record, seconds, limit_tol)


def score_record(
    env: ArmReachEnv,
    problem_set: ProblemSet,
    record: EpisodeRecord,
    seconds: float,
    limit_tol: float = 1e-3,
) -> tuple[list[dict], dict[str, float]]:
    """Scores recorded episodes (`record_episodes`) as `evaluate_policy` does.

    Args:
      env: the env the set was made for.
      problem_set: the problems.
      record: the recorded episodes.
      seconds: the batch's wall-clock inference time.
      limit_tol: relative slack on the velocity and acceleration limits.

    Returns:
      ``(per_problem, summary)`` as `evaluate_policy`.
    """
    count = problem_set.num_problems
    qs = [np.asarray(record.q[i, : int(record.lengths[i]) + 1], np.float64) for i in range(count)]
    per_problem = score_trajectories(
        env,
        problem_set,
        range(count),
        qs,
        planning_time_s=seconds / count,
        limit_tol=limit_tol,
    )
    starts = record.lengths if record.servo_start is None else record.servo_start
    for i, score in enumerate(per_problem):
        score.update(
            problem=i,
            env_success=bool(record.env_success[i]),
            env_collision=bool(record.env_collision[i]),
            **phase_columns(qs[i], problem_set.dt, int(starts[i])),
        )
    summary = summarize(per_problem)
    agree = [
        s["success_task"] == s["env_success"] and s["collision"] == s["env_collision"]
        for s in per_problem
    ]
    summary.update(
        env_agreement_rate=float(np.mean(agree)),
        inference_time_s=seconds,
        shield_rate=float(np.sum(record.shielded) / max(int(np.sum(record.lengths)), 1)),
    )
    return per_problem, summary


def phase_columns(q: np.ndarray, dt: float, servo_start: int) -> dict[str, float]:
    """One episode's time, integrated squared jerk and joint path, policy against servo.

    Split at sample ``servo_start`` (`EpisodeRecord.servo_start`) by `trajectory.phase_split`:
    a path segment or jerk sample goes to the phase that commanded the last step it spans, so the
    handover's jerk counts to the servo, and the parts sum to ``jerk_integrated_sq`` and
    ``joint_path_length_rad`` (to float rounding).

    Args:
      q: the episode's joint angles (T+1, n), rad.
      dt: the control period, s.
      servo_start: steps the policy commanded before the servo's first (T or more: it never did).

    Returns:
      ``fine_positioning_time_s`` ((T - servo_start) dt, 0 if it never ran),
      ``jerk_integrated_sq_policy``, ``jerk_integrated_sq_fine_positioning`` (rad^2/s^5; NaN
      with fewer than 4 samples or a non-finite q, as the whole), ``joint_path_length_policy_rad``
      and ``joint_path_length_fine_positioning_rad`` (NaN for a non-finite q).
    """
    split = trajectory.phase_split(q, dt, servo_start)
    jerk, path = split.jerk_integrated_sq, split.joint_path_length
    if not np.isfinite(q).all():
        jerk = path = (float("nan"), float("nan"))
    return {
        "fine_positioning_time_s": split.second_time_s,
        "jerk_integrated_sq_policy": jerk[0],
        "jerk_integrated_sq_fine_positioning": jerk[1],
        "joint_path_length_policy_rad": path[0],
        "joint_path_length_fine_positioning_rad": path[1],
    }


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    """Mean and std over the finite values (NaN, NaN if none)."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return float("nan"), float("nan")
    return float(finite.mean()), float(finite.std())


def summarize(per_problem: Sequence[dict]) -> dict[str, float]:
    """Mean and std of every metric over a set's scores.

    Flags become rates (``success_rate``, ``success_eq17_rate``, ``collision_rate``...); every
    other metric gets ``{name}_mean`` and ``{name}_std`` over the problems where it is finite,
    except those in `SUCCESS_ONLY` (execution times and jerk), taken over the problems that succeed
    under their criterion only.

    Args:
      per_problem: score dicts of `score_trajectory` (all with the same keys).

    Returns:
      ``num_problems``, ``num_success`` and ``num_success_eq17`` (the counts the success-only
      metrics rest on), the rates, and the means and stds.
    """
    if not per_problem:
        raise ValueError("nothing to summarize: no scores")
    gates = {
        flag: np.asarray([s[flag] for s in per_problem], bool)
        for flag in sorted(set(SUCCESS_ONLY.values()))
        if flag in per_problem[0]
    }
    out: dict[str, float] = {"num_problems": len(per_problem)}
    out.update({f"num_{flag}": int(gate.sum()) for flag, gate in gates.items()})
    for name, first in per_problem[0].items():
        if name in _NOT_SUMMARIZED:
            continue
        values = np.asarray([s[name] for s in per_problem], np.float64)
        if isinstance(first, bool):
            out[f"{name}_rate"] = float(values.mean())
            continue
        if SUCCESS_ONLY.get(name) in gates:
            values = values[gates[SUCCESS_ONLY[name]]]
        out[f"{name}_mean"], out[f"{name}_std"] = _mean_std(values)
    return out
