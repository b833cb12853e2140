"""Figures shared by every trajectory kind: the image plane in pixels, the feature error on a
log scale, SE(3) paths with equal axes and orientation frames, and animations (GIF via
Pillow, MP4 via ffmpeg). matplotlib is imported lazily: simulation never needs a display."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ._files import io_error
from .errors import InvalidParameterError, MissingDependencyError

if TYPE_CHECKING:
    from matplotlib.axes import Axes

#: The paper's Figure 5 scales the bearing to pixels with a 5 mm lens and 120 px/mm.
PAPER_FOCAL_MM = 5.0
PAPER_PIXELS_PER_MM = 120.0

#: Animation writers by file suffix: (matplotlib writer name, what to install if missing).
WRITERS = {".gif": ("pillow", "Pillow (pip install pillow)"), ".mp4": ("ffmpeg", "ffmpeg")}


def axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    return plt.figure().add_subplot()


def pixel_scale(focal_length: float, camera: Any) -> tuple[float, float, float]:
    """(f·ppm/λ, focal_mm, pixels_per_mm): pixels per unit of a normalized image coordinate
    λ X/Z, from a real camera (`evs.Camera`) or, without one, the paper's 5 mm and 120 px/mm."""
    f = camera.focal_mm if camera is not None else PAPER_FOCAL_MM
    ppm = camera.pixels_per_mm if camera is not None else PAPER_PIXELS_PER_MM
    return f * ppm / focal_length, f, ppm


def scale_label(symbol: str, focal_length: float, camera: Any) -> str:
    """An axis label that says how the image coordinate became pixels."""
    _, f, ppm = pixel_scale(focal_length, camera)
    lam = focal_length
    return f"{symbol} (px) = {symbol}/λ · f · ppm, f = {f:g} mm, ppm = {ppm:g} px/mm, λ = {lam:g}"


def plot_error(
    ax: Axes | None, t: np.ndarray, error: np.ndarray, names: Sequence[str], log: bool
) -> Axes:
    """|s_j − s*_j| of every feature against time; on a log axis the exponential decay of the
    proportional law (ṡ = −K s̃) is a straight line of slope −k_j."""
    ax = axes(ax)
    for j, name in enumerate(names):
        ax.plot(t, np.abs(error[:, j]), label=f"|{name} − {name}*|")
    if log:
        ax.set_yscale("log")
    ax.set(title="Feature error", xlabel="t (s)", ylabel="|s − s*| (feature units)")
    ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3, which="both")
    return ax


def plot_image_line(
    ax: Axes | None,
    t: np.ndarray,
    pixels: list[tuple[str, np.ndarray, float]],
    label: str,
) -> Axes:
    """A 1-D camera's image plane: each bearing's pixel column against time, with its start
    (o), end (s) and goal (x, dashed)."""
    ax = axes(ax)
    for name, u, goal in pixels:
        (line,) = ax.plot(u, t, label=name)
        c = line.get_color()
        ax.plot(u[0], t[0], "o", c=c, label=f"{name} start")
        ax.plot(u[-1], t[-1], "s", c=c, label=f"{name} end")
        ax.axvline(goal, ls="--", lw=0.8, c=c)
        ax.plot(goal, t[-1], "x", c=c, ms=9, mew=2, label=f"{name} goal")
    ax.set(title="Image line (bearing)", xlabel=label, ylabel="t (s)")
    ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3)
    return ax


def plot_image_points(
    ax: Axes | None, points: list[tuple[str, np.ndarray, np.ndarray]], label: str
) -> Axes:
    """The standard IBVS figure: the image-plane trajectory (u, v) of every point in pixels,
    with its start (o), end (s) and goal (x); v grows downwards as in an image."""
    ax = axes(ax)
    for name, uv, goal in points:
        (line,) = ax.plot(uv[:, 0], uv[:, 1], label=name)
        c = line.get_color()
        ax.plot(*uv[0], "o", c=c)
        ax.plot(*uv[-1], "s", c=c)
        ax.plot(*goal, "x", c=c, ms=9, mew=2)
    # Legend entries for the markers, once (black: they apply to every point).
    ax.plot([], [], "ko", label="start")
    ax.plot([], [], "ks", label="end")
    ax.plot([], [], "kx", ms=9, mew=2, label="goal")
    ax.set(title="Image plane", xlabel=f"u {label}", ylabel="v (px)")
    if not ax.yaxis_inverted():
        ax.invert_yaxis()
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3)
    return ax


def rotation_matrices(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: (n, 3) rotation vectors (axis · angle) -> (n, 3, 3) matrices."""
    r = np.atleast_2d(np.asarray(rotvec, dtype=np.float64))
    theta = np.linalg.norm(r, axis=1)
    k = np.zeros((len(r), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    k -= np.transpose(k, (0, 2, 1))
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)[:, None, None]
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)[:, None, None]
    return np.eye(3) + a * k + b * (k @ k)


#: The optical mount of an `ImagePoint` without one (REP-103): the camera's axes in the body
#: frame, as columns: camera x = −body y, camera y = −body z, camera z = body x.
OPTICAL_MOUNT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_frames(pose: np.ndarray, mount: Any) -> tuple[np.ndarray, np.ndarray]:
    """(origins (n, 3), rotations (n, 3, 3)) of a camera in the world along a spatial path;
    ``mount`` is its [x, y, z, rx, ry, rz] in the body frame, None the optical mount."""
    r_body = rotation_matrices(pose[:, 3:6])
    if mount is None:
        t_m, r_m = np.zeros(3), OPTICAL_MOUNT
    else:
        m = np.asarray(mount, dtype=np.float64)
        t_m, r_m = m[:3], rotation_matrices(m[3:6])[0]
    return pose[:, :3] + r_body @ t_m, r_body @ r_m


def draw_frames(ax3: Any, origins: np.ndarray, rotations: np.ndarray, length: float) -> None:
    """RGB triads (x red, y green, z blue: the optical axis of a camera frame) at each origin."""
    for axis, color in enumerate(("tab:red", "tab:green", "tab:blue")):
        d = rotations[:, :, axis] * length
        ax3.quiver(
            origins[:, 0],
            origins[:, 1],
            origins[:, 2],
            d[:, 0],
            d[:, 1],
            d[:, 2],
            color=color,
            linewidth=1.0,
            arrow_length_ratio=0.15,
        )


def equal_3d(ax3: Any, points: np.ndarray) -> None:
    """Equal scales on the three axes: a cube around ``points`` and a cubic box."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-9) * 1.05
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.set_box_aspect((1, 1, 1))


def frame_indices(n: int, frames: int | None) -> np.ndarray:
    """At most ``frames`` sample indices, evenly spread over n samples, first and last kept."""
    if frames is None:
        frames = 100
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise InvalidParameterError(f"invalid frames = {frames!r}: must be an integer >= 1")
    if n <= frames:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, int(frames)).round().astype(int))


def write_animation(
    fig: Any,
    update: Callable[[int], Any],
    indices: np.ndarray,
    path: Any,
    fps: float,
    dpi: float = 80.0,
) -> Path:
    """Renders one frame per index with ``update`` and writes them to ``path`` (.gif by Pillow,
    .mp4 by ffmpeg) atomically: a temporary sibling renamed into place."""
    import matplotlib.pyplot as plt
    from matplotlib import animation

    path = Path(path)
    try:
        rate = float(fps)
    except (TypeError, ValueError):
        rate = float("nan")
    if not (rate > 0 and np.isfinite(rate)):
        plt.close(fig)
        raise InvalidParameterError(
            f"invalid fps = {fps!r}: must be a finite number > 0 (frames per second)"
        )
    suffix = path.suffix.lower()
    if suffix not in WRITERS:
        plt.close(fig)
        raise InvalidParameterError(
            f"invalid path = {str(path)!r}: unknown animation format {suffix!r}; use one of "
            f"{sorted(WRITERS)}"
        )
    name, needs = WRITERS[suffix]
    if not animation.writers.is_available(name):
        plt.close(fig)
        raise MissingDependencyError(
            f"cannot write {str(path)!r}: the {suffix} writer ({name!r}) is not available; "
            f"install {needs}, or write a .gif"
        )
    writer = animation.writers[name](fps=rate)  # type: ignore[arg-type]  # any fps > 0 works
    # Lay the figure out once, on its first frame: re-solving the constrained layout at every
    # frame would double the time of a frame for no visible change.
    update(int(indices[0]))
    fig.canvas.draw()
    fig.set_layout_engine("none")
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{suffix}")
    anim = animation.FuncAnimation(fig, update, frames=list(indices), blit=False)
    try:
        anim.save(str(tmp), writer=writer, dpi=dpi)
        os.replace(tmp, path)
    except OSError as exc:
        raise io_error("write", path, exc) from exc
    finally:
        plt.close(fig)
        try:
            tmp.unlink()
        except OSError:
            pass
    return Path(path)
