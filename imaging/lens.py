"""Radial (Brown) lens distortion in the image pixel frame.

Model, on normalised coordinates ``u = (xy - center) / norm``::

    u_d = u * (1 + k1 |u|^2 + k2 |u|^4),      xy_d = center + norm * u_d

``k1 < 0`` gives barrel distortion (the usual case for a short lens photographing a
shear box). ``xy`` is the ideal (pinhole) position, ``xy_d`` where the point appears in
the photo. Pixel frame: x right, y down, origin at the centre of the top-left pixel.

Defaults: ``center`` is the image centre ``((W-1)/2, (H-1)/2)`` and ``norm`` half the
image diagonal, so ``|u| = 1`` at the corners and ``k1`` reads as "fractional shortening
of the corner radius".
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from imaging.errors import ImagingError

# Newton iterations of the inverse stop when the radius changes by less than this
# (normalised units); 1e-12 * norm (~1e3 px) is far below the 1e-6 px contract.
_INVERSE_TOL = 1e-12
_INVERSE_MAX_ITER = 50


def _coeffs(k) -> tuple[float, float]:
    k = tuple(float(v) for v in np.atleast_1d(k))
    if len(k) == 1:
        return k[0], 0.0
    if len(k) == 2:
        return k[0], k[1]
    raise ImagingError(f"distortion k must be (k1,) or (k1, k2), got {len(k)} values; pass at most two coefficients")


def default_center_norm(shape) -> tuple[np.ndarray, float]:
    """Default distortion centre (image centre) and normalisation (half diagonal).

    Parameters
    ----------
    shape : tuple
        Image shape ``(H, W)`` or ``(H, W, C)``.

    Returns
    -------
    center_px : ndarray of shape (2,)
        ``((W-1)/2, (H-1)/2)`` in pixels.
    norm_px : float
        Half the image diagonal in pixels.
    """
    h, w = int(shape[0]), int(shape[1])
    return np.array([(w - 1) / 2.0, (h - 1) / 2.0]), 0.5 * float(np.hypot(w, h))


def _prep(xy_px, center_px, norm_px, shape=None):
    xy = np.asarray(xy_px, dtype=float)
    if xy.shape[-1] != 2:
        raise ImagingError(f"points must have shape (..., 2), got {xy.shape}; pass x, y pairs")
    if center_px is None or norm_px is None:
        if shape is None:
            raise ImagingError("center_px/norm_px not given; pass them or shape=(H, W) for the image-centre defaults")
        c0, n0 = default_center_norm(shape)
        center_px = c0 if center_px is None else center_px
        norm_px = n0 if norm_px is None else norm_px
    c = np.asarray(center_px, dtype=float).reshape(2)
    n = float(norm_px)
    if not n > 0:
        raise ImagingError(f"norm_px must be positive, got {norm_px}")
    return xy, c, n


def distort_px(xy_px, k, center_px=None, norm_px=None, *, shape=None) -> np.ndarray:
    """Map ideal (undistorted) pixel positions to where they appear in the photo.

    Parameters
    ----------
    xy_px : array_like of shape (N, 2) (or any (..., 2))
        Ideal positions, pixels.
    k : tuple of float
        ``(k1,)`` or ``(k1, k2)``, dimensionless.
    center_px : array_like of shape (2,)
        Distortion centre, pixels.
    norm_px : float
        Normalisation length, pixels.
    shape : tuple, optional
        Image shape ``(H, W[, C])``; supplies the defaults (image centre, half
        diagonal) for `center_px` / `norm_px` left as None.

    Returns
    -------
    ndarray of the same shape as `xy_px`
        Distorted positions, pixels.
    """
    k1, k2 = _coeffs(k)
    xy, c, n = _prep(xy_px, center_px, norm_px, shape)
    u = (xy - c) / n
    r2 = np.sum(u * u, axis=-1, keepdims=True)
    return c + n * u * (1.0 + k1 * r2 + k2 * r2 * r2)


def undistort_px(xy_px, k, center_px=None, norm_px=None, *, shape=None) -> np.ndarray:
    """Inverse of :func:`distort_px` (Newton iteration on the radius, exact to ~1e-9 px).

    Parameters
    ----------
    xy_px : array_like of shape (N, 2) (or any (..., 2))
        Positions in the photo, pixels.
    k, center_px, norm_px, shape
        As in :func:`distort_px`.

    Returns
    -------
    ndarray of the same shape as `xy_px`
        Ideal positions, pixels.

    Raises
    ------
    ImagingError
        If a point lies beyond the radius where the model folds over (distortion too
        strong for the field of view).
    """
    k1, k2 = _coeffs(k)
    xy, c, n = _prep(xy_px, center_px, norm_px, shape)
    ud = (xy - c) / n
    rd = np.sqrt(np.sum(ud * ud, axis=-1))
    r = rd.copy()
    for _ in range(_INVERSE_MAX_ITER):
        r2 = r * r
        f = r * (1.0 + k1 * r2 + k2 * r2 * r2) - rd
        fp = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        if np.any(fp <= 0):
            raise ImagingError("lens distortion folds over inside the image; reduce |k1|/|k2|")
        step = f / fp
        r = r - step
        if np.all(np.abs(step) < _INVERSE_TOL):
            break
    scale = np.ones_like(rd)
    nz = rd > 0
    scale[nz] = r[nz] / rd[nz]
    return c + n * ud * scale[..., None]


def magnification(xy_px, k, center_px=None, norm_px=None, *, shape=None) -> tuple[np.ndarray, np.ndarray]:
    """Local radial and tangential magnification of :func:`distort_px` at ideal points.

    A small circle of radius ``r`` centred at an ideal point appears as an ellipse with
    semi-axes ``r * m_rad`` (along the ray from the centre) and ``r * m_tan``.

    Returns
    -------
    m_rad, m_tan : ndarray of shape (N,)
        Dimensionless.
    """
    k1, k2 = _coeffs(k)
    xy, c, n = _prep(xy_px, center_px, norm_px, shape)
    u = (xy - c) / n
    r2 = np.sum(u * u, axis=-1)
    m_tan = 1.0 + k1 * r2 + k2 * r2 * r2
    m_rad = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
    return m_rad, m_tan


@functools.lru_cache(maxsize=8)
def _remap_tables(k1, k2, cx, cy, norm, h, w, inverse):
    xs, ys = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    grid = np.stack([xs, ys], axis=-1)
    fn = undistort_px if inverse else distort_px
    m = fn(grid, (k1, k2), (cx, cy), norm).astype(np.float32)
    mx = np.ascontiguousarray(m[..., 0])
    my = np.ascontiguousarray(m[..., 1])
    mx.flags.writeable = False
    my.flags.writeable = False
    return mx, my


@dataclass(frozen=True)
class LensModel:
    """Radial lens distortion of one camera.

    Parameters
    ----------
    k1, k2 : float
        Radial coefficients (dimensionless), ``k1 < 0`` = barrel.
    center_px : tuple of float or None
        Distortion centre, pixels; None = image centre.
    norm_px : float or None
        Normalisation length, pixels; None = half the image diagonal.
    """

    k1: float = 0.0
    k2: float = 0.0
    center_px: tuple[float, float] | None = None
    norm_px: float | None = None

    @property
    def k(self) -> tuple[float, float]:
        return (float(self.k1), float(self.k2))

    @property
    def is_identity(self) -> bool:
        return self.k1 == 0.0 and self.k2 == 0.0

    def center_norm(self, shape) -> tuple[np.ndarray, float]:
        """Centre (2,) and normalisation (px) for an image of `shape`."""
        c0, n0 = default_center_norm(shape)
        c = c0 if self.center_px is None else np.asarray(self.center_px, dtype=float)
        n = n0 if self.norm_px is None else float(self.norm_px)
        return c, n

    def distort(self, xy_px, shape) -> np.ndarray:
        """Ideal -> photo positions, array (..., 2) in pixels, for an image of `shape`
        (a float copy where the lens is the identity)."""
        if self.is_identity:
            return np.array(xy_px, dtype=float)
        c, n = self.center_norm(shape)
        return distort_px(xy_px, self.k, c, n)

    def undistort(self, xy_px, shape) -> np.ndarray:
        """Photo -> ideal positions, array (..., 2) in pixels, for an image of `shape`
        (a float copy where the lens is the identity)."""
        if self.is_identity:
            return np.array(xy_px, dtype=float)
        c, n = self.center_norm(shape)
        return undistort_px(xy_px, self.k, c, n)

    def magnification(self, xy_px, shape) -> tuple[np.ndarray, np.ndarray]:
        """Local (radial, tangential) magnification at ideal points, see :func:`magnification`."""
        if self.is_identity:
            ones = np.ones(np.shape(xy_px)[:-1])
            return ones, ones.copy()
        c, n = self.center_norm(shape)
        return magnification(xy_px, self.k, c, n)

    def remap_tables(self, shape, inverse: bool) -> tuple[np.ndarray, np.ndarray]:
        """float32 (H, W) maps for ``cv2.remap``.

        ``inverse=False``: for each ideal pixel, where to sample the photo (used to
        undistort a photo). ``inverse=True``: for each photo pixel, its ideal position
        (used to distort an ideal rendering).
        """
        c, n = self.center_norm(shape)
        return _remap_tables(self.k[0], self.k[1], float(c[0]), float(c[1]), float(n),
                             int(shape[0]), int(shape[1]), bool(inverse))

    def undistort_image(self, img: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """Resample a photo onto the ideal (undistorted) pixel grid of the same shape.

        Parameters
        ----------
        img : ndarray of shape (H, W) or (H, W, C)
        interpolation : int
            OpenCV interpolation flag.

        Returns
        -------
        ndarray, same shape and dtype as `img`.
        """
        img = np.asarray(img)
        if self.is_identity:
            return img.copy()
        mx, my = self.remap_tables(img.shape, inverse=False)
        return cv2.remap(img, mx, my, interpolation, borderMode=cv2.BORDER_REPLICATE)
