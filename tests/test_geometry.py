"""Tests for td3x.sim.rotations (quaternions against scipy) and td3x.sim.geometry (distances
against float64 brute force)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from td3x.sim import geometry as g
from td3x.sim import rotations

# Distances: float32 results vs float64 references (metres).
DIST_TOL = 1e-5
# Coarse samples, then fine samples around the best coarse one (the references are convex in s).
COARSE, FINE = 2001, 2001


# ---------------------------------------------------------------------------------------------
# float64 numpy references
# ---------------------------------------------------------------------------------------------


def f32(x) -> np.ndarray:
    """Round to float32 and back so that jax and the reference see identical inputs."""
    return np.asarray(x, np.float32).astype(np.float64)


def np_point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact point-segment distance, p (..., 3) against one segment a-b."""
    ab = b - a
    len_sq = ab @ ab
    s = np.zeros(p.shape[:-1]) if len_sq == 0.0 else np.clip((p - a) @ ab / len_sq, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def np_box_sdf(p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Box SDF written differently from the jnp one: clamp-projection outside, face gap inside."""
    outside = np.linalg.norm(p - np.clip(p, -h, h), axis=-1)
    inside = np.all(np.abs(p) <= h, axis=-1)
    return np.where(inside, -np.min(h - np.abs(p), axis=-1), outside)


def min_along_segment(fn, a: np.ndarray, b: np.ndarray) -> float:
    """min over s in [0, 1] of fn(a + s (b - a)) for fn convex in s: dense samples, then refine."""
    s = np.linspace(0.0, 1.0, COARSE)
    i = int(np.argmin(fn(a + s[:, None] * (b - a))))
    s_fine = np.linspace(s[max(i - 1, 0)], s[min(i + 1, COARSE - 1)], FINE)
    return float(np.min(fn(a + s_fine[:, None] * (b - a))))


def segment_pairs(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Segment pairs (p1, q1, p2, q2), each (N, 3): general, parallel, collinear, near-parallel,
    crossing and degenerate configurations."""
    rows = []
    for _ in range(60):  # general position
        rows.append(rng.uniform(-0.5, 0.5, (4, 3)))
    for k in (1.0, -0.5, 2.0, -1.0):  # parallel and anti-parallel, offset sideways and along
        for _ in range(8):
            p1, d1, off = rng.uniform(-0.5, 0.5, (3, 3))
            rows.append(np.stack([p1, p1 + d1, p1 + off, p1 + off + k * d1]))
    for _ in range(8):  # collinear, overlapping or not
        p1, d1 = rng.uniform(-0.5, 0.5, (2, 3))
        t0 = rng.uniform(-1.5, 1.5)
        rows.append(np.stack([p1, p1 + d1, p1 + t0 * d1, p1 + (t0 + 0.7) * d1]))
    for angle in (1e-5, 1e-4, 1e-3, 1e-2):  # nearly parallel
        for _ in range(6):
            p1, d1, off = rng.uniform(-0.5, 0.5, (3, 3))
            axis = np.cross(d1, rng.normal(size=3))
            d2 = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).apply(d1)
            rows.append(np.stack([p1, p1 + d1, p1 + 0.1 * off, p1 + 0.1 * off + d2]))
    for _ in range(10):  # crossing: segment 2 passes through an interior point of segment 1
        p1, d1, u = rng.uniform(-0.5, 0.5, (3, 3))
        c = p1 + rng.uniform(0.1, 0.9) * d1
        rows.append(np.stack([p1, p1 + d1, c - u, c + 0.5 * u]))
    for _ in range(6):  # degenerate: segment 1, segment 2 or both of zero length
        p1, q1, p2, q2 = rng.uniform(-0.5, 0.5, (4, 3))
        rows.append(np.stack([p1, p1, p2, q2]))
        rows.append(np.stack([p1, q1, p2, p2]))
        rows.append(np.stack([p1, p1, p2, p2]))
    arr = f32(np.stack(rows))
    return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]


def rotation_from_xyzw(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q, np.float64))


# ---------------------------------------------------------------------------------------------
# Quaternions
# ---------------------------------------------------------------------------------------------


def test_quat_reorder_and_conjugate_hand_values():
    wxyz = jnp.array([[1.0, 2.0, 3.0, 4.0]])
    xyzw = jax.jit(rotations.quat_wxyz_to_xyzw)(wxyz)
    np.testing.assert_array_equal(xyzw, [[2.0, 3.0, 4.0, 1.0]])
    np.testing.assert_array_equal(jax.jit(rotations.quat_xyzw_to_wxyz)(xyzw), wxyz)
    conj = jax.jit(rotations.quat_conjugate_xyzw)(jnp.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(conj, [-1.0, -2.0, -3.0, 4.0])


def test_quat_mul_hand_values_and_scipy():
    mul = jax.jit(rotations.quat_mul_xyzw)
    i, j, k = jnp.eye(4)[0], jnp.eye(4)[1], jnp.eye(4)[2]
    np.testing.assert_allclose(mul(i, j), k)  # i j = k
    np.testing.assert_allclose(mul(j, i), -k)  # j i = -k
    np.testing.assert_allclose(mul(i, i), [0.0, 0.0, 0.0, -1.0])  # i^2 = -1
    ra, rb = Rotation.random(200, random_state=1), Rotation.random(200, random_state=2)
    ours = np.asarray(mul(jnp.asarray(ra.as_quat(), jnp.float32), jnp.asarray(rb.as_quat())))
    ref = (ra * rb).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(ours * ref, axis=-1)), 1.0, atol=1e-6)


def test_wxyz_rotation_helpers_hand_values_and_scipy():
    quarter_z = rotations.axis_angle_to_quat_wxyz(jnp.array([0.0, 0.0, 1.0]), jnp.pi / 2)
    c = np.sqrt(0.5)
    np.testing.assert_allclose(quarter_z, [c, 0.0, 0.0, c], atol=1e-7)
    # 90 degrees about z takes x to y; the matrix's columns are the images of the axes.
    np.testing.assert_allclose(
        rotations.quat_rotate_wxyz(jnp.array([1.0, 0.0, 0.0]), quarter_z), [0, 1, 0], atol=1e-6
    )
    np.testing.assert_allclose(
        rotations.quat_wxyz_to_mat(quarter_z), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6
    )
    # Two quarter turns make a half turn, (0, 0, 0, 1) in (w, x, y, z).
    np.testing.assert_allclose(
        rotations.quat_mul_wxyz(quarter_z, quarter_z), [0, 0, 0, 1], atol=1e-6
    )
    ra, rb = Rotation.random(100, random_state=4), Rotation.random(100, random_state=5)
    qa, qb = (jnp.asarray(np.roll(r.as_quat(), 1, axis=-1), jnp.float32) for r in (ra, rb))
    vec = jnp.asarray(np.random.default_rng(6).normal(size=(100, 3)), jnp.float32)
    np.testing.assert_allclose(
        rotations.quat_rotate_wxyz(vec, qa), ra.apply(np.asarray(vec)), atol=1e-5
    )
    np.testing.assert_allclose(rotations.quat_wxyz_to_mat(qa), ra.as_matrix(), atol=1e-6)
    product = np.roll(np.asarray(rotations.quat_mul_wxyz(qa, qb)), -1, axis=-1)
    np.testing.assert_allclose(np.abs(np.sum(product * (ra * rb).as_quat(), -1)), 1.0, atol=1e-6)


def edge_rotations() -> Rotation:
    diag = np.ones(3) / np.sqrt(3.0)
    rotvecs = [
        np.zeros(3),
        [np.pi, 0.0, 0.0],
        [0.0, np.pi, 0.0],
        [0.0, 0.0, np.pi],
        np.pi * diag,
        np.pi * np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0),
        (np.pi - 1e-4) * diag,
        [1e-6, 0.0, 0.0],
        [np.pi / 2, 0.0, 0.0],
    ]
    return Rotation.from_rotvec(rotvecs)


def test_mat_to_quat_matches_scipy_including_180_degrees():
    rots = Rotation.concatenate([edge_rotations(), Rotation.random(500, random_state=3)])
    q_wxyz = np.asarray(
        jax.jit(rotations.mat_to_quat_wxyz)(jnp.asarray(rots.as_matrix(), jnp.float32))
    )
    assert np.all(np.isfinite(q_wxyz))
    assert np.all(q_wxyz[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q_wxyz, axis=-1), 1.0, atol=1e-6)
    q_xyzw = np.concatenate([q_wxyz[:, 1:], q_wxyz[:, :1]], axis=-1)
    # q and -q are the same rotation: compare |<q, q_ref>| = 1.
    np.testing.assert_allclose(np.abs(np.sum(q_xyzw * rots.as_quat(), axis=-1)), 1.0, atol=1e-6)
    np.testing.assert_allclose(q_wxyz[0], [1.0, 0.0, 0.0, 0.0], atol=1e-7)  # identity
    np.testing.assert_allclose(np.abs(q_wxyz[1]), [0.0, 1.0, 0.0, 0.0], atol=1e-7)  # pi about x


def test_orientation_error_matches_scipy_on_random_pairs():
    r_t, r_g = Rotation.random(500, random_state=4), Rotation.random(500, random_state=5)
    theta = jax.jit(rotations.orientation_error)(
        jnp.asarray(r_t.as_quat(), jnp.float32), jnp.asarray(r_g.as_quat(), jnp.float32)
    )
    ref = (r_t.inv() * r_g).magnitude()
    np.testing.assert_allclose(theta, ref, atol=2e-6)
    assert np.all((np.asarray(theta) >= 0.0) & (np.asarray(theta) <= np.pi))


def test_orientation_error_hand_values():
    err = jax.jit(rotations.orientation_error)
    q = jnp.asarray(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_quat(), jnp.float32)
    ident = jnp.array([0.0, 0.0, 0.0, 1.0])
    z90 = jnp.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    x180 = jnp.array([1.0, 0.0, 0.0, 0.0])
    assert float(err(q, q)) < 1e-6  # identical
    np.testing.assert_allclose(err(ident, z90), np.pi / 2, atol=1e-6)  # 90 deg about z
    assert float(err(q, -q)) < 1e-6  # double cover
    np.testing.assert_allclose(err(ident, x180), np.pi, atol=1e-6)  # 180 deg
    np.testing.assert_allclose(err(2.0 * q, 0.5 * z90), err(q, z90), atol=1e-6)  # not unit
    rounded = err(jnp.array([0.0, 0.0, 0.0, 1.0 + 1e-7]), ident)  # |w| rounded above 1
    assert np.isfinite(float(rounded)) and float(rounded) < 1e-6


def test_rotation_vector_hand_values_and_scipy():
    vec = jax.jit(rotations.rotation_vector)
    ident = jnp.array([0.0, 0.0, 0.0, 1.0])
    z90 = jnp.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(vec(ident, z90), [0.0, 0.0, np.pi / 2], atol=1e-6)  # 90 deg about z
    np.testing.assert_allclose(vec(z90, ident), [0.0, 0.0, -np.pi / 2], atol=1e-6)  # and back
    np.testing.assert_allclose(vec(ident, -z90), [0.0, 0.0, np.pi / 2], atol=1e-6)  # double cover
    np.testing.assert_allclose(vec(z90, z90), [0.0, 0.0, 0.0], atol=1e-7)
    r_t, r_g = Rotation.random(200, random_state=7), Rotation.random(200, random_state=8)
    v = vec(jnp.asarray(r_t.as_quat(), jnp.float32), jnp.asarray(r_g.as_quat(), jnp.float32))
    np.testing.assert_allclose(v, (r_g * r_t.inv()).as_rotvec(), atol=3e-5)  # world frame
    theta = rotations.orientation_error(jnp.asarray(r_t.as_quat()), jnp.asarray(r_g.as_quat()))
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), theta, atol=3e-5)


def test_orientation_error_small_angle_float32():
    rng = np.random.default_rng(6)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    r_t = Rotation.random(300, random_state=7)
    for angle in (0.01, 1e-3):
        r_g = r_t * Rotation.from_rotvec(angle * axes)
        theta = jax.jit(rotations.orientation_error)(
            jnp.asarray(r_t.as_quat(), jnp.float32), jnp.asarray(r_g.as_quat(), jnp.float32)
        )
        np.testing.assert_allclose(theta, angle, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Primitive distances
# ---------------------------------------------------------------------------------------------


def test_closest_points_and_capsule_capsule_against_brute_force():
    rng = np.random.default_rng(10)
    p1, q1, p2, q2 = segment_pairs(rng)
    radii = f32(rng.uniform(0.02, 0.3, (2, len(p1))))
    c1, c2 = jax.jit(g.closest_points_segment_segment)(p1, q1, p2, q2)
    dist = jax.jit(g.capsule_capsule_distance)(p1, q1, radii[0], p2, q2, radii[1])
    c1, c2, dist = np.asarray(c1, np.float64), np.asarray(c2, np.float64), np.asarray(dist)
    assert np.all(np.isfinite(c1)) and np.all(np.isfinite(c2))
    for n in range(len(p1)):
        ref = min_along_segment(lambda x, n=n: np_point_segment(x, p2[n], q2[n]), p1[n], q1[n])
        assert np_point_segment(c1[n], p1[n], q1[n]) < 1e-6  # c1 on segment 1
        assert np_point_segment(c2[n], p2[n], q2[n]) < 1e-6  # c2 on segment 2
        assert abs(np.linalg.norm(c1[n] - c2[n]) - ref) < DIST_TOL, n
        assert abs(dist[n] - (ref - radii[0, n] - radii[1, n])) < DIST_TOL, n
    assert np.sum(dist < 0.0) > 10  # penetrating capsules are covered


def test_closest_points_hand_values():
    cp = jax.jit(g.closest_points_segment_segment)
    # Skew perpendicular segments: x axis at z = 0 and y axis at z = 1.
    c1, c2 = cp(
        jnp.array([-1.0, 0.0, 0.0]),
        jnp.array([1.0, 0.0, 0.0]),
        jnp.array([0.0, -1.0, 1.0]),
        jnp.array([0.0, 1.0, 1.0]),
    )
    np.testing.assert_allclose(c1, [0.0, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(c2, [0.0, 0.0, 1.0], atol=1e-7)
    # Parallel, overlapping: distance is the line gap 0.5.
    c1, c2 = cp(
        jnp.array([0.0, 0.0, 0.0]),
        jnp.array([1.0, 0.0, 0.0]),
        jnp.array([0.5, 0.5, 0.0]),
        jnp.array([2.0, 0.5, 0.0]),
    )
    np.testing.assert_allclose(np.linalg.norm(c1 - c2), 0.5, atol=1e-7)
    # Both degenerate: the two points themselves.
    c1, c2 = cp(jnp.ones(3), jnp.ones(3), jnp.zeros(3), jnp.zeros(3))
    np.testing.assert_allclose(c1, np.ones(3))
    np.testing.assert_allclose(c2, np.zeros(3))


def test_point_segment_and_capsule_sphere_against_brute_force():
    rng = np.random.default_rng(11)
    n = 120
    p, a, b = (f32(rng.uniform(-0.5, 0.5, (n, 3))) for _ in range(3))
    b[:10] = a[:10]  # zero-length segments
    p[10:20] = a[10:20] + 0.3 * (b[10:20] - a[10:20])  # points on the segment
    r_c, r_s = f32(rng.uniform(0.02, 0.3, n)), f32(rng.uniform(0.02, 0.3, n))
    d_ps = np.asarray(jax.jit(g.point_segment_distance)(p, a, b))
    d_cs = np.asarray(jax.jit(g.capsule_sphere_distance)(a, b, r_c, p, r_s))
    for i in range(n):
        ref = min_along_segment(lambda x, i=i: np.linalg.norm(x - p[i], axis=-1), a[i], b[i])
        assert abs(d_ps[i] - ref) < DIST_TOL, i
        assert abs(d_cs[i] - (ref - r_c[i] - r_s[i])) < DIST_TOL, i
    np.testing.assert_allclose(d_ps[10:20], 0.0, atol=1e-6)
    assert np.sum(d_cs < 0.0) > 10


def test_box_sdf_hand_values_and_reference():
    h = jnp.array([1.0, 2.0, 3.0])
    points = jnp.array(
        [
            [0.0, 0.0, 0.0],  # centre: -min(h)
            [0.5, 0.0, 0.0],  # inside, nearest face x
            [0.0, 1.9, 0.0],  # inside, nearest face y
            [2.0, 0.0, 0.0],  # outside a face
            [2.0, 3.0, 0.0],  # outside an edge
            [-2.0, 3.0, -4.0],  # outside a corner
            [1.0, 0.0, 0.0],  # on the surface
        ]
    )
    expected = [-1.0, -0.5, -0.1, 1.0, np.sqrt(2.0), np.sqrt(3.0), 0.0]
    sdf = jax.jit(g.box_sdf)
    np.testing.assert_allclose(sdf(points, h), expected, atol=1e-6)
    rng = np.random.default_rng(12)
    p, half = f32(rng.uniform(-1.0, 1.0, (500, 3))), f32(rng.uniform(0.05, 0.6, (500, 3)))
    np.testing.assert_allclose(sdf(p, half), np_box_sdf(p, half), atol=1e-6)


def random_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    pos = f32(rng.uniform(-0.3, 0.3, (n, 3)))
    rot = f32(Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix())
    half = f32(rng.uniform(0.05, 0.4, (n, 3)))
    return pos, rot, half


def test_capsule_box_against_brute_force():
    rng = np.random.default_rng(13)
    n = 150
    pos, rot, half = random_boxes(rng, n)
    a, b = f32(rng.uniform(-0.7, 0.7, (n, 3))), f32(rng.uniform(-0.7, 0.7, (n, 3)))
    b[:10] = a[:10]  # zero-length capsules (spheres)
    # Segments through the box centre, endpoints well outside.
    u = rng.normal(size=(20, 3))
    a[10:30], b[10:30] = f32(pos[10:30] - 1.5 * u), f32(pos[10:30] + 1.2 * u)
    r = f32(rng.uniform(0.02, 0.2, n))
    dist = np.asarray(jax.jit(g.capsule_box_distance)(a, b, r, pos, rot, half))
    for i in range(n):
        a_l, b_l = (a[i] - pos[i]) @ rot[i], (b[i] - pos[i]) @ rot[i]  # R^T (x - pos)
        ref = min_along_segment(lambda x, i=i: np_box_sdf(x, half[i]), a_l, b_l) - r[i]
        assert abs(dist[i] - ref) < DIST_TOL, i
    np.testing.assert_allclose(dist[10:30], -np.min(half[10:30], axis=-1) - r[10:30], atol=1e-5)
    assert np.sum(dist > 0.0) > 20 and np.sum(dist < 0.0) > 20


def test_capsule_box_penetration_and_axis_aligned_against_brute_force():
    # Penetrating segments (one or both ends inside), segments inside a face's slab, axis-aligned
    # ones in the box frame (zero direction components: guarded divisions), corner grazes.
    rng = np.random.default_rng(15)
    n = 160
    pos, rot, half = random_boxes(rng, n)
    a_l = f32(rng.uniform(-1.0, 1.0, (n, 3)) * half * 1.3)
    b_l = f32(rng.uniform(-1.0, 1.0, (n, 3)) * half * 1.3)
    b_l[:40, 1:] = a_l[:40, 1:]  # along the box's x axis
    b_l[40:60, :2] = a_l[40:60, :2]  # along its z axis
    b_l[60:80] = f32(2.5 * b_l[60:80] - 1.5 * a_l[60:80])  # long, mostly through the box
    corner = half[80:100] * np.sign(rng.normal(size=(20, 3)))
    a_l[80:100] = f32(corner + rng.normal(size=(20, 3)) * 0.02)
    a = f32(np.einsum("nij,nj->ni", rot, a_l) + pos)  # world = R x_l + pos
    b = f32(np.einsum("nij,nj->ni", rot, b_l) + pos)
    r = f32(rng.uniform(0.0, 0.1, n))
    dist = np.asarray(jax.jit(g.capsule_box_distance)(a, b, r, pos, rot, half))
    for i in range(n):
        local_a, local_b = (a[i] - pos[i]) @ rot[i], (b[i] - pos[i]) @ rot[i]
        ref = min_along_segment(lambda x, i=i: np_box_sdf(x, half[i]), local_a, local_b) - r[i]
        assert abs(dist[i] - ref) < DIST_TOL, (i, dist[i], ref)
    assert np.sum(dist + r < 0.0) > 60


def test_capsule_box_gradient_finite_inside_at_contact_and_for_spheres():
    grad = jax.jit(jax.grad(g.capsule_box_distance, argnums=(0, 1, 3, 4, 5)))
    h, pos, rot, r = jnp.array([0.3, 0.2, 0.1]), jnp.zeros(3), jnp.eye(3), jnp.array(0.05)
    cases = (
        (jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0])),  # through the centre
        (jnp.array([0.0, 0.0, 0.1]), jnp.array([0.2, 0.0, 0.1])),  # lying on the top face
        (jnp.array([0.3, 0.2, 0.1]), jnp.array([0.3, 0.2, 0.1])),  # a sphere at a corner
        (jnp.zeros(3), jnp.zeros(3)),  # a sphere at the centre
        (jnp.array([0.5, 0.5, 0.5]), jnp.array([0.6, 0.7, 0.5])),  # outside, off a corner
    )
    for a, b in cases:
        for leaf in jax.tree.leaves(grad(a, b, r, pos, rot, h)):
            assert np.all(np.isfinite(leaf)), (a, b)
    # Outside, the gradient is the unit direction from the nearest box point (Danskin).
    d_a, d_b, *_ = grad(jnp.array([0.5, 0.0, 0.0]), jnp.array([0.5, 0.0, 0.0]), r, pos, rot, h)
    np.testing.assert_allclose(d_a + d_b, [1.0, 0.0, 0.0], atol=1e-6)


def test_capsule_box_hand_values():
    dist = jax.jit(g.capsule_box_distance)
    h, pos, rot = jnp.array([0.3, 0.2, 0.1]), jnp.zeros(3), jnp.eye(3)
    r = jnp.array(0.05)
    through = dist(jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0]), r, pos, rot, h)
    np.testing.assert_allclose(through, -0.1 - 0.05, atol=1e-6)
    above = dist(jnp.array([-1.0, 0.0, 0.5]), jnp.array([1.0, 0.0, 0.5]), r, pos, rot, h)
    np.testing.assert_allclose(above, 0.4 - 0.05, atol=1e-6)  # parallel to the top face
    # A box rotated 90 deg about z: its x half size 0.3 now lies along world y.
    rot_z = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    side = dist(jnp.array([0.0, 1.0, -1.0]), jnp.array([0.0, 1.0, 1.0]), r, pos, rot_z, h)
    np.testing.assert_allclose(side, 1.0 - 0.3 - 0.05, atol=1e-6)


def test_capsule_plane_against_brute_force_and_hand_value():
    rng = np.random.default_rng(14)
    n = 100
    a, b, point = (f32(rng.uniform(-0.5, 0.5, (n, 3))) for _ in range(3))
    normal = f32(rng.normal(size=(n, 3)))  # not unit length on purpose
    r = f32(rng.uniform(0.02, 0.2, n))
    dist = np.asarray(jax.jit(g.capsule_plane_distance)(a, b, r, point, normal))
    unit = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    for i in range(n):
        ref = min_along_segment(lambda x, i=i: (x - point[i]) @ unit[i], a[i], b[i]) - r[i]
        assert abs(dist[i] - ref) < DIST_TOL, i
    floor = jax.jit(g.capsule_plane_distance)(
        jnp.array([0.0, 0.0, 0.3]),
        jnp.array([1.0, 0.0, -0.1]),
        jnp.array(0.05),
        jnp.zeros(3),
        jnp.array([0.0, 0.0, 2.0]),
    )
    np.testing.assert_allclose(floor, -0.15, atol=1e-6)


def test_gradients_are_finite_at_contact_and_identity():
    grad_cc = jax.jit(jax.grad(g.capsule_capsule_distance))
    zero = jnp.zeros(3)
    x_axis, y_axis = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0])
    crossing = grad_cc(-x_axis, x_axis, 0.1, -y_axis, y_axis, 0.1)  # segments intersect
    assert np.all(np.isfinite(crossing))
    assert np.all(np.isfinite(jax.jit(jax.grad(g.point_segment_distance))(zero, zero, zero)))
    q = jnp.array([0.0, 0.0, 0.0, 1.0])
    assert np.all(np.isfinite(jax.jit(jax.grad(rotations.orientation_error))(q, q)))


# ---------------------------------------------------------------------------------------------
# Aggregates
# ---------------------------------------------------------------------------------------------


def make_capsules(rng: np.random.Generator, n_links: int = 4) -> g.Capsules:
    pts = f32(rng.uniform(-0.5, 0.5, (n_links + 1, 3)))
    return g.Capsules(
        a=jnp.asarray(pts[:-1], jnp.float32),
        b=jnp.asarray(pts[1:], jnp.float32),
        radius=jnp.asarray(rng.uniform(0.03, 0.08, n_links), jnp.float32),
    )


def make_obstacles(rng: np.random.Generator) -> g.Obstacles:
    pos, rot, half = random_boxes(rng, 2)
    return g.Obstacles.empty().replace(
        sphere_pos=jnp.asarray(rng.uniform(-0.5, 0.5, (2, 3)), jnp.float32),
        sphere_radius=jnp.asarray([0.1, 0.05], jnp.float32),
        capsule_a=jnp.asarray(rng.uniform(-0.5, 0.5, (1, 3)), jnp.float32),
        capsule_b=jnp.asarray(rng.uniform(-0.5, 0.5, (1, 3)), jnp.float32),
        capsule_radius=jnp.asarray([0.04], jnp.float32),
        box_pos=jnp.asarray(pos, jnp.float32),
        box_rot=jnp.asarray(rot, jnp.float32),
        box_half=jnp.asarray(half, jnp.float32),
        plane_point=jnp.asarray([[0.0, 0.0, -0.6]], jnp.float32),
        plane_normal=jnp.asarray([[0.0, 0.0, 1.0]], jnp.float32),
    )


def loop_distances(caps: g.Capsules, obs: g.Obstacles, plane_mask=None) -> np.ndarray:
    """Per-capsule minimum by a Python loop over every (capsule, obstacle) pair."""
    sphere, capsule = jax.jit(g.capsule_sphere_distance), jax.jit(g.capsule_capsule_distance)
    box, plane = jax.jit(g.capsule_box_distance), jax.jit(g.capsule_plane_distance)
    out = []
    for k in range(caps.a.shape[0]):
        a, b, r = caps.a[k], caps.b[k], caps.radius[k]
        d = [np.inf]
        for c, r_s in zip(obs.sphere_pos, obs.sphere_radius, strict=True):
            d.append(sphere(a, b, r, c, r_s))
        for a2, b2, r2 in zip(obs.capsule_a, obs.capsule_b, obs.capsule_radius, strict=True):
            d.append(capsule(a, b, r, a2, b2, r2))
        for p, rot, h in zip(obs.box_pos, obs.box_rot, obs.box_half, strict=True):
            d.append(box(a, b, r, p, rot, h))
        if plane_mask is None or plane_mask[k]:
            for p, n in zip(obs.plane_point, obs.plane_normal, strict=True):
                d.append(plane(a, b, r, p, n))
        out.append(min(float(x) for x in d))
    return np.array(out)


def test_capsules_obstacles_distances_equal_pairwise_loop():
    rng = np.random.default_rng(20)
    caps, obs = make_capsules(rng), make_obstacles(rng)
    per_capsule = jax.jit(g.capsules_obstacles_distances)(caps, obs)
    np.testing.assert_allclose(per_capsule, loop_distances(caps, obs), atol=1e-6)
    d_o = jax.jit(g.min_obstacle_distance)(caps, obs)
    np.testing.assert_allclose(d_o, np.min(loop_distances(caps, obs)), atol=1e-6)
    mask = jnp.array([False, True, True, False])
    masked = jax.jit(g.capsules_obstacles_distances)(caps, obs, mask)
    np.testing.assert_allclose(masked, loop_distances(caps, obs, np.asarray(mask)), atol=1e-6)


def test_empty_obstacles_give_inf():
    caps = make_capsules(np.random.default_rng(21))
    empty = g.Obstacles.empty()
    np.testing.assert_array_equal(jax.jit(g.capsules_obstacles_distances)(caps, empty), np.inf)
    assert float(jax.jit(g.min_obstacle_distance)(caps, empty)) == np.inf


def test_only_planes_and_plane_mask():
    caps = g.Capsules(
        a=jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.0, 0.0, 0.6]]),
        b=jnp.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.6], [0.0, 0.0, 0.9]]),
        radius=jnp.array([0.05, 0.05, 0.05]),
    )
    floor = g.Obstacles.empty().replace(
        plane_point=jnp.zeros((1, 3)), plane_normal=jnp.array([[0.0, 0.0, 1.0]])
    )
    per_capsule = jax.jit(g.capsules_obstacles_distances)(caps, floor)
    np.testing.assert_allclose(per_capsule, [-0.05, 0.25, 0.55], atol=1e-6)
    mask = jnp.array([False, True, True])  # the base link stands on the floor
    masked = jax.jit(g.capsules_obstacles_distances)(caps, floor, mask)
    np.testing.assert_allclose(masked, [np.inf, 0.25, 0.55], atol=1e-6)
    np.testing.assert_allclose(jax.jit(g.min_obstacle_distance)(caps, floor, mask), 0.25, atol=1e-6)


def test_self_collision_distance():
    caps = make_capsules(np.random.default_rng(22))
    sc = jax.jit(g.self_collision_distance)
    assert float(sc(caps, jnp.zeros((0, 2), jnp.int32))) == np.inf
    pairs = jnp.array([[0, 2], [0, 3], [1, 3]], jnp.int32)
    capsule = jax.jit(g.capsule_capsule_distance)
    a, b, r = caps.a, caps.b, caps.radius
    expected = min(float(capsule(a[i], b[i], r[i], a[j], b[j], r[j])) for i, j in np.asarray(pairs))
    np.testing.assert_allclose(sc(caps, pairs), expected, atol=1e-7)
    # Two crossing links penetrate: negative distance.
    crossing = g.Capsules(
        a=jnp.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
        b=jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        radius=jnp.array([0.05, 0.05]),
    )
    np.testing.assert_allclose(sc(crossing, jnp.array([[0, 1]])), -0.1, atol=1e-6)


def test_vmap_over_batch_equals_loop():
    rng = np.random.default_rng(23)
    batch = [make_capsules(rng) for _ in range(4)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *batch)
    obs = make_obstacles(rng)
    pairs = jnp.array([[0, 2], [1, 3]], jnp.int32)
    d_o = jax.jit(jax.vmap(g.min_obstacle_distance, in_axes=(0, None)))(stacked, obs)
    d_self = jax.jit(jax.vmap(g.self_collision_distance, in_axes=(0, None)))(stacked, pairs)
    one_d_o, one_self = jax.jit(g.min_obstacle_distance), jax.jit(g.self_collision_distance)
    for n, caps in enumerate(batch):
        np.testing.assert_allclose(d_o[n], one_d_o(caps, obs), atol=1e-6)
        np.testing.assert_allclose(d_self[n], one_self(caps, pairs), atol=1e-6)
    # A vmapped primitive equals its broadcasting form.
    pos, rot, half = random_boxes(rng, 8)
    a, b = f32(rng.uniform(-0.7, 0.7, (8, 3))), f32(rng.uniform(-0.7, 0.7, (8, 3)))
    r = jnp.full(8, 0.05)
    vmapped = jax.jit(jax.vmap(g.capsule_box_distance))(a, b, r, pos, rot, half)
    broadcast = jax.jit(g.capsule_box_distance)(a, b, r, pos, rot, half)
    np.testing.assert_allclose(vmapped, broadcast, atol=1e-6)
    q_t, q_g = (jnp.asarray(Rotation.random(8, random_state=s).as_quat()) for s in (24, 25))
    np.testing.assert_allclose(
        jax.jit(jax.vmap(rotations.orientation_error))(q_t, q_g),
        jax.jit(rotations.orientation_error)(q_t, q_g),
        atol=1e-6,
    )


@pytest.mark.parametrize("n_links", [1, 6])
def test_aggregate_shapes(n_links: int):
    caps = make_capsules(np.random.default_rng(26), n_links)
    per_capsule = jax.jit(g.capsules_obstacles_distances)(
        caps, make_obstacles(np.random.default_rng(27))
    )
    assert per_capsule.shape == (n_links,) and per_capsule.dtype == jnp.float32
    assert np.all(np.isfinite(per_capsule))
