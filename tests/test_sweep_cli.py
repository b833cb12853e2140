"""`evs sweep CONFIG.toml --out DIR`: the example config end to end, overrides, resume, and
config errors that name the key."""

from __future__ import annotations

import json
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import evs
from evs import sweep_config
from evs.cli import main

EXAMPLE = Path(evs.__file__).parent / "examples" / "sweep.toml"
OUTPUTS = [
    "basin.png",
    "convergence_time.png",
    "results",
    "success_vs_gain.png",
    "summary.json",
]


def same(a, b):
    return all(np.array_equal(a.columns[k], b.columns[k], equal_nan=True) for k in a.columns)


def test_example_end_to_end(tmp_path, capsys):
    out = tmp_path / "out"
    assert (
        main(
            [
                "sweep",
                str(EXAMPLE),
                "--out",
                str(out),
                "--n",
                "400",
                "--seed",
                "5",
                "--workers",
                "2",
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "convergence rate" in printed and "wrote" in printed
    assert sorted(p.name for p in out.iterdir()) == OUTPUTS
    res = evs.SweepResult.load(out / "results")
    assert res.path == out / "results"  # the rows stay on disk: one copy, the checkpoint
    cfg = sweep_config.load(EXAMPLE)
    assert len(res) == 400 and res.seed == 5 and res.scenario == cfg.scenario
    cfg.n, cfg.seed = 400, 5
    assert same(res, evs.sweep(cfg.scenario, progress=False, **cfg.sweep_kwargs()))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == 400 and summary["status_counts"] == res.summary()["status_counts"]
    assert summary["scenario"]["min_range"] == cfg.scenario.min_range
    for png in ("basin.png", "convergence_time.png", "success_vs_gain.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rerun_needs_resume_and_resume_completes(tmp_path, capsys):
    out = tmp_path / "out"
    args = [
        "sweep",
        str(EXAMPLE),
        "--out",
        str(out),
        "--n",
        "300",
        "--chunk-size",
        "100",
        "--no-progress",
    ]
    assert main(args) == 0
    full = evs.SweepResult.load(out / "results")
    full = evs.SweepResult(full.scenario, dict(full.columns.items()))  # read into memory
    before = (out / "summary.json").read_bytes()
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "already holds" in err and "--resume" in err
    assert (out / "summary.json").read_bytes() == before
    # lose a chunk: --resume recomputes only that chunk, to the same table
    kept = (out / "results" / "chunk-000000.parquet").stat().st_mtime_ns
    (out / "results" / "chunk-000001.parquet").unlink()
    assert main([*args, "--resume"]) == 0
    assert same(evs.SweepResult.load(out / "results"), full)
    assert (out / "results" / "chunk-000000.parquet").stat().st_mtime_ns == kept
    assert (out / "summary.json").read_bytes() == before
    capsys.readouterr()
    assert (
        main([*args[:-3], "--seed", "9", "--resume", "--no-progress"]) == 2
    )  # another sweep in that checkpoint
    assert "belongs to another sweep (differs in: seed" in capsys.readouterr().err


def test_python_dash_m(tmp_path):
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "evs",
            "sweep",
            str(EXAMPLE),
            "--out",
            str(tmp_path),
            "--n",
            "50",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "results" / "_manifest.json").exists()


GRID = """
[scenario]
duration = 2.0
[initial_poses]
sampler = "grid"
x = [0.0, 4.0, 5]
y = [-1.0, 5.0, 4]
theta = 0.0
heading = "target"
"""


def test_grid_config_without_gains(tmp_path, capsys):
    cfg = tmp_path / "grid.toml"
    cfg.write_text(GRID)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    res = evs.SweepResult.load(tmp_path / "o" / "results")
    assert len(res) == 20 and np.array_equal(res.gain, [[1.0, 1.0]] * 20)
    assert not (
        tmp_path / "o" / "success_vs_gain.png"
    ).exists()  # one gain: nothing to plot against
    assert (
        main(["sweep", str(cfg), "--out", str(tmp_path / "p"), "--n", "21", "--no-progress"]) == 2
    )
    assert "n = 21 but initial_poses has 20" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, match",
    [
        ("[sweeep]\nn = 3\n", "unknown key.*sweeep"),
        ("[sweep]\nn = 3\nseeed = 1\n", r"sweep\.seeed"),
        ("[sweep]\nn = 'many'\n", r"sweep\.n = 'many'"),
        ("[sweep]\nn = 0\n", r"sweep\.n = 0"),
        ("[sweep]\nn = 3\nrecord = [-1]\n", r"sweep\.record"),
        ("[scenario]\ndt = -1.0\n[sweep]\nn = 3\n", r"\[scenario\].*dt"),
        ("[scenario]\ntargett = [1, 2]\n[sweep]\nn = 3\n", r"\[scenario\].*targett"),
        ("[scenario]\ntarget = 'x'\n[sweep]\nn = 3\n", r"\[scenario\].*target"),
        (
            "[initial_poses]\nsampler = 'sphere'\n[sweep]\nn = 3\n",
            r"initial_poses\.sampler = 'sphere'",
        ),
        (
            "[initial_poses]\nsampler = 'annulus'\nradius = [3, 1]\n[sweep]\nn = 3\n",
            r"initial_poses: invalid radius",
        ),
        (
            "[initial_poses]\nsampler = 'annulus'\nradios = [1, 3]\n[sweep]\nn = 3\n",
            r"initial_poses\.radios",
        ),
        ("[gains]\nsampler = 'uniform'\nk1 = [0, 1]\n[sweep]\nn = 3\n", r"gains: invalid k1"),
        ("[output]\nbasin_color = 'red'\n[sweep]\nn = 3\n", r"output\.basin_color"),
        ("gains = 3\n[sweep]\nn = 3\n", r"\[gains\] must be a table"),
        ("[sweep\nn = 3\n", "not valid TOML"),
        ("[initial_poses]\nsampler = 'annulus'\n", "n is required"),
    ],
)
def test_config_errors_name_the_key(tmp_path, capsys, text, match):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evs: error:")
    import re

    assert re.search(match, err), err
    assert not (tmp_path / "o" / "results").exists()


@pytest.mark.parametrize(
    "data",
    [
        "[scenario]\nduration = 1.0 # \u00e9t\u00e9\n".encode("latin-1"),  # Latin-1, not UTF-8
        b"\xff\xfe[\x00s\x00w\x00e\x00e\x00p\x00]\x00",  # UTF-16
    ],
)
def test_a_config_that_is_not_utf8_is_a_clear_error(tmp_path, capsys, data):
    cfg = tmp_path / "latin.toml"
    cfg.write_bytes(data)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"evs: error: {cfg}: not valid TOML: not UTF-8 text (byte 0x"), err
    assert not (tmp_path / "o").exists()


def test_a_config_that_is_a_directory_is_a_clear_error(tmp_path, capsys):
    assert main(["sweep", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith(f"evs: error: {tmp_path}: cannot read")


@pytest.mark.parametrize("n", [2**63 - 1, 10**12])
def test_a_sweep_too_large_for_the_disk_is_refused_up_front(tmp_path, capsys, n):
    """The CLI keeps the rows on disk, not in memory: what must fit is the files."""
    import shutil

    cfg = tmp_path / "big.toml"
    cfg.write_text(f"[initial_poses]\nsampler = 'annulus'\n[sweep]\nn = {n}\n")
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"evs: error: invalid n = {n}: the sweep's files would need"), err
    per = int(re.search(r"\((\d+) bytes per trajectory", err).group(1))
    free = shutil.disk_usage(tmp_path).free
    fit = int(re.search(r"at most about (\d+) trajectories fit", err).group(1))
    assert abs(fit - free // per) <= 10**6 // per + 1  # the disk moves a little meanwhile
    assert not (tmp_path / "o").exists()


def test_resume_command_repeats_every_override():
    from evs.cli import _resume_command, build_parser

    argv = ["sweep", "my sweep.toml", "--out", "out dir", "--n", "7", "--seed", "1"]
    argv += ["--workers", "2", "--chunk-size", "5", "--scheduler", "tcp://h:8786"]
    hint = _resume_command(build_parser().parse_args(argv))
    assert shlex.split(hint) == ["evs", *argv, "--resume"]
    bare = _resume_command(build_parser().parse_args(["sweep", "c.toml", "--out", "o"]))
    assert bare == "evs sweep c.toml --out o --resume"


def test_missing_config(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in capsys.readouterr().err


LONG = """
[scenario]
duration = 20.0
[sweep]
n = 200000
chunk_size = 1000
workers = 1
[initial_poses]
sampler = "annulus"
radius = [0.5, 6.0]
heading_spread = 1.0
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_cli_keeps_the_finished_chunks(tmp_path, sig):
    cfg = tmp_path / "long.toml"
    cfg.write_text(LONG)
    out = tmp_path / "o"
    code = (
        "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from evs.cli import main; "
        "raise SystemExit(main(sys.argv[1:]))"
    )
    flags = ["--n", "150000", "--seed", "3", "--no-progress"]
    p = subprocess.Popen(
        [sys.executable, "-c", code, "sweep", str(cfg), "--out", str(out), *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while not list((out / "results").glob("chunk-*.parquet")):
        assert p.poll() is None and time.monotonic() - t0 < 60, p.communicate()
        time.sleep(0.01)
    t0 = time.monotonic()
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert time.monotonic() - t0 < 3.0
    assert p.returncode == 130, err
    assert "interrupted after" in err
    # The hint repeats the overrides: a resume without them would be another sweep.
    hint = shlex.split(err.split("continue with: ")[1].strip())
    assert hint == ["evs", "sweep", str(cfg), "--out", str(out), *flags, "--resume"]
    kept = list((out / "results").glob("chunk-*.parquet"))
    assert 0 < len(kept) < 150 and not (out / "summary.json").exists()
    partial = evs.SweepResult.load(out / "results")
    assert not partial.complete and len(partial) == 1000 * len(kept)
    assert partial.n_total == 150000 and partial.seed == 3
