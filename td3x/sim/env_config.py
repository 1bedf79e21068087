"""The env's static settings (`EnvConfig`) and their checks, apart from the MDP that reads them."""

from __future__ import annotations

import dataclasses
import importlib.util
import math

from td3x.sim import reward
from td3x.sim.servo import ServoConfig

MODES = ("kinematic", "dynamic")
PHYSICS = ("auto", "jax", "warp")
"""Dynamic mode's MJX implementations (`EnvConfig.physics`); "auto" picks one where it runs."""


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
      max_joint_jerk: a jerk limit (rad/s^3, one value for every joint) on the commanded motion:
        each step's acceleration may change by at most this times control_dt
        (`limits.limit_jerk`), so the arm ramps its accelerations instead of switching them; it
        starts braking early enough at a position limit that eq. 3 need not brake harder. The
        shield's failsafe brake keeps it too (`limits.brake_step`, over `limits.brake_horizon`
        steps instead of the K of a brake at qdd_max). It yields to eq. 3 (position, speed,
        acceleration) and to the servo's guard, which hold whatever it asks; inf (the default,
        the paper's) sets no limit.
      reward: the composite reward's constants; its ``max_steps_one_episode`` is the step limit.
      self_collision_margin: non-adjacent arm capsules closer than this (m) are a collision.
      min_target_distance: least tool distance (m) between an episode's start and its target.
      obstacle_jitter: half-width (m) of the uniform per-episode shift of each obstacle (domain
        randomization); 0 keeps the scene fixed.
      observation: the fields of the observation, in order (`td3x.sim.observation.FIELDS`), or
        one of the named sets: ``("eq1",)``, the paper's s_t = [A, P, D, T] (20 floats), or
        ``("markov",)``, eq. 1 plus what the next state also depends on: the joint velocities,
        the Butterworth filter's delay lines (over the full-action increment; none with the
        filter off) and the previous action. Eq. 1 alone hides the velocity and the filter's
        lag, so a policy cannot tell how to stop.
      filter_anti_windup: feed the filter's recursion with the increment actually applied after
        eq. 3's projection instead of its own output (`filters.saturated`), so that a clipped
        step does not wind the filter up; False keeps the plain filter-then-project chain.
      curriculum_start: the loosest task of a tolerance curriculum, (r_T m, theta_T rad, v_T
        rad/s): `ArmReachEnv.tightened` interpolates from it at level 0 to the reward's own
        tolerances at level 1 (geometrically; a free quantity stays free). The trainer raises the
        level as training succeeds (`td3x.training.config.TrainConfig.tolerance_curriculum`).
        (5 cm, 0.5 rad, 1 rad/s): within reach of an untrained policy, ten times the paper's.
      servo: the terminal fine-positioning phase (`td3x.sim.servo`): inside its capture region
        (or where its way is clear, `ServoConfig.clear_path_nodes`) a pose servo takes over from
        the policy for the rest of the episode, puts the tool on the exact pose and brings the arm
        to rest, under eq. 3 and the collision test. None (the default) or False: the policy
        alone; True: `ServoConfig`'s defaults; a `ServoConfig` or a mapping of its fields.
        Kinematic mode runs the forward kinematics twice per step with the proportional law;
        the time-optimal law adds ``ik_iterations`` Jacobians, a clear-way capture
        ``clear_path_nodes`` forward kinematics and distance evaluations.
      flag_tolerances: the (r_T m, theta_T rad) that eq. 1's position- and pose-reached flags are
        judged by, where a policy is scored under another task than the one it learned: the
        fine-positioning phase ends episodes on the executable arrival (1 cm, 0.01 rad), and a
        policy trained at 5 cm with orientation free would otherwise see a pose flag it never
        saw set to 0, and wander. None (the default): the task's own (the reward's r_T, theta_T,
        or the curriculum's current ones). Termination, success and the reward never read it.
      shield: the safety shield (`td3x.sim.shield`) between the policy and the arm: a step is
        taken only when it and braking to rest at eq. 3's limits from where it leads are verified
        collision-free (obstacles at r_D and self-collision pairs, a swept margin between the
        checked configurations), else the arm takes the braking step, so no step of an episode
        collides (kinematic mode only). Each step's ``shield_intervened`` and ``shield_change``
        metrics record what it did. It is part of the env's dynamics: a trainer stores the
        policy's own action in its replay, and the next state is the shielded one. It costs
        about (K + 1) S + 1 more forward kinematics and distance evaluations per step
        (`Shield.steps`, `Shield.substeps`).
      eval_shield: the shield on in evaluation (`ArmReachEnv.evaluation_env`, `td3x eval`'s
        default) even where training runs without it (``shield``), so a policy that learned
        unshielded is scored as it would be run (kinematic mode only).
      shield_fractions: the steps the shield tries, largest first, checked in one vmapped batch:
        1.0 is the policy's proposal, f < 1 the braking step's velocity moved the fraction f of
        the way to the proposal's (within eq. 3's limits, which hold both), so a rejected
        proposal may keep part of its intent instead of braking. (1.0,) (the default): the
        proposal or the braking step. Each fraction costs one more check of the braking motion.
      shield_slide: after the proposal's candidates the shield tries the slide at each of
        ``shield_slide_fractions`` (`Shield.slide_step`): the proposal's velocity less its
        component that closes in on the nearest margins (the gradient of a smooth minimum of the
        obstacle and self-collision margins), projected onto eq. 3's and the jerk limit's window
        as the env projects an action, so that an arm pressed against an obstacle by a policy
        that keeps pushing into it moves along it instead of standing braked. Each is verified
        like every candidate: the guarantee is the same, and a proposal that passes is still
        taken bit for bit. It costs one gradient of the margins and one more braking check per
        slide fraction. False (the default): no slide.
      shield_slide_fractions: the slide's steps, largest first, each the braking step's
        velocity moved that fraction of the way to the slide's (as ``shield_fractions`` scale
        the proposal). Near a margin the swept bound lets the arm move only slowly, whatever
        the direction, so the slower steps are the ones that free a pressed arm.
      pool_size: number of (start, target) problems drawn at construction.
      pool_seed: seed of that draw.
      start_curriculum: fraction of the training pool whose starts are moved near their
        targets, a reverse curriculum for confined scenes: backed out along the tool's approach
        axis, at least ``min_target_distance`` from the target, on a checked straight joint path,
        so the final approach is met early and its value propagates to far starts. Training only:
        `evaluation_env` and held-out problem sets use the scene's own starts.
      kinematics: how a step gets the tool pose and the link capsules from the joint angles.
        ``"tree"``: kinematic mode runs `mjx.kinematics`' own recursion over the arm's joint tree
        for the frames the env reads (`ArmKinematics.tree_forward`), dynamic mode reads the
        frames the physics step's closing `mjx.kinematics` left in its data. ``"mjx"``: a fresh
        `mjx.kinematics` over the whole model in both modes (the former path; on a CPU about
        0.75 ms per env, most of a kinematic step). The two agree to float32 rounding (a few
        1e-7 m). A model with joints other than hinges and slides, or mocap bodies, uses
        ``"mjx"`` in kinematic mode.
      physics: dynamic mode's MJX implementation of the physics step. ``"jax"``: MJX-JAX, which
        runs wherever XLA does. ``"warp"``: MJX-Warp, NVIDIA Warp kernels called from the jitted
        step; it needs the ``warp-lang`` package (``pip install "td3x[warp]"``) and runs on a CPU
        or an NVIDIA GPU. The two solve the same model with different solvers, so their
        trajectories agree to a few 1e-3 rad over 10 steps, not bit for bit. ``"auto"`` (the
        default): warp where warp-lang imports, else jax (`resolve_physics`); on this project's
        CPU warp gives 1.0x MJX-JAX's env steps/s at 8 envs, 5.2x at 64 and 23x at 256
        (benchmarks/RESULTS.md). Kinematic mode runs no physics step and ignores it.
    """

    mode: str = "kinematic"
    control_dt: float = 0.05
    max_increment: float | None = None
    filter_order: int = 2
    filter_cutoff_hz: float = 3.0
    max_joint_velocity: tuple[float, ...] | None = None
    max_joint_acceleration: tuple[float, ...] | None = None
    max_joint_jerk: float = math.inf
    reward: reward.RewardConfig = dataclasses.field(default_factory=reward.RewardConfig)
    self_collision_margin: float = 0.0
    min_target_distance: float = 0.15
    obstacle_jitter: float = 0.0
    observation: tuple[str, ...] = ("eq1",)
    filter_anti_windup: bool = True
    curriculum_start: tuple[float, float, float] = (0.05, 0.5, 1.0)
    servo: ServoConfig | None = None
    flag_tolerances: tuple[float, float] | None = None
    shield: bool = False
    eval_shield: bool = False
    shield_fractions: tuple[float, ...] = (1.0,)
    shield_slide: bool = False
    shield_slide_fractions: tuple[float, ...] = (1.0, 0.5, 0.25)
    pool_size: int = 4096
    pool_seed: int = 0
    start_curriculum: float = 0.0
    kinematics: str = "tree"
    physics: str = "auto"


def resolve_physics(physics: str) -> str:
    """The MJX implementation ``physics`` stands for: "auto" -> "warp" where warp-lang imports.

    Raises:
      ValueError: ``physics`` is not one of `PHYSICS`, or is "warp" without warp-lang installed.
    """
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got '{physics}'")
    if physics == "jax":
        return physics
    if _warp_available():
        return "warp"
    if physics == "warp":
        raise ValueError(
            "physics='warp' needs the warp-lang package and a mujoco-mjx with MJX-Warp "
            "(pip install \"td3x[warp]\"), or physics='jax'"
        )
    return "jax"


def _warp_available() -> bool:
    """Whether warp-lang and MJX's Warp implementation (bundled since mujoco-mjx 4.1) import."""
    if importlib.util.find_spec("warp") is None:
        return False
    names = ("mujoco.mjx.third_party.mujoco_warp", "mujoco_warp")
    return any(importlib.util.find_spec(name) is not None for name in names)


def check(config: EnvConfig) -> None:
    """Refuses settings an env cannot be built with, naming the field.

    Raises:
      ValueError: the first bad field, with its value.
    """
    if config.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got '{config.mode}'")
    if config.mode == "dynamic":
        resolve_physics(config.physics)
    elif config.physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got '{config.physics}'")
    if config.control_dt <= 0:
        raise ValueError(f"control_dt must be positive, got {config.control_dt}")
    if (config.shield or config.eval_shield) and config.mode != "kinematic":
        raise ValueError(
            "shield and eval_shield need mode='kinematic': in dynamic mode the arm tracks the "
            "commanded angles with an error the shield's bound does not cover"
        )
    fractions = tuple(config.shield_fractions)
    if not (_decreasing_fractions(fractions) and fractions[0] == 1.0):
        raise ValueError(
            "shield_fractions must start at 1.0 and decrease strictly within (0, 1], got "
            f"{config.shield_fractions!r}"
        )
    if not isinstance(config.shield_slide, bool):
        raise ValueError(f"shield_slide must be True or False, got {config.shield_slide!r}")
    if not _decreasing_fractions(tuple(config.shield_slide_fractions)):
        raise ValueError(
            "shield_slide_fractions must decrease strictly within (0, 1], got "
            f"{config.shield_slide_fractions!r}"
        )
    seen = config.flag_tolerances
    if seen is not None and not (
        isinstance(seen, tuple | list)
        and len(seen) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in seen)
    ):
        raise ValueError(
            "flag_tolerances must be None or two positive numbers (r_T m, theta_T rad), got "
            f"{seen!r}"
        )
    if config.pool_size < 1:
        raise ValueError(f"pool_size must be at least 1, got {config.pool_size}")
    if config.obstacle_jitter < 0:
        raise ValueError(f"obstacle_jitter must be >= 0, got {config.obstacle_jitter}")
    if not config.max_joint_jerk > 0:
        raise ValueError(f"max_joint_jerk must be > 0 (inf: no limit), got {config.max_joint_jerk}")
    if not 0.0 <= config.start_curriculum <= 1.0:
        raise ValueError(f"start_curriculum must be in [0, 1], got {config.start_curriculum}")
    loose = tuple(config.curriculum_start)
    if len(loose) != 3 or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < math.inf for v in loose
    ):
        raise ValueError(
            "curriculum_start must be three positive finite numbers (r_T m, theta_T rad, "
            f"v_T rad/s), got {config.curriculum_start!r}"
        )


def _decreasing_fractions(values: tuple[float, ...]) -> bool:
    """Whether ``values`` is a non-empty, strictly decreasing run of fractions in (0, 1]."""
    return (
        bool(values)
        and all(0 < f <= 1 for f in values)
        and all(a > b for a, b in zip(values, values[1:], strict=False))
    )
