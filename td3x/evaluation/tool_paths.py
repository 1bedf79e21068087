"""The tool-centre paths of one or several planners in 3D among the scene's obstacles.

`tool_path_3d` draws them with start and target marked, at equal axis scale, the obstacles as
meshes (spheres, capsules as tubes, boxes, the floor), and writes the figure to a file; the
figure is built on a `matplotlib.figure.Figure` of its own (`td3x.evaluation.plots.new_figure`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from td3x.evaluation import plots

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from td3x.sim.env import ArmReachEnv
    from td3x.sim.geometry import Obstacles

PathLike = str | os.PathLike
_SPHERE_RES = 16
_TUBE_RES = 20


def _sphere_mesh(centre: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    u = np.linspace(0.0, 2.0 * np.pi, _SPHERE_RES)
    v = np.linspace(0.0, np.pi, _SPHERE_RES // 2 + 1)
    return (
        centre[0] + radius * np.outer(np.cos(u), np.sin(v)),
        centre[1] + radius * np.outer(np.sin(u), np.sin(v)),
        centre[2] + radius * np.outer(np.ones_like(u), np.cos(v)),
    )


def _orthonormal(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to ``axis`` and to each other."""
    axis = axis / np.linalg.norm(axis)
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _tube_mesh(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """The side of the cylinder of ``radius`` around segment a-b."""
    axis = b - a
    if np.linalg.norm(axis) < 1e-9:
        axis = np.array([0.0, 0.0, 1e-9])
    e1, e2 = _orthonormal(axis)
    u = np.linspace(0.0, 2.0 * np.pi, _TUBE_RES)
    ring = radius * (np.outer(np.cos(u), e1) + np.outer(np.sin(u), e2))
    side = np.stack([a + ring, b + ring], axis=1)
    return side[..., 0], side[..., 1], side[..., 2]


def _box_faces(pos: np.ndarray, rot: np.ndarray, half: np.ndarray) -> list[np.ndarray]:
    """The 6 faces (4 corners each, world frame) of an oriented box."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
    corners = pos + (signs * half) @ rot.T
    quads = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
    return [corners[list(quad)] for quad in quads]


def _obstacle_points(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Points bounding the finite obstacles (box corners, sphere/capsule extremes)."""
    points = [np.zeros((0, 3))]
    for centre, radius in zip(obs["sphere_pos"], obs["sphere_radius"], strict=True):
        points.append(centre + radius * np.vstack([np.eye(3), -np.eye(3)]))
    for a, b, radius in zip(obs["capsule_a"], obs["capsule_b"], obs["capsule_radius"], strict=True):
        points.append(np.vstack([p + radius * s * np.eye(3) for p in (a, b) for s in (1, -1)]))
    for pos, rot, half in zip(obs["box_pos"], obs["box_rot"], obs["box_half"], strict=True):
        points.append(np.vstack(_box_faces(pos, rot, half)))
    return np.vstack(points)


def _draw_obstacles(ax: Any, obs: dict[str, np.ndarray], centre: np.ndarray, half: float) -> None:
    """Spheres and capsules as surfaces, boxes as faces, planes as a grid over the view."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    style = {"color": "0.55", "alpha": 0.3, "linewidth": 0, "shade": True}
    for c, radius in zip(obs["sphere_pos"], obs["sphere_radius"], strict=True):
        ax.plot_surface(*_sphere_mesh(c, float(radius)), gid="obstacle_sphere", **style)
    for a, b, radius in zip(obs["capsule_a"], obs["capsule_b"], obs["capsule_radius"], strict=True):
        ax.plot_surface(*_tube_mesh(a, b, float(radius)), gid="obstacle_capsule", **style)
        for end in (a, b):
            ax.plot_surface(*_sphere_mesh(end, float(radius)), gid="obstacle_capsule_cap", **style)
    for pos, rot, box_half in zip(obs["box_pos"], obs["box_rot"], obs["box_half"], strict=True):
        faces = Poly3DCollection(
            _box_faces(pos, rot, box_half),
            facecolor=(0.55, 0.45, 0.35, 0.18),
            edgecolor=(0.3, 0.25, 0.2, 0.7),
            linewidth=0.6,
        )
        faces.set_gid("obstacle_box")
        ax.add_collection3d(faces)
    for point, normal in zip(obs["plane_point"], obs["plane_normal"], strict=True):
        normal = normal / np.linalg.norm(normal)
        origin = centre - np.dot(centre - point, normal) * normal
        e1, e2 = _orthonormal(normal)
        ticks = np.linspace(-half, half, 9)
        for t in ticks:
            for u, v in ((e1, e2), (e2, e1)):
                seg = np.stack([origin + t * u - half * v, origin + t * u + half * v])
                ax.plot(*seg.T, color="0.75", linewidth=0.5, gid="obstacle_plane")


def _tool_path_figure(
    paths: dict[str, np.ndarray],
    obs: dict[str, np.ndarray],
    target_pos: np.ndarray | None,
    title: str,
    side_by_side: bool = False,
) -> Figure:
    """The 3D figure of ``paths``, tool positions (T+1, 3) per planner.

    All in one panel, or one panel each (``side_by_side``: one scale, each titled by its planner).
    """
    points = [*paths.values(), _obstacle_points(obs), np.zeros((1, 3))]
    if target_pos is not None:
        points.append(target_pos[None])
    cloud = np.vstack(points)
    centre = 0.5 * (cloud.min(axis=0) + cloud.max(axis=0))
    half = 0.5 * float(np.max(cloud.max(axis=0) - cloud.min(axis=0))) * 1.05 + 1e-3
    names = list(paths)
    panels = [[name] for name in names] if side_by_side else [names]
    fig = plots.new_figure(7.5 * len(panels), 7.0)
    for k, panel in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1, projection="3d")
        _draw_obstacles(ax, obs, centre, half)
        ax.scatter([0.0], [0.0], [0.0], color="k", marker="^", s=40, label="robot base")
        for name in panel:
            pos, color = paths[name], f"C{names.index(name) % 10}"
            ax.plot(*pos.T, color=color, linewidth=2.0, label=name, gid="path")
            ax.scatter(*pos[0], color=color, marker="o", s=40, edgecolor="k", depthshade=False)
            ax.scatter(*pos[-1], color=color, marker="s", s=30, edgecolor="k", depthshade=False)
        if target_pos is not None:
            ax.scatter(
                *target_pos,
                color="gold",
                marker="*",
                s=220,
                edgecolor="k",
                label="target",
                depthshade=False,
            )
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_box_aspect((1.0, 1.0, 1.0))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.legend(loc="upper left", fontsize="small", title="o start, \u25a0 end")
        ax.set_title(panel[0] if side_by_side else title)
    if side_by_side:
        fig.suptitle(title)
    return fig


def _obstacle_arrays(obstacles: Obstacles) -> dict[str, np.ndarray]:
    names = (
        "sphere_pos",
        "sphere_radius",
        "capsule_a",
        "capsule_b",
        "capsule_radius",
        "box_pos",
        "box_rot",
        "box_half",
        "plane_point",
        "plane_normal",
    )
    return {name: np.asarray(getattr(obstacles, name), np.float64) for name in names}


def tool_path_3d(
    env: ArmReachEnv,
    trajectories: Mapping[str, np.ndarray] | np.ndarray,
    out_path: PathLike,
    obstacles: Obstacles | None = None,
    target_pos: np.ndarray | None = None,
    *,
    title: str,
    side_by_side: bool = False,
) -> Path:
    """Plots the tool-centre paths of joint trajectories in 3D among the obstacles.

    Positions are ``env.arm.tool_poses(q)`` (native MuJoCo forward kinematics). Spheres and capsules
    draw as translucent surfaces, boxes as faces with edges, planes as a grid over the view; the
    robot base (world origin) is a black triangle, each path's start a circle and its end a
    square in the path's colour, the target a gold star. Axes share one scale.

    Args:
        env: the env whose robot and scene the trajectories belong to.
        trajectories: planner name -> joint trajectory q (T+1, n), or one q (named "trajectory").
        out_path: the picture file to write.
        obstacles: the obstacle layout to draw; None draws ``env.obstacles``.
        target_pos: the target position p_g (3,) in m, or None for no target marker.
        title: axes title: which problem, and how it ended (`report.problem_title`); the
            figure's with ``side_by_side``.
        side_by_side: one panel per trajectory, on one scale, each titled by its name, instead
            of all paths in one panel.

    Returns:
        ``out_path`` as a Path.

    Raises:
        ValueError: no trajectory, or one not of shape (T+1, env.action_size).
    """
    if not isinstance(trajectories, Mapping):
        trajectories = {"trajectory": trajectories}
    if not trajectories:
        raise ValueError("tool_path_3d needs at least one trajectory")
    paths = {}
    for name, q in trajectories.items():
        q = np.asarray(q, np.float64)
        if q.ndim != 2 or q.shape[1] != env.action_size:
            raise ValueError(
                f"trajectory {name!r} must have shape (T+1, {env.action_size}), got {q.shape}"
            )
        paths[str(name)] = np.asarray(env.arm.tool_poses(q)[0], np.float64)
    obs = _obstacle_arrays(env.obstacles if obstacles is None else obstacles)
    target = None if target_pos is None else np.asarray(target_pos, np.float64).reshape(3)
    return plots.save(_tool_path_figure(paths, obs, target, title, side_by_side), out_path)
