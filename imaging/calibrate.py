"""Scale, lens and frame calibration: pixels <-> the physical specimen frame.

* :func:`scale_from_box_width`: the scale from the box's known inner width.
* :func:`calibrate_lens_checkerboard`: radial coefficients ``(k1, k2)`` of the
  :mod:`imaging.lens` model from one or more photos of a printed checkerboard, with
  ``cv2.calibrateCamera``.  The focal length is held at the lens model's
  normalisation length (half the image diagonal) and the principal point at the image
  centre, so OpenCV's normalised coordinates are exactly the lens model's ``u`` and its
  ``k1, k2`` are ours without conversion; tangential terms and ``k3`` are fixed at 0.
* :class:`PixelFrame`: photo pixel <-> physical metres (x right, y up, origin at the
  inner bottom-left corner of the box), removing lens distortion.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from imaging.errors import ImagingError
from imaging.lens import LensModel, default_center_norm

log = logging.getLogger(__name__)


def scale_from_box_width(width_px: float, width_m: float) -> float:
    """Scale [px/m] from the box's inner width seen in the (undistorted) photo.

    Parameters
    ----------
    width_px : float
        Inner width of the box in undistorted pixels.
    width_m : float
        Inner width of the box [m].

    Returns
    -------
    float
        Pixels per metre.
    """
    if not (width_px > 0 and width_m > 0):
        raise ImagingError(f"box width must be positive (got {width_px} px, {width_m} m)")
    return float(width_px) / float(width_m)


@dataclass(frozen=True)
class PixelFrame:
    """Mapping photo pixels <-> physical specimen frame.

    Parameters
    ----------
    px_per_m : float
        Scale in the undistorted photo [px/m].
    origin_px : tuple of float
        Undistorted pixel position of the physical origin (inner bottom-left corner).
    lens : LensModel
        Lens distortion of the photo.
    image_shape : tuple of int
        ``(H, W)`` of the photo (sets the lens model's default centre/normalisation).
    """

    px_per_m: float
    origin_px: tuple[float, float]
    lens: LensModel = LensModel()
    image_shape: tuple[int, int] = (0, 0)

    def to_physical(self, xy_px) -> np.ndarray:
        """Photo pixel positions (N, 2) -> physical positions (N, 2) [m]."""
        xy = np.asarray(xy_px, float)
        u = self.lens.undistort(xy, self.image_shape)
        ox, oy = self.origin_px
        return np.stack([(u[..., 0] - ox) / self.px_per_m, (oy - u[..., 1]) / self.px_per_m], axis=-1)

    def to_pixel(self, xy_m) -> np.ndarray:
        """Physical positions (N, 2) [m] -> photo pixel positions (N, 2)."""
        xy = np.asarray(xy_m, float)
        ox, oy = self.origin_px
        u = np.stack([ox + xy[..., 0] * self.px_per_m, oy - xy[..., 1] * self.px_per_m], axis=-1)
        return self.lens.distort(u, self.image_shape)


def find_checkerboard(image: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """Sub-pixel inner corners of a checkerboard.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
        uint8 photo.
    pattern : (int, int)
        Inner corners per row and per column.

    Returns
    -------
    ndarray of shape (nx * ny, 2)
        Corner positions (pixel frame).
    """
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if g.dtype != np.uint8:
        g = cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(g, tuple(pattern), flags=flags)
    if not ok:
        raise ImagingError(f"no {pattern[0]}x{pattern[1]} checkerboard found in the calibration photo; "
                           "check the pattern size (inner corners)")
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(g, corners, (5, 5), (-1, -1), crit)
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_lens_checkerboard(images: Sequence[np.ndarray], pattern: tuple[int, int],
                                square_m: float = 0.01, with_k2: bool = True) -> tuple[float, float]:
    """Radial distortion ``(k1, k2)`` of the :mod:`imaging.lens` model from checkerboard photos.

    Parameters
    ----------
    images : sequence of ndarray
        Photos of the same size showing a flat checkerboard (fronto-parallel is fine).
    pattern : (int, int)
        Inner corners per row and column.
    square_m : float
        Side of a square [m] (only sets the pose scale; the result does not depend on it).
    with_k2 : bool
        Fit ``k2`` too; otherwise it is held at 0.

    Returns
    -------
    (k1, k2) : tuple of float
        Dimensionless, for ``LensModel(k1, k2)`` with the default centre and normalisation.
    """
    if len(images) == 0:
        raise ImagingError("no calibration photos given")
    shape = images[0].shape[:2]
    if any(im.shape[:2] != shape for im in images):
        raise ImagingError("calibration photos differ in size; use photos from one camera setting")
    nx, ny = pattern
    obj = np.zeros((nx * ny, 3), np.float32)
    obj[:, :2] = np.mgrid[0:nx, 0:ny].T.reshape(-1, 2) * square_m
    objp, imgp = [], []
    for im in images:
        objp.append(obj)
        imgp.append(find_checkerboard(im, pattern).astype(np.float32).reshape(-1, 1, 2))
    c, norm = default_center_norm(shape)
    K = np.array([[norm, 0, c[0]], [0, norm, c[1]], [0, 0, 1]], np.float64)
    dist = np.zeros(5)
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_FOCAL_LENGTH
             | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
    if not with_k2:
        flags |= cv2.CALIB_FIX_K2
    rms, K, dist, _r, _t = cv2.calibrateCamera(objp, imgp, (shape[1], shape[0]), K, dist, flags=flags)
    log.info("checkerboard calibration: reprojection rms %.3f px, k1 %.5f, k2 %.5f", rms, dist.ravel()[0], dist.ravel()[1])
    return float(dist.ravel()[0]), float(dist.ravel()[1])
