"""Bad input raises one small hierarchy, `evs.EvsError`, whose message names the bad value; no
input whatever makes the Rust core panic (`pyo3_runtime.PanicException`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import evs
from evs import InvalidParameterError, OutOfDomainError, ShapeError

NAN, INF = math.nan, math.inf


def test_hierarchy() -> None:
    for cls in (InvalidParameterError, ShapeError, OutOfDomainError):
        assert issubclass(cls, evs.EvsError) and issubclass(cls, ValueError)
    for cls in (evs.CancelledError, evs.CheckpointError):
        assert issubclass(cls, evs.EvsError)


def scenario(**kw: Any) -> Callable[[], object]:
    return lambda: evs.Scenario(**kw)


# (what is called, the class it must raise, a regex the message must contain)
BAD_INPUT: dict[str, tuple[Callable[[], object], type[evs.EvsError], str]] = {}


def case(name: str, call: Callable[[], object], cls: type[evs.EvsError], pattern: str) -> None:
    assert name not in BAD_INPUT
    BAD_INPUT[name] = (call, cls, pattern)


# Non-finite numbers, in every field that takes numbers.
for bad in (NAN, INF, -INF):
    b = repr(bad)
    case(f"target[0]={b}", scenario(target=(bad, 3.0)), InvalidParameterError, r"target.*(nan|inf)")
    case(f"target[1]={b}", scenario(target=(6.0, bad)), InvalidParameterError, r"target.*(nan|inf)")
    for k in range(3):
        pose = [0.0, 0.0, 0.0]
        pose[k] = bad
        case(
            f"initial_pose[{k}]={b}",
            scenario(initial_pose=pose),
            InvalidParameterError,
            r"initial_pose.*(nan|inf)",
        )
    case(
        f"desired[0]={b}",
        scenario(desired=(bad, 2.0)),
        InvalidParameterError,
        r"desired.*(nan|inf)",
    )
    case(
        f"desired[1]={b}",
        scenario(desired=(0.0, bad)),
        InvalidParameterError,
        r"desired.*(nan|inf)",
    )
    case(f"gain pair={b}", scenario(gain=(1.0, bad)), InvalidParameterError, r"gain.*(nan|inf)")
    case(
        f"gain matrix={b}",
        scenario(gain=((1.0, bad), (0.0, 1.0))),
        InvalidParameterError,
        r"gain.*(nan|inf)",
    )
    for field in ("focal_length", "dt", "duration", "tolerance", "min_range"):
        case(
            f"{field}={b}",
            scenario(**{field: bad}),
            InvalidParameterError,
            rf"{field}.*(NaN|nan|inf)",
        )
    case(
        f"Controller focal_length={b}",
        lambda bad=bad: evs.Controller(focal_length=bad),
        InvalidParameterError,
        r"focal_length.*(NaN|inf)",
    )
    case(
        f"Controller gain={b}",
        lambda bad=bad: evs.Controller(gain=(bad, 1.0)),
        InvalidParameterError,
        r"gain.*(nan|inf)",
    )
    case(
        f"Controller desired={b}",
        lambda bad=bad: evs.Controller(desired=(0.0, bad)),
        InvalidParameterError,
        r"desired.*(nan|inf)",
    )
    case(
        f"step s={b}",
        lambda bad=bad: evs.Controller().step((bad, 2.0)),
        InvalidParameterError,
        r"\bs\b.*(nan|inf)",
    )
    for fn in (
        "feature_map_inverse",
        "feature_jacobian",
        "interaction_matrix",
        "interaction_matrix_inverse",
    ):
        f = getattr(evs, fn)
        case(
            f"{fn} s={b}",
            lambda f=f, bad=bad: f((0.5, bad), 1.0),
            InvalidParameterError,
            r"\bs\b.*(nan|inf)",
        )
        case(
            f"{fn} focal_length={b}",
            lambda f=f, bad=bad: f((0.5, 3.0), bad),
            InvalidParameterError,
            r"focal_length.*(NaN|inf)",
        )
    case(
        f"feature_map p={b}",
        lambda bad=bad: evs.feature_map((1.0, bad), 1.0),
        InvalidParameterError,
        r"\bp\b.*(nan|inf)",
    )
    case(
        f"feature_map focal_length={b}",
        lambda bad=bad: evs.feature_map((1.0, 1.0), bad),
        InvalidParameterError,
        r"focal_length.*(NaN|inf)",
    )
    case(
        f"landmark_map pose={b}",
        lambda bad=bad: evs.landmark_map((0.0, 0.0, bad), (6.0, 3.0)),
        InvalidParameterError,
        r"pose.*(nan|inf)",
    )
    case(
        f"landmark_map target={b}",
        lambda bad=bad: evs.landmark_map((0.0, 0.0, 0.0), (bad, 3.0)),
        InvalidParameterError,
        r"target.*(nan|inf)",
    )
    case(
        f"landmark_jacobian p={b}",
        lambda bad=bad: evs.landmark_jacobian((bad, 1.0)),
        InvalidParameterError,
        r"\bp\b.*(nan|inf)",
    )

# Non-positive focal length.
for bad in (0.0, -0.0, -1.0, -1e-3):
    case(
        f"focal_length={bad!r}",
        scenario(focal_length=bad),
        InvalidParameterError,
        rf"focal_length = {bad:g}\b",
    )
    case(
        f"Controller focal_length={bad!r}",
        lambda bad=bad: evs.Controller(focal_length=bad),
        InvalidParameterError,
        r"focal_length",
    )
    for fn in (
        "feature_map",
        "feature_map_inverse",
        "feature_jacobian",
        "interaction_matrix",
        "interaction_matrix_inverse",
    ):
        f = getattr(evs, fn)
        case(
            f"{fn} focal_length={bad!r}",
            lambda f=f, bad=bad: f((1.0, 3.0), bad),
            InvalidParameterError,
            r"focal_length",
        )

# Gains that are not positive definite (xᵀKx ≤ 0 for some x ≠ 0).
NOT_PD = {
    "(1, -1)": (1.0, -1.0),
    "(0, 1)": (0.0, 1.0),
    "(-2, -3)": (-2.0, -3.0),
    "[[1,3],[3,1]]": ((1.0, 3.0), (3.0, 1.0)),  # symmetric, eigenvalues 4 and −2
    "[[0,1],[-1,0]]": ((0.0, 1.0), (-1.0, 0.0)),  # pure rotation: xᵀKx = 0
    "[[1,5],[0,1]]": ((1.0, 5.0), (0.0, 1.0)),  # eigenvalues 1, 1 but xᵀKx < 0 at x = (1, −1)
    "zero": ((0.0, 0.0), (0.0, 0.0)),
    "scalar -1": -1.0,
}
for label, gain in NOT_PD.items():
    case(f"gain {label}", scenario(gain=gain), InvalidParameterError, r"gain = .*positive definite")
    case(
        f"Controller gain {label}",
        lambda gain=gain: evs.Controller(gain=gain),
        InvalidParameterError,
        r"gain = .*positive definite",
    )

# δ* ≤ 0, dt ≤ 0, a duration shorter than one step, other domains.
for bad in (0.0, -2.0):
    case(
        f"delta*={bad}",
        scenario(desired=(0.0, bad)),
        InvalidParameterError,
        rf"delta\*\)? = {bad:g}",
    )
    case(
        f"Controller delta*={bad}",
        lambda bad=bad: evs.Controller(desired=(0.0, bad)),
        InvalidParameterError,
        rf"delta\*\)? = {bad:g}",
    )
    case(f"dt={bad}", scenario(dt=bad), InvalidParameterError, rf"dt = {bad:g}")
    case(
        f"step delta={bad}",
        lambda bad=bad: evs.Controller().step((0.0, bad)),
        InvalidParameterError,
        rf"delta\)? = {bad:g}",
    )
    for fn in (
        "feature_map_inverse",
        "feature_jacobian",
        "interaction_matrix",
        "interaction_matrix_inverse",
    ):
        f = getattr(evs, fn)
        case(
            f"{fn} delta={bad}",
            lambda f=f, bad=bad: f((0.5, bad), 1.0),
            InvalidParameterError,
            rf"delta\)? = {bad:g}",
        )
case(
    "duration < dt",
    scenario(dt=0.1, duration=0.05),
    InvalidParameterError,
    r"duration = 0\.05.*one step",
)
case("duration = 0", scenario(duration=0.0), InvalidParameterError, r"duration = 0\b")
case("duration < 0", scenario(duration=-1.0), InvalidParameterError, r"duration = -1\b")
case("tolerance = 0", scenario(tolerance=0.0), InvalidParameterError, r"tolerance = 0\b")
case("min_range < 0", scenario(min_range=-0.5), InvalidParameterError, r"min_range = -0\.5")
case("delta* <= min_range", scenario(min_range=2.0), InvalidParameterError, r"delta\*.*min_range")
case(
    "too many steps",
    scenario(dt=1e-6, duration=1e6),
    InvalidParameterError,
    r"duration = 1000000.*steps",
)

# Starts outside the domain of h: target behind the camera (x ≤ 0) or at the robot.
for label, kw in {
    "facing away": dict(initial_pose=(0.0, 0.0, math.pi)),
    "target 90 deg + to the left": dict(
        initial_pose=(0.0, 0.0, math.atan2(3, 6) + math.pi / 2 + 1e-9)
    ),
    "target exactly abeam (x = 0)": dict(target=(0.0, 3.0)),
    "target behind": dict(target=(-1.0, 0.5)),
}.items():
    case(f"start: {label}", scenario(**kw), OutOfDomainError, r"behind the camera.*initial_pose")
case(
    "start: at the target",
    scenario(initial_pose=(6.0, 3.0, 0.0)),
    OutOfDomainError,
    r"at the robot.*initial_pose = \[6\.0, 3\.0, 0\.0\]",
)
case(
    "start: within min_range",
    scenario(target=(0.4, 0.0), min_range=0.5, desired=(0.0, 1.0)),
    OutOfDomainError,
    r"range = 0\.4.*min_range = 0\.5",
)
case(
    "feature_map behind", lambda: evs.feature_map((-1.0, 2.0), 1.0), OutOfDomainError, r"x > 0.*-1"
)
case(
    "feature_map abeam",
    lambda: evs.feature_map((0.0, 2.0), 1.0),
    OutOfDomainError,
    r"x > 0.*\[0, 2\]",
)

# Wrong shapes.
case("target shape 3", scenario(target=(1.0, 2.0, 3.0)), ShapeError, r"target has shape \(3,\)")
case("target scalar", scenario(target=6.0), ShapeError, r"target has shape \(\)")
case(
    "initial_pose shape 2",
    scenario(initial_pose=(0.0, 0.0)),
    ShapeError,
    r"initial_pose has shape \(2,\)",
)
case(
    "initial_pose 2-D",
    scenario(initial_pose=((0.0, 0.0, 0.0),)),
    ShapeError,
    r"initial_pose has shape \(1, 3\)",
)
case("desired shape 1", scenario(desired=(2.0,)), ShapeError, r"desired has shape \(1,\)")
case("gain shape 3", scenario(gain=(1.0, 2.0, 3.0)), ShapeError, r"gain has shape \(3,\)")
case(
    "gain shape 2x3",
    scenario(gain=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))),
    ShapeError,
    r"gain has shape \(2, 3\)",
)
case(
    "gain shape 3x3", lambda: evs.Controller(gain=np.eye(3)), ShapeError, r"gain has shape \(3, 3\)"
)
case("gain ragged", scenario(gain=((1.0, 2.0), (3.0,))), InvalidParameterError, r"gain = ")
case(
    "step s shape 3",
    lambda: evs.Controller().step((0.0, 2.0, 1.0)),
    ShapeError,
    r"\bs has shape \(3,\)",
)
case(
    "feature_map p shape 2x2",
    lambda: evs.feature_map(np.eye(2), 1.0),
    ShapeError,
    r"\bp has shape \(2, 2\)",
)
case(
    "feature_jacobian s shape 1",
    lambda: evs.feature_jacobian((1.0,), 1.0),
    ShapeError,
    r"\bs has shape \(1,\)",
)
case(
    "interaction_matrix s empty",
    lambda: evs.interaction_matrix((), 1.0),
    ShapeError,
    r"\bs has shape \(0,\)",
)
case(
    "landmark_map pose shape 2",
    lambda: evs.landmark_map((0.0, 0.0), (6.0, 3.0)),
    ShapeError,
    r"pose has shape \(2,\)",
)
case(
    "landmark_map target shape 3",
    lambda: evs.landmark_map((0.0, 0.0, 0.0), (6.0, 3.0, 1.0)),
    ShapeError,
    r"target has shape \(3,\)",
)
case(
    "landmark_jacobian p shape 3",
    lambda: evs.landmark_jacobian((1.0, 2.0, 3.0)),
    ShapeError,
    r"\bp has shape \(3,\)",
)

# Wrong types.
for field in ("focal_length", "dt", "duration", "tolerance", "min_range"):
    case(
        f"{field} string",
        scenario(**{field: "1"}),
        InvalidParameterError,
        rf"{field} = '1'.*real number",
    )
    case(f"{field} None", scenario(**{field: None}), InvalidParameterError, rf"{field} = None")
    case(f"{field} bool", scenario(**{field: True}), InvalidParameterError, rf"{field} = True")
case("target strings", scenario(target=("a", "b")), InvalidParameterError, r"target = \('a', 'b'\)")
case("target string", scenario(target="6,3"), InvalidParameterError, r"target = '6,3'")
case("target complex", scenario(target=(1j, 2.0)), InvalidParameterError, r"target = \(1j, 2\.0\)")
case(
    "initial_pose dict",
    scenario(initial_pose={"x": 0}),
    InvalidParameterError,
    r"initial_pose = \{'x': 0\}",
)
case("desired None", scenario(desired=None), ShapeError, r"desired has shape \(\)")
case("gain string", scenario(gain="identity"), InvalidParameterError, r"gain = 'identity'")
case("gain None", scenario(gain=None), InvalidParameterError, r"gain = None")
case(
    "Controller focal_length string",
    lambda: evs.Controller(focal_length="1"),
    InvalidParameterError,
    r"focal_length = '1'",
)
case("step string", lambda: evs.Controller().step("0, 2"), InvalidParameterError, r"\bs = '0, 2'")
case(
    "feature_map p strings",
    lambda: evs.feature_map(("1", "x"), 1.0),
    InvalidParameterError,
    r"\bp = \('1', 'x'\)",
)
case(
    "feature_map focal_length string",
    lambda: evs.feature_map((1.0, 1.0), "1"),
    InvalidParameterError,
    r"focal_length = '1'",
)
case(
    "interaction_matrix s None",
    lambda: evs.interaction_matrix(None, 1.0),
    ShapeError,
    r"\bs has shape \(\)",
)
case(
    "landmark_map pose string",
    lambda: evs.landmark_map("origin", (6.0, 3.0)),
    InvalidParameterError,
    r"pose = 'origin'",
)
case(
    "simulate not a scenario",
    lambda: evs.simulate({"target": (6, 3)}),
    InvalidParameterError,
    r"scenario = \{'target'",
)
case(
    "simulate core scenario",
    lambda: evs.simulate(evs.Scenario()._core_scenario),
    InvalidParameterError,
    r"scenario = ",
)
for bad in (0, -1, 1.5, "2", True, None):
    case(
        f"simulate every={bad!r}",
        lambda bad=bad: evs.simulate(evs.Scenario(duration=1.0), every=bad),
        InvalidParameterError,
        rf"every = {bad!r}",
    )
case(
    "from_dict unknown key",
    lambda: evs.Scenario.from_dict({"gian": (1, 1)}),
    InvalidParameterError,
    r"unknown key\(s\) scenario\.gian; known: \[.*'gain'",
)
case(
    "replace bad value",
    lambda: evs.Scenario().replace(dt=-1.0),
    InvalidParameterError,
    r"dt = -1\b",
)


@pytest.mark.parametrize("name", list(BAD_INPUT))
def test_bad_input_raises_a_named_evs_error(name: str) -> None:
    call, cls, pattern = BAD_INPUT[name]
    with pytest.raises(cls, match=pattern) as info:
        call()
    assert isinstance(info.value, evs.EvsError)
    assert isinstance(info.value, ValueError)


def test_the_good_neighbours_of_the_bad_cases_are_accepted() -> None:
    # Controls: the smallest changes that make each bad case valid do not raise.
    evs.Scenario(gain=((1.0, 5.0), (-5.0, 1.0)))  # the skew part does not affect definiteness
    evs.Scenario(gain=((1.0, 1.9), (0.0, 1.0)))  # xᵀKx = x₁² + 1.9 x₁x₂ + x₂² > 0
    evs.Scenario(gain=2.0)
    evs.Scenario(dt=0.1, duration=0.1)
    evs.Scenario(initial_pose=(0.0, 0.0, math.atan2(3, 6) + math.pi / 2 - 1e-6))
    evs.Scenario(target=(0.6, 0.0), min_range=0.5, desired=(0.0, 1.0))
    evs.Scenario(
        focal_length=1e-100
    )  # (at 1e-300, λ² underflows and the start is refused: u overflows)
    evs.Scenario(desired=(-1e3, 1e-3))
    evs.Scenario(
        target=np.array([6, 3]),
        initial_pose=np.zeros(3, dtype=np.float32),
        dt=np.float32(0.01),
        duration=np.int64(1),
    )
    assert evs.simulate(evs.Scenario(duration=1.0), every=np.int64(3)).t[1] == pytest.approx(0.03)
    assert evs.feature_map(np.array([1, 1]), 2).tolist() == [2.0, math.sqrt(2.0)]


# -- random junk --------------------------------------------------------------------------------

junk_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(
        [0.0, -0.0, 5e-324, -5e-324, 1e-300, 1e300, -1e300, 1.7976931348623157e308, NAN, INF, -INF]
    ),
    st.floats(-1e3, 1e3),
)
junk_pairs = st.tuples(junk_floats, junk_floats)


def mostly(
    plausible: st.SearchStrategy[float], junk: st.SearchStrategy[Any] = junk_floats
) -> st.SearchStrategy[Any]:
    """A field value: plausible three times in four, junk otherwise."""
    return st.one_of(plausible, plausible, plausible, junk)


coordinate = st.floats(-20.0, 20.0)
junk_scenario_fields = st.fixed_dictionaries(
    {},
    optional={
        # Mostly ahead of a robot near the origin facing +x, so that most starts are valid.
        "target": st.tuples(mostly(st.floats(0.0, 20.0)), mostly(coordinate)),
        "initial_pose": st.tuples(
            mostly(st.floats(-2.0, 2.0)), mostly(st.floats(-2.0, 2.0)), mostly(st.floats(-1.0, 1.0))
        ),
        "focal_length": mostly(st.floats(1e-3, 10.0)),
        "desired": st.tuples(mostly(st.floats(-3.0, 3.0)), mostly(st.floats(0.05, 10.0))),
        "gain": st.one_of(
            st.tuples(mostly(st.floats(1e-3, 20.0)), mostly(st.floats(1e-3, 20.0))),
            st.tuples(
                st.tuples(mostly(st.floats(1.0, 5.0)), mostly(st.floats(-1.0, 1.0))),
                st.tuples(mostly(st.floats(-1.0, 1.0)), mostly(st.floats(1.0, 5.0))),
            ),
            junk_floats,
        ),
        "dt": mostly(st.floats(1e-3, 0.5)),
        "duration": mostly(st.floats(0.5, 50.0)),
        "tolerance": mostly(st.floats(1e-9, 1.0)),
        "min_range": mostly(st.floats(0.0, 3.0)),
    },
)

#: Simulations beyond this many steps are only constructed, not run (time, and memory: the
#: history takes 88 bytes a step).
MAX_SIMULATED_STEPS = 50_000


def check_array(out: object, shape: tuple[int, ...]) -> None:
    assert isinstance(out, np.ndarray) and out.shape == shape and out.dtype == np.float64


@settings(deadline=None, max_examples=400)
@given(junk_scenario_fields)
def test_junk_scenarios_raise_evs_errors_or_simulate_cleanly(fields: dict[str, Any]) -> None:
    try:
        sc = evs.Scenario(**fields)
    except evs.EvsError:
        return
    if sc.steps > MAX_SIMULATED_STEPS:
        return
    tr = evs.simulate(sc, every=1 + sc.steps // 1000)
    assert tr.status in evs.STATUSES
    for name, cols in (("pose", 3), ("s", 2), ("u", 2), ("landmark", 2)):
        arr = getattr(tr, name)
        assert arr.shape == (len(tr), cols) and np.all(np.isfinite(arr)), name
    assert np.all(np.isfinite(tr.t)) and np.all(np.diff(tr.t) > 0)
    assert np.all(tr.landmark[:, 0] > 0.0)


MAP_CALLS: dict[str, Callable[[float, float, float], Any]] = {
    "feature_map": lambda a, b, c: evs.feature_map((a, b), c),
    "feature_map_inverse": lambda a, b, c: evs.feature_map_inverse((a, b), c),
    "feature_jacobian": lambda a, b, c: evs.feature_jacobian((a, b), c),
    "interaction_matrix": lambda a, b, c: evs.interaction_matrix((a, b), c),
    "interaction_matrix_inverse": lambda a, b, c: evs.interaction_matrix_inverse((a, b), c),
    "landmark_map": lambda a, b, c: evs.landmark_map((a, b, c), (b, a)),
    "landmark_jacobian": lambda a, b, c: evs.landmark_jacobian((a, b)),
    "Controller.step": lambda a, b, c: evs.Controller(
        focal_length=c, gain=(a, b), desired=(b, c)
    ).step((a, c)),
}


@settings(deadline=None, max_examples=100)
@given(st.sampled_from(list(MAP_CALLS)), junk_floats, junk_floats, junk_floats)
def test_junk_map_inputs_raise_evs_errors_or_return_arrays(
    name: str, a: float, b: float, c: float
) -> None:
    # Any exception other than an EvsError (a PanicException, a TypeError...) fails the test.
    try:
        out = MAP_CALLS[name](a, b, c)
    except evs.EvsError:
        return
    assert isinstance(out, np.ndarray) and out.dtype == np.float64 and out.ndim in (1, 2)


@settings(deadline=None, max_examples=300)
@given(st.sampled_from(list(MAP_CALLS)), junk_floats, junk_floats, junk_floats)
@example("feature_map", 1e-320, 1e308, 1.0)  # γ = λy/x overflows
def test_junk_map_inputs_raise_evs_errors_or_return_finite_arrays(
    name: str, a: float, b: float, c: float
) -> None:
    try:
        out = MAP_CALLS[name](a, b, c)
    except evs.EvsError:
        return
    assert np.all(np.isfinite(out)), (name, a, b, c, out)


@pytest.mark.parametrize(
    "fields",
    [
        dict(target=(1e308, 1e308), initial_pose=(-1e308, -1e308, 0.5)),  # ℓ(g) overflows
        dict(target=(5e-324, 1e-7)),  # x > 0 but γ = λy/x overflows
    ],
    ids=["landmark-overflow", "bearing-overflow"],
)
def test_starts_where_the_law_overflows_are_refused(fields: dict[str, Any]) -> None:
    # A start whose features or control are not finite would simulate zero samples; the
    # scenario refuses it instead, naming the start.
    with pytest.raises(OutOfDomainError, match=r"overflow.*initial_pose"):
        evs.Scenario(**fields)


def test_every_scenario_that_validates_has_its_first_sample() -> None:
    tr = evs.simulate(evs.Scenario(target=(1e-3, 1e-7), min_range=0.0))
    assert len(tr) >= 1


def test_a_history_too_long_to_hold_is_refused_before_any_work() -> None:
    sc = evs.Scenario(duration=1e7, dt=0.01)  # 1e9 steps: fine for a sweep, not for a history
    with pytest.raises(InvalidParameterError, match="every"):
        evs.simulate(sc)
    assert len(evs.simulate(sc.replace(duration=1.0), every=1)) == 101


@pytest.mark.parametrize("k", [1e-300, 1e200, 1.7976931348623157e308])
def test_definiteness_does_not_depend_on_magnitude(k: float) -> None:
    # Sylvester's criterion must not overflow or underflow: k·I and k·[[1, ½], [−½, 1]] are
    # positive definite for every k > 0, diag(k, −k) for none.
    evs.Controller(gain=(k, k))  # (a Scenario would also check that u is finite at the start)
    evs.Controller(gain=((k, 0.5 * k), (-0.5 * k, k)))
    with pytest.raises(InvalidParameterError, match="positive definite"):
        evs.Scenario(gain=(k, -k))


def test_huge_every_is_not_an_overflow_error() -> None:
    # `every` beyond the number of steps keeps the first and the last sample.
    tr = evs.simulate(evs.Scenario(duration=1.0), every=2**70)
    assert tr.t.tolist() == [0.0, pytest.approx(1.0)]
