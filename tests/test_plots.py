"""Tests of td3x.evaluation.plots (figures read back from their axes) and td3x.evaluation.render (frames or a clear error)."""

import functools
import importlib.util
import json
import math

import matplotlib.image
import numpy as np
import pytest

import td3x
from td3x.evaluation import plots, render, tool_paths


@functools.cache
def _env():
    return td3x.make_env("shelf", pool_size=64)


def _problem_trajectory(index: int = 0, steps: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """A straight joint-space line from a pool start to its target, and the target position."""
    pool = _env().pool
    start, goal = np.asarray(pool.start_q[index]), np.asarray(pool.target_q[index])
    q = start + np.linspace(0.0, 1.0, steps + 1)[:, None] * (goal - start)
    return q, np.asarray(pool.target_pos[index])


def _assert_png(path, min_size=(200, 200)):
    assert path.is_file()
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] >= min_size[1] and image.shape[1] >= min_size[0]
    assert np.ptp(image[..., :3]) > 0.1  # not a blank canvas


def _write_run(folder, rows):
    folder.mkdir(parents=True)
    with open(folder / "metrics.jsonl", "w") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")


def _rows(success, loss, eval_every=2):
    """Rows at steps 100, 200...; eval/success_rate NaN except every `eval_every`-th row."""
    return [
        {
            "step": 100 * (i + 1),
            "wall_time": 0.0,
            "eval/success_rate": s if i % eval_every == eval_every - 1 else math.nan,
            "train/critic_loss": c,
        }
        for i, (s, c) in enumerate(zip(success, loss, strict=True))
    ]


def _line_data(ax):
    return [(line.get_label(), line.get_xdata(), line.get_ydata()) for line in ax.lines]


# ---------------------------------------------------------------------------------------------
# learning_curves
# ---------------------------------------------------------------------------------------------


def test_learning_curves_skip_nan_rows_per_key(tmp_path):
    _write_run(tmp_path / "a", _rows([0.1, 0.2, 0.3, 0.4], [4.0, 3.0, 2.0, 1.0]))
    _write_run(tmp_path / "b", _rows([0.5, 0.6, 0.7, 0.8], [8.0, 6.0, 4.0, 2.0]))
    out = plots.learning_curves([tmp_path / "a", tmp_path / "b"], tmp_path / "out" / "curves.png")
    _assert_png(out)

    groups = plots._group_runs([tmp_path / "a", tmp_path / "b"])
    fig = plots._learning_curves_figure(groups, ["eval/success_rate", "train/critic_loss"])
    success_ax, loss_ax = fig.axes[:2]
    (label_a, x_a, y_a), (label_b, x_b, y_b) = _line_data(success_ax)
    assert (label_a, label_b) == ("a", "b")
    np.testing.assert_array_equal(x_a, [200, 400])  # the NaN rows 100 and 300 are skipped
    np.testing.assert_array_equal(y_a, [0.2, 0.4])
    np.testing.assert_array_equal(y_b, [0.6, 0.8])
    _, x_loss, y_loss = _line_data(loss_ax)[0]
    np.testing.assert_array_equal(x_loss, [100, 200, 300, 400])
    np.testing.assert_array_equal(y_loss, [4.0, 3.0, 2.0, 1.0])
    assert loss_ax.get_yscale() == "log"  # positive losses
    assert success_ax.get_yscale() == "linear"


def test_learning_curves_mean_and_std_over_seeds(tmp_path):
    _write_run(tmp_path / "s0", _rows([0.0, 0.2], [1.0, 1.0], eval_every=1))
    _write_run(tmp_path / "s1", _rows([0.4, 0.6], [3.0, 5.0], eval_every=1))
    groups = plots._group_runs({"td3": [tmp_path / "s0", tmp_path / "s1"]})
    fig = plots._learning_curves_figure(groups, ["train/critic_loss"])
    ax = fig.axes[0]
    ((label, x, mean),) = _line_data(ax)
    assert label == "td3 (n=2)"
    np.testing.assert_array_equal(x, [100, 200])
    np.testing.assert_allclose(mean, [2.0, 3.0])
    band = ax.collections[0].get_paths()[0].vertices
    # sample std of (1, 3) is sqrt(2), of (1, 5) is sqrt(8): the band spans mean -+ std
    for step, centre, std in ((100, 2.0, math.sqrt(2.0)), (200, 3.0, math.sqrt(8.0))):
        ys = band[band[:, 0] == step, 1]
        np.testing.assert_allclose([ys.min(), ys.max()], [centre - std, centre + std])


def test_read_metrics_keeps_last_row_per_step_and_drops_a_cut_line(tmp_path):
    run = tmp_path / "run"
    _write_run(
        run, [{"step": 200, "x/y": 2.0}, {"step": 100, "x/y": 1.0}, {"step": 200, "x/y": 3.0}]
    )
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"step": 300, "x/y"')  # a kill cut the last line short
    rows = plots.read_metrics(run)
    assert [(r["step"], r["x/y"]) for r in rows] == [(100, 1.0), (200, 3.0)]


def test_learning_curves_missing_file_is_a_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"no metrics\.jsonl at .*empty"):
        plots.learning_curves(tmp_path / "empty", tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_learning_curves_unknown_key_names_the_available_ones(tmp_path):
    _write_run(tmp_path / "a", _rows([0.1, 0.2], [1.0, 2.0]))
    with pytest.raises(ValueError, match=r"eval/nope.*train/critic_loss"):
        plots.learning_curves(tmp_path / "a", tmp_path / "x.png", keys=["eval/nope"])


# ---------------------------------------------------------------------------------------------
# joint_plot
# ---------------------------------------------------------------------------------------------


def test_joint_plot_draws_angles_and_finite_differences(tmp_path):
    dt = 0.05
    t = np.arange(6) * dt
    q = np.stack([t, t**2, np.zeros_like(t)], axis=1)  # 3 joints
    fig = plots._joint_figure(q, dt, None, None)
    angles, velocities, accelerations = fig.axes
    _, x0, y0 = _line_data(angles)[1]
    np.testing.assert_allclose(x0, t)
    np.testing.assert_allclose(y0, t**2)
    _, xv, yv = _line_data(velocities)[1]
    np.testing.assert_allclose(xv, t[:-1] + dt / 2)
    np.testing.assert_allclose(yv, 2.0 * (t[:-1] + dt / 2))  # d(t^2)/dt at the step's middle
    _, xa, ya = _line_data(accelerations)[1]
    np.testing.assert_allclose(xa, t[1:-1])
    np.testing.assert_allclose(ya, 2.0, rtol=1e-6)
    _, _, v_first = _line_data(velocities)[0]
    np.testing.assert_allclose(v_first, 1.0)


def test_joint_plot_limits_and_file(tmp_path):
    env = _env()
    q, _ = _problem_trajectory()
    fig = plots._joint_figure(q, env.dt, env.limits, "title")
    limit_values = [
        sorted({float(line.get_ydata()[0]) for line in ax.lines if line.get_gid() == "limit"})
        for ax in fig.axes
    ]
    q_bounds = np.concatenate([np.asarray(env.limits.q_min), np.asarray(env.limits.q_max)])
    np.testing.assert_allclose(limit_values[0], sorted(set(q_bounds.astype(float))))
    qd = float(np.max(env.limits.qd_max))
    assert max(limit_values[1]) == pytest.approx(qd) and min(limit_values[1]) == pytest.approx(-qd)
    _assert_png(plots.joint_plot(q, env.dt, tmp_path / "j" / "joints.png", limits=env.limits))
    with pytest.raises(ValueError, match="T >= 1"):
        plots.joint_plot(q[:1], env.dt, tmp_path / "bad.png")


# ---------------------------------------------------------------------------------------------
# tool_path_3d
# ---------------------------------------------------------------------------------------------


def test_tool_path_3d_draws_the_tool_positions_and_the_obstacles(tmp_path):
    env = _env()
    q, target = _problem_trajectory()
    q_other = q[::-1]
    paths = {
        "line": np.asarray(env.arm.tool_poses(q)[0]),
        "back": np.asarray(env.arm.tool_poses(q_other)[0]),
    }
    obs = tool_paths._obstacle_arrays(env.obstacles)
    fig = tool_paths._tool_path_figure(paths, obs, target, "problem 0: missed")
    ax = fig.axes[0]
    drawn = {
        line.get_label(): np.stack(line.get_data_3d(), 1)
        for line in ax.lines
        if line.get_gid() == "path"
    }
    np.testing.assert_allclose(drawn["line"], paths["line"])
    np.testing.assert_allclose(drawn["back"], paths["line"][::-1], atol=1e-6)
    boxes = [c for c in ax.collections if c.get_gid() == "obstacle_box"]
    assert len(boxes) == len(obs["box_pos"]) > 0  # the shelf's boards
    # equal scale: every axis spans the same length
    spans = [np.ptp(lim) for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    np.testing.assert_allclose(spans, spans[0])
    out = tool_paths.tool_path_3d(
        env, {"line": q}, tmp_path / "p" / "path.png", target_pos=target, title="problem 0: missed"
    )
    _assert_png(out)


def test_tool_paths_side_by_side_one_panel_each_on_one_scale():
    env = _env()
    q, target = _problem_trajectory()
    paths = {name: np.asarray(env.arm.tool_poses(x)[0]) for name, x in (("a", q), ("b", q[::-1]))}
    obs = tool_paths._obstacle_arrays(env.obstacles)
    fig = tool_paths._tool_path_figure(paths, obs, target, "problem 0", side_by_side=True)
    assert len(fig.axes) == 2 and fig.get_suptitle() == "problem 0"
    for ax, name in zip(fig.axes, "ab", strict=True):
        assert ax.get_title() == name
        assert [line.get_label() for line in ax.lines if line.get_gid() == "path"] == [name]
    assert fig.axes[0].get_xlim() == fig.axes[1].get_xlim()


def test_tool_path_3d_rejects_a_wrong_shape(tmp_path):
    with pytest.raises(ValueError, match=r"shape \(T\+1, 6\)"):
        tool_paths.tool_path_3d(_env(), np.zeros((5, 3)), tmp_path / "x.png", title="x")


def test_box_faces_are_the_box_corners():
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    faces = tool_paths._box_faces(np.array([1.0, 2.0, 3.0]), rot, np.array([0.5, 0.1, 0.2]))
    corners = np.unique(np.round(np.vstack(faces), 9), axis=0)
    assert len(faces) == 6 and len(corners) == 8
    # the box's x half-extent 0.5 lies along world y after the rotation
    np.testing.assert_allclose(corners.min(0), [0.9, 1.5, 2.8])
    np.testing.assert_allclose(corners.max(0), [1.1, 2.5, 3.2])


# ---------------------------------------------------------------------------------------------
# comparison_bars
# ---------------------------------------------------------------------------------------------


def test_comparison_bars_heights_and_error_bars(tmp_path):
    table = {
        "td3": {"success_rate": (0.9, 0.05), "time_s": (2.0, 0.5)},
        "rrt": {"success_rate": (0.7, 0.1)},
    }
    fig = plots._bars_figure(table, ["success_rate", "time_s"], None)
    success_ax, time_ax = fig.axes[:2]
    heights = [p.get_height() for p in success_ax.patches]
    np.testing.assert_allclose(heights, [0.9, 0.7])
    (segments,) = [c.get_segments() for c in success_ax.collections]
    np.testing.assert_allclose([s[1][1] - s[0][1] for s in segments], [0.1, 0.2])  # 2 std
    assert [t.get_text() for t in time_ax.texts] == ["2", "n/a"]
    _assert_png(plots.comparison_bars(table, tmp_path / "b" / "bars.png"))
    with pytest.raises(ValueError, match="not in the table"):
        plots.comparison_bars(table, tmp_path / "x.png", metrics=["jerk"])


def test_time_against_success_places_each_planner_at_its_rate_and_time(tmp_path):
    table = {
        "td3x": {"success_rate": (0.9, 0.05), "execution_time_s": (1.2, 0.1)},
        "rrt": {"success_rate": 1.0, "execution_time_s": 2.5},
        "sac": {"success_rate": (0.0, 0.0), "execution_time_s": (math.nan, math.nan)},
    }
    fig = plots._time_success_figure(table, "executable: 1 cm", None)
    (ax,) = fig.axes
    points = [line for line in ax.lines if line.get_gid() == "planner"]
    centres = [tuple(np.asarray(line.get_xydata())[0]) for line in points]
    assert centres == [(0.9, 1.2), (1.0, 2.5)]
    assert [t.get_text() for t in ax.texts] == ["td3x", "rrt", "sac (no success)"]
    assert ax.get_xlabel() == "success rate (executable: 1 cm)"
    _assert_png(plots.time_against_success(table, tmp_path / "t.png", "executable"))
    with pytest.raises(ValueError, match="no success_rate"):
        plots.time_against_success({"x": {}}, tmp_path / "y.png", "executable")


# ---------------------------------------------------------------------------------------------
# render
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["off", "nonsense"])
def test_render_without_gl_raises_a_clear_error(monkeypatch, tmp_path, value):
    monkeypatch.setenv("MUJOCO_GL", value)
    assert not render.gl_available()
    q, _ = _problem_trajectory(steps=2)
    with pytest.raises(render.RenderUnavailable, match=r"MUJOCO_GL=egl.*libosmesa6"):
        render.render_trajectory(_env(), q, tmp_path / "video.gif")
    assert not (tmp_path / "video.gif").exists()


def test_render_writes_frames_of_the_moving_arm(tmp_path):
    if not render.gl_available():
        pytest.skip("no offscreen OpenGL here (MUJOCO_GL=egl/osmesa); error path tested above")
    env = _env()
    q, target = _problem_trajectory(steps=2)
    frames = render.render_frames(env, q, width=96, height=64, target_pos=target)
    assert frames.shape == (3, 64, 96, 3) and frames.dtype == np.uint8
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 50  # the arm moved
    no_target = render.render_frames(env, q[:1], width=96, height=64)
    assert not np.array_equal(no_target[0], frames[0])  # the target sphere is drawn

    folder = render.render_trajectory(env, q, tmp_path / "frames", width=96, height=64)
    pngs = sorted(folder.glob("frame_*.png"))
    assert len(pngs) == 3
    assert matplotlib.image.imread(pngs[0]).shape[:2] == (64, 96)

    from PIL import Image

    gif = render.render_trajectory(env, q, tmp_path / "v" / "traj.gif", width=96, height=64)
    with Image.open(gif) as image:
        assert image.n_frames == 3 and image.size == (96, 64)
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.warns(UserWarning, match="imageio-ffmpeg"):
            video = render.render_trajectory(env, q, tmp_path / "traj.mp4", width=96, height=64)
        assert video == tmp_path / "traj.gif" and video.is_file()
    else:
        video = render.render_trajectory(env, q, tmp_path / "traj.mp4", width=96, height=64)
        assert video == tmp_path / "traj.mp4" and video.stat().st_size > 0
    with pytest.raises(ValueError, match="unsupported output"):
        render.render_trajectory(env, q, tmp_path / "traj.avi")
