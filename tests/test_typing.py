"""`evs.simulate`'s result is typed per scenario kind, for a user's own mypy run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import evs

PACKAGE_ROOT = Path(evs.__file__).resolve().parent.parent

CHECKED = """\
import evs

tr = evs.simulate(evs.Scenario.paper())
reveal_type(tr)
ax = tr.plot_inputs()
pixels = tr.bearing_pixels()

stack = evs.StackScenario.paper()
st = evs.simulate(stack)
reveal_type(st)
st.plot_condition()
"""


@pytest.fixture(scope="module")
def mypy_output(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One mypy run (it takes seconds) over a correct and a wrong user module."""
    tmp = tmp_path_factory.mktemp("typing")
    (tmp / "user_ok.py").write_text(CHECKED)
    # A Trajectory has no plot_condition (a stack's method): mypy must say so.
    (tmp / "user_bad.py").write_text(
        "import evs\nevs.simulate(evs.Scenario.paper()).plot_condition()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--no-incremental", "user_ok.py", "user_bad.py"],
        cwd=tmp,
        capture_output=True,
        text=True,
        timeout=300,
        env={"MYPYPATH": str(PACKAGE_ROOT), "PATH": "", "HOME": str(tmp)},
    )
    return proc.stdout + proc.stderr


def test_simulate_returns_the_trajectory_of_the_scenario_kind(mypy_output: str) -> None:
    ok = [line for line in mypy_output.splitlines() if line.startswith("user_ok.py")]
    assert any('Revealed type is "evs.trajectory.Trajectory"' in line for line in ok), mypy_output
    assert any('Revealed type is "evs.stack.StackTrajectory"' in line for line in ok), mypy_output
    assert not [line for line in ok if ": error:" in line], mypy_output


def test_a_method_of_the_other_kind_is_a_type_error(mypy_output: str) -> None:
    assert 'user_bad.py:2: error: "Trajectory" has no attribute "plot_condition"' in mypy_output
