"""Checks a td3x scene with native MuJoCo: home clearance and the acceptance of its sampling boxes.

A dev tool for tuning scenes (``mjcf/scenes/*.xml`` or a user's file). It applies the env's
collision rule in float64 with ``mujoco.mj_geomDistance``:

* every arm capsule (capsule geoms of the ``base`` subtree in group 3) that moves must stay at least
  r_D (0.05 m) from every obstacle (collision-enabled geoms outside the arm); capsules whose height
  cannot change (the base and shoulder) are not checked against planes (the floor), and capsules that
  cannot move at all (the base) are not checked against obstacles;
* the capsule pairs of the custom text ``td3x_self_collision_pairs`` must not touch (distance > 0).

Cylinder obstacles are measured as their enclosing capsule, as the env does.

Usage::

    python experiments/tools/check_scene.py shelf            # a bundled scene
    python experiments/tools/check_scene.py my_cell.xml -n 5000
    python experiments/tools/check_scene.py open --pairs     # self-collision pair statistics
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from pathlib import Path

import mujoco
import numpy as np

MJCF_DIR = Path(__file__).resolve().parents[2] / "mjcf"
R_DANGER = 0.05
"""r_D (m): a capsule closer than this to an obstacle is in collision (the paper's 0.05 m)."""
NUMERICS = (
    "td3x_home",
    "td3x_start_qlow",
    "td3x_start_qhigh",
    "td3x_target_qlow",
    "td3x_target_qhigh",
    "td3x_target_fallback",
)
_FAR = 10.0


@dataclasses.dataclass
class Checker:
    """The env's collision rule for one compiled scene.

    Attributes:
      model: the compiled scene (cylinder obstacles turned into capsules).
      data: scratch data for kinematics.
      capsules: ids of the arm's collision capsules.
      obstacle_caps: ids of the capsules checked against obstacles (those that move).
      floor_caps: ids of the capsules checked against planes (those whose height changes).
      obstacles: ids of the obstacle geoms.
      planes: which entries of ``obstacles`` are planes.
      self_pairs: (P, 2) geom ids of the self-collision pairs.
      r_danger: r_D (m).
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    capsules: np.ndarray
    obstacle_caps: np.ndarray
    floor_caps: np.ndarray
    obstacles: np.ndarray
    planes: np.ndarray
    self_pairs: np.ndarray
    r_danger: float = R_DANGER

    def distances(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clearances of one configuration.

        Args:
          q: joint angles (rad), shape (nq,).

        Returns:
          (obstacle, self): obstacle[i, j] is the distance (m) of capsule ``capsules[i]`` to
          obstacle ``obstacles[j]`` (inf where that pair is not checked); self[p] is the distance of
          self-collision pair p.
        """
        m, d = self.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        fromto = np.zeros(6)
        obs = np.full((len(self.capsules), len(self.obstacles)), np.inf)
        for i, cap in enumerate(self.capsules):
            for j, geom in enumerate(self.obstacles):
                checked = cap in self.floor_caps if self.planes[j] else cap in self.obstacle_caps
                if checked:
                    obs[i, j] = mujoco.mj_geomDistance(m, d, cap, geom, _FAR, fromto)
        pairs = np.array(
            [mujoco.mj_geomDistance(m, d, a, b, _FAR, fromto) for a, b in self.self_pairs]
        )
        return obs, pairs

    def is_valid(self, q: np.ndarray) -> bool:
        """Whether a configuration is collision-free by the env's rule.

        Args:
          q: joint angles (rad), shape (nq,).

        Returns:
          True when every checked capsule keeps r_D from the obstacles and no self pair touches.
        """
        obs, pairs = self.distances(q)
        return bool(np.all(obs >= self.r_danger) and np.all(pairs > 0.0))


def scene_path(scene: str) -> Path:
    """Maps a bundled scene name or a file path to the scene file.

    Args:
      scene: ``open``, ``shelf``... or the path of an MJCF file.

    Returns:
      The file's path.
    """
    path = Path(scene)
    return path if path.suffix == ".xml" else MJCF_DIR / "scenes" / f"{scene}.xml"


def make_checker(model: mujoco.MjModel) -> Checker:
    """Builds the collision rule of a compiled scene.

    Args:
      model: the compiled scene; its cylinder obstacles are turned into capsules in place.

    Returns:
      The `Checker`.
    """
    root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    in_arm = model.body_rootid[model.geom_bodyid] == root
    capsules = np.flatnonzero(
        in_arm & (model.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE) & (model.geom_group == 3)
    )
    collides = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    obstacles = np.flatnonzero(~in_arm & collides)
    for g in obstacles:
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            model.geom_type[g] = mujoco.mjtGeom.mjGEOM_CAPSULE
            model.geom_rbound[g] = model.geom_size[g, 0] + model.geom_size[g, 1]
    planes = model.geom_type[obstacles] == mujoco.mjtGeom.mjGEOM_PLANE
    data = mujoco.MjData(model)
    moves, height_moves = _capsule_mobility(model, data, capsules)
    names = _self_pair_names(model)
    ids = [[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in p] for p in names]
    return Checker(
        model=model,
        data=data,
        capsules=capsules,
        obstacle_caps=capsules[moves],
        floor_caps=capsules[height_moves],
        obstacles=obstacles,
        planes=planes,
        self_pairs=np.asarray(ids, dtype=int).reshape(-1, 2),
    )


def _capsule_mobility(
    model: mujoco.MjModel, data: mujoco.MjData, capsules: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Which capsules move at all and which change height, over random in-limit configurations."""
    rng = np.random.default_rng(0)
    ends, heights = [], []
    for _ in range(32):
        data.qpos[:] = rng.uniform(*model.jnt_range.T)
        mujoco.mj_kinematics(model, data)
        axis = data.geom_xmat[capsules].reshape(-1, 3, 3)[:, :, 2]
        half = model.geom_size[capsules, 1][:, None] * axis
        a, b = data.geom_xpos[capsules] - half, data.geom_xpos[capsules] + half
        ends.append(np.concatenate([a, b], axis=1))
        heights.append(np.minimum(a[:, 2], b[:, 2]))
    moves = np.ptp(np.stack(ends), axis=0).max(axis=1) > 1e-9
    height_moves = np.ptp(np.stack(heights), axis=0) > 1e-9
    return moves, height_moves


def _self_pair_names(model: mujoco.MjModel) -> list[list[str]]:
    """The ``geomA:geomB`` entries of the custom text ``td3x_self_collision_pairs``."""
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, "td3x_self_collision_pairs")
    if idx < 0:
        return []
    adr, size = model.text_adr[idx], model.text_size[idx]
    text = bytes(model.text_data[adr : adr + size]).decode().rstrip("\x00")
    return [item.split(":") for item in text.split()]


def numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    """Reads a custom numeric of the model.

    Args:
      model: the compiled scene.
      name: the numeric's name.

    Returns:
      Its values, float64.

    Raises:
      KeyError: the model has no such numeric.
    """
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if idx < 0:
        raise KeyError(f"custom numeric '{name}' missing")
    adr, size = model.numeric_adr[idx], model.numeric_size[idx]
    return model.numeric_data[adr : adr + size].copy()


def tcp_position(checker: Checker, q: np.ndarray) -> np.ndarray:
    """World position (m) of the ``tcp`` site at configuration q."""
    checker.data.qpos[:] = q
    mujoco.mj_kinematics(checker.model, checker.data)
    return checker.data.site("tcp").xpos.copy()


def sample_box(
    checker: Checker, low: np.ndarray, high: np.ndarray, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Draws n uniform configurations from a joint box and applies the collision rule.

    Args:
      checker: the scene's collision rule.
      low: lower corner (rad).
      high: upper corner (rad).
      n: number of samples.
      seed: numpy seed.

    Returns:
      (q, valid): the samples (n, nq) and whether each is collision-free.
    """
    q = np.random.default_rng(seed).uniform(low, high, size=(n, len(low)))
    return q, np.array([checker.is_valid(x) for x in q])


def straight_line_blocked(
    checker: Checker, starts: np.ndarray, targets: np.ndarray, steps: int = 40
) -> float:
    """Fraction of valid start/target pairs whose straight joint-space segment collides.

    A measure of how much the scene forces the arm to go around something.

    Args:
      checker: the scene's collision rule.
      starts: valid start configurations (k, nq).
      targets: valid target configurations (k, nq), paired with starts.
      steps: interpolation points per segment.

    Returns:
      The blocked fraction in [0, 1].
    """
    s = np.linspace(0.0, 1.0, steps)[:, None]
    blocked = [
        not all(checker.is_valid(x) for x in (1 - s) * a + s * b)
        for a, b in zip(starts, targets, strict=True)
    ]
    return float(np.mean(blocked)) if blocked else float("nan")


def report_home(checker: Checker, home: np.ndarray) -> None:
    """Prints the home configuration's clearance per arm capsule and its validity."""
    m = checker.model
    obs, pairs = checker.distances(home)
    print("home clearance (m): capsule -> nearest obstacle / floor")
    for i, cap in enumerate(checker.capsules):
        row = obs[i]
        if np.all(np.isinf(row)):
            continue
        j = int(np.argmin(row))
        other = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, checker.obstacles[j])
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, cap)
        print(f"  {name:12s} {row[j]:7.3f}  ({other})")
    if len(pairs):
        k = int(np.argmin(pairs))
        a, b = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in checker.self_pairs[k])
        print(f"  nearest self pair {a}:{b} {pairs[k]:.3f}")
    in_limits = np.all((home >= m.jnt_range[:, 0]) & (home <= m.jnt_range[:, 1]))
    print(
        f"home valid: {checker.is_valid(home)}, within limits: {in_limits}, tcp {tcp_position(checker, home)}"
    )


def report_box(
    checker: Checker, label: str, low: np.ndarray, high: np.ndarray, n: int
) -> np.ndarray:
    """Prints a sampling box's acceptance rate and where its valid samples put the tcp.

    Args:
      checker: the scene's collision rule.
      label: ``start`` or ``target``.
      low: lower corner (rad).
      high: upper corner (rad).
      n: number of samples.

    Returns:
      The valid samples.
    """
    rng_limits = checker.model.jnt_range
    inside = np.all((low >= rng_limits[:, 0]) & (high <= rng_limits[:, 1]) & (low <= high))
    q, valid = sample_box(checker, low, high, n, seed=1 if label == "start" else 2)
    good = q[valid]
    print(f"{label}: box within limits {inside}; collision-free {valid.mean() * 100:.1f}% of {n}")
    if len(good):
        tcp = np.array([tcp_position(checker, x) for x in good])
        reach = np.linalg.norm(tcp - [0.0, 0.0, 0.152], axis=1)
        lo, hi = tcp.min(axis=0), tcp.max(axis=0)
        print(
            f"  tcp x [{lo[0]:.2f}, {hi[0]:.2f}] y [{lo[1]:.2f}, {hi[1]:.2f}] z [{lo[2]:.2f}, {hi[2]:.2f}]"
        )
        print(f"  reach from the shoulder [{reach.min():.2f}, {reach.max():.2f}] m")
    return good


def report_pairs(checker: Checker, n: int) -> None:
    """Prints distance statistics of every capsule pair on bodies at least two apart in the chain."""
    m, d = checker.model, checker.data
    rng = np.random.default_rng(3)
    caps = checker.capsules
    depth = {b: 0 for b in range(m.nbody)}
    for b in range(1, m.nbody):
        depth[b] = depth[m.body_parentid[b]] + 1
    candidates = [
        (a, b)
        for a, b in itertools.combinations(caps, 2)
        if abs(depth[m.geom_bodyid[a]] - depth[m.geom_bodyid[b]]) >= 2
    ]
    listed = {tuple(sorted(p)) for p in checker.self_pairs.tolist()}
    dist = np.zeros((n, len(candidates)))
    fromto = np.zeros(6)
    for i in range(n):
        d.qpos[:] = 0.0 if i == 0 else rng.uniform(*m.jnt_range.T)
        mujoco.mj_kinematics(m, d)
        dist[i] = [mujoco.mj_geomDistance(m, d, a, b, _FAR, fromto) for a, b in candidates]
    print(f"capsule pairs two or more bodies apart, {n} samples (first = zero pose)")
    for k, (a, b) in enumerate(candidates):
        na, nb = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in (a, b))
        mark = "listed" if tuple(sorted((a, b))) in listed else "NOT listed"
        col = dist[:, k]
        print(
            f"  {na + ':' + nb:24s} zero {col[0]:6.3f} min {col.min():7.3f} max {col.max():6.3f} "
            f"overlap {np.mean(col <= 0) * 100:5.2f}%  {mark}"
        )


def main() -> None:
    """Parses the command line and prints the scene report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", help="bundled scene name or MJCF path")
    parser.add_argument("-n", type=int, default=2000, help="samples per box")
    parser.add_argument("--pairs", action="store_true", help="self-collision pair statistics")
    args = parser.parse_args()
    model = mujoco.MjModel.from_xml_path(str(scene_path(args.scene)))
    checker = make_checker(model)
    if args.pairs:
        report_pairs(checker, args.n)
        return
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in checker.obstacles]
    print(f"scene {args.scene}: obstacles {', '.join(names)}")
    values = {name: numeric(model, name) for name in NUMERICS}
    report_home(checker, values["td3x_home"])
    starts = report_box(
        checker, "start", values["td3x_start_qlow"], values["td3x_start_qhigh"], args.n
    )
    targets = report_box(
        checker, "target", values["td3x_target_qlow"], values["td3x_target_qhigh"], args.n
    )
    fallback = values["td3x_target_fallback"]
    print(
        f"fallback target valid: {checker.is_valid(fallback)}, tcp {tcp_position(checker, fallback)}"
    )
    k = min(len(starts), len(targets), 200)
    blocked = straight_line_blocked(checker, starts[:k], targets[:k])
    print(f"straight joint-space start->target segments that collide: {blocked * 100:.1f}% of {k}")


if __name__ == "__main__":
    main()
