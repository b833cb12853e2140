"""`evs.simulate` and the `Trajectory` it returns (time history + outcome + plots)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, overload

import numpy as np

from . import _core, _figures
from ._schema import renamed
from .errors import CheckpointError, InvalidParameterError, OutOfDomainError
from .realism import U64_MAX, as_int
from .scenario import Scenario
from .stack import StackScenario, StackTrajectory, simulate_stack

if TYPE_CHECKING:
    import os
    from pathlib import Path

    import pandas
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: The paper's Figure 5 scales the bearing to pixels with a 5 mm lens and 120 px/mm.
PAPER_FOCAL_MM = 5.0
PAPER_PIXELS_PER_MM = 120.0


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The recorded history of one closed loop.

    Arrays have one row per recorded sample: ``t`` (n,), ``pose`` (n, 3) world x, y, theta;
    ``s`` (n, 2) gamma, delta; ``u`` (n, 2) forward speed u1 and turn rate u2 applied at that
    sample; ``landmark`` (n, 2) the target in the body frame. ``status`` says why the run ended:
    one of ``evs.STATUSES``. If the target was lost or the range collapsed, the history ends at
    the last valid sample (no NaN rows).

    For a realistic scenario (`Scenario.is_realistic`) ``s`` is still the truth and
    ``measured`` (n, 2) holds the controller's features (γ̂, δ̂) from its latest reading at or
    before each sample (held between controller samples; the law acts on the reading
    ``latency`` samples older). ``measured`` is None for the ideal loop.
    """

    scenario: Scenario
    t: np.ndarray
    pose: np.ndarray
    s: np.ndarray
    u: np.ndarray
    landmark: np.ndarray
    status: str
    convergence_time: float
    path_length: float
    min_range: float
    max_abs_bearing: float
    peak_input: np.ndarray
    samples: int
    measured: np.ndarray | None = None
    target_path: np.ndarray | None = None

    @property
    def peak_abs_u(self) -> np.ndarray:
        """Deprecated: `peak_input`."""
        renamed("peak_abs_u", "peak_input")
        return self.peak_input

    @property
    def error(self) -> np.ndarray:
        """s - s*, (n, 2)."""
        return np.asarray(self.s - np.asarray(self.scenario.desired))

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    @property
    def final_pose(self) -> np.ndarray:
        return np.asarray(self.pose[-1])

    @property
    def final_features(self) -> np.ndarray:
        return np.asarray(self.s[-1])

    @property
    def final_s(self) -> np.ndarray:
        """Deprecated: `final_features`."""
        renamed("final_s", "final_features")
        return self.final_features

    @property
    def final_error(self) -> np.ndarray:
        return np.asarray(self.error[-1])

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        return (
            f"Trajectory(samples={len(self)}, t_end={self.t[-1]:g}, status={self.status!r}, "
            f"final_features={np.array2string(self.final_features, precision=6)})"
        )

    def _pixel_scale(self, focal_mm: float | None, pixels_per_mm: float | None) -> float:
        """Pixels per unit of gamma: focal_mm * pixels_per_mm / lambda, each None taken from the
        scenario's camera (the paper's 5 mm and 120 px/mm without one)."""
        cam = self.scenario.camera
        f = (
            focal_mm
            if focal_mm is not None
            else (cam.focal_mm if cam is not None else PAPER_FOCAL_MM)
        )
        ppm = (
            pixels_per_mm
            if pixels_per_mm is not None
            else (cam.pixels_per_mm if cam is not None else PAPER_PIXELS_PER_MM)
        )
        return f * ppm / self.scenario.focal_length

    def bearing_pixels(
        self, focal_mm: float | None = None, pixels_per_mm: float | None = None
    ) -> np.ndarray:
        """gamma in pixels for a real lens: gamma / lambda * focal_mm * pixels_per_mm (by default
        the scenario's camera, or the paper's 5 mm and 120 px/mm)."""
        return self.s[:, 0] * self._pixel_scale(focal_mm, pixels_per_mm)

    # -- plots (matplotlib is imported lazily so that simulation never needs a display) --

    def plot_inputs(self, ax: Axes | None = None) -> Axes:
        """Control inputs u1 (m/s) and u2 (rad/s) against time (paper Fig. 5, top)."""
        ax = _axes(ax)
        ax.plot(self.t, self.u[:, 0], label="$u_1$ forward speed (m/s)")
        ax.plot(self.t, self.u[:, 1], label="$u_2$ turn rate (rad/s)")
        ax.set(title="Control Inputs", xlabel="t (s)", ylabel="$u_1$ (m/s), $u_2$ (rad/s)")
        ax.legend()
        ax.grid(True, alpha=0.3)
        return ax

    def plot_image_feature(
        self,
        ax: Axes | None = None,
        focal_mm: float | None = None,
        pixels_per_mm: float | None = None,
    ) -> Axes:
        """Bearing gamma in pixels against time, with its goal (paper Fig. 5, middle). For a
        realistic run, also the controller's measured bearing on the same scale (its noise,
        quantization and calibration error show against the truth)."""
        ax = _axes(ax)
        scale = self._pixel_scale(focal_mm, pixels_per_mm)
        ax.plot(self.t, self.bearing_pixels(focal_mm, pixels_per_mm), label=r"$\gamma$")
        if self.measured is not None:
            ax.plot(
                self.t,
                self.measured[:, 0] * scale,
                lw=0.7,
                alpha=0.8,
                drawstyle="steps-post",
                label=r"$\hat\gamma$ measured",
            )
        ax.axhline(self.scenario.desired[0] * scale, ls="--", c="k", lw=0.8, label=r"$\gamma^*$")
        ylabel = self._pixel_label(focal_mm, pixels_per_mm)
        ax.set(title="Image Feature", xlabel="t (s)", ylabel=ylabel)
        ax.legend()
        ax.grid(True, alpha=0.3)
        return ax

    def plot_distance(self, ax: Axes | None = None) -> Axes:
        """Sonar range delta against time, with its goal (paper Fig. 5, bottom)."""
        ax = _axes(ax)
        ax.plot(self.t, self.s[:, 1], label=r"$\delta$")
        if self.measured is not None:
            label = (
                r"$\hat Z$ measured (depth)"
                if self.scenario.law == "ibvs"
                else r"$\hat\delta$ measured"
            )
            ax.plot(
                self.t, self.measured[:, 1], lw=0.7, alpha=0.8, drawstyle="steps-post", label=label
            )
        ax.axhline(self.scenario.desired[1], ls="--", c="k", lw=0.8, label=r"$\delta^*$")
        ax.set(title="Distance", xlabel="t (s)", ylabel=r"$\delta$ (m)")
        ax.legend()
        ax.grid(True, alpha=0.3)
        return ax

    def plot_body_path(self, ax: Axes | None = None) -> Axes:
        """The target's path in the robot body frame (paper Fig. 6, left)."""
        ax = _axes(ax)
        ax.plot(self.landmark[:, 0], self.landmark[:, 1])
        ax.plot(*self.landmark[0], "o", label="start")
        ax.plot(*self.landmark[-1], "s", label="end")
        ax.plot(0, 0, "k^", label="robot (camera)")
        ax.set(title="Body", xlabel="x (m, optical axis)", ylabel="y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend()
        ax.grid(True, alpha=0.3)
        return ax

    def plot_world_path(self, ax: Axes | None = None) -> Axes:
        """The robot's path in the world with the target (its path, if it moves) and the goal
        circle around its final position (Fig. 6, right)."""
        import matplotlib.patches as mpatches

        ax = _axes(ax)
        x, y, th = self.pose[:, 0], self.pose[:, 1], self.pose[:, 2]
        ax.plot(x, y, label="robot")
        step = max(1, len(x) // 12)
        ax.quiver(
            x[::step],
            y[::step],
            np.cos(th[::step]),
            np.sin(th[::step]),
            angles="xy",
            width=0.004,
            alpha=0.6,
        )
        path = (
            self.target_path if self.target_path is not None else self.scenario.target_path(self.t)
        )
        tx, ty = path[-1]
        if len(path) and np.any(path != path[0]):
            ax.plot(path[:, 0], path[:, 1], "r:", lw=1.2, label="target path")
            ax.plot(*path[0], "rx", label="target start")
        ax.plot(tx, ty, "r*", ms=12, label="target")
        ax.add_patch(
            mpatches.Circle(
                (tx, ty),
                self.scenario.desired[1],
                fill=False,
                ls="--",
                ec="gray",
                label=r"$\delta = \delta^*$",
            )
        )
        ax.set(title="Global", xlabel="x (m)", ylabel="y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend()
        ax.grid(True, alpha=0.3)
        return ax

    def plot_features(self, ax: Axes | None = None) -> Axes:
        """The features γ and δ against time, with their goals (dashed), as on every
        trajectory; `plot_image_feature` shows γ in pixels, `plot_distance` δ alone."""
        ax = _axes(ax)
        for j, name in enumerate((r"$\gamma$", r"$\delta$ (m)")):
            (line,) = ax.plot(self.t, self.s[:, j], label=name)
            ax.axhline(self.scenario.desired[j], ls="--", lw=0.8, c=line.get_color())
        ax.set(title="Features (dashed: s*)", xlabel="t (s)", ylabel=r"$\gamma$ (1), $\delta$ (m)")
        ax.legend(fontsize="small")
        ax.grid(True, alpha=0.3)
        return ax

    def _pixel_label(self, focal_mm: float | None, pixels_per_mm: float | None) -> str:
        """The γ axis label: pixels, and the scale that made them (f · ppm / λ)."""
        cam = self.scenario.camera
        f = focal_mm if focal_mm is not None else (cam.focal_mm if cam else PAPER_FOCAL_MM)
        ppm = (
            pixels_per_mm
            if pixels_per_mm is not None
            else (cam.pixels_per_mm if cam else PAPER_PIXELS_PER_MM)
        )
        lam = self.scenario.focal_length
        return f"$\\gamma$ (px) = $\\gamma/\\lambda$ × {f:g} mm × {ppm:g} px/mm (λ = {lam:g})"

    def plot_error(self, ax: Axes | None = None, log: bool = True) -> Axes:
        """|γ − γ*| and |δ − δ*| (m) against time, on a log axis by default: the proportional
        law's exponential decay (ṡ = −K s̃) is a straight line of slope −k_j (per unit of
        time, in decades: −k_j / ln 10)."""
        return _figures.plot_error(ax, self.t, self.error, ("γ", "δ"), log)

    def plot_image_plane(
        self,
        ax: Axes | None = None,
        focal_mm: float | None = None,
        pixels_per_mm: float | None = None,
    ) -> Axes:
        """The camera's image plane, which for this planar camera is a line: the bearing's
        pixel column (`bearing_pixels`) against time, with its start, end and goal."""
        scale = self._pixel_scale(focal_mm, pixels_per_mm)
        u = self.bearing_pixels(focal_mm, pixels_per_mm)
        goal = self.scenario.desired[0] * scale
        return _figures.plot_image_line(
            ax, self.t, [("γ", u, goal)], self._pixel_label(focal_mm, pixels_per_mm)
        )

    def plot_path(self, ax: Axes | None = None) -> Axes:
        """The robot's path in the world, as on every trajectory (`plot_world_path`): equal
        axes, the heading along the path."""
        return self.plot_world_path(ax)

    def plot_figure5(self, log_error: bool = False) -> Figure:
        """The paper's Figure 5: control inputs, image feature (pixels), distance; with
        ``log_error`` a fourth panel, |s − s*| on a log scale (`plot_error`)."""
        import matplotlib.pyplot as plt

        rows = 4 if log_error else 3
        fig, axes = plt.subplots(
            rows, 1, figsize=(7, 2.7 * rows), sharex=True, constrained_layout=True
        )
        self.plot_inputs(axes[0])
        self.plot_image_feature(axes[1])
        self.plot_distance(axes[2])
        if log_error:
            self.plot_error(axes[3], log=True)
        return fig

    def animate(
        self,
        path: str | os.PathLike[str],
        fps: float = 20.0,
        frames: int | None = 100,
    ) -> Path:
        """Writes an animation of the run: the robot (a triangle along its heading), the
        camera's ray to the target (dashed while out of the field of view), the sonar's range
        circle, the target (its path, if it moves), the goal circle and the path so far.

        Parameters
        ----------
        path : the file to write: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg, if on ``PATH``).
        fps : frames per second.
        frames : at most this many frames, evenly spread over the samples (first and last
            kept); None: 100.

        Returns
        -------
        pathlib.Path
            ``path``.

        Raises
        ------
        InvalidParameterError
            An unknown suffix, ``fps`` ≤ 0 or ``frames`` < 1.
        MissingDependencyError
            The format's writer is not installed (ffmpeg for .mp4).
        CheckpointIOError
            ``path`` cannot be written.
        """
        import matplotlib.patches as mpatches
        import matplotlib.pyplot as plt

        idx = _figures.frame_indices(len(self), frames)
        target = (
            self.target_path if self.target_path is not None else self.scenario.target_path(self.t)
        )
        fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
        xy = self.pose[:, :2]
        pts = np.vstack([xy, target])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.1 * float((hi - lo).max()) + self.scenario.desired[1]
        ax.set(xlim=(lo[0] - pad, hi[0] + pad), ylim=(lo[1] - pad, hi[1] + pad))
        ax.set_aspect("equal")
        ax.set(xlabel="x (m)", ylabel="y (m)")
        ax.grid(True, alpha=0.3)
        if np.any(target != target[0]):
            ax.plot(target[:, 0], target[:, 1], "r:", lw=1, label="target path")
        (trail,) = ax.plot([], [], "C0", label="robot path")
        (ray,) = ax.plot([], [], "C1-", lw=1, label="camera ray")
        (tgt,) = ax.plot([], [], "r*", ms=12, label="target")
        size = 0.04 * float((hi - lo).max() + 2 * pad)
        robot = mpatches.Polygon(np.zeros((3, 2)), closed=True, fc="C0", ec="k")
        ax.add_patch(robot)
        sonar = mpatches.Circle((0, 0), 0, fill=False, ec="C2", lw=0.8, label="sonar range")
        goal = mpatches.Circle(
            (0, 0), self.scenario.desired[1], fill=False, ls="--", ec="gray", label=r"$\delta^*$"
        )
        ax.add_patch(sonar)
        ax.add_patch(goal)
        ax.legend(loc="upper right", fontsize="small")
        cam = self.scenario.camera
        fov = None if cam is None or cam.fov is None else float(np.min(cam.fov))

        def update(i: int) -> Any:
            x, y, th = self.pose[i]
            c, s_ = np.cos(th), np.sin(th)
            shape = np.array([[1.5, 0.0], [-0.8, 0.7], [-0.8, -0.7]]) * size
            robot.set_xy(shape @ np.array([[c, s_], [-s_, c]]) + (x, y))
            trail.set_data(xy[: i + 1, 0], xy[: i + 1, 1])
            tx, ty = target[i]
            tgt.set_data([tx], [ty])
            ray.set_data([x, tx], [y, ty])
            angle = abs(np.arctan2(self.landmark[i, 1], self.landmark[i, 0]))
            in_view = fov is None or angle <= fov / 2
            ray.set_linestyle("-" if in_view else "--")
            sonar.set_center((x, y))
            sonar.set_radius(float(self.s[i, 1]))
            goal.set_center((tx, ty))
            ax.set_title(f"t = {self.t[i]:.2f} s   ({self.status})")
            return ()

        return _figures.write_animation(fig, update, idx, path, fps)

    # -- results people can keep --

    def to_pandas(self) -> pandas.DataFrame:
        """One row per sample: ``t``, ``pose_x``, ``pose_y``, ``pose_theta``, ``s_gamma``,
        ``s_delta``, ``u_u1``, ``u_u2``, ``landmark_x``, ``landmark_y``, ``target_path_x``,
        ``target_path_y`` and, in the real loop, ``measured_gamma``, ``measured_delta`` (the
        names of a sweep's table, `evs.SweepResult.to_pandas`); needs pandas."""
        from . import _keep

        return _keep.to_pandas(self)

    def save(self, path: str | os.PathLike[str], format: str | None = None) -> Path:
        """Writes the trajectory and its scenario to ``path``, atomically: Parquet
        (``.parquet``, the columns of `to_pandas`, everything else in the metadata, with a
        whole-file checksum) or numpy's ``.npz`` (one array per field); ``format`` overrides
        the suffix. `evs.load_trajectory` (or `Trajectory.load`) reads it back bit for bit.

        Raises
        ------
        InvalidParameterError
            An unknown suffix or ``format``.
        CheckpointIOError
            ``path`` cannot be written.
        """
        from . import _keep

        return _keep.save(self, path, format)

    @classmethod
    def load(cls, path: str | os.PathLike[str], format: str | None = None) -> Trajectory:
        """The `Trajectory` that `save` wrote to ``path`` (`evs.load_trajectory`);
        `CheckpointError` if the file holds another kind of trajectory or is damaged."""
        from . import _keep

        tr = _keep.load(path, format)
        if not isinstance(tr, cls):
            raise CheckpointError(f"{path} holds an evs.{type(tr).__name__}, not a {cls.__name__}")
        return tr

    def _repr_html_(self) -> str:
        from . import _keep

        return _keep.trajectory_html(self)

    def plot_paths(self) -> Figure:
        """The paper's Figure 6: target path in the body frame, robot path in the world."""
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
        self.plot_body_path(axes[0])
        self.plot_world_path(axes[1])
        return fig

    def plot(self) -> tuple[Figure, Figure]:
        """Both of the paper's figures."""
        return self.plot_figure5(), self.plot_paths()


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    return plt.figure().add_subplot()


#: Why a realistic loop can have no sample at all, by status.
_NO_SAMPLE_REASONS = {
    "target_lost": "the camera does not see the target (behind it or outside its field of view) "
    "or the sonar has no echo (outside every beam, beyond max_range, or closer than twice the "
    "ring radius), or, for the vision-only baseline, the target's apparent width is not positive",
    "collision": "the controller's first range estimate is not positive",
    "numerical_failure": "the control law overflows at the first reading",
}


@overload
def simulate(
    scenario: Scenario, every: int = 1, seed: int = 0, *, index: int = 0
) -> Trajectory: ...
@overload
def simulate(
    scenario: StackScenario, every: int = 1, seed: int = 0, *, index: int = 0
) -> StackTrajectory: ...
def simulate(
    scenario: Scenario | StackScenario, every: int = 1, seed: int = 0, *, index: int = 0
) -> Trajectory | StackTrajectory:
    """Simulate one closed loop with classic RK4 at ``scenario.dt``, recording every
    ``every``-th step (and the last). The GIL is released while the core runs, and Ctrl-C
    stops a long run with `KeyboardInterrupt`.

    For a realistic scenario (`Scenario.is_realistic`) the noise is drawn from the stream
    ``(seed, index)``: ``index`` is the trajectory's number in a sweep of the same seed, so
    ``simulate(sc.replace(initial_pose=res.initial_pose[i], gain=res.gain[i]), seed=res.seed,
    index=i)`` replays row i of ``res`` exactly. Both are integers in [0, 2**64); the ideal
    loop ignores them. A realistic loop whose very first reading fails (the target outside the
    field of view, no sonar echo) raises `OutOfDomainError` naming the status.

    For an `evs.StackScenario` (a general stack, docs/stacks.md) it returns an
    `evs.StackTrajectory`; a realistic one (`StackScenario.is_realistic`) draws its noise from
    the same ``(seed, index)`` streams.

    Parameters
    ----------
    scenario : evs.Scenario or evs.StackScenario
        The closed loop: the paper's 2×2 camera + sonar loop, or a general stack.
    every : int
        Record every ``every``-th RK4 step (and always the last), ≥ 1.
    seed, index : int
        The noise stream ``(seed, index)`` of a realistic scenario, in [0, 2**64).

    Returns
    -------
    evs.Trajectory or evs.StackTrajectory
        The recorded history, one row per recorded sample (``t``, ``pose``, ``s``, ``u``, ...),
        its outcome (``status``, ``convergence_time``, ``final_error``, ...) and its figures
        (``plot_figure5``, ``plot_image_plane``, ``plot_path``, ``animate``). It keeps:
        ``to_pandas()``, ``save(path)`` and `evs.load_trajectory`.

    Raises
    ------
    InvalidParameterError
        ``scenario`` is not a scenario, ``every`` < 1, or ``seed`` / ``index`` out of range.
    OutOfDomainError
        A realistic loop whose first reading already fails.

    Examples
    --------
    >>> import evs
    >>> tr = evs.simulate(evs.Scenario.paper())
    >>> tr.status
    'converged'
    >>> tr.s.shape, tr.u.shape
    ((2001, 2), (2001, 2))
    >>> bool(abs(tr.final_features[1] - 2.0) < 1e-6)  # the sonar range reaches δ* = 2 m
    True
    >>> fig = tr.plot_figure5(log_error=True)  # the paper's Figure 5, with |s − s*| in log
    """
    if isinstance(scenario, StackScenario):  # a general stack (docs/stacks.md)
        return simulate_stack(scenario, every, seed, index)
    if not isinstance(scenario, Scenario):
        raise InvalidParameterError(
            f"invalid scenario = {scenario!r}: must be an evs.Scenario or an evs.StackScenario"
        )
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InvalidParameterError(f"invalid every = {every!r}: must be an integer >= 1")
    seed, index = as_int("seed", seed, 0, U64_MAX), as_int("index", index, 0, U64_MAX)
    if scenario.runs_as_stack:
        return _from_stack(scenario, simulate_stack(scenario.as_stack(), every, seed, index))
    # Decimating by more than the number of steps keeps the first and the last sample, as
    # every = steps + 1 does; clamping keeps huge values from overflowing the core's usize.
    every = min(int(every), scenario.steps + 1)
    if scenario.realism is None:
        d = _core.simulate(scenario._core_scenario, every)
    else:
        d = _core.simulate(
            scenario._core_scenario, every, realism=scenario.realism, seed=seed, index=index
        )
        if len(d["t"]) == 0:
            status = d["status"]
            x, y, _ = scenario.initial_pose
            tx, ty = scenario.target_start
            raise OutOfDomainError(
                f"the realistic loop stops before its first sample (status {status}): "
                f"{_NO_SAMPLE_REASONS.get(status, 'the first reading is unusable')}; "
                f"at the start the target is {np.hypot(tx - x, ty - y):.6g} m away at "
                f"{np.degrees(_bearing(scenario)):.6g} deg from the optical axis"
            )
    if "target_path" not in d:
        d["target_path"] = scenario.target_path(d["t"])
    return Trajectory(scenario=scenario, **d)


def _from_stack(scenario: Scenario, tr: StackTrajectory) -> Trajectory:
    """The `Trajectory` of a scenario run as its stack (`Scenario.as_stack`): the same
    history (u = (v, ω) in both), the readings of a real loop and the 2×2 outcome fields."""
    path = scenario.target_path(tr.t)
    th = tr.pose[:, 2]
    dx, dy = path[:, 0] - tr.pose[:, 0], path[:, 1] - tr.pose[:, 1]
    landmark = np.column_stack(
        [np.cos(th) * dx + np.sin(th) * dy, -np.sin(th) * dx + np.cos(th) * dy]
    )
    return Trajectory(
        scenario=scenario,
        t=tr.t,
        pose=tr.pose,
        s=tr.s,
        u=tr.u,
        landmark=landmark,
        status=tr.status,
        convergence_time=tr.convergence_time,
        path_length=tr.path_length,
        min_range=tr.min_range,
        max_abs_bearing=float(np.abs(tr.s[:, 0]).max()) if len(tr.t) else math.nan,
        peak_input=tr.peak_input,
        samples=tr.samples,
        measured=tr.measured,
        target_path=path,
    )


def _bearing(scenario: Scenario) -> float:
    """The target's angle from the optical axis at the start, rad, in (-pi, pi]."""
    x, y, th = scenario.initial_pose
    tx, ty = scenario.target_start
    return float(np.angle(np.exp(1j * (np.arctan2(ty - y, tx - x) - th))))
