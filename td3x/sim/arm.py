"""The arm in its cell: clearance to the obstacles and to itself, and the collision test.

`Arm` holds what decides a collision: the link capsules checked against obstacles, those checked
against planes (the floor), the self-collision pairs, the danger radius r_D and the self-collision
margin. Its `distances` is the jittable d_o (eq. 8, link capsules against obstacle primitives) and
self-distance of the env's step; the other methods run at many configurations at once, forward
kinematics in native MuJoCo (fast on a CPU, no compile per batch size) and distances through the
same jitted function, for problem draws, planners and scoring, so that a planner and the env agree
on what a collision is.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from td3x.sim import geometry, limits, scenes
from td3x.sim.kinematics import ArmKinematics

_JACOBIAN_EPS = 1e-3


def padded_size(count: int) -> int:
    """The batch a host-side check of ``count`` configurations is padded to.

    A power of two, at least 16, so that planners' and scorers' varying batch sizes compile a few
    times only.
    """
    return max(16, 1 << max(0, count - 1).bit_length())


class Arm:
    """One scene's arm: its collision test and the checks planners make with it."""

    def __init__(
        self,
        kinematics: ArmKinematics,
        joint_limits: limits.JointLimits,
        r_D: float,
        self_collision_margin: float,
    ):
        """Reads the collision pieces from the kinematics' scene, once.

        Args:
          kinematics: the scene's forward kinematics.
          joint_limits: the joint limits (eq. 3).
          r_D: the danger radius (m): a configuration with d_o <= r_D collides (eq. 16).
          self_collision_margin: non-adjacent capsules closer than this (m) collide.
        """
        scene = kinematics.scene
        self.kinematics = kinematics
        self.scene: scenes.Scene = scene
        self.limits = joint_limits
        self.r_D = r_D
        self.self_collision_margin = self_collision_margin
        self.obstacles = jax.tree.map(jnp.asarray, scene.obstacles)
        self._obstacle_capsules = jnp.asarray(scene.obstacle_capsules)
        self._plane_mask = jnp.asarray(scene.plane_mask)
        self._self_pairs = jnp.asarray(scene.self_pairs)
        self.batch_distances = jax.jit(jax.vmap(self.distances, in_axes=(0, None)))

    def distances(
        self, caps: geometry.Capsules, obstacles: geometry.Obstacles
    ) -> tuple[jax.Array, jax.Array]:
        """d_o over the moving capsules and the self-collision distance over the listed pairs.

        Jittable; `batch_distances` is it vmapped over a batch of capsules.
        """
        return self.clearance(caps, obstacles), geometry.self_collision_distance(
            caps, self._self_pairs
        )

    def clearance(self, caps: geometry.Capsules, obstacles: geometry.Obstacles) -> jax.Array:
        """d_o (eq. 8): the least distance of a moving capsule to an obstacle (+inf without one)."""
        return jnp.min(self.capsule_clearances(caps, obstacles), initial=jnp.inf)

    def capsule_clearances(
        self, caps: geometry.Capsules, obstacles: geometry.Obstacles
    ) -> jax.Array:
        """Each obstacle-checked capsule's least distance to an obstacle (m, +inf without one).

        In the order of the scene's ``obstacle_capsules``; `clearance` is their minimum.
        """
        moving = jax.tree.map(lambda x: x[self._obstacle_capsules], caps)
        return geometry.capsules_obstacles_distances(moving, obstacles, self._plane_mask)

    def pair_distances(self, caps: geometry.Capsules) -> jax.Array:
        """The distance of each self-collision pair, in the order of the scene's ``self_pairs``."""
        return geometry.capsule_pair_distances(caps, self._self_pairs)

    def configuration_distances(
        self, qs: np.ndarray, obstacles: geometry.Obstacles | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """d_o and the self-collision distance at many joint configurations.

        Args:
          qs: joint configurations, shape (B, n) (rad).
          obstacles: the layout to check against; None means the scene's own.

        Returns:
          (d_o, d_self), each of shape (B,) in metres.
        """
        _, _, d_o, d_self = self.poses_and_distances(qs, obstacles)
        return d_o, d_self

    def poses_and_distances(
        self, qs: np.ndarray, obstacles: geometry.Obstacles | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`tool_poses` and `configuration_distances` from one forward-kinematics pass.

        Args:
          qs: joint configurations, shape (B, n) (rad).
          obstacles: the layout to check against; None means the scene's own.

        Returns:
          (tool_pos (B, 3) m, tool_quat (B, 4) (x, y, z, w), d_o (B,) m, d_self (B,) m).
        """
        qs = np.asarray(qs, np.float32).reshape(-1, self.scene.num_joints)
        padded = np.concatenate([qs, np.repeat(qs[:1], padded_size(len(qs)) - len(qs), axis=0)])
        kin = self.kinematics.native(padded)
        d_o, d_self = self.batch_distances(
            kin.capsules, self.obstacles if obstacles is None else obstacles
        )
        count = len(qs)
        return (
            kin.tool_pos[:count],
            kin.tool_quat[:count],
            np.asarray(d_o)[:count],
            np.asarray(d_self)[:count],
        )

    def collision_free(self, d_o: np.ndarray, d_self: np.ndarray) -> np.ndarray:
        """The env's collision test on distances: d_o > r_D and self-distance > the margin."""
        return (d_o > self.r_D) & (d_self > self.self_collision_margin)

    def configurations_free(
        self, qs: np.ndarray, obstacles: geometry.Obstacles | None = None
    ) -> np.ndarray:
        """Whether each configuration is inside the joint limits and collision-free.

        Args:
          qs: joint configurations, shape (B, n) (rad).
          obstacles: the layout to check against; None means the scene's own.

        Returns:
          A bool array of shape (B,).
        """
        qs = np.asarray(qs, np.float32).reshape(-1, self.scene.num_joints)
        d_o, d_self = self.configuration_distances(qs, obstacles)
        low, high = np.asarray(self.limits.q_min), np.asarray(self.limits.q_max)
        inside = np.all((qs >= low) & (qs <= high), axis=1)
        return inside & self.collision_free(d_o, d_self)

    def tool_poses(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool positions (B, 3) in m and quaternions (B, 4) (x, y, z, w) at configurations (B, n)."""
        qs = np.asarray(qs, np.float32).reshape(-1, self.scene.num_joints)
        kin = self.kinematics.native(qs)
        return kin.tool_pos, kin.tool_quat

    def tool_jacobians(self, qs: np.ndarray) -> np.ndarray:
        """Geometric tool Jacobians (linear; angular), (B, 6, n), by forward differences.

        Args:
          qs: joint configurations, shape (B, n) (rad).
        """
        qs = np.asarray(qs, np.float64).reshape(-1, self.scene.num_joints)
        b, n = qs.shape
        probes = qs[:, None] + np.concatenate([np.zeros((1, n)), _JACOBIAN_EPS * np.eye(n)])
        pos, quat = self.tool_poses(probes.reshape(-1, n))
        pos = pos.reshape(b, n + 1, 3).astype(np.float64)
        rot = Rotation.from_quat(quat.astype(np.float64))
        base = Rotation.from_quat(np.repeat(quat.reshape(b, n + 1, 4)[:, 0], n + 1, axis=0))
        angular = (rot * base.inv()).as_rotvec().reshape(b, n + 1, 3)
        jac = np.concatenate([pos[:, 1:] - pos[:, :1], angular[:, 1:]], axis=-1)
        return jac.transpose(0, 2, 1) / _JACOBIAN_EPS

    def shoulder(self) -> np.ndarray:
        """The shoulder's position (the second joint's body) at the model's default pose (m)."""
        model, data = self.scene.model, mujoco.MjData(self.scene.model)
        mujoco.mj_kinematics(model, data)
        return data.xpos[model.jnt_bodyid[self.scene.joint_ids[1]]].copy()

    def reach(self) -> float:
        """Largest tool distance from the shoulder over the joint limits (sampled, plus 1%)."""
        model, data = self.scene.model, mujoco.MjData(self.scene.model)
        low, high = model.jnt_range[self.scene.joint_ids].T
        rng, shoulder, best = np.random.default_rng(0), self.shoulder(), 0.0
        for _ in range(256):
            data.qpos[self.scene.qpos_adr] = rng.uniform(low, high)
            mujoco.mj_kinematics(model, data)
            best = max(best, float(np.linalg.norm(data.site_xpos[self.scene.tcp_site] - shoulder)))
        return 1.01 * best


def damped_least_squares(jac: np.ndarray, error: np.ndarray, damping: float) -> np.ndarray:
    """The joint step ``J^T (J J^T + damping I)^-1 error`` (batched over leading axes).

    Args:
      jac: Jacobians, shape (..., 6, n).
      error: pose errors or twists, shape (..., 6, k).
      damping: the damping factor (>= 0).
    """
    jac_t = np.swapaxes(jac, -1, -2)
    return jac_t @ np.linalg.solve(jac @ jac_t + damping * np.eye(jac.shape[-2]), error)
