"""The barrier law (`law="barrier"`, docs/safe_law.md) at the Python boundary: ψ decays as
exp(−Kt) in the ideal loop, Dψ is ψ's derivative, the law keeps the features inside the safe
set where the proportional law leaves it, the batch engine agrees with `evs.simulate`, and bad
input raises the evs errors naming the value."""

from __future__ import annotations

import concurrent.futures as cf
import math
import pickle

import numpy as np
import pytest
from scipy.linalg import expm

import evs
from evs import samplers, sweep_config

FOV = math.radians(70.0)
NON_NORMAL = ((2.0, 2.5), (0.0, 1.0))  # exp(−Kt) grows before it decays: ‖exp(−K·0.5)‖ > 1


def psi_oracle(
    s: np.ndarray, desired: tuple[float, float], bound: float, min_range: float
) -> np.ndarray:
    """ψ(s) − ψ(s*) from the definitions (numpy, independent of the core):
    ψ₁ = c₁ atanh(γ/γ_b), c₁ = γ_b (1 − (γ*/γ_b)²) (γ itself without a bound),
    ψ₂ = c₂ ln((δ − δ_min)/c₂), c₂ = δ* − δ_min."""
    s = np.atleast_2d(s)
    g, d = s[:, 0], s[:, 1]
    gs, ds = desired
    if math.isinf(bound):
        w1 = g - gs
    else:
        c1 = bound * (1.0 - (gs / bound) ** 2)
        w1 = c1 * (np.arctanh(g / bound) - np.arctanh(gs / bound))
    c2 = ds - min_range
    return np.column_stack([w1, c2 * np.log((d - min_range) / c2)])


@pytest.mark.parametrize(
    "gain",
    [(1.0, 0.5), NON_NORMAL, ((0.8, 0.3), (-0.3, 0.6))],
    ids=["diagonal", "non-normal", "rotating"],
)
@pytest.mark.parametrize("fov", [math.radians(90.0), None], ids=["fov", "no-fov"])
def test_psi_decays_exactly_as_exp_minus_kt(gain, fov) -> None:
    # The ideal loop integrates the continuous closed loop (RK4, law at every stage), under
    # which ψ(s(t)) − ψ(s*) = exp(−K t)(ψ(s₀) − ψ(s*)). dt = 5 ms: the non-normal gain runs
    # close to the bearing bound, where ψ bends most.
    sc = evs.Scenario(
        law="barrier",
        barrier=evs.Barrier(fov=fov),
        gain=gain,
        desired=(0.1, 2.0),
        min_range=0.5,
        dt=0.005,
        duration=12.0,
        tolerance=1e-2,
    )
    tr = evs.simulate(sc)
    assert tr.status == "converged"
    bound = sc.barrier_law.bearing_bound
    assert bound == (math.tan(fov / 2) if fov else math.inf)
    w = psi_oracle(tr.s, sc.desired, bound, 0.5)
    # exp(−K t_i) w₀ with t_i = i dt, as powers of one exp(−K dt) (round-off ~1e-13 here).
    step = expm(-np.asarray(sc.gain) * sc.dt)
    exact = np.empty_like(w)
    exact[0] = w[0]
    for i in range(1, len(w)):
        exact[i] = step @ exact[i - 1]
    assert np.abs(w - exact).max() < 1e-8
    # The core's ψ is the same map.
    core = np.array([sc.barrier_law.psi_error(s) for s in tr.s[::200]])
    np.testing.assert_allclose(core, w[::200], rtol=1e-12, atol=1e-14)


def test_psi_jacobian_matches_finite_differences() -> None:
    law = evs.Scenario(
        law="barrier", barrier=evs.Barrier(fov=FOV, min_range=0.3), desired=(0.2, 1.5)
    ).barrier_law
    for s in ([0.3, 3.0], [-0.6, 0.5], [0.0, 1.5], [0.69, 8.0]):
        s = np.array(s)
        h = 1e-6
        fd = np.column_stack([(law.psi(s + e) - law.psi(s - e)) / (2 * h) for e in np.eye(2) * h])
        np.testing.assert_allclose(law.psi_jacobian(s), fd, rtol=1e-7, atol=1e-9)
    # Scaled so that Dψ(s*) = I: near the goal the barrier law is the proportional one.
    np.testing.assert_allclose(law.psi_jacobian(np.array([0.2, 1.5])), np.eye(2), atol=1e-15)
    assert law.contains(np.array([0.69, 0.31])) and not law.contains(np.array([0.71, 2.0]))
    assert not law.contains(np.array([0.0, 0.3]))


def test_barrier_law_keeps_the_range_where_the_proportional_law_collides() -> None:
    # A non-normal K couples the bearing error into the range: under the proportional law
    # δ̃(t) = e^{−t}(δ̃₀ + 1.9 t γ̃₀) dips to 0.41 m and hits the 0.4 m minimum range.
    sc = evs.Scenario(
        initial_pose=(5.0, 3.0, 0.9),
        desired=(0.0, 1.0),
        min_range=0.4,
        gain=((1.0, 0.0), (-1.9, 1.0)),
        duration=15.0,
        tolerance=0.02,
    )
    prop = evs.simulate(sc)
    safe = evs.simulate(sc.replace(law="barrier"))
    assert prop.status == "collision" and prop.t[-1] < 5.0
    assert safe.status == "converged"
    assert safe.s[:, 1].min() > 0.5  # well clear of δ_min = 0.4
    # Near the goal the two laws coincide to first order (Dψ(s*) = I): from a start 5 cm and
    # 3° off the goal the trajectories agree to second order in that offset.
    near = sc.replace(initial_pose=(4.95, 3.0, 0.05), tolerance=1e-4)
    a, b = evs.simulate(near), evs.simulate(near.replace(law="barrier"))
    assert np.abs(a.s - b.s).max() < 0.05 * np.abs(a.s[0] - np.asarray(near.desired)).max()
    assert abs(a.convergence_time - b.convergence_time) < 0.1


def test_barrier_law_keeps_the_target_in_view_where_the_proportional_law_loses_it() -> None:
    # A 1.2 rad camera (the barrier's bound by default): the proportional law swings the bearing
    # to 70° and loses the target; the barrier law keeps |γ| < tan(0.6).
    cam = evs.Camera(fov=1.2)
    sc = evs.Scenario(gain=NON_NORMAL, camera=cam, min_range=0.5)
    prop = evs.simulate(sc)
    safe = evs.simulate(sc.replace(law="barrier"))
    assert prop.status == "target_lost"
    assert safe.status == "converged"
    assert sc.replace(law="barrier").barrier_law.bearing_bound == pytest.approx(math.tan(0.6))
    assert np.abs(safe.s[:, 0]).max() < math.tan(0.6)
    # The ideal loop judges no view, but the proportional law leaves the bound there too.
    ideal = sc.replace(camera=None)
    assert np.abs(evs.simulate(ideal).s[:, 0]).max() > 2.0
    assert np.abs(
        evs.simulate(ideal.replace(law="barrier", barrier=evs.Barrier(fov=1.2))).s[:, 0]
    ).max() < math.tan(0.6)


def _starts_and_gains(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    poses = samplers.Annulus(radius=(0.8, 5.0), heading_spread=0.5).draw(0, 0, n, evs.Scenario())
    k = rng.uniform(0.5, 2.0, (n, 2))
    g = np.sqrt(k[:, 0] * k[:, 1])
    sym, skew = 0.9 * g * rng.uniform(-1, 1, n), 2.0 * g * rng.uniform(-1, 1, n)
    gains = np.stack(
        [np.column_stack([k[:, 0], sym + skew]), np.column_stack([sym - skew, k[:, 1]])], axis=1
    )
    return np.ascontiguousarray(poses), np.ascontiguousarray(gains)


def test_batch_equals_simulate_to_round_off() -> None:
    sc = evs.Scenario(
        law="barrier",
        barrier=evs.Barrier(fov=FOV),
        desired=(0.0, 1.0),
        min_range=0.4,
        duration=8.0,
        tolerance=0.02,
    )
    poses, gains = _starts_and_gains(96)
    res = evs.sweep(sc, initial_poses=poses, gains=gains, progress=False, seed=1)
    cols = res.columns
    for i in range(0, 96, 3):
        tr = evs.simulate(sc.replace(initial_pose=poses[i], gain=gains[i]))
        assert evs.STATUSES[cols["status_code"][i]] == tr.status
        np.testing.assert_allclose(
            cols["final_features"][i], tr.final_features, rtol=1e-9, atol=1e-12
        )
        np.testing.assert_allclose(cols["final_pose"][i], tr.final_pose, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(cols["max_abs_bearing"][i], tr.max_abs_bearing, rtol=1e-9)
        np.testing.assert_allclose(cols["min_range"][i], tr.min_range, rtol=1e-9)
    # The safe set holds in every row of the ideal loop.
    assert (cols["max_abs_bearing"] < math.tan(FOV / 2)).all() and (cols["min_range"] > 0.4).all()
    assert not np.isin(
        cols["status_code"], [evs.STATUSES.index("target_lost"), evs.STATUSES.index("collision")]
    ).any()


def test_real_loop_sweep_rows_are_simulate_bit_for_bit_on_every_executor(tmp_path) -> None:
    sc = evs.Scenario(
        law="barrier",
        camera=evs.Camera(fov=FOV, pixel_noise=0.5),
        timing=evs.Timing(control_period=0.05, latency=1),
        desired=(0.0, 1.0),
        min_range=0.4,
        duration=6.0,
        tolerance=0.02,
    )
    poses, gains = _starts_and_gains(40)
    a = evs.sweep(sc, initial_poses=poses, gains=gains, seed=7, progress=False, chunk_size=16)
    b = evs.sweep(
        sc,
        initial_poses=poses,
        gains=gains,
        seed=7,
        progress=False,
        chunk_size=7,
        workers=1,
        executor=cf.ThreadPoolExecutor(2),
        out=tmp_path / "ck",
    )
    # Lose two finished chunks, so that the resume recomputes them.
    for lost in ("chunk-000001.parquet", "chunk-000003.parquet"):
        (tmp_path / "ck" / lost).unlink()
    c = evs.sweep(
        sc,
        initial_poses=poses,
        gains=gains,
        seed=7,
        progress=False,
        out=tmp_path / "ck",
        resume=True,
        chunk_size=7,
    )
    with cf.ProcessPoolExecutor(1) as ex:
        d = evs.sweep(
            sc, initial_poses=poses, gains=gains, seed=7, progress=False, executor=ex, chunk_size=20
        )
    for other in (b, c, d):
        for k in ("final_pose", "final_features", "status_code", "path_length", "convergence_time"):
            np.testing.assert_array_equal(a.columns[k], other.columns[k])
    for i in (0, 5, 17, 39):
        tr = evs.simulate(sc.replace(initial_pose=poses[i], gain=gains[i]), seed=7, index=i)
        np.testing.assert_array_equal(a.columns["final_pose"][i], tr.final_pose)
        np.testing.assert_array_equal(a.columns["final_features"][i], tr.final_features)
        assert evs.STATUSES[a.columns["status_code"][i]] == tr.status


def test_a_sweep_reports_starts_outside_the_safe_set_without_simulating_them() -> None:
    sc = evs.Scenario(
        law="barrier",
        barrier=evs.Barrier(fov=math.radians(40.0)),
        duration=2.0,
        tolerance=10.0,
        initial_pose=(0.0, 0.0, 0.4636476090008061),
    )
    # (0, 0, 0) sees the target 26.6° off the axis: outside a 40° view; (0, 0, 0.46) centres it.
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.4636476090008061], [5.9, 3.0, 0.0]])
    res = evs.sweep(
        sc.replace(barrier=evs.Barrier(fov=math.radians(40.0), min_range=0.2)),
        initial_poses=poses,
        progress=False,
    )
    assert [evs.STATUSES[c] for c in res.columns["status_code"]] == [
        "target_lost",
        "converged",
        "collision",
    ]
    assert list(res.columns["samples"]) == [0, 201, 0]
    np.testing.assert_array_equal(res.columns["final_pose"][0], poses[0])


def test_config_round_trips() -> None:
    sc = evs.Scenario(
        law="barrier",
        barrier=evs.Barrier(fov=1.0, min_range=0.3),
        min_range=0.2,
        initial_pose=(0, 0, 0.4),
    )
    d = sc.to_dict()
    assert d["law"] == "barrier" and d["barrier"] == {"fov": 1.0, "min_range": 0.3}
    assert evs.Scenario.from_dict(d) == sc
    assert pickle.loads(pickle.dumps(sc)) == sc
    assert pickle.loads(pickle.dumps(sc)).barrier_law.bearing_bound == sc.barrier_law.bearing_bound
    assert "barrier" not in evs.Scenario().to_dict() and "law" not in evs.Scenario().to_dict()
    assert "barrier" in repr(sc) and "barrier" not in repr(evs.Scenario())
    # TOML: [barrier] or scenario.barrier.
    cfg = sweep_config.parse(
        {
            "scenario": {"law": "barrier", "min_range": 0.2, "initial_pose": [0, 0, 0.4]},
            "barrier": {"fov": 1.0, "min_range": 0.3},
        }
    )
    assert cfg.scenario == sc
    cfg = sweep_config.parse(
        {
            "scenario": {
                "law": "barrier",
                "min_range": 0.2,
                "initial_pose": [0, 0, 0.4],
                "barrier": {"fov": 1.0, "min_range": 0.3},
            }
        }
    )
    assert cfg.scenario == sc
    # Defaults: the camera's view and the scenario's minimum range.
    cfg = sweep_config.parse(
        {
            "scenario": {"law": "barrier", "min_range": 0.25, "initial_pose": [0, 0, 0.4]},
            "camera": {"fov": 1.0},
        }
    )
    assert cfg.scenario.barrier_law.bearing_bound == pytest.approx(math.tan(0.5))
    assert cfg.scenario.barrier_law.min_range == 0.25
    assert cfg.scenario.is_realistic and not sc.is_realistic
    with pytest.raises(evs.InvalidParameterError, match=r"barrier\.fov"):
        sweep_config.parse({"scenario": {"law": "barrier"}, "barrier": {"fov": 4.0}})
    with pytest.raises(evs.InvalidParameterError, match=r"barrier\.margin"):
        sweep_config.parse({"scenario": {"law": "barrier"}, "barrier": {"margin": 0.1}})


def test_controller_step_under_the_barrier_law() -> None:
    prop = evs.Controller(gain=NON_NORMAL)
    safe = evs.Controller(
        gain=NON_NORMAL, law="barrier", barrier=evs.Barrier(fov=1.2, min_range=0.5)
    )
    s = np.array([0.5, 6.7])
    j = evs.interaction_matrix(s, 1.0)
    np.testing.assert_allclose(
        j @ prop.step(s), -np.asarray(NON_NORMAL) @ (s - [0.0, 2.0]), rtol=1e-12
    )
    law = evs.Scenario(
        law="barrier", barrier=evs.Barrier(fov=1.2, min_range=0.5), gain=NON_NORMAL, min_range=0.5
    ).barrier_law
    np.testing.assert_allclose(j @ safe.step(s), law.feature_rate(s), rtol=1e-12)
    np.testing.assert_allclose(safe.step(np.array([0.0, 2.0])), [0.0, 0.0], atol=1e-15)
    assert "barrier" in repr(safe)


def test_bad_input_names_the_value() -> None:
    with pytest.raises(evs.OutOfDomainError, match=r"goal s\* = \[0\.8, 2\.0\].*safe set"):
        evs.Scenario(
            law="barrier",
            barrier=evs.Barrier(fov=1.2),
            desired=(0.8, 2.0),
            initial_pose=(0, 0, 0.46),
        )
    with pytest.raises(evs.OutOfDomainError, match="start is outside the barrier's safe set"):
        evs.Scenario(law="barrier", barrier=evs.Barrier(fov=math.radians(40.0)))
    with pytest.raises(evs.OutOfDomainError, match="safe set"):  # δ₀ = 6.7 m, but δ* = 2 m <= 2.5 m
        evs.Scenario(law="barrier", barrier=evs.Barrier(min_range=2.5))
    with pytest.raises(evs.InvalidParameterError, match=r"barrier.fov = 3.5"):
        evs.Barrier(fov=3.5)
    with pytest.raises(evs.InvalidParameterError, match=r"barrier.min_range = -0.1"):
        evs.Barrier(min_range=-0.1)
    with pytest.raises(evs.InvalidParameterError, match=r"barrier.fov = 'wide'"):
        evs.Barrier(fov="wide")
    with pytest.raises(evs.InvalidParameterError, match=r"must be an evs\.Barrier"):
        evs.Scenario(law="barrier", barrier={"fov": 1.0})
    with pytest.raises(evs.InvalidParameterError, match="'barier'"):
        evs.Scenario(law="barier")
    with pytest.raises(evs.InvalidParameterError, match="law"):
        evs.Controller(law="ibvs")
    # The proportional law ignores a barrier, as the EVS law ignores a baseline.
    assert evs.Scenario(barrier=evs.Barrier(fov=math.radians(40.0))).barrier_law is None


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(min_range=-1), r"^invalid barrier\.min_range = -1\.0: must be finite and >= 0"),
        (dict(min_range=math.inf), r"^invalid barrier\.min_range = inf"),
        (dict(min_range=math.nan), r"^invalid barrier\.min_range = NaN"),
        (dict(fov=0.0), r"^invalid barrier\.fov = 0\.0: must lie in \(0, π\)"),
        (dict(fov=math.pi), r"^invalid barrier\.fov = 3\.14159"),
        (dict(fov=-1), r"^invalid barrier\.fov = -1\.0"),
        (dict(fov=math.nan), r"^invalid barrier\.fov = NaN"),
        (dict(fov=1.0, min_range=-1e-300), r"^invalid barrier\.min_range = -1e-300"),
    ],
)
def test_barrier_fields_are_validated_as_given(kwargs, match) -> None:
    # Not through a dummy controller, whose goal the message would name instead.
    with pytest.raises(evs.InvalidParameterError, match=match) as info:
        evs.Barrier(**kwargs)
    assert "desired" not in str(info.value) and "goal" not in str(info.value)


def test_a_valid_barrier_is_accepted_whatever_goal_it_is_used_with() -> None:
    # A huge but finite minimum range is a valid set; the scenario then refuses its goal.
    b = evs.Barrier(min_range=1e308)
    assert b.min_range == 1e308 and evs.Barrier(fov=1e-300).fov == 1e-300
    assert evs.Barrier(fov=math.nextafter(math.pi, 0.0), min_range=0.0).min_range == 0.0
    with pytest.raises(evs.OutOfDomainError, match="goal"):
        evs.Scenario(law="barrier", barrier=b)


def test_barrier_law_maps_take_any_array_like_of_two_numbers() -> None:
    law = evs.Scenario(
        law="barrier", barrier=evs.Barrier(fov=FOV, min_range=0.3), desired=(0.2, 1.5)
    ).barrier_law
    s = np.array([0.1, 1.0])
    strided = np.array([0.1, -7.0, 1.0])[::2]
    like = [
        (0.1, 1.0),
        [0.1, 1.0],
        strided,
        np.array([[0.1], [1.0]])[:, 0],
        np.array([0.1, 1.0]).view(np.float64)[::-1][::-1],
    ]
    for name in ("psi", "psi_error", "psi_jacobian", "feature_rate", "contains"):
        f = getattr(law, name)
        for v in like:
            np.testing.assert_array_equal(f(v), f(s), err_msg=f"{name}({v!r})")
        np.testing.assert_array_equal(f(np.array([0, 2])), f(np.array([0.0, 2.0])))  # integers
        np.testing.assert_array_equal(
            f(np.array([0.25, 1.0], dtype=np.float32)), f(np.array([0.25, 1.0]))
        )
        np.testing.assert_array_equal(f((0, 2)), f(np.array([0.0, 2.0])))
        for bad, exc, match in [
            ((0.1, 1.0, 2.0), evs.ShapeError, r"^s: got \[3\], expected \(2,\)"),
            (np.zeros((2, 2)), evs.ShapeError, r"^s: got \[2, 2\]"),
            (np.zeros((1, 2)), evs.ShapeError, r"^s: got \[1, 2\]"),
            (1.0, evs.ShapeError, r"^s: got \[\]"),
            ("ab", evs.InvalidParameterError, r"^invalid s = 'ab': must be 2 real numbers"),
            ([0.1, "x"], evs.InvalidParameterError, r"^invalid s = \[0\.1, 'x'\]"),
        ]:
            with pytest.raises(exc, match=match):
                f(bad)


def test_psi_jacobian_outside_the_safe_set_is_an_out_of_domain_error() -> None:
    law = evs.Scenario(
        law="barrier", barrier=evs.Barrier(fov=FOV, min_range=0.3), desired=(0.2, 1.5)
    ).barrier_law
    edge = law.bearing_bound
    for s in [(edge, 1.0), (-2 * edge, 1.0), (0.0, 0.3), (0.0, 0.1), (math.nan, 1.0)]:
        with pytest.raises(
            evs.OutOfDomainError, match=r"Dψ is defined inside the safe set .* only, got s = "
        ):
            law.psi_jacobian(s)
    assert np.isfinite(law.psi_jacobian((math.nextafter(edge, 0.0), 0.31))).all()
    # ψ itself says NaN or inf there (documented), and contains says why
    assert not law.contains((edge, 1.0)) and not np.isfinite(law.psi((edge, 1.0))).all()
