"""The analyses of docs/analyses.md: basins, Sobol indices, gain design, law comparison.

Every test runs a few thousand short trajectories at most, and times nothing."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest

import evs
from evs import samplers
from evs.analysis import OUTCOMES, config, wilson

EXAMPLES = Path(evs.__file__).parent / "examples"
PAPER = evs.Scenario.paper()
#: A box of starts around the paper's target (6, 3) whose cell edges fall on x = 6.
BOX = {"x": (-4.0, 12.0), "y": (-5.0, 11.0)}
FACING = PAPER.replace(initial_pose=(0.0, 0.0, math.atan2(3.0, 6.0)))  # bearing error 0


# -- Wilson intervals --


@settings(deadline=None, max_examples=200)
@given(st.integers(1, 5000), st.data(), st.sampled_from([0.8, 0.9, 0.95, 0.99]))
def test_wilson_matches_scipys_independent_implementation(n: int, data, conf: float) -> None:
    k = data.draw(st.integers(0, n))
    lo, hi = wilson(k, n, conf)
    ref = binomtest(k, n).proportion_ci(confidence_level=conf, method="wilson")
    assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)


def test_wilson_is_the_root_of_the_score_equation() -> None:
    # The bounds are the p with |k/n - p| = z sqrt(p (1 - p) / n): the roots of a quadratic.
    k, n, z = 7, 20, 1.959963984540054
    p = k / n
    roots = np.sort(np.roots([1 + z * z / n, -(2 * p + z * z / n), p * p]))
    lo, hi = wilson(k, n, 0.95)
    assert [float(lo), float(hi)] == pytest.approx(roots.tolist(), abs=1e-12)
    # Elementwise on arrays; no trial at all is the whole interval.
    lo, hi = wilson([0, 5, 10], [0, 10, 10])
    assert lo[0] == 0 and hi[0] == 1 and lo[2] < 1 and hi[2] == 1 and lo[1] < 0.5 < hi[1]


# -- basins --


def test_basin_of_the_paper_is_the_half_plane_where_the_target_is_ahead() -> None:
    # Heading 0 (the paper's): the ideal loop with K = I converges from every start that sees
    # the target (x < 6) and from none behind it. 32 cells of 0.5 m put an edge on x = 6.
    b = evs.basin(PAPER, BOX, cells=32, heading="world", progress=False, paths=0)
    rate = b.rate()
    assert (rate[:20] == 1).all() and (rate[20:] == 0).all()
    assert (b.rate("target_lost")[20:] == 1).all()  # the failure status, per cell
    a = b.area()
    assert a["area"] == pytest.approx(10 * 16) and a["area_low"] < 160 <= a["area_high"]
    assert a["fraction"] == pytest.approx(160 / 256)
    # y does not matter: every column of cells holds one value.
    assert (rate == rate[:, :1]).all()
    lo, hi = b.interval()
    assert (lo[rate == 1] > 0).all() and (hi[rate == 0] < 1).all()


def test_basin_where_every_start_converges_and_where_none_does() -> None:
    facing = evs.basin(PAPER, BOX, cells=16, heading="target", progress=False, paths=0)
    assert (facing.rate() == 1).all()  # K = I keeps the target centred from any start
    behind = evs.basin(
        PAPER, {"x": (7.0, 12.0), "y": (-5.0, 11.0)}, cells=8, heading="world", progress=False
    )
    assert (behind.rate() == 0).all() and behind.area()["area"] == 0
    assert behind.area()["fraction_high"] < 0.1


def test_refinement_spends_the_budget_on_the_boundary_only() -> None:
    b = evs.basin(
        PAPER, BOX, cells=32, heading="world", half_width=0.2, budget=3000, progress=False
    )
    n = b.n
    assert len(b.result) <= 3000 and b.rounds > 1 and int(n.sum()) == len(b.result)
    assert (n[19:21] > 1).all()  # the two columns beside x = 6
    assert (np.delete(n, [19, 20], axis=0) == 1).all()  # the rest: the first pass only
    assert (b.rate()[:20] == 1).all() and (b.rate()[20:] == 0).all()  # the answer holds
    # The headline rate is the box's share, not the share of the (boundary-heavy) runs.
    h = b.headline()
    assert h["convergence_rate"] == pytest.approx(20 / 32)
    assert h["converged_runs"] == int(b.counts[..., 0].sum())
    assert h["converged_runs"] / h["trajectories"] != pytest.approx(20 / 32, abs=0.01)
    # Every row of the result lies in its cell.
    x = b.result.initial_pose[:, 0]
    ex, _ = b.edges()
    col = b.cell // 32
    assert ((ex[col] <= x) & (x <= ex[col + 1])).all()


def test_refinement_splits_the_boundary_cells_down_to_the_resolution() -> None:
    # Heading 0: converges exactly where x < 6. 0.5 m cells split twice to 0.125 m.
    kw = dict(cells=32, heading="world", resolution=0.125, budget=6000, progress=False)
    b = evs.basin(PAPER, BOX, paths=0, seed=5, **kw)
    e, edge, n = b.leaf_bounds(), b.boundary(), b.leaf_n
    wx, wy = e[:, 1] - e[:, 0], e[:, 3] - e[:, 2]
    assert b.refined and b.depth == (2, 2) and edge.sum() == 2 * 128  # two columns of 16 m
    assert (wx[edge] == 0.125).all() and (wy[edge] == 0.125).all()  # at the resolution
    assert ((e[edge, 0] == 6) | (e[edge, 1] == 6)).all()  # along x = 6, on either side
    split = (wx < 0.5) | (wy < 0.5)
    assert (e[split, 0] >= 5.5).all() and (e[split, 1] <= 6.5).all()  # only beside x = 6
    assert (wx[~split] == 0.5).all() and not (edge & (wx > 0.125)).any()
    # Every leaf has a run, and each row lies in its leaf; spent: 32² + 64·3 + 128·3 < budget.
    assert (n >= 1).all() and int(n.sum()) == len(b.result) == 1024 + 192 + 384
    p = b.result.initial_pose
    box = e[b.leaf]
    assert ((box[:, 0] <= p[:, 0]) & (p[:, 0] <= box[:, 1])).all()
    assert ((box[:, 2] <= p[:, 1]) & (p[:, 1] <= box[:, 3])).all()
    assert b.n.sum() == len(b.result) and b.rounds == 3
    # The area weighs leaves by their size: 160 m² exactly (a count of leaves would say 50 %).
    a = b.area()
    assert a["area"] == pytest.approx(160) and a["area_low"] < 160 < a["area_high"]
    assert a["box_area"] == pytest.approx(256)
    rate = b.leaf_rate()
    assert (rate[e[:, 1] <= 6] == 1).all() and (rate[e[:, 0] >= 6] == 0).all()
    t = b.table
    assert t.num_rows == len(b.leaves)
    assert np.sum(np.multiply(t["x_width"], t["y_width"])) == pytest.approx(256)
    # Reproducible to the bit for a seed; another seed draws other refinement starts.
    again = evs.basin(PAPER, BOX, paths=0, seed=5, **kw)
    other = evs.basin(PAPER, BOX, paths=0, seed=6, **kw)
    assert np.array_equal(again.leaves, b.leaves)
    assert np.array_equal(again.leaf_counts, b.leaf_counts)
    assert np.array_equal(again.result.initial_pose, p)
    assert not np.array_equal(other.result.initial_pose, p)
    # The figure draws one rectangle per leaf, in both panels.
    from matplotlib.collections import PolyCollection

    fig = b.plot()
    polys = [c for a_ in fig.axes[:2] for c in a_.collections if isinstance(c, PolyCollection)]
    assert [len(c.get_paths()) for c in polys] == [len(b.leaves)] * 2


def test_refinement_stops_at_the_budget_and_at_a_coarser_resolution_per_coordinate() -> None:
    short = evs.basin(
        PAPER, BOX, cells=32, heading="world", resolution=0.125, budget=1300, progress=False
    )
    assert len(short.result) <= 1300 and short.refined
    e, edge = short.leaf_bounds(), short.boundary()
    assert (e[edge, 1] - e[edge, 0] > 0.125).any()  # the budget ran out first
    assert short.area()["area_low"] < 160 < short.area()["area_high"]
    # Finer in x only: y keeps its 0.5 m, each split makes two children, not four.
    xs = evs.basin(
        PAPER, BOX, cells=32, heading="world", resolution=(0.125, 0.5), budget=6000,
        progress=False, paths=0,
    )  # fmt: skip
    e, edge = xs.leaf_bounds(), xs.boundary()
    assert xs.depth == (2, 0) and (e[:, 3] - e[:, 2] == 0.5).all()
    assert (e[edge, 1] - e[edge, 0] == 0.125).all()
    assert len(xs.result) == 1024 + 64 + 64  # one new start per new child
    assert xs.area()["area"] == pytest.approx(160)
    with pytest.raises(evs.InvalidParameterError, match="resolution = 0"):
        evs.basin(PAPER, BOX, resolution=0)
    with pytest.raises(evs.InvalidParameterError, match="resolution = 'fine'"):
        evs.basin(PAPER, BOX, resolution="fine")


def test_basin_sobol_starts_and_sampled_coordinates_are_reproducible() -> None:
    kw = dict(cells=8, starts="sobol", per_cell=4, sampled={"theta": (-0.3, 0.3)}, progress=False)
    a = evs.basin(PAPER, BOX, seed=3, **kw)
    b = evs.basin(PAPER, BOX, seed=3, **kw)
    c = evs.basin(PAPER, BOX, seed=4, **kw)
    assert np.array_equal(a.result.initial_pose, b.result.initial_pose)
    assert np.array_equal(a.result.final_pose, b.result.final_pose)
    assert np.array_equal(a.counts, b.counts)
    assert not np.array_equal(a.result.initial_pose, c.result.initial_pose)
    assert a.counts.sum() == 8 * 8 * 4
    off = a.result.initial_pose[:, 2] - np.arctan2(
        3 - a.result.initial_pose[:, 1], 6 - a.result.initial_pose[:, 0]
    )
    assert (np.abs(off) <= 0.3 + 1e-12).all() and np.ptp(off) > 0.3  # theta sampled


def test_basin_writes_its_table_config_figure_and_trajectories(tmp_path: Path) -> None:
    b = evs.basin(PAPER, BOX, cells=8, heading="world", progress=False)
    paths = b.save(tmp_path)
    assert {p.name for p in paths} == {
        "basin.parquet", "basin.json", "basin.png", "results.parquet"
    }  # fmt: skip
    table = pq.read_table(tmp_path / "basin.parquet")
    assert table.num_rows == 64 and {"x", "y", "n", "convergence_rate"} <= set(table.column_names)
    assert {"convergence_rate_low", "convergence_rate_high", "target_lost_rate"} <= set(
        table.column_names
    )
    meta = json.loads((tmp_path / "basin.json").read_text())
    assert meta["config"]["axes"] == {"x": [-4.0, 12.0], "y": [-5.0, 11.0]}
    assert meta["area"] == pytest.approx(b.area()["area"])
    assert meta["timing"]["cpu_sweeps_s"] <= meta["timing"]["cpu_total_s"]
    assert len(evs.SweepResult.load(tmp_path / "results.parquet")) == 64


def test_basin_of_a_stack() -> None:
    b = evs.basin(evs.StackScenario.paper(), BOX, cells=6, heading="target", progress=False)
    assert (b.rate() == 1).all()
    theta = evs.basin(
        PAPER, {"x": (-4.0, 2.0), "theta": (-0.4, 0.4)}, cells=4, fixed={"y": 3.0},
        progress=False,
    )  # fmt: skip
    assert b.counts.shape == (6, 6, 5) and theta.coordinates == ("x", "theta")
    assert (theta.result.initial_pose[:, 1] == 3.0).all()


# -- sensitivity --


def test_sobol_indices_of_an_outcome_that_depends_on_one_input() -> None:
    # Facing the target, the bearing error is 0: the convergence time depends on k2 alone
    # (the range error decays as e^(-k2 t)), not on k1 nor on min_range (no collision).
    r = evs.sensitivity(
        FACING,
        {"gain_k1": (0.5, 2.0), "gain_k2": (0.5, 2.0), "min_range": (0.0, 0.5)},
        "convergence_time",
        n=64,
        starts_per_sample=1,
        progress=False,
    )
    st_k1, st_k2, st_range = r.ST
    assert st_k2 == pytest.approx(1.0, abs=0.1) and r.S1[1] == pytest.approx(1.0, abs=0.2)
    assert abs(st_k1) < 0.02 and abs(st_range) < 0.02
    assert r.headline()["largest_total"] == "gain_k2"
    # min_range is a scenario field: one sweep per value it takes (the rows share values).
    assert r.config["sweeps"] == len(np.unique(r.X[:, 2])) < len(r.Y)
    assert len(r.Y) == 64 * (3 + 2)
    # The figure's y range holds every interval, ST's too: push ST − conf below S1 − conf.
    import dataclasses

    low = dataclasses.replace(r, ST=np.array([-0.3, 1.0, 0.0]), ST_conf=np.array([0.2, 0.3, 0]))
    lo, hi = low.plot().axes[0].get_ylim()
    assert lo <= -0.5 < (low.S1 - low.S1_conf).min() and hi >= 1.3


def test_each_row_of_the_sample_gets_the_outcome_of_its_own_inputs() -> None:
    # The rows are grouped by their scenario-level inputs into sweeps and scattered back:
    # row r's outcome must be that of a direct sweep with row r's min_range, gains and start.
    starts = np.array([[0.0, 0.0, 0.3], [1.0, -1.0, 0.6]])
    r = evs.sensitivity(
        PAPER,
        {"gain_k1": (0.5, 2.0), "min_range": (0.0, 0.5), "initial_pose_theta": (0.2, 0.6)},
        "convergence_time",
        n=4,
        initial_poses=starts,
        starts_per_sample=2,
        progress=False,
    )
    for row in (0, 7, len(r.Y) - 1):
        k1, min_range, theta = r.X[row]
        poses = starts.copy()
        poses[:, 2] = theta
        gains = np.array([[k1, 1.0], [k1, 1.0]])
        res = evs.sweep(PAPER.replace(min_range=min_range), poses, gains, progress=False)
        assert r.Y[row] == np.mean(OUTCOMES["convergence_time"](res))


def test_sensitivity_reproducible_saved_and_per_sample_averaged(tmp_path: Path) -> None:
    kw = dict(
        n=8, initial_poses=samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.3),
        starts_per_sample=4, progress=False, seed=1,
    )  # fmt: skip
    inputs = {"gain_k1": (0.5, 2.0), "initial_pose_theta": (-0.2, 0.2)}
    a = evs.sensitivity(PAPER, inputs, "final_error", **kw)
    b = evs.sensitivity(PAPER, inputs, "final_error", **kw)
    assert np.array_equal(a.Y, b.Y) and np.array_equal(a.ST, b.ST, equal_nan=True)
    assert a.config["sweeps"] == 1  # every input is per trajectory: one sweep
    paths = a.save(tmp_path)
    assert {p.name for p in paths} >= {"sensitivity.parquet", "sensitivity.png", "samples.parquet"}
    assert pq.read_table(tmp_path / "sensitivity.parquet").column("input").to_pylist() == list(
        inputs
    )
    assert json.loads((tmp_path / "sensitivity.json").read_text())["outcome"] == "final_error"


def test_sensitivity_intervals_are_reproducible_with_seed_0() -> None:
    # SALib's analyze.sobol leaves its bootstrap unseeded for seed=0; evs passes it a
    # nonzero seed derived from the analysis's.
    inputs = {"gain_k1": (0.5, 2.0), "gain_k2": (0.5, 2.0)}
    kw = dict(n=16, starts_per_sample=1, progress=False, seed=0)
    a = evs.sensitivity(PAPER, inputs, "convergence_time", **kw)
    b = evs.sensitivity(PAPER, inputs, "convergence_time", **kw)
    assert np.array_equal(a.S1_conf, b.S1_conf) and np.array_equal(a.ST_conf, b.ST_conf)


def test_sensitivity_of_a_stack_with_sampled_starts_and_gains() -> None:
    # The stack's gain is a scalar: an isotropic gain sampler's rows arrive as scalars, the
    # same for every row of SALib's sample; "gain" is the stack's field by its dotted key.
    r = evs.sensitivity(
        evs.StackScenario.paper(),
        {"initial_pose_x": (-2.0, 2.0), "gain": (0.5, 2.0)},
        "convergence_time",
        n=4,
        starts_per_sample=4,
        initial_poses=samplers.Annulus(radius=(1.0, 5.0)),
        progress=False,
    )
    assert len(r.Y) == 4 * 4 and np.isfinite(r.Y).all()
    s = evs.sensitivity(
        evs.StackScenario.paper(),
        {"initial_pose_x": (-2.0, 2.0)},
        "final_error",
        n=4,
        starts_per_sample=4,
        gains=samplers.LogUniformGain(k1=(0.5, 2.0)),
        progress=False,
    )
    assert s.config["sweeps"] == 1


def test_an_outcome_no_input_changes_warns_and_has_no_indices() -> None:
    with pytest.warns(RuntimeWarning, match="the same"):
        r = evs.sensitivity(
            FACING, {"gain_k1": (0.5, 2.0)}, "converged", n=4, starts_per_sample=1,
            progress=False,
        )  # fmt: skip
    assert np.isnan(r.ST).all()


def test_integer_fields_are_rounded() -> None:
    sc = PAPER.replace(timing=evs.Timing(control_period=0.05, latency=0))
    r = evs.sensitivity(
        sc, {"timing.latency": (0, 3)}, "convergence_time", n=4, starts_per_sample=1,
        progress=False,
    )  # fmt: skip
    assert r.config["sweeps"] <= 4  # the rows share at most the four latencies 0..3


# -- gain design --


def test_tune_beats_a_bad_first_gain_on_a_tiny_budget() -> None:
    starts = samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.3)
    t = evs.tune(
        PAPER, initial_poses=starts, n=32, trials=6, validate_n=64, progress=False,
        initial={"k1": 0.1, "k2": 0.1},  # e^-2 in the 20 s: never within the tolerance
    )  # fmt: skip
    first = t.history[0]
    assert first["k1"] == 0.1 and first["k2"] == 0.1 and first["value"] == 0.0
    assert t.best_value > 0.5 and t.best_value == max(h["value"] for h in t.history)
    assert t.validation["tuned"]["convergence_rate"] > 0.5
    assert t.validation["baseline"]["gain"] == [[1.0, 0.0], [0.0, 1.0]]
    assert t.validation["tuned"]["n"] == 64


def test_tune_constraints_decide_success_and_are_reproducible(tmp_path: Path) -> None:
    starts = samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.3)
    kw = dict(initial_poses=starts, n=16, trials=4, validate_n=16, progress=False, seed=2)
    none = evs.tune(PAPER, constraints={"min_range": (">=", 100.0)}, **kw)
    assert all(h["value"] == 0 for h in none.history)  # no run stays 100 m away
    assert none.validation["baseline"]["constraint_violations"] == 16
    a = evs.tune(PAPER, objective="convergence_time", gain="full", **kw)
    b = evs.tune(PAPER, objective="convergence_time", gain="full", **kw)
    assert a.history == b.history and a.best_gain == b.best_gain
    assert np.array(a.best_gain).shape == (2, 2)
    paths = a.save(tmp_path)
    assert {p.name for p in paths} == {
        "tune.parquet", "tune.json", "tune.png", "tuned.parquet", "baseline.parquet"
    }  # fmt: skip
    assert pq.read_table(tmp_path / "tune.parquet").num_rows == 4


def test_tune_a_stacks_diagonal_gain() -> None:
    starts = samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.3)
    t = evs.tune(
        evs.StackScenario.paper(), initial_poses=starts, n=16, trials=4, validate_n=16,
        progress=False, initial={"k1": 0.1, "k2": 0.1},
    )  # fmt: skip
    assert t.history[0]["value"] == 0 and t.best_value == 1.0
    assert t.validation["baseline"]["gain"] == 1.0  # the stack's scalar K = I
    with pytest.raises(evs.InvalidParameterError, match="gain = 'full'"):
        evs.tune(evs.StackScenario.paper(), gain="full")


def test_tune_by_default_draws_fresh_starts_around_the_scenarios_start() -> None:
    t = evs.tune(PAPER, n=16, trials=2, validate_n=32, progress=False)
    # The paper's start (0, 0, 0) is 6.7 m from the target, 0.46 rad off facing it: an
    # annulus of 3.4 to 10.1 m, headings within 0.46 rad of facing the target.
    d, off = math.hypot(6, 3), math.atan2(3, 6)
    assert t.config["initial_poses"] == {
        "sampler": "annulus", "radius": [d / 2, 1.5 * d], "heading_spread": off,
        "angle": [-math.pi, math.pi], "center": None,
    }  # fmt: skip
    s = t.starts
    assert s.shape == (16, 3) and len(np.unique(s, axis=0)) == 16  # not one start 16 times
    r = np.hypot(s[:, 0] - 6, s[:, 1] - 3)
    assert ((d / 2 <= r) & (r <= 1.5 * d)).all()
    fresh = t.results["tuned"].initial_pose
    assert np.array_equal(fresh, t.results["baseline"].initial_pose) and len(fresh) == 32
    assert not (fresh[:, None, :] == s[None, :, :]).all(axis=2).any()  # no start reused
    # A spatial stack: a box around its start.
    square = [(2.0, 0.5, 0.3), (2.0, -0.5, 0.3), (2.0, -0.5, -0.3), (2.0, 0.5, -0.3)]
    points = [evs.ImagePoint(i) for i in range(4)]
    sc = evs.StackScenario(
        evs.Stack(evs.Robot.free_flyer(), square, points),
        initial_pose=(-0.5, 0.3, 0.2, 0.1, -0.1, 0.3), desired_pose=[0.0] * 6, duration=4.0,
    )  # fmt: skip
    box = evs.analysis.default_starts(sc)
    assert isinstance(box, samplers.SpatialBox)
    h = math.dist((-0.5, 0.3, 0.2), square[0]) / 4
    assert box.low == pytest.approx((-0.5 - h, 0.3 - h, 0.2 - h))
    assert box.high == pytest.approx((-0.5 + h, 0.3 + h, 0.2 + h))
    assert box.rotation_spread == pytest.approx(math.hypot(0.1, 0.1, 0.3))  # holds the start
    s = evs.tune(sc, n=4, trials=1, validate_n=4, progress=False).starts
    assert s.shape == (4, 6) and len(np.unique(s, axis=0)) == 4


def test_tune_an_array_of_starts_must_hold_the_fresh_ones_too() -> None:
    rows = samplers.Annulus(radius=(1.0, 6.0)).sample(24, seed=1, scenario=PAPER)
    t = evs.tune(PAPER, initial_poses=rows, n=16, trials=2, validate_n=8, progress=False)
    assert np.array_equal(t.starts, rows[:16])
    assert np.array_equal(t.results["tuned"].initial_pose, rows[16:])
    assert t.config["initial_poses"] == {"array": [24, 3]}
    for n, v in ((32, 8), (16, 9)):  # fewer rows than n, or than n + validate_n
        with pytest.raises(evs.InvalidParameterError, match=rf"shape \(24, 3\).*{n + v} rows"):
            evs.tune(PAPER, initial_poses=rows, n=n, trials=1, validate_n=v, progress=False)


def test_tune_an_adaptive_gain_with_cma_es() -> None:
    t = evs.tune(
        FACING, gain="adaptive", sampler="cmaes", n=4, trials=3, validate_n=4, progress=False,
        bounds={"lambda_inf": (0.5, 1.0), "lambda_0": (1.0, 4.0), "slope_0": (1.0, 10.0)},
    )  # fmt: skip
    assert set(t.best_gain) == {"lambda_0", "lambda_inf", "slope_0"}


# -- comparison --


def test_compare_runs_the_same_starts_under_each_law(tmp_path: Path) -> None:
    sc = PAPER.replace(camera=evs.Camera(fov=1.05), min_range=0.25, tolerance=0.02)
    starts = samplers.Annulus(radius=(1.0, 6.0), heading_spread=0.45)
    c = evs.compare(sc, starts, laws=["evs", "ibvs", "barrier"], n=64, progress=False)
    poses = [r.initial_pose for r in c.results.values()]
    assert all(np.array_equal(poses[0], p) for p in poses)
    rows = c.rows()
    assert [r["variant"] for r in rows] == ["evs", "ibvs", "barrier"]
    for r in rows:
        assert sum(r[s] for s in evs.STATUSES) == r["n"] == 64
        assert r["convergence_rate_low"] <= r["convergence_rate"] <= r["convergence_rate_high"]
    again = evs.compare(sc, starts, laws=["evs", "ibvs", "barrier"], n=64, progress=False)
    assert again.rows() == rows
    assert "barrier" in c.table_text()
    paths = c.save(tmp_path)
    assert {p.name for p in paths} >= {"compare.parquet", "compare.png", "ibvs.parquet"}
    meta = json.loads((tmp_path / "compare.json").read_text())  # as docs/analyses.md says
    assert set(meta) == {"analysis", "config", "timing", "table", "scenarios"}
    assert set(meta["scenarios"]) == {"evs", "ibvs", "barrier"} and len(meta["table"]) == 3
    stacks = evs.compare(
        {"exact": evs.StackScenario.paper(), "paper": PAPER}, starts, n=16, progress=False
    )
    np.testing.assert_allclose(
        stacks.results["exact"].final_pose, stacks.results["paper"].final_pose, atol=1e-6
    )


# -- bad input: typed evs errors that name the value --


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: evs.basin(PAPER, {"x": (0, 1), "q": (0, 1)}), "unknown coordinate 'q'"),
        (lambda: evs.basin(PAPER, {"x": (1, 1), "y": (0, 1)}), r"bounds of x.*low = 1 .*< high"),
        (lambda: evs.basin(PAPER, {"x": (2, 1), "y": (0, 1)}), "bounds of x"),
        (lambda: evs.basin(PAPER, BOX, budget=0), "budget = 0"),
        (lambda: evs.basin(PAPER, BOX, cells=4, budget=8), "budget = 8"),
        (lambda: evs.basin(PAPER, BOX, per_cell=3), "per_cell = 3"),
        (lambda: evs.basin(PAPER, BOX, starts="halton"), "'halton'"),
        (lambda: evs.basin(PAPER, BOX, fixed={"x": 1.0}), "'x' is both"),
        (lambda: evs.sensitivity(PAPER, {"gain_k1": (0, 1)}, "speed"), "unknown outcome 'speed'"),
        (lambda: evs.sensitivity(PAPER, {"gain_k1": (2, 1)}), "bounds of gain_k1"),
        (lambda: evs.sensitivity(PAPER, {"camera.zoom": (0, 1)}), "'camera.zoom'"),
        (lambda: evs.sensitivity(PAPER, {"initial_pose_w": (0, 1)}), "'initial_pose_w'"),
        (lambda: evs.sensitivity(PAPER, {"gain_k1": (0, 1)}, n=6), "n = 6"),
        (lambda: evs.tune(PAPER, constraints={"speed": ("<=", 1)}), "unknown column 'speed'"),
        (lambda: evs.tune(PAPER, constraints={"min_range": ("==", 1)}), "min_range"),
        (lambda: evs.tune(PAPER, bounds={"k3": (1, 2)}), "unknown gain parameter 'k3'"),
        (lambda: evs.tune(PAPER, bounds={"k1": (3, 2)}), "bounds of k1"),
        (lambda: evs.tune(PAPER, trials=0), "trials = 0"),
        (lambda: evs.tune(PAPER, initial={"k1": "fast"}), "initial k1 = 'fast'"),
        (lambda: evs.tune(PAPER, objective="speed"), "unknown objective 'speed'"),
        (lambda: evs.compare(PAPER, laws=["pid"], n=4), "unknown law 'pid'"),
        (lambda: evs.compare(PAPER, n=4), "needs laws"),
    ],
)
def test_bad_input_is_a_typed_error_naming_the_value(call, match: str) -> None:
    with pytest.raises(evs.InvalidParameterError, match=match):
        call()


def test_outcomes_are_sweep_result_columns() -> None:
    res = evs.sweep(PAPER, np.array([[0.0, 0.0, 0.4], [1.0, 0.0, 0.3]]), progress=False)
    assert set(OUTCOMES) >= {"converged", "convergence_time", "final_error", "peak_input"}
    np.testing.assert_array_equal(OUTCOMES["peak_input"](res), res.peak_input.max(axis=1))
    np.testing.assert_array_equal(
        OUTCOMES["final_error"](res), np.linalg.norm(res.final_error, axis=1)
    )


# -- the TOML files and the CLI --


@pytest.mark.parametrize("kind", config.ANALYSES)
def test_every_shipped_analysis_example_parses(kind: str) -> None:
    cfg = config.load(EXAMPLES / f"{kind}.toml", kind)
    assert cfg.kind == kind and set(cfg.options) <= set(config.KEYS[kind])


SMALL_BASIN = """\
# A small basin
[scenario]
min_range = 0.25

[basin]
axes = { x = [-4.0, 12.0], y = [-5.0, 11.0] }
cells = [8, 8]
heading = "world"
"""


def evs_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "evs", *args], cwd=cwd, capture_output=True, text=True,
        timeout=300, env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"},
    )  # fmt: skip


def test_cli_basin_writes_results_and_refuses_to_overwrite(tmp_path: Path) -> None:
    (tmp_path / "b.toml").write_text(SMALL_BASIN)
    proc = evs_cli("basin", "b.toml", "--out", "out", "--no-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "evs basin b.toml: A small basin" in proc.stdout and "area " in proc.stdout
    assert "analysis overhead" in proc.stdout
    for name in ("basin.parquet", "basin.json", "basin.png", "results.parquet"):
        assert (tmp_path / "out" / name).is_file()
    again = evs_cli("basin", "b.toml", "--out", "out", cwd=tmp_path)
    assert again.returncode == 2 and "--force" in again.stderr


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (SMALL_BASIN.replace("cells", "cellz"), "basin.cellz"),
        (SMALL_BASIN.replace('heading = "world"', "budget = 0"), "budget = 0"),
        (SMALL_BASIN.replace("x = [-4.0", "w = [-4.0"), "unknown coordinate 'w'"),
        ("[scenario]\n", r"no \[basin\] table"),
        (SMALL_BASIN + "\n[tune]\ntrials = 3\n", r"\[tune\] is the table of `evs tune`"),
    ],
)
def test_cli_errors_name_the_key_or_value(tmp_path: Path, text: str, match: str) -> None:
    import re

    (tmp_path / "b.toml").write_text(text)
    proc = evs_cli("basin", "b.toml", "--out", "out", "--no-progress", cwd=tmp_path)
    assert proc.returncode == 2 and re.search(match, proc.stderr), proc.stderr
    assert proc.stderr.startswith("evs: error: b.toml: ")


def test_cli_compare_variants_from_dotted_keys(tmp_path: Path) -> None:
    (tmp_path / "c.toml").write_text(
        "[sweep]\nn = 32\n[initial_poses]\nsampler = 'annulus'\nradius = [1.0, 6.0]\n"
        "heading_spread = 0.3\n[compare.variants.current]\n'scenario.interaction' = 'current'\n"
        "[compare.variants.desired]\n'scenario.interaction' = 'desired'\n"
    )
    proc = evs_cli("compare", "c.toml", "--out", "out", "--no-progress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((tmp_path / "out" / "compare.json").read_text())
    assert [r["variant"] for r in meta["table"]] == ["current", "desired"]
    assert meta["scenarios"]["desired"]["interaction"] == "desired"


def test_example_of_an_analysis_names_its_verb(tmp_path: Path) -> None:
    proc = evs_cli("example", "tune", "--out", ".", cwd=tmp_path)
    assert proc.returncode == 0 and "run it with: evs tune" in proc.stdout


def test_no_warning_from_the_analyses_imports() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        import evs.analysis  # noqa: F401


def test_save_into_an_unusable_directory_is_a_typed_error_naming_it(tmp_path: Path) -> None:
    b = evs.basin(PAPER, BOX, cells=2, heading="world", progress=False, paths=0)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    for out in (blocker, blocker / "sub"):
        with pytest.raises(evs.CheckpointIOError, match=str(blocker)):
            b.save(out)
