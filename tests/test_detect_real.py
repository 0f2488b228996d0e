"""Detection on real public photos (../shared/real_images; skipped where absent).

The reference positions are other tools' outputs, not exact truth: p-tracker's grain
list for the Schneebeli rods, MATLAB imfindcircles (PeGS2) for the photoelastic discs.
"""

from __future__ import annotations

import numpy as np
import pytest

from imaging.detect import detect
from imaging.io import read_image

pytestmark = pytest.mark.real_images


def test_schneebeli_rods_free_sizes(real_images):
    folder = real_images / "ptracker_schneebeli_rods"
    img = read_image(folder / "TEST01.tiff")
    ref = np.loadtxt(folder / "recentered.data", skiprows=1)  # x y rot radius, 0-based px
    res = detect(img, free_sizes=True)
    for x, y, _rot, r in ref:
        d = np.hypot(res.xy_px[:, 0] - x, res.xy_px[:, 1] - y)
        i = int(np.argmin(d))
        assert d[i] <= 1.5, (x, y, d[i])
        assert abs(res.r_px[i] - r) <= 2.0, (x, y, r, res.r_px[i])
    # several sizes, not the nominal two: the listed radii span 28.5 .. 72 px
    assert len(res.class_diameters_m) >= 3


@pytest.mark.parametrize("frame", [1, 2, 3, 4])
def test_pegs2_photoelastic_discs(real_images, frame):
    folder = real_images / "pegs2_photoelastic"
    # the "*.jpg" files hold TIFF data: read_image goes by content
    img = read_image(folder / f"Step09-000{frame}.jpg")
    ref = np.loadtxt(folder / f"Step09-000{frame}_centers.txt", delimiter=",")
    ref_xy = ref[:, :2] - 1.0  # MATLAB's 1-based pixel coordinates
    res = detect(img, free_sizes=True)
    assert len(ref_xy) == 29
    d = np.array([np.min(np.hypot(res.xy_px[:, 0] - x, res.xy_px[:, 1] - y)) for x, y in ref_xy])
    assert np.all(d < 5.0), d  # every listed disc found
    assert np.sqrt(np.mean(d**2)) <= 1.5, d
    # nothing else is taken for a disc (frame, the empty top of the cell)
    assert len(res) == 29
