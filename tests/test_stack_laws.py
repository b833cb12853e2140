"""The law as one choice on a stack (docs/stacks.md, "Laws"): where J is evaluated, the
adaptive gain and the barrier, at the Python boundary. The derivations are tested in the core
(rust/evs-core/src/stack/law/tests.rs, barrier/tests.rs); here: the same behaviour through
evs.simulate, evs.sweep, TOML and pickling, and the errors."""

from __future__ import annotations

import math
import pickle
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm as scipy_expm

import evs
from evs import AdaptiveGain, Bearing, ImagePoint, Range, Robot, Stack, StackScenario
from evs.trajectory import _from_stack

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

GOAL = (0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
START = (-0.5, 0.4, 0.3, 0.1, -0.2, 0.3)
GOAL3 = (1.0, 0.2, -0.1, 0.05, -0.1, 0.1)
START3 = (0.7, 0.4, 0.1, -0.1, 0.05, 0.2)


def four_points(fov: float | None = None) -> Stack:
    return Stack(
        Robot.free_flyer(),
        landmarks=[(2.0, 0.5, 0.3), (3.0, -0.5, 0.3), (2.5, 0.0, -0.4), (2.2, -0.3, 0.5)],
        sensors=[ImagePoint(i, fov=fov) for i in range(4)],
    )


def three_points() -> Stack:
    """Three image points: J is 6 × 6."""
    return Stack(
        Robot.free_flyer(),
        landmarks=[(5.0, 0.5, 0.3), (5.5, -0.6, 0.2), (4.8, 0.1, -0.7)],
        sensors=[ImagePoint(i) for i in range(3)],
    )


def test_three_interactions_take_three_paths_to_the_goal() -> None:
    base = StackScenario(four_points(), START, desired_pose=GOAL, duration=12.0, tolerance=1e-4)
    trs = {at: evs.simulate(base.replace(interaction=at)) for at in evs.INTERACTIONS}
    for at, tr in trs.items():
        assert tr.status == "converged", at
        np.testing.assert_allclose(tr.final_pose, GOAL, atol=1e-3)
    assert np.abs(trs["current"].pose[100] - trs["desired"].pose[100]).max() > 1e-2
    assert np.abs(trs["mean"].pose[100] - trs["desired"].pose[100]).max() > 1e-2
    # The default is the paper's law, bit for bit.
    np.testing.assert_array_equal(evs.simulate(base).s, trs["current"].s)


def test_only_current_decays_exactly_exponentially_on_a_square_j() -> None:
    sc = StackScenario(three_points(), START3, desired_pose=GOAL3, gain=1.5, duration=6.0)
    for at, exact in (("current", True), ("desired", False), ("mean", False)):
        tr = evs.simulate(sc.replace(interaction=at))
        dev = np.abs(tr.error - np.exp(-1.5 * tr.t)[:, None] * tr.error[0]).max()
        assert (dev < 1e-8 * np.abs(tr.error[0]).max()) == exact, (at, dev)


def test_goal_interactions_need_the_goal_pose() -> None:
    st = four_points()
    s_star = st.measure(GOAL)
    with pytest.raises(evs.InvalidParameterError, match=r'desired_pose.*interaction = "desired"'):
        StackScenario(st, START, desired=s_star, interaction="desired")
    with pytest.raises(evs.InvalidParameterError, match="invalid interaction = goal"):
        StackScenario(st, START, desired_pose=GOAL, interaction="goal")
    with pytest.raises(evs.InvalidParameterError, match="invalid interaction = 3"):
        StackScenario(st, START, desired_pose=GOAL, interaction=3)  # type: ignore[arg-type]


def test_adaptive_gain_is_validated_by_the_core() -> None:
    g = AdaptiveGain(lambda_0=4, lambda_inf=0.4, slope_0=30)
    assert g(0.0) == 4.0 and g(1e3) == pytest.approx(0.4, abs=1e-15)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-30.0, abs=1e-4)
    for args, name in (
        ((0.3, 0.4, 1.0), "gain.lambda_0 = 0.3"),
        ((1.0, 0.0, 1.0), "gain.lambda_inf = 0.0"),
        ((1.0, 0.5, -2.0), "gain.slope_0 = -2.0"),
    ):
        with pytest.raises(evs.InvalidParameterError, match=name):
            AdaptiveGain(*args)
    with pytest.raises(evs.InvalidParameterError, match=r"gain.slope_0"):
        AdaptiveGain(1.0, 0.5, "fast")  # type: ignore[arg-type]
    assert pickle.loads(pickle.dumps(g)) == g


def test_adaptive_gain_error_norm_follows_its_scalar_ode() -> None:
    g = AdaptiveGain(4.0, 0.4, 30.0)
    sc = StackScenario(three_points(), START3, desired_pose=GOAL3, gain=g, duration=6.0)
    tr = evs.simulate(sc)
    e = tr.error_norm
    ode = solve_ivp(
        lambda t, x: -g(x[0]) * x, (0.0, tr.t[-1]), [e[0]], t_eval=tr.t, rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(e, ode.y[0], atol=1e-8 * e[0])
    np.testing.assert_array_equal(sc.gain_matrix, 4.0 * np.eye(6))


def test_adaptive_gain_sweeps_with_the_scenario_gain_only() -> None:
    sc = StackScenario(
        three_points(), START3, desired_pose=GOAL3, gain=AdaptiveGain(2.0, 0.5, 4.0), duration=4.0
    )
    poses = np.array([START3, (0.9, 0.1, 0.0, 0.0, 0.0, 0.1)])
    res = evs.sweep(sc, initial_poses=poses, progress=False)
    assert np.isnan(res.columns["gain"]).all()
    for i in range(2):
        tr = evs.simulate(sc.replace(initial_pose=poses[i]))
        np.testing.assert_array_equal(res.columns["final_features"][i], tr.final_features)
    with pytest.raises(evs.InvalidParameterError, match=r"adaptive.*fixed per sweep"):
        evs.sweep(sc, initial_poses=poses, gains=np.array([1.0, 2.0]), progress=False)


def test_laws_round_trip_through_dicts_toml_and_pickles() -> None:
    sc = StackScenario(
        four_points(fov=1.2),
        START,
        desired_pose=GOAL,
        gain=AdaptiveGain(3.0, 0.5, 10.0),
        interaction="mean",
        law="barrier",
        barrier=evs.Barrier(min_range=0.3),
        barrier_rate=2.0,
    )
    assert StackScenario.from_dict(sc.to_dict()) == sc
    assert pickle.loads(pickle.dumps(sc)) == sc
    text = sc.to_toml()
    table = tomllib.loads(text)["stack"]
    assert table["gain"] == {"lambda_0": 3.0, "lambda_inf": 0.5, "slope_0": 10.0}
    assert StackScenario.from_config(table) == sc
    # Unchanged options stay out of the dict (and of checkpoint keys).
    plain = StackScenario(four_points(), START, desired_pose=GOAL)
    assert not {"interaction", "law", "barrier", "barrier_rate"} & set(plain.to_dict())
    with pytest.raises(evs.InvalidParameterError, match=r"gain.lambda_inf"):
        StackScenario.from_config({**plain.to_config(), "gain": {"lambda_0": 1.0, "slope_0": 1.0}})


def paper_stack(fov: float | None) -> Stack:
    return Stack(Robot.unicycle(), [(6.0, 3.0)], [Bearing(0, fov=fov), Range(0)])


def test_barrier_keeps_the_view_where_the_proportional_law_loses_it() -> None:
    sc = StackScenario(
        paper_stack(1.2), (0.0, 0.0, 0.0), desired=(0.0, 2.0), gain=((2.0, 2.5), (0.0, 1.0)),
        min_range=0.5, tolerance=0.02,
    )  # fmt: skip
    assert evs.simulate(sc).status == "target_lost"
    safe = sc.replace(law="barrier")
    tr = evs.simulate(safe)
    assert tr.status == "converged"
    h = np.array([safe.barrier_values(p) for p in tr.pose])
    assert h.shape == (len(tr.t), 2) and h.min() > 0.0
    assert np.abs(tr.s[:, 0]).max() < math.tan(0.6)
    assert sc.barrier_values(sc.initial_pose) is None
    # A sweep runs the same law, row for row.
    poses = np.array([(0.0, 0.0, 0.0), (0.5, -0.5, 0.3), (1.0, 0.5, 0.6)])
    res = evs.sweep(safe, initial_poses=poses, progress=False)
    for i in range(3):
        one = evs.simulate(safe.replace(initial_pose=poses[i]))
        assert res.status[i] == one.status
        np.testing.assert_array_equal(res.columns["final_pose"][i], one.final_pose)


def test_barrier_runs_in_the_real_loop() -> None:
    # The case above with a digital controller (every 2 steps) and a noisy, rounded camera:
    # the real loop applies the barrier at its estimates, so it keeps the view the
    # proportional law loses; a sweep is the same seeded loop, row for row.
    sc = StackScenario(
        Stack(
            Robot.unicycle(), [(6.0, 3.0)],
            [Bearing(0, fov=1.2, measurement=evs.Camera(pixel_noise=0.5, quantize=True)), Range(0)],
        ),
        (0.0, 0.0, 0.0), desired=(0.0, 2.0), gain=((2.0, 2.5), (0.0, 1.0)), min_range=0.5,
        tolerance=0.02, timing=evs.Timing(control_period=0.02),
    )  # fmt: skip
    assert sc.is_realistic
    assert evs.simulate(sc, seed=4).status == "target_lost"
    safe = sc.replace(law="barrier")
    tr = evs.simulate(safe, seed=4)
    assert tr.status == "converged"
    assert np.abs(tr.s[:, 0]).max() < math.tan(0.6)
    poses = np.array([(0.0, 0.0, 0.0), (0.5, -0.5, 0.3)])
    res = evs.sweep(safe, initial_poses=poses, seed=4, progress=False)
    for i in range(2):
        one = evs.simulate(safe.replace(initial_pose=poses[i]), seed=4, index=i)
        assert res.status[i] == one.status
        np.testing.assert_array_equal(res.columns["final_pose"][i], one.final_pose)


def test_barrier_keeps_the_four_point_flyer_in_view() -> None:
    st = Stack(
        Robot.free_flyer(),
        landmarks=[(2.0, 0.3, 0.3), (2.0, -0.3, 0.3), (2.0, -0.3, -0.3), (2.0, 0.3, -0.3)],
        sensors=[ImagePoint(i, fov=0.85) for i in range(4)],
    )
    sc = StackScenario(
        st, (0.5, 0, 0, 2.0, 0, 0), desired_pose=GOAL, interaction="desired", duration=15.0,
        tolerance=0.02, min_range=0.3,
    )  # fmt: skip
    assert evs.simulate(sc).status == "target_lost"
    safe = sc.replace(law="barrier", barrier_rate=2.0)
    tr = evs.simulate(safe)
    assert tr.status == "converged"
    h = np.array([safe.barrier_values(p) for p in tr.pose])
    assert h.shape[1] == 12 and h.min() > 0.0


def test_bad_barriers_are_refused_naming_the_value() -> None:
    sc = StackScenario(paper_stack(1.2), (0.0, 0.0, 0.0), desired=(0.0, 2.0))
    with pytest.raises(evs.InvalidParameterError, match=r"barrier.rate = 0.0"):
        sc.replace(law="barrier", barrier_rate=0.0)
    with pytest.raises(evs.InvalidParameterError, match="invalid law = lqr"):
        sc.replace(law="lqr")
    # The baseline takes its interaction from its own settings, not the scenario's.
    with pytest.raises(evs.InvalidParameterError, match=r'interaction = "?desired'):
        sc.replace(law="ibvs", interaction="desired", desired=None, desired_pose=(4.0, 3.0, 0.0))
    with pytest.raises(evs.OutOfDomainError, match="outside the barrier's bound"):
        sc.replace(law="barrier", barrier=evs.Barrier(fov=0.5), desired=(0.3, 2.0))
    with pytest.raises(evs.OutOfDomainError, match="not beyond the barrier's min_range"):
        sc.replace(law="barrier", barrier=evs.Barrier(min_range=2.5))
    with pytest.raises(evs.OutOfDomainError, match="outside the barrier's safe set"):
        sc.replace(law="barrier", barrier=evs.Barrier(min_range=1.5), initial_pose=(5, 2.5, 0.46))
    with pytest.raises(evs.InvalidParameterError, match=r"must be an evs.Barrier"):
        sc.replace(law="barrier", barrier=1.0)


# -- the 2×2 Scenario runs the new options as its stack --

TWO = evs.Scenario(
    target=(5.0, -2.0),
    initial_pose=(0.0, 1.0, 0.3),
    focal_length=1.3,
    desired=(0.2, 1.5),
    gain=((1.2, 0.4), (-0.3, 0.8)),
    duration=12.0,
)


def test_the_2x2_scenario_is_its_stack_to_round_off() -> None:
    a, b = evs.simulate(TWO), evs.simulate(TWO.as_stack())
    assert not TWO.runs_as_stack and a.status == b.status == "converged"
    for x, y in ((a.t, b.t), (a.pose, b.pose), (a.s, b.s), (a.u, b.u)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
    assert abs(a.convergence_time - b.convergence_time) < 1e-9
    # The 2×2 Trajectory a stack run is turned into (what a scenario that runs as its stack
    # returns) has the 2×2 engine's outcome fields.
    c = _from_stack(TWO, b)
    for name in ("landmark", "peak_input", "target_path"):
        np.testing.assert_allclose(getattr(c, name), getattr(a, name), rtol=0, atol=1e-9)
    for name in ("path_length", "min_range", "max_abs_bearing", "convergence_time", "samples"):
        assert getattr(c, name) == pytest.approx(getattr(a, name), abs=1e-9), name


def j2(s: np.ndarray) -> np.ndarray:
    return evs.interaction_matrix(s, TWO.focal_length)


@pytest.mark.parametrize("at", ["desired", "mean"])
def test_goal_interactions_on_the_2x2_scenario_follow_the_closed_form_j(at: str) -> None:
    sc = TWO.replace(interaction=at)
    assert sc.runs_as_stack
    tr = evs.simulate(sc)
    assert isinstance(tr, evs.Trajectory) and tr.status == "converged"
    # u = Ĵ⁻¹ K (s* − s) with the closed-form J of eq. 14 at s* (and s): the stack's J* from
    # its goal pose is the same matrix.
    s_star = np.asarray(TWO.desired)
    for s, u in zip(tr.s[::50], tr.u[::50], strict=True):
        jhat = j2(s_star) if at == "desired" else 0.5 * (j2(s) + j2(s_star))
        expected = np.linalg.solve(jhat, TWO.gain_matrix @ (s_star - s))
        np.testing.assert_allclose(u, expected, rtol=1e-10, atol=1e-12)
    # The landmark history is the target in the body frame.
    np.testing.assert_allclose(np.hypot(*tr.landmark.T), tr.s[:, 1], rtol=1e-12)
    res = evs.sweep(sc, initial_poses=np.array([TWO.initial_pose]), progress=False)
    np.testing.assert_array_equal(res.columns["final_features"][0], tr.final_features)


def test_adaptive_gain_on_the_2x2_scenario() -> None:
    g = AdaptiveGain(3.0, 0.5, 6.0)
    sc = TWO.replace(gain=g)
    tr = evs.simulate(sc)
    e = np.linalg.norm(tr.error, axis=1)
    ode = solve_ivp(
        lambda t, x: -g(x[0]) * x, (0.0, tr.t[-1]), [e[0]], t_eval=tr.t, rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(e, ode.y[0], atol=1e-8 * e[0])
    assert evs.Scenario.from_dict(sc.to_dict()) == sc
    assert sc.to_dict()["gain"] == {"lambda_0": 3.0, "lambda_inf": 0.5, "slope_0": 6.0}
    assert "interaction" not in TWO.to_dict() and pickle.loads(pickle.dumps(sc)) == sc


def test_the_2x2_options_refuse_what_their_stack_cannot_run() -> None:
    # The real loop runs on the stack too; the baseline keeps its own interaction, and a
    # camera offset has no stack counterpart.
    assert TWO.replace(interaction="desired", camera=evs.Camera()).runs_as_stack
    with pytest.raises(evs.InvalidParameterError, match=r'interaction = "?desired'):
        TWO.replace(interaction="desired", law="ibvs")
    with pytest.raises(evs.InvalidParameterError, match=r"camera\.offset"):
        TWO.replace(interaction="desired", camera=evs.Camera(offset=(0.05, 0.0)))
    with pytest.raises(evs.InvalidParameterError, match="invalid interaction = goal"):
        TWO.replace(interaction="goal")


SAFE = evs.Scenario(
    law="barrier",
    barrier=evs.Barrier(fov=math.radians(70), min_range=0.4),
    gain=((2.0, 2.5), (0.0, 1.0)),
    min_range=0.4,
)


def test_the_2x2_barrier_is_its_stack_under_the_map_to_round_off() -> None:
    st = SAFE.as_stack()
    assert not SAFE.runs_as_stack
    assert st.law == "barrier" and st.barrier == evs.Barrier(math.radians(70), 0.4, "map")
    a, b = evs.simulate(SAFE), evs.simulate(st)
    assert a.status == b.status == "converged"
    for x, y in ((a.t, b.t), (a.pose, b.pose), (a.s, b.s), (a.u, b.u)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
    # The map law's guarantee on the stack: ψ(s) − ψ(s*) decays as exp(−K t) (to RK4's error
    # at dt = 0.01 for this non-normal K, about 1e-6 of ψ's O(1) start).
    law = SAFE.barrier_law
    assert law is not None
    w = np.array([law.psi_error(s) for s in b.s])
    expected = np.array([scipy_expm(-SAFE.gain_matrix * t) @ w[0] for t in b.t])
    np.testing.assert_allclose(w, expected, atol=5e-6)


def test_the_cbf_barrier_on_the_2x2_scenario_runs_as_its_stack() -> None:
    cbf = SAFE.replace(barrier=evs.Barrier(fov=math.radians(70), min_range=0.4, method="cbf"))
    assert cbf.runs_as_stack and cbf.as_stack().barrier.method == "cbf"
    a, c = evs.simulate(SAFE), evs.simulate(cbf)
    assert isinstance(c, evs.Trajectory) and c.status == "converged"
    assert np.abs(c.s[:, 0]).max() < math.tan(math.radians(35)) and c.min_range > 0.4
    # Another law on the same set: it is the proportional law where nothing binds, so its
    # path differs from the map law's, which bends every path.
    n = min(len(a.t), len(c.t))
    assert np.abs(a.pose[:n] - c.pose[:n]).max() > 1e-3
    assert "method" not in SAFE.to_dict()["barrier"]
    assert evs.Scenario.from_dict(cbf.to_dict()) == cbf


def test_the_map_barrier_takes_only_what_keeps_its_guarantee() -> None:
    # ṡ = J u = ṡ* is its guarantee: a goal interaction or damping is refused, naming it; a
    # 2×2 Scenario with a goal interaction takes the barrier functions instead.
    with pytest.raises(evs.InvalidParameterError, match=r"invalid interaction = .*desired"):
        SAFE.replace(interaction="desired", barrier=evs.Barrier(math.radians(70), 0.4, "map"))
    with pytest.raises(evs.InvalidParameterError, match=r"invalid inversion = .*dls"):
        SAFE.as_stack().replace(inversion="dls")
    routed = SAFE.replace(interaction="desired")
    assert routed.runs_as_stack and routed.as_stack().barrier.method == "cbf"
    assert routed.barrier_law is None and SAFE.barrier_law is not None
    tr = evs.simulate(routed)
    assert tr.status == "converged" and np.abs(tr.s[:, 0]).max() < math.tan(math.radians(35))
    # A range below δ_min under the map is named by its feature.
    st = StackScenario(
        Stack(Robot.unicycle(), [(6.0, 3.0), (6.0, -3.0)], [Bearing(0), Range(1)]),
        (0.0, 0.0, 0.0), desired=(0.0, 2.0), law="barrier",
        barrier=evs.Barrier(min_range=0.5, method="map"),
    )  # fmt: skip
    with pytest.raises(evs.OutOfDomainError, match=r"range feature 1 is within barrier.min_range"):
        evs.simulate(st.replace(initial_pose=(5.9, -3.0, 0.0)))


def test_barrier_methods_are_the_cores() -> None:
    with pytest.raises(evs.InvalidParameterError, match=r"^invalid barrier.method = .*qp"):
        evs.Barrier(method="qp")
    with pytest.raises(evs.InvalidParameterError, match="needs a square J"):
        StackScenario(
            four_points(fov=0.9), START, desired_pose=GOAL, law="barrier",
            barrier=evs.Barrier(method="map"),
        )  # fmt: skip
    # On a square J the map law runs the stack's sweeps as its simulate, row for row.
    sc = SAFE.as_stack()
    poses = np.array([(0.0, 0.0, 0.0), (0.5, -0.5, 0.3)])
    res = evs.sweep(sc, initial_poses=poses, progress=False)
    for i in range(2):
        one = evs.simulate(sc.replace(initial_pose=poses[i]))
        assert res.status[i] == one.status
        np.testing.assert_array_equal(res.columns["final_pose"][i], one.final_pose)


def test_laws_in_sweep_configs() -> None:
    import tomllib

    from evs import sweep_config

    doc = tomllib.loads(
        """
[stack]
robot = "unicycle"
landmarks = [[6.0, 3.0]]
initial_pose = [0.0, 0.0, 0.0]
desired = [0.0, 2.0]
gain = [[2.0, 2.5], [0.0, 1.0]]
law = "barrier"
barrier = { min_range = 0.5 }
barrier_rate = 2.0
[[stack.sensors]]
model = "bearing"
fov = 1.2
[[stack.sensors]]
model = "range"

[sweep]
n = 3
"""
    )
    sc = sweep_config.parse(doc).scenario
    assert isinstance(sc, StackScenario) and sc.law == "barrier" and sc.barrier_rate == 2.0
    assert sc.barrier == evs.Barrier(min_range=0.5)
    assert evs.simulate(sc).status == "converged"
    two = tomllib.loads(
        """
[scenario]
interaction = "mean"
gain = { lambda_0 = 2.0, lambda_inf = 0.5, slope_0 = 3.0 }
"""
    )
    sc2 = sweep_config.parse(two).scenario
    assert sc2 == evs.Scenario(interaction="mean", gain=AdaptiveGain(2.0, 0.5, 3.0))
    bad = {"scenario": {"gain": {"lambda_0": 2.0, "lambda_inf": 0.5, "slope": 3.0}}}
    with pytest.raises(evs.InvalidParameterError, match=r"gain\.slope"):
        sweep_config.parse(bad)
