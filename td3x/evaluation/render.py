"""Offscreen MuJoCo renders of a joint trajectory: an .mp4, a GIF or a folder of PNG frames.

`render_trajectory` sets the arm's joints to q[t] for every row of a trajectory (T+1, n), renders
the scene with MuJoCo's own OpenGL renderer and writes the frames; the target p_g draws as a gold
sphere and the tool-centre path so far as a thin trail.

Headless rendering needs an offscreen OpenGL context: EGL (``MUJOCO_GL=egl``; the system
library libegl1 plus a GPU driver or Mesa's libegl-mesa0) or OSMesa (``MUJOCO_GL=osmesa``;
libosmesa6, software, slow). The context is created here directly from ``mujoco.egl`` /
``mujoco.osmesa`` rather than through ``mujoco.Renderer``, because mujoco fixes the Renderer's
backend when ``import mujoco`` runs (reading MUJOCO_GL then, defaulting to GLFW, which needs a
display), and td3x imports mujoco long before a picture is asked for. The drawing is what
``mujoco.Renderer`` does: ``mjv_updateScene``, ``mjr_render``, ``mjr_readPixels``. Backends
tried: the one MUJOCO_GL names (egl, osmesa, or glfw with a display), else egl, then osmesa.
PyOpenGL binds one platform per process, so after one backend failed another may only work in
a fresh process with MUJOCO_GL set. Where none works, `RenderUnavailable` says what to set and
install; callers (the CLI) catch it and skip the video.
"""

from __future__ import annotations

import copy
import importlib
import math
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import mujoco

    from td3x.sim.env import ArmReachEnv

PathLike = str | os.PathLike

DEFAULT_CAMERA = "overview"
"""The camera used when none is given, where the scene has it (every bundled scene does)."""

_BACKENDS = ("egl", "osmesa", "glfw")
_DISABLED = ("disable", "disabled", "off", "false", "0")
_HELP = (
    "set MUJOCO_GL=egl (needs the system library libegl1 with a GPU driver or Mesa's "
    "libegl-mesa0: apt-get install libegl1 libegl-mesa0) or MUJOCO_GL=osmesa (software "
    "rendering: apt-get install libosmesa6) before starting Python, and have PyOpenGL installed"
)
_TARGET_RGBA = np.array([1.0, 0.8, 0.0, 0.8], np.float32)
_TRAIL_RGBA = np.array([0.1, 0.5, 1.0, 1.0], np.float32)
_TARGET_RADIUS = 0.025
_TRAIL_WIDTH = 0.004


class RenderUnavailable(RuntimeError):  # noqa: N818  (the name the CLI catches)
    """No offscreen OpenGL context could be created, so nothing can be rendered."""


def _backend_order() -> tuple[str, ...]:
    """The backends to try: MUJOCO_GL's, else egl then osmesa.

    Raises:
        RenderUnavailable: MUJOCO_GL disables rendering or names no backend td3x can use.
    """
    chosen = os.environ.get("MUJOCO_GL", "").lower().strip()
    if chosen in _DISABLED:
        raise RenderUnavailable(f"rendering is disabled by MUJOCO_GL={chosen}; to render, {_HELP}")
    if not chosen:
        return ("egl", "osmesa")
    if chosen not in _BACKENDS:
        raise RenderUnavailable(
            f"MUJOCO_GL={chosen} is not an offscreen backend td3x can use (egl, osmesa, or glfw "
            f"with a display); {_HELP}"
        )
    return (chosen,)


def _create_context(backend: str, width: int, height: int) -> Any:
    """A current GL context of ``backend``; raises whatever the backend raises."""
    if backend == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError("MUJOCO_GL=glfw needs a display (DISPLAY is unset)")
    context = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
    context.make_current()
    return context


@contextmanager
def _gl_context(width: int, height: int) -> Iterator[tuple[str, Any]]:
    """Yields (backend name, current GL context) for a ``width`` x ``height`` buffer, freed after.

    Raises:
        RenderUnavailable: no backend gave a context; the message lists each backend's error.
    """
    errors = []
    for backend in _backend_order():
        try:
            context = _create_context(backend, width, height)
        except Exception as err:  # each backend fails with its own type (ImportError, EGL errors)
            errors.append(f"MUJOCO_GL={backend}: {type(err).__name__}: {err}")
            continue
        try:
            yield backend, context
        finally:
            context.free()
        return
    raise RenderUnavailable(
        f"no OpenGL context for offscreen rendering ({'; '.join(errors)}); to render, {_HELP}"
    )


def gl_available() -> bool:
    """Whether an offscreen OpenGL context (and a MuJoCo render context on it) can be made here.

    Returns:
        True when `render_trajectory` can render in this process.
    """
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    try:
        with _gl_context(8, 8):
            mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100).free()
    except (RenderUnavailable, mujoco.FatalError):
        return False
    return True


def _camera(model: mujoco.MjModel, camera: str | int | mujoco.MjvCamera | None) -> Any:
    """An MjvCamera for ``camera``: a model camera (name or id) or the one given.

    None takes the model's camera `DEFAULT_CAMERA` when it has one, else MuJoCo's default free
    camera.
    """
    import mujoco

    if isinstance(camera, mujoco.MjvCamera):
        return camera
    cam = mujoco.MjvCamera()
    if camera is None:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, DEFAULT_CAMERA) < 0:
            mujoco.mjv_defaultFreeCamera(model, cam)
            return cam
        camera = DEFAULT_CAMERA
    cam_id = (
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if isinstance(camera, str)
        else int(camera)
    )
    if not 0 <= cam_id < model.ncam:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
        raise ValueError(f"no camera {camera!r} in the model; its cameras: {names}")
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    cam.fixedcamid = cam_id
    return cam


def _add_geom(scene: Any, kind: Any, size: np.ndarray, pos: np.ndarray, rgba: np.ndarray) -> Any:
    """Appends one decoration geom to an MjvScene (when there is room) and returns it."""
    import mujoco

    if scene.ngeom >= scene.maxgeom:
        return None
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, kind, size, pos, np.eye(3).ravel(), rgba)
    scene.ngeom += 1
    return geom


def _decorate(scene: Any, target_pos: np.ndarray | None, trail: np.ndarray) -> None:
    """Draws the target sphere and the tool path so far (capsule segments) into the scene."""
    import mujoco

    if target_pos is not None:
        size = np.array([_TARGET_RADIUS, 0.0, 0.0])
        _add_geom(scene, mujoco.mjtGeom.mjGEOM_SPHERE, size, target_pos, _TARGET_RGBA)
    for a, b in zip(trail[:-1], trail[1:], strict=True):
        if np.linalg.norm(b - a) < 1e-6:
            continue
        geom = _add_geom(scene, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), a, _TRAIL_RGBA)
        if geom is not None:
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, _TRAIL_WIDTH, a, b)


def render_frames(
    env: ArmReachEnv,
    q: np.ndarray,
    width: int = 640,
    height: int = 480,
    camera: str | int | mujoco.MjvCamera | None = None,
    target_pos: np.ndarray | None = None,
) -> np.ndarray:
    """Renders one RGB frame per row of a joint trajectory.

    Args:
        env: the env whose scene (``env.scene.model``, ``env.scene.qpos_adr``) is drawn.
        q: joint trajectory (T+1, n) in rad.
        width: frame width in pixels.
        height: frame height in pixels.
        camera: a model camera's name or id, or a ``mujoco.MjvCamera``; None takes the scene's
            camera "overview" (`DEFAULT_CAMERA`, in every bundled scene), else MuJoCo's default
            free camera (the whole model in view).
        target_pos: the target position p_g (3,) in m, drawn as a gold sphere; None draws none.

    Returns:
        Frames (T+1, height, width, 3), uint8, top row first.

    Raises:
        RenderUnavailable: no offscreen OpenGL context can be created.
        ValueError: ``q`` is not (T+1, n), or an unknown camera.
    """
    import mujoco

    q = np.asarray(q, np.float64)
    adr = np.asarray(env.scene.qpos_adr)
    if q.ndim != 2 or q.shape[1] != len(adr) or len(q) == 0:
        raise ValueError(f"q must have shape (T+1, {len(adr)}), got {q.shape}")
    model = env.scene.model
    if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
        model = copy.copy(model)  # a larger offscreen buffer, without touching the env's model
        model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
        model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    data = mujoco.MjData(model)
    cam = _camera(model, camera)
    target = None if target_pos is None else np.asarray(target_pos, np.float64).reshape(3)
    frames = np.empty((len(q), height, width, 3), np.uint8)
    with _gl_context(width, height):
        try:
            context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        except mujoco.FatalError as err:
            raise RenderUnavailable(f"MuJoCo could not start OpenGL ({err}); {_HELP}") from err
        try:
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
            scene = mujoco.MjvScene(model, maxgeom=model.ngeom + len(q) + 16)
            option, perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
            viewport = mujoco.MjrRect(0, 0, width, height)
            trail = np.empty((len(q), 3))
            for t, q_t in enumerate(q):
                data.qpos[adr] = q_t
                mujoco.mj_forward(model, data)
                trail[t] = data.site_xpos[env.scene.tcp_site]
                mujoco.mjv_updateScene(
                    model, data, option, perturb, cam, mujoco.mjtCatBit.mjCAT_ALL, scene
                )
                _decorate(scene, target, trail[: t + 1])
                mujoco.mjr_render(viewport, scene, context)
                mujoco.mjr_readPixels(frames[t], None, viewport, context)
                frames[t] = frames[t][::-1].copy()
        finally:
            context.free()
    return frames


def _write_gif(frames: np.ndarray, path: Path, fps: float) -> None:
    from PIL import Image

    images = [Image.fromarray(frame) for frame in frames]
    duration_ms = max(10, round(1000.0 / fps))
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration_ms, loop=0)


def _write_pngs(frames: np.ndarray, folder: Path) -> None:
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    for t, frame in enumerate(frames):
        Image.fromarray(frame).save(folder / f"frame_{t:05d}.png")


def _write_video(frames: np.ndarray, path: Path, fps: float) -> Path:
    """Writes an .mp4 with imageio + imageio-ffmpeg, or a GIF beside it when they are missing."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401  (imageio's ffmpeg plugin needs it)
    except ImportError:
        gif = path.with_suffix(".gif")
        warnings.warn(
            f"writing {gif} instead of {path}: an .mp4 needs the packages imageio and "
            "imageio-ffmpeg (pip install imageio imageio-ffmpeg)",
            stacklevel=3,
        )
        _write_gif(frames, gif, fps)
        return gif
    imageio.mimwrite(path, list(frames), fps=fps, macro_block_size=1)
    return path


def render_trajectory(
    env: ArmReachEnv,
    q: np.ndarray,
    out_path: PathLike,
    fps: float | None = None,
    width: int = 640,
    height: int = 480,
    camera: str | int | mujoco.MjvCamera | None = None,
    target_pos: np.ndarray | None = None,
) -> Path:
    """Renders a joint trajectory to a video, a GIF or a folder of PNG frames.

    The format follows ``out_path``: ``.mp4`` (through imageio + imageio-ffmpeg; without them a
    GIF of the same name is written instead, with a warning), ``.gif`` (Pillow, which matplotlib
    already needs), or a path without a suffix: a folder of ``frame_00000.png``... One frame per
    row of ``q``, played at ``fps``.

    Args:
        env: the env whose scene is drawn (``env.scene.model``, ``env.scene.qpos_adr``).
        q: joint trajectory (T+1, n) in rad, sampled every ``env.dt``.
        out_path: the file or folder to write; parent folders are created.
        fps: frames per second; None plays in real time (1 / env.dt).
        width: frame width in pixels (even, for .mp4).
        height: frame height in pixels (even, for .mp4).
        camera: a model camera's name or id, or a ``mujoco.MjvCamera``; None takes the scene's
            camera "overview" (`DEFAULT_CAMERA`, in every bundled scene), else MuJoCo's default
            free camera (the whole model in view).
        target_pos: the target position p_g (3,) in m, drawn as a gold sphere; None draws none.

    Returns:
        The path written (the .gif when an .mp4 was asked for without imageio).

    Raises:
        RenderUnavailable: no offscreen OpenGL context can be created (the message says which
            MUJOCO_GL to set and which system package to install).
        ValueError: an unsupported suffix, a bad ``q`` or ``fps``, or an unknown camera.
    """
    path = Path(out_path)
    suffix = path.suffix.lower()
    if suffix not in ("", ".mp4", ".gif"):
        raise ValueError(
            f"unsupported output '{path}': use .mp4, .gif, or a folder name for PNG frames"
        )
    fps = 1.0 / env.dt if fps is None else float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    frames = render_frames(env, q, width, height, camera, target_pos)
    if suffix == "":
        _write_pngs(frames, path)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        _write_gif(frames, path, fps)
        return path
    return _write_video(frames, path, fps)
