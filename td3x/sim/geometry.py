"""Pure jnp geometry for td3x: signed surface distances between capsules and obstacle primitives.

Everything here is stateless `jax.numpy` math with no MJX dependency. Every function is jittable,
operates on the last axis (or the last two for 3x3 matrices) and broadcasts over leading batch
dimensions, unless its docstring says it is per-item (then the caller vmaps).

Distances are signed surface distances in metres: positive is the gap between two surfaces,
negative means the shapes penetrate. The robot's links are capsules (segment a-b plus radius);
obstacles are spheres, capsules, boxes and half-space planes. Cylinders are not a separate shape:
the env maps each cylinder to its enclosing capsule (same radius, same half-length, plus the two
hemispherical caps), which over-approximates the cylinder and so can only report a distance that is
smaller (more conservative) than the true one.

The paper's robot-obstacle distance d_o = min_i d_oi (eq. 8) measures only joint centres; here
d_o is taken over the link capsules instead, since links are what collide.
"""

import jax
import jax.numpy as jnp
from flax import struct

# Squared lengths below this (m^2) mark a segment as degenerate (a point).
_DEGENERATE_EPS = 1e-12
# Segments with sin^2(angle) below this are handled as parallel.
_PARALLEL_EPS = 1e-10


# ---------------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------------


def dot(x: jax.Array, y: jax.Array) -> jax.Array:
    """Dot product over the last axis, broadcasting leading axes."""
    return jnp.sum(x * y, axis=-1)


def safe_norm(x: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis, exactly 0 at 0 with a finite (zero) gradient there."""
    sq = dot(x, x)
    positive = sq > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def normalize(x: jax.Array) -> jax.Array:
    """Scales x to unit length over the last axis (a zero vector stays zero)."""
    norm = safe_norm(x)[..., None]
    return x / jnp.where(norm > 0.0, norm, 1.0)


# ---------------------------------------------------------------------------------------------
# Primitive distances
# ---------------------------------------------------------------------------------------------


def closest_points_segment_segment(
    p1: jax.Array, q1: jax.Array, p2: jax.Array, q2: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Closest points between segments p1-q1 and p2-q2 (Ericson, Real-Time Collision Det. 5.1.9).

    With d1 = q1 - p1, d2 = q2 - p2, r = p1 - p2, c1 = p1 + s d1, c2 = p2 + t d2:
    for non-parallel segments s = clamp(((p2 - p1) x d2) . n / |n|^2, 0, 1) with n = d1 x d2
    (the cross-product form of Ericson's (b f - c e) / (a e - b^2), which avoids cancellation for
    nearly parallel segments); then t = (d2 . (c1 - p2)) / |d2|^2, and if t leaves [0, 1] it is
    clamped and s recomputed as the projection of the clamped c2 onto segment 1. Parallel segments
    (sin^2 angle < 1e-10) start from s = 0; zero-length segments are points. All branches are
    `jnp.where` selections with guarded divisions, so no input produces NaN.

    Args:
        p1: Start of segment 1 (..., 3).
        q1: End of segment 1 (..., 3).
        p2: Start of segment 2 (..., 3).
        q2: End of segment 2 (..., 3). All four broadcast together.

    Returns:
        (c1, c2): the closest point on segment 1 and on segment 2, each (..., 3).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = dot(d1, d1), dot(d2, d2)
    b, c, f = dot(d1, d2), dot(d1, r), dot(d2, r)
    a_ok, e_ok = a > _DEGENERATE_EPS, e > _DEGENERATE_EPS
    a_safe, e_safe = jnp.where(a_ok, a, 1.0), jnp.where(e_ok, e, 1.0)

    n = jnp.cross(d1, d2)
    denom = dot(n, n)
    crossing = denom > _PARALLEL_EPS * a * e
    s_line = dot(jnp.cross(-r, d2), n) / jnp.where(crossing, denom, 1.0)
    s_gen = jnp.where(crossing, jnp.clip(s_line, 0.0, 1.0), 0.0)
    t_gen = (b * s_gen + f) / e_safe
    s_gen = jnp.where(
        t_gen < 0.0,
        jnp.clip(-c / a_safe, 0.0, 1.0),
        jnp.where(t_gen > 1.0, jnp.clip((b - c) / a_safe, 0.0, 1.0), s_gen),
    )
    t_gen = jnp.clip(t_gen, 0.0, 1.0)

    s = jnp.where(a_ok, jnp.where(e_ok, s_gen, jnp.clip(-c / a_safe, 0.0, 1.0)), 0.0)
    t = jnp.where(e_ok, jnp.where(a_ok, t_gen, jnp.clip(f / e_safe, 0.0, 1.0)), 0.0)
    return p1 + s[..., None] * d1, p2 + t[..., None] * d2


def _closest_point_on_segment(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """Projection of p onto segment a-b: a + clamp((p - a) . (b - a) / |b - a|^2, 0, 1) (b - a)."""
    ab = b - a
    len_sq = dot(ab, ab)
    ok = len_sq > _DEGENERATE_EPS
    s = jnp.where(ok, dot(p - a, ab) / jnp.where(ok, len_sq, 1.0), 0.0)
    return a + jnp.clip(s, 0.0, 1.0)[..., None] * ab


def point_segment_distance(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """Euclidean distance from point p to segment a-b: ||p - proj_[a,b](p)||.

    Args:
        p: Points (..., 3).
        a: Segment starts (..., 3).
        b: Segment ends (..., 3); a zero-length segment is the point a.

    Returns:
        Distances (...,) >= 0, metres.
    """
    return safe_norm(p - _closest_point_on_segment(p, a, b))


def capsule_sphere_distance(
    a: jax.Array, b: jax.Array, r_c: jax.Array, center: jax.Array, r_s: jax.Array
) -> jax.Array:
    """Signed distance capsule-sphere: dist(center, segment a-b) - r_c - r_s (exact).

    Args:
        a: Capsule axis starts (..., 3).
        b: Capsule axis ends (..., 3).
        r_c: Capsule radii (...,).
        center: Sphere centres (..., 3).
        r_s: Sphere radii (...,).

    Returns:
        Signed distances (...,), negative when penetrating.
    """
    return point_segment_distance(center, a, b) - r_c - r_s


def capsule_capsule_distance(
    a1: jax.Array, b1: jax.Array, r1: jax.Array, a2: jax.Array, b2: jax.Array, r2: jax.Array
) -> jax.Array:
    """Signed distance capsule-capsule: ||c1 - c2|| - r1 - r2 with c1, c2 the closest axis points.

    Exact: the surface gap of two capsules is the axis-segment distance minus both radii.

    Args:
        a1: Capsule 1 axis starts (..., 3).
        b1: Capsule 1 axis ends (..., 3).
        r1: Capsule 1 radii (...,).
        a2: Capsule 2 axis starts (..., 3).
        b2: Capsule 2 axis ends (..., 3).
        r2: Capsule 2 radii (...,).

    Returns:
        Signed distances (...,), negative when penetrating.
    """
    c1, c2 = closest_points_segment_segment(a1, b1, a2, b2)
    return safe_norm(c1 - c2) - r1 - r2


def box_sdf(p_local: jax.Array, half_sizes: jax.Array) -> jax.Array:
    """Signed distance from a point to an axis-aligned box centred at the origin.

    With q = |p| - h: sdf = ||max(q, 0)|| + min(max(q_x, q_y, q_z), 0), i.e. the Euclidean
    distance to the box outside and minus the distance to the nearest face inside.

    Args:
        p_local: Points in the box frame (..., 3).
        half_sizes: Box half extents h (..., 3), > 0.

    Returns:
        Signed distances (...,), negative inside the box.
    """
    q = jnp.abs(p_local) - half_sizes
    outside = safe_norm(jnp.maximum(q, 0.0))
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def _guarded_ratio(num: jax.Array, den: jax.Array) -> jax.Array:
    """The ratio num / den where den != 0, else 0 (no inf, no NaN)."""
    ok = den != 0.0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _penetration_candidates(a_l: jax.Array, d_l: jax.Array, h: jax.Array) -> jax.Array:
    """The kinks of g(s) = max_i (|p_i(s)| - h_i), p(s) = a_l + s d_l: 15 values of s (..., 15).

    g is the max of the six affine functions +-p_i(s) - h_i; its kinks are where two of them
    meet: p_i = 0 (3) and sigma_i p_i - h_i = sigma_j p_j - h_j for i < j and signs sigma (12).
    """
    zero_crossings = _guarded_ratio(-a_l, d_l)
    pairs = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for sigma_i in (1.0, -1.0):
            for sigma_j in (1.0, -1.0):
                num = h[..., i] - h[..., j] - sigma_i * a_l[..., i] + sigma_j * a_l[..., j]
                den = sigma_i * d_l[..., i] - sigma_j * d_l[..., j]
                pairs.append(_guarded_ratio(num, den))
    return jnp.concatenate([zero_crossings, jnp.stack(pairs, axis=-1)], axis=-1)


def _outside_minimizer(a_l: jax.Array, d_l: jax.Array, h: jax.Array) -> jax.Array:
    """The s in [0, 1] minimizing the squared distance D(s) from p(s) = a_l + s d_l to the box.

    D(s) = sum_i e_i(s)^2 with e_i = p_i - clip(p_i, -h_i, h_i) is convex and C^1, and its
    derivative D'(s) = 2 sum_i d_i e_i(s) is nondecreasing and linear between the six face
    crossings p_i(s) = +-h_i. So D' is evaluated at the crossings and at 0 and 1; its root lies
    between the last of them with D' <= 0 and the first with D' >= 0, where D' is linear, and is
    found there by linear interpolation (0 or 1 when D' keeps one sign).
    """

    def slope(s: jax.Array) -> jax.Array:
        p = a_l[..., None, :] + s[..., None] * d_l[..., None, :]
        excess = p - jnp.clip(p, -h[..., None, :], h[..., None, :])
        return jnp.sum(d_l[..., None, :] * excess, axis=-1)

    ends = jnp.zeros((*a_l.shape[:-1], 2), a_l.dtype).at[..., 1].set(1.0)
    crossings = jnp.concatenate(
        [_guarded_ratio(h - a_l, d_l), _guarded_ratio(-h - a_l, d_l)], axis=-1
    )
    t = jnp.concatenate([ends, jnp.clip(crossings, 0.0, 1.0)], axis=-1)
    slopes = slope(t)
    lo = jnp.max(jnp.where(slopes <= 0.0, t, 0.0), axis=-1)
    hi = jnp.min(jnp.where(slopes >= 0.0, t, 1.0), axis=-1)
    f = slope(jnp.stack([lo, hi], axis=-1))
    root = lo - f[..., 0] * _guarded_ratio(hi - lo, f[..., 1] - f[..., 0])
    return jnp.clip(root, jnp.minimum(lo, hi), jnp.maximum(lo, hi))


def capsule_box_distance(
    a: jax.Array,
    b: jax.Array,
    r: jax.Array,
    box_pos: jax.Array,
    box_rot: jax.Array,
    half_sizes: jax.Array,
) -> jax.Array:
    """Signed distance capsule-box: min_{s in [0,1]} f(s) - r, f(s) = box_sdf(a_l + s (b_l - a_l)).

    The axis is moved into the box frame, x_l = R^T (x - box_pos), and f is minimized in closed
    form: f is convex in s (the SDF of a convex set), so its minimum over [0, 1] is at s = 0, at
    s = 1, at the minimizer of the squared distance to the box (`_outside_minimizer`: the
    minimum when the axis misses the box) or, when the axis enters the box, where f equals
    max_i (|p_i| - h_i), piecewise affine, at one of its 15 kinks (`_penetration_candidates`).
    f is evaluated at these 18 values of s and the least is taken; no iteration.

    Error bound: every candidate value is f itself at some s in [0, 1], so the result is never
    below the true minimum (beyond the rounding of one box_sdf); in exact arithmetic the true
    minimizer is a candidate, and in float32 each candidate s is one guarded division, so at a
    kink the error is slope x rounding, a few float32 ulps of the box-frame coordinates
    (|a_l|, |b_l|, h): below 1e-6 m for a cell within 1 m of the box (measured: 6e-8 m at
    most over 400 random and axis-aligned segments, most of them penetrating, against float64
    brute force; the tests hold 1e-5 m), and at the outside minimizer, where f is flat,
    smaller still. Outside the box the result is the exact surface distance; when the
    axis enters the box it is (minus the deepest axis point's distance to the nearest face) - r,
    a penetration measure. The candidates s are held fixed under differentiation
    (`stop_gradient`), so the gradient is that of box_sdf at the minimizing s (Danskin's
    theorem), finite everywhere box_sdf's is.

    Args:
        a: Capsule axis starts (..., 3), world frame.
        b: Capsule axis ends (..., 3), world frame.
        r: Capsule radii (...,).
        box_pos: Box centres (..., 3), world frame.
        box_rot: World-from-box rotations (..., 3, 3), columns are the box axes (MuJoCo's
            geom_xmat reshaped to 3x3).
        half_sizes: Box half extents (..., 3).

    Returns:
        Signed distances (...,), negative when penetrating.
    """
    rot_t = jnp.swapaxes(box_rot, -1, -2)
    a_l = jnp.matmul(rot_t, (a - box_pos)[..., None])[..., 0]
    b_l = jnp.matmul(rot_t, (b - box_pos)[..., None])[..., 0]
    shape = jnp.broadcast_shapes(a_l.shape, b_l.shape, half_sizes.shape)
    a_l, b_l, h = (jnp.broadcast_to(x, shape) for x in (a_l, b_l, half_sizes))
    d_l = b_l - a_l

    fixed = jax.lax.stop_gradient((a_l, d_l, h))
    ends = jnp.zeros((*shape[:-1], 2), a_l.dtype).at[..., 1].set(1.0)
    s = jnp.concatenate(
        [ends, _outside_minimizer(*fixed)[..., None], _penetration_candidates(*fixed)], axis=-1
    )
    s = jax.lax.stop_gradient(jnp.clip(s, 0.0, 1.0))
    f = box_sdf(a_l[..., None, :] + s[..., None] * d_l[..., None, :], h[..., None, :])
    return jnp.min(f, axis=-1) - r


def capsule_plane_distance(
    a: jax.Array, b: jax.Array, r: jax.Array, point: jax.Array, normal: jax.Array
) -> jax.Array:
    """Signed distance capsule-plane: min(n . (a - point), n . (b - point)) - r, n = unit normal.

    The plane bounds a solid half-space: everything on the side opposite to `normal` is solid,
    so a capsule below the plane gets a negative distance (exact, since the distance to a
    half-space is affine along the axis and its minimum is at an endpoint).

    Args:
        a: Capsule axis starts (..., 3).
        b: Capsule axis ends (..., 3).
        r: Capsule radii (...,).
        point: A point on each plane (..., 3).
        normal: Plane normals (..., 3), pointing out of the solid; need not be unit length.

    Returns:
        Signed distances (...,), negative when penetrating.
    """
    n = normalize(normal)
    return jnp.minimum(dot(a - point, n), dot(b - point, n)) - r


# ---------------------------------------------------------------------------------------------
# Aggregates over fixed-shape sets of capsules and obstacles
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class Capsules:
    """A set of L capsules, e.g. the robot's links in world coordinates.

    Attributes:
        a: Axis start points (L, 3), metres.
        b: Axis end points (L, 3), metres (equal to `a` for a sphere).
        radius: Radii (L,), metres.
    """

    a: jax.Array
    b: jax.Array
    radius: jax.Array


@struct.dataclass
class Obstacles:
    """Static obstacles of a scene, grouped by shape, in world coordinates (metres).

    Any group may have count 0 (leading dimension 0); shapes are fixed per scene.

    Attributes:
        sphere_pos: Sphere centres (Ns, 3).
        sphere_radius: Sphere radii (Ns,).
        capsule_a: Capsule axis starts (Nc, 3) (cylinders enter as their enclosing capsule).
        capsule_b: Capsule axis ends (Nc, 3).
        capsule_radius: Capsule radii (Nc,).
        box_pos: Box centres (Nb, 3).
        box_rot: World-from-box rotations (Nb, 3, 3); columns are the box axes.
        box_half: Box half extents (Nb, 3).
        plane_point: A point on each plane (Np, 3).
        plane_normal: Plane normals (Np, 3), pointing out of the solid half-space.
    """

    sphere_pos: jax.Array
    sphere_radius: jax.Array
    capsule_a: jax.Array
    capsule_b: jax.Array
    capsule_radius: jax.Array
    box_pos: jax.Array
    box_rot: jax.Array
    box_half: jax.Array
    plane_point: jax.Array
    plane_normal: jax.Array

    @classmethod
    def empty(cls) -> "Obstacles":
        """Obstacles with every group of count 0 (float32).

        Returns:
            An `Obstacles` whose arrays all have leading dimension 0; use `.replace(...)` to fill
            in the groups a scene has.
        """
        vec = jnp.zeros((0, 3), jnp.float32)
        scalar = jnp.zeros((0,), jnp.float32)
        return cls(
            sphere_pos=vec,
            sphere_radius=scalar,
            capsule_a=vec,
            capsule_b=vec,
            capsule_radius=scalar,
            box_pos=vec,
            box_rot=jnp.zeros((0, 3, 3), jnp.float32),
            box_half=vec,
            plane_point=vec,
            plane_normal=vec,
        )


def _row_min(d: jax.Array) -> jax.Array:
    """Minimum over the last axis, +inf for a zero-length axis."""
    return jnp.min(d, axis=-1, initial=jnp.inf)


def capsules_obstacles_distances(
    caps: Capsules, obs: Obstacles, plane_mask: jax.Array | None = None
) -> jax.Array:
    """Per-capsule minimum signed distance to any obstacle: d_l = min_j dist(capsule_l, obstacle_j).

    All (L x N) pairs of each shape group are evaluated at once by broadcasting; per-item (one
    capsule set, one obstacle set): vmap for batches of environments.

    Args:
        caps: L capsules.
        obs: The obstacles; any group may be empty.
        plane_mask: Optional (L,) bool; capsules where it is False are not checked against planes
            (e.g. the base link, which stands on the floor). Default: all capsules are checked.

    Returns:
        (L,) signed distances in metres; +inf for a capsule with no obstacle to check.
    """
    a, b, r = caps.a[:, None, :], caps.b[:, None, :], caps.radius[:, None]
    d_sphere = capsule_sphere_distance(a, b, r, obs.sphere_pos[None], obs.sphere_radius[None])
    d_capsule = capsule_capsule_distance(
        a, b, r, obs.capsule_a[None], obs.capsule_b[None], obs.capsule_radius[None]
    )
    d_box = capsule_box_distance(a, b, r, obs.box_pos[None], obs.box_rot[None], obs.box_half[None])
    d_plane = capsule_plane_distance(a, b, r, obs.plane_point[None], obs.plane_normal[None])
    if plane_mask is not None:
        d_plane = jnp.where(plane_mask[:, None], d_plane, jnp.inf)
    # Only the groups the scene has: an empty one's +inf would be a constant that XLA folds at
    # compile time, broadcast over every batch dimension (seconds for 10,000 shielded episodes).
    present = [_row_min(d) for d in (d_sphere, d_capsule, d_box, d_plane) if d.shape[-1] > 0]
    if not present:
        return jnp.full(caps.radius.shape, jnp.inf, caps.radius.dtype)
    return jnp.min(jnp.stack(present, axis=0), axis=0)


def min_obstacle_distance(
    caps: Capsules, obs: Obstacles, plane_mask: jax.Array | None = None
) -> jax.Array:
    """Robot-obstacle distance d_o = min over capsules and obstacles of the signed distance.

    The paper's d_o = min_i d_oi (eq. 8) uses joint centres; this uses the link capsules.

    Args:
        caps: L capsules (the robot's links).
        obs: The obstacles; any group may be empty.
        plane_mask: Optional (L,) bool of capsules checked against planes (default all).

    Returns:
        Scalar d_o in metres; +inf when there is nothing to check.
    """
    return jnp.min(capsules_obstacles_distances(caps, obs, plane_mask), initial=jnp.inf)


def capsule_pair_distances(caps: Capsules, pairs: jax.Array) -> jax.Array:
    """Signed capsule-capsule distance of each listed pair.

    Args:
        caps: L capsules (the robot's links).
        pairs: (P, 2) integer indices into `caps`; P may be 0.

    Returns:
        (P,) distances in metres.
    """
    i, j = pairs[:, 0], pairs[:, 1]
    return capsule_capsule_distance(
        caps.a[i], caps.b[i], caps.radius[i], caps.a[j], caps.b[j], caps.radius[j]
    )


def self_collision_distance(caps: Capsules, pairs: jax.Array) -> jax.Array:
    """Minimum signed capsule-capsule distance over the listed pairs (robot self-collision).

    Args:
        caps: L capsules (the robot's links).
        pairs: (P, 2) integer indices into `caps` (normally non-adjacent links); P may be 0.

    Returns:
        Scalar minimum distance in metres; +inf when P == 0.
    """
    return jnp.min(capsule_pair_distances(caps, pairs), initial=jnp.inf)
