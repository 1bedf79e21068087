"""Fixed, seeded evaluation problem sets: the same starts, targets and obstacles for every planner.

A `ProblemSet` holds P rows of the env's `Problem` (start, target pose) and the obstacle layout of
each row (a `geometry.Obstacles` with a leading dimension P, so jittered layouts are kept exactly),
with the scene's name, the seed and the env settings a score depends on (dt, r_T, theta_T, r_D,
obstacle jitter). `make_problem_set` draws the rows with the env's own rejection sampler, from
pool seed ``HELD_OUT_SEED_OFFSET + seed``, so they are independent of the training pool (drawn from
``pool_seed``) yet reproducible. Sets are saved as one ``.npz`` whose ``header`` entry is JSON
(kind, format, scene, seed, settings); loading checks the kind, the format and, if asked, the scene.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path

import jax
import numpy as np
from flax import struct

from td3x.sim import geometry
from td3x.sim.env import ArmReachEnv
from td3x.sim.problem_pool import Problem

PROBLEM_SET_FORMAT = 1
"""Version of the ``.npz`` layout written by `save_problem_set`."""
HELD_OUT_SEED_OFFSET = 10_000
_TOLERANCES = ("r_T", "theta_T")
"""Recorded with a set, not checked: the scorer judges by fixed criteria (`td3x.sim.criteria`)
and by each env's own task, so one set serves envs of any tolerance (a servo phase's too)."""
"""A set drawn with seed s uses pool seed HELD_OUT_SEED_OFFSET + s (training pools use small seeds)."""
_KIND = "td3x.problem_set"


@struct.dataclass
class ProblemSet:
    """P evaluation problems of one scene, with the settings they are scored under.

    Attributes:
      problems: the env's `Problem` rows (start_q, target_q, target_pos, target_quat (x, y, z, w),
        start_pos, start_quat), numpy float32 arrays with leading dimension P.
      obstacles: each problem's obstacle layout, `geometry.Obstacles` with leading dimension P.
      scene: the scene's name (``env.scene.name``).
      seed: the seed the set was drawn with (-1 for a hand-made set).
      dt: control period the problems are scored at, s.
      r_T: target-zone radius r_T of the env that drew the set, m (recorded only).
      theta_T: its orientation tolerance theta_T, rad (recorded only).
      r_D: danger-zone radius r_D, m (collision when d_o <= r_D).
      obstacle_jitter: half-width of the obstacle jitter the layouts were drawn with, m.
    """

    problems: Problem
    obstacles: geometry.Obstacles
    scene: str = struct.field(pytree_node=False)
    seed: int = struct.field(pytree_node=False)
    dt: float = struct.field(pytree_node=False)
    r_T: float = struct.field(pytree_node=False)
    theta_T: float = struct.field(pytree_node=False)
    r_D: float = struct.field(pytree_node=False)
    obstacle_jitter: float = struct.field(pytree_node=False)

    @property
    def num_problems(self) -> int:
        """P, the number of problems."""
        return int(self.problems.start_q.shape[0])

    def settings(self) -> dict[str, float]:
        """The env settings a score depends on: dt, r_T, theta_T, r_D, obstacle_jitter."""
        return {
            "dt": self.dt,
            "r_T": self.r_T,
            "theta_T": self.theta_T,
            "r_D": self.r_D,
            "obstacle_jitter": self.obstacle_jitter,
        }


def _f32(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float32), tree)


def env_settings(env: ArmReachEnv) -> dict[str, float]:
    """The settings of `ProblemSet.settings` as the env has them.

    Args:
      env: the env.

    Returns:
      dt, r_T, theta_T, r_D and obstacle_jitter as floats.
    """
    cfg = env.config.reward
    return {
        "dt": float(env.dt),
        "r_T": float(cfg.r_T),
        "theta_T": float(cfg.theta_T),
        "r_D": float(cfg.r_D),
        "obstacle_jitter": float(env.config.obstacle_jitter),
    }


def problem_set_from(
    env: ArmReachEnv,
    problems: Problem,
    obstacles: geometry.Obstacles | None = None,
    seed: int = -1,
) -> ProblemSet:
    """Wraps given problems (e.g. hand-made ones, or rows of a pool) as a set of ``env``'s scene.

    Args:
      env: the env whose scene and settings the set is scored under.
      problems: `Problem` rows with leading dimension P.
      obstacles: per-problem layouts with leading dimension P; None repeats the scene's own.
      seed: recorded as the set's seed.

    Returns:
      The set, as float32 numpy arrays.

    Raises:
      ValueError: the rows or layouts disagree in count.
    """
    problems = _f32(problems)
    count = problems.start_q.shape[0]
    if obstacles is None:
        obstacles = jax.tree.map(
            lambda x: np.broadcast_to(np.asarray(x), (count, *np.shape(x))).copy(), env.obstacles
        )
    obstacles = _f32(obstacles)
    sizes = {x.shape[0] for x in jax.tree.leaves(problems) + jax.tree.leaves(obstacles)}
    if sizes != {count}:
        raise ValueError(f"problems and obstacles must share one leading dimension, got {sizes}")
    return ProblemSet(
        problems=problems,
        obstacles=obstacles,
        scene=env.scene.name,
        seed=int(seed),
        **env_settings(env),
    )


def make_problem_set(env: ArmReachEnv, num_problems: int, seed: int) -> ProblemSet:
    """Draws a fixed evaluation set, independent of the training pool, with the env's own sampler.

    A second env of the same scene and settings is built with ``pool_size=num_problems`` and
    ``pool_seed=HELD_OUT_SEED_OFFSET + seed`` and no start curriculum; its pool gives the problems
    (collision-free starts, reachable targets at least ``min_target_distance`` away). With
    obstacle jitter on, each problem's layout is the one that env's ``reset`` draws from key
    ``PRNGKey(pool seed)`` split per problem (the training distribution); otherwise every problem
    has the scene's obstacles.

    Args:
      env: the env (its scene and config are reused).
      num_problems: P >= 1.
      seed: the set's seed.

    Returns:
      The set.

    Raises:
      ValueError: P < 1, or the held-out pool seed equals the env's training pool seed.
    """
    if num_problems < 1:
        raise ValueError(f"num_problems must be at least 1, got {num_problems}")
    pool_seed = HELD_OUT_SEED_OFFSET + int(seed)
    if pool_seed == env.config.pool_seed:
        raise ValueError(
            f"seed {seed} gives pool seed {pool_seed}, which is the env's training pool_seed; "
            "pick another seed"
        )
    config = dataclasses.replace(
        env.config, pool_size=num_problems, pool_seed=pool_seed, start_curriculum=0.0
    )
    draw = type(env)(env.scene, config)
    layouts = None
    if env.config.obstacle_jitter > 0:
        keys = jax.random.split(jax.random.PRNGKey(pool_seed), num_problems)
        layouts = jax.jit(jax.vmap(draw.reset))(keys).pipeline_state.obstacles
    return problem_set_from(env, draw.pool, layouts, seed=seed)


def problem(ps: ProblemSet, i: int) -> Problem:
    """Row i of the set's problems.

    Args:
      ps: the set.
      i: the problem's index, 0 <= i < P.

    Returns:
      One `Problem` (no leading dimension), ready for ``env.reset_to_problem``.
    """
    _check_index(ps, i)
    return jax.tree.map(lambda x: x[i], ps.problems)


def problem_obstacles(ps: ProblemSet, i: int) -> geometry.Obstacles:
    """Problem i's obstacle layout.

    Args:
      ps: the set.
      i: the problem's index, 0 <= i < P.

    Returns:
      One `geometry.Obstacles` (no leading dimension).
    """
    _check_index(ps, i)
    return jax.tree.map(lambda x: x[i], ps.obstacles)


def _check_index(ps: ProblemSet, i: int) -> None:
    if not 0 <= i < ps.num_problems:
        raise IndexError(f"problem {i} out of range: the set holds {ps.num_problems}")


def check_compatible(env: ArmReachEnv, ps: ProblemSet) -> None:
    """Checks that ``env`` scores ``ps`` under the settings the set was made for.

    Args:
      env: the env.
      ps: the set.

    Raises:
      ValueError: naming each mismatch (scene, a setting, joint count or obstacle counts).
    """
    mismatches = []
    if ps.scene != env.scene.name:
        mismatches.append(f"scene '{ps.scene}' vs the env's '{env.scene.name}'")
    for name, value in env_settings(env).items():
        if name in _TOLERANCES:
            continue
        if not math.isclose(value, ps.settings()[name], rel_tol=1e-6, abs_tol=1e-12):
            mismatches.append(f"{name} {ps.settings()[name]} vs the env's {value}")
    if ps.problems.start_q.shape[1:] != (env.action_size,):
        mismatches.append(f"{ps.problems.start_q.shape[1]} joints vs the env's {env.action_size}")
    for field in dataclasses.fields(geometry.Obstacles):
        ours = np.shape(getattr(ps.obstacles, field.name))[1:]
        theirs = np.shape(getattr(env.obstacles, field.name))
        if ours != theirs:
            mismatches.append(f"obstacles.{field.name} shape {ours} vs the env's {theirs}")
    if mismatches:
        raise ValueError("problem set does not match the env: " + "; ".join(mismatches))


def save_problem_set(path: str | os.PathLike, ps: ProblemSet) -> Path:
    """Writes a set as one ``.npz``: the arrays plus a JSON ``header`` entry.

    Args:
      path: the file to write (written as given, even without the ``.npz`` suffix).
      ps: the set.

    Returns:
      The path written.
    """
    path = Path(path)
    header = {
        "kind": _KIND,
        "format": PROBLEM_SET_FORMAT,
        "scene": ps.scene,
        "seed": ps.seed,
        "num_problems": ps.num_problems,
        **ps.settings(),
    }
    arrays = {"header": np.asarray(json.dumps(header))}
    for group, tree in (("problems", ps.problems), ("obstacles", ps.obstacles)):
        for field in dataclasses.fields(tree):
            arrays[f"{group}.{field.name}"] = np.asarray(getattr(tree, field.name))
    with path.open("wb") as f:
        np.savez(f, **arrays)
    return path


def fingerprint(ps: ProblemSet) -> str:
    """A short digest of everything a set holds (arrays, scene, seed, settings).

    Two sets share a fingerprint exactly when they are the same set, so a planner run that records
    the fingerprint of the set it was scored on can be checked against another set without the
    file (`compare` does, before it reuses a run).
    """
    digest = hashlib.sha256(
        json.dumps({"scene": ps.scene, "seed": ps.seed, **ps.settings()}, sort_keys=True).encode()
    )
    for tree in (ps.problems, ps.obstacles):
        for field in dataclasses.fields(tree):
            array = np.ascontiguousarray(getattr(tree, field.name))
            digest.update(f"{field.name}{array.dtype}{array.shape}".encode())
            digest.update(array.tobytes())
    return digest.hexdigest()[:16]


def load_problem_set(path: str | os.PathLike, scene: str | None = None) -> ProblemSet:
    """Reads a set written by `save_problem_set`.

    Args:
      path: the ``.npz`` file.
      scene: the scene the caller means to score on; None skips the check.

    Returns:
      The set.

    Raises:
      ValueError: the file is not a td3x problem set, has another format version, lacks an array,
        or was drawn for a different scene than ``scene``.
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as data:
        if "header" not in data.files:
            raise ValueError(f"'{path}' is not a td3x problem set (no header entry)")
        header = json.loads(str(data["header"]))
        if header.get("kind") != _KIND:
            raise ValueError(f"'{path}' is not a td3x problem set (kind {header.get('kind')!r})")
        if header.get("format") != PROBLEM_SET_FORMAT:
            raise ValueError(
                f"'{path}' has problem-set format {header.get('format')}; this td3x reads format "
                f"{PROBLEM_SET_FORMAT} (draw the set again with make_problem_set)"
            )
        if scene is not None and header["scene"] != scene:
            raise ValueError(
                f"'{path}' holds problems of scene '{header['scene']}', not '{scene}'; "
                "problems are only valid in the scene they were drawn for"
            )
        trees = {}
        for group, cls in (("problems", Problem), ("obstacles", geometry.Obstacles)):
            names = [f.name for f in dataclasses.fields(cls)]
            missing = [f"{group}.{n}" for n in names if f"{group}.{n}" not in data.files]
            if missing:
                raise ValueError(f"'{path}' lacks {missing}")
            trees[group] = cls(**{n: np.asarray(data[f"{group}.{n}"], np.float32) for n in names})
    return ProblemSet(
        problems=trees["problems"],
        obstacles=trees["obstacles"],
        scene=header["scene"],
        seed=int(header["seed"]),
        dt=float(header["dt"]),
        r_T=float(header["r_T"]),
        theta_T=float(header["theta_T"]),
        r_D=float(header["r_D"]),
        obstacle_jitter=float(header["obstacle_jitter"]),
    )
