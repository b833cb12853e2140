"""The robustness study (studies/robustness, docs/study.md) runs and says what the mathematics says.

Runs ``run.py --quick`` once into a temporary directory (a few seconds) and checks the outputs.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

STUDY = Path(__file__).resolve().parents[1] / "studies" / "robustness"
FIGURES = ("focal_error", "sonar_noise", "latency")


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    out = tmp_path_factory.mktemp("study")
    subprocess.run(
        [sys.executable, str(STUDY / "run.py"), "--quick", "--out", str(out)],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    with open(out / "results.csv", newline="") as fh:
        return out, list(csv.DictReader(fh))


def row(rows: list[dict[str, str]], factor: str, value: float, law: str) -> dict[str, str]:
    (r,) = [
        r for r in rows if r["factor"] == factor and float(r["value"]) == value and r["law"] == law
    ]
    return r


def test_outputs_exist_and_cover_every_setting(quick: tuple[Path, list[dict[str, str]]]) -> None:
    out, rows = quick
    for name in FIGURES:
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib

    spec = tomllib.loads((STUDY / "factors.toml").read_text())
    expected = {
        (f, float(v), law) for f in FIGURES for v in spec[f]["values"] for law in spec["laws"]
    }
    assert {(r["factor"], float(r["value"]), r["law"]) for r in rows} == expected
    for r in rows:
        n = int(r["n"])
        counts = sum(
            int(r[k])
            for k in ("converged", "not_converged", "target_lost", "collision", "numerical_failure")
        )
        assert counts == n == 64
        assert float(r["convergence_rate"]) == pytest.approx(int(r["converged"]) / n)


def test_perfect_calibration_and_no_noise_converge(
    quick: tuple[Path, list[dict[str, str]]],
) -> None:
    _, rows = quick
    for law in ("evs", "ibvs"):
        assert float(row(rows, "focal_error", 1.0, law)["convergence_rate"]) >= 0.95
        assert float(row(rows, "sonar_noise", 0.0, law)["convergence_rate"]) >= 0.95
    # The same base setting appears in every factor: the same numbers each time.
    for law in ("evs", "ibvs"):
        a, b = row(rows, "focal_error", 1.0, law), row(rows, "latency", 1, law)
        assert a["median_abs_delta_error"] == b["median_abs_delta_error"]


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_focal_error_biases_the_baseline_range_but_not_evs(
    quick: tuple[Path, list[dict[str, str]]], ratio: float
) -> None:
    # IBVS reads Z-hat = ratio * Z and stops where Z-hat = Z*, i.e. at Z = Z*/ratio: an error
    # Z* |1/ratio - 1| (1 m for both ratios here). EVS ranges with the sonar, whatever the focal
    # length.
    _, rows = quick
    z_star, tol = 2.0, 0.02
    ibvs, evs_ = row(rows, "focal_error", ratio, "ibvs"), row(rows, "focal_error", ratio, "evs")
    assert float(ibvs["median_abs_delta_error"]) == pytest.approx(
        z_star * abs(1 / ratio - 1), rel=0.05
    )
    assert float(ibvs["convergence_rate"]) == 0.0
    assert float(evs_["median_abs_delta_error"]) < tol
    assert float(evs_["convergence_rate"]) >= 0.95


def test_noiseless_exact_sonar_reaches_the_goal_exactly(
    quick: tuple[Path, list[dict[str, str]]],
) -> None:
    # No range noise and no range quantization: EVS's range error decays to (almost) nothing.
    _, rows = quick
    assert float(row(rows, "sonar_noise", 0.0, "evs")["median_abs_delta_error"]) < 1e-4
