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


# --------------------------------------------------------------------------------------
# the lens from the box: its floor and walls are straight
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def specimen():
    """A settled bidisperse specimen 20 x 10 cm (563 rods), markers at random angles."""
    from imaging.packing import bidisperse_packing

    rng = np.random.default_rng(12345)
    pk = bidisperse_packing(width_m=0.20, height_m=0.10, rng=rng)
    return pk, rng.uniform(0.0, 360.0, len(pk.r_m))


def _rendered(specimen, px_per_cm, k1):
    from imaging.render import RenderOptions, render_specimen

    pk, marker = specimen
    return render_specimen(pk.xy_m, pk.r_m, marker, box_width_m=0.20, size_class=pk.size_class, rng=7,
                           options=RenderOptions(px_per_cm=px_per_cm, distortion=(k1, 0.0)))


def _box_lens(image, px_per_cm):
    from imaging.calibrate import distortion_from_box
    from imaging.detect import detect

    det = detect(image, px_per_cm=px_per_cm, distortion=(0.0, 0.0), markers=False)
    return distortion_from_box(det.xy_px, det.r_m * det.px_per_m, image.shape, 0.25 * px_per_cm)


@pytest.mark.parametrize("px_per_cm, k1", [(30.0, -0.05), (30.0, -0.02), (30.0, 0.0), (30.0, 0.015), (60.0, -0.02)])
def test_the_lens_is_found_by_straightening_the_box(specimen, px_per_cm, k1):
    """Renderer photos (its default camera: blur, vignetting, uneven light, noise, JPEG) of
    a given barrel or pincushion lens, detected without lens correction: the k1 that makes
    the floor and walls straight is the renderer's within 3 of its standard deviations
    (0.0005-0.0006 at 30 px/cm, 0.0002 at 60)."""
    fit = _box_lens(_rendered(specimen, px_per_cm, k1).image, px_per_cm)
    assert fit.k1_sd < (0.001 if px_per_cm == 30.0 else 0.0004)
    assert abs(fit.k1 - k1) <= max(3.0 * fit.k1_sd, 2e-4), (fit.k1, fit.k1_sd)
    assert fit.rods["floor"] >= 25 and fit.rods["left wall"] >= 8 and fit.rods["right wall"] >= 8
    # straight, the rods' outlines lie on the edges within a tenth of a pixel; bent, they did not
    assert fit.rms_px < 0.1
    if k1 != 0.0:
        assert fit.rms_px_at_zero > 3.0 * fit.rms_px


def test_the_box_lens_of_a_turned_photo(specimen):
    """The edges' straight lines may have any slope: a camera turned by 2 deg about its axis."""
    import cv2

    img = _rendered(specimen, 30.0, -0.02).image
    h, w = img.shape[:2]
    turned = cv2.warpAffine(img, cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), 2.0, 1.0), (w, h),
                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    fit = _box_lens(turned, 30.0)
    assert abs(fit.k1 + 0.02) <= max(3.0 * fit.k1_sd, 2e-4), (fit.k1, fit.k1_sd)


def test_no_floor_in_the_photo_no_lens_from_the_box(specimen):
    from imaging.calibrate import distortion_from_box

    rr = _rendered(specimen, 30.0, -0.02)
    rods = rr.truth["y_px"] < 0.5 * rr.image.shape[0]   # the upper half of the photo: no floor
    xy = np.column_stack([rr.truth["x_px"], rr.truth["y_px"]])[rods]
    with pytest.raises(ImagingError, match="the lens distortion cannot be found from this photo: .*; give the lens as numbers"):
        distortion_from_box(xy, rr.truth["r_px_ideal"][rods], rr.image.shape, 7.5)
