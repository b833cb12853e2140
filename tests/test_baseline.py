"""The vision-only baseline at the Python boundary (issue 4): `evs.Baseline` and
`Scenario.law = "ibvs"` in `evs.simulate`, `evs.sweep` and the TOML config.

Its interaction matrix against finite differences along the unicycle flow; convergence of the
noiseless baseline to (γ*, Z*) with L at the current or the desired features; the bias a 20 %
size error causes, which EVS (the sonar) does not have; the width noise's spread; bad input.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import sweep_config

SC = evs.Scenario.paper()
IBVS = SC.replace(law="ibvs")


def s_b(pose: np.ndarray, lam: float) -> np.ndarray:
    x, y = evs.landmark_map(pose, SC.target)
    return np.array([lam * y / x, x])


@pytest.mark.parametrize(
    "pose, u, lam",
    [
        ((0.0, 0.0, 0.0), (0.7, -0.3), 1.0),
        ((1.0, -2.0, 0.5), (-0.4, 1.2), 0.8),
        ((3.0, 2.5, -0.2), (1.5, 0.1), 2.0),
    ],
)
def test_interaction_matrix_against_finite_differences(pose: tuple, u: tuple, lam: float) -> None:
    pose_a, u_a = np.array(pose), np.array(u)
    rate = np.array([u_a[0] * math.cos(pose_a[2]), u_a[0] * math.sin(pose_a[2]), u_a[1]])
    h = 1e-6
    fd = (s_b(pose_a + h * rate, lam) - s_b(pose_a - h * rate, lam)) / (2 * h)
    s = s_b(pose_a, lam)
    L = evs.ibvs_interaction_matrix(s, lam)
    g, z = s
    assert np.allclose(L, [[g / z, -(lam**2 + g**2) / lam], [-1.0, g * z / lam]], rtol=1e-14)
    assert np.allclose(L @ u_a, fd, atol=1e-7)
    assert np.linalg.det(L) == pytest.approx(-lam)


@pytest.mark.parametrize("interaction", ["current", "desired"])
@pytest.mark.parametrize("desired", [(0.0, 2.0), (0.3, 2.5)])
def test_noiseless_baseline_converges_to_the_goal(interaction: str, desired: tuple) -> None:
    sc = IBVS.replace(desired=desired, baseline=evs.Baseline(interaction=interaction))
    tr = evs.simulate(sc)
    g, d = desired
    z_star = d * 1.0 / math.hypot(g, 1.0)  # Z* = δ* λ / η*
    assert tr.status == "converged"
    assert tr.measured is not None
    assert np.allclose(tr.measured[-1], (g, z_star), atol=1e-6)
    assert np.allclose(tr.final_features, desired, atol=1e-6)  # the same place as the EVS goal
    if interaction == "current":
        # L at the current features decouples the loop:
        # ŝ_b − s_b* = exp(−K t) (ŝ_b(0) − s_b*) up to O(dt).
        e = tr.measured - (g, z_star)
        k = round(1.0 / sc.dt)
        assert np.allclose(e[k], e[0] * math.exp(-1.0), atol=0.01 * np.abs(e[0]).max())


def test_a_size_error_biases_the_baseline_and_not_evs() -> None:
    # D̂ = 1.2 D reads Ẑ = 1.2 Z: the baseline stops where Ẑ = Z*, i.e. at Z = Z* / 1.2.
    sc = SC.replace(tolerance=0.01, baseline=evs.Baseline(target_size=0.5, assumed_size=0.6))
    ibvs = evs.simulate(sc.replace(law="ibvs"))
    assert ibvs.status == "not_converged"
    assert ibvs.final_features[1] == pytest.approx(2.0 / 1.2, abs=1e-6)
    assert abs(ibvs.final_features[0]) < 1e-6
    evs_run = evs.simulate(sc)  # the same scenario under the EVS law: the sonar is not fooled
    assert evs_run.status == "converged"
    assert evs_run.final_features[1] == pytest.approx(2.0, abs=1e-3)


def test_size_noise_and_quantization() -> None:
    # The robot held still: the depth readings give back w = f_px D̂ / Ẑ, the true width plus noise.
    still = evs.Timing(latency=SC.steps + 1)
    sc = IBVS.replace(timing=still, baseline=evs.Baseline(target_size=0.5, size_noise=2.0))
    tr = evs.simulate(sc, seed=4)
    assert tr.measured is not None
    w = 600.0 * 0.5 / tr.measured[:, 1]
    err = w - 600.0 * 0.5 / 6.0  # depth along the axis 6 m: w = 50 px
    n = len(err)
    assert abs(err.mean()) < 4 * 2.0 / math.sqrt(n)
    assert err.std(ddof=1) == pytest.approx(2.0, abs=4 * 2.0 / math.sqrt(2 * n))
    q = evs.simulate(sc.replace(camera=evs.Camera(quantize=True)), seed=4)
    assert q.measured is not None
    wq = 600.0 * 0.5 / q.measured[:, 1]
    assert np.allclose(wq, np.round(wq), atol=1e-9)
    # Same (seed, index): the baseline sees the pixel noise the EVS loop sees.
    cam = evs.Camera(pixel_noise=2.0)
    a = evs.simulate(SC.replace(camera=cam, timing=still), seed=7)
    b = evs.simulate(IBVS.replace(camera=cam, timing=still), seed=7)
    assert a.measured is not None and b.measured is not None
    assert np.array_equal(a.measured[:, 0], b.measured[:, 0])


def test_one_sweep_config_for_both_laws(tmp_path) -> None:
    doc = {
        "scenario": {"duration": 15.0, "tolerance": 0.02},
        "sweep": {"n": 30, "seed": 2},
        "initial_poses": {"sampler": "annulus", "radius": [3.0, 6.0], "heading_spread": 0.3},
        "camera": {"pixel_noise": 0.5},
        "baseline": {"target_size": 0.5, "assumed_size": 0.6},
    }
    evs_cfg = sweep_config.parse(doc)
    ibvs_cfg = sweep_config.parse({**doc, "scenario": {**doc["scenario"], "law": "ibvs"}})
    assert evs_cfg.scenario.law == "evs" and ibvs_cfg.scenario.law == "ibvs"
    assert ibvs_cfg.scenario.baseline == evs.Baseline(target_size=0.5, assumed_size=0.6)
    a = evs.sweep(evs_cfg.scenario, **evs_cfg.sweep_kwargs(), progress=False)
    b = evs.sweep(ibvs_cfg.scenario, **ibvs_cfg.sweep_kwargs(), progress=False)
    ok = (a.samples > 0) & (b.samples > 0)
    assert ok.sum() > 20
    # EVS reaches the range; the baseline stops 1/1.2 of the way.
    assert np.allclose(a.final_features[ok, 1], 2.0, atol=0.02)
    assert np.allclose(b.final_features[ok, 1], 2.0 / 1.2, atol=0.02)
    # A sweep row is simulate at (seed, index).
    i = int(np.flatnonzero(ok)[3])
    tr = evs.simulate(ibvs_cfg.scenario.replace(initial_pose=b.initial_pose[i]), seed=2, index=i)
    assert np.array_equal(tr.final_pose, b.final_pose[i])
    cfg = sweep_config.load(Path(evs.__file__).parent / "examples" / "baseline.toml")
    assert cfg.scenario.law == "ibvs" and cfg.scenario.baseline is not None


def test_round_trips() -> None:
    sc = IBVS.replace(baseline=evs.Baseline(assumed_size=0.55, interaction="desired"))
    assert sc.is_realistic and IBVS.is_realistic
    assert evs.Scenario.from_dict(sc.to_dict()) == sc
    assert pickle.loads(pickle.dumps(sc)) == sc
    assert "law" not in SC.to_dict() and "law" not in repr(SC)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(target_size=0.0), "baseline.target_size"),
        (dict(target_size=-0.5), "baseline.target_size"),
        (dict(assumed_size=0.0), "baseline.assumed_size"),
        (dict(size_noise=-1.0), "baseline.size_noise"),
        (dict(size_noise=math.nan), "baseline.size_noise"),
        (dict(interaction="halfway"), "baseline.interaction"),
        (dict(interaction=None), "baseline.interaction"),
        (dict(depth_from="stereo"), "baseline.depth_from"),
        (dict(target_size="big"), "baseline.target_size"),
    ],
)
def test_bad_baseline_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(evs.InvalidParameterError, match=field.replace(".", r"\.")):
        evs.Baseline(**kwargs)


def test_bad_law_names_the_field() -> None:
    for law in ("pbvs", 1, None):
        with pytest.raises(evs.InvalidParameterError, match="law"):
            SC.replace(law=law)
    with pytest.raises(evs.InvalidParameterError, match="law"):
        sweep_config.parse({"scenario": {"law": "visp"}})
    with pytest.raises(evs.InvalidParameterError, match=r"baseline\.size"):
        sweep_config.parse({"baseline": {"size": 0.5}})
    with pytest.raises(evs.InvalidParameterError, match=r"baseline\.interaction"):
        sweep_config.parse({"baseline": {"interaction": "both"}})
