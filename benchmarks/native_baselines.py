"""Native MuJoCo and PyBullet doing the job of one td3x kinematic env step, for side-by-side speed.

What users would pick instead of a batched MJX env: one simulation per CPU core, stepped from
Python. Each native env step does what a td3x kinematic step does, on the same scene and the same
(start, target) problems taken from the td3x env's pool:

1. the action a in [-1, 1]^6 becomes joint-angle increments a * max_increment (eq. 2), clipped to
   the joint speed, acceleration and position limits (eq. 3, as box clips: the same limits, a
   simpler projection than `td3x.sim.limits.constrain_velocity`; no Butterworth filter);
2. the 6 joint angles are set and forward kinematics runs;
3. the tool pose gives d_t and the orientation error theta (eqs. 4-7); the arm capsules' signed
   distances to every scene obstacle give d_o (eq. 8 over link capsules, as `td3x.sim.geometry`), and
   the listed self-collision capsule pairs give d_self;
4. the composite reward R = R_a + R_s + R_t + R_l + R_o + R_suc + R_v (eqs. 9-17 and td3x's
   arrival terms, `reward_scalar`, the same constants as `td3x.sim.reward.RewardConfig`), the
   20-float observation of eq. 1, and the success (v_T included) / collision / step-limit ends,
   after which a fresh problem is drawn from the pool.

Backends:

- ``mujoco``: ``mj_kinematics`` + ``mj_collision`` over explicit contact pairs (the moving arm
  capsules against every obstacle, the floor only for capsules whose height changes, and the self
  pairs), each with a margin large enough (5 m) that every pair reports its signed distance as a
  contact. One C call computes all distances, which is how a MuJoCo user gets them. Cylinder
  obstacles are turned into capsules, as td3x checks them.
- ``pybullet`` (the paper's simulator): the FR5 as a URDF written from the MuJoCo model
  (`write_urdf`: one link per body, one fixed-joint link per collision capsule, so that capsule
  pairs are link pairs), loaded in DIRECT mode; ``resetJointState`` x6, ``getLinkState`` of the
  tool, and ``getClosestPoints`` per (capsule link, obstacle body) and per self pair.

Where the shapes are apart the three agree to float precision (tests/test_benchmarks.py); in deep
penetration MuJoCo's box-capsule depth differs slightly from td3x's (both are below r_D there).

    python benchmarks/native_baselines.py --scene shelf --backends mujoco pybullet --workers 1 2
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.metadata
import importlib.util
import io
import json
import math
import multiprocessing
import os
import platform
import queue as queue_module
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from td3x.sim import reward, scenes

BACKENDS = ("mujoco", "pybullet")
PAIR_MARGIN = 5.0
"""Contact margin (m) of the explicit MuJoCo pairs: every pair closer than this reports a contact
whose ``dist`` is the signed distance (the arm's reach is under 1 m)."""
BULLET_MAX_DISTANCE = 5.0
"""``getClosestPoints`` search distance (m), for the same reason."""
_URDF_MASS = 0.01


@dataclasses.dataclass(frozen=True)
class NativeTask:
    """Everything a native env needs besides the simulator, as plain numpy (picklable).

    Attributes:
      scene: bundled scene name or MJCF path.
      start_q: (P, n) pool of start configurations (rad).
      target_pos: (P, 3) target tool positions (m).
      target_quat: (P, 4) target tool orientations (x, y, z, w).
      q_min: (n,) lower joint limits (rad).
      q_max: (n,) upper joint limits (rad).
      qd_max: (n,) joint speed limits theta_max' (rad/s).
      qdd_max: (n,) joint acceleration limits theta_max'' (rad/s^2).
      max_increment: (n,) joint-angle increment (rad) of an action of 1.
      dt: control period (s).
      reward: the composite reward's constants (r_D, r_T, theta_T, w_a, ...).
      self_margin: self-collision margin (m): d_self at or below it is a collision.
    """

    scene: str
    start_q: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray
    max_increment: np.ndarray
    dt: float
    reward: reward.RewardConfig
    self_margin: float


def task_from_env(env: Any, scene: str) -> NativeTask:
    """The native task of a td3x env: its pool, limits, control period and reward constants.

    Args:
      env: a `td3x.sim.env.ArmReachEnv`.
      scene: the scene name or path the env was built from (for the workers to load).

    Returns:
      The `NativeTask`.
    """
    lim = env.limits
    qd_max = np.asarray(lim.qd_max, np.float64)
    increment = env.config.max_increment
    increment = qd_max * env.dt if increment is None else np.broadcast_to(increment, qd_max.shape)
    return NativeTask(
        scene=str(scene),
        start_q=np.asarray(env.pool.start_q, np.float64),
        target_pos=np.asarray(env.pool.target_pos, np.float64),
        target_quat=np.asarray(env.pool.target_quat, np.float64),
        q_min=np.asarray(lim.q_min, np.float64),
        q_max=np.asarray(lim.q_max, np.float64),
        qd_max=qd_max,
        qdd_max=np.asarray(lim.qdd_max, np.float64),
        max_increment=np.asarray(increment, np.float64),
        dt=float(env.dt),
        reward=env.config.reward,
        self_margin=float(env.config.self_collision_margin),
    )


class Backend(Protocol):
    """A simulator that evaluates one configuration: tool pose, d_o and d_self."""

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Tool position (3,), tool quaternion (4,) (x, y, z, w), d_o and d_self (m) at q (n,)."""
        ...


def _obstacle_geoms(model: mujoco.MjModel) -> list[int]:
    """Ids of the geoms td3x treats as obstacles (the rule of `td3x.sim.scenes`)."""
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, scenes.ROBOT_ROOT_BODY)
    return [
        g
        for g in range(model.ngeom)
        if model.body_rootid[model.geom_bodyid[g]] != root
        and (model.geom_contype[g] != 0 or model.geom_conaffinity[g] != 0)
    ]


class MujocoBackend:
    """Native MuJoCo: ``mj_kinematics`` + ``mj_collision`` over explicit capsule pairs."""

    def __init__(self, scene: scenes.Scene):
        """Compiles the scene with one explicit contact pair per distance td3x computes.

        Args:
          scene: the parsed td3x scene.
        """
        spec = mujoco.MjSpec.from_file(str(scene.path))
        for k, geom in enumerate(spec.geoms):
            if not geom.name:
                geom.name = f"td3x_geom_{k}"
        base = spec.compile()
        names = [mujoco.mj_id2name(base, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(base.ngeom)]
        capsules = [names[g] for g in scene.capsule_geoms]
        obstacles = _obstacle_geoms(base)
        for g in obstacles:
            if base.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
                spec.geom(names[g]).type = mujoco.mjtGeom.mjGEOM_CAPSULE
        for k, c in enumerate(scene.obstacle_capsules):
            for g in obstacles:
                if base.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and not scene.plane_mask[k]:
                    continue
                spec.add_pair(geomname1=capsules[c], geomname2=names[g], margin=PAIR_MARGIN)
        for i, j in scene.self_pairs:
            spec.add_pair(geomname1=capsules[i], geomname2=capsules[j], margin=PAIR_MARGIN)
        self.model = spec.compile()
        self.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.data = mujoco.MjData(self.model)
        self._qpos_adr = scene.qpos_adr
        self._tcp = scene.tcp_site
        self._arm = np.zeros(self.model.ngeom, bool)
        self._arm[scene.capsule_geoms] = True
        self._quat = np.zeros(4)

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Tool position, tool quaternion (x, y, z, w), d_o and d_self (m) at q."""
        m, d = self.model, self.data
        d.qpos[self._qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        contacts = d.contact
        dist, geom = contacts.dist[: d.ncon], contacts.geom[: d.ncon]
        own = self._arm[geom[:, 0]] & self._arm[geom[:, 1]]
        d_o = float(dist[~own].min()) if (~own).any() else math.inf
        d_self = float(dist[own].min()) if own.any() else math.inf
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self._tcp])
        w, x, y, z = self._quat if self._quat[0] >= 0 else -self._quat
        return d.site_xpos[self._tcp].copy(), np.array([x, y, z, w]), d_o, d_self


def _origin(pos: np.ndarray, quat_wxyz: np.ndarray) -> str:
    with warnings.catch_warnings():  # gimbal lock: scipy still returns an equivalent rotation
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_quat(np.roll(quat_wxyz, -1)).as_euler("xyz")
    return f'<origin xyz="{" ".join(f"{v:.9g}" for v in pos)}" rpy="{" ".join(f"{v:.9g}" for v in rpy)}"/>'


def _link(name: str, collision: str = "") -> str:
    inertia = 'ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"'
    return (
        f'  <link name="{name}"><inertial><mass value="{_URDF_MASS}"/><inertia {inertia}/>'
        f"</inertial>{collision}</link>\n"
    )


def urdf_text(scene: scenes.Scene) -> str:
    """The arm of a td3x scene as a URDF: bodies, hinge joints, collision capsules, the tool.

    Every MuJoCo body of the arm becomes a link (frame = body frame), each hinge a revolute joint
    with the body's pose as origin, each collision capsule its own link on a fixed joint (so that
    PyBullet can query capsule pairs as link pairs), and the ``tcp`` site a link named ``tcp``.

    Args:
      scene: the parsed td3x scene.

    Returns:
      The URDF document.
    """
    m = scene.model
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, scenes.ROBOT_ROOT_BODY)
    body_name = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(m.nbody)]
    parts = [f'<?xml version="1.0"?>\n<robot name="{scene.name}_arm">\n']
    parts.append(_link(body_name[root]))
    for b in range(root + 1, m.nbody):
        if m.body_rootid[b] != root:
            continue
        parent = body_name[m.body_parentid[b]]
        joints = [j for j in range(m.njnt) if m.jnt_bodyid[j] == b]
        parts.append(_link(body_name[b]))
        origin = _origin(m.body_pos[b], m.body_quat[b])
        if joints:
            j = joints[0]
            jname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            low, high = m.jnt_range[j]
            axis = " ".join(f"{v:.9g}" for v in m.jnt_axis[j])
            parts.append(
                f'  <joint name="{jname}" type="revolute"><parent link="{parent}"/>'
                f'<child link="{body_name[b]}"/>{origin}<axis xyz="{axis}"/>'
                f'<limit lower="{low:.12g}" upper="{high:.12g}" effort="150" velocity="3.2"/>'
                "</joint>\n"
            )
        else:
            parts.append(
                f'  <joint name="{body_name[b]}_fixed" type="fixed"><parent link="{parent}"/>'
                f'<child link="{body_name[b]}"/>{origin}</joint>\n'
            )
    for g in scene.capsule_geoms:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        radius, half = m.geom_size[g, :2]
        shape = f'<collision><geometry><capsule radius="{radius:.9g}" length="{2 * half:.9g}"/></geometry></collision>'
        parts.append(_link(name, shape))
        parts.append(
            f'  <joint name="{name}_mount" type="fixed">'
            f'<parent link="{body_name[m.geom_bodyid[g]]}"/><child link="{name}"/>'
            f"{_origin(m.geom_pos[g], m.geom_quat[g])}</joint>\n"
        )
    site = scene.tcp_site
    parts.append(_link(scenes.TCP_SITE))
    parts.append(
        f'  <joint name="{scenes.TCP_SITE}_mount" type="fixed">'
        f'<parent link="{body_name[m.site_bodyid[site]]}"/><child link="{scenes.TCP_SITE}"/>'
        f"{_origin(m.site_pos[site], m.site_quat[site])}</joint>\n"
    )
    parts.append("</robot>\n")
    return "".join(parts)


def write_urdf(scene: scenes.Scene, folder: str | os.PathLike | None = None) -> Path:
    """Writes `urdf_text` to ``<folder>/<scene>_arm.urdf`` (a temporary folder by default).

    Args:
      scene: the parsed td3x scene.
      folder: where to write; None means ``$TMPDIR/td3x_urdf``.

    Returns:
      The file's path (rewritten only when its text changed).
    """
    folder = Path(folder or Path(tempfile.gettempdir()) / "td3x_urdf")
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{scene.name}_arm.urdf"
    text = urdf_text(scene)
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


class BulletBackend:
    """PyBullet (DIRECT): resetJointState x n, getLinkState of the tool, getClosestPoints."""

    def __init__(self, scene: scenes.Scene):
        """Loads the arm's URDF and builds the scene's obstacles as static bodies.

        Args:
          scene: the parsed td3x scene.
        """
        with contextlib.redirect_stdout(io.StringIO()):
            import pybullet
        self._p = pybullet
        self._client = pybullet.connect(pybullet.DIRECT)
        cid = self._client
        data = mujoco.MjData(scene.model)
        mujoco.mj_kinematics(scene.model, data)
        root = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, scenes.ROBOT_ROOT_BODY)
        self.robot = pybullet.loadURDF(
            str(write_urdf(scene)),
            basePosition=data.xpos[root].tolist(),
            baseOrientation=np.roll(data.xquat[root], -1).tolist(),
            useFixedBase=True,
            physicsClientId=cid,
        )
        links = {}
        for j in range(pybullet.getNumJoints(self.robot, physicsClientId=cid)):
            info = pybullet.getJointInfo(self.robot, j, physicsClientId=cid)
            links[info[12].decode()] = j
        m = scene.model
        self._joints = [
            links[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.jnt_bodyid[j])]
            for j in scene.joint_ids
        ]
        caps = [
            links[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)] for g in scene.capsule_geoms
        ]
        self._tcp = links[scenes.TCP_SITE]
        solids, planes = self._obstacles(scene.obstacles)
        moving = [caps[c] for c in scene.obstacle_capsules]
        above = [caps[c] for k, c in enumerate(scene.obstacle_capsules) if scene.plane_mask[k]]
        # One query per obstacle body covers every arm link; the links it may count are kept.
        self._obstacle_queries = [(body, frozenset(moving)) for body in solids] + [
            (body, frozenset(above)) for body in planes
        ]
        self._self_queries = [(caps[i], caps[j]) for i, j in scene.self_pairs]

    def _obstacles(self, obs: Any) -> tuple[list[int], list[int]]:
        """Static bodies for the scene's spheres, capsules, boxes (solids) and planes."""
        p, cid = self._p, self._client

        def body(shape: int, pos: np.ndarray, quat_xyzw: np.ndarray) -> int:
            return p.createMultiBody(
                baseMass=0,
                baseCollisionShapeIndex=shape,
                basePosition=np.asarray(pos, float).tolist(),
                baseOrientation=np.asarray(quat_xyzw, float).tolist(),
                physicsClientId=cid,
            )

        identity = np.array([0.0, 0.0, 0.0, 1.0])
        solids = []
        for pos, r in zip(obs.sphere_pos, obs.sphere_radius, strict=True):
            shape = p.createCollisionShape(p.GEOM_SPHERE, radius=float(r), physicsClientId=cid)
            solids.append(body(shape, pos, identity))
        for a, b, r in zip(obs.capsule_a, obs.capsule_b, obs.capsule_radius, strict=True):
            a, b = np.asarray(a, float), np.asarray(b, float)
            axis = b - a
            length = float(np.linalg.norm(axis))
            turn = Rotation.align_vectors([axis / max(length, 1e-12)], [[0.0, 0.0, 1.0]])[0]
            shape = p.createCollisionShape(
                p.GEOM_CAPSULE, radius=float(r), height=length, physicsClientId=cid
            )
            solids.append(body(shape, (a + b) / 2, turn.as_quat()))
        for pos, rot, half in zip(obs.box_pos, obs.box_rot, obs.box_half, strict=True):
            shape = p.createCollisionShape(
                p.GEOM_BOX, halfExtents=np.asarray(half, float).tolist(), physicsClientId=cid
            )
            solids.append(body(shape, pos, Rotation.from_matrix(np.asarray(rot, float)).as_quat()))
        planes = []
        for point, normal in zip(obs.plane_point, obs.plane_normal, strict=True):
            shape = p.createCollisionShape(
                p.GEOM_PLANE, planeNormal=np.asarray(normal, float).tolist(), physicsClientId=cid
            )
            planes.append(body(shape, point, identity))
        return solids, planes

    def evaluate(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Tool position, tool quaternion (x, y, z, w), d_o and d_self (m) at q."""
        p, cid, robot = self._p, self._client, self.robot
        for j, angle in zip(self._joints, q, strict=True):
            p.resetJointState(robot, j, float(angle), physicsClientId=cid)
        state = p.getLinkState(robot, self._tcp, computeForwardKinematics=True, physicsClientId=cid)
        d_o = math.inf
        for other, links in self._obstacle_queries:
            for point in p.getClosestPoints(robot, other, BULLET_MAX_DISTANCE, physicsClientId=cid):
                if point[3] in links:
                    d_o = min(d_o, point[8])
        d_self = math.inf
        for a, b in self._self_queries:
            for point in p.getClosestPoints(
                robot, robot, BULLET_MAX_DISTANCE, linkIndexA=a, linkIndexB=b, physicsClientId=cid
            ):
                d_self = min(d_self, point[8])
        quat = np.asarray(state[5], float)
        return np.asarray(state[4], float), quat if quat[3] >= 0 else -quat, d_o, d_self

    def close(self) -> None:
        """Disconnects the PyBullet client."""
        self._p.disconnect(physicsClientId=self._client)


def available(name: str) -> bool:
    """Whether a backend's simulator is installed (PyBullet is an optional benchmark extra)."""
    return name == "mujoco" or importlib.util.find_spec(name) is not None


def make_backend(name: str, scene: scenes.Scene) -> Backend:
    """Builds a backend by name (one of `BACKENDS`)."""
    if name == "mujoco":
        return MujocoBackend(scene)
    if name == "pybullet":
        return BulletBackend(scene)
    raise ValueError(f"unknown backend {name!r}; known: {BACKENDS}")


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def orientation_error(q_t: np.ndarray, q_g: np.ndarray) -> float:
    """Orientation error theta = 2 atan2(||v_rel||, |w_rel|), q_rel = q_t* q_g (eqs. 5-7), xyzw."""
    x1, y1, z1, w1 = q_t / _norm(q_t)
    x2, y2, z2, w2 = q_g / _norm(q_g)
    w = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    x = w1 * x2 - x1 * w2 - y1 * z2 + z1 * y2
    y = w1 * y2 + x1 * z2 - y1 * w2 - z1 * x2
    z = w1 * z2 - x1 * y2 + y1 * x2 - z1 * w2
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def reward_scalar(  # noqa: PLR0913
    cfg: reward.RewardConfig,
    d_prev: float,
    d_t: float,
    angle_prev: float,
    angle_t: float,
    q: np.ndarray,
    qdot: np.ndarray,
    step: int,
    path_length: float,
    d_o: float,
) -> float:
    """R (eqs. 9-17, plus td3x's R_v) of one step in plain Python, as `reward.composite_reward`.

    Args:
      cfg: reward constants (default forms: smoothness over all joints, "proximity" eq. 16).
      d_prev: d_{t-1} (m).
      d_t: d_t (m).
      angle_prev: angle_{t-1} (rad).
      angle_t: angle_t (rad).
      q: joint angles theta_k (rad).
      qdot: joint velocities theta_dot_k (rad/s).
      step: step_counter_t.
      path_length: path_length_t (m).
      d_o: min_i d_oi (m).

    Returns:
      R as a float.
    """
    a0 = cfg.alpha_initial
    alpha = a0 if d_t >= cfg.d_threshold else a0 * ((1 - a0) + a0 * d_t / cfg.d_threshold)
    r_a = cfg.w_a * (alpha * (d_prev - d_t) + (1 - alpha) * (angle_prev - angle_t))
    joints = len(q) if cfg.smoothness_joints == "all" else reward.PAPER_SMOOTHNESS_JOINTS
    r_s = -cfg.w_s * float(
        cfg.lambda_theta * np.dot(q[:joints], q[:joints])
        + cfg.lambda_v * np.dot(qdot[:joints], qdot[:joints])
    )
    steps = float(cfg.max_steps_one_episode)
    r_t = cfg.w_t * ((steps - step) / steps) ** 2
    r_l = cfg.w_l * ((cfg.rho - path_length) / cfg.rho) ** 2
    intrusion = max(cfg.r_W - d_o, 0.0)
    if d_o <= cfg.r_D:
        r_o = -cfg.collision_penalty
    elif cfg.obstacle_form == "proximity":
        r_o = -cfg.mu * intrusion
    else:
        r_o = -cfg.mu + intrusion
    arrived = np.abs(qdot).max() <= cfg.v_T
    reached = d_t <= cfg.r_T and angle_t <= cfg.theta_T and arrived and d_o > cfg.r_D
    r_suc = cfg.success_reward if reached else 0.0
    r_v = -cfg.w_v * max(1.0 - d_t / cfg.d_v, 0.0) * float(np.dot(qdot, qdot))
    return r_a + r_s + r_t + r_l + r_o + r_suc + r_v


class NativeEnv:
    """One simulation of the td3x task on a native backend, stepped from Python."""

    def __init__(self, task: NativeTask, backend: Backend, seed: int = 0):
        """Starts the first episode.

        Args:
          task: the problems, limits and reward constants.
          backend: the simulator.
          seed: seed of the problem draws.
        """
        self.task, self.backend = task, backend
        self._rng = np.random.default_rng(seed)
        self.obs = self.reset()

    def reset(self) -> np.ndarray:
        """Starts an episode on a random pool problem; returns its observation (eq. 1)."""
        t = self.task
        i = int(self._rng.integers(len(t.start_q)))
        self.q, self.qd = t.start_q[i].copy(), np.zeros_like(t.start_q[i])
        self.target_pos, self.target_quat = t.target_pos[i], t.target_quat[i]
        self.tool_pos, self.tool_quat, _, _ = self.backend.evaluate(self.q)
        self.d_t = _norm(self.tool_pos - self.target_pos)
        self.angle = orientation_error(self.tool_quat, self.target_quat)
        self.step_count, self.path_length = 0, 0.0
        return self._observation(False, False, False)

    def _observation(self, collision: bool, pos_ok: bool, pose_ok: bool) -> np.ndarray:
        return np.concatenate(
            [
                self.q,
                self.tool_pos,
                self.tool_quat,
                self.target_pos - self.tool_pos,
                [self.angle, collision, pos_ok, pose_ok],
            ]
        )

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """Advances one control period; resets after success, collision or the step limit.

        Args:
          action: joint-angle increments in [-1, 1] (clipped).

        Returns:
          (observation, reward, done); after done the observation is the fresh episode's.
        """
        t = self.task
        qd = np.minimum(np.maximum(action, -1.0), 1.0) * t.max_increment / t.dt
        low = np.maximum(-t.qd_max, self.qd - t.qdd_max * t.dt)
        qd = np.minimum(np.maximum(qd, low), np.minimum(t.qd_max, self.qd + t.qdd_max * t.dt))
        q = np.minimum(np.maximum(self.q + qd * t.dt, t.q_min), t.q_max)
        tool_pos, tool_quat, d_o, d_self = self.backend.evaluate(q)
        d_t = _norm(tool_pos - self.target_pos)
        angle = orientation_error(tool_quat, self.target_quat)
        step = self.step_count + 1
        path_length = self.path_length + _norm(tool_pos - self.tool_pos)
        d_eff = 0.0 if d_self <= t.self_margin else d_o
        cfg = t.reward
        r = reward_scalar(cfg, self.d_t, d_t, self.angle, angle, q, qd, step, path_length, d_eff)
        collision = d_eff <= cfg.r_D
        pos_ok, pose_ok = d_t <= cfg.r_T, angle <= cfg.theta_T
        self.q, self.qd, self.tool_pos, self.tool_quat = q, qd, tool_pos, tool_quat
        self.d_t, self.angle, self.step_count, self.path_length = d_t, angle, step, path_length
        arrived = np.abs(qd).max() <= cfg.v_T
        done = (pos_ok and pose_ok and arrived) or collision or step >= cfg.max_steps_one_episode
        self.obs = self.reset() if done else self._observation(collision, pos_ok, pose_ok)
        return self.obs, r, done


def time_steps(task: NativeTask, backend_name: str, steps: int, seed: int = 0) -> float:
    """Seconds one native env takes for ``steps`` random-action steps (construction excluded).

    Args:
      task: the native task.
      backend_name: one of `BACKENDS`.
      steps: env steps to time.
      seed: seed of the actions and problem draws.

    Returns:
      Wall-clock seconds of the stepping loop.
    """
    env = NativeEnv(task, make_backend(backend_name, scenes.load_scene(task.scene)), seed)
    actions = np.random.default_rng(seed + 1).uniform(-1.0, 1.0, (steps, len(task.q_min)))
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - t0


def _worker(task: NativeTask, backend_name: str, steps: int, seed: int, barrier, queue) -> None:
    env = NativeEnv(task, make_backend(backend_name, scenes.load_scene(task.scene)), seed)
    actions = np.random.default_rng(seed + 1).uniform(-1.0, 1.0, (steps, len(task.q_min)))
    barrier.wait()
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    queue.put(time.perf_counter() - t0)


def measure(
    task: NativeTask, backend_name: str, steps: int, workers: int = 1, timeout_s: float = 300.0
) -> dict[str, Any]:
    """Env steps/s of one native backend: one process, or ``workers`` processes at once.

    With several workers each process builds its own simulator, all start together (a barrier)
    and the figure is total steps / slowest worker's seconds.

    Args:
      task: the native task.
      backend_name: one of `BACKENDS`.
      steps: env steps per worker.
      workers: processes (1 runs in this process).
      timeout_s: how long the workers may take in all (start-up included).

    Returns:
      A results row: impl, scene, workers, steps, median_s (slowest worker), env_steps_per_s.

    Raises:
      RuntimeError: a worker died, or not all reported within ``timeout_s``; every worker is
        stopped first, so a broken backend cannot hang the caller. The message says how many
        workers had built their env (were waiting at the start barrier).
    """
    if workers == 1:
        seconds = time_steps(task, backend_name, steps)
    else:
        ctx = multiprocessing.get_context("spawn")
        barrier, queue = ctx.Barrier(workers), ctx.Queue()
        procs = [
            ctx.Process(target=_worker, args=(task, backend_name, steps, 10 * i, barrier, queue))
            for i in range(workers)
        ]
        for proc in procs:
            proc.start()
        try:
            seconds = max(_collect(procs, queue, timeout_s, f"native {backend_name}"))
        except RuntimeError as err:  # say whether they were stuck building or stepping
            raise RuntimeError(f"{err}; {barrier.n_waiting} had built their env") from None
    return {
        "impl": f"native-{backend_name}",
        "scene": Path(task.scene).stem,
        "mode": "kinematic",
        "num_envs": workers,
        "workers": workers,
        "steps": steps,
        "median_s": round(seconds, 4),
        "env_steps_per_s": round(workers * steps / seconds, 1),
    }


def _collect(procs: list, results, timeout_s: float, what: str) -> list[float]:
    """One result per worker from the ``results`` queue; joins the workers.

    Raises:
      RuntimeError: naming ``what``, when a worker exits without its result or time runs out.
    """
    deadline, times = time.monotonic() + timeout_s, []
    while len(times) < len(procs):
        try:
            times.append(results.get(timeout=1.0))
            continue
        except queue_module.Empty:
            pass
        failed = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
        if failed or time.monotonic() > deadline:
            for proc in procs:
                proc.terminate()
            why = f"worker exit codes {failed}" if failed else f"no result within {timeout_s:g} s"
            raise RuntimeError(f"{what}: {len(times)} of {len(procs)} workers reported ({why})")
    for proc in procs:
        proc.join()
    return times


def versions() -> dict[str, str]:
    """Versions of the native simulators (pybullet's when importable)."""
    out = {"mujoco": mujoco.__version__, "python": platform.python_version()}
    try:
        out["pybullet"] = importlib.metadata.version("pybullet")
    except importlib.metadata.PackageNotFoundError:
        out["pybullet"] = "absent"
    return out


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """CLI: native env steps/s per backend and worker count; returns the rows written."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="shelf")
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--workers", nargs="+", type=int, default=[1, os.cpu_count() or 1])
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per worker")
    parser.add_argument("--pool-size", type=int, default=1024)
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (open scene, 200 steps)")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    if args.smoke:
        args.scene, args.steps, args.pool_size, args.workers = "open", 200, 64, [1]
    from td3x.sim import env as env_lib

    task = task_from_env(env_lib.make_env(args.scene, pool_size=args.pool_size), args.scene)
    header = ", ".join(f"{k} {v}" for k, v in versions().items())
    print(header)
    rows = []
    for backend in [b for b in args.backends if available(b)]:
        for workers in args.workers:
            row = measure(task, backend, args.steps, workers)
            rows.append(row)
            print(f"{row['impl']:16s} workers {workers:3d} {row['env_steps_per_s']:12,.0f} steps/s")
    if args.json:
        Path(args.json).write_text(json.dumps({"environment": header, "rows": rows}, indent=2))
    return rows


if __name__ == "__main__":
    main()
