"""Tracking on a real pair of Schneebeli-rod photos (p-tracker TEST01 -> TEST02).

There is no ground truth: the pair is tracked forwards and backwards, and the backward
motion must undo the forward one.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from imaging.io import read_image
from imaging.track import Rods, detect_rods, track

pytestmark = pytest.mark.real_images


def _load(real_images):
    d = real_images / "ptracker_schneebeli_rods"
    listed = np.loadtxt(d / "recentered.data", skiprows=1)  # x_px y_px rot_rad radius_px
    return read_image(d / "TEST01.tiff"), read_image(d / "TEST02.tiff"), listed


def _forward_backward(a, b, rods):
    fwd = track(a, b, rods)
    ok = fwd.linked
    back = track(b, a, Rods(xy_px=fwd.xy1_px[ok], r_px=rods.r_px[ok]))
    assert back.linked.all(), f"not linked backwards: {back.status}"
    assert np.all(np.abs(fwd.d_px[ok] + back.d_px) <= 0.05)
    assert np.all(np.abs(fwd.dtheta_deg[ok] + back.dtheta_deg) <= 0.2)
    return fwd


def test_listed_rods_forward_backward(real_images):
    a, b, listed = _load(real_images)
    fwd = _forward_backward(a, b, Rods(xy_px=listed[:, :2], r_px=listed[:, 3]))
    assert fwd.linked.all(), f"not linked: {fwd.status}"


def test_detected_rods_forward_backward(real_images):
    a, b, listed = _load(real_images)
    rods, _det = detect_rods(a, free_sizes=True, diameters_cm=None)
    fwd = _forward_backward(a, b, rods)
    dist, j = cKDTree(rods.xy_px).query(listed[:, :2])
    assert np.all(dist < 2.0), "detection missed a listed rod"
    assert fwd.linked[j].all(), f"listed rods not linked: {fwd.status[j]}"
