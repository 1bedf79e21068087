"""Forward kinematics of a scene's arm: the tool pose and the world-frame link capsules.

`ArmKinematics` is built once per scene and gives the same answer three ways, which agree to
float32 rounding (a few 1e-7 m):

- ``forward(q)``, jittable, for the env's step: `mjx.kinematics`' own recursion over the arm's
  joint tree for the frames td3x reads (``"tree"``, the default), or a fresh `mjx.kinematics` over
  the whole model (``"mjx"``; used for models with joints other than hinges and slides, or mocap
  bodies);
- ``from_data(data)``: the frames an `mjx.Data` already holds (after a physics step);
- ``native(qs)``: native MuJoCo over a batch of configurations, in float64 with no compile, for
  problem draws, planners and scoring (`td3x.sim.arm`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from td3x.sim import geometry, rotations, scenes

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints a notice when optional warp is absent
    from mujoco import mjx

KINEMATICS: tuple[str, ...] = ("tree", "mjx")
"""The jittable forward-kinematics paths (`td3x.sim.env.EnvConfig.kinematics`)."""


@struct.dataclass
class Kinematics:
    """Tool pose and link capsules at one configuration.

    Attributes:
      tool_pos: tool position, world frame (m).
      tool_quat: tool orientation, quaternion (x, y, z, w).
      capsules: the arm's collision capsules in world coordinates.
    """

    tool_pos: jax.Array
    tool_quat: jax.Array
    capsules: geometry.Capsules


@dataclasses.dataclass(frozen=True)
class JointTree:
    """What the tree recursion reads of the model, as float32 constants.

    Attributes:
      chain: (body, parent, joints) for the ancestors of the capsule geoms and the tool site,
        parents first; joints lists (joint id, index in the env's joint vector or -1 for a joint
        left at qpos0, is hinge) in the body's order.
      qpos0: each joint's default position (qpos0 at its address).
      body_pos, body_quat, jnt_pos, jnt_axis: the model's body frames and joint anchors and axes.
      geom_body, geom_pos, geom_quat: the capsule geoms' bodies and local frames.
      site_body, site_pos, site_quat: the tool site's body and local frame.
    """

    chain: tuple[tuple[int, int, tuple[tuple[int, int, bool], ...]], ...]
    qpos0: np.ndarray
    body_pos: np.ndarray
    body_quat: np.ndarray
    jnt_pos: np.ndarray
    jnt_axis: np.ndarray
    geom_body: np.ndarray
    geom_pos: np.ndarray
    geom_quat: np.ndarray
    site_body: int
    site_pos: np.ndarray
    site_quat: np.ndarray


def joint_tree(
    mjx_model: mjx.Model, model: mujoco.MjModel, scene: scenes.Scene
) -> JointTree | None:
    """The `JointTree` of a model with hinge and slide joints only and no mocap body, else None.

    Constants come from the MJX model, so they are the float32 values `mjx.kinematics` uses.
    """
    supported = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    if model.nmocap or not all(int(t) in supported for t in model.jnt_type):
        return None
    f32 = functools.partial(np.asarray, dtype=np.float32)
    geoms = np.asarray(scene.capsule_geoms)
    site = int(scene.tcp_site)
    driven = {int(adr): k for k, adr in enumerate(scene.qpos_adr)}
    needed: set[int] = set()
    for body in [*model.geom_bodyid[geoms], model.site_bodyid[site]]:
        while body > 0 and int(body) not in needed:
            needed.add(int(body))
            body = model.body_parentid[body]
    chain = tuple(
        (
            body,
            int(model.body_parentid[body]),
            tuple(
                (
                    int(j),
                    driven.get(int(model.jnt_qposadr[j]), -1),
                    int(model.jnt_type[j]) == supported[0],
                )
                for j in np.flatnonzero(model.jnt_bodyid == body)
            ),
        )
        for body in sorted(needed)  # MuJoCo numbers a parent before its children
    )
    return JointTree(
        chain=chain,
        qpos0=f32(mjx_model.qpos0)[model.jnt_qposadr],
        body_pos=f32(mjx_model.body_pos),
        body_quat=f32(mjx_model.body_quat),
        jnt_pos=f32(mjx_model.jnt_pos),
        jnt_axis=f32(mjx_model.jnt_axis),
        geom_body=np.asarray(model.geom_bodyid[geoms]),
        geom_pos=f32(mjx_model.geom_pos)[geoms],
        geom_quat=f32(mjx_model.geom_quat)[geoms],
        site_body=int(model.site_bodyid[site]),
        site_pos=f32(mjx_model.site_pos)[site],
        site_quat=f32(mjx_model.site_quat)[site],
    )


def _ancestors(model: mujoco.MjModel, body: int) -> frozenset[int]:
    """`body` and the bodies above it, up to (not including) the world body."""
    chain = set()
    while body > 0:
        chain.add(body)
        body = int(model.body_parentid[body])
    return frozenset(chain)


def autodiff_jacobian(
    pose: Callable[[jax.Array], tuple[jax.Array, jax.Array]], q: jax.Array
) -> jax.Array:
    """The tool's geometric Jacobian (6, n) by forward-mode autodiff of a pose function.

    Args:
      pose: joint angles -> (tool position (3,), quaternion (4,) (x, y, z, w)), jittable.
      q: the joint angles (n,).

    Returns:
      Rows 0-2 d(position)/dq; rows 3-5 omega per unit joint speed, ``2 vec(dquat ⊗ quat*)``.
    """
    _, quat = pose(q)
    dpos, dquat = jax.jacfwd(pose)(q)
    conj = rotations.quat_conjugate_xyzw(quat)
    angular = jax.vmap(lambda d: 2.0 * rotations.quat_mul_xyzw(d, conj)[:3], in_axes=1, out_axes=1)
    return jnp.concatenate([dpos, angular(dquat)], axis=0)


def _local_to_global(
    body_pos: jax.Array, body_quat: jax.Array, local_pos: jax.Array, local_quat: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A body-fixed frame's world position and rotation matrix (mjx's ``local_to_global``)."""
    world = body_pos + rotations.quat_rotate_wxyz(local_pos, body_quat)
    return world, rotations.quat_wxyz_to_mat(rotations.quat_mul_wxyz(body_quat, local_quat))


class ArmKinematics:
    """One scene's forward kinematics: jittable (tree or mjx), from MJX data, or native MuJoCo."""

    def __init__(self, scene: scenes.Scene, mjx_model: mjx.Model, path: str = "tree"):
        """Reads what the kinematics needs from the scene, once.

        Args:
          scene: the parsed scene.
          mjx_model: its MJX model (the float32 constants the jitted paths use).
          path: ``"tree"`` or ``"mjx"`` (`KINEMATICS`); ``"tree"`` falls back to ``"mjx"`` for a
            model the tree recursion does not cover.

        Raises:
          ValueError: an unknown path.
        """
        if path not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, got '{path}'")
        self.scene = scene
        self._mjx_model = mjx_model
        self.tree = joint_tree(mjx_model, scene.model, scene) if path == "tree" else None
        self._tool_chain = _ancestors(scene.model, int(scene.model.site_bodyid[scene.tcp_site]))
        self._capsule_geoms = jnp.asarray(scene.capsule_geoms)
        self._capsule_radius = jnp.asarray(scene.capsule_radius, jnp.float32)
        self._capsule_half = jnp.asarray(scene.capsule_half_length, jnp.float32)

    def forward(self, q: jax.Array) -> Kinematics:
        """Forward kinematics at joint angles q (n,), jittable.

        `tree_forward`, unless the path is ``"mjx"`` or the model has joints other than hinges
        and slides or mocap bodies: then `mjx_forward`. The two agree to float32 rounding.
        """
        if self.tree is not None:
            return self.tree_forward(q)
        return self.mjx_forward(q)

    def tree_forward(self, q: jax.Array) -> Kinematics:
        """`mjx.kinematics`' recursion, for the bodies and frames the env reads only.

        Body by body from the root, as `mjx.kinematics` does (its formulas, with MJX's (w, x, y, z)
        quaternions): ``pos = pos_parent + rotate(body_pos, quat_parent)``, ``quat = quat_parent *
        body_quat``, then each hinge turns ``quat`` about its axis through its anchor and each slide
        shifts ``pos`` along its axis; geom and site frames as `mjx.kinematics` forms them. Only
        the ancestors of the capsule geoms and the tool site are visited, and only those frames
        are formed. Results agree with `mjx_forward` to float32 rounding (at most 3e-7 m and
        3e-7 in the quaternion on the bundled scenes). Each body's pose passes an optimization
        barrier: without one, XLA:CPU fuses the whole chain into each consumer and re-evaluates it
        per output element, which is what made `mjx.kinematics` about 0.75 ms per env on a CPU,
        most of a kinematic step (see `benchmarks/profile_epoch.py`).
        """
        tree = self.tree
        pos, quat = self.tree_body_frames(q)
        tool_pos, tool_quat = self._tree_tool_pose(pos, quat)
        at_geoms = [jnp.stack([x[int(b)] for b in tree.geom_body]) for x in (pos, quat)]
        xpos, mats = jax.vmap(_local_to_global)(*at_geoms, tree.geom_pos, tree.geom_quat)
        axis = mats[:, :, 2]
        half = self._capsule_half[:, None] * axis
        return Kinematics(
            tool_pos=tool_pos,
            tool_quat=tool_quat,
            capsules=geometry.Capsules(a=xpos - half, b=xpos + half, radius=self._capsule_radius),
        )

    def _tree_tool_pose(
        self, pos: dict[int, jax.Array], quat: dict[int, jax.Array]
    ) -> tuple[jax.Array, jax.Array]:
        """The tool site's world position and (x, y, z, w) quaternion from the tree's body frames."""
        tree = self.tree
        site_pos, site_mat = _local_to_global(
            pos[tree.site_body], quat[tree.site_body], tree.site_pos, tree.site_quat
        )
        return site_pos, rotations.quat_wxyz_to_xyzw(rotations.mat_to_quat_wxyz(site_mat))

    def tree_body_frames(self, q: jax.Array) -> tuple[dict[int, jax.Array], dict[int, jax.Array]]:
        """World positions and (w, x, y, z) quaternions of the world body and the tree's chain.

        Args:
          q: the env's joint angles, shape (n,).

        Returns:
          Body id -> position (3,) and body id -> quaternion (4,), as `mjx.kinematics` leaves them
          in ``xpos`` and ``xquat``, for body 0 and every body of `JointTree.chain`.
        """
        pos, quat, _ = self._tree_recursion(q)
        return pos, quat

    def _tree_recursion(
        self, q: jax.Array
    ) -> tuple[dict[int, jax.Array], dict[int, jax.Array], list[tuple[Any, ...]]]:
        """`tree_body_frames`, and per driven joint (body, index, is hinge, world anchor, axis)."""
        tree = self.tree
        pos, quat = {0: tree.body_pos[0]}, {0: tree.body_quat[0]}
        axes = []
        for body, parent, joints in tree.chain:
            p = pos[parent] + rotations.quat_rotate_wxyz(tree.body_pos[body], quat[parent])
            r = rotations.quat_mul_wxyz(quat[parent], tree.body_quat[body])
            for joint, index, hinge in joints:  # qpos - qpos0; 0 for joints the env leaves at qpos0
                offset = q[index] - tree.qpos0[joint] if index >= 0 else jnp.float32(0.0)
                axis = rotations.quat_rotate_wxyz(tree.jnt_axis[joint], r)
                if hinge:
                    anchor = rotations.quat_rotate_wxyz(tree.jnt_pos[joint], r) + p
                    r = rotations.quat_mul_wxyz(
                        r, rotations.axis_angle_to_quat_wxyz(tree.jnt_axis[joint], offset)
                    )
                    p = anchor - rotations.quat_rotate_wxyz(tree.jnt_pos[joint], r)
                else:
                    anchor = p
                    p = p + axis * offset
                if index >= 0:
                    axes.append((body, index, hinge, anchor, axis))
            pos[body], quat[body] = jax.lax.optimization_barrier((p, r))
        return pos, quat, axes

    def tool_jacobian(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The tool's position, (x, y, z, w) quaternion and geometric Jacobian (6, n) at q.

        The Jacobian's rows are the tool's linear velocity, then its world angular velocity, per
        unit joint speed. On the tree path it comes from one pass of the recursion: a hinge's
        column is ``[axis x (tool - anchor); axis]`` and a slide's ``[axis; 0]``, from the joint's
        world axis and anchor, and a joint off the tool's chain has a zero column; otherwise it is
        `autodiff_jacobian` through `forward`. The two agree to float32 rounding.
        """
        if self.tree is None:

            def pose(x):
                kin = self.forward(x)
                return kin.tool_pos, kin.tool_quat

            return *pose(q), autodiff_jacobian(pose, q)
        pos, quat, axes = self._tree_recursion(q)
        tool, tool_quat = self._tree_tool_pose(pos, quat)
        columns = [jnp.zeros(6, q.dtype)] * q.shape[-1]
        for body, index, hinge, anchor, axis in axes:
            if body not in self._tool_chain:
                continue
            linear = jnp.cross(axis, tool - anchor) if hinge else axis
            angular = axis if hinge else jnp.zeros_like(axis)
            columns[index] = jnp.concatenate([linear, angular])
        return tool, tool_quat, jnp.stack(columns, axis=1)

    def mjx_forward(self, q: jax.Array) -> Kinematics:
        """Forward kinematics through `mjx.kinematics` (every body, geom and site)."""
        data = mjx.make_data(self._mjx_model)
        data = data.replace(qpos=data.qpos.at[self.scene.qpos_adr].set(q))
        data = mjx.kinematics(self._mjx_model, data)
        return self.from_data(data)

    def from_data(self, data: mjx.Data) -> Kinematics:
        """The tool pose and capsules of the frames an `mjx.Data` holds (after `mjx.kinematics`)."""
        site = self.scene.tcp_site
        quat = rotations.mat_to_quat_wxyz(data.site_xmat[site].reshape(3, 3))
        xpos = data.geom_xpos[self._capsule_geoms]
        axis = data.geom_xmat[self._capsule_geoms].reshape(-1, 3, 3)[:, :, 2]
        half = self._capsule_half[:, None] * axis
        return Kinematics(
            tool_pos=data.site_xpos[site],
            tool_quat=rotations.quat_wxyz_to_xyzw(quat),
            capsules=geometry.Capsules(a=xpos - half, b=xpos + half, radius=self._capsule_radius),
        )

    def native(self, qs: np.ndarray) -> Kinematics:
        """`forward` for a batch (B, n) in native MuJoCo, as float32 numpy arrays."""
        scene = self.scene
        model, data = scene.model, mujoco.MjData(scene.model)
        site, geoms, adr = scene.tcp_site, scene.capsule_geoms, scene.qpos_adr
        n = len(qs)
        pos, mats = np.empty((n, 3)), np.empty((n, 9))
        centre, xmat = np.empty((n, len(geoms), 3)), np.empty((n, len(geoms), 9))
        # MjData's arrays are views of its buffers: bound once, they read each mj_kinematics'
        # result without the per-access cost (most of this loop's time when looked up each step).
        qpos, site_xpos, site_xmat = data.qpos, data.site_xpos, data.site_xmat
        geom_xpos, geom_xmat = data.geom_xpos, data.geom_xmat
        for i in range(n):
            qpos[adr] = qs[i]
            mujoco.mj_kinematics(model, data)
            pos[i], mats[i] = site_xpos[site], site_xmat[site]
            centre[i], xmat[i] = geom_xpos[geoms], geom_xmat[geoms]
        quat = np.zeros((n, 4))
        for i in range(n):
            mujoco.mju_mat2Quat(quat[i], mats[i])
        quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)
        axis = xmat.reshape(n, len(geoms), 3, 3)[..., 2]
        half = scene.capsule_half_length[None, :, None] * axis
        f32 = np.float32
        return Kinematics(
            tool_pos=pos.astype(f32),
            tool_quat=quat[:, [1, 2, 3, 0]].astype(f32),
            capsules=geometry.Capsules(
                a=(centre - half).astype(f32),
                b=(centre + half).astype(f32),
                radius=np.broadcast_to(
                    scene.capsule_radius, (len(qs), len(scene.capsule_radius))
                ).astype(f32),
            ),
        )
