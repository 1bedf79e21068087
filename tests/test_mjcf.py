"""Tests of the MJCF models: the FR5 arm (mjcf/fr5.xml) and the bundled scenes (mjcf/scenes/*.xml).

Native MuJoCo in float64 only (no JAX). The collision rule applied here is the env's, written out
independently: every arm capsule except ``base_cap`` keeps r_D = 0.05 m from every obstacle;
``base_cap`` and the ``link1`` capsules (whose height cannot change) are not checked against the
floor; the pairs of ``td3x_self_collision_pairs`` must not touch.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import mujoco
import numpy as np
import pytest

MJCF = Path(__file__).resolve().parents[1] / "mjcf"
ARM = MJCF / "fr5.xml"
SCENES = ("open", "shelf", "pillars", "overhead")
OBSTACLE_SCENES = ("shelf", "pillars", "overhead")
R_D = 0.05
HOME_CLEARANCE = 0.08
NUMERICS = (
    "td3x_home",
    "td3x_start_qlow",
    "td3x_start_qhigh",
    "td3x_target_qlow",
    "td3x_target_qhigh",
    "td3x_target_fallback",
)
CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
GEOM = mujoco.mjtObj.mjOBJ_GEOM

# The FR5 standard DH table (DOMAIN.md); T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
DH_D = np.array([0.152, 0.0, 0.0, 0.102, 0.102, 0.100])
DH_A = np.array([0.0, -0.425, -0.395, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])
LIMITS_DEG = np.array([[-175, 175], [-265, 85], [-160, 160], [-265, 85], [-175, 175], [-175, 175]])


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Flange pose (4x4) of the standard DH chain at joint angles q."""
    pose = np.eye(4)
    for theta, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        link = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        pose = pose @ link
    return pose


def load(scene: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(MJCF / "scenes" / f"{scene}.xml"))


def numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    assert idx >= 0, f"custom numeric {name} missing"
    adr, size = model.numeric_adr[idx], model.numeric_size[idx]
    return model.numeric_data[adr : adr + size].copy()


def self_pair_names(model: mujoco.MjModel) -> list[tuple[str, str]]:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, "td3x_self_collision_pairs")
    assert idx >= 0, "custom text td3x_self_collision_pairs missing"
    adr, size = model.text_adr[idx], model.text_size[idx]
    text = bytes(model.text_data[adr : adr + size]).decode().rstrip("\x00")
    pairs = [tuple(item.split(":")) for item in text.split()]
    assert all(len(p) == 2 for p in pairs)
    return pairs


def geom_id(model: mujoco.MjModel, name: str) -> int:
    return mujoco.mj_name2id(model, GEOM, name)


def arm_capsules(model: mujoco.MjModel) -> list[int]:
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    return [
        g
        for g in range(model.ngeom)
        if model.body_rootid[model.geom_bodyid[g]] == root
        and model.geom_type[g] == CAPSULE
        and model.geom_group[g] == 3
    ]


@dataclasses.dataclass(frozen=True)
class Rule:
    """The env's collision rule as geom-id pairs: (capsule, obstacle) with r_D, and self pairs."""

    obstacle_pairs: list[tuple[int, int]]
    self_pairs: list[tuple[int, int]]


def make_rule(model: mujoco.MjModel) -> Rule:
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    caps = arm_capsules(model)
    names = {g: mujoco.mj_id2name(model, GEOM, g) for g in caps}
    obstacles = [
        g
        for g in range(model.ngeom)
        if model.body_rootid[model.geom_bodyid[g]] != root
        and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    pairs = []
    for cap, obs in itertools.product(caps, obstacles):
        if names[cap] == "base_cap":
            continue
        if model.geom_type[obs] == mujoco.mjtGeom.mjGEOM_PLANE and names[cap].startswith("link1_"):
            continue
        pairs.append((cap, obs))
    selfs = [(geom_id(model, a), geom_id(model, b)) for a, b in self_pair_names(model)]
    return Rule(obstacle_pairs=pairs, self_pairs=selfs)


def clearances(
    model: mujoco.MjModel, data: mujoco.MjData, rule: Rule, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(capsule-obstacle distances, self-pair distances) at configuration q, in metres."""
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    fromto = np.zeros(6)
    obs = [mujoco.mj_geomDistance(model, data, a, b, 1.0, fromto) for a, b in rule.obstacle_pairs]
    own = [mujoco.mj_geomDistance(model, data, a, b, 1.0, fromto) for a, b in rule.self_pairs]
    return np.array(obs), np.array(own)


def is_valid(model: mujoco.MjModel, data: mujoco.MjData, rule: Rule, q: np.ndarray) -> bool:
    obs, own = clearances(model, data, rule, q)
    return bool(np.all(obs >= R_D) and np.all(own > 0.0))


def in_limits(model: mujoco.MjModel, q: np.ndarray) -> bool:
    return bool(np.all(q >= model.jnt_range[:, 0]) and np.all(q <= model.jnt_range[:, 1]))


# ---------------------------------------------------------------------------------------------
# The arm
# ---------------------------------------------------------------------------------------------


def test_tcp_matches_standard_dh_at_random_configurations():
    # The model's zero pose equals DH's zero pose: no joint offsets, qpos = theta.
    model = mujoco.MjModel.from_xml_path(str(ARM))
    data = mujoco.MjData(model)
    tcp = model.site("tcp").id
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.uniform(model.jnt_range[:, 0], model.jnt_range[:, 1])
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pose = dh_forward(q)
        np.testing.assert_allclose(data.site_xpos[tcp], pose[:3, 3], atol=1e-6)
        np.testing.assert_allclose(data.site_xmat[tcp].reshape(3, 3), pose[:3, :3], atol=1e-6)


def test_zero_pose_matches_hand_computed_dh_frame():
    # q = 0: the arm stretched along -x at shoulder height; wrist offsets d4 (-y), d5 (down), d6 (-y).
    model = mujoco.MjModel.from_xml_path(str(ARM))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.site("tcp").xpos, [-0.82, -0.202, 0.05], atol=1e-12)
    rx90 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(data.site("tcp").xmat.reshape(3, 3), rx90, atol=1e-12)


def test_arm_structure_limits_and_servos():
    model = mujoco.MjModel.from_xml_path(str(ARM))
    names = [model.body(i).name for i in range(1, model.nbody)]
    assert names == ["base", "link1", "link2", "link3", "link4", "link5", "link6"]
    assert model.body("base").parentid[0] == 0
    assert model.body("base").pos.tolist() == [0.0, 0.0, 0.0]
    for i in range(6):
        joint = model.joint(f"j{i + 1}")
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.body(joint.bodyid[0]).name == f"link{i + 1}"
        assert joint.axis.tolist() == [0.0, 0.0, 1.0]
        assert model.jnt_limited[joint.id]
        act = model.actuator(f"a{i + 1}")
        assert act.trnid[0] == joint.id
        np.testing.assert_allclose(act.ctrlrange, joint.range)
    np.testing.assert_allclose(np.rad2deg(model.jnt_range), LIMITS_DEG, atol=1e-9)
    assert 20.0 < model.body_mass.sum() < 24.0
    assert np.all(model.body_mass[1:] > 0)
    np.testing.assert_allclose(numeric(model, "td3x_max_joint_velocity"), [3.15] * 3 + [3.2] * 3)
    np.testing.assert_allclose(numeric(model, "td3x_max_joint_acceleration"), [10.0] * 6)


def test_collision_capsules_are_named_grouped_and_contact_free():
    model = mujoco.MjModel.from_xml_path(str(ARM))
    caps = arm_capsules(model)
    names = sorted(mujoco.mj_id2name(model, GEOM, g) for g in caps)
    assert "base_cap" in names
    for body in ("link1", "link2", "link3", "link4", "link5", "link6"):
        assert any(n.startswith(f"{body}_cap") for n in names)
    for g in caps:
        name = mujoco.mj_id2name(model, GEOM, g)
        assert name.startswith(model.body(model.geom_bodyid[g]).name + "_cap")
        assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0
        assert 0.04 <= model.geom_size[g, 0] <= 0.07
    # The visual geoms stay out of group 3, and nothing on the arm takes part in MuJoCo contacts.
    assert all(model.geom_group[g] != 3 for g in range(model.ngeom) if g not in caps)
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)


def test_self_collision_pairs_are_distinct_non_adjacent_capsules():
    model = mujoco.MjModel.from_xml_path(str(ARM))
    pairs = self_pair_names(model)
    assert len(pairs) == len({frozenset(p) for p in pairs}) > 0
    caps = set(arm_capsules(model))
    for a, b in pairs:
        ga, gb = geom_id(model, a), geom_id(model, b)
        assert ga in caps and gb in caps, (a, b)
        ba, bb = model.geom_bodyid[ga], model.geom_bodyid[gb]
        assert ba != bb
        assert model.body_parentid[ba] != bb and model.body_parentid[bb] != ba, (a, b)


def test_left_out_capsule_pairs_cannot_collide_and_listed_pairs_are_apart_at_zero():
    # A capsule pair two or more bodies apart is listed exactly when its distance can change.
    model = mujoco.MjModel.from_xml_path(str(ARM))
    data = mujoco.MjData(model)
    caps = arm_capsules(model)
    listed = {frozenset((geom_id(model, a), geom_id(model, b))) for a, b in self_pair_names(model)}
    depth = model.geom_bodyid  # the arm is a chain: body id = depth in the chain
    candidates = [
        (a, b) for a, b in itertools.combinations(caps, 2) if abs(depth[a] - depth[b]) > 1
    ]
    assert listed <= {frozenset(p) for p in candidates}
    rng = np.random.default_rng(1)
    dist = []
    for i in range(60):
        data.qpos[:] = 0.0 if i == 0 else rng.uniform(*model.jnt_range.T)
        mujoco.mj_kinematics(model, data)
        dist.append([mujoco.mj_geomDistance(model, data, a, b, 5.0, None) for a, b in candidates])
    dist = np.array(dist)
    for k, pair in enumerate(candidates):
        if frozenset(pair) in listed:
            assert dist[0, k] > 0.0 and np.ptp(dist[:, k]) > 1e-3, pair
        else:
            assert np.ptp(dist[:, k]) < 1e-9 and dist[0, k] > 0.0, pair


@pytest.mark.parametrize("home", ["scene", "stretched"])
def test_position_servos_track_a_step_under_gravity(home: str):
    model = load("open")
    data = mujoco.MjData(model)
    assert model.opt.timestep == 0.002
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # "stretched": upper arm and forearm horizontal, the most gravity J2 and J3 ever hold.
    q0 = numeric(model, "td3x_home") if home == "scene" else np.array([0, 0, 0, -1.57, -1.57, 0])
    step, horizon = 0.1, int(round(0.3 / model.opt.timestep))
    for joint, sign in itertools.product(range(6), (1.0, -1.0)):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = q0
        data.ctrl[:] = q0
        mujoco.mj_step(model, data, nstep=500)
        target = q0.copy()
        target[joint] += sign * step
        data.ctrl[:] = target
        path = []
        for _ in range(horizon):
            mujoco.mj_step(model, data)
            path.append(data.qpos[joint])
        overshoot = np.max(sign * (np.array(path) - target[joint]))
        assert abs(data.qpos[joint] - target[joint]) < 0.005, (joint, sign)
        assert overshoot < 0.2 * step, (joint, sign)
        assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize(
    "text, message",
    [
        ("<mujoco><worldbody><body>", "XML parse error"),
        (
            '<mujoco><worldbody><geom type="sphere" size="0.1" bogus="1"/></worldbody></mujoco>',
            "Schema violation",
        ),
        ('<mujoco><include file="no_such_arm.xml"/></mujoco>', "Error opening file"),
    ],
)
def test_malformed_mjcf_raises_value_error(text: str, message: str):
    # mujoco raises ValueError (message "XML parse error ..." or "XML Error: ...") for bad MJCF.
    with pytest.raises(ValueError, match=message):
        mujoco.MjModel.from_xml_string(text)


# ---------------------------------------------------------------------------------------------
# The scenes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("scene", SCENES)
def test_scene_loads_with_conventions(scene: str):
    model = load(scene)
    assert model.opt.timestep == 0.002
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.nq == 6 and model.nu == 6
    # fr5.xml's <compiler angle="radian"> holds for the whole scene: the limits are intact.
    np.testing.assert_allclose(np.rad2deg(model.jnt_range), LIMITS_DEG, atol=1e-9)
    for name in NUMERICS:
        assert numeric(model, name).shape == (6,), name
    floor = model.geom("floor")
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE and floor.bodyid[0] == 0
    root = model.body("base").id
    kinds = ("BOX", "SPHERE", "CAPSULE", "CYLINDER")
    allowed = {int(getattr(mujoco.mjtGeom, f"mjGEOM_{kind}")) for kind in kinds}
    obstacles = [g for g in range(model.ngeom) if model.body_rootid[model.geom_bodyid[g]] != root]
    for g in obstacles:
        name = mujoco.mj_id2name(model, GEOM, g)
        if name == "floor":
            continue
        assert name.startswith("obstacle_"), name
        assert int(model.geom_type[g]) in allowed, name
        assert model.body_weldid[model.geom_bodyid[g]] == 0, name
        assert model.geom_contype[g] or model.geom_conaffinity[g], name
    assert (len(obstacles) > 1) == (scene in OBSTACLE_SCENES)


@pytest.mark.parametrize("scene", SCENES)
def test_scene_home_and_fallback_are_valid(scene: str):
    model = load(scene)
    data = mujoco.MjData(model)
    rule = make_rule(model)
    home = numeric(model, "td3x_home")
    assert in_limits(model, home)
    obs, own = clearances(model, data, rule, home)
    assert obs.min() >= HOME_CLEARANCE
    assert own.min() > 0.0
    fallback = numeric(model, "td3x_target_fallback")
    low, high = numeric(model, "td3x_target_qlow"), numeric(model, "td3x_target_qhigh")
    assert in_limits(model, fallback) and np.all((fallback >= low) & (fallback <= high))
    assert is_valid(model, data, rule, fallback)


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("box", ["start", "target"])
def test_scene_sampling_box_acceptance(scene: str, box: str):
    model = load(scene)
    data = mujoco.MjData(model)
    rule = make_rule(model)
    low, high = numeric(model, f"td3x_{box}_qlow"), numeric(model, f"td3x_{box}_qhigh")
    assert np.all(low <= high) and in_limits(model, low) and in_limits(model, high)
    samples = np.random.default_rng(7).uniform(low, high, size=(300, 6))
    accepted = np.mean([is_valid(model, data, rule, q) for q in samples])
    assert accepted >= 0.2, f"{scene} {box}: {accepted:.0%} collision-free"


def valid_tcp(model: mujoco.MjModel, box: str, n: int) -> np.ndarray:
    """tcp positions of the collision-free samples among n drawn from a scene's box."""
    data = mujoco.MjData(model)
    rule = make_rule(model)
    low, high = numeric(model, f"td3x_{box}_qlow"), numeric(model, f"td3x_{box}_qhigh")
    points = []
    for q in np.random.default_rng(11).uniform(low, high, size=(n, 6)):
        if is_valid(model, data, rule, q):
            points.append(data.site("tcp").xpos.copy())
    return np.array(points)


def test_shelf_targets_are_inside_the_cubby_and_starts_outside():
    model = load("shelf")
    board = model.geom("obstacle_board_bottom")
    front = board.pos[0] + board.size[0]  # the shelf's open front plane (x)
    back = board.pos[0] - board.size[0]
    low_z = board.pos[2] + board.size[2]
    top_z = model.geom("obstacle_board_middle").pos[2]
    targets, starts = valid_tcp(model, "target", 60), valid_tcp(model, "start", 60)
    assert np.all((targets[:, 0] < front) & (targets[:, 0] > back))
    assert np.all((targets[:, 2] > low_z) & (targets[:, 2] < top_z))
    assert np.all(targets[:, 1] > 0.0)  # the +y cubby
    assert np.all(starts[:, 0] > front + 0.1)


def test_overhead_bar_lies_between_starts_and_targets():
    model = load("overhead")
    bar = model.geom("obstacle_bar")
    targets, starts = valid_tcp(model, "target", 60), valid_tcp(model, "start", 60)
    assert np.all((targets[:, 0] < bar.pos[0]) & (targets[:, 2] < bar.pos[2]))
    assert np.all(starts[:, 0] > bar.pos[0])
    assert np.all(starts[:, 2] > bar.pos[2])


def test_pillars_starts_and_targets_reach_through_different_gaps():
    model = load("pillars")
    targets, starts = valid_tcp(model, "target", 60), valid_tcp(model, "start", 60)
    ring = np.linalg.norm(model.geom("obstacle_pillar_090").pos[:2])
    for points, azimuth in ((targets, 180.0), (starts, 60.0)):
        # the tcp is in the gap (within 0.1 m of the pillars' circle) or beyond it
        assert np.all(np.linalg.norm(points[:, :2], axis=1) > ring - 0.1)
        angle = np.rad2deg(np.arctan2(points[:, 1], points[:, 0])) % 360.0
        assert np.all(np.abs(angle - azimuth) < 30.0)


@pytest.mark.parametrize("scene", OBSTACLE_SCENES)
def test_straight_joint_paths_from_start_to_target_are_blocked(scene: str):
    # The obstacles matter: most straight joint-space segments start -> target collide.
    model = load(scene)
    data = mujoco.MjData(model)
    rule = make_rule(model)
    rng = np.random.default_rng(5)

    def draw(box: str) -> np.ndarray:
        low, high = numeric(model, f"td3x_{box}_qlow"), numeric(model, f"td3x_{box}_qhigh")
        while True:
            q = rng.uniform(low, high)
            if is_valid(model, data, rule, q):
                return q

    s = np.linspace(0.0, 1.0, 30)[:, None]
    blocked = []
    for _ in range(8):
        a, b = draw("start"), draw("target")
        blocked.append(not all(is_valid(model, data, rule, q) for q in (1 - s) * a + s * b))
    assert np.mean(blocked) >= 0.75
