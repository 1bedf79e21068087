"""A jittable safety shield: a step is taken only if braking from where it leads is collision-free.

The failsafe-trajectory shield of provably safe RL for manipulators (Thumm & Althoff, arXiv
2205.06311, 2303.03339), on td3x's kinematic model: the commanded velocity is held over each
control period, q_next = q + qd dt (`td3x.sim.limits`), so between two steps the arm moves on the
straight joint-space segment from q to q_next.

**The braking motion.** From a state (q, qd, qdd), `braking_motion` repeats `limits.brake_step`:
every joint decelerates at qdd_max towards 0 inside eq. 3's limits, or, where the env has a jerk
limit (`EnvConfig.max_joint_jerk`), with its acceleration ramped at that limit, so that the
failsafe keeps the jerk limit too. A static count K of steps (`braking_steps`) brings it to rest,
at rest it stays, and a motion is verified only if it ends at rest.

**The invariant.** The shield keeps: *braking from the current state is collision-free*. At reset
the arm is at rest in a collision-free start, so braking (standing still) is collision-free. Each
step either accepts a candidate step (q1, qd1) after verifying the segment q -> q1 and the whole
braking motion from (q1, qd1), or takes the first braking step from (q, qd). Braking is
deterministic, so braking from the first braking state is the rest of the current braking motion,
verified when that state's predecessor was accepted (the env stores the acceleration the shield
computed, `ShieldOutcome.qdd`, so the next brake starts from exactly the verified state). Either
way the invariant holds again, and no state the arm passes through, at a step or between steps,
collides. Self-collision pairs count as obstacles.

**The candidates.** `Shield.apply` tries, in order, the proposal, the steps a fraction of the way
from the braking step's velocity to it (`EnvConfig.shield_fractions`) and, with
`EnvConfig.shield_slide`, the slide at its own fractions (`Shield.slide_step`): the proposal's
velocity less its component that closes in on the nearest margin (to first order), projected onto
the limits as the env projects an action, so that an arm pressed against an obstacle by a policy
that keeps pushing into it moves along it instead of standing braked for the rest of the episode.
It takes the first one verified. How a candidate is made is no part of the proof: each is verified
as above, so the invariant holds whichever is taken, and a verified proposal comes first.

**Continuous-time soundness (the swept margin).** The motion is checked at nodes: the segment
q -> q1 and each of the K braking segments split into S equal sub-segments (S = `Shield.substeps`).
Between two nodes q_a, q_b on one segment, every point of capsule c's axis moves at most
    M_c = sum_j R_cj |q_b,j - q_a,j|,
where R_cj bounds the distance from joint j's axis to capsule c's axis segment over all
configurations (`joint_reach`: a chain of joint-anchor-to-anchor distances, each fixed by the
model, plus the farthest capsule end from the last joint's anchor; 0 when joint j does not move
capsule c). A capsule's distance to a fixed convex obstacle is 1-Lipschitz in how far its axis
points move, so on the sub-segment it stays above
    min over s in [0, 1] of max(d_a - s M_c, d_b - (1 - s) M_c) = (d_a + d_b - M_c) / 2.
A sub-segment is therefore safe when, for every checked capsule, with margins m = d - r_D - slack,
    m_a > 0, m_b > 0 and m_a + m_b > M_c,
and likewise for every self-collision pair with m = d_pair - self_collision_margin - slack and M the
sum of both capsules' bounds over the joints that move one of them but not the other (a joint that
moves both turns them rigidly together). The slack (`SLACK`, 0.1 mm) absorbs float32 rounding
between the verified and the executed braking (about 1e-6 m).

**When it leaves the step alone.** One sub-segment at full speed (|Delta q_j| = qd_max_j dt / S)
moves capsule c by at most F_c = sum_j R_cj qd_max_j dt / S (`Shield.obstacle_step_bound`, and
`pair_step_bound` for the pairs). A proposal is accepted unchanged, bit for bit, whenever at every
checked node each capsule's margin exceeds F_c / 2 (and each pair's its own). S is the least count
with every F <= 2 (r_W - r_D - slack), so in particular a motion whose every node has d_o > r_W
and every pair more than r_W - r_D beyond its margin is never touched.

The bound is a statement about td3x's own distances (`Arm.capsule_clearances`,
`Arm.pair_distances`: exact for spheres, capsules and planes, and for boxes a closed form exact
to float32 rounding, below 1e-6 m) and its kinematic model; in dynamic mode the measured motion follows the
commanded one with a tracking error the shield does not bound, so `EnvConfig.check` refuses it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from td3x.sim import geometry, limits, scenes
from td3x.sim.arm import Arm

SLACK = 1e-4
"""Clearance (m) kept beyond r_D and the self-collision margin, against float32 rounding."""

SLIDE_SOFTNESS = 0.005
"""tau (m) of the smooth minimum whose gradient the slide removes (`Shield.slide_normal`): margins
within a few tau of the smallest share its direction, those farther count next to nothing."""

SLIDE_FAR = 1.0
"""Margins (m) beyond this are cut to it before the smooth minimum: far and +inf ones (a capsule
with nothing to check) then weigh nothing and keep every gradient finite."""


def braking_steps(joint_limits: limits.JointLimits, dt: float, jerk_max: float = math.inf) -> int:
    """K: control steps after which braking (`limits.brake_step`) has brought every joint to rest.

    Without a jerk limit a joint at speed |qd| <= qd_max loses qdd_max dt per braking step, so
    ceil(qd_max / (qdd_max dt)) steps stop it; one more covers float32 rounding of the
    subtractions. With one, `limits.brake_horizon` bounds the ramp and the brake. The shield
    checks that every verified braking motion ends at rest, so the count is part of no proof.

    Args:
      joint_limits: eq. 3's limits.
      dt: the control period (s).
      jerk_max: the env's jerk limit (rad/s^3; math.inf: none).

    Returns:
      The static step count K >= 2.
    """
    if jerk_max < math.inf:
        return limits.brake_horizon(joint_limits, jerk_max, dt)
    qd_max = np.asarray(joint_limits.qd_max, np.float64)
    qdd_max = np.asarray(joint_limits.qdd_max, np.float64)
    return int(math.ceil(np.max(qd_max / (qdd_max * dt)) - 1e-9)) + 1


def braking_motion(
    joint_limits: limits.JointLimits,
    q: jax.Array,
    qd: jax.Array,
    qdd: jax.Array,
    dt: float,
    steps: int,
    jerk_max: float = math.inf,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The states of braking to rest from (q, qd, qdd): `limits.brake_step`, repeated.

    Args:
      joint_limits: eq. 3's limits.
      q: joint angles (rad), shape (n,).
      qd: joint velocities (rad/s), shape (n,).
      qdd: the last step's acceleration (rad/s^2), shape (n,), which a jerk limit acts on.
      dt: the control period (s).
      steps: how many braking steps (`braking_steps` reaches rest).
      jerk_max: the env's jerk limit (rad/s^3; math.inf: none).

    Returns:
      (qs, qds, qdds), each (steps, n): the state after each braking step (the start not included).
    """

    def brake(carry, _):
        q, qd, qdd = carry
        q_next, qd_next = limits.brake_step(joint_limits, q, qd, qdd, dt, jerk_max)
        state = (q_next, qd_next, (qd_next - qd) / dt)
        return state, state

    _, motion = jax.lax.scan(brake, (q, qd, qdd), None, length=steps)
    return motion


def joint_reach(scene: scenes.Scene) -> tuple[np.ndarray, np.ndarray]:
    """R_cj: a bound on the distance from joint j's axis to capsule c's axis, over all poses.

    For capsule c on a body whose driven ancestor joints are j_1, ..., j_m (root first), with
    anchors x_1, ..., x_m: R_c,j_i = |x_i+1 - x_i| + ... + |x_m - x_m-1| + max(|a_c - x_m|,
    |b_c - x_m|) (triangle inequality; each term is fixed by the model, since consecutive anchors
    sit on one rigid body and a hinge anchor lies on its own axis). The distance to the axis is at
    most the distance to the anchor, and the farthest point of a segment from a point is an end.
    The terms are measured at the model's default pose and checked at a second pose.

    Args:
      scene: the parsed scene (hinge joints, the collision capsules).

    Returns:
      (reach, moves): reach (L, n) float32 in metres and moves (L, n) bool, whether joint j turns
      capsule c (reach is 0 where it does not).

    Raises:
      ValueError: the model's distances are not fixed (a joint that is no hinge, or several
        driven joints on one body), so the bound does not apply.
    """
    model = scene.model
    joints = [int(j) for j in scene.joint_ids]
    bodies = model.geom_bodyid[np.asarray(scene.capsule_geoms)]
    moves = np.zeros((len(bodies), len(joints)), bool)
    for c, body in enumerate(bodies):
        chain = set()
        while body > 0:
            chain.add(int(body))
            body = model.body_parentid[body]
        moves[c] = [int(model.jnt_bodyid[j]) in chain for j in joints]

    def measure(qpos: np.ndarray) -> np.ndarray:
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        anchors = data.xanchor[joints]
        axis = data.geom_xmat[scene.capsule_geoms].reshape(-1, 3, 3)[:, :, 2]
        half = scene.capsule_half_length[:, None] * axis
        ends = np.stack(
            [
                data.geom_xpos[scene.capsule_geoms] - half,
                data.geom_xpos[scene.capsule_geoms] + half,
            ],
            1,
        )
        reach = np.zeros(moves.shape)
        for c in range(len(bodies)):
            chain = np.flatnonzero(moves[c])
            if chain.size == 0:
                continue
            last = anchors[chain[-1]]
            tail = np.max(np.linalg.norm(ends[c] - last, axis=-1))
            links = np.linalg.norm(np.diff(anchors[chain], axis=0), axis=-1)
            reach[c, chain] = tail + np.concatenate([np.cumsum(links[::-1])[::-1], [0.0]])
        return reach

    reach = measure(model.qpos0.copy())
    other = model.qpos0.copy()
    low, high = model.jnt_range[joints].T
    other[scene.qpos_adr] = np.random.default_rng(0).uniform(low, high)
    if not np.allclose(reach, measure(other), atol=1e-6):
        raise ValueError(
            "the shield's swept bound needs a chain of hinge joints whose anchors keep their "
            "distances in every pose; this model's do not"
        )
    return (reach * (1 + 1e-6) + 1e-7).astype(np.float32) * moves, moves


@struct.dataclass
class ShieldOutcome:
    """What the shield did to one proposed step.

    Attributes:
      q: the joint angles the arm goes to (rad), the proposal's or the braking step's.
      qd: the commanded velocity of that step (rad/s).
      qdd: its acceleration (qd - qd0) / dt (rad/s^2), as the shield verified the braking from it.
      intervened: 1 where the step differs from the proposal.
      change: max_j |qd_j - qd_proposed,j| (rad/s), 0 where it did not intervene.
    """

    q: jax.Array
    qd: jax.Array
    qdd: jax.Array
    intervened: jax.Array
    change: jax.Array


class Shield:
    """One scene's safety shield: the swept-margin check of a step and its braking motion."""

    def __init__(
        self,
        arm: Arm,
        dt: float,
        r_W: float,
        fractions: tuple[float, ...] = (1.0,),
        jerk_max: float = math.inf,
        slide: tuple[float, ...] = (),
    ):
        """Reads the swept bounds and the step counts from the arm's scene, once.

        Args:
          arm: the arm (its kinematics, eq. 3's limits, r_D and the self-collision margin).
          dt: the control period (s).
          r_W: the warning radius (m) that sets the sub-step count (`substeps`).
          fractions: the candidate steps, largest first: 1.0 is the proposal, f < 1 the braking
            step's velocity moved the fraction f of the way to the proposal's
            (`EnvConfig.shield_fractions`).
          jerk_max: the env's jerk limit (rad/s^3), which the braking keeps; math.inf: none.
          slide: after the proposal's candidates, the slide (`slide_step`) at these fractions,
            largest first, as ``fractions`` scale the proposal (`EnvConfig.shield_slide`,
            ``shield_slide_fractions``); (): no slide.
        """
        self.fractions = tuple(float(f) for f in fractions)
        self.jerk_max = float(jerk_max)
        self.slide = tuple(float(f) for f in slide)
        scene = arm.scene
        self.arm = arm
        self.dt = dt
        self.steps = braking_steps(arm.limits, dt, self.jerk_max)
        reach, moves = joint_reach(scene)
        pairs = np.asarray(scene.self_pairs, int).reshape(-1, 2)
        i, j = pairs[:, 0], pairs[:, 1]
        pair_reach = reach[i] * (moves[i] & ~moves[j]) + reach[j] * (moves[j] & ~moves[i])
        self.obstacle_reach = jnp.asarray(reach[np.asarray(scene.obstacle_capsules)])
        self.pair_reach = jnp.asarray(pair_reach, jnp.float32)
        full = np.asarray(arm.limits.qd_max) * dt
        fastest = max(
            float(np.max(np.asarray(self.obstacle_reach) @ full, initial=0.0)),
            float(np.max(pair_reach @ full, initial=0.0)),
        )
        band = max(r_W - arm.r_D - SLACK, 0.01)
        self.substeps = max(1, math.ceil(fastest / (2.0 * band)))
        """S: sub-segments per step of the checked motion (see the module docstring)."""
        self.obstacle_step_bound = np.asarray(self.obstacle_reach) @ full / self.substeps
        """F_c (m): how far one full-speed sub-segment can move each obstacle-checked capsule."""
        self.pair_step_bound = pair_reach @ full / self.substeps
        """F_p (m): how far it can move each self-collision pair's capsules against each other."""

    def braking(
        self, q1: jax.Array, qd1: jax.Array, qdd1: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The K-step braking motion from (q1, qd1, qdd1): `braking_motion` with this env's rules."""
        return braking_motion(self.arm.limits, q1, qd1, qdd1, self.dt, self.steps, self.jerk_max)

    def nodes(self, q0: jax.Array, q1: jax.Array, braking_qs: jax.Array) -> jax.Array:
        """The configurations checked for the step q0 -> q1 and the braking motion after it.

        Args:
          q0: the current joint angles (rad), (n,).
          q1: the proposed next joint angles (rad), (n,).
          braking_qs: the braking motion's joint angles from q1 (`braking`), (K, n).

        Returns:
          ((K + 1) S + 1, n): q0, then every segment's S - 1 inner nodes and its end.
        """
        states = jnp.concatenate([q0[None], q1[None], braking_qs])
        frac = jnp.arange(self.substeps, dtype=jnp.float32) / self.substeps
        inner = states[:-1, None] + frac[None, :, None] * (states[1:] - states[:-1])[:, None]
        return jnp.concatenate([inner.reshape(-1, q0.shape[-1]), states[-1:]])

    def verify(self, nodes: jax.Array, obstacles: geometry.Obstacles) -> jax.Array:
        """Whether the joint-space path through `nodes` is collision-free by the swept margin.

        Args:
          nodes: (N, n) configurations, consecutive ones joined by straight joint-space segments.
          obstacles: the episode's obstacles.

        Returns:
          A bool scalar: every node clears r_D and the self-collision margin by more than SLACK
          and every sub-segment's two end margins sum to more than its swept bound.
        """
        obstacle, pair = jax.vmap(self._margin_parts, in_axes=(0, None))(nodes, obstacles)
        step = jnp.abs(jnp.diff(nodes, axis=0))
        margins = (
            (obstacle - SLACK, step @ self.obstacle_reach.T),
            (pair - SLACK, step @ self.pair_reach.T),
        )
        return jnp.all(jnp.stack([_swept_safe(m, bound) for m, bound in margins]))

    def _margin_parts(
        self, q: jax.Array, obstacles: geometry.Obstacles
    ) -> tuple[jax.Array, jax.Array]:
        """The obstacle margins (C,) and the self-collision pairs' (P,) at one configuration.

        Each capsule's d_o - r_D, and each pair's distance less the self-collision margin (m).
        """
        caps = self.arm.kinematics.forward(q).capsules
        return (
            self.arm.capsule_clearances(caps, obstacles) - self.arm.r_D,
            self.arm.pair_distances(caps) - self.arm.self_collision_margin,
        )

    def margins(self, q: jax.Array, obstacles: geometry.Obstacles) -> jax.Array:
        """The margins `verify` checks, at one configuration, without the slack.

        Args:
          q: joint angles (rad), (n,).
          obstacles: the episode's obstacles.

        Returns:
          (C + P,): each obstacle-checked capsule's d_o - r_D, then each self-collision pair's
          distance less the self-collision margin (m; +inf for a capsule with nothing to check).
        """
        return jnp.concatenate(self._margin_parts(q, obstacles))

    def slide_normal(self, q: jax.Array, obstacles: geometry.Obstacles) -> jax.Array:
        """g: the joint-space gradient at q of a smooth minimum of the `margins`.

        The smooth minimum is -tau log sum_i exp(-min(m_i, `SLIDE_FAR`) / tau), tau =
        `SLIDE_SOFTNESS`: its gradient is the margins' gradients weighted by softmax(-m / tau),
        so near the one smallest margin it is that margin's gradient, and where two are about
        as small (a capsule between two boards, or two capsules on one) it is a blend of both
        instead of whichever happens to be smaller at this step. (Each capsule's own minimum
        over the obstacles stays the hard one of `Arm.capsule_clearances`.)

        Args:
          q: joint angles (rad), (n,).
          obstacles: the episode's obstacles.

        Returns:
          (n,) in m/rad: the direction in which the nearest margins grow fastest (0 where no
          margin is below `SLIDE_FAR`).
        """

        def smallest(q):
            m = jnp.minimum(self.margins(q, obstacles), SLIDE_FAR)
            return -SLIDE_SOFTNESS * jax.nn.logsumexp(-m / SLIDE_SOFTNESS)

        return jax.grad(smallest)(q)

    def slide_step(
        self,
        q0: jax.Array,
        qd0: jax.Array,
        qdd0: jax.Array,
        qd1: jax.Array,
        obstacles: geometry.Obstacles,
    ) -> tuple[jax.Array, jax.Array]:
        """The slide: the proposal's velocity less the part that closes in on the nearest margins.

        With g = `slide_normal` at q0, qd = qd1 - min(0, g . qd1) g / |g|^2: only an approaching
        component is removed, to first order the nearest margins stop shrinking and the rest of
        the proposal goes on. It is then projected as the env projects an action
        (`limits.command_step`: eq. 3's window relative to qd0 and the jerk limit's relative to
        qdd0), so it keeps every limit
        the proposal keeps. Nothing here is part of the proof: the slide is one more candidate
        that `apply` verifies like every other.

        Args:
          q0: the current commanded joint angles (rad), (n,).
          qd0: the current commanded velocity (rad/s), (n,).
          qdd0: the current step's acceleration (rad/s^2), (n,).
          qd1: the proposed step's velocity (rad/s).
          obstacles: the episode's obstacles.

        Returns:
          (q, qd): the slide step's joint angles and velocity.
        """
        g = self.slide_normal(q0, obstacles)
        gg = jnp.sum(g * g)
        approach = jnp.minimum(jnp.sum(g * qd1), 0.0)
        qd = qd1 - jnp.where(gg > 0, approach / jnp.where(gg > 0, gg, 1.0), 0.0) * g
        return limits.command_step(
            self.arm.limits, q0, qd0, qdd0, qd, self.dt, self.jerk_max, self.steps
        )

    def apply(
        self,
        q0: jax.Array,
        qd0: jax.Array,
        qdd0: jax.Array,
        q1: jax.Array,
        qd1: jax.Array,
        obstacles: geometry.Obstacles,
    ) -> ShieldOutcome:
        """The first candidate step whose braking is verified, else the braking step from (q0, qd0).

        The candidates (checked in one vmapped batch, in this order) are the proposal at each of
        `fractions`: the proposal itself and, for f < 1, qd = qd_brake + f (qd1 - qd_brake),
        q = q0 + qd dt (eq. 3's window and the jerk limit's are boxes that hold both qd_brake
        and qd1, so they hold each of them too); then the slide (`slide_step`, projected into
        those windows as the proposal is) at each of ``slide``'s fractions, by the same rule.
        A candidate is taken when the step to it and its braking motion pass `verify` and that
        motion ends at rest, so every candidate, the slide's too, keeps the invariant, and a
        verified proposal is taken as it is, bit for bit.

        Args:
          q0: the current commanded joint angles (rad), (n,).
          qd0: the current commanded velocity (rad/s), (n,).
          qdd0: the current step's acceleration (rad/s^2), (n,): `ShieldOutcome.qdd` of the
            step that led here (0 at rest after a reset).
          q1: the proposed next joint angles (rad), after eq. 3's projection.
          qd1: the proposed step's velocity (rad/s).
          obstacles: the episode's obstacles.

        Returns:
          The step to take and whether (and by how much) it differs from the proposal.
        """
        lim = self.arm.limits
        brake_q, brake_qd = limits.brake_step(lim, q0, qd0, qdd0, self.dt, self.jerk_max)

        def scaled(q, qd, fractions):
            """A step (q, qd) at each of ``fractions``, from the braking step's velocity."""
            if fractions == (1.0,):
                return q[None], qd[None]
            f = jnp.asarray(fractions, jnp.float32)[:, None]
            qd_f = jnp.where(f == 1.0, qd, brake_qd + f * (qd - brake_qd))
            q_f = jnp.where(f == 1.0, q, jnp.clip(q0 + qd_f * self.dt, lim.q_min, lim.q_max))
            return q_f, qd_f

        q_c, qd_c = scaled(q1, qd1, self.fractions)
        if self.slide:
            slide = self.slide_step(q0, qd0, qdd0, qd1, obstacles)
            q_s, qd_s = scaled(*slide, self.slide)
            q_c, qd_c = jnp.concatenate([q_c, q_s]), jnp.concatenate([qd_c, qd_s])
        qdd_c = (qd_c - qd0) / self.dt

        def safe(q, qd, qdd):
            qs, qds, _ = self.braking(q, qd, qdd)
            return self.verify(self.nodes(q0, q, qs), obstacles) & jnp.all(qds[-1] == 0.0)

        verified = jax.vmap(safe)(q_c, qd_c, qdd_c)
        first = jnp.argmax(verified)  # the first verified: the proposal's before the slide's
        take = verified[first]
        q = jnp.where(take, q_c[first], brake_q)
        qd = jnp.where(take, qd_c[first], brake_qd)
        qdd = jnp.where(take, qdd_c[first], (brake_qd - qd0) / self.dt)
        intervened = jnp.any(q != q1) | jnp.any(qd != qd1)
        return ShieldOutcome(
            q=q, qd=qd, qdd=qdd, intervened=intervened, change=jnp.max(jnp.abs(qd - qd1))
        )


def _swept_safe(margins: jax.Array, bounds: jax.Array) -> jax.Array:
    """Margins (N, C) at the nodes and swept bounds (N - 1, C) of the sub-segments: all safe."""
    if margins.shape[-1] == 0:
        return jnp.ones((), bool)
    ends = (margins[:-1] > 0) & (margins[1:] > 0) & (margins[:-1] + margins[1:] > bounds)
    return jnp.all(ends)
