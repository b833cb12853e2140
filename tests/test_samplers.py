"""`evs.samplers`: the distributions they promise, and that they are counter-based (row i
depends only on (seed, i)), which is what makes a sweep reproducible whatever its chunking."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import evs
from evs import samplers as S

SC = evs.Scenario.paper()  # target (6, 3)
B = S.BLOCK


def wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def heading_offset(p: np.ndarray, target=(6.0, 3.0)) -> np.ndarray:
    """The start's heading minus the bearing from the start to the target."""
    return wrap(p[:, 2] - np.arctan2(target[1] - p[:, 1], target[0] - p[:, 0]))


ALL = [
    S.UniformBox(x=(-2, 3), y=(0, 1), theta=(-0.5, 0.5)),
    S.UniformBox(x=(0, 1), y=(0, 1), theta=(-1, 1), heading="target"),
    S.Annulus(radius=(1, 4), heading_spread=0.7),
    S.UniformGain(k1=(0.5, 2), k2=(1, 3)),
    S.LogUniformGain(k1=(0.01, 100)),
]


@pytest.mark.parametrize("sampler", ALL, ids=lambda s: s.name)
def test_chunks_are_slices_of_the_full_draw(sampler):
    n = 2 * B + 123
    full = sampler.sample(n, seed=11, scenario=SC)
    assert full.shape == (n, sampler.width) and full.dtype == np.float64 and full.flags.c_contiguous
    for a, b in [
        (0, 1),
        (5, 17),
        (B - 3, B + 4),
        (B, B),
        (B + 1, 2 * B + 100),
        (2 * B + 122, 2 * B + 123),
    ]:
        assert np.array_equal(sampler.draw(11, a, b, SC), full[a:b]), (a, b)
    # any partition reassembles the same rows
    cuts = [0, 1, 999, B - 1, B + 2, 2 * B + 5, n]
    parts = [sampler.draw(11, a, b, SC) for a, b in itertools.pairwise(cuts)]
    assert np.array_equal(np.concatenate(parts), full)


@pytest.mark.parametrize("sampler", ALL, ids=lambda s: s.name)
def test_seeds_give_different_draws(sampler):
    assert not np.array_equal(
        sampler.sample(50, seed=0, scenario=SC), sampler.sample(50, seed=1, scenario=SC)
    )


def test_pose_and_gain_streams_are_independent():
    # Same seed, same unit ranges: the poses' and the gains' underlying uniforms differ.
    u_pose = S.UniformBox(x=(1, 2), y=(1, 2), theta=(1, 2)).sample(100, seed=3)[:, :2]
    u_gain = S.UniformGain(k1=(1, 2), k2=(1, 2)).sample(100, seed=3)
    assert not np.allclose(u_pose, u_gain)


def test_the_draw_is_pinned():
    # The generation scheme (PCG64 per block of 2**16 rows, SeedSequence([seed, stream, block]))
    # is part of reproducibility across versions: these numbers must never change.
    assert S.UniformBox().sample(2, seed=0).tolist() == [
        [0.2739233746429086, -0.4604265724722594, -2.8841484100105235],
        [-0.9669447289429418, 0.6265404784005448, 2.5934197786078093],
    ]
    assert S.UniformGain(k1=(1, 2), k2=(3, 4)).sample(2, seed=7).tolist() == [
        [1.7701409510034742, 3.1119272443176844],
        [1.1890977332971275, 3.15995526155905],
    ]


def test_box_ranges():
    p = S.UniformBox(x=(-2, 3), y=(0, 1), theta=(-0.5, 0.5)).sample(20000, seed=0)
    for j, (lo, hi) in enumerate([(-2, 3), (0, 1), (-0.5, 0.5)]):
        assert lo <= p[:, j].min() and p[:, j].max() < hi
        assert p[:, j].min() < lo + 0.01 * (hi - lo) and p[:, j].max() > hi - 0.01 * (hi - lo)
        assert abs(p[:, j].mean() - (lo + hi) / 2) < 0.02 * (hi - lo)


def test_box_heading_relative_to_the_target():
    p = S.UniformBox(x=(0, 1), y=(-1, 1), theta=(-0.3, 0.3), heading="target").sample(
        5000, seed=0, scenario=SC
    )
    off = heading_offset(p)
    assert np.all(np.abs(off) <= 0.3 + 1e-12) and off.min() < -0.29 and off.max() > 0.29


def test_annulus_radius_angle_and_heading():
    spread = 1.2
    p = S.Annulus(radius=(1.0, 4.0), heading_spread=spread, angle=(0, math.pi)).sample(
        40000, seed=2, scenario=SC
    )
    d = p[:, :2] - np.array([6.0, 3.0])
    r = np.hypot(d[:, 0], d[:, 1])
    assert np.all((r >= 1.0 - 1e-12) & (r <= 4.0 + 1e-12))
    # uniform by area: r^2 uniform on [1, 16]
    assert abs(np.median(r**2) - 8.5) < 0.2
    phi = np.arctan2(d[:, 1], d[:, 0])
    assert np.all((phi >= -1e-12) & (phi <= math.pi + 1e-12))
    off = heading_offset(p)
    assert np.all(np.abs(off) <= spread + 1e-9) and off.min() < -1.19 and off.max() > 1.19
    assert np.all(np.abs(p[:, 2]) <= math.pi)
    # |offset| < pi/2: the target is in front of the camera at every start
    body_x = np.cos(p[:, 2]) * -d[:, 0] + np.sin(p[:, 2]) * -d[:, 1]
    assert np.all(body_x > 0)


def test_annulus_zero_spread_faces_the_target_and_a_center_overrides_it():
    p = S.Annulus(radius=(2, 2), heading_spread=0.0, center=(0.0, 0.0)).sample(100, seed=0)
    assert np.allclose(np.hypot(p[:, 0], p[:, 1]), 2.0)
    assert np.allclose(heading_offset(p, target=(0.0, 0.0)), 0.0, atol=1e-12)
    with pytest.raises(evs.InvalidParameterError, match="scenario"):
        S.Annulus().sample(3)  # no center and no scenario: which target?


def test_log_uniform_gain_spans_decades_evenly():
    k = S.LogUniformGain(k1=(0.01, 100), k2=(1, 10)).sample(40000, seed=5)
    lk = np.log10(k)
    assert lk[:, 0].min() >= -2 and lk[:, 0].max() < 2 and abs(np.median(lk[:, 0])) < 0.05
    assert lk[:, 1].min() >= 0 and lk[:, 1].max() < 1 and abs(np.median(lk[:, 1]) - 0.5) < 0.02
    iso = S.LogUniformGain(k1=(0.1, 10)).sample(100, seed=5)
    assert np.array_equal(iso[:, 0], iso[:, 1])  # k2 omitted: K = k I


def test_pose_grid_order_and_target_heading():
    g = S.PoseGrid(x=(0, 4, 5), y=(-1, 1, 3), theta=(0, 1, 2))
    assert g.size == 30 and g.shape == (5, 3, 2)
    p = g.sample(None)
    assert p.shape == (30, 3)
    assert p[:4].tolist() == [[0, -1, 0], [0, -1, 1], [0, 0, 0], [0, 0, 1]]  # theta fastest, then y
    assert np.array_equal(g.draw(0, 7, 19), p[7:19])
    assert np.array_equal(np.unique(p[:, 0]), np.linspace(0, 4, 5))
    t = S.PoseGrid(x=(0, 4, 5), y=(0, 2, 3), theta=0.0, heading="target").sample(None, scenario=SC)
    assert np.allclose(heading_offset(t), 0.0, atol=1e-12)
    with pytest.raises(evs.InvalidParameterError, match="30 rows"):
        g.draw(0, 0, 31)


def test_gain_grid():
    g = S.GainGrid(k1=(0.1, 10, 3), k2=(1, 2, 2), log=True)
    k = g.sample(None)
    assert g.size == 6
    assert np.allclose(k, [[0.1, 1], [0.1, 2], [1, 1], [1, 2], [10, 1], [10, 2]])
    iso = S.GainGrid(k1=(1, 3, 3)).sample(None)
    assert np.array_equal(iso, [[1, 1], [2, 2], [3, 3]])


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: S.UniformBox(x=(1, 0)), "x"),
        (lambda: S.UniformBox(theta=(0, math.inf)), "theta"),
        (lambda: S.UniformBox(heading="north"), "heading"),
        (lambda: S.Annulus(radius=(-1, 2)), "radius"),
        (lambda: S.Annulus(heading_spread=4.0), "heading_spread"),
        (lambda: S.UniformGain(k1=(0.0, 1.0)), "k1"),
        (lambda: S.LogUniformGain(k1=(1, 2), k2=(-1, 1)), "k2"),
        (lambda: S.GainGrid(k1=(1, 2, 0)), "count"),
        (lambda: S.PoseGrid(x=(0, 1)), "x"),
    ],
)
def test_bad_parameters_name_the_parameter(make, match):
    with pytest.raises(evs.InvalidParameterError, match=match):
        make()


def test_bad_seed():
    with pytest.raises(evs.InvalidParameterError, match="seed"):
        S.UniformBox().sample(3, seed=-1)


def test_from_config_names_the_key():
    s = S.from_config(
        "pose", {"sampler": "annulus", "radius": [1, 2], "heading_spread": 0.5}, "initial_poses"
    )
    assert s == S.Annulus(radius=(1, 2), heading_spread=0.5)
    with pytest.raises(evs.InvalidParameterError, match=r"initial_poses\.radiuss"):
        S.from_config("pose", {"sampler": "annulus", "radiuss": [1, 2]}, "initial_poses")
    with pytest.raises(evs.InvalidParameterError, match=r"gains\.sampler"):
        S.from_config("gain", {"sampler": "gaussian"}, "gains")
    with pytest.raises(evs.InvalidParameterError, match=r"gains: invalid k1"):
        S.from_config("gain", {"sampler": "uniform", "k1": [2, 1]}, "gains")


def test_samplers_pickle():
    import pickle

    for s in ALL:
        assert pickle.loads(pickle.dumps(s)) == s


def test_an_annulus_whose_area_overflows_is_refused_when_built():
    # r is drawn uniform by area, sqrt(r0² + (r1² - r0²) u): r1² = inf would draw inf starts,
    # refused chunk by chunk and named by a drawn row instead of the sampler's parameter.
    with pytest.raises(evs.InvalidParameterError, match=r"radius.*overflows"):
        S.Annulus(radius=(0.5, 1e308))
    S.Annulus(radius=(0.5, 1e150))  # r1² = 1e300 is finite
