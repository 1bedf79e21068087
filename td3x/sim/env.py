"""The paper's MDP as a vectorizable MJX environment with brax's Env API.

One env instance describes one scene; `reset` and `step` act on a single simulation and are vmapped
(or wrapped by `brax.envs.training.wrap`) to step thousands at once under ``jax.jit``.

Per step (eqs. 1-3, 9-17 of the paper):

1. The action ``a`` in [-1, 1]^6 is scaled to joint-angle increments (eq. 2), ``dq = a * max_increment``.
2. ``dq`` passes the Butterworth low-pass filter (`td3x.sim.filters`), whose state lives in the env
   state.
3. The kinematic constraints of eq. 3 project the filtered velocity ``dq / dt`` onto what the joint
   position, velocity and acceleration limits allow (`td3x.sim.limits`), after an optional jerk
   limit (`EnvConfig.max_joint_jerk`); the filter comes first so that nothing after the
   projection can break a limit. With `EnvConfig.shield` the safety shield (`td3x.sim.shield`)
   then takes the step only if braking from it is verified collision-free, else it brakes.
4. ``kinematic`` mode sets the joint angles directly and runs forward kinematics
   (`td3x.sim.kinematics`); ``dynamic`` mode sends them as position-actuator targets and integrates
   MJX physics over the control period.
5. The tool pose, the distances d_t, theta (eqs. 4-7) and d_o (link capsules against obstacle
   primitives, `td3x.sim.arm`) give the observation (eq. 1, `td3x.sim.observation`), the composite
   reward (eqs. 9-17, `td3x.sim.reward`) and termination.

Episodes start from a pool of valid problems drawn once, at construction (`td3x.sim.problem_pool`).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import io
import math
import os
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from td3x.sim import (
    criteria,
    env_config,
    filters,
    geometry,
    limits,
    observation,
    problem_pool,
    reward,
    rotations,
    scenes,
    servo,
    shield,
)
from td3x.sim.arm import Arm
from td3x.sim.env_config import EnvConfig
from td3x.sim.env_state import METRIC_KEYS, ArmState, EnvParams, StepStatus
from td3x.sim.kinematics import ArmKinematics
from td3x.sim.problem_pool import Problem
from td3x.sim.servo import ServoConfig
from td3x.sim.wrappers import ENV_PARAMS_KEY, Env, State

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints a notice when optional warp is absent
    from mujoco import mjx

GOAL_POSE_TOL = 1e-3
"""How far `ArmReachEnv.reset_to`'s target_q may leave the target pose: m and rad alike."""


class ArmReachEnv(Env):
    """The FR5 reach-a-pose task in a confined cell (brax Env API)."""

    def __init__(self, scene: scenes.Scene, config: EnvConfig):
        """Builds the env; prefer `td3x.make_env`.

        Args:
          scene: the parsed scene.
          config: the static settings.
        """
        env_config.check(config)
        self.scene = scene
        self.config = config
        model = scene.model
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        self._substeps = max(1, round(config.control_dt / model.opt.timestep))
        self._mjx_model = mjx.put_model(model)
        self.physics = (
            env_config.resolve_physics(config.physics) if config.mode == "dynamic" else None
        )
        self._physics_model = _warp_model(model) if self.physics == "warp" else self._mjx_model
        self._shared_fields = _warp_shared_fields() if self.physics == "warp" else frozenset()
        self.limits = limits.limits_from_model(
            model, scene.joint_ids, config.max_joint_velocity, config.max_joint_acceleration
        )
        qd_max = np.asarray(self.limits.qd_max)
        increment = (
            qd_max * config.control_dt if config.max_increment is None else config.max_increment
        )
        self._max_increment = jnp.asarray(np.broadcast_to(increment, qd_max.shape), jnp.float32)
        self._brake_horizon = (
            limits.brake_horizon(self.limits, config.max_joint_jerk, config.control_dt)
            if config.max_joint_jerk < math.inf
            else 0
        )
        self.filter = (
            filters.make_butterworth(
                config.filter_order, config.filter_cutoff_hz, config.control_dt
            )
            if config.filter_order > 0
            else filters.identity_filter()
        )
        self.observation_fields = observation.expand(config.observation)
        self.kinematics = ArmKinematics(scene, self._mjx_model, config.kinematics)
        self.arm = Arm(
            self.kinematics, self.limits, config.reward.r_D, config.self_collision_margin
        )
        self.shield = self._make_shield() if config.shield else None
        clear_way = config.servo is not None and config.servo.clear_path_nodes
        self._path_check = self._make_shield() if clear_way else None
        self._scene_pool = problem_pool.draw_pool(
            self.arm,
            config.pool_size,
            config.pool_seed,
            config.min_target_distance,
            config.obstacle_jitter,
        )
        self.pool = (
            problem_pool.curriculum_pool(
                self.arm,
                self._scene_pool,
                config.start_curriculum,
                config.pool_seed,
                config.min_target_distance,
                config.obstacle_jitter,
            )
            if config.start_curriculum > 0
            else self._scene_pool
        )

    # -- brax Env API ------------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        """The length of the observation: 20 floats for eq. 1 (`td3x.sim.observation`).

        A (6 angles), P (3 position + 4 quaternion), D (3 + 1), T (3 flags); the other fields of
        `EnvConfig.observation` follow (``"markov"``: 6 velocities, 2 filter lines per section and
        joint, 6 previous increments).
        """
        sections = self.filter.sos.shape[0]
        return observation.observation_size(self.observation_fields, self.action_size, sections)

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

    @property
    def params(self) -> EnvParams:
        """The env's own reward constants and filter (`EnvConfig.reward`, the designed filter)."""
        return EnvParams(reward=self.config.reward, filter=self.filter)

    def tightened(self, params: EnvParams, level: jax.Array) -> EnvParams:
        """``params`` with the task's tolerances a curriculum ``level`` in [0, 1] along, jittable.

        Each of r_T, theta_T and v_T runs geometrically from `EnvConfig.curriculum_start` (level
        0; never tighter than the final value) to ``params``' own (level 1); an infinite (free)
        final value stays free.
        """
        final = params.reward
        tolerances = {}
        for name, loose in zip(
            ("r_T", "theta_T", "v_T"), self.config.curriculum_start, strict=True
        ):
            end = jnp.asarray(getattr(final, name), jnp.float32)
            start = jnp.maximum(jnp.float32(loose), end)
            value = end * (start / end) ** (1.0 - level)
            tolerances[name] = jnp.where(jnp.isinf(end), end, value)
        return params.replace(reward=final.replace(**tolerances))

    def params_with(
        self, reward_values: Mapping[str, float], filter_cutoff_hz: float | None = None
    ) -> EnvParams:
        """This env's parameters with other reward constants and filter cutoff, as arrays.

        Stack those of several runs along a leading axis to train them in one program (they go
        into the env states' ``info``, `td3x.sim.wrappers.with_env_params`).

        Args:
          reward_values: `reward.SHAPING_FIELDS` to replace; the task's own fields
            (`reward.TASK_FIELDS`) and the static ones stay the env's.
          filter_cutoff_hz: the Butterworth cutoff (Hz) at the env's order and control period;
            None keeps the env's.

        Returns:
          The parameters, every float a float32 array.

        Raises:
          ValueError: a field that is not a shaping constant, a cutoff for an env without a
            filter, or a value `RewardConfig` or `filters.make_butterworth` refuses.
        """
        fixed = sorted(set(reward_values) - set(reward.SHAPING_FIELDS))
        if fixed:
            raise ValueError(
                f"reward fields {fixed} are not shaping constants (`reward.SHAPING_FIELDS`): "
                "they are the env's own, build an env with them"
            )
        cfg = self.config.reward.replace(**reward_values)
        filt = self.filter
        if filter_cutoff_hz is not None:
            if self.config.filter_order == 0:
                raise ValueError("filter_cutoff_hz needs a filter: this env's filter_order is 0")
            filt = filters.make_butterworth(
                self.config.filter_order, filter_cutoff_hz, self.config.control_dt
            )
        return jax.tree.map(
            lambda x: jnp.asarray(x, jnp.float32), EnvParams(reward=cfg, filter=filt)
        )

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
        obstacles = problem_pool.jittered_obstacles(
            self.obstacles, self.config.obstacle_jitter, k_jitter
        )
        return self._start(problem, obstacles)

    def reset_to(self, start_q, target_pos, target_quat=None, target_q=None) -> State:
        """Starts an episode on a given problem, checked in Python first.

        Args:
          start_q: start joint angles (rad), inside the joint limits and collision-free.
          target_pos: target tool position (m), inside the arm's reach and above the floor.
          target_quat: target orientation (x, y, z, w); None keeps the start orientation.
          target_q: joint angles of the target pose (`Problem.target_q`, within `GOAL_POSE_TOL`
            of it), needed where the env observes ``goal_joint_error``; None elsewhere (the
            problem then holds start_q there, which nothing reads).

        Returns:
          The episode's first state.

        Raises:
          ValueError: an input has the wrong shape, a joint is out of its limits, the start is in
            collision, the target lies outside the workspace, or target_q is missing where it is
            observed or does not reach the target pose.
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
        reach = self.arm.reach()
        offset = np.linalg.norm(target_pos - self.arm.shoulder())
        if offset > reach or target_pos[2] < 0:
            raise ValueError(
                f"target_pos {target_pos.tolist()} is outside the workspace: {offset:.3f} m from "
                f"the shoulder (reach {reach:.3f} m), z must be >= 0"
            )
        kin = jax.tree.map(lambda x: jnp.asarray(x[0]), self.kinematics.native(start_q[None]))
        d_o, d_self = self.arm.distances(kin.capsules, self.obstacles)
        if not self.arm.collision_free(float(d_o), float(d_self)):
            raise ValueError(f"start_q {start_q.tolist()} is in collision (d_o {float(d_o):.3f} m)")
        quat = kin.tool_quat if target_quat is None else jnp.asarray(target_quat, jnp.float32)
        if quat.shape != (4,):
            raise ValueError(f"target_quat must be (x, y, z, w), got shape {quat.shape}")
        goal_q = self._checked_goal(target_q, target_pos, quat / jnp.linalg.norm(quat))
        problem = Problem(
            start_q=jnp.asarray(start_q),
            target_q=jnp.asarray(start_q if goal_q is None else goal_q),
            target_pos=jnp.asarray(target_pos),
            target_quat=quat / jnp.linalg.norm(quat),
            start_pos=kin.tool_pos,
            start_quat=kin.tool_quat,
        )
        return self._start(problem, self.obstacles)

    def _checked_goal(self, target_q, target_pos, target_quat) -> np.ndarray | None:
        """`reset_to`'s target_q, checked against the target pose (None where none is given)."""
        if target_q is None:
            if "goal_joint_error" in self.observation_fields:
                raise ValueError(
                    "this env observes goal_joint_error: reset_to needs target_q, the joint "
                    "angles of the target pose"
                )
            return None
        goal = np.asarray(target_q, dtype=np.float32)
        n = self.action_size
        if goal.shape != (n,) or not np.all(np.isfinite(goal)):
            raise ValueError(f"target_q must be {n} finite joint angles, got {target_q}")
        low, high = np.asarray(self.limits.q_min), np.asarray(self.limits.q_max)
        if np.any((goal < low) | (goal > high)):
            raise ValueError(f"target_q {goal.tolist()} is outside the joint limits")
        kin = jax.tree.map(lambda x: x[0], self.kinematics.native(goal[None]))
        miss = float(np.linalg.norm(np.asarray(kin.tool_pos) - target_pos))
        turn = float(rotations.orientation_error(kin.tool_quat, target_quat))
        if miss > GOAL_POSE_TOL or turn > GOAL_POSE_TOL:
            raise ValueError(
                f"target_q reaches {miss:.4f} m and {turn:.4f} rad from the target pose "
                f"(at most {GOAL_POSE_TOL} each)"
            )
        return goal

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
        return self._start(problem, self.obstacles if obstacles is None else obstacles)

    @property
    def obstacles(self) -> geometry.Obstacles:
        """The scene's obstacles as arrays (without jitter)."""
        return self.arm.obstacles

    @functools.cached_property
    def evaluation_env(self) -> ArmReachEnv:
        """This env as runs are scored: the scene's own starts, and the shield of ``eval_shield``.

        It shares everything with this env but the pool (the one drawn before the start
        curriculum moved any start: same targets, unmoved starts equal) and, with
        ``eval_shield``, the shield.
        """
        config = self.config
        add_shield = config.eval_shield and not config.shield
        if config.start_curriculum == 0 and not add_shield:
            return self
        plain = copy.copy(self)
        plain.config = dataclasses.replace(
            config, start_curriculum=0.0, shield=config.shield or config.eval_shield
        )
        plain.pool = self._scene_pool
        if add_shield:
            plain.shield = self._make_shield()
        return plain

    def _make_shield(self) -> shield.Shield:
        """The safety shield of this env's arm, dt, r_W, fractions, jerk limit and slide."""
        config = self.config
        return shield.Shield(
            self.arm,
            config.control_dt,
            config.reward.r_W,
            tuple(config.shield_fractions),
            config.max_joint_jerk,
            tuple(config.shield_slide_fractions) if config.shield_slide else (),
        )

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
        params: EnvParams = state.info.get(ENV_PARAMS_KEY, self.params)
        increment = jnp.clip(action, -1.0, 1.0) * self._max_increment
        filtered, filter_state = filters.apply(params.filter, prev.filter_state, increment)
        dt = self.config.control_dt
        qd_desired, servo_on = filtered / dt, jnp.zeros((), bool)
        if self.config.servo is not None:
            servo_on, qd_servo = self._servo(prev)
            qd_desired = jnp.where(servo_on, qd_servo, qd_desired)
        q_cmd, qd_cmd = limits.command_step(
            self.limits,
            prev.q_cmd,
            prev.qd_cmd,
            prev.qdd_cmd,
            qd_desired,
            dt,
            self.config.max_joint_jerk,
            self._brake_horizon,
        )
        if self.config.servo is not None and self.shield is None:
            q_cmd, qd_cmd = self._guard(prev, servo_on, q_cmd, qd_cmd)
        intervened, change = jnp.zeros((), bool), jnp.zeros((), jnp.float32)
        qdd_cmd = (qd_cmd - prev.qd_cmd) / dt
        if self.shield is not None:
            shielded = self.shield.apply(
                prev.q_cmd, prev.qd_cmd, prev.qdd_cmd, q_cmd, qd_cmd, prev.obstacles
            )
            q_cmd, qd_cmd, qdd_cmd = shielded.q, shielded.qd, shielded.qdd
            intervened, change = shielded.intervened, shielded.change
        if self.config.filter_anti_windup:
            filter_state = filters.saturated(
                params.filter, prev.filter_state, increment, qd_cmd * dt
            )
        if self.config.mode == "kinematic":
            q, qd, data = q_cmd, qd_cmd, None
            kin = self.kinematics.forward(q)
        else:
            data = self._simulate(prev.data, q_cmd)  # ends with mjx.kinematics at data.qpos
            q, qd = data.qpos, data.qvel
            kin = (
                self.kinematics.from_data(data)
                if self.config.kinematics == "tree"
                else self.kinematics.mjx_forward(q)
            )
        arm = ArmState(
            q=q,
            qd=qd,
            q_cmd=q_cmd,
            qd_cmd=qd_cmd,
            qdd_cmd=qdd_cmd,
            filter_state=filter_state,
            action=jnp.clip(action, -1.0, 1.0),
            servo_active=servo_on,
            problem=prev.problem,
            obstacles=prev.obstacles,
            tool_pos=kin.tool_pos,
            tool_quat=kin.tool_quat,
            d_t=jnp.linalg.norm(kin.tool_pos - prev.problem.target_pos),
            angle=rotations.orientation_error(kin.tool_quat, prev.problem.target_quat),
            path_length=prev.path_length + jnp.linalg.norm(kin.tool_pos - prev.tool_pos),
            step=prev.step + 1,
            data=data,
        )
        d_o, d_self = self.arm.distances(kin.capsules, prev.obstacles)
        hit_self = d_self <= self.config.self_collision_margin
        d_eff = jnp.where(hit_self, 0.0, d_o)
        cfg = params.reward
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
        seen = (pos_ok, pose_ok)
        if self.config.flag_tolerances is not None:
            r_seen, theta_seen = self.config.flag_tolerances
            judged = cfg.replace(r_T=r_seen, theta_T=theta_seen)
            seen = reward.reached_flags(judged, arm.d_t, arm.angle)
        obs = self._observe(arm, observation.Flags(collision, *seen))
        # d_o is +inf in a cell without obstacles: only a NaN distance is a broken simulation.
        finite = _all_finite((obs, total, q, qd)) & ~jnp.isnan(d_eff)
        success = pos_ok & pose_ok & reward.arrived_flag(cfg, qd) & ~collision
        terminated = success | collision | ~finite
        truncated = (arm.step >= self.max_steps) & ~terminated
        status = StepStatus(
            d_t=arm.d_t,
            angle=arm.angle,
            d_o=d_o,
            d_self=d_self,
            collision=collision,
            position_reached=pos_ok,
            pose_reached=pose_ok,
            success=success,
            executable=_meets(criteria.EXECUTABLE, arm.d_t, arm.angle, qd) & ~collision,
            eq17=_meets(criteria.EQ17, arm.d_t, arm.angle, qd) & ~collision,
            servo=servo_on,
            shield_intervened=intervened,
            shield_change=change,
            nan=~finite,
            path_length=arm.path_length,
        )
        metrics = {**terms, **{f.name: getattr(status, f.name) for f in dataclasses.fields(status)}}
        # A non-finite simulation ends its episode with zero reward, a finite observation (the last
        # one) and the previous arm state, so nothing non-finite can reach a learner.
        metrics = {k: jnp.where(finite, v, 0.0).astype(jnp.float32) for k, v in metrics.items()}
        metrics["nan"] = (~finite).astype(jnp.float32)
        info = dict(state.info)
        info.update(
            termination=terminated.astype(jnp.float32), truncation=truncated.astype(jnp.float32)
        )
        return State(
            pipeline_state=_where(finite, arm, prev, self._shared_fields),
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
            data = (
                mjx.make_data(self.scene.model, impl="warp")
                if self.physics == "warp"
                else mjx.make_data(self._mjx_model)
            )
            qpos = data.qpos.at[self.scene.qpos_adr].set(problem.start_q)
            data = data.replace(qpos=qpos, ctrl=problem.start_q)
        arm = ArmState(
            q=problem.start_q,
            qd=zeros,
            q_cmd=problem.start_q,
            qd_cmd=zeros,
            qdd_cmd=zeros,
            filter_state=filters.init_state(self.filter, n),
            action=zeros,
            servo_active=jnp.zeros((), bool),
            problem=problem,
            obstacles=obstacles,
            tool_pos=problem.start_pos,
            tool_quat=problem.start_quat,
            d_t=jnp.linalg.norm(problem.start_pos - problem.target_pos),
            angle=rotations.orientation_error(problem.start_quat, problem.target_quat),
            path_length=jnp.zeros((), jnp.float32),
            step=jnp.zeros((), jnp.int32),
            data=data,
        )
        false = jnp.zeros((), bool)
        obs = self._observe(arm, observation.Flags(false, false, false))
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=arm,
            obs=obs,
            reward=zero,
            done=zero,
            metrics={k: zero for k in METRIC_KEYS},
            info={"termination": zero, "truncation": zero},
        )

    def _observe(self, arm: ArmState, flags: observation.Flags) -> jax.Array:
        """Eq. 1, s_t = [A, P, D, T], and the other fields of `observation_fields`."""
        return observation.observe(self.observation_fields, arm, flags, self._max_increment)

    def _servo(self, prev: ArmState) -> tuple[jax.Array, jax.Array]:
        """Whether the fine-positioning servo has the arm this step, and its velocity command."""
        config = self.config.servo
        captured = prev.servo_active | (
            (prev.d_t <= config.capture_radius) & (prev.angle <= config.capture_angle)
        )
        target = (prev.problem.target_pos, prev.problem.target_quat)
        pose_jacobian = self.kinematics.tool_jacobian
        needs_goal = config.law == "time_optimal" or config.clear_path_nodes
        goal = (
            servo.joint_goal(config, pose_jacobian, prev.q_cmd, *target, self.limits)
            if needs_goal
            else None
        )
        if config.clear_path_nodes:
            way = jnp.linspace(0.0, 1.0, config.clear_path_nodes)[:, None]
            nodes = prev.q_cmd + way * (goal - prev.q_cmd)
            clear = self._path_check.verify(nodes, prev.obstacles)
            captured = captured | (servo.solves(pose_jacobian, goal, *target) & clear)
        if config.law == "proportional":
            return captured, servo.proportional_velocity(config, pose_jacobian, prev.q_cmd, target)
        velocity = servo.profile_velocity(
            config,
            goal - prev.q_cmd,
            prev.qd_cmd,
            prev.qdd_cmd,
            self.limits,
            self.config.max_joint_jerk,
            self.config.control_dt,
        )
        return captured, velocity

    def _guard(
        self, prev: ArmState, servo_on: jax.Array, q_cmd: jax.Array, qd_cmd: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """A servo step whose new configuration nears a collision brakes instead (`ServoConfig`).

        Without a shield only: the shield verifies every step, the servo's too, and more strictly.
        The brake is at qdd_max, so it breaks a jerk limit where it acts: a jerk-limited brake
        begun one step ahead stops too late (the blocked problem of tests/test_env.py collides
        with one). The shield, which checks the whole braking motion, keeps both.
        """
        caps = self.kinematics.forward(q_cmd).capsules
        d_o, d_self = self.arm.distances(caps, prev.obstacles)
        margin = self.config.servo.margin
        close = (d_o <= self.config.reward.r_D + margin) | (
            d_self <= self.config.self_collision_margin + margin
        )
        braked_q, braked_qd = limits.step_positions(
            self.limits, prev.q_cmd, prev.qd_cmd, jnp.zeros_like(qd_cmd), self.config.control_dt
        )
        unsafe = servo_on & close
        return jnp.where(unsafe, braked_q, q_cmd), jnp.where(unsafe, braked_qd, qd_cmd)

    def _simulate(self, data: mjx.Data, q_cmd: jax.Array) -> mjx.Data:
        """Dynamic mode: position actuators track ``q_cmd`` over one control period."""
        data = data.replace(ctrl=q_cmd)

        def substep(d, _):
            return mjx.step(self._physics_model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self._substeps)
        return mjx.kinematics(self._physics_model, data)


def _where(cond: jax.Array, new: ArmState, old: ArmState, shared: frozenset[str]) -> ArmState:
    """``new`` where ``cond``, else ``old``, leaf by leaf; leaves named in ``shared`` stay ``new``.

    MJX-Warp keeps its contact buffers and sizes (``DATA_NON_VMAP``) outside the vmapped batch,
    one buffer for all envs, rebuilt by every physics step; a per-env select would batch them.
    """

    def pick(path, a, b):
        return a if getattr(path[-1], "name", None) in shared else jnp.where(cond, a, b)

    return jax.tree_util.tree_map_with_path(pick, new, old)


def _warp_model(model: mujoco.MjModel) -> mjx.Model:
    """The MJX-Warp model, with Warp's start-up and per-kernel compile notices kept quiet."""
    with contextlib.redirect_stdout(io.StringIO()):  # Warp announces itself on its first init
        import warp

        warp.config.quiet = True
        warp.init()
        return mjx.put_model(model, impl="warp")


def _warp_shared_fields() -> frozenset[str]:
    """MJX-Warp's data fields kept outside the vmapped batch (contact buffers, sizes)."""
    from mujoco.mjx.warp.types import DATA_NON_VMAP

    return frozenset(DATA_NON_VMAP)


def _meets(criterion: criteria.Criterion, d_t, angle, qd) -> jax.Array:
    """Whether a state is inside a criterion's tolerances and speed (inclusive, as eq. 17)."""
    speed = jnp.max(jnp.abs(qd), axis=-1)
    return (d_t <= criterion.r_T) & (angle <= criterion.theta_T) & (speed <= criterion.v_rest)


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
      **overrides: any `EnvConfig` field; ``reward`` takes a `reward.RewardConfig` or a mapping
        of its fields, and ``servo`` True, False, a `ServoConfig` or a mapping of its fields.

    Returns:
      The env (single simulation; vmap it or wrap it with `brax.envs.training.wrap`).

    Raises:
      ValueError: an unknown scene, a malformed MJCF, or an unknown or invalid override.
    """
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown env option(s) {unknown}; known: {sorted(fields)}")
    servo_setting = overrides.get("servo")
    if servo_setting is True:
        overrides["servo"] = ServoConfig()
    elif servo_setting is False:
        overrides["servo"] = None
    elif isinstance(servo_setting, Mapping):
        overrides["servo"] = ServoConfig(**servo_setting)
    if isinstance(overrides.get("reward"), Mapping):
        overrides["reward"] = reward.RewardConfig(**overrides["reward"])
    elif "reward" in overrides and not isinstance(overrides["reward"], reward.RewardConfig):
        raise ValueError(
            f"reward must be a RewardConfig or a mapping of its fields, got {overrides['reward']!r}"
        )
    config = EnvConfig(mode=mode, **overrides)
    return ArmReachEnv(scenes.load_scene(scene), config)
