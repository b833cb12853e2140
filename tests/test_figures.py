"""The figures a researcher would put in a paper: Figure 5 labelled on every panel with the
log-error option, the image plane in pixels (checked against an independent pinhole model),
SE(3) paths with equal axes and camera frames, and animations written as GIF."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

import evs
from evs import ImagePoint, Range, Robot, Stack, StackScenario

SQUARE = [(2.0, 0.5, 0.3), (2.0, -0.5, 0.3), (2.0, -0.5, -0.3), (2.0, 0.5, -0.3)]


@pytest.fixture(autouse=True)
def _close_figures():  # type: ignore[no-untyped-def]
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def paper() -> evs.Trajectory:
    return evs.simulate(evs.Scenario.paper(), every=10)


def _free_flyer(camera: evs.Camera | None = None, focal_length: float = 1.0) -> StackScenario:
    sensors = [ImagePoint(i, focal_length=focal_length, measurement=camera) for i in range(4)]
    return StackScenario(
        Stack(Robot.free_flyer(), SQUARE, sensors),
        initial_pose=(-0.5, 0.3, 0.2, 0.1, -0.1, 0.3),
        desired_pose=[0.0] * 6,
        duration=4.0,
    )


def _data(ax: plt.Axes) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())) for ln in ax.get_lines()]


def test_figure5_labels_and_units_on_every_panel(paper: evs.Trajectory) -> None:
    fig = paper.plot_figure5()
    assert len(fig.axes) == 3
    fig4 = paper.plot_figure5(log_error=True)
    assert len(fig4.axes) == 4
    for ax in fig4.axes:
        assert ax.get_xlabel() == "t (s)"
        assert ax.get_ylabel() and "(" in ax.get_ylabel(), ax.get_title()  # a unit in brackets
    inputs, image, distance, error = fig4.axes
    assert "m/s" in inputs.get_ylabel() and "rad/s" in inputs.get_ylabel()
    # The γ axis says how γ became pixels: the paper's 5 mm lens at 120 px/mm, over λ.
    assert all(k in image.get_ylabel() for k in ("px", "5 mm", "120 px/mm", "λ = 1"))
    assert "(m)" in distance.get_ylabel()
    assert error.get_yscale() == "log"


def test_figure5_pixels_follow_the_camera() -> None:
    sc = evs.Scenario.paper().replace(
        tolerance=0.05, camera=evs.Camera(focal_mm=4.0, pixels_per_mm=100.0)
    )
    tr = evs.simulate(sc, every=20)
    ax = tr.plot_image_feature()
    assert "4 mm" in ax.get_ylabel() and "100 px/mm" in ax.get_ylabel()
    _, y = _data(ax)[0]
    assert np.allclose(y, tr.s[:, 0] * 400.0, rtol=1e-12)


def test_log_error_panel_is_the_feature_error(paper: evs.Trajectory) -> None:
    ax = paper.plot_figure5(log_error=True).axes[3]
    lines = _data(ax)
    err = np.abs(paper.s - np.array(paper.scenario.desired))
    assert len(lines) == 2
    for j, (x, y) in enumerate(lines):
        assert np.array_equal(x, paper.t)
        assert np.array_equal(y, err[:, j])
    # On the log axis the decay of K = I is exp(-t): slope -1 of ln|e| until the float floor.
    late = (paper.t > 1.0) & (paper.t < 10.0)
    slopes = [np.polyfit(paper.t[late], np.log(err[late, j]), 1)[0] for j in range(2)]
    assert np.allclose(slopes, -1.0, atol=1e-3)
    st = evs.simulate(_free_flyer(), every=5)
    ax = st.plot_error()
    assert ax.get_yscale() == "log"
    for j, (_, y) in enumerate(_data(ax)):
        assert np.array_equal(y, np.abs(st.s[:, j] - st.scenario.desired_features[j]))
    assert st.plot_error(log=False).get_yscale() == "linear"


def _pinhole_pixels(tr: evs.StackTrajectory, k: float, pp: tuple[float, float]) -> np.ndarray:
    """(n, 4, 2) pixels of the square, from the poses alone: world -> body (rotation vector)
    -> optical frame (camera z = body x, x = -body y, y = -body z) -> k X/Z + c."""
    r = Rotation.from_rotvec(tr.pose[:, 3:6]).as_matrix()
    out = np.empty((len(tr), 4, 2))
    for i, p in enumerate(np.array(SQUARE)):
        body = np.einsum("nji,nj->ni", r, p - tr.pose[:, :3])  # Rᵀ (p − d)
        x_c, y_c, z_c = -body[:, 1], -body[:, 2], body[:, 0]
        out[:, i] = np.column_stack([k * x_c / z_c + pp[0], k * y_c / z_c + pp[1]])
    return out


@pytest.mark.parametrize("real", [False, True])
def test_image_plane_lines_are_the_pixels(real: bool) -> None:
    cam = evs.Camera(focal_mm=4.0, pixels_per_mm=150.0, principal_point=(320.0, 240.0))
    sc = _free_flyer(cam if real else None, focal_length=2.0)
    tr = evs.simulate(sc, every=5)
    k, pp = (600.0, (320.0, 240.0)) if real else (600.0, (0.0, 0.0))
    expect = _pinhole_pixels(tr, k, pp)
    ax = tr.plot_image_plane()
    lines = _data(ax)
    paths = [ln for ln in lines if len(ln[0]) == len(tr)]
    assert len(paths) == 4
    for i, (u, v) in enumerate(paths):
        assert np.allclose(u, expect[:, i, 0], rtol=0, atol=1e-9 * k)
        assert np.allclose(v, expect[:, i, 1], rtol=0, atol=1e-9 * k)
    # Start, end and goal markers of every point; goal = the pixels at the desired pose.
    goal = _pinhole_pixels(
        evs.simulate(sc.replace(initial_pose=[0.0] * 6, duration=sc.dt), every=1), k, pp
    )[0]
    markers = [ln for ln in lines if len(ln[0]) == 1]
    for i in range(4):
        assert any(np.allclose((m[0][0], m[1][0]), expect[0, i]) for m in markers)
        assert any(np.allclose((m[0][0], m[1][0]), goal[i], atol=1e-9 * k) for m in markers)
    assert ax.yaxis_inverted()  # v grows downwards, as in an image
    assert "px" in ax.get_xlabel() and "px" in ax.get_ylabel()


def test_bearing_image_line_is_the_pixel_column(paper: evs.Trajectory) -> None:
    ax = paper.plot_image_plane()
    u, t = _data(ax)[0]
    x, y, th = paper.pose.T
    tx, ty = paper.scenario.target
    xb = np.cos(th) * (tx - x) + np.sin(th) * (ty - y)
    yb = -np.sin(th) * (tx - x) + np.cos(th) * (ty - y)
    assert np.allclose(u, 600.0 * yb / xb, rtol=1e-9, atol=1e-9)
    assert np.array_equal(t, paper.t)
    # The planar stack of the same loop: the same method, the same pixels.
    st = evs.simulate(StackScenario.paper(), every=10)
    su, _ = _data(st.plot_image_plane())[0]
    assert np.allclose(su, 600.0 * st.s[:, 0])


def test_a_stack_without_camera_has_no_image_plane() -> None:
    sc = StackScenario(
        Stack(
            Robot.omnidirectional(),
            [(3.0, 1.0), (3.0, -1.0), (4.0, 0.0)],
            [Range(0), Range(1), Range(2)],
        ),
        initial_pose=(0.0, 0.0, 0.0),
        desired=(2.0, 2.0, 2.5),
        duration=1.0,
    )
    with pytest.raises(evs.InvalidParameterError, match="no camera"):
        evs.simulate(sc, every=10).plot_image_plane()


def test_se3_path_has_equal_axes_and_camera_frames() -> None:
    tr = evs.simulate(_free_flyer(), every=5)
    ax = tr.plot_path()
    ax3 = ax  # 3-D axes
    spans = [np.ptp(lim) for lim in (ax3.get_xlim(), ax3.get_ylim(), ax3.get_zlim())]  # type: ignore[attr-defined]
    assert np.allclose(spans, spans[0])
    box = np.asarray(ax3.get_box_aspect())  # type: ignore[attr-defined]
    assert np.allclose(box / box[0], 1.0)
    # Three quiver collections (the frame's x, y, z), the optical axis z = body x at the start.
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    quivers = [c for c in ax3.collections if isinstance(c, Line3DCollection)]
    assert len(quivers) == 3
    seg = np.asarray(quivers[2]._segments3d)[0]  # type: ignore[attr-defined]
    z_axis = seg[0] - seg[1]  # matplotlib stores a 3-D arrow's shaft tip first
    body_x = Rotation.from_rotvec(tr.pose[0, 3:6]).as_matrix()[:, 0]
    assert np.allclose(z_axis / np.linalg.norm(z_axis), body_x)


def _frames(path: Path) -> int:
    with Image.open(path) as im:
        assert im.format == "GIF"
        return int(im.n_frames)


def test_animation_gif_has_the_frames(paper: evs.Trajectory, tmp_path: Path) -> None:
    out = paper.animate(tmp_path / "paper.gif", fps=10, frames=6)
    assert out == tmp_path / "paper.gif" and _frames(out) == 6
    short = evs.simulate(evs.Scenario.paper().replace(duration=0.04), every=1)  # 5 samples
    assert _frames(short.animate(tmp_path / "short.gif", frames=50)) == 5
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left


@pytest.mark.parametrize("kind", ["planar", "spatial"])
def test_stack_animation_gif(kind: str, tmp_path: Path) -> None:
    sc = StackScenario.paper() if kind == "planar" else _free_flyer()
    tr = evs.simulate(sc, every=20)
    assert _frames(tr.animate(tmp_path / f"{kind}.gif", frames=4)) == 4


def test_animation_errors_are_typed(
    paper: evs.Trajectory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with pytest.raises(evs.InvalidParameterError, match=r"'\.avi'"):
        paper.animate(tmp_path / "run.avi")
    with pytest.raises(evs.InvalidParameterError, match="fps = 0"):
        paper.animate(tmp_path / "run.gif", fps=0)
    with pytest.raises(evs.InvalidParameterError, match="frames = 0"):
        paper.animate(tmp_path / "run.gif", frames=0)
    with pytest.raises(evs.CheckpointIOError, match=r"run\.gif"):
        paper.animate(tmp_path / "missing" / "run.gif", frames=2)
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: name != "ffmpeg")
    with pytest.raises(evs.MissingDependencyError, match="ffmpeg") as err:
        paper.animate(tmp_path / "run.mp4", frames=2)
    assert isinstance(err.value, ImportError) and "run.mp4" in str(err.value)
    assert not (tmp_path / "run.mp4").exists()


def test_one_vocabulary_across_trajectory_kinds() -> None:
    names = ["plot_features", "plot_inputs", "plot_error", "plot_image_plane", "plot_path"]
    for cls in (evs.Trajectory, evs.StackTrajectory):
        assert all(callable(getattr(cls, n)) for n in [*names, "animate"]), cls
