"""Quaternions and the orientation error of eqs. 5-7, as pure jnp functions.

Every function is jittable, operates on the last axis (or the last two for 3x3 matrices) and
broadcasts over leading batch dimensions. MuJoCo stores quaternions as (w, x, y, z); the paper's
observation uses (x, y, z, w). Functions carry the order in their name (`_wxyz` / `_xyzw`).
"""

import jax
import jax.numpy as jnp

from td3x.sim import geometry


def quat_wxyz_to_xyzw(q: jax.Array) -> jax.Array:
    """Reorders a quaternion from MuJoCo's (w, x, y, z) to the paper's (x, y, z, w).

    Args:
        q: Quaternions (..., 4) in (w, x, y, z) order.

    Returns:
        The same quaternions (..., 4) in (x, y, z, w) order.
    """
    return jnp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(q: jax.Array) -> jax.Array:
    """Reorders a quaternion from the paper's (x, y, z, w) to MuJoCo's (w, x, y, z).

    Args:
        q: Quaternions (..., 4) in (x, y, z, w) order.

    Returns:
        The same quaternions (..., 4) in (w, x, y, z) order.
    """
    return jnp.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_conjugate_xyzw(q: jax.Array) -> jax.Array:
    """Quaternion conjugate, eq. 5: q* = [-q_x, -q_y, -q_z, q_w].

    Args:
        q: Quaternions (..., 4) in (x, y, z, w) order.

    Returns:
        The conjugates (..., 4) in (x, y, z, w) order (the inverse rotation for unit q).
    """
    return jnp.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_mul_xyzw(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b in (x, y, z, w) order.

    With a = (v_a, w_a), b = (v_b, w_b):
    a * b = (w_a v_b + w_b v_a + v_a x v_b,  w_a w_b - v_a . v_b).
    As rotations, a * b applies b first, then a.

    Args:
        a: Left quaternions (..., 4), (x, y, z, w).
        b: Right quaternions (..., 4), (x, y, z, w); broadcasts against `a`.

    Returns:
        The products (..., 4) in (x, y, z, w) order.
    """
    v_a, w_a = a[..., :3], a[..., 3:]
    v_b, w_b = b[..., :3], b[..., 3:]
    v = w_a * v_b + w_b * v_a + jnp.cross(v_a, v_b)
    w = w_a * w_b - geometry.dot(v_a, v_b)[..., None]
    return jnp.concatenate([v, w], axis=-1)


def quat_mul_wxyz(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b in MuJoCo's (w, x, y, z) order (`quat_mul_xyzw` reordered).

    Args:
        a: Left quaternions (..., 4), (w, x, y, z).
        b: Right quaternions (..., 4), (w, x, y, z); broadcasts against `a`.

    Returns:
        The products (..., 4) in (w, x, y, z) order.
    """
    return quat_xyzw_to_wxyz(quat_mul_xyzw(quat_wxyz_to_xyzw(a), quat_wxyz_to_xyzw(b)))


def quat_rotate_wxyz(v: jax.Array, q: jax.Array) -> jax.Array:
    """A vector rotated by a unit quaternion, as MJX's ``math.rotate``.

    With q = (s, u): v' = 2 (u . v) u + (s^2 - u . u) v + 2 s (u x v).

    Args:
        v: Vectors (..., 3).
        q: Unit quaternions (..., 4) in (w, x, y, z) order; broadcast against `v`.

    Returns:
        The rotated vectors (..., 3).
    """
    s, u = q[..., :1], q[..., 1:]
    return (
        2 * geometry.dot(u, v)[..., None] * u
        + (s * s - geometry.dot(u, u)[..., None]) * v
        + 2 * s * jnp.cross(u, v)
    )


def axis_angle_to_quat_wxyz(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """The rotation by `angle` about the unit `axis`: (cos(angle / 2), sin(angle / 2) axis).

    Args:
        axis: Unit axes (..., 3).
        angle: Angles (...), rad.

    Returns:
        Unit quaternions (..., 4) in (w, x, y, z) order.
    """
    half = jnp.asarray(angle)[..., None] * 0.5
    return jnp.concatenate([jnp.cos(half), axis * jnp.sin(half)], axis=-1)


def quat_wxyz_to_mat(q: jax.Array) -> jax.Array:
    """The rotation matrix of a unit quaternion (w, x, y, z), as MJX's ``math.quat_to_mat``.

    Args:
        q: Unit quaternions (..., 4) in (w, x, y, z) order.

    Returns:
        Rotation matrices (..., 3, 3), m[i, j] = row i, column j.
    """
    o = q[..., :, None] * q[..., None, :]
    rows = [
        [
            o[..., 0, 0] + o[..., 1, 1] - o[..., 2, 2] - o[..., 3, 3],
            2 * (o[..., 1, 2] - o[..., 0, 3]),
            2 * (o[..., 1, 3] + o[..., 0, 2]),
        ],
        [
            2 * (o[..., 1, 2] + o[..., 0, 3]),
            o[..., 0, 0] - o[..., 1, 1] + o[..., 2, 2] - o[..., 3, 3],
            2 * (o[..., 2, 3] - o[..., 0, 1]),
        ],
        [
            2 * (o[..., 1, 3] - o[..., 0, 2]),
            2 * (o[..., 2, 3] + o[..., 0, 1]),
            o[..., 0, 0] - o[..., 1, 1] - o[..., 2, 2] + o[..., 3, 3],
        ],
    ]
    return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)


def mat_to_quat_wxyz(m: jax.Array) -> jax.Array:
    """Rotation matrix to unit quaternion (w, x, y, z), Shepperd's method without branches.

    The four candidates 4w^2 = 1 + m00 + m11 + m22, 4x^2 = 1 + m00 - m11 - m22,
    4y^2 = 1 - m00 + m11 - m22, 4z^2 = 1 - m00 - m11 + m22 each give a full quaternion by dividing
    the off-diagonal sums/differences by 4 times that component. The candidate with the largest
    value (always >= 1 for a rotation, since the four sum to 4) is selected with `argmax`, so the
    division never loses precision, including at 180 degree rotations where w = 0. The result is
    normalized and its sign chosen so that w >= 0.

    Args:
        m: Rotation matrices (..., 3, 3) (e.g. MuJoCo's xmat reshaped), m[i, j] = row i, column j.

    Returns:
        Unit quaternions (..., 4) in (w, x, y, z) order with w >= 0.
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    t = jnp.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        axis=-1,
    )
    candidates = jnp.stack(
        [
            jnp.stack([t[..., 0], m21 - m12, m02 - m20, m10 - m01], axis=-1),
            jnp.stack([m21 - m12, t[..., 1], m01 + m10, m02 + m20], axis=-1),
            jnp.stack([m02 - m20, m01 + m10, t[..., 2], m12 + m21], axis=-1),
            jnp.stack([m10 - m01, m02 + m20, m12 + m21, t[..., 3]], axis=-1),
        ],
        axis=-2,
    )
    candidates = candidates * (0.5 / jnp.sqrt(jnp.maximum(t, 1e-12)))[..., None]
    best = jnp.argmax(t, axis=-1)
    q = jnp.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = geometry.normalize(q)
    return jnp.where(q[..., :1] < 0.0, -q, q)


def orientation_error(q_t: jax.Array, q_g: jax.Array) -> jax.Array:
    """Rotation angle theta between the current and the target orientation, eqs. 5-7.

    q_rel = q_t* . q_g (eqs. 5-6) and theta = 2 atan2(||v_rel||, |w_rel|), where
    q_rel = (v_rel, w_rel). For a unit q_rel, ||v_rel|| = sin(theta/2) and |w_rel| = cos(theta/2),
    so this equals eq. 7, theta = 2 arccos(w_rel), mathematically (for w_rel >= 0). This form is
    used because: arccos loses precision near w = 1 (in float32 eq. 7 is off by up to ~4e-5 rad
    at theta = 0.01 rad, the paper's pose tolerance) while atan2 keeps full relative precision at
    small angles; it cannot see a |w| rounded above 1 (arccos would return NaN); and |w_rel| folds
    the double cover (q and -q are the same rotation), so theta is the shortest rotation angle.
    Inputs are normalized first.

    Args:
        q_t: Current end-effector orientations (..., 4), (x, y, z, w).
        q_g: Target orientations (..., 4), (x, y, z, w); broadcasts against `q_t`.

    Returns:
        theta (...,) in radians, in [0, pi].
    """
    q_rel = quat_mul_xyzw(quat_conjugate_xyzw(geometry.normalize(q_t)), geometry.normalize(q_g))
    return 2.0 * jnp.arctan2(geometry.safe_norm(q_rel[..., :3]), jnp.abs(q_rel[..., 3]))


def rotation_vector(q_from: jax.Array, q_to: jax.Array) -> jax.Array:
    """The shortest rotation from one orientation to another as a world-frame rotation vector.

    q_rel = q_to . q_from* (the rotation that, applied after q_from, gives q_to), sign-folded to
    w >= 0; the result is its axis times its angle theta = 2 atan2(||v_rel||, w_rel), in [0, pi],
    so its norm is `orientation_error`'s theta.

    Args:
        q_from: orientations (..., 4), (x, y, z, w), unit.
        q_to: target orientations (..., 4), (x, y, z, w), unit; broadcasts against `q_from`.

    Returns:
        (..., 3) rotation vectors, rad.
    """
    relative = quat_mul_xyzw(q_to, quat_conjugate_xyzw(q_from))
    relative = jnp.where(relative[..., 3:] < 0, -relative, relative)
    vector = relative[..., :3]
    sin_half = jnp.linalg.norm(vector, axis=-1, keepdims=True)
    angle = 2.0 * jnp.arctan2(sin_half, relative[..., 3:])
    # angle / sin(angle / 2) -> 2 as the angle -> 0; the guard keeps the gradient finite there.
    scale = jnp.where(sin_half > 1e-7, angle / jnp.maximum(sin_half, 1e-7), 2.0)
    return scale * vector
