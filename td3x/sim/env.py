"""The paper's MDP as a vectorizable MJX environment with brax's Env API.

One env instance describes one scene; `reset` and `step` act on a single simulation and are vmapped
(or wrapped by `brax.envs.training.wrap`) to step thousands at once under ``jax.jit``.

Per step (eqs. 1-3, 9-17 of the paper):

1. The action ``a`` in [-1, 1]^6 is scaled to joint-angle increments (eq. 2), ``dq = a * max_increment``.
2. ``dq`` passes the Butterworth low-pass filter, whose state lives in the env state.
3. The kinematic constraints of eq. 3 project the filtered velocity ``dq / dt`` onto what the joint
   position, velocity and acceleration limits allow (`td3x.sim.limits`); the filter comes first so that
   nothing after the projection can break a limit.
4. ``kinematic`` mode sets the joint angles directly and runs forward kinematics (`mjx.kinematics`'
   recursion over the arm's joint tree, `EnvConfig.kinematics`); ``dynamic`` mode sends them as
   position-actuator targets and integrates MJX physics over the control period.
5. The tool pose, the distances d_t, theta (eqs. 4-7) and d_o (link capsules against obstacle
   primitives, `td3x.sim.geometry`) give the observation (eq. 1), the composite reward (eqs. 9-17,
   `td3x.sim.reward`) and termination.

Episode starts and targets come from a pool of valid problems drawn once, at construction, by
rejection sampling from the scene's joint boxes (collision-free starts; targets that are forward
kinematics of collision-free configurations, far enough from the start). Reset then costs a gather,
which keeps auto-reset under vmap cheap. With obstacle jitter on, the pool is drawn against obstacles
inflated by the largest jitter, so every problem stays valid under any jitter.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import io
import math
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from scipy.spatial.transform import Rotation

from td3x.sim.wrappers import Env, State

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints a notice when optional warp is absent
    from mujoco import mjx

from td3x.sim import filters, geometry, limits, reward, scenes

OBS_SIZE = 20
_POOL_BATCH = 512
_POOL_MAX_BATCHES = 64
_PAIRING_SHIFTS = 16
_RAY_POINTS = 24
_RAY_SPACING = 0.06
_RAY_NOISE = 0.3
_IK_DAMPING = 1e-4
_JACOBIAN_EPS = 1e-3
MODES = ("kinematic", "dynamic")
KINEMATICS = ("tree", "mjx")
METRIC_KEYS = (
    *reward.TERMS,
    "d_t", "angle", "d_o", "d_self", "collision", "position_reached", "pose_reached",
    "success", "nan", "path_length",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static environment settings; every field may be overridden in `make_env`.

    Attributes:
      mode: ``"kinematic"`` (the paper's: joint angles set directly, MJX forward kinematics) or
        ``"dynamic"`` (MJX physics, position actuators tracking the commanded angles).
      control_dt: control period in seconds (not published; 0.05 s = 20 Hz).
      max_increment: joint-angle increment (rad) that an action of 1 asks for; None means
        ``max_joint_velocity * control_dt``, so a full action asks for full speed.
      filter_order: Butterworth filter order; 0 switches the filter off.
      filter_cutoff_hz: Butterworth cutoff frequency in Hz (must be below ``0.5 / control_dt``).
      max_joint_velocity: per-joint override of the model's ``td3x_max_joint_velocity`` (rad/s).
      max_joint_acceleration: per-joint override of ``td3x_max_joint_acceleration`` (rad/s^2).
      reward: the composite reward's constants; its ``max_steps_one_episode`` is the step limit.
      self_collision_margin: non-adjacent arm capsules closer than this (m) are a collision.
      min_target_distance: least tool distance (m) between an episode's start and its target.
      obstacle_jitter: half-width (m) of the uniform per-episode shift of each obstacle (domain
        randomization); 0 keeps the scene fixed.
      observe_filter: append the Butterworth filter's delay lines, divided by the full-action
        increment, to the observation (after eq. 1's 20 floats), so that the policy sees the lag
        the filter adds; eq. 1 alone does not hold it. No effect with the filter off.
      pool_size: number of (start, target) problems drawn at construction.
      pool_seed: seed of that draw.
      start_curriculum: fraction of the training pool whose starts are moved near their
        targets, a reverse curriculum for confined scenes: backed out along the tool's approach
        axis, at least ``min_target_distance`` from the target, on a checked straight joint path,
        so the final approach is met early and its value propagates to far starts. Training only:
        `evaluation_env` and held-out problem sets use the scene's own starts.
      kinematics: how a step gets the tool pose and the link capsules from the joint angles.
        ``"tree"``: kinematic mode runs `mjx.kinematics`' own recursion over the arm's joint tree
        for the frames the env reads (`ArmReachEnv._tree_kinematics`), dynamic mode reads the
        frames the physics step's closing `mjx.kinematics` left in its data. ``"mjx"``: a fresh
        `mjx.kinematics` over the whole model in both modes (the former path; on a CPU about
        0.75 ms per env, most of a kinematic step). The two agree to float32 rounding (a few
        1e-7 m). A model with joints other than hinges and slides, or mocap bodies, uses
        ``"mjx"`` in kinematic mode.
    """

    mode: str = "kinematic"
    control_dt: float = 0.05
    max_increment: float | None = None
    filter_order: int = 2
    filter_cutoff_hz: float = 3.0
    max_joint_velocity: tuple[float, ...] | None = None
    max_joint_acceleration: tuple[float, ...] | None = None
    reward: reward.RewardConfig = dataclasses.field(default_factory=reward.RewardConfig)
    self_collision_margin: float = 0.0
    min_target_distance: float = 0.15
    obstacle_jitter: float = 0.0
    observe_filter: bool = False
    pool_size: int = 4096
    pool_seed: int = 0
    start_curriculum: float = 0.0
    kinematics: str = "tree"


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


@struct.dataclass
class ArmState:
    """Everything that evolves within an episode (brax's ``State.pipeline_state``).

    Attributes:
      q: joint angles (rad); in dynamic mode, the measured ones.
      qd: joint velocities (rad/s).
      q_cmd: the commanded joint angles after the constraint projection (rad).
      qd_cmd: the commanded joint velocities (rad/s), which the acceleration limit acts on.
      filter_state: the Butterworth filter's delay lines.
      problem: the episode's start and target.
      obstacles: the episode's obstacles (jittered when domain randomization is on).
      tool_pos: tool position (m).
      tool_quat: tool orientation (x, y, z, w).
      d_t: distance from tool to target (m), eq. 4.
      angle: orientation error (rad), eq. 7.
      path_length: tool path length travelled so far in the episode (m).
      step: control steps taken in the episode.
      data: the MJX simulation state (dynamic mode only, else None).
    """

    q: jax.Array
    qd: jax.Array
    q_cmd: jax.Array
    qd_cmd: jax.Array
    filter_state: filters.FilterState
    problem: Problem
    obstacles: geometry.Obstacles
    tool_pos: jax.Array
    tool_quat: jax.Array
    d_t: jax.Array
    angle: jax.Array
    path_length: jax.Array
    step: jax.Array
    data: mjx.Data | None


@struct.dataclass
class Kinematics:
    """Tool pose and link capsules at one configuration."""

    tool_pos: jax.Array
    tool_quat: jax.Array
    capsules: geometry.Capsules


class ArmReachEnv(Env):
    """The FR5 reach-a-pose task in a confined cell (brax Env API)."""

    def __init__(self, scene: scenes.Scene, config: EnvConfig):
        """Builds the env; prefer `td3x.make_env`.

        Args:
          scene: the parsed scene.
          config: the static settings.
        """
        if config.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got '{config.mode}'")
        if config.control_dt <= 0:
            raise ValueError(f"control_dt must be positive, got {config.control_dt}")
        if config.pool_size < 1:
            raise ValueError(f"pool_size must be at least 1, got {config.pool_size}")
        if config.obstacle_jitter < 0:
            raise ValueError(f"obstacle_jitter must be >= 0, got {config.obstacle_jitter}")
        if not 0.0 <= config.start_curriculum <= 1.0:
            raise ValueError(f"start_curriculum must be in [0, 1], got {config.start_curriculum}")
        if config.kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, got '{config.kinematics}'")
        self.scene = scene
        self.config = config
        model = scene.model
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self._substeps = max(1, round(config.control_dt / model.opt.timestep))
        self._mjx_model = mjx.put_model(model)
        self.limits = limits.limits_from_model(
            model, scene.joint_ids, config.max_joint_velocity, config.max_joint_acceleration
        )
        qd_max = np.asarray(self.limits.qd_max)
        increment = (
            qd_max * config.control_dt if config.max_increment is None else config.max_increment
        )
        self._max_increment = jnp.asarray(np.broadcast_to(increment, qd_max.shape), jnp.float32)
        self.filter = (
            filters.make_butterworth(
                config.filter_order, config.filter_cutoff_hz, config.control_dt
            )
            if config.filter_order > 0
            else filters.identity_filter()
        )
        sections = self.filter.sos.shape[0]
        self._filter_obs_size = 2 * sections * qd_max.size if config.observe_filter else 0
        self._obstacles = jax.tree.map(jnp.asarray, scene.obstacles)
        self._capsule_geoms = jnp.asarray(scene.capsule_geoms)
        self._capsule_radius = jnp.asarray(scene.capsule_radius, jnp.float32)
        self._capsule_half = jnp.asarray(scene.capsule_half_length, jnp.float32)
        self._obstacle_capsules = jnp.asarray(scene.obstacle_capsules)
        self._plane_mask = jnp.asarray(scene.plane_mask)
        self._self_pairs = jnp.asarray(scene.self_pairs)
        self._tree = (
            _joint_tree(self._mjx_model, model, scene) if config.kinematics == "tree" else None
        )
        self._batch_distances = jax.jit(jax.vmap(self._distances, in_axes=(0, None)))
        self._scene_pool = self._draw_pool()
        self.pool = (
            self._curriculum_pool(self._scene_pool)
            if config.start_curriculum > 0
            else self._scene_pool
        )

    # -- brax Env API ------------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        """20 floats: A (6 angles), P (3 position + 4 quaternion), D (3 + 1), T (3 flags).

        With ``observe_filter``, the filter's delay lines follow (2 per section and joint).
        """
        return OBS_SIZE + self._filter_obs_size

    @property
    def action_size(self) -> int:
        """One joint-angle increment per joint."""
        return self.scene.num_joints

    @property
    def dt(self) -> float:
        """The control period in seconds."""
        return self.config.control_dt

    @property
    def backend(self) -> str:
        """The simulator behind the env."""
        return "mjx"

    @property
    def max_steps(self) -> int:
        """The episode step limit (the reward's ``max_steps_one_episode``)."""
        return int(self.config.reward.max_steps_one_episode)

    def reset(self, rng: jax.Array) -> State:
        """Starts an episode on a problem drawn from the pool, obstacles jittered if configured.

        Args:
          rng: a PRNG key (``jax.random.PRNGKey``).

        Returns:
          The episode's first state.
        """
        k_problem, k_jitter = jax.random.split(rng)
        index = jax.random.randint(k_problem, (), 0, self.pool.start_q.shape[0])
        problem = jax.tree.map(lambda x: x[index], self.pool)
        return self._start(problem, self._jittered_obstacles(k_jitter))

    def reset_to(self, start_q, target_pos, target_quat=None) -> State:
        """Starts an episode on a given problem, checked in Python first.

        Args:
          start_q: start joint angles (rad), inside the joint limits and collision-free.
          target_pos: target tool position (m), inside the arm's reach and above the floor.
          target_quat: target orientation (x, y, z, w); None keeps the start orientation.

        Returns:
          The episode's first state.

        Raises:
          ValueError: an input has the wrong shape, a joint is out of its limits, the start is in
            collision, or the target lies outside the workspace.
        """
        start_q = np.asarray(start_q, dtype=np.float32)
        target_pos = np.asarray(target_pos, dtype=np.float32)
        n = self.action_size
        if start_q.shape != (n,):
            raise ValueError(f"start_q must have shape ({n},), got {start_q.shape}")
        if target_pos.shape != (3,) or not np.all(np.isfinite(target_pos)):
            raise ValueError(f"target_pos must be 3 finite numbers, got {target_pos}")
        low, high = np.asarray(self.limits.q_min), np.asarray(self.limits.q_max)
        bad = np.flatnonzero((start_q < low) | (start_q > high))
        if bad.size:
            raise ValueError(
                f"start_q joint(s) {list(bad + 1)} outside their limits [{low}, {high}]"
            )
        reach = self._reach()
        offset = np.linalg.norm(target_pos - self._shoulder())
        if offset > reach or target_pos[2] < 0:
            raise ValueError(
                f"target_pos {target_pos.tolist()} is outside the workspace: {offset:.3f} m from "
                f"the shoulder (reach {reach:.3f} m), z must be >= 0"
            )
        kin = jax.tree.map(lambda x: jnp.asarray(x[0]), self._native_kinematics(start_q[None]))
        d_o, d_self = self._distances(kin.capsules, self._obstacles)
        if not (
            float(d_o) > self.config.reward.r_D
            and float(d_self) > self.config.self_collision_margin
        ):
            raise ValueError(f"start_q {start_q.tolist()} is in collision (d_o {float(d_o):.3f} m)")
        quat = kin.tool_quat if target_quat is None else jnp.asarray(target_quat, jnp.float32)
        if quat.shape != (4,):
            raise ValueError(f"target_quat must be (x, y, z, w), got shape {quat.shape}")
        problem = Problem(
            start_q=jnp.asarray(start_q),
            target_q=jnp.asarray(start_q),
            target_pos=jnp.asarray(target_pos),
            target_quat=quat / jnp.linalg.norm(quat),
            start_pos=kin.tool_pos,
            start_quat=kin.tool_quat,
        )
        return self._start(problem, self._obstacles)

    def reset_to_problem(
        self, problem: Problem, obstacles: geometry.Obstacles | None = None
    ) -> State:
        """Starts an episode on a given problem, jittable and vmappable (no checks).

        Args:
          problem: the start and target, e.g. one row of `pool` or of a saved problem set.
          obstacles: the episode's obstacle layout; None keeps the scene's own.

        Returns:
          The episode's first state.
        """
        return self._start(problem, self._obstacles if obstacles is None else obstacles)

    @property
    def obstacles(self) -> geometry.Obstacles:
        """The scene's obstacles as arrays (without jitter)."""
        return self._obstacles

    @functools.cached_property
    def evaluation_env(self) -> ArmReachEnv:
        """This env on the scene's own starts (``start_curriculum`` off): what runs are scored on.

        It shares everything with this env but the pool: the one drawn before the curriculum moved
        any start (same targets, unmoved starts equal).
        """
        if self.config.start_curriculum == 0:
            return self
        plain = copy.copy(self)
        plain.config = dataclasses.replace(self.config, start_curriculum=0.0)
        plain.pool = self._scene_pool
        return plain

    def configuration_distances(
        self, qs: np.ndarray, obstacles: geometry.Obstacles | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """d_o and the self-collision distance at many joint configurations, for planners.

        Forward kinematics runs in native MuJoCo (fast on a CPU, no compile per batch size); the
        distances are the same jitted functions the step uses, so a planner and the env agree on
        what a collision is.

        Args:
          qs: joint configurations, shape (B, n) (rad).
          obstacles: the layout to check against; None means the scene's own.

        Returns:
          (d_o, d_self), each of shape (B,) in metres.
        """
        qs = np.asarray(qs, np.float32).reshape(-1, self.action_size)
        # Padded to a power of two so that planners' varying batch sizes compile a few times only.
        size = max(16, 1 << max(0, len(qs) - 1).bit_length())
        padded = np.concatenate([qs, np.repeat(qs[:1], size - len(qs), axis=0)])
        kin = self._native_kinematics(padded)
        d_o, d_self = self._batch_distances(
            kin.capsules, self._obstacles if obstacles is None else obstacles
        )
        return np.asarray(d_o)[: len(qs)], np.asarray(d_self)[: len(qs)]

    def configurations_free(
        self, qs: np.ndarray, obstacles: geometry.Obstacles | None = None
    ) -> np.ndarray:
        """Whether each configuration is inside the joint limits and collision-free.

        Collision-free uses the env's own test: d_o > r_D and self-distance > the margin.

        Args:
          qs: joint configurations, shape (B, n) (rad).
          obstacles: the layout to check against; None means the scene's own.

        Returns:
          A bool array of shape (B,).
        """
        qs = np.asarray(qs, np.float32).reshape(-1, self.action_size)
        d_o, d_self = self.configuration_distances(qs, obstacles)
        low, high = np.asarray(self.limits.q_min), np.asarray(self.limits.q_max)
        inside = np.all((qs >= low) & (qs <= high), axis=1)
        return (
            inside & (d_o > self.config.reward.r_D) & (d_self > self.config.self_collision_margin)
        )

    def tool_poses(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool positions (B, 3) in m and quaternions (B, 4) (x, y, z, w) at configurations (B, n)."""
        kin = self._native_kinematics(np.asarray(qs, np.float32).reshape(-1, self.action_size))
        return kin.tool_pos, kin.tool_quat

    def tool_jacobians(self, qs: np.ndarray) -> np.ndarray:
        """Geometric tool Jacobians (linear; angular), (B, 6, n), by forward differences.

        Args:
          qs: joint configurations, shape (B, n) (rad).
        """
        qs = np.asarray(qs, np.float64).reshape(-1, self.action_size)
        b, n = qs.shape
        probes = qs[:, None] + np.concatenate([np.zeros((1, n)), _JACOBIAN_EPS * np.eye(n)])
        pos, quat = self.tool_poses(probes.reshape(-1, n))
        pos = pos.reshape(b, n + 1, 3).astype(np.float64)
        rot = Rotation.from_quat(quat.astype(np.float64))
        base = Rotation.from_quat(np.repeat(quat.reshape(b, n + 1, 4)[:, 0], n + 1, axis=0))
        angular = (rot * base.inv()).as_rotvec().reshape(b, n + 1, 3)
        jac = np.concatenate([pos[:, 1:] - pos[:, :1], angular[:, 1:]], axis=-1)
        return jac.transpose(0, 2, 1) / _JACOBIAN_EPS

    def step(self, state: State, action: jax.Array) -> State:
        """Advances one control period.

        Args:
          state: the current state.
          action: joint-angle increments in [-1, 1] (values outside are clipped).

        Returns:
          The next state; ``done`` is 1 on success, collision, a non-finite simulation or the step
          limit, and ``info`` holds ``termination`` and ``truncation`` apart.
        """
        if action.shape[-1:] != (self.action_size,):
            raise ValueError(
                f"action must have a trailing dimension of {self.action_size} (one increment per "
                f"joint), got shape {action.shape}"
            )
        prev: ArmState = state.pipeline_state
        increment = jnp.clip(action, -1.0, 1.0) * self._max_increment
        filtered, filter_state = filters.apply(self.filter, prev.filter_state, increment)
        dt = self.config.control_dt
        q_cmd, qd_cmd = limits.step_positions(
            self.limits, prev.q_cmd, prev.qd_cmd, filtered / dt, dt
        )
        if self.config.mode == "kinematic":
            q, qd, data = q_cmd, qd_cmd, None
            kin = self._kinematics(q)
        else:
            data = self._simulate(prev.data, q_cmd)  # ends with mjx.kinematics at data.qpos
            q, qd = data.qpos, data.qvel
            kin = (
                self._read_kinematics(data)
                if self.config.kinematics == "tree"
                else self._mjx_kinematics(q)
            )
        arm = ArmState(
            q=q,
            qd=qd,
            q_cmd=q_cmd,
            qd_cmd=qd_cmd,
            filter_state=filter_state,
            problem=prev.problem,
            obstacles=prev.obstacles,
            tool_pos=kin.tool_pos,
            tool_quat=kin.tool_quat,
            d_t=jnp.linalg.norm(kin.tool_pos - prev.problem.target_pos),
            angle=geometry.orientation_error(kin.tool_quat, prev.problem.target_quat),
            path_length=prev.path_length + jnp.linalg.norm(kin.tool_pos - prev.tool_pos),
            step=prev.step + 1,
            data=data,
        )
        d_o, d_self = self._distances(kin.capsules, prev.obstacles)
        hit_self = d_self <= self.config.self_collision_margin
        d_eff = jnp.where(hit_self, 0.0, d_o)
        cfg = self.config.reward
        total, terms = reward.composite_reward(
            cfg,
            d_prev=prev.d_t,
            d_t=arm.d_t,
            angle_prev=prev.angle,
            angle_t=arm.angle,
            q=q,
            qdot=qd,
            step=arm.step,
            path_length=arm.path_length,
            d_o=d_eff,
        )
        collision = reward.in_collision(cfg, d_eff)
        pos_ok, pose_ok = reward.reached_flags(cfg, arm.d_t, arm.angle)
        obs = self._observation(arm, collision, pos_ok, pose_ok)
        finite = _all_finite((obs, total, q, qd, d_eff))
        success = pos_ok & pose_ok & reward.arrived_flag(cfg, qd) & ~collision
        terminated = success | collision | ~finite
        truncated = (arm.step >= self.max_steps) & ~terminated
        metrics = dict(terms)
        metrics.update(
            d_t=arm.d_t,
            angle=arm.angle,
            d_o=d_o,
            d_self=d_self,
            collision=collision,
            position_reached=pos_ok,
            pose_reached=pose_ok,
            success=success,
            nan=~finite,
            path_length=arm.path_length,
        )
        # A non-finite simulation ends its episode with zero reward, a finite observation (the last
        # one) and the previous arm state, so nothing non-finite can reach a learner.
        metrics = {k: jnp.where(finite, v, 0.0).astype(jnp.float32) for k, v in metrics.items()}
        metrics["nan"] = (~finite).astype(jnp.float32)
        info = dict(state.info)
        info.update(
            termination=terminated.astype(jnp.float32), truncation=truncated.astype(jnp.float32)
        )
        return State(
            pipeline_state=jax.tree.map(lambda new, old: jnp.where(finite, new, old), arm, prev),
            obs=jnp.where(finite, obs, state.obs),
            reward=jnp.where(finite, total, 0.0).astype(jnp.float32),
            done=(terminated | truncated).astype(jnp.float32),
            metrics=metrics,
            info=info,
        )

    # -- pieces ---------------------------------------------------------------------------------

    def _start(self, problem: Problem, obstacles: geometry.Obstacles) -> State:
        n = self.action_size
        zeros = jnp.zeros(n, jnp.float32)
        data = None
        if self.config.mode == "dynamic":
            data = mjx.make_data(self._mjx_model)
            qpos = data.qpos.at[self.scene.qpos_adr].set(problem.start_q)
            data = data.replace(qpos=qpos, ctrl=problem.start_q)
        arm = ArmState(
            q=problem.start_q,
            qd=zeros,
            q_cmd=problem.start_q,
            qd_cmd=zeros,
            filter_state=filters.init_state(self.filter, n),
            problem=problem,
            obstacles=obstacles,
            tool_pos=problem.start_pos,
            tool_quat=problem.start_quat,
            d_t=jnp.linalg.norm(problem.start_pos - problem.target_pos),
            angle=geometry.orientation_error(problem.start_quat, problem.target_quat),
            path_length=jnp.zeros((), jnp.float32),
            step=jnp.zeros((), jnp.int32),
            data=data,
        )
        false = jnp.zeros((), bool)
        obs = self._observation(arm, false, false, false)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=arm,
            obs=obs,
            reward=zero,
            done=zero,
            metrics={k: zero for k in METRIC_KEYS},
            info={"termination": zero, "truncation": zero},
        )

    def _observation(self, arm: ArmState, collision, pos_ok, pose_ok) -> jax.Array:
        """Eq. 1: s_t = [A, P, D, T], then the scaled filter state if observed."""
        flags = jnp.stack([collision, pos_ok, pose_ok]).astype(jnp.float32)
        delta = arm.problem.target_pos - arm.tool_pos
        parts = [arm.q, arm.tool_pos, arm.tool_quat, delta, arm.angle[None], flags]
        if self._filter_obs_size:
            parts.append((arm.filter_state.z / self._max_increment).reshape(-1))
        return jnp.concatenate(parts).astype(jnp.float32)

    def _kinematics(self, q: jax.Array) -> Kinematics:
        """Forward kinematics: tool pose and world-frame link capsules.

        `_tree_kinematics`, unless `EnvConfig.kinematics` is ``"mjx"`` or the model has joints
        other than hinges and slides or mocap bodies: then `_mjx_kinematics`. The two agree to
        float32 rounding.
        """
        if self._tree is not None:
            return self._tree_kinematics(q)
        return self._mjx_kinematics(q)

    def _tree_kinematics(self, q: jax.Array) -> Kinematics:
        """`mjx.kinematics`' recursion, for the bodies and frames the env reads only.

        Body by body from the root, as `mjx.kinematics` does (its formulas, with MJX's (w, x, y, z)
        quaternions): ``pos = pos_parent + rotate(body_pos, quat_parent)``, ``quat = quat_parent *
        body_quat``, then each hinge turns ``quat`` about its axis through its anchor and each slide
        shifts ``pos`` along its axis; geom and site frames as `mjx.kinematics` forms them. Only
        the ancestors of the capsule geoms and the tool site are visited, and only those frames
        are formed. Results agree with `_mjx_kinematics` to float32 rounding (at most 3e-7 m and
        3e-7 in the quaternion on the bundled scenes). Each body's pose passes an optimization
        barrier: without one, XLA:CPU fuses the whole chain into each consumer and re-evaluates it
        per output element, which is what made `mjx.kinematics` about 0.75 ms per env on a CPU,
        most of a kinematic step (see `benchmarks/profile_epoch.py`).
        """
        tree = self._tree
        pos, quat = self._tree_body_frames(q)

        def frame(body_pos, body_quat, local_pos, local_quat):  # support.local_to_global
            world = body_pos + geometry.quat_rotate_wxyz(local_pos, body_quat)
            return world, geometry.quat_wxyz_to_mat(geometry.quat_mul_wxyz(body_quat, local_quat))

        site_pos, site_mat = frame(
            pos[tree.site_body], quat[tree.site_body], tree.site_pos, tree.site_quat
        )
        at_geoms = [jnp.stack([x[int(b)] for b in tree.geom_body]) for x in (pos, quat)]
        xpos, mats = jax.vmap(frame)(*at_geoms, tree.geom_pos, tree.geom_quat)
        axis = mats[:, :, 2]
        half = self._capsule_half[:, None] * axis
        quat_tool = geometry.mat_to_quat_wxyz(site_mat)
        return Kinematics(
            tool_pos=site_pos,
            tool_quat=geometry.quat_wxyz_to_xyzw(quat_tool),
            capsules=geometry.Capsules(a=xpos - half, b=xpos + half, radius=self._capsule_radius),
        )

    def _tree_body_frames(self, q: jax.Array) -> tuple[dict[int, jax.Array], dict[int, jax.Array]]:
        """World positions and (w, x, y, z) quaternions of the world body and the tree's chain.

        Args:
          q: the env's joint angles, shape (n,).

        Returns:
          Body id -> position (3,) and body id -> quaternion (4,), as `mjx.kinematics` leaves them
          in ``xpos`` and ``xquat``, for body 0 and every body of `_JointTree.chain`.
        """
        tree = self._tree
        pos, quat = {0: tree.body_pos[0]}, {0: tree.body_quat[0]}
        for body, parent, joints in tree.chain:
            p = pos[parent] + geometry.quat_rotate_wxyz(tree.body_pos[body], quat[parent])
            r = geometry.quat_mul_wxyz(quat[parent], tree.body_quat[body])
            for joint, index, hinge in joints:  # qpos - qpos0; 0 for joints the env leaves at qpos0
                offset = q[index] - tree.qpos0[joint] if index >= 0 else jnp.float32(0.0)
                if hinge:
                    anchor = geometry.quat_rotate_wxyz(tree.jnt_pos[joint], r) + p
                    r = geometry.quat_mul_wxyz(
                        r, geometry.axis_angle_to_quat_wxyz(tree.jnt_axis[joint], offset)
                    )
                    p = anchor - geometry.quat_rotate_wxyz(tree.jnt_pos[joint], r)
                else:
                    p = p + geometry.quat_rotate_wxyz(tree.jnt_axis[joint], r) * offset
            pos[body], quat[body] = jax.lax.optimization_barrier((p, r))
        return pos, quat

    def _mjx_kinematics(self, q: jax.Array) -> Kinematics:
        """Forward kinematics through `mjx.kinematics` (every body, geom and site)."""
        data = mjx.make_data(self._mjx_model)
        data = data.replace(qpos=data.qpos.at[self.scene.qpos_adr].set(q))
        data = mjx.kinematics(self._mjx_model, data)
        return self._read_kinematics(data)

    def _read_kinematics(self, data: mjx.Data) -> Kinematics:
        site = self.scene.tcp_site
        quat = geometry.mat_to_quat_wxyz(data.site_xmat[site].reshape(3, 3))
        xpos = data.geom_xpos[self._capsule_geoms]
        axis = data.geom_xmat[self._capsule_geoms].reshape(-1, 3, 3)[:, :, 2]
        half = self._capsule_half[:, None] * axis
        return Kinematics(
            tool_pos=data.site_xpos[site],
            tool_quat=geometry.quat_wxyz_to_xyzw(quat),
            capsules=geometry.Capsules(a=xpos - half, b=xpos + half, radius=self._capsule_radius),
        )

    def _simulate(self, data: mjx.Data, q_cmd: jax.Array) -> mjx.Data:
        """Dynamic mode: position actuators track ``q_cmd`` over one control period."""
        data = data.replace(ctrl=q_cmd)

        def substep(d, _):
            return mjx.step(self._mjx_model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self._substeps)
        return mjx.kinematics(self._mjx_model, data)

    def _distances(self, caps: geometry.Capsules, obstacles: geometry.Obstacles):
        """d_o over the moving capsules and the self-collision distance over the listed pairs."""
        return self._clearance(caps, obstacles), geometry.self_collision_distance(
            caps, self._self_pairs
        )

    def _clearance(self, caps: geometry.Capsules, obstacles: geometry.Obstacles) -> jax.Array:
        moving = jax.tree.map(lambda x: x[self._obstacle_capsules], caps)
        return geometry.min_obstacle_distance(moving, obstacles, self._plane_mask)

    def _jittered_obstacles(self, key: jax.Array) -> geometry.Obstacles:
        jitter = self.config.obstacle_jitter
        if jitter == 0:
            return self._obstacles
        obs = self._obstacles
        k_s, k_c, k_b = jax.random.split(key, 3)

        def shift(k, n):
            return jax.random.uniform(k, (n, 3), minval=-jitter, maxval=jitter)

        ds, dc, db = (
            shift(k_s, obs.sphere_pos.shape[0]),
            shift(k_c, obs.capsule_a.shape[0]),
            shift(k_b, obs.box_pos.shape[0]),
        )
        return obs.replace(
            sphere_pos=obs.sphere_pos + ds,
            capsule_a=obs.capsule_a + dc,
            capsule_b=obs.capsule_b + dc,
            box_pos=obs.box_pos + db,
        )

    def _shoulder(self) -> np.ndarray:
        model, data = self.scene.model, mujoco.MjData(self.scene.model)
        mujoco.mj_kinematics(model, data)
        return data.xpos[model.jnt_bodyid[self.scene.joint_ids[1]]].copy()

    def _reach(self) -> float:
        """Largest tool distance from the shoulder over the joint limits (sampled, plus 1%)."""
        model, data = self.scene.model, mujoco.MjData(self.scene.model)
        low, high = self.scene.model.jnt_range[self.scene.joint_ids].T
        rng, shoulder, best = np.random.default_rng(0), self._shoulder(), 0.0
        for _ in range(256):
            data.qpos[self.scene.qpos_adr] = rng.uniform(low, high)
            mujoco.mj_kinematics(model, data)
            best = max(best, float(np.linalg.norm(data.site_xpos[self.scene.tcp_site] - shoulder)))
        return 1.01 * best

    # -- the problem pool --------------------------------------------------------------------

    def _inflated_obstacles(self) -> geometry.Obstacles:
        """The obstacles grown by the largest jitter shift (sqrt(3) * jitter); planes never move.

        A problem valid against these stays valid under any jitter.
        """
        grow = math.sqrt(3.0) * self.config.obstacle_jitter
        obs = self._obstacles
        return obs.replace(
            sphere_radius=obs.sphere_radius + grow,
            capsule_radius=obs.capsule_radius + grow,
            box_half=obs.box_half + grow,
        )

    def _draw_pool(self) -> Problem:
        """Rejection-samples ``pool_size`` valid (start, target) problems.

        Candidates come from the PRNG key ``pool_seed``; their forward kinematics runs in native
        MuJoCo (float64, no compile) and their distances through the same jitted functions the
        step uses.
        """
        cfg, scene = self.config, self.scene
        inflated = self._inflated_obstacles()
        margin = cfg.reward.r_D
        k_start, k_target = jax.random.split(jax.random.PRNGKey(cfg.pool_seed))
        distances = self._batch_distances
        start = self._sample_valid(
            distances, k_start, scene.start_low, scene.start_high, inflated, margin, "start"
        )
        target = self._sample_valid(
            distances, k_target, scene.target_low, scene.target_high, inflated, margin, "target"
        )
        # Pair start i with target i + k for the first k that puts the target far enough away.
        n = cfg.pool_size
        shifts = (np.arange(n)[:, None] + np.arange(_PAIRING_SHIFTS)[None, :]) % n
        gap = np.linalg.norm(start[1][:, None, :] - target[1][shifts], axis=-1)
        far = gap >= cfg.min_target_distance
        keep = np.flatnonzero(far.any(axis=1))
        if keep.size == 0:
            raise ValueError(
                f"scene '{scene.name}': no target lies min_target_distance="
                f"{cfg.min_target_distance} m from any start; lower it or widen the joint boxes"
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

    def _curriculum_pool(self, pool: Problem) -> Problem:
        """``pool`` with a ``start_curriculum`` fraction of its starts moved near their targets.

        A reverse curriculum: each moved row casts a ray from its target configuration along the
        joint direction that backs the tool out along its approach axis (orientation held, from
        `tool_jacobians`), bent by a random direction of weight ``_RAY_NOISE``, with
        ``_RAY_POINTS`` points ``_RAY_SPACING`` rad apart (clipped to the joint limits). The row
        starts at one of the points before the ray's first collision, drawn uniformly among those
        whose tool is at least ``min_target_distance`` from the target; a row with none keeps its
        start. So the near starts lie in the confined region (a cubby) that far starts must enter,
        each joined to its target by a checked straight joint path. The draw uses its own key:
        the rest of the pool equals the one drawn without a curriculum.
        """
        cfg = self.config
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(cfg.pool_seed), 1), 3)
        chosen = np.asarray(jax.random.uniform(keys[0], (cfg.pool_size,))) < cfg.start_curriculum
        rows = np.flatnonzero(chosen)
        q_t, goal, quat_t = (
            np.asarray(x)[rows] for x in (pool.target_q, pool.target_pos, pool.target_quat)
        )
        n = q_t.shape[-1]
        axis = Rotation.from_quat(quat_t).as_matrix()[:, :, 2]
        twist = np.concatenate([-axis, np.zeros_like(axis)], axis=-1)[..., None]
        back = damped_least_squares(self.tool_jacobians(q_t), twist, _IK_DAMPING)[..., 0]
        noise = np.asarray(jax.random.normal(keys[1], q_t.shape))
        direction = _unit(_unit(back) + _RAY_NOISE * _unit(noise))
        low, high = np.asarray(self.limits.q_min), np.asarray(self.limits.q_max)
        reach = _RAY_SPACING * np.arange(1, _RAY_POINTS + 1)[None, :, None]
        points = np.clip(q_t[:, None] + reach * direction[:, None], low, high).astype(np.float32)
        points = points.reshape(-1, n)
        kin = self._native_kinematics(points)
        distances = self._batch_distances(kin.capsules, self._inflated_obstacles())
        d_o, d_self = (np.asarray(d) for d in distances)
        free = (d_o > cfg.reward.r_D) & (d_self > cfg.self_collision_margin)
        gap = np.linalg.norm(kin.tool_pos - np.repeat(goal, _RAY_POINTS, axis=0), axis=-1)
        eligible = np.cumprod(free.reshape(rows.size, _RAY_POINTS), axis=1).astype(bool) & (
            gap.reshape(rows.size, _RAY_POINTS) >= cfg.min_target_distance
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

    def _sample_valid(
        self, distances, key, low, high, obstacles: geometry.Obstacles, margin: float, what: str
    ) -> list[np.ndarray]:
        """``pool_size`` collision-free configurations from a joint box: (q, tool_pos, tool_quat)."""
        found: list[list[np.ndarray]] = []
        count = 0
        # Enough batches for an acceptance rate down to 1/8 (the bundled scenes have >= 1/2).
        batches = max(_POOL_MAX_BATCHES, math.ceil(8 * self.config.pool_size / _POOL_BATCH))
        for _ in range(batches):
            key, k_batch = jax.random.split(key)
            q = np.asarray(
                jax.random.uniform(k_batch, (_POOL_BATCH, len(low)), minval=low, maxval=high)
            )
            kin = self._native_kinematics(q)
            d_o, d_self = (np.asarray(d) for d in distances(kin.capsules, obstacles))
            valid = (d_o > margin) & (d_self > self.config.self_collision_margin)
            found.append([q[valid], kin.tool_pos[valid], kin.tool_quat[valid]])
            count += int(valid.sum())
            if count >= self.config.pool_size:
                return [
                    np.concatenate(col)[: self.config.pool_size] for col in zip(*found, strict=True)
                ]
        raise ValueError(
            f"scene '{self.scene.name}': only {count} collision-free {what} configurations in "
            f"{batches * _POOL_BATCH} samples of its {what} joint box (need pool_size="
            f"{self.config.pool_size}); check td3x_{what}_qlow/qhigh"
        )

    def _native_kinematics(self, qs: np.ndarray) -> Kinematics:
        """`_kinematics` for a batch (B, n) in native MuJoCo, as float32 numpy arrays."""
        scene = self.scene
        model, data = scene.model, mujoco.MjData(scene.model)
        pos, mats, xpos, xmat = [], [], [], []
        for q in qs:
            data.qpos[scene.qpos_adr] = q
            mujoco.mj_kinematics(model, data)
            pos.append(data.site_xpos[scene.tcp_site].copy())
            mats.append(data.site_xmat[scene.tcp_site].copy())
            xpos.append(data.geom_xpos[scene.capsule_geoms].copy())
            xmat.append(data.geom_xmat[scene.capsule_geoms].copy())
        quat = np.zeros((len(qs), 4))
        for i, m in enumerate(mats):
            mujoco.mju_mat2Quat(quat[i], m)
        quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)
        axis = np.stack(xmat).reshape(len(qs), -1, 3, 3)[..., 2]
        half = scene.capsule_half_length[None, :, None] * axis
        centre = np.stack(xpos)
        f32 = np.float32
        return Kinematics(
            tool_pos=np.stack(pos).astype(f32),
            tool_quat=quat[:, [1, 2, 3, 0]].astype(f32),
            capsules=geometry.Capsules(
                a=(centre - half).astype(f32),
                b=(centre + half).astype(f32),
                radius=np.broadcast_to(
                    scene.capsule_radius, (len(qs), len(scene.capsule_radius))
                ).astype(f32),
            ),
        )


@dataclasses.dataclass(frozen=True)
class _JointTree:
    """What `ArmReachEnv._tree_kinematics` reads of the model, as float32 constants.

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


def _joint_tree(mjx_model: mjx.Model, model: mujoco.MjModel, scene: scenes.Scene):
    """The `_JointTree` of a model with hinge and slide joints only and no mocap body, else None.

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
    return _JointTree(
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


def damped_least_squares(jac: np.ndarray, error: np.ndarray, damping: float) -> np.ndarray:
    """The joint step ``J^T (J J^T + damping I)^-1 error`` (batched over leading axes).

    Args:
      jac: Jacobians, shape (..., 6, n).
      error: pose errors or twists, shape (..., 6, k).
      damping: the damping factor (>= 0).
    """
    jac_t = np.swapaxes(jac, -1, -2)
    return jac_t @ np.linalg.solve(jac @ jac_t + damping * np.eye(jac.shape[-2]), error)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _all_finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def make_env(
    scene: str | os.PathLike = "open", mode: str = "kinematic", **overrides
) -> ArmReachEnv:
    """Builds the environment for a bundled scene name or a user's MJCF file.

    Args:
      scene: a name from `td3x.list_scenes()` or the path of an MJCF file.
      mode: ``"kinematic"`` or ``"dynamic"``.
      **overrides: any `EnvConfig` field; a `reward.RewardConfig` goes in ``reward=``.

    Returns:
      The env (single simulation; vmap it or wrap it with `brax.envs.training.wrap`).

    Raises:
      ValueError: an unknown scene, a malformed MJCF, or an unknown or invalid override.
    """
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown env option(s) {unknown}; known: {sorted(fields)}")
    config = EnvConfig(mode=mode, **overrides)
    return ArmReachEnv(scenes.load_scene(scene), config)
