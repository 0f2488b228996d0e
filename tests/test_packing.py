"""Bidisperse gravity packings: composition, density, contacts, support, kernel reference."""

import numpy as np
import pytest

from imaging.errors import ImagingError
from imaging.packing import _forces, bidisperse_packing, contacts

R_SMALL = 0.0025
TOL = 0.005 * R_SMALL  # the brief's contact tolerance: 0.5% of the small radius


@pytest.fixture(scope="module")
def pk():
    return bidisperse_packing(width_m=0.20, height_m=0.10, rng=11)


def test_composition_is_3_to_2_by_weight(pk):
    d = np.array(pk.diameters_m)
    n = np.bincount(pk.size_class, minlength=2)
    share_small = n[0] * d[0] ** 2 / (n[0] * d[0] ** 2 + n[1] * d[1] ** 2)
    # rounding the two counts to integers moves the share by at most half a rod of each
    # class: 0.5 * 0.81 / (n_large * 0.81) ~ 0.3% for ~110 large rods; allow 1%
    assert share_small == pytest.approx(0.6, abs=0.01)
    # ~4.86 small rods per large one follows from 3:2 by weight and (9/5)^2
    assert n[0] / n[1] == pytest.approx(1.5 * (9 / 5) ** 2, rel=0.05)
    assert np.allclose(pk.r_m[pk.size_class == 0], 0.0025)
    assert np.allclose(pk.r_m[pk.size_class == 1], 0.0045)
    assert 500 < len(pk.r_m) < 650  # ~600 rods in 20 x 10 cm


def test_packing_fraction_near_0_8(pk):
    area = np.pi * np.sum(pk.r_m ** 2)
    assert pk.fraction == pytest.approx(area / (pk.width_m * np.max(pk.xy_m[:, 1] + pk.r_m)))
    assert 0.75 <= pk.fraction <= 0.85
    # the bulk (below the rough top) of a random bidisperse disc packing is ~0.82-0.85
    assert 0.78 <= pk.fraction_bulk <= 0.86


def test_inside_box_and_no_overlap(pk):
    x, y = pk.xy_m.T
    r = pk.r_m
    assert np.all(x - r >= -TOL) and np.all(x + r <= pk.width_m + TOL)
    assert np.all(y - r >= -TOL) and np.all(y + r <= 0.10 + 1e-12)
    pairs, gaps, _ = contacts(pk.xy_m, pk.r_m, pk.width_m, TOL)
    assert gaps.min() > -TOL
    assert pk.max_overlap_m < TOL
    # brute force: no pair overlaps by more than the tolerance anywhere
    d = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) - r[:, None] - r[None]
    np.fill_diagonal(d, np.inf)
    assert d.min() > -TOL


def test_every_disc_supported(pk):
    pairs, _, walls = contacts(pk.xy_m, pk.r_m, pk.width_m, TOL)
    n = len(pk.r_m)
    nc = np.bincount(pairs.ravel(), minlength=n) + walls.sum(axis=1)
    on_floor = walls[:, 2]
    y = pk.xy_m[:, 1]
    # nothing floats: each disc touches the floor or a disc whose centre is lower
    lower = np.zeros(n, bool)
    i, j = pairs.T
    lower[i[y[j] < y[i]]] = True
    lower[j[y[i] < y[j]]] = True
    assert np.all(on_floor | lower)
    # a frictionless disc settled under gravity is in equilibrium on >= 2 contacts, or on
    # the floor, or balanced on one contact straight below it; allow 5 deg (well inside
    # the 16 deg friction cone of the real rods)
    single = np.where((nc < 2) & ~on_floor)[0]
    for b in single:
        m = (pairs == b).any(axis=1)
        other = pairs[m].ravel()
        other = other[other != b]
        v = pk.xy_m[other] - pk.xy_m[b]
        assert len(other) == 1
        assert np.degrees(np.arctan2(abs(v[0, 0]), -v[0, 1])) < 5.0
    assert len(single) <= 0.01 * n
    # dense: mean contact number of a jammed frictionless pile is close to 4
    assert 3.6 < nc.mean() < 4.6


def test_deterministic_for_a_seed():
    a = bidisperse_packing(width_m=0.06, height_m=0.04, rng=3)
    b = bidisperse_packing(width_m=0.06, height_m=0.04, rng=np.random.default_rng(3))
    c = bidisperse_packing(width_m=0.06, height_m=0.04, rng=4)
    assert np.array_equal(a.xy_m, b.xy_m) and np.array_equal(a.size_class, b.size_class)
    assert not np.array_equal(a.xy_m, c.xy_m)


def test_bad_input():
    with pytest.raises(ImagingError):
        bidisperse_packing(width_m=0.01, height_m=0.10)
    with pytest.raises(ImagingError):
        bidisperse_packing(diameters_m=(0.005, 0.009), mass_ratio=(1, 2, 3))
    with pytest.raises(ImagingError):
        bidisperse_packing(target_fraction=0.95)


def _forces_reference(x, y, r, m, width, ceil, g):
    """Plain NumPy O(N^2) version of the packing force kernel."""
    dx = x[None, :] - x[:, None]
    dy = y[None, :] - y[:, None]
    d = np.hypot(dx, dy)
    np.fill_diagonal(d, np.inf)
    ov = np.clip(r[:, None] + r[None, :] - d, 0, None)
    with np.errstate(invalid="ignore", divide="ignore"):
        fx = -np.nansum(np.where(ov > 0, ov * dx / d, 0.0), axis=1)
        fy = -np.nansum(np.where(ov > 0, ov * dy / d, 0.0), axis=1)
    fx += np.clip(r - x, 0, None) - np.clip(x + r - width, 0, None)
    fy += np.clip(r - y, 0, None) - np.clip(y + r - ceil, 0, None) - m * g
    walls = np.r_[np.clip(r - x, 0, None), np.clip(x + r - width, 0, None), np.clip(r - y, 0, None)]
    return fx, fy, max(ov.max(), walls.max())


@pytest.mark.parametrize("seed", [0, 1])
def test_force_kernel_matches_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    n = 300
    width = 40.0
    r = np.where(rng.uniform(size=n) < 0.8, 1.0, 1.8)
    x = rng.uniform(-0.5, width + 0.5, n)
    y = rng.uniform(-0.5, 30.0, n)
    m = r * r
    fx = np.zeros(n)
    fy = np.zeros(n)
    cell = 2.0 * r.max() * 1.0001
    head = np.empty(2000, np.int64)
    nxt = np.empty(n, np.int64)
    maxov = _forces(x, y, r, m, width, 28.0, 1e-3, fx, fy, cell, head, nxt)
    rfx, rfy, rmax = _forces_reference(x, y, r, m, width, 28.0, 1e-3)
    assert np.allclose(fx, rfx, atol=1e-12) and np.allclose(fy, rfy, atol=1e-12)
    assert maxov == pytest.approx(rmax)
    assert np.abs(fx).max() > 0.1  # the random configuration does overlap
