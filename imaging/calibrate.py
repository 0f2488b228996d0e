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
import math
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


# --------------------------------------------------------------------------------------
# Lens distortion from the box itself: its floor and walls are straight
# --------------------------------------------------------------------------------------
#: A rod counts as touching a wall when its outline lies within this fraction of the
#: smallest rod radius of the wall's line (the last of the tightening steps below).
BOX_LENS_TOLS = (0.5, 0.2, 0.1, 0.05)
#: The floor's rods must line up within this band at least (a photo without the floor in it
#: leaves a ragged lowest row that lines up only in the wider bands); the last, tighter one
#: is used where enough rods stay in it.
BOX_LENS_REQUIRED_TOL = 0.1
#: ... and spread over at least this fraction of the rods' width (chance rods of a ragged row
#: that line up cluster), and the lowest rod of at least BOX_LENS_MIN_FLOOR_STRETCHES of the
#: stretches of the floor (4 large radii wide) must be among them: on a floor nearly every one
#: is, in a ragged lowest row (the floor out of view) a few
BOX_LENS_MIN_FLOOR_SPAN = 0.6
BOX_LENS_MIN_FLOOR_STRETCHES = 0.6
#: Fewest rods on the floor for a lens fit from the box; a wall needs BOX_LENS_MIN_WALL.
BOX_LENS_MIN_FLOOR = 8
BOX_LENS_MIN_WALL = 4
#: k1 is searched in [-BOX_LENS_K_MAX, BOX_LENS_K_MAX]; a k1 whose inverse folds over at the
#: rods (below -4/27 / r_d^2, r_d their largest normalised radius in the photo) counts as no fit
BOX_LENS_K_MAX = 0.25
#: Edges of the box a lens fit can use: (name, axis of the extreme point, side):
#: the floor is the largest y + r (y down), the walls the smallest x - r and largest x + r.
BOX_EDGES = (("floor", 1, +1), ("left wall", 0, -1), ("right wall", 0, +1))


@dataclass(frozen=True)
class BoxLensFit:
    """Radial lens coefficient found by straightening the box's floor and walls.

    Attributes
    ----------
    k1 : float
        The :mod:`imaging.lens` coefficient (``k2`` held at 0).
    k1_sd : float
        Its standard deviation from the fit's residuals and curvature.
    rods : dict of str -> int
        Rods found touching each edge used (floor, left wall, right wall).
    rms_px : float
        Scatter of those rods' outlines about the straight edges at ``k1`` [px].
    rms_px_at_zero : float
        The same scatter with no lens correction [px]: how far the photo bends the edges.
    """

    k1: float
    k1_sd: float
    rods: dict
    rms_px: float
    rms_px_at_zero: float

    def summary(self) -> dict:
        return {"k1": self.k1, "k1_sd": self.k1_sd, "rods": dict(self.rods), "rms_px": self.rms_px,
                "rms_px_uncorrected": self.rms_px_at_zero}

    def rods_text(self) -> str:
        return rods_text(self.rods)


def rods_text(rods: dict) -> str:
    """The rods a lens fit from the box rests on, in words ("33 rods on the floor, ...")."""
    return ", ".join(f"{n} rods on the {edge}" for edge, n in rods.items())


def _edge_points(k1, xy_px, r_px, center, norm, axis, side):
    """Extreme points of the rods' outlines along ``axis`` in the frame undistorted with k1:
    (coordinate along the edge, coordinate across it)."""
    from imaging.lens import undistort_px

    xu = undistort_px(xy_px, (k1, 0.0), center, norm)
    return xu[:, 1 - axis], xu[:, axis] + side * r_px


def _outermost_per_stretch(o, e, side, width):
    """Index of the outermost rod (largest ``side * e``) of each stretch ``width`` long along an edge."""
    bins = np.floor((o - o.min()) / width).astype(int)
    return [int(np.flatnonzero(bins == b)[np.argmax(side * e[bins == b])]) for b in np.unique(bins)]


def _line_sse(o, e):
    A = np.column_stack([np.ones_like(o), o])
    coef, *_ = np.linalg.lstsq(A, e, rcond=None)
    res = e - A @ coef
    return float(res @ res), coef


def distortion_from_box(xy_px: np.ndarray, r_px: np.ndarray, shape, r_small_px: float) -> BoxLensFit:
    """Radial lens coefficient k1 that makes the box's floor and walls straight.

    Rods rest on the floor and lean on the side walls, so in an undistorted photo the
    lowest points of the rods on the floor lie on one straight line, and the outer points
    of the rods against each wall on another; barrel or pincushion distortion bows them.
    The rods touching each edge are picked in the frame of the current estimate (the
    outermost rod of each stretch, then every rod within a tightening band,
    :data:`BOX_LENS_TOLS`, of the edge's straight line; the floor's rods must line up within
    :data:`BOX_LENS_REQUIRED_TOL` at least), and k1 minimises the scatter of their outline
    points about straight lines (any tilt).

    Parameters
    ----------
    xy_px : ndarray of shape (N, 2)
        Rod centres as they appear in the photo [px].
    r_px : ndarray of shape (N,)
        Rod radii in the undistorted frame [px] (the nominal radii at the photo's scale:
        measured radii add their scatter).
    shape : tuple
        Photo shape (H, W[, C]); the distortion centre is its centre (:mod:`imaging.lens`).
    r_small_px : float
        Smallest rod radius [px]: sets the band within which a rod touches an edge.

    Raises
    ------
    ImagingError
        Too few rods on the floor (a photo without the box's floor in it).
    """
    from scipy.optimize import minimize_scalar
    from scipy.stats import theilslopes

    xy_px = np.asarray(xy_px, float)
    r_px = np.asarray(r_px, float)
    center, norm = default_center_norm(shape)
    bin_w = 4.0 * float(np.max(r_px))
    sets = {}
    k1 = 0.0

    def sse(k, sets):
        tot = 0.0
        for name, axis, side in BOX_EDGES:
            if name in sets:
                idx = sets[name]
                try:
                    tot += _line_sse(*_edge_points(k, xy_px[idx], r_px[idx], center, norm, axis, side))[0]
                except ImagingError:  # this k1 folds the photo over at these rods: not a lens
                    return math.inf
        return tot

    for step, tol in enumerate(BOX_LENS_TOLS):
        for _round in range(3):
            new = {}
            for name, axis, side in BOX_EDGES:
                o, e = _edge_points(k1, xy_px, r_px, center, norm, axis, side)
                if step == 0 and _round == 0:
                    # the outermost rod of each stretch of the edge starts the line, robustly
                    # (Theil-Sen: a stretch whose outermost rod stands off the edge does not tilt it)
                    start = _outermost_per_stretch(o, e, side, bin_w)
                    if len(start) < 3:
                        continue
                    slope, icpt, _lo, _hi = theilslopes(e[start], o[start])
                    coef = (icpt, slope)
                else:
                    start = sets.get(name, [])
                    if len(start) < 3:
                        continue
                    _, coef = _line_sse(o[start], e[start])
                dev = side * (e - (coef[0] + coef[1] * o))   # > 0 beyond the line
                idx = np.flatnonzero(np.abs(dev) <= tol * r_small_px)
                if name == "floor":
                    if len(idx) >= BOX_LENS_MIN_FLOOR and np.ptp(o[idx]) >= BOX_LENS_MIN_FLOOR_SPAN * np.ptp(o):
                        new[name] = idx
                elif len(idx) >= BOX_LENS_MIN_WALL:
                    new[name] = idx
            if "floor" not in new:
                if tol >= BOX_LENS_REQUIRED_TOL:
                    raise ImagingError(f"the lens distortion cannot be found from this photo: fewer than "
                                       f"{BOX_LENS_MIN_FLOOR} rods line up on the box's floor (across "
                                       f"{BOX_LENS_MIN_FLOOR_SPAN:.0%} of the specimen's width); give the lens as "
                                       "numbers, imaging.distortion = [k1, k2] (--distortion k1,k2), from a "
                                       "checkerboard calibration (imaging.calibrate.calibrate_lens_checkerboard)")
                break  # the tightest band leaves too few: the fit of the one before stands
            same = new.keys() == sets.keys() and all(np.array_equal(new[n], sets[n]) for n in new)
            sets = new
            k1 = float(minimize_scalar(lambda k: sse(k, sets), bounds=(-BOX_LENS_K_MAX, BOX_LENS_K_MAX),
                                       method="bounded", options={"xatol": 1e-7}).x)
            if same:
                break
        if "floor" not in new:
            break
    o, e = _edge_points(k1, xy_px, r_px, center, norm, 1, +1)
    lowest = set(_outermost_per_stretch(o, e, +1, bin_w))
    on_floor = len(lowest & set(sets["floor"].tolist())) / len(lowest)
    if on_floor < BOX_LENS_MIN_FLOOR_STRETCHES:
        raise ImagingError(f"the lens distortion cannot be found from this photo: the lowest rods line up on no floor "
                           f"(only {on_floor:.0%} of the stretches' lowest rods do); give the lens as numbers, "
                           "imaging.distortion = [k1, k2] (--distortion k1,k2), from a checkerboard calibration "
                           "(imaging.calibrate.calibrate_lens_checkerboard)")
    n = sum(len(v) for v in sets.values())
    dof = max(n - 2 * len(sets) - 1, 1)
    s_min = sse(k1, sets)
    h = 1e-4
    curv = (sse(k1 + h, sets) - 2.0 * s_min + sse(k1 - h, sets)) / (h * h)
    sd = math.sqrt(2.0 * s_min / dof / curv) if curv > 0 else math.inf
    return BoxLensFit(k1=k1, k1_sd=sd, rods={name: len(v) for name, v in sets.items()},
                      rms_px=math.sqrt(s_min / n), rms_px_at_zero=math.sqrt(sse(0.0, sets) / n))
