"""General stacks (issue 5) at the Python boundary: the paper as a stack is the 2×2 loop; the
features and J of every sensor × robot against numpy geometry and finite differences along the
flow; exponential decay of a square stack; dict/TOML/pickle round trips; bad input named."""

from __future__ import annotations

import math
import pickle
import sys

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

import evs
from evs import (
    Bearing,
    ImagePoint,
    InvalidParameterError,
    OutOfDomainError,
    Range,
    Robot,
    ShapeError,
    Stack,
    StackScenario,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# -- numpy geometry, independent of the core: world <- body p_w = R p_b + d (docs/stacks.md) --


def rotation(space: str, pose) -> tuple[np.ndarray, np.ndarray]:
    pose = np.asarray(pose, dtype=float)
    if space == "planar":
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.array([pose[0], pose[1], 0.0])
    return Rotation.from_rotvec(pose[3:]).as_matrix(), pose[:3].copy()


OPTICAL = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # camera axes (x, y, z) as body columns


def reference_measure(stack: Stack, pose) -> np.ndarray:
    R, d = rotation(stack.space, pose)
    out = []
    for sensor in stack.sensors:
        w = np.array([*stack.landmarks[sensor.landmark], 0.0][:3])
        p_b = R.T @ (w - d)
        if sensor.mount is None:
            Rm, tm = (
                (OPTICAL, np.zeros(3))
                if isinstance(sensor, ImagePoint)
                else (np.eye(3), np.zeros(3))
            )
        else:
            Rm, tm = rotation(stack.space, sensor.mount)
        p = Rm.T @ (p_b - tm)
        if isinstance(sensor, Bearing):
            out.append(sensor.focal_length * p[1] / p[0])
        elif isinstance(sensor, Range):
            out.append(np.linalg.norm(p[: stack.point_dim]))
        else:
            out += [sensor.focal_length * p[0] / p[2], sensor.focal_length * p[1] / p[2]]
    return np.array(out)


def pose_along(space: str, pose, xi, eps: float) -> np.ndarray:
    """A curve through ``pose`` with body velocity ``xi`` = (ω, v) at eps = 0: R(ε) = R exp(ε[ω]),
    d(ε) = d + ε R v (any curve with that tangent gives J u from central differences)."""
    R, d = rotation(space, pose)
    if space == "planar":
        w, v = xi[0], np.array([xi[1], xi[2], 0.0])
        dn = d + eps * R @ v
        return np.array([dn[0], dn[1], pose[2] + eps * w])
    w, v = np.asarray(xi[:3]), np.asarray(xi[3:])
    hat = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    Rn = R @ expm(eps * hat)
    return np.concatenate([d + eps * R @ v, Rotation.from_matrix(Rn).as_rotvec()])


CUSTOM_PLANAR = Robot.custom(
    [[0.0, 1.0], [1.0, 0.0], [0.3, 0.5]], "planar"
)  # a unicycle that also slips sideways
CUSTOM_SPATIAL = Robot.custom(
    np.eye(6)[:, [0, 2, 3, 5]] + 0.1 * np.eye(6)[:, [1, 1, 4, 4]], "spatial"
)

PLANAR_LANDMARKS = [(4.0, 1.0), (3.0, -1.5)]
PLANAR_SENSORS = [
    Bearing(0, 1.0),
    Range(0),
    Bearing(1, 0.8, mount=(0.1, 0.05, 0.2)),
    Range(1, mount=(-0.2, 0.1, 0.0)),
]
SPATIAL_LANDMARKS = [(3.0, 0.5, 0.2), (3.5, -0.4, -0.3), (2.8, 0.1, 0.6)]
SPATIAL_SENSORS = [
    ImagePoint(0, 1.0),
    ImagePoint(1, 0.9, mount=(0.1, 0.0, 0.05, 0.0, 1.4, 0.0)),
    Range(2),
    Range(0, mount=(0.0, 0.1, 0.0, 0.1, 0.0, 0.0)),
]

STACKS = {
    "unicycle": Stack(Robot.unicycle(), PLANAR_LANDMARKS, PLANAR_SENSORS),
    "omnidirectional": Stack(Robot.omnidirectional(), PLANAR_LANDMARKS, PLANAR_SENSORS),
    "custom_planar": Stack(CUSTOM_PLANAR, PLANAR_LANDMARKS, PLANAR_SENSORS),
    "free_flyer": Stack(Robot.free_flyer(), SPATIAL_LANDMARKS, SPATIAL_SENSORS),
    "custom_spatial": Stack(CUSTOM_SPATIAL, SPATIAL_LANDMARKS, SPATIAL_SENSORS),
}
POSES = {
    "planar": [(0.0, 0.0, 0.0), (0.5, -0.3, 0.25), (-1.0, 0.8, -0.4)],
    "spatial": [(0.0,) * 6, (0.3, -0.2, 0.1, 0.05, -0.1, 0.2), (-0.5, 0.4, -0.2, -0.2, 0.15, -0.1)],
}


@pytest.mark.parametrize("name", list(STACKS))
def test_features_match_the_geometry(name):
    st = STACKS[name]
    for pose in POSES[st.space]:
        np.testing.assert_allclose(
            st.measure(pose), reference_measure(st, pose), rtol=1e-12, atol=1e-12
        )


@pytest.mark.parametrize("name", list(STACKS))
def test_interaction_matrix_is_the_derivative_along_the_flow(name):
    st = STACKS[name]
    M = st.robot.matrix
    eps = 1e-6
    for pose in POSES[st.space]:
        J = st.interaction_matrix(pose)
        assert J.shape == (st.features, st.inputs)
        Jh, Jl, M_core = st.jacobians(pose)
        np.testing.assert_array_equal(M_core, M)
        assert Jh.shape == (st.features, st.point_dim * len(st.landmarks)) and Jl.shape == (
            st.point_dim * len(st.landmarks),
            M.shape[0],
        )
        np.testing.assert_allclose(Jh @ Jl @ M, J, rtol=1e-12, atol=1e-12)
        for j in range(st.inputs):
            xi = M[:, j]
            fd = (
                st.measure(pose_along(st.space, pose, xi, eps))
                - st.measure(pose_along(st.space, pose, xi, -eps))
            ) / (2 * eps)
            np.testing.assert_allclose(
                J[:, j], fd, rtol=1e-6, atol=1e-7, err_msg=f"{name} input {j} at {pose}"
            )


def test_the_paper_as_a_stack_is_the_paper():
    tr = evs.simulate(StackScenario.paper())
    ref = evs.simulate(evs.Scenario.paper())
    assert isinstance(tr, evs.StackTrajectory) and isinstance(ref, evs.Trajectory)
    np.testing.assert_array_equal(tr.t, ref.t)
    for a, b in ((tr.pose, ref.pose), (tr.s, ref.s), (tr.u, ref.u)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert tr.status == ref.status == "converged" and tr.converged
    for a, b in (
        (tr.convergence_time, ref.convergence_time),
        (tr.path_length, ref.path_length),
        (tr.min_range, ref.min_range),
    ):
        assert abs(a - b) <= 1e-9
    np.testing.assert_allclose(tr.peak_input, ref.peak_input, atol=1e-9)
    np.testing.assert_allclose(tr.final_error, ref.final_error, rtol=0, atol=1e-9)
    assert tr.samples == ref.samples == len(ref)
    # J of the stack is the paper's closed-form J at the same features
    np.testing.assert_allclose(
        StackScenario.paper().stack.interaction_matrix((0.5, -1.0, 0.3)),
        evs.interaction_matrix(StackScenario.paper().stack.measure((0.5, -1.0, 0.3)), 1.0),
        atol=1e-12,
    )
    assert evs.Scenario.paper() == evs.Scenario()  # and the 2×2 path is untouched


def _decay(sc: StackScenario, tr: evs.StackTrajectory) -> None:
    K = sc.gain_matrix
    e0 = tr.s[0] - sc.desired_features
    for i in (50, 150, 300):
        np.testing.assert_allclose(
            tr.s[i] - sc.desired_features, expm(-K * tr.t[i]) @ e0, atol=1e-8
        )


def test_square_planar_stack_decays_exponentially():
    # omnidirectional robot, 3 features on 2 landmarks: J is 3 × 3, the law is exact.
    st = Stack(Robot.omnidirectional(), [(3.0, 1.0), (1.0, 3.0)], [Bearing(0), Range(0), Range(1)])
    sc = StackScenario(
        st,
        (0.0, 0.0, 0.1),
        desired_pose=(0.8, 0.5, 0.2),
        gain=(1.0, 0.5, 2.0),
        duration=3.0,
        inversion="exact",
    )
    tr = evs.simulate(sc)
    assert tr.status == "not_converged" and np.all(tr.condition < 10)
    _decay(sc, tr)
    # the features fix the pose: the robot ends at desired_pose (error e^-10 of the start after
    # 20 s)
    np.testing.assert_allclose(
        evs.simulate(sc.replace(duration=20.0)).final_pose, sc.desired_pose, atol=1e-4
    )


def test_square_spatial_stack_decays_exponentially():
    # free flyer on 3 image points at different depths (away from the singular configurations of
    # three points): J is 6 × 6 with cond(J) ≈ 40.
    lm = [(2.0, 0.5, 0.3), (3.0, -0.5, 0.3), (2.5, 0.0, -0.4)]
    st = Stack(Robot.free_flyer(), lm, [ImagePoint(i) for i in range(3)])
    K = np.diag([1.0, 1.0, 0.7, 0.7, 1.5, 1.5]) + 0.1 * (
        np.eye(6, k=1) - np.eye(6, k=-1)
    )  # skew part: still PD
    sc = StackScenario(
        st,
        (0.2, 0.1, -0.1, 0.05, -0.05, 0.1),
        desired_pose=(0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
        gain=K,
        duration=3.0,
    )
    tr = evs.simulate(sc)
    assert tr.pose.shape[1] == 6 and tr.u.shape[1] == 6 and tr.max_condition < 100
    _decay(sc, tr)


def test_trajectory_and_plots():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = StackScenario(
        STACKS["free_flyer"], (0.0,) * 6, desired_pose=(0.5, 0.1, 0.0, 0.0, 0.0, 0.1), duration=2.0
    )
    tr = evs.simulate(sc, every=10)
    assert (
        len(tr) == 21 and tr.t[-1] == 2.0 and tr.s.shape == (21, 6) and tr.condition.shape == (21,)
    )
    assert tr.error.shape == (21, 6) and tr.error_norm[-1] < tr.error_norm[0]
    assert tr.samples == sc.steps + 1 and tr.max_condition >= tr.condition.max()
    for plot in (tr.plot_features, tr.plot_inputs, tr.plot_condition, tr.plot_path):
        assert plot() is not None
    assert (
        evs.simulate(StackScenario.paper().replace(duration=1.0)).plot_path().get_xlabel()
        == "x (m)"
    )
    plt.close("all")


def test_inversion_policies():
    # 4 features, 3 inputs: pinv; dls with a big damping slows the decay; exact refuses a
    # non-square J.
    st = Stack(
        Robot.omnidirectional(), PLANAR_LANDMARKS, [Bearing(0), Range(0), Bearing(1), Range(1)]
    )
    sc = StackScenario(st, (0.0, 0.0, 0.0), desired_pose=(0.5, 0.3, 0.1), duration=10.0)
    auto, pinv = evs.simulate(sc), evs.simulate(sc.replace(inversion="pinv"))
    np.testing.assert_array_equal(auto.s, pinv.s)
    assert auto.converged
    dls = evs.simulate(sc.replace(inversion="dls", damping=1.0))
    assert np.linalg.norm(dls.final_error) > np.linalg.norm(auto.final_error)
    with pytest.raises(ShapeError, match="exact"):
        sc.replace(inversion="exact")
    # auto damps once cond(J) exceeds max_condition
    np.testing.assert_array_equal(evs.simulate(sc.replace(max_condition=1.0, damping=1.0)).s, dls.s)


# -- round trips --


def test_dict_pickle_and_toml_round_trips():
    for sc in (
        StackScenario.paper(),
        StackScenario(
            STACKS["custom_spatial"],
            (0.0,) * 6,
            desired_pose=(0.1,) * 6,
            gain=np.diag(np.arange(1.0, 7.0)),
            inversion="dls",
            min_range=0.1,
        ),
        StackScenario(
            STACKS["custom_planar"], (0, 0, 0), desired=[0.1, 4.0, 0.0, 3.0], gain=[1, 2, 3, 4]
        ),
    ):
        assert StackScenario.from_dict(sc.to_dict()) == sc
        back = pickle.loads(pickle.dumps(sc))
        assert back == sc and back.steps == sc.steps
        np.testing.assert_array_equal(
            evs.simulate(back.replace(duration=0.5)).s, evs.simulate(sc.replace(duration=0.5)).s
        )
        assert StackScenario.from_config(tomllib.loads(sc.to_toml())["stack"]) == sc
    # replace: desired and desired_pose exclude each other
    sc = StackScenario(STACKS["unicycle"], (0, 0, 0), desired_pose=(0.5, 0.0, 0.0))
    np.testing.assert_allclose(sc.desired_features, STACKS["unicycle"].measure((0.5, 0, 0)))
    assert sc.replace(desired=[0.0, 3.0, 0.0, 2.0]).desired_pose is None
    assert (
        sc.replace(desired=[0.0, 3.0, 0.0, 2.0]).replace(desired_pose=(0.1, 0, 0)).desired is None
    )


def test_toml_config_parses_into_the_same_scenario():
    from evs import sweep_config

    doc = tomllib.loads("""
[stack]
robot = "omnidirectional"
landmarks = [[4.0, 1.0], [3.0, -1.5]]
initial_pose = [0.0, 0.0, 0.0]
desired_pose = [0.5, 0.3, 0.1]
gain = 2.0
inversion = "pinv"
duration = 5.0

[[stack.sensors]]
model = "bearing"
landmark = 0

[[stack.sensors]]
model = "range"
landmark = 1
mount = [0.1, 0.0, 0.0]

[initial_poses]
sampler = "annulus"
radius = [1.0, 3.0]
heading_spread = 0.5

[sweep]
n = 10
""")
    cfg = sweep_config.parse(doc)
    expected = StackScenario(
        Stack(
            Robot.omnidirectional(),
            [(4.0, 1.0), (3.0, -1.5)],
            [Bearing(0), Range(1, mount=(0.1, 0.0, 0.0))],
        ),
        (0, 0, 0),
        desired_pose=(0.5, 0.3, 0.1),
        gain=2.0,
        inversion="pinv",
        duration=5.0,
    )
    assert cfg.scenario == expected and cfg.n == 10


@pytest.mark.parametrize(
    "change, exc, match",
    [
        (
            {
                "stack": {
                    "robot": "unicycle",
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "range"}],
                    "initial_pose": [0, 0, 0],
                    "desired": [1.0],
                    "gian": 1.0,
                }
            },
            InvalidParameterError,
            r"stack\.gian",
        ),
        (
            {
                "stack": {
                    "robot": "unicycle",
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "sonar"}],
                    "initial_pose": [0, 0, 0],
                    "desired": [1.0],
                }
            },
            InvalidParameterError,
            r"sensors\[0\]\.model = 'sonar'",
        ),
        (
            {
                "stack": {
                    "robot": "unicycle",
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "range", "focal_length": 1.0}],
                    "initial_pose": [0, 0, 0],
                    "desired": [1.0],
                }
            },
            InvalidParameterError,
            r"sensors\[0\]\.focal_length",
        ),
        (
            {
                "stack": {
                    "robot": "unicycle",
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "range"}],
                    "initial_pose": [0, 0, 0],
                }
            },
            InvalidParameterError,
            "exactly one of desired",
        ),
        (
            {
                "stack": {
                    "robot": "unicycle",
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "range"}],
                    "desired": [1.0],
                }
            },
            InvalidParameterError,
            r"stack\.initial_pose is missing",
        ),
        (
            {
                "stack": {
                    "robot": "walker",
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "range"}],
                    "initial_pose": [0, 0, 0],
                    "desired": [1.0],
                }
            },
            InvalidParameterError,
            "robot = 'walker'",
        ),
        (
            {
                "stack": {
                    "landmarks": [[1, 0]],
                    "sensors": [{"model": "range"}],
                    "initial_pose": [0, 0, 0],
                    "desired": [1.0],
                },
                "scenario": {"dt": 0.1},
            },
            InvalidParameterError,
            r"remove \[scenario\]",
        ),
    ],
)
def test_toml_errors_name_the_key(change, exc, match):
    from evs import sweep_config

    with pytest.raises(exc, match=match):
        sweep_config.parse(change)


# -- bad input --

PAPER = StackScenario.paper()
PLANAR = Stack(Robot.unicycle(), [(6.0, 3.0)], [Bearing(0), Range(0)])


@pytest.mark.parametrize(
    "build, exc, match",
    [
        (lambda: PAPER.replace(gain=[1.0, 2.0, 3.0]), ShapeError, r"gain has shape \(3,\)"),
        (lambda: PAPER.replace(gain=np.eye(3)), ShapeError, r"gain has shape \(3, 3\)"),
        (
            lambda: PAPER.replace(gain=[[1.0, 0.0], [0.0, -1.0]]),
            InvalidParameterError,
            "gain.*positive definite",
        ),
        (lambda: PAPER.replace(gain=[1.0, np.nan]), InvalidParameterError, "gain.*finite"),
        (lambda: PAPER.replace(desired=[0.0, 2.0, 1.0]), ShapeError, r"desired has shape \(3,\)"),
        (lambda: PAPER.replace(desired=[0.0, -2.0]), InvalidParameterError, "desired.*range"),
        (
            lambda: PAPER.replace(desired_pose=(0, 0, 0), desired=(0.0, 2.0)),
            InvalidParameterError,
            "exactly one",
        ),
        (lambda: PAPER.replace(desired_pose=(0.0, 0.0, math.pi)), OutOfDomainError, "desired_pose"),
        (
            lambda: PAPER.replace(initial_pose=(0.0, 0.0)),
            ShapeError,
            r"initial_pose has shape \(2,\), expected \(3,\)",
        ),
        (
            lambda: PAPER.replace(initial_pose=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
            ShapeError,
            "initial_pose",
        ),
        (
            lambda: PAPER.replace(initial_pose=(0.0, np.inf, 0.0)),
            InvalidParameterError,
            "initial_pose.*finite",
        ),
        (
            lambda: PAPER.replace(initial_pose=(0.0, 0.0, math.pi)),
            OutOfDomainError,
            r"landmark 0|sensor 0",
        ),
        (
            lambda: PAPER.replace(initial_pose=(6.0, 3.0, 0.0)),
            OutOfDomainError,
            r"^landmark 0 is behind sensor 0 \(bearing\): depth 0\.0 <= 0 at the start "
            r"\(at pose = \[6\.0, 3\.0, 0\.0\]\)",
        ),
        (lambda: PAPER.replace(inversion="lu"), InvalidParameterError, "inversion = 'lu'"),
        (lambda: PAPER.replace(dt=0.0), InvalidParameterError, "dt"),
        (lambda: PAPER.replace(max_condition=0.5), InvalidParameterError, "max_condition"),
        (lambda: PAPER.replace(condition="svd"), InvalidParameterError, "condition = svd"),
        (lambda: PAPER.replace(condition=2), InvalidParameterError, "condition = 2"),
        (lambda: PAPER.replace(stack="unicycle"), InvalidParameterError, "must be an evs.Stack"),
        (
            lambda: Stack(Robot.unicycle(), [(6.0, 3.0)], [Bearing(0), Range(1)]),
            InvalidParameterError,
            r"sensors\[1\]\.landmark = 1",
        ),
        (
            lambda: Stack(Robot.free_flyer(), [(6.0, 3.0, 0.0)], [Bearing(0)]),
            InvalidParameterError,
            r"^invalid sensors\[0\] = sensor 0 \(bearing\): not defined on a spatial robot",
        ),
        (
            lambda: Stack(Robot.unicycle(), [(6.0, 3.0)], [ImagePoint(0)]),
            InvalidParameterError,
            r"sensors\[0\].*image_point",
        ),
        (
            lambda: Stack(Robot.free_flyer(), [(6.0, 3.0)], [Range(0)]),
            ShapeError,
            r"landmarks has shape \(1, 2\), expected \(L, 3\)",
        ),
        (
            lambda: Stack(Robot.unicycle(), [(6.0, np.nan)], [Range(0)]),
            InvalidParameterError,
            r"landmarks\[0\].*finite",
        ),
        (lambda: Stack(Robot.unicycle(), np.zeros((0, 2)), [Range(0)]), ShapeError, "landmarks"),
        (lambda: Stack(Robot.unicycle(), [(6.0, 3.0)], []), InvalidParameterError, "sensors"),
        (
            lambda: Stack(Robot.unicycle(), [(6.0, 3.0)], [Range(0, mount=(0.0,) * 6)]),
            ShapeError,
            r"sensors\[0\]\.mount",
        ),
        (
            lambda: Robot.custom([[1.0, 2.0], [2.0, 4.0], [0.0, 0.0]]),
            InvalidParameterError,
            "singular",
        ),
        (lambda: Robot.custom(np.ones((3, 4))), ShapeError, "actuation"),
        (
            lambda: Robot.custom([[1.0], [np.inf], [0.0]]),
            InvalidParameterError,
            "actuation.*finite",
        ),
        (
            lambda: Robot("free_flyer", space="planar"),
            InvalidParameterError,
            "free_flyer robot is spatial",
        ),
        (
            lambda: Stack(Robot.unicycle(), [(6.0, 3.0)], [Bearing(0, focal_length=0.0)]),
            InvalidParameterError,
            r"^invalid sensors\[0\]\.focal_length = 0\.0: must be finite and > 0",
        ),
        (lambda: Bearing(-1), InvalidParameterError, "landmark = -1"),
        (
            lambda: Stack(Robot.free_flyer(), [(0.0, 0.0, 3.0)], [ImagePoint(0, fov=4.0)]),
            InvalidParameterError,
            r"^invalid sensors\[0\]\.fov = 4\.0: must be a full angle in \(0, π\)",
        ),
        (lambda: PLANAR.measure((0.0, 0.0)), ShapeError, r"pose has shape \(2,\), expected \(3,\)"),
        (
            lambda: PLANAR.measure((0.0, 0.0, math.pi)),
            OutOfDomainError,
            r"^landmark 0 is behind sensor 0 \(bearing\): depth -6\.0 <= 0 "
            r"\(at pose = \[0\.0, 0\.0, 3\.14159",
        ),
        (lambda: evs.simulate(PAPER, every=0), InvalidParameterError, "every"),
    ],
)
def test_bad_input_names_the_value(build, exc, match):
    with pytest.raises(exc, match=match):
        build()


def test_core_refuses_what_python_did_not_check():
    # The binding validates on its own too (the Python layer is not the only caller).
    with pytest.raises(InvalidParameterError, match="singular"):
        evs._core.Stack(
            "custom",
            np.array([[1.0, 2.0], [2.0, 4.0], [0.0, 0.0]]),
            "planar",
            np.array([[1.0, 0.0]]),
            [{"model": "range"}],
        )
    with pytest.raises(InvalidParameterError, match="model"):
        evs._core.Stack("unicycle", None, "planar", np.array([[1.0, 0.0]]), [{"model": "sonar"}])
    with pytest.raises(InvalidParameterError, match="space"):
        evs._core.Stack(
            "unicycle", None, "spatial", np.array([[1.0, 0.0, 0.0]]), [{"model": "range"}]
        )
    with pytest.raises(ShapeError, match="pose"):
        PLANAR._core_stack.measure(np.zeros(6))
    # A landmark index out of range is a bad value in the binding too, as in evs.Stack.
    with pytest.raises(
        InvalidParameterError,
        match=r"sensors\[1\]\.landmark = 2: the stack has 2 landmark\(s\) \(indices 0\.\.1\)",
    ):
        evs._core.Stack(
            "unicycle",
            None,
            "planar",
            np.array([[1.0, 0.0], [2.0, 0.0]]),
            [{"model": "range"}, {"model": "range", "landmark": 2}],
        )


def test_recording_guard_is_a_byte_budget_scaled_by_the_row_width():
    # 16 image points on a free flyer: a sample is t + pose (6) + s (32) + u (6) + cond = 46
    # floats, 368 bytes. 49 M samples (under the 2×2 loop's 50 M of 88 bytes) would be 18 GB.
    points = [(3.0, y, z) for y in np.linspace(-0.6, 0.6, 4) for z in np.linspace(-0.6, 0.6, 4)]
    wide = StackScenario(
        Stack(Robot.free_flyer(), points, [ImagePoint(i) for i in range(16)]),
        (0.0,) * 6,
        desired_pose=(0.3, 0.0, 0.0, 0.0, 0.0, 0.0),
        dt=1e-3,
        duration=4.9e4,
    )
    assert (wide.features, wide.inputs, wide.steps) == (32, 6, 49_000_000)
    budget = 50_000_000 * 88
    limit = budget // 368
    with pytest.raises(
        InvalidParameterError,
        match=(
            r"^invalid every = 1: duration / dt = 49000000 steps would record 49000002 samples "
            r"of 368 bytes \(18\.0 GB, "
            rf"over the 4\.4 GB budget: {limit} samples of this stack\); "
            r"decimate with every >= 5 or shorten duration"
        ),
    ):
        evs.simulate(wide)
    with pytest.raises(InvalidParameterError, match=r"every = 4: .* every >= 5"):
        evs.simulate(wide, every=4)
    # the paper's stack (t + 3 + 2 + 2 + cond = 72 bytes) may record more than 50 M samples
    assert budget // 72 == 61_111_111
    with pytest.raises(
        InvalidParameterError,
        match=(
            r"^invalid every = 1: .* samples of 72 bytes .*: 61111111 samples of this stack\); "
            r".*every >= 2 "
        ),
    ):
        evs.simulate(PAPER.replace(dt=1e-3, duration=1e5))


def test_unknown_keys_are_named_alike_everywhere():
    from evs import samplers, sweep_config
    from evs._validate import check_keys

    with pytest.raises(
        InvalidParameterError, match=r"^unknown key\(s\) t\.a, t\.b for X; known: \['c', 'd'\]$"
    ):
        check_keys("t", {"b": 1, "c": 2, "a": 3}, ("c", "d"), " for X")
    check_keys("t", {"c": 1}, ["c", "d"])
    d = PAPER.to_dict()
    cases = [
        (
            lambda: StackScenario.from_dict({**d, "gian": 1}),
            r"^unknown key\(s\) scenario\.gian for a stack scenario; known: \[.*'damping'",
        ),
        (
            lambda: Stack.from_dict({**d["stack"], "landmark": 1}),
            r"^unknown key\(s\) stack\.landmark; known: \['robot'",
        ),
        (
            lambda: StackScenario.from_config({**PAPER.to_config(), "gian": 1}),
            r"^unknown key\(s\) stack\.gian; known: \['robot'",
        ),
        (
            lambda: evs.stack.sensor_from_dict({"model": "range", "fov": 1.0}, "sensors[1]"),
            r"^unknown key\(s\) sensors\[1\]\.fov for a range sensor; "
            r"known: \['model', 'landmark', 'mount', 'measurement', 'calibration'\]$",
        ),
        (
            lambda: evs.Scenario.from_dict({"gian": 1}),
            r"^unknown key\(s\) scenario\.gian; known: \[",
        ),
        (
            lambda: evs.Camera.from_dict({"pixel_nois": 1}),
            r"^unknown key\(s\) camera\.pixel_nois; known: \[",
        ),
        (
            lambda: samplers.from_config(
                "pose", {"sampler": "annulus", "radus": 1}, "initial_poses"
            ),
            r"^unknown key\(s\) initial_poses\.radus for sampler 'annulus'; known: \[",
        ),
        (lambda: sweep_config.parse({"sweeep": {}}), r"^unknown key\(s\) sweeep; known: \["),
    ]
    for build, match in cases:
        with pytest.raises(InvalidParameterError, match=match):
            build()


def test_both_batch_bindings_share_their_checks():
    # workers = 0, a misaligned buffer, and a cancelled token, alike for the 2×2 loop and a stack.
    sc2 = evs.Scenario(duration=0.05)
    poses2, poses_s = np.zeros((2, 3)), np.array([PAPER.initial_pose] * 2)
    calls = [
        lambda p, **kw: evs._core.batch_simulate(sc2._core_scenario, p, **kw),
        lambda p, **kw: evs._core.stack_batch_simulate(PAPER._core_scenario, p, **kw),
    ]
    for call, poses in zip(calls, (poses2, poses_s), strict=True):
        with pytest.raises(
            InvalidParameterError, match=r"^invalid workers = 0: must be >= 1 or None$"
        ):
            call(poses, workers=0)
        buf = np.zeros(poses.size * 8 + 1, np.uint8)[1:].view(np.float64).reshape(poses.shape)
        buf[:] = poses
        assert not buf.flags.aligned
        with pytest.raises(
            ShapeError, match=r"^initial_poses: got a misaligned array, expected an aligned array"
        ):
            call(buf)
        token = evs._core.CancelToken()
        token.cancel()
        with pytest.raises(evs.errors.CancelledError):
            call(poses, cancel=token)
        token = evs._core.CancelToken()
        assert (
            len(call(poses, workers=1, cancel=token)["status_code"]) == 2 and token.completed == 2
        )
