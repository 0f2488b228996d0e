"""Scale, lens calibration from checkerboards, and the pixel <-> physical frame."""

from __future__ import annotations

import numpy as np
import pytest

from imaging.calibrate import PixelFrame, calibrate_lens_checkerboard, find_checkerboard, scale_from_box_width
from imaging.errors import ImagingError
from imaging.lens import LensModel


def _checkerboard_photo(k, shape=(420, 560), square=32.0, offset=(40.0, 50.0), n=(15, 10), ss=3):
    """A checkerboard seen through the lens model ``k`` (exact area sampling, ss x ss)."""
    h, w = shape
    lens = LensModel(*k)
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    acc = np.zeros(shape)
    for dy in sub:
        for dx in sub:
            pts = np.stack([xs + dx, ys + dy], axis=-1)
            ideal = lens.undistort(pts.reshape(-1, 2), shape).reshape(h, w, 2)
            u = (ideal[..., 0] - offset[0]) / square
            v = (ideal[..., 1] - offset[1]) / square
            inside = (u >= 0) & (u < n[0]) & (v >= 0) & (v < n[1])
            black = (np.floor(u) + np.floor(v)) % 2 == 0
            acc += np.where(inside & black, 0.1, 0.9)
    img = (acc / ss**2 * 255).round().astype(np.uint8)
    return img, (n[0] - 1, n[1] - 1)


@pytest.mark.parametrize("k1", [-0.06, 0.04])
def test_checkerboard_recovers_k1(k1):
    img, pattern = _checkerboard_photo((k1, 0.0))
    k1_fit, k2_fit = calibrate_lens_checkerboard([img], pattern, with_k2=False)
    assert k1_fit == pytest.approx(k1, abs=0.004)
    assert k2_fit == 0.0


def _row_bow(corners, pattern):
    """RMS distance of each row of corners from its straight line [px]."""
    out = []
    for row in corners.reshape(pattern[1], pattern[0], 2):
        A = np.column_stack([row[:, 0], np.ones(len(row))])
        res = row[:, 1] - A @ np.linalg.lstsq(A, row[:, 1], rcond=None)[0]
        out.append(np.sqrt(np.mean(res**2)))
    return np.array(out)


def test_checkerboard_corners_undistort_to_a_grid():
    """Corners of a distorted photo, undistorted with the fitted k, lie on straight rows."""
    img, pattern = _checkerboard_photo((-0.05, 0.0))
    raw = find_checkerboard(img, pattern)
    k = calibrate_lens_checkerboard([img], pattern, with_k2=False)
    bow_raw = _row_bow(raw, pattern)
    bow = _row_bow(LensModel(*k).undistort(raw, img.shape), pattern)
    assert bow_raw.max() > 0.6  # the photo's outer rows bow visibly
    # after undistortion only the corner finder's noise (~0.1 px) is left
    assert bow.max() < 0.2
    assert bow.max() < bow_raw.max() / 4


def test_no_checkerboard_raises():
    with pytest.raises(ImagingError, match="checkerboard"):
        calibrate_lens_checkerboard([np.full((200, 300), 128, np.uint8)], (7, 5))


def test_scale_from_box_width():
    assert scale_from_box_width(1200.0, 0.20) == pytest.approx(6000.0)
    with pytest.raises(ImagingError):
        scale_from_box_width(0.0, 0.2)


def test_pixel_frame_round_trip_and_axes():
    shape = (800, 1500)
    f = PixelFrame(px_per_m=6000.0, origin_px=(90.0, 700.0), lens=LensModel(-0.02), image_shape=shape)
    xy_m = np.array([[0.0, 0.0], [0.2, 0.0], [0.1, 0.05]])
    px = f.to_pixel(xy_m)
    np.testing.assert_allclose(f.to_physical(px), xy_m, atol=1e-9)
    # y up in metres is y down in pixels; x right in both
    ideal = PixelFrame(6000.0, (90.0, 700.0), LensModel(), shape)
    p = ideal.to_pixel(xy_m)
    np.testing.assert_allclose(p[1] - p[0], [1200.0, 0.0])
    assert p[2, 1] < p[0, 1]
