"""Ctrl-C during a sweep of very long trajectories (10^9 steps each, minutes per row): the
engine reads the cancel flag inside every trajectory (ideal, realistic and stack loops), so
a SIGINT returns the finished chunks promptly instead of waiting for the running rows. Each
sweep runs in a child process that gets a real SIGINT; a generous timeout makes a regression
fail instead of hang (no timing is asserted)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

PRELUDE = """
import sys, warnings, numpy as np, evs
warnings.simplefilter("ignore")
kind = sys.argv[1]
if kind == "stack":
    from evs import Bearing, Range, Robot, Stack, StackScenario
    sc = StackScenario(
        Stack(Robot.omnidirectional(), [(6.0, 3.0), (5.0, 0.0)],
              [Bearing(0), Range(0), Bearing(1), Range(1)]),
        (0.0, 0.0, 0.0), desired_pose=(3.0, 1.0, 0.2), dt=0.01, duration=1e7, min_range=0.2)
    short, long = (6.0, 3.0, 0.0), (0.0, 0.0, 0.0)  # at a landmark: no steps
else:
    sc = evs.Scenario.paper().replace(duration=1e7)
    if kind == "real":
        sc = sc.replace(camera=evs.Camera(pixel_noise=1.0))
    short, long = (0.0, 0.0, np.pi), (0.0, 0.0, 0.0)  # target behind the camera: no steps
# One chunk of rows that end at once, then chunks of rows that would run for minutes.
poses = np.array([short] * 8 + [long] * 32, dtype=float)
print("ready", flush=True)
res = evs.sweep(sc, poses, chunk_size=8, workers=1, progress=False)
print(len(res), res.complete, flush=True)
"""


@pytest.mark.parametrize("kind", ["ideal", "real", "stack"])
def test_sigint_stops_long_trajectories_and_keeps_finished_chunks(kind):
    p = subprocess.Popen(
        [sys.executable, "-c", PRELUDE, kind],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stdout is not None
        assert p.stdout.readline().strip() == "ready"
        time.sleep(3.0)  # the short chunk finishes, the long ones are inside their rows
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 0, err
    assert out.split() == ["8", "False"], (out, err)


SIMULATE = """
import sys, evs
kind = sys.argv[1]
if kind == "stack":
    sc = evs.StackScenario.paper().replace(duration=1e7)
else:
    sc = evs.Scenario.paper().replace(duration=1e7)
    if kind == "real":
        sc = sc.replace(camera=evs.Camera(pixel_noise=1.0))
print("started", flush=True)
try:
    evs.simulate(sc, every=1_000_000)  # 10^9 steps: minutes
except KeyboardInterrupt:
    print("interrupted", flush=True)
    raise
print("finished", flush=True)
"""


@pytest.mark.parametrize("kind", ["ideal", "real", "stack"])
def test_sigint_interrupts_a_long_simulate(kind):
    # The single-trajectory call waits for its run in slices and runs the signal handlers
    # between them: Ctrl-C raises KeyboardInterrupt instead of waiting minutes for the run.
    p = subprocess.Popen(
        [sys.executable, "-c", SIMULATE, kind],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stdout is not None
        assert p.stdout.readline().strip() == "started"
        time.sleep(0.5)  # inside the run
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        p.kill()
        p.wait()
    assert out.split() == ["interrupted"], (out, err)
    assert "KeyboardInterrupt" in err, err
    assert p.returncode != 0
