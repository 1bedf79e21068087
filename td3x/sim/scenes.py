"""The scene registry and the MJCF conventions td3x reads from a scene file.

A scene is one MJCF file: the arm (``mjcf/fr5.xml``, included) plus static obstacles built from
primitives. Everything the environment needs is read from the compiled ``mujoco.MjModel`` once, here,
in Python and float64; the jitted environment only sees the resulting arrays.

Conventions (see ``mjcf/README.md``):

* The arm is the subtree of the body named ``base``; its hinge joints are the controlled joints, in
  model order, and they are the model's only degrees of freedom.
* The tool-centre point is the site ``tcp``.
* The arm's collision shapes are its capsule geoms in geom group 3 (MuJoCo contacts stay off;
  td3x computes distances itself). Capsules whose world pose cannot change (the base) are left out of
  obstacle checks; capsules whose height cannot change (the base, the shoulder) are left out of the
  floor check.
* Obstacles are the collision-enabled geoms (``contype`` or ``conaffinity`` non-zero) of static bodies
  outside the arm: planes, spheres, capsules, boxes and cylinders (a cylinder is checked as its
  enclosing capsule, which is conservative).
* Custom numerics give the joint velocity/acceleration limits (``td3x_max_joint_velocity``,
  ``td3x_max_joint_acceleration``), the home configuration (``td3x_home``), the joint boxes episodes
  sample starts and targets from (``td3x_start_qlow/qhigh``, ``td3x_target_qlow/qhigh``; joint limits
  when absent) and a known-valid target (``td3x_target_fallback``); the custom text
  ``td3x_self_collision_pairs`` lists the capsule pairs checked for self-collision.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import mujoco
import numpy as np

from td3x.sim import geometry

MJCF_DIR = Path(os.environ.get("TD3X_MJCF_DIR", Path(__file__).resolve().parents[2] / "mjcf"))
"""Folder holding ``fr5.xml`` and ``scenes/``; override with the ``TD3X_MJCF_DIR`` variable."""

ROBOT_ROOT_BODY = "base"
TCP_SITE = "tcp"
ROBOT_COLLISION_GROUP = 3
_FIXED_TOL = 1e-9


def list_scenes() -> list[str]:
    """Names of the bundled scenes (the files in ``mjcf/scenes/``), sorted."""
    return sorted(p.stem for p in (MJCF_DIR / "scenes").glob("*.xml"))


def resolve_scene(scene: str | os.PathLike) -> Path:
    """Maps a scene name or an MJCF path to a file path.

    Args:
      scene: a bundled scene name (see `list_scenes`) or the path of a user's MJCF file.

    Returns:
      The path of the scene file.

    Raises:
      ValueError: the name is neither a bundled scene nor an existing ``.xml`` file.
    """
    path = Path(scene)
    if path.suffix == ".xml" or path.exists():
        if not path.is_file():
            raise ValueError(f"scene file '{path}' does not exist")
        return path
    known = list_scenes()
    if str(scene) not in known:
        raise ValueError(
            f"unknown scene '{scene}'; known scenes: {', '.join(known)} "
            "(or pass the path of an MJCF file)"
        )
    return MJCF_DIR / "scenes" / f"{scene}.xml"


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything the environment reads from a scene file, as numpy arrays.

    Attributes:
      name: the scene's name (file stem).
      path: the MJCF file.
      model: the compiled native model.
      joint_ids: ids of the arm's hinge joints, in model order.
      qpos_adr: their addresses in ``qpos``.
      tcp_site: id of the ``tcp`` site.
      capsule_geoms: ids of every arm collision capsule.
      capsule_radius: their radii (m).
      capsule_half_length: their half lengths (m).
      obstacle_capsules: indices (into ``capsule_geoms``) of the capsules checked against obstacles.
      plane_mask: per obstacle-checked capsule, whether it is checked against planes (the floor).
      self_pairs: (P, 2) indices into ``capsule_geoms`` of the self-collision pairs.
      obstacles: the static obstacles in world coordinates.
      home: the scene's safe home configuration (rad).
      start_low: lower corner of the joint box starts are drawn from (rad).
      start_high: upper corner of that box (rad).
      target_low: lower corner of the joint box target configurations are drawn from (rad).
      target_high: upper corner of that box (rad).
      target_fallback: a known-valid target configuration (rad).
    """

    name: str
    path: Path
    model: mujoco.MjModel
    joint_ids: np.ndarray
    qpos_adr: np.ndarray
    tcp_site: int
    capsule_geoms: np.ndarray
    capsule_radius: np.ndarray
    capsule_half_length: np.ndarray
    obstacle_capsules: np.ndarray
    plane_mask: np.ndarray
    self_pairs: np.ndarray
    obstacles: geometry.Obstacles
    home: np.ndarray
    start_low: np.ndarray
    start_high: np.ndarray
    target_low: np.ndarray
    target_high: np.ndarray
    target_fallback: np.ndarray

    @property
    def num_joints(self) -> int:
        """Number of controlled joints."""
        return len(self.joint_ids)


def load_scene(scene: str | os.PathLike) -> Scene:
    """Compiles a scene file and reads the td3x conventions from it.

    Args:
      scene: a bundled scene name or the path of an MJCF file.

    Returns:
      The parsed `Scene`.

    Raises:
      ValueError: the file does not compile or breaks a convention; the message names what is wrong.
    """
    path = resolve_scene(scene)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as err:  # mujoco raises ValueError with the parser's message
        raise ValueError(f"malformed MJCF in '{path}': {err}") from err
    joint_ids, qpos_adr = _robot_joints(model, path)
    tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
    if tcp < 0:
        raise ValueError(f"'{path}' has no site named '{TCP_SITE}' (the tool-centre point)")
    capsules = _robot_capsules(model, path)
    limits_low, limits_high = model.jnt_range[joint_ids].T
    n = len(joint_ids)

    def numeric(name: str, default: np.ndarray | None) -> np.ndarray:
        return _custom_numeric(model, path, name, n, default)

    home = numeric("td3x_home", None)
    moving, fixed_height = _fixed_capsules(model, qpos_adr, capsules, limits_low, limits_high)
    return Scene(
        name=path.stem,
        path=path,
        model=model,
        joint_ids=joint_ids,
        qpos_adr=qpos_adr,
        tcp_site=tcp,
        capsule_geoms=capsules,
        capsule_radius=model.geom_size[capsules, 0].copy(),
        capsule_half_length=model.geom_size[capsules, 1].copy(),
        obstacle_capsules=np.flatnonzero(moving),
        plane_mask=~fixed_height[moving],
        self_pairs=_self_pairs(model, path, capsules),
        obstacles=_obstacles(model, path, home, qpos_adr),
        home=home,
        start_low=numeric("td3x_start_qlow", limits_low),
        start_high=numeric("td3x_start_qhigh", limits_high),
        target_low=numeric("td3x_target_qlow", limits_low),
        target_high=numeric("td3x_target_qhigh", limits_high),
        target_fallback=numeric("td3x_target_fallback", home),
    )


def _robot_joints(model: mujoco.MjModel, path: Path) -> tuple[np.ndarray, np.ndarray]:
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROBOT_ROOT_BODY)
    if root < 0:
        raise ValueError(f"'{path}' has no body named '{ROBOT_ROOT_BODY}' (the arm's root)")
    in_robot = model.body_rootid[model.jnt_bodyid] == root
    hinge = model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    joint_ids = np.flatnonzero(in_robot & hinge)
    if len(joint_ids) == 0 or len(joint_ids) != model.njnt or model.nq != len(joint_ids):
        raise ValueError(
            f"'{path}': the arm's hinge joints must be the model's only degrees of freedom "
            f"(found {len(joint_ids)} arm hinges, {model.njnt} joints, nq={model.nq})"
        )
    if not np.all(model.jnt_limited[joint_ids]):
        raise ValueError(f"'{path}': every arm joint needs a range (limited='true')")
    return joint_ids, model.jnt_qposadr[joint_ids].copy()


def _robot_capsules(model: mujoco.MjModel, path: Path) -> np.ndarray:
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROBOT_ROOT_BODY)
    ids = np.flatnonzero(
        (model.body_rootid[model.geom_bodyid] == root)
        & (model.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE)
        & (model.geom_group == ROBOT_COLLISION_GROUP)
    )
    if len(ids) == 0:
        raise ValueError(
            f"'{path}': the arm has no collision capsules (capsule geoms in group "
            f"{ROBOT_COLLISION_GROUP})"
        )
    return ids


def _custom_numeric(
    model: mujoco.MjModel, path: Path, name: str, size: int, default: np.ndarray | None
) -> np.ndarray:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if idx < 0:
        if default is None:
            raise ValueError(f"'{path}' lacks the custom numeric '{name}' ({size} values)")
        return np.asarray(default, dtype=np.float64).copy()
    adr, n = model.numeric_adr[idx], model.numeric_size[idx]
    if n != size:
        raise ValueError(f"'{path}': custom numeric '{name}' has {n} values, expected {size}")
    return model.numeric_data[adr : adr + n].copy()


def _fixed_capsules(
    model: mujoco.MjModel,
    qpos_adr: np.ndarray,
    capsules: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Which capsules move at all, and which keep their height, over sampled configurations."""
    rng = np.random.default_rng(0)
    data = mujoco.MjData(model)
    pos, zmin = [], []
    for _ in range(32):
        data.qpos[qpos_adr] = rng.uniform(low, high)
        mujoco.mj_kinematics(model, data)
        xpos = data.geom_xpos[capsules]
        axis = data.geom_xmat[capsules].reshape(-1, 3, 3)[:, :, 2]
        half = model.geom_size[capsules, 1][:, None]
        pos.append(np.concatenate([xpos - axis * half, xpos + axis * half], axis=1))
        zmin.append(
            np.minimum(xpos[:, 2] - axis[:, 2] * half[:, 0], xpos[:, 2] + axis[:, 2] * half[:, 0])
        )
    moving = np.ptp(np.stack(pos), axis=0).max(axis=1) > _FIXED_TOL
    fixed_height = np.ptp(np.stack(zmin), axis=0) <= _FIXED_TOL
    return moving, fixed_height


def _self_pairs(model: mujoco.MjModel, path: Path, capsules: np.ndarray) -> np.ndarray:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, "td3x_self_collision_pairs")
    if idx < 0:
        return np.zeros((0, 2), dtype=np.int32)
    adr, n = model.text_adr[idx], model.text_size[idx]
    text = bytes(model.text_data[adr : adr + n]).decode().strip("\x00").split()
    position = {int(g): i for i, g in enumerate(capsules)}
    pairs = []
    for item in text:
        names = item.split(":")
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, nm) for nm in names]
        if len(names) != 2 or any(i not in position for i in ids):
            raise ValueError(
                f"'{path}': td3x_self_collision_pairs entry '{item}' must be 'capA:capB' naming two "
                "arm collision capsules"
            )
        pairs.append([position[ids[0]], position[ids[1]]])
    return np.asarray(pairs, dtype=np.int32).reshape(-1, 2)


def _obstacles(
    model: mujoco.MjModel, path: Path, home: np.ndarray, qpos_adr: np.ndarray
) -> geometry.Obstacles:
    """World-frame obstacle primitives of the static, collision-enabled, non-arm geoms."""
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROBOT_ROOT_BODY)
    data = mujoco.MjData(model)
    data.qpos[qpos_adr] = home
    mujoco.mj_kinematics(model, data)
    kinds: dict[str, list] = {"sphere": [], "capsule": [], "box": [], "plane": []}
    g = mujoco.mjtGeom
    for gid in range(model.ngeom):
        body = model.geom_bodyid[gid]
        collides = model.geom_contype[gid] != 0 or model.geom_conaffinity[gid] != 0
        if model.body_rootid[body] == root or not collides:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid) or f"geom {gid}"
        if model.body_weldid[body] != 0:
            raise ValueError(
                f"'{path}': obstacle '{name}' is on a moving body; obstacles are static"
            )
        pos, rot, size = (
            data.geom_xpos[gid],
            data.geom_xmat[gid].reshape(3, 3),
            model.geom_size[gid],
        )
        kind = int(model.geom_type[gid])
        if kind == g.mjGEOM_SPHERE:
            kinds["sphere"].append((pos, size[0]))
        elif kind in (g.mjGEOM_CAPSULE, g.mjGEOM_CYLINDER):
            axis = rot[:, 2] * size[1]
            kinds["capsule"].append((pos - axis, pos + axis, size[0]))
        elif kind == g.mjGEOM_BOX:
            kinds["box"].append((pos, rot, size[:3]))
        elif kind == g.mjGEOM_PLANE:
            kinds["plane"].append((pos, rot[:, 2]))
        else:
            raise ValueError(
                f"'{path}': obstacle '{name}' has an unsupported geom type; use plane, sphere, "
                "capsule, cylinder or box"
            )
    return _pack_obstacles(kinds)


def _pack_obstacles(kinds: dict[str, list]) -> geometry.Obstacles:
    def column(items: list, i: int, shape: tuple[int, ...]) -> np.ndarray:
        if not items:
            return np.zeros((0, *shape), dtype=np.float32)
        return np.asarray([it[i] for it in items], dtype=np.float32).reshape(-1, *shape)

    s, c, b, p = kinds["sphere"], kinds["capsule"], kinds["box"], kinds["plane"]
    return geometry.Obstacles(
        sphere_pos=column(s, 0, (3,)),
        sphere_radius=column(s, 1, ()),
        capsule_a=column(c, 0, (3,)),
        capsule_b=column(c, 1, (3,)),
        capsule_radius=column(c, 2, ()),
        box_pos=column(b, 0, (3,)),
        box_rot=column(b, 1, (3, 3)),
        box_half=column(b, 2, (3,)),
        plane_point=column(p, 0, (3,)),
        plane_normal=column(p, 1, (3,)),
    )
