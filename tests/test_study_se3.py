"""The SE(3) study (studies/se3, docs/study_se3.md): its geometry is ViSP's, its configs differ
only where the arms do, and its numbers say what the mathematics says.

Runs ``run.py --n 32`` once into a temporary directory (about 10 s) and checks the outputs.
"""

from __future__ import annotations

import copy
import csv
import importlib.util
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

import evs
from evs import sweep_config

STUDY = Path(__file__).resolve().parents[1] / "studies" / "se3"
N = 32


def load_run() -> ModuleType:
    spec = importlib.util.spec_from_file_location("se3_run", STUDY / "run.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


run = load_run()
SPEC = run.load_toml(STUDY / "factors.toml")
ARMS = {name: run.load_toml(STUDY / a["file"]) for name, a in SPEC["arms"].items()}


@pytest.fixture(scope="module")
def rows(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    out = tmp_path_factory.mktemp("se3")
    subprocess.run(
        [sys.executable, str(STUDY / "run.py"), "--n", str(N), "--out", str(out)],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    with open(out / "results.csv", newline="") as fh:
        return out, list(csv.DictReader(fh))


def row(rows: list[dict[str, str]], factor: str, value: float, arm: str) -> dict[str, str]:
    (r,) = [
        r for r in rows if r["factor"] == factor and float(r["value"]) == value and r["arm"] == arm
    ]
    return r


# --- geometry --------------------------------------------------------------------------------


def test_configs_hold_the_geometry_derived_from_visps_poses() -> None:
    g = run.geometry()
    for doc in ARMS.values():
        n = len(doc["stack"]["landmarks"])
        np.testing.assert_allclose(doc["stack"]["landmarks"], g["landmarks"][:n], atol=1e-15)
        np.testing.assert_allclose(doc["stack"]["desired_pose"], g["goal"], atol=1e-15)


def test_features_at_start_and_goal_are_visps() -> None:
    # Independently of run.geometry: ViSP's normalized coordinates x = X/Z, y = Y/Z of the
    # square seen from cMo (the start, the identity pose here) and from cdMo (the goal).
    square = np.array([[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]])
    c_r_o = Rotation.from_rotvec(np.radians([10.0, -10.0, 50.0])).as_matrix()
    p_c = square @ c_r_o.T + [0.15, -0.1, 1.0]
    sc = sweep_config.parse(ARMS["ibvs_zstar"]).scenario
    np.testing.assert_allclose(
        sc.stack.measure(np.zeros(6)), (p_c[:, :2] / p_c[:, 2:]).ravel(), atol=1e-14
    )
    np.testing.assert_allclose(sc.desired_features, (square[:, :2] / 0.75).ravel(), atol=1e-14)
    # The range sensor reads the goal's 0.75 m to the centre, boresighted with the camera.
    ev = sweep_config.parse(ARMS["evs"]).scenario
    assert ev.desired_features[-1] == pytest.approx(0.75, abs=1e-14)


def test_optical_mount_is_the_image_points_default() -> None:
    lm = [(1.0, 0.2, -0.1), (0.8, -0.1, 0.3)]
    default = evs.Stack(evs.Robot.free_flyer(), lm, [evs.ImagePoint(0), evs.ImagePoint(1)])
    explicit = evs.Stack(
        evs.Robot.free_flyer(),
        lm,
        [evs.ImagePoint(i, mount=run.OPTICAL_MOUNT) for i in range(2)],
    )
    pose = (0.1, -0.2, 0.05, 0.2, -0.1, 0.3)
    np.testing.assert_allclose(explicit.measure(pose), default.measure(pose), atol=1e-14)


def test_arms_differ_only_by_their_law_range_and_marker() -> None:
    ibvs, ev, marker = (copy.deepcopy(ARMS[a]) for a in ("ibvs_zstar", "evs", "evs_marker"))
    size = copy.deepcopy(ARMS["ibvs_size"])
    assert size["stack"].pop("law") == "ibvs"
    assert size["stack"].pop("baseline")["target_size"] == 0.04
    assert size == ibvs
    rng = ev["stack"]["sensors"].pop()
    assert rng["model"] == "range" and rng["landmark"] == 4
    assert ev["stack"].pop("landmarks")[4] == [1.0, -0.15, 0.1]
    assert marker["stack"]["sensors"].pop() == rng
    cam = marker["stack"]["sensors"].pop()
    assert cam == {**ibvs["stack"]["sensors"][3], "landmark": 4}
    for d in (ibvs, marker):
        d["stack"].pop("landmarks")
    for d in (ibvs, ev, marker):
        d["stack"].pop("inversion")  # the same value; only its comment differs
    assert ev == ibvs == marker


@pytest.mark.parametrize(
    ("factor", "value", "angle", "shift"),
    [("mount_rotation", 10.0, 10.0, 0.0), ("mount_translation", 50.0, 0.0, 0.05)],
)
def test_mount_error_is_the_factors_size(
    factor: str, value: float, angle: float, shift: float
) -> None:
    doc = run.override(ARMS["evs"], SPEC[factor], value)
    for s in doc["stack"]["sensors"]:
        true = s.get("mount", run.OPTICAL_MOUNT)
        believed = s["calibration"]["mount"]
        r = Rotation.from_rotvec(true[3:]).inv() * Rotation.from_rotvec(believed[3:])
        assert math.degrees(r.magnitude()) == pytest.approx(angle, abs=1e-9)
        assert np.linalg.norm(np.subtract(believed[:3], true[:3])) == pytest.approx(shift)
    sweep_config.parse(doc)  # a valid evs sweep config


# --- the study's outputs ---------------------------------------------------------------------


def test_outputs_cover_every_setting(rows: tuple[Path, list[dict[str, str]]]) -> None:
    out, table = rows
    for factor in run.FACTORS:
        assert (out / "figures" / f"{factor}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    expected = {(f, float(v), a) for f in run.FACTORS for v in SPEC[f]["values"] for a in ARMS}
    assert {(r["factor"], float(r["value"]), r["arm"]) for r in table} == expected
    for r in table:
        assert sum(int(r[s]) for s in evs.STATUSES) == int(r["n"]) == N
        k = int(r["converged"])
        assert float(r["convergence_rate"]) == pytest.approx(k / N)
        assert float(r["rate_lo"]) <= k / N <= float(r["rate_hi"])
    assert (out / "results.md").read_text().count("\n| ") == len(
        table
    ) + 2  # with the header and its rule


def test_wilson_interval() -> None:
    z2 = run.Z95**2
    assert run.wilson(0, 100) == pytest.approx((0.0, z2 / (100 + z2)))
    lo, hi = run.wilson(30, 100)
    assert run.wilson(70, 100) == pytest.approx((1 - hi, 1 - lo))


def test_unperturbed_loops_reach_the_goal(rows: tuple[Path, list[dict[str, str]]]) -> None:
    _, table = rows
    for arm in ARMS:
        r = row(table, "focal_error", 1.0, arm)
        assert float(r["convergence_rate"]) == 1.0
        assert float(r["median_position_error_mm"]) < 1.0
        # The nominal setting appears in every factor: one run, the same numbers.
        assert (
            r["median_position_error_mm"]
            == row(table, "latency", 0, arm)["median_position_error_mm"]
        )


def test_pixel_noise_propagates_linearly(rows: tuple[Path, list[dict[str, str]]]) -> None:
    # The same noise draws z scaled by σ: in the linear regime the final pose error doubles
    # run by run when σ doubles (the noiseless residual is 0.05-0.2 mm of 8 mm).
    # Depth from apparent size is the exception: its width noise (σ too) perturbs L̂ itself
    # at every sample and stalls the weakly observed mode, so its error more than doubles.
    _, table = rows
    error = {
        (arm, s): float(row(table, "pixel_noise", s, arm)["median_position_error_mm"])
        for arm in ARMS
        for s in (1, 2)
    }
    for arm in ARMS:
        ratio = error[arm, 2] / error[arm, 1]
        if arm == "ibvs_size":
            assert ratio > 2.5 and error[arm, 2] > 2 * error["ibvs_zstar", 2]
        else:
            assert ratio == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize("ratio", [0.9, 1.1])
def test_focal_error_biases_depth_as_the_least_squares_equilibrium(
    rows: tuple[Path, list[dict[str, str]]], ratio: float
) -> None:
    # A focal estimate f̂ = ratio·f scales every image feature by k = 1/ratio. IBVS stops where
    # the estimates equal s*, at depth Z*/ratio. EVS with the range on the centre marker stops
    # where Ĵᵀ e = 0 along the optical axis: the four corners' rows (at Ẑ = Z*, features
    # x̂ᵢ = k Xᵢ/Z) against the range row (δ = Z): (S k / (Z Z*)) (k/Z − 1/Z*) = Z − Z*,
    # S = Σ Xᵢ² = 8 · 0.1². The centre point's features stay 0.
    _, table = rows
    z_star, k, s = 0.75, 1 / ratio, 8 * 0.1**2
    for arm in ("ibvs_size", "ibvs_zstar"):  # its depth estimate only changes its gain
        ibvs = float(row(table, "focal_error", ratio, arm)["median_position_error_mm"])
        assert ibvs == pytest.approx(1e3 * z_star * abs(1 / ratio - 1), rel=0.01)
    z = brentq(lambda z: s * k / (z * z_star) * (k / z - 1 / z_star) - (z - z_star), 0.5, 1.0)
    marker = float(row(table, "focal_error", ratio, "evs_marker")["median_position_error_mm"])
    assert marker == pytest.approx(1e3 * abs(z - z_star), rel=0.03)
    assert marker < ibvs / 4  # the range buys a factor of about 5 in depth bias here


def test_latency_breaks_the_range_along_a_frozen_direction(
    rows: tuple[Path, list[dict[str, str]]],
) -> None:
    # The range-only centre is placed along its goal direction (measure.rs), a wrong Ĵ row
    # away from the goal: two samples of latency already cost convergence, while IBVS and the
    # marker arm (the range on a camera's ray) converge every run up to five samples.
    _, table = rows
    assert float(row(table, "latency", 5, "evs")["convergence_rate"]) < 0.5
    for arm in ("ibvs_zstar", "evs_marker"):
        assert float(row(table, "latency", 5, arm)["convergence_rate"]) == 1.0
