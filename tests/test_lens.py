"""Radial lens model: analytic values, exact inverse, magnification, image remap."""

import cv2
import numpy as np
import pytest

from imaging.errors import ImagingError
from imaging.lens import LensModel, default_center_norm, distort_px, magnification, undistort_px

SHAPE = (1100, 1400)


def test_defaults_are_image_centre_and_half_diagonal():
    c, n = default_center_norm(SHAPE)
    assert np.allclose(c, [699.5, 549.5])
    assert n == pytest.approx(0.5 * np.hypot(1400, 1100))


def test_distort_matches_hand_computed_corner():
    # a point at |u| = 1 (the corner direction) with k1 = -0.1 moves to |u_d| = 0.9
    c, n = default_center_norm(SHAPE)
    corner = c + n * np.array([np.cos(0.3), np.sin(0.3)])
    d = distort_px(corner[None], (-0.1,), c, n)[0]
    assert np.allclose(d, c + 0.9 * n * np.array([np.cos(0.3), np.sin(0.3)]), atol=1e-9)
    # k2 term: |u| = 0.5, k = (0, 0.2) -> 0.5 * (1 + 0.2 * 0.0625)
    p = c + 0.5 * n * np.array([1.0, 0.0])
    d2 = distort_px(p[None], (0.0, 0.2), c, n)[0]
    assert d2[0] - c[0] == pytest.approx(0.5 * n * (1 + 0.2 * 0.0625), abs=1e-9)
    assert d2[1] == pytest.approx(c[1], abs=1e-12)


def test_barrel_moves_points_towards_centre():
    lens = LensModel(-0.03)
    rng = np.random.default_rng(0)
    p = rng.uniform([0, 0], [1400, 1100], (500, 2))
    c, _ = lens.center_norm(SHAPE)
    d = lens.distort(p, SHAPE)
    assert np.all(np.hypot(*(d - c).T) <= np.hypot(*(p - c).T) + 1e-12)


@pytest.mark.parametrize("k", [(-0.12, 0.03), (-0.03, 0.0), (0.05, -0.01), (0.0, 0.0)])
def test_round_trip_exact(k):
    rng = np.random.default_rng(1)
    # including points beyond the image border (the renderer's padded canvas)
    p = rng.uniform([-60, -60], [1460, 1160], (4000, 2))
    lens = LensModel(*k)
    back = lens.undistort(lens.distort(p, SHAPE), SHAPE)
    assert np.max(np.abs(back - p)) < 1e-6
    fwd = lens.distort(lens.undistort(p, SHAPE), SHAPE)
    assert np.max(np.abs(fwd - p)) < 1e-6


def test_functions_take_shape_for_defaults_and_keep_shape():
    p = np.random.default_rng(2).uniform(0, 1000, (7, 3, 2))
    a = distort_px(p, (-0.04,), shape=SHAPE)
    assert a.shape == p.shape
    assert np.allclose(undistort_px(a, (-0.04,), shape=SHAPE), p, atol=1e-6)
    with pytest.raises(ImagingError):
        distort_px(p, (-0.04,))
    with pytest.raises(ImagingError):
        distort_px(p, (-0.04, 0.0, 0.1), shape=SHAPE)


def test_magnification_matches_finite_differences():
    k = (-0.05, 0.01)
    c, n = default_center_norm(SHAPE)
    p = np.array([[1200.0, 300.0], [100.0, 1000.0], [700.0, 550.0]])
    m_rad, m_tan = magnification(p, k, c, n)
    h = 1e-3
    for i, q in enumerate(p):
        e_r = (q - c) / max(np.hypot(*(q - c)), 1e-9)
        if np.allclose(q, c, atol=1):
            e_r = np.array([1.0, 0.0])
        e_t = np.array([-e_r[1], e_r[0]])
        dr = (distort_px(q + h * e_r, k, c, n) - distort_px(q - h * e_r, k, c, n)) / (2 * h)
        dt = (distort_px(q + h * e_t, k, c, n) - distort_px(q - h * e_t, k, c, n)) / (2 * h)
        assert np.linalg.norm(dr) == pytest.approx(m_rad[i], rel=1e-6)
        assert np.linalg.norm(dt) == pytest.approx(m_tan[i], rel=1e-6)


def test_undistort_image_recovers_ideal_image():
    shape = (240, 320)
    lens = LensModel(-0.08)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(float)

    def scene(x, y):  # smooth, so bilinear resampling errors are small
        return 128 + 60 * np.sin(x / 13.0) * np.cos(y / 17.0)

    ideal = scene(xx, yy).astype(np.float32)
    # photo: each photo pixel shows the ideal scene at its undistorted position
    und = lens.undistort(np.stack([xx, yy], -1), shape)
    photo = scene(und[..., 0], und[..., 1]).astype(np.float32)
    back = lens.undistort_image(photo, interpolation=cv2.INTER_CUBIC)
    inner = (slice(20, -20), slice(20, -20))
    assert np.max(np.abs(back[inner] - ideal[inner])) < 0.3
    assert np.max(np.abs(photo[inner] - ideal[inner])) > 20  # the distortion is not trivial
