"""The hand-written stub python/evs/_core.pyi matches the compiled extension evs._core."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import evs

ALLOWLIST = Path(__file__).with_name("stubtest_allowlist.txt")

# mypy needs the parent package `evs` to analyse `evs._core`, and would follow its imports into
# the whole Python layer (and matplotlib, pandas, ...). Only the stub is under test: skip the rest.
MYPY_CONFIG = """\
[mypy]
[mypy-evs]
follow_imports = skip
[mypy-evs.*]
follow_imports = skip
[mypy-evs._core]
follow_imports = normal
"""


def test_stub_ships_with_the_package() -> None:
    package = Path(evs.__file__).parent
    assert (package / "_core.pyi").is_file()
    assert (package / "py.typed").is_file()


def test_stubtest_passes(tmp_path: Path) -> None:
    config = tmp_path / "mypy.ini"
    config.write_text(MYPY_CONFIG)
    # Run from a scratch directory so that mypy's cache does not land in the repository.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mypy.stubtest",
            "evs._core",
            "--mypy-config-file",
            str(config),
            "--allowlist",
            str(ALLOWLIST),
            "--ignore-unused-allowlist",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
