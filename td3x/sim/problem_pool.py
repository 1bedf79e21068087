"""The problems episodes start from: a pool drawn once, the reverse curriculum, obstacle jitter.

A pool is ``pool_size`` valid (start, target) problems drawn at the env's construction by rejection
sampling from the scene's joint boxes: collision-free starts, and targets that are the forward
kinematics of collision-free configurations far enough from the start. A reset then costs a
gather, which keeps auto-reset under vmap cheap. With obstacle jitter on, the pool is drawn
against obstacles inflated by the largest jitter, so every problem stays valid under any jitter.
The reverse curriculum (`curriculum_pool`) moves a fraction of the training starts close to their
targets, for confined scenes.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.spatial.transform import Rotation

from td3x.sim import geometry
from td3x.sim.arm import Arm, damped_least_squares

_POOL_BATCH = 512
_POOL_MAX_BATCHES = 64
_PAIRING_SHIFTS = 16
_RAY_POINTS = 24
_RAY_SPACING = 0.06
_RAY_NOISE = 0.3
_IK_DAMPING = 1e-4


@struct.dataclass
class Problem:
    """One episode's task: where the arm starts and the pose it must reach.

    Attributes:
      start_q: start joint angles (rad).
      target_q: a joint configuration whose tool pose is the target (rad).
      target_pos: target tool position, world frame (m).
      target_quat: target tool orientation, quaternion (x, y, z, w).
      start_pos: tool position at the start (m).
      start_quat: tool orientation at the start, (x, y, z, w).
    """

    start_q: jax.Array
    target_q: jax.Array
    target_pos: jax.Array
    target_quat: jax.Array
    start_pos: jax.Array
    start_quat: jax.Array


def inflated_obstacles(obstacles: geometry.Obstacles, jitter: float) -> geometry.Obstacles:
    """The obstacles grown by the largest jitter shift (sqrt(3) * jitter); planes never move.

    A problem valid against these stays valid under any jitter.
    """
    grow = math.sqrt(3.0) * jitter
    return obstacles.replace(
        sphere_radius=obstacles.sphere_radius + grow,
        capsule_radius=obstacles.capsule_radius + grow,
        box_half=obstacles.box_half + grow,
    )


def jittered_obstacles(
    obstacles: geometry.Obstacles, jitter: float, key: jax.Array
) -> geometry.Obstacles:
    """Each obstacle shifted uniformly within +-jitter per axis (domain randomization), jittable.

    Args:
      obstacles: the scene's obstacles.
      jitter: the half-width of the shift (m); 0 returns the obstacles unchanged.
      key: the episode's jitter key.
    """
    if jitter == 0:
        return obstacles
    k_s, k_c, k_b = jax.random.split(key, 3)

    def shift(k, n):
        return jax.random.uniform(k, (n, 3), minval=-jitter, maxval=jitter)

    ds, dc, db = (
        shift(k_s, obstacles.sphere_pos.shape[0]),
        shift(k_c, obstacles.capsule_a.shape[0]),
        shift(k_b, obstacles.box_pos.shape[0]),
    )
    return obstacles.replace(
        sphere_pos=obstacles.sphere_pos + ds,
        capsule_a=obstacles.capsule_a + dc,
        capsule_b=obstacles.capsule_b + dc,
        box_pos=obstacles.box_pos + db,
    )


def draw_pool(
    arm: Arm, pool_size: int, pool_seed: int, min_target_distance: float, jitter: float
) -> Problem:
    """Rejection-samples ``pool_size`` valid (start, target) problems.

    Candidates come from the PRNG key ``pool_seed``; their forward kinematics runs in native
    MuJoCo (float64, no compile) and their distances through the same jitted functions the
    step uses (`Arm.batch_distances`).

    Args:
      arm: the scene's arm (its joint boxes, kinematics and collision test).
      pool_size: problems to draw.
      pool_seed: the draw's seed.
      min_target_distance: least tool distance (m) between a start and its target.
      jitter: the obstacle jitter the problems must stay valid under (m).

    Raises:
      ValueError: too few collision-free configurations in a joint box, or no target far enough
        from any start.
    """
    scene = arm.scene
    inflated = inflated_obstacles(arm.obstacles, jitter)
    k_start, k_target = jax.random.split(jax.random.PRNGKey(pool_seed))
    start = _sample_valid(
        arm, k_start, scene.start_low, scene.start_high, inflated, pool_size, "start"
    )
    target = _sample_valid(
        arm, k_target, scene.target_low, scene.target_high, inflated, pool_size, "target"
    )
    # Pair start i with target i + k for the first k that puts the target far enough away.
    n = pool_size
    shifts = (np.arange(n)[:, None] + np.arange(_PAIRING_SHIFTS)[None, :]) % n
    gap = np.linalg.norm(start[1][:, None, :] - target[1][shifts], axis=-1)
    far = gap >= min_target_distance
    keep = np.flatnonzero(far.any(axis=1))
    if keep.size == 0:
        raise ValueError(
            f"scene '{scene.name}': no target lies min_target_distance="
            f"{min_target_distance} m from any start; lower it or widen the joint boxes"
        )
    rows = keep[np.arange(n) % keep.size]
    pick = shifts[rows, np.argmax(far[rows], axis=1)]
    return Problem(
        start_q=jnp.asarray(start[0][rows]),
        target_q=jnp.asarray(target[0][pick]),
        target_pos=jnp.asarray(target[1][pick]),
        target_quat=jnp.asarray(target[2][pick]),
        start_pos=jnp.asarray(start[1][rows]),
        start_quat=jnp.asarray(start[2][rows]),
    )


def curriculum_pool(  # noqa: PLR0913 (the curriculum's own settings, one each)
    arm: Arm,
    pool: Problem,
    fraction: float,
    pool_seed: int,
    min_target_distance: float,
    jitter: float,
) -> Problem:
    """``pool`` with a ``fraction`` of its starts moved near their targets (reverse curriculum).

    Each moved row casts a ray from its target configuration along the joint direction that backs
    the tool out along its approach axis (orientation held, from `Arm.tool_jacobians`), bent by a
    random direction of weight ``_RAY_NOISE``, with ``_RAY_POINTS`` points ``_RAY_SPACING`` rad
    apart (clipped to the joint limits). The row starts at one of the points before the ray's first
    collision, drawn uniformly among those whose tool is at least ``min_target_distance`` from the
    target; a row with none keeps its start. So the near starts lie in the confined region (a
    cubby) that far starts must enter, each joined to its target by a checked straight joint path.
    The draw uses its own key: the rest of the pool equals the one drawn without a curriculum.

    Args:
      arm: the scene's arm.
      pool: the pool drawn by `draw_pool`.
      fraction: the fraction of rows to move, in [0, 1].
      pool_seed: the pool's seed (the curriculum's key is folded from it).
      min_target_distance: least tool distance (m) between a moved start and its target.
      jitter: the obstacle jitter the moved starts must stay valid under (m).
    """
    size = pool.start_q.shape[0]
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(pool_seed), 1), 3)
    chosen = np.asarray(jax.random.uniform(keys[0], (size,))) < fraction
    rows = np.flatnonzero(chosen)
    q_t, goal, quat_t = (
        np.asarray(x)[rows] for x in (pool.target_q, pool.target_pos, pool.target_quat)
    )
    n = q_t.shape[-1]
    axis = Rotation.from_quat(quat_t).as_matrix()[:, :, 2]
    twist = np.concatenate([-axis, np.zeros_like(axis)], axis=-1)[..., None]
    back = damped_least_squares(arm.tool_jacobians(q_t), twist, _IK_DAMPING)[..., 0]
    noise = np.asarray(jax.random.normal(keys[1], q_t.shape))
    direction = _unit(_unit(back) + _RAY_NOISE * _unit(noise))
    low, high = np.asarray(arm.limits.q_min), np.asarray(arm.limits.q_max)
    reach = _RAY_SPACING * np.arange(1, _RAY_POINTS + 1)[None, :, None]
    points = np.clip(q_t[:, None] + reach * direction[:, None], low, high).astype(np.float32)
    points = points.reshape(-1, n)
    kin = arm.kinematics.native(points)
    distances = arm.batch_distances(kin.capsules, inflated_obstacles(arm.obstacles, jitter))
    free = arm.collision_free(*(np.asarray(d) for d in distances))
    gap = np.linalg.norm(kin.tool_pos - np.repeat(goal, _RAY_POINTS, axis=0), axis=-1)
    eligible = np.cumprod(free.reshape(rows.size, _RAY_POINTS), axis=1).astype(bool) & (
        gap.reshape(rows.size, _RAY_POINTS) >= min_target_distance
    )
    score = np.where(eligible, np.asarray(jax.random.uniform(keys[2], eligible.shape)), -1.0)
    found = eligible.any(axis=1)
    flat = (np.arange(rows.size) * _RAY_POINTS + np.argmax(score, axis=1))[found]
    moved = rows[found]
    return pool.replace(
        start_q=pool.start_q.at[moved].set(points[flat]),
        start_pos=pool.start_pos.at[moved].set(kin.tool_pos[flat]),
        start_quat=pool.start_quat.at[moved].set(kin.tool_quat[flat]),
    )


def _sample_valid(  # noqa: PLR0913
    arm: Arm,
    key: jax.Array,
    low: np.ndarray,
    high: np.ndarray,
    obstacles: geometry.Obstacles,
    count: int,
    what: str,
) -> list[np.ndarray]:
    """``count`` collision-free configurations from a joint box: (q, tool_pos, tool_quat)."""
    found: list[list[np.ndarray]] = []
    total = 0
    # Enough batches for an acceptance rate down to 1/8 (the bundled scenes have >= 1/2).
    batches = max(_POOL_MAX_BATCHES, math.ceil(8 * count / _POOL_BATCH))
    for _ in range(batches):
        key, k_batch = jax.random.split(key)
        q = np.asarray(
            jax.random.uniform(k_batch, (_POOL_BATCH, len(low)), minval=low, maxval=high)
        )
        kin = arm.kinematics.native(q)
        d_o, d_self = (np.asarray(d) for d in arm.batch_distances(kin.capsules, obstacles))
        valid = arm.collision_free(d_o, d_self)
        found.append([q[valid], kin.tool_pos[valid], kin.tool_quat[valid]])
        total += int(valid.sum())
        if total >= count:
            return [np.concatenate(col)[:count] for col in zip(*found, strict=True)]
    raise ValueError(
        f"scene '{arm.scene.name}': only {total} collision-free {what} configurations in "
        f"{batches * _POOL_BATCH} samples of its {what} joint box (need pool_size="
        f"{count}); check td3x_{what}_qlow/qhigh"
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)
