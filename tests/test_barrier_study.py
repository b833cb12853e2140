"""The safe-law study (studies/safe_law, docs/safe_law.md), small: from the same starts and
non-normal gains the barrier law loses the target or collides strictly less often than the
proportional law in every setting, and never in the ideal continuous loop."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

STUDY = Path(__file__).resolve().parents[1] / "studies" / "safe_law"


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory):
    spec = importlib.util.spec_from_file_location("safe_law_run", STUDY / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path_factory.mktemp("safe_law")
    rows = mod.run(out, 1500, STUDY / "base.toml")
    return mod, out, {(r["setting"], r["law"]): r for r in rows}


def test_outputs(study) -> None:
    mod, out, rows = study
    assert (out / "figures" / "safe_law.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (out / "results.md").read_text()
    assert table.count("\n| ") == 2 + 2 * len(
        mod.SETTINGS
    )  # header, rule, one row per setting and law
    with open(out / "results.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 2 * len(mod.SETTINGS)
    for r in rows.values():
        assert (
            sum(
                r[k]
                for k in (
                    "converged",
                    "not_converged",
                    "target_lost",
                    "collision",
                    "numerical_failure",
                )
            )
            == r["n"]
            == 1500
        )


def test_barrier_law_fails_strictly_less_from_the_same_starts(study) -> None:
    mod, _, rows = study
    for name, _, _ in mod.SETTINGS:
        prop, safe = rows[(name, "evs")], rows[(name, "barrier")]
        assert safe["failures"] < prop["failures"], name
        assert safe["numerical_failure"] == 0, name


def test_ideal_loop_never_leaves_the_safe_set(study) -> None:
    _, _, rows = study
    safe, prop = rows[("ideal", "barrier")], rows[("ideal", "evs")]
    assert safe["failures"] == 0 and safe["left_view"] == 0
    assert prop["collision"] > 0 and prop["left_view"] > 100
    # Sampled at every dt with perfect sensors the guarantee still holds for these starts; so
    # does a direction-keeping (scaled) actuator limit, which only slows ψ's decay.
    assert rows[("camera", "barrier")]["failures"] == 0
