"""The composite time-distance reward of the paper (eqs. 9-17), as pure jnp functions.

R = R_a + R_s + R_t + R_l + R_o + R_suc (eq. 9), plus td3x's arrival-speed term R_v (off by
default, so the sum is the paper's). Each term is its own small function of arrays,
so it can be tested alone and logged as a metric; `composite_reward` adds them up. Every function
is jittable, broadcasts over leading batch dimensions and takes a `RewardConfig`, whose float
fields are pytree leaves: the env steps with an env state's own config when the state carries one
(`td3x.sim.env_state.EnvParams`), so a stacked population of them (`SHAPING_FIELDS` as GA genes or sweep
values) trains in one compiled program.

Thresholds: the paper's text says "less than" (collision when d_o < 0.05 m, position reached
when d_t < 0.01 m, pose reached when the angle < 0.01 rad), while eqs. 16 and 17 print "<=". We
follow the equations, and the environment takes its collision / reached flags from `in_collision`
and `reached_flags` below, so a flag and the reward term built on the same comparison can never
disagree.

Symbols: d_t is the end-effector-to-target distance (m, eq. 4); angle_t (theta) is the axis-angle
orientation error (rad, eq. 7); d_o = min_i d_oi is the robot-to-obstacle distance (m, eq. 8), +inf
when the scene has no obstacle; q (theta_k) and qdot (theta_dot_k) are joint angles (rad) and
velocities (rad/s); step is step_counter_t; path_length is path_length_t, the end-effector path
length travelled so far in the episode (m).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import flax.struct
import jax
import jax.numpy as jnp

SMOOTHNESS_JOINTS_FORMS: tuple[str, ...] = ("all", "paper")
"""Allowed values of `RewardConfig.smoothness_joints` (eq. 13)."""

TERMS: tuple[str, ...] = ("R_a", "R_s", "R_t", "R_l", "R_o", "R_suc", "R_v")
"""Names of the reward terms `composite_reward` returns (eq. 9's six, then td3x's R_v)."""

OBSTACLE_FORMS: tuple[str, ...] = ("proximity", "literal")
"""Allowed values of `RewardConfig.obstacle_form` (eq. 16)."""

PRECISION_FORMS: tuple[str, ...] = ("paper", "potential")
"""Allowed values of `RewardConfig.precision_form` (eq. 12)."""

PAPER_SMOOTHNESS_JOINTS: int = 2
"""Eq. 13 as printed sums k = 1..2, i.e. the first two joints."""

TASK_FIELDS: tuple[str, ...] = ("r_D", "r_T", "theta_T", "v_T")
"""The float fields that say what the task is (a collision, the target reached, at rest), not how
it is rewarded. A population of runs shares them: they decide what its evaluation counts as a
success, so a sweep compiles each value in; it varies the `SHAPING_FIELDS` in one program."""


@flax.struct.dataclass
class RewardConfig:
    """Constants of the composite reward (eqs. 9-17; Table 1 and thresholds of the paper).

    Float fields are pytree leaves (plain floats by default, arrays when a population of configs is
    stacked for vmap); the form selectors and the episode length are static. Construct with keyword
    arguments and derive variants with `.replace(...)`.
    """

    # --- published (Table 1 and the text) ---
    w_a: float = 600.0
    """omega_a, weight of the precision reward R_a (eq. 12); dimensionless. Table 1: 600."""
    w_s: float = 0.14
    """omega_s, weight of the smoothness reward R_s (eq. 13); dimensionless. Table 1: 0.14."""
    w_t: float = 2.0
    """omega_t, weight of the time reward R_t (eq. 14); dimensionless. Table 1: 2."""
    w_l: float = 0.5
    """omega_l, weight of the path-length reward R_l (eq. 15); dimensionless. Table 1: 0.5."""
    r_D: float = 0.05
    """r_D, danger-zone radius (m): collision when d_o <= r_D (eq. 16). Paper: 0.05 m."""
    r_T: float = 0.01
    """r_T, target-zone radius (m): position reached when d_t <= r_T (eq. 17). Paper: 0.01 m."""
    theta_T: float = 0.01
    """theta_T, orientation tolerance (rad): pose reached when angle <= theta_T (eq. 17).
    Paper: 0.01 rad."""
    collision_penalty: float = 100.0
    """Magnitude of eq. 16's danger-zone penalty: R_o = -collision_penalty when d_o <= r_D.
    Paper: 100."""
    success_reward: float = 2000.0
    """R_suc when both tolerances are met (eq. 17). Paper: 2000."""

    # --- unpublished: defaults chosen here ---
    alpha_initial: float = 0.8
    """alpha_initial, position weight of R_a far from the target (eq. 11); in [0, 1]. Unpublished.
    0.8 lets position dominate (80/20) while far away; at d_t = 0 eq. 11 gives
    alpha_initial * (1 - alpha_initial) = 0.16, so orientation takes over (84%) near the target,
    which is the hand-over the text describes."""
    d_threshold: float = 0.2
    """d_threshold (m), distance below which alpha_dis starts to fall (eq. 11); > 0. Unpublished.
    0.2 m is about a fifth of the FR5's 0.922 m reach: the last approach, where orientation should
    start to matter, without giving up position guidance across the workspace."""
    lambda_theta: float = 0.1
    """lambda_theta, weight of theta_k^2 inside R_s (eq. 13; 1/rad^2). Unpublished. 0.1, equal to
    lambda_v, so angle and speed count alike; with w_s = 0.14 six joints at 1.5 rad cost about
    0.19 per step, small beside R_a's few units per step."""
    lambda_v: float = 0.1
    """lambda_v, weight of theta_dot_k^2 inside R_s (eq. 13; s^2/rad^2). Unpublished. 0.1: six
    joints at the FR5's 3.14 rad/s limit cost 0.14 * 0.1 * 6 * 3.14^2, about 0.83 per step, so
    running every joint flat out is felt but never outweighs progress toward the target."""
    rho: float = 3.0
    """rho (m), path-length scale of R_l (eq. 15); > 0. Unpublished ("set based on experiments").
    It should exceed any plausible end-effector path so (rho - path_length) / rho stays positive
    and R_l falls as the path grows: a half circle at the FR5's full 0.922 m reach is about 2.9 m,
    so 3 m. Note the literal square rises again once path_length > rho."""
    mu: float = 50.0
    """mu, warning-zone coefficient of R_o (eq. 16). Unpublished. In the "proximity" form the
    largest warning penalty, at d_o just above r_D, is mu * (r_W - r_D) = 50 * 0.10 = 5 per step:
    a twentieth of the collision penalty and of the order of R_a per step, so nearing an obstacle is
    discouraged without swamping the task. In the "literal" form mu is a constant -mu every step
    outside the danger zone."""
    r_W: float = 0.15
    """r_W, warning-zone radius (m), >= r_D (eq. 16). Unpublished. 0.15 m = 3 r_D leaves a 10 cm
    warning band outside the danger zone, several joint-increment steps deep."""
    v_T: float = math.inf
    """v_T (rad/s), arrival speed tolerance, > 0: the target counts as reached only while every
    joint's speed |theta_dot_k| <= v_T (`arrived_flag`), for success, termination and R_suc alike.
    Not in the paper, whose eq. 17 lets the arm pass through the target at full speed: inf (off).
    A finite v_T asks for a trajectory that ends (nearly) at rest, as a controller's would. Speeds
    are per control period (the env's commanded velocity, the scorer's finite differences), and a
    rest-to-rest move sampled at dt still shows up to about qdd_max dt / 2 at its last sample
    (0.25 rad/s for the FR5 at 50 ms), so keep v_T above that or hold the final sample."""
    w_v: float = 0.0
    """omega_v, weight of the arrival-speed reward R_v (`arrival_speed_reward`); >= 0. Not in the
    paper: 0 (off). R_v = -w_v * max(1 - d_t / d_v, 0) * sum_k theta_dot_k^2 charges joint speed
    only on the last d_v metres of the approach, the dense signal that a finite v_T's sparse
    success needs: at w_v = 1 six joints at 2.4 rad/s at the target cost about 35 per step, of the
    order of R_a's gain for a step at that speed. On `open` (CPU probes, experiments/README.md)
    w_v = 1 was too strong (the policy hovered about d_v from the target) and 0.1 beside v_T = 1
    helped within the seed spread; v_T = 1 alone did most of the work."""
    d_v: float = 0.2
    """d_v (m), radius around the target within which R_v acts, rising linearly from 0 at d_v to
    its full weight at the target; > 0. 0.2 m, the same last approach as d_threshold: a joint at
    3 rad/s needs about 0.3 rad (some 0.2 m at the tool) to brake at the FR5's 10-15 rad/s^2."""
    max_steps_one_episode: int = flax.struct.field(pytree_node=False, default=200)
    """max_steps_one_episode, steps per episode (eq. 14), >= 1; the env's truncation limit too.
    Static (shape-defining: rollout and evaluation scan lengths). Unpublished. 200 steps gives R_t a
    0.5% resolution per step and leaves room for a cross-workspace move at bounded joint increments;
    revisit together with the env's control period."""

    # --- static form selectors for the two equations that read oddly ---
    smoothness_joints: str = flax.struct.field(pytree_node=False, default="all")
    """Joints summed in eq. 13: "all" (default; the text speaks of all joints) or "paper" (the
    printed k = 1..2, the first two joints only)."""
    obstacle_form: str = flax.struct.field(pytree_node=False, default="proximity")
    """Eq. 16 outside the danger zone: "proximity" (default; -mu * max(r_W - d_o, 0), a penalty that
    grows as the arm nears the obstacle, which is what the text describes) or "literal" (the printed
    -mu + max(r_W - d_o, 0), which rises toward the obstacle)."""
    precision_form: str = flax.struct.field(pytree_node=False, default="paper")
    """Eq. 12: "paper" (default; as printed, both differences weighted by alpha_dis at the current
    d_t) or "potential" (the exact difference phi(s_t) - phi(s_{t-1}) of eq. 10's potential, each
    side with its own alpha_dis). As printed, R_a is not a potential difference where alpha_dis
    changes (d_t < d_threshold), so a loop there can earn reward; "potential" sums to
    phi(end) - phi(start) over any path."""

    def __post_init__(self) -> None:
        """Check the static fields, and the numeric leaves when they are plain Python numbers.

        JAX's tree unflattening calls `__init__` with tracers or placeholder objects as leaves, so
        leaves are only checked when they are Python ints or floats (a config built by hand).

        Raises:
            ValueError: naming the offending field and what it allows.
        """
        if self.smoothness_joints not in SMOOTHNESS_JOINTS_FORMS:
            raise ValueError(
                f"RewardConfig.smoothness_joints must be one of {SMOOTHNESS_JOINTS_FORMS}, "
                f"got {self.smoothness_joints!r}"
            )
        if self.precision_form not in PRECISION_FORMS:
            raise ValueError(
                f"RewardConfig.precision_form must be one of {PRECISION_FORMS}, "
                f"got {self.precision_form!r}"
            )
        if self.obstacle_form not in OBSTACLE_FORMS:
            raise ValueError(
                f"RewardConfig.obstacle_form must be one of {OBSTACLE_FORMS}, "
                f"got {self.obstacle_form!r}"
            )
        steps = self.max_steps_one_episode
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(
                f"RewardConfig.max_steps_one_episode must be an int >= 1, got {steps!r}"
            )
        _check_scalar("d_threshold", self.d_threshold, lambda v: v > 0, "> 0")
        _check_scalar("rho", self.rho, lambda v: v > 0, "> 0")
        _check_scalar("alpha_initial", self.alpha_initial, lambda v: 0 <= v <= 1, "in [0, 1]")
        _check_scalar("r_D", self.r_D, lambda v: v >= 0, ">= 0")
        _check_scalar("r_T", self.r_T, lambda v: v >= 0, ">= 0")
        _check_scalar("theta_T", self.theta_T, lambda v: v >= 0, ">= 0")
        _check_scalar("v_T", self.v_T, lambda v: v > 0, "> 0 (inf: no speed condition)")
        _check_scalar("w_v", self.w_v, lambda v: v >= 0, ">= 0")
        _check_scalar("d_v", self.d_v, lambda v: v > 0, "> 0")
        if _is_python_number(self.r_W) and _is_python_number(self.r_D) and self.r_W < self.r_D:
            raise ValueError(f"RewardConfig.r_W must be >= r_D ({self.r_D}), got {self.r_W}")


def _is_python_number(value: object) -> bool:
    """True for a plain Python int or float (not bool, not an array or tracer)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_scalar(name: str, value: object, ok: Callable[[float], bool], allowed: str) -> None:
    """Raise a ValueError naming `name` if `value` is a Python number failing `ok`."""
    if _is_python_number(value) and not ok(value):
        raise ValueError(f"RewardConfig.{name} must be {allowed}, got {value!r}")


def _f32(x: jax.typing.ArrayLike) -> jax.Array:
    """Cast to a float32 array."""
    return jnp.asarray(x, dtype=jnp.float32)


# --- zones and flags: the same comparisons as eqs. 16 and 17 ---


def in_collision(cfg: RewardConfig, d_o: jax.typing.ArrayLike) -> jax.Array:
    """Collision flag: d_o <= r_D, inclusive as in eq. 16 (the text says "less than").

    Args:
        cfg: reward constants (r_D).
        d_o: robot-to-obstacle distance min_i d_oi (m), any shape; +inf when there is no obstacle.

    Returns:
        Boolean array of d_o's shape.
    """
    return _f32(d_o) <= cfg.r_D


def reached_flags(
    cfg: RewardConfig, d_t: jax.typing.ArrayLike, angle_t: jax.typing.ArrayLike
) -> tuple[jax.Array, jax.Array]:
    """Target flags: d_t <= r_T and angle_t <= theta_T, inclusive as in eq. 17.

    The text says "less than"; we follow eq. 17 so that the env's flags and R_suc agree exactly.

    Args:
        cfg: reward constants (r_T, theta_T).
        d_t: end-effector-to-target distance (m), any shape.
        angle_t: axis-angle orientation error theta (rad), broadcastable with d_t.

    Returns:
        (position_reached, pose_reached), boolean arrays.
    """
    return _f32(d_t) <= cfg.r_T, _f32(angle_t) <= cfg.theta_T


def arrived_flag(cfg: RewardConfig, qdot: jax.typing.ArrayLike) -> jax.Array:
    """Arrival flag: every joint's speed max_k |theta_dot_k| <= v_T (always true for v_T = inf).

    Args:
        cfg: reward constants (v_T).
        qdot: joint velocities theta_dot_k (rad/s), shape (..., n_joints).

    Returns:
        Boolean array of the batch shape (...).
    """
    return jnp.max(jnp.abs(_f32(qdot)), axis=-1) <= cfg.v_T


# --- the six terms ---


def alpha_dis(cfg: RewardConfig, d_t: jax.typing.ArrayLike) -> jax.Array:
    """Dynamic position weight alpha_dis (eq. 11).

    alpha_dis = alpha_initial                                            if d_t >= d_threshold
              = alpha_initial * ((1 - alpha_initial)
                                 + alpha_initial * d_t / d_threshold)       otherwise

    Continuous at d_t = d_threshold; falls linearly to alpha_initial * (1 - alpha_initial) at
    d_t = 0.

    Args:
        cfg: reward constants (alpha_initial, d_threshold).
        d_t: end-effector-to-target distance (m), any shape.

    Returns:
        alpha_dis, float32 array of d_t's shape.
    """
    d_t = _f32(d_t)
    a0 = cfg.alpha_initial
    near = a0 * ((1.0 - a0) + a0 * d_t / cfg.d_threshold)
    return jnp.where(d_t >= cfg.d_threshold, a0, near)


def precision_reward(
    cfg: RewardConfig,
    d_prev: jax.typing.ArrayLike,
    d_t: jax.typing.ArrayLike,
    angle_prev: jax.typing.ArrayLike,
    angle_t: jax.typing.ArrayLike,
) -> jax.Array:
    """Precision reward R_a (eq. 12), the potential difference of eq. 10.

    ``precision_form="paper"`` (as printed):
    R_a = w_a * [alpha_dis * (d_{t-1} - d_t) + (1 - alpha_dis) * (angle_{t-1} - angle_t)],
    with alpha_dis evaluated at the current d_t. ``"potential"``: R_a = w_a * (phi(s_t) -
    phi(s_{t-1})) with phi(s) = -(alpha_dis(d) d + (1 - alpha_dis(d)) angle) (eq. 10), each state
    with its own alpha_dis. The two agree where alpha_dis is constant (d_t >= d_threshold).

    Args:
        cfg: reward constants (w_a, alpha_initial, d_threshold, precision_form).
        d_prev: d_{t-1}, previous end-effector-to-target distance (m).
        d_t: current end-effector-to-target distance (m).
        angle_prev: angle_{t-1}, previous axis-angle orientation error (rad).
        angle_t: current axis-angle orientation error (rad).

    Returns:
        R_a, float32 array of the inputs' broadcast shape.
    """
    if cfg.precision_form == "potential":
        return cfg.w_a * (potential(cfg, d_t, angle_t) - potential(cfg, d_prev, angle_prev))
    a = alpha_dis(cfg, d_t)
    progress = a * (_f32(d_prev) - _f32(d_t)) + (1.0 - a) * (_f32(angle_prev) - _f32(angle_t))
    return cfg.w_a * progress


def potential(
    cfg: RewardConfig, d_t: jax.typing.ArrayLike, angle_t: jax.typing.ArrayLike
) -> jax.Array:
    """Eq. 10's potential phi(s) = -(alpha_dis * d_t + (1 - alpha_dis) * angle_t).

    Args:
        cfg: reward constants (alpha_initial, d_threshold).
        d_t: end-effector-to-target distance (m).
        angle_t: axis-angle orientation error (rad), broadcastable with d_t.

    Returns:
        phi, float32 array of the broadcast shape.
    """
    a = alpha_dis(cfg, d_t)
    return -(a * _f32(d_t) + (1.0 - a) * _f32(angle_t))


def smoothness_reward(
    cfg: RewardConfig, q: jax.typing.ArrayLike, qdot: jax.typing.ArrayLike
) -> jax.Array:
    """Smoothness reward R_s (eq. 13).

    R_s = -w_s * sum_k (lambda_theta * theta_k^2 + lambda_v * theta_dot_k^2), summed over every
    joint (`smoothness_joints="all"`) or over k = 1..2 as printed (`"paper"`).

    Args:
        cfg: reward constants (w_s, lambda_theta, lambda_v, smoothness_joints).
        q: joint angles theta_k (rad), shape (..., n_joints).
        qdot: joint velocities theta_dot_k (rad/s), shape (..., n_joints), batch dimensions
            broadcastable with q's.

    Returns:
        R_s, float32 array of the broadcast batch shape of q and qdot (joint axis summed).

    Raises:
        ValueError: if q and qdot differ in joint count, or "paper" is asked of fewer than two
            joints.
    """
    q, qdot = _f32(q), _f32(qdot)
    if q.ndim < 1 or qdot.ndim < 1 or q.shape[-1] != qdot.shape[-1]:
        raise ValueError(
            f"smoothness_reward needs q and qdot shaped (..., n_joints) with one n_joints, "
            f"got {q.shape} and {qdot.shape}"
        )
    q, qdot = jnp.broadcast_arrays(q, qdot)
    if cfg.smoothness_joints == "paper":
        if q.shape[-1] < PAPER_SMOOTHNESS_JOINTS:
            raise ValueError(
                f'smoothness_joints="paper" sums joints 1-2 but q has {q.shape[-1]} joint(s)'
            )
        q = q[..., :PAPER_SMOOTHNESS_JOINTS]
        qdot = qdot[..., :PAPER_SMOOTHNESS_JOINTS]
    per_joint = cfg.lambda_theta * q**2 + cfg.lambda_v * qdot**2
    return -cfg.w_s * jnp.sum(per_joint, axis=-1)


def time_reward(cfg: RewardConfig, step: jax.typing.ArrayLike) -> jax.Array:
    """Execution-time reward R_t (eq. 14).

    R_t = w_t * ((max_steps_one_episode - step_counter_t) / max_steps_one_episode)^2:
    w_t at step 0, 0 at max_steps_one_episode. The env truncates there, so step never exceeds it
    (past it the literal square would rise again).

    Args:
        cfg: reward constants (w_t, max_steps_one_episode).
        step: step_counter_t, the current time step (int or float), any shape.

    Returns:
        R_t, float32 array of step's shape.
    """
    max_steps = float(cfg.max_steps_one_episode)
    remaining = (max_steps - _f32(step)) / max_steps
    return cfg.w_t * remaining**2


def path_length_reward(cfg: RewardConfig, path_length: jax.typing.ArrayLike) -> jax.Array:
    """Path-length reward R_l (eq. 15).

    R_l = w_l * ((rho - path_length_t) / rho)^2: w_l at zero length, falling to 0 at rho. Literal:
    the square rises again past rho, which `rho` is chosen to exceed.

    Args:
        cfg: reward constants (w_l, rho).
        path_length: path_length_t, end-effector path length so far (m), any shape.

    Returns:
        R_l, float32 array of path_length's shape.
    """
    return cfg.w_l * ((cfg.rho - _f32(path_length)) / cfg.rho) ** 2


def obstacle_reward(cfg: RewardConfig, d_o: jax.typing.ArrayLike) -> jax.Array:
    """Obstacle reward R_o (eq. 16).

    R_o = -collision_penalty           if d_o <= r_D (danger zone, `in_collision`)
        = -mu * max(r_W - d_o, 0)       otherwise, `obstacle_form="proximity"`
        = -mu + max(r_W - d_o, 0)       otherwise, `obstacle_form="literal"` (as printed)

    d_o = +inf (no obstacle) gives max(r_W - d_o, 0) = 0: 0 ("proximity") or -mu ("literal").

    Args:
        cfg: reward constants (collision_penalty, mu, r_D, r_W, obstacle_form).
        d_o: robot-to-obstacle distance min_i d_oi (m), any shape; may be +inf.

    Returns:
        R_o, float32 array of d_o's shape.
    """
    d_o = _f32(d_o)
    intrusion = jnp.maximum(cfg.r_W - d_o, 0.0)
    outside = -cfg.mu * intrusion if cfg.obstacle_form == "proximity" else -cfg.mu + intrusion
    return jnp.where(in_collision(cfg, d_o), -cfg.collision_penalty, outside)


def success_reward_term(
    cfg: RewardConfig,
    d_t: jax.typing.ArrayLike,
    angle_t: jax.typing.ArrayLike,
    qdot: jax.typing.ArrayLike,
    d_o: jax.typing.ArrayLike,
) -> jax.Array:
    """Success reward R_suc (eq. 17), paid only without a collision.

    R_suc = success_reward if d_t <= r_T and theta <= theta_T (both inclusive, `reached_flags`),
    every joint's speed is within v_T (`arrived_flag`; always, as printed, for v_T = inf) and the
    arm is not in collision (`in_collision`), else 0. Eq. 17 as printed does not look at
    collisions, but the text rewards "reaching the target without collision": without the
    condition a crash inside the tolerance earned success_reward - collision_penalty (+1900).

    Args:
        cfg: reward constants (success_reward, r_T, theta_T, v_T, r_D).
        d_t: end-effector-to-target distance (m).
        angle_t: axis-angle orientation error theta (rad), broadcastable with d_t.
        qdot: joint velocities (rad/s), shape (..., n_joints), its batch shape broadcastable too.
        d_o: robot-to-obstacle distance (m), broadcastable with d_t; +inf without obstacles.

    Returns:
        R_suc, float32 array of the broadcast shape.
    """
    position_reached, pose_reached = reached_flags(cfg, d_t, angle_t)
    reached = position_reached & pose_reached & arrived_flag(cfg, qdot)
    return jnp.where(reached & ~in_collision(cfg, d_o), _f32(cfg.success_reward), 0.0)


def arrival_speed_reward(
    cfg: RewardConfig, d_t: jax.typing.ArrayLike, qdot: jax.typing.ArrayLike
) -> jax.Array:
    """Arrival-speed reward R_v (td3x's; not in the paper, off at w_v = 0).

    R_v = -w_v * max(1 - d_t / d_v, 0) * sum_k theta_dot_k^2: zero beyond d_v from the target,
    growing linearly to -w_v * sum_k theta_dot_k^2 at the target, so the policy learns to brake on
    its last approach instead of flying through (pair it with a finite v_T).

    Args:
        cfg: reward constants (w_v, d_v).
        d_t: end-effector-to-target distance (m).
        qdot: joint velocities (rad/s), shape (..., n_joints), its batch shape broadcastable with
            d_t's.

    Returns:
        R_v, float32 array of the broadcast batch shape.
    """
    nearness = jnp.maximum(1.0 - _f32(d_t) / cfg.d_v, 0.0)
    return -cfg.w_v * nearness * jnp.sum(_f32(qdot) ** 2, axis=-1)


# Ten keyword-only inputs, one per paper symbol (the agreed interface); the noqa keeps PLR0913 on
# everywhere else.
def composite_reward(  # noqa: PLR0913
    cfg: RewardConfig,
    *,
    d_prev: jax.typing.ArrayLike,
    d_t: jax.typing.ArrayLike,
    angle_prev: jax.typing.ArrayLike,
    angle_t: jax.typing.ArrayLike,
    q: jax.typing.ArrayLike,
    qdot: jax.typing.ArrayLike,
    step: jax.typing.ArrayLike,
    path_length: jax.typing.ArrayLike,
    d_o: jax.typing.ArrayLike,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Composite reward R = R_a + R_s + R_t + R_l + R_o + R_suc (eq. 9) + td3x's R_v (0 by default).

    Every input may carry leading batch dimensions (q and qdot add a trailing joint axis); they
    broadcast together, and every term is broadcast to that batch shape.

    Args:
        cfg: reward constants.
        d_prev: d_{t-1} (m).
        d_t: d_t (m).
        angle_prev: angle_{t-1} (rad).
        angle_t: angle_t (rad).
        q: joint angles theta_k (rad), shape (..., n_joints).
        qdot: joint velocities theta_dot_k (rad/s), shape (..., n_joints).
        step: step_counter_t.
        path_length: path_length_t (m).
        d_o: min_i d_oi (m); +inf when there is no obstacle.

    Returns:
        (total, terms): total R, and a dict keyed by `TERMS`, each a float32 array of the batch
        shape.
    """
    terms = {
        "R_a": precision_reward(cfg, d_prev, d_t, angle_prev, angle_t),
        "R_s": smoothness_reward(cfg, q, qdot),
        "R_t": time_reward(cfg, step),
        "R_l": path_length_reward(cfg, path_length),
        "R_o": obstacle_reward(cfg, d_o),
        "R_suc": success_reward_term(cfg, d_t, angle_t, qdot, d_o),
        "R_v": arrival_speed_reward(cfg, d_t, qdot),
    }
    batch_shape = jnp.broadcast_shapes(*(term.shape for term in terms.values()))
    terms = {name: jnp.broadcast_to(term, batch_shape) for name, term in terms.items()}
    total = sum(terms.values(), start=jnp.zeros(batch_shape, jnp.float32))
    return total, terms


STATIC_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(RewardConfig) if not f.metadata.get("pytree_node", True)
)
"""`RewardConfig`'s static fields (the episode length and the form selectors)."""
SHAPING_FIELDS: tuple[str, ...] = tuple(
    f.name
    for f in dataclasses.fields(RewardConfig)
    if f.name not in STATIC_FIELDS and f.name not in TASK_FIELDS
)
"""The weights and shaping constants: float fields a vmapped population may vary per run."""
