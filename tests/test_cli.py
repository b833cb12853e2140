"""`evs paper --out DIR` and `python -m evs paper --out DIR`, run as a user runs them."""

from __future__ import annotations

import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import evs

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NUMBER = r"(-?\d+(?:\.\d*)?(?:e[-+]?\d+)?)"


def evs_script() -> str:
    """The `evs` console script of the interpreter running the tests."""
    beside = Path(sys.executable).with_name("evs")
    found = str(beside) if beside.exists() else shutil.which("evs")
    if found is None:
        pytest.skip("the evs console script is not installed (pip install -e .)")
    return found


COMMANDS = {
    "evs": lambda: [evs_script(), "paper"],
    "python -m evs": lambda: [sys.executable, "-m", "evs", "paper"],
}


def run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module", params=list(COMMANDS))
def paper_run(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, str]:
    work = tmp_path_factory.mktemp(request.param.replace(" ", "_"))
    out = work / "figs" / "nested"  # --out need not exist yet
    proc = run([*COMMANDS[request.param](), "--out", str(out)], cwd=work)
    assert proc.returncode == 0, proc.stderr
    return out, proc.stdout


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_writes_both_figures_as_png(paper_run: tuple[Path, str]) -> None:
    out, stdout = paper_run
    for name in ("figure5.png", "figure6.png"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 10_000, name
        width, height = png_size(path)
        assert width > 300 and height > 300
        assert f"wrote {path}" in stdout


def parse(stdout: str, label: str, *names: str) -> dict[str, float]:
    line = next((ln for ln in stdout.splitlines() if ln.startswith(label)), None)
    assert line is not None, f"no {label!r} line in:\n{stdout}"
    values = {}
    for name in names:
        m = re.search(rf"{re.escape(name)} = {NUMBER}", line)
        assert m is not None, f"no {name} in {line!r}"
        values[name] = float(m.group(1))
    return values


def test_prints_the_final_state_of_the_paper_run(paper_run: tuple[Path, str]) -> None:
    _, stdout = paper_run
    pose = parse(stdout, "final pose:", "x", "y", "theta")
    feats = parse(stdout, "final features:", "gamma", "delta")
    errors = parse(stdout, "final errors:", "gamma - gamma*", "delta - delta*")

    # The goal s* = (0, 2 m) of §5 is reached.
    assert abs(feats["delta"] - 2.0) < 1e-6
    assert abs(feats["gamma"]) < 1e-6
    assert errors["delta - delta*"] == pytest.approx(feats["delta"] - 2.0, abs=1e-9)
    assert errors["gamma - gamma*"] == pytest.approx(feats["gamma"], abs=1e-9)
    # The robot stands on the circle of radius 2 m around the target (6, 3), facing it.
    to_target = np.array([6.0 - pose["x"], 3.0 - pose["y"]])
    assert abs(np.linalg.norm(to_target) - 2.0) < 1e-5
    assert abs(np.arctan2(to_target[1], to_target[0]) - pose["theta"]) < 1e-5
    # And it is the same run as the library's.
    tr = evs.simulate(evs.Scenario.paper())
    assert np.allclose([pose["x"], pose["y"], pose["theta"]], tr.final_pose, atol=1e-6)
    assert feats["delta"] == pytest.approx(tr.final_features[1], abs=1e-9)
    assert f"status: {tr.status}" in stdout


def test_unknown_command_is_a_usage_error(tmp_path: Path) -> None:
    proc = run([sys.executable, "-m", "evs", "no-such-command"], cwd=tmp_path)
    assert proc.returncode == 2
    assert "usage" in proc.stderr.lower()


def test_version_is_the_installed_distributions() -> None:
    from importlib.metadata import version

    proc = subprocess.run([evs_script(), "--version"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"evs {version('evs')}"
    assert re.fullmatch(r"evs \d+\.\d+\.\d+\S*", proc.stdout.strip())


def test_example_list_names_every_shipped_config(tmp_path: Path) -> None:
    shipped = sorted(p.stem for p in (Path(evs.__file__).parent / "examples").glob("*.toml"))
    assert {"sweep", "realism", "stack_sweep", "baseline", "moving_target"} <= set(shipped)
    proc = run([evs_script(), "example", "--list"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    listed = [line.split()[0] for line in proc.stdout.splitlines()]
    assert listed == shipped
    assert all(len(line.split(None, 1)) == 2 for line in proc.stdout.splitlines())  # a title each


def test_example_writes_the_shipped_file_and_it_sweeps(tmp_path: Path) -> None:
    from evs import sweep_config

    proc = run([evs_script(), "example", "sweep", "--out", str(tmp_path / "cfg")], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    written = tmp_path / "cfg" / "sweep.toml"
    shipped = Path(evs.__file__).parent / "examples" / "sweep.toml"
    assert written.read_bytes() == shipped.read_bytes()
    assert sweep_config.load(written).n == 20000
    # A second write refuses to overwrite, --force does.
    again = run([evs_script(), "example", "sweep", "--out", str(tmp_path / "cfg")], cwd=tmp_path)
    assert again.returncode == 2 and "--force" in again.stderr
    written.write_text("changed")
    forced = [evs_script(), "example", "sweep.toml", "--out", str(tmp_path / "cfg"), "--force"]
    assert run(forced, cwd=tmp_path).returncode == 0
    assert written.read_bytes() == shipped.read_bytes()
    out = tmp_path / "out"
    sweep = run([evs_script(), "sweep", str(written), "--out", str(out), "--n", "200",
                 "--no-progress"], cwd=tmp_path)  # fmt: skip
    assert sweep.returncode == 0, sweep.stderr
    first = sweep.stdout.splitlines()[0]
    assert first.startswith(f"evs sweep {written}: ") and "converges" in first  # the title
    assert re.search(r"final error \|s - s\*\|, median over the runs: gamma \S+, delta \S+",
                     sweep.stdout)  # fmt: skip


def test_unknown_example_names_the_known_ones(tmp_path: Path) -> None:
    proc = run([evs_script(), "example", "nope", "--out", str(tmp_path)], cwd=tmp_path)
    assert proc.returncode == 2
    assert "no example named 'nope'" in proc.stderr and "stack_sweep" in proc.stderr
    assert list(tmp_path.iterdir()) == []
