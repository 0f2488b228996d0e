"""Tracking rods from the photo before shearing into later photos: displacement and rotation.

Every rod found in the first photo (BEFORE) is followed into a later photo (AFTER) by
digital image correlation of its own face, so that a link rests on the rod's look
(texture, pits, marker), not on proximity:

1. **Rigid motions** (:func:`global_modes`): the peaks of the phase correlation of the
   two whole photos (grey, high-passed, reduced so that a small rod has ~7 px radius)
   are the motions of the large rigid parts - the two box halves, whichever of them
   moves in the photo (apparatus, camera mount).  A known shear displacement only adds
   candidate motions beside them.
2. **Coarse search** (:func:`_coarse_search`): per rod, the normalised cross-correlation
   of its disc-masked template (inner 0.85 r, so that neighbours and the rim stay out),
   turned over a grid of angles, over one window spanning every candidate motion (a
   shear-zone rod lies between them) on the reduced copy.  The best peak and up to
   ``N_COMPETITORS`` further peaks (each half a radius from the others) are kept.
3. **Refinement** (:func:`_refine`, kernel :func:`_gn_kernel`): Gauss-Newton on a rigid
   warp (translation + rotation about the rod centre) with gain and offset, bicubic
   interpolation, first on a smoothed copy (wide basin), then at full resolution on the
   raw grey image.  What does not turn with a rod - the specular highlight, the radial
   shading, the rim - is the same on every rod of a size class (it is set by the light):
   the class median face about the BEFORE centres estimates it, each rod's share of it
   is fitted, and the model of the later photo is ``a (T'(x) + g M(R x)) + b`` with T'
   the rotating rest of the face and M the non-rotating part, both moving with the rod.
   The link's score is the ZNCC of the rotating part alone (what tells rods apart).
4. **Justification**: every competing peak is refined as well; the candidate that fits
   best is the link, and it stands only if its residual ``1 - zncc`` is at most
   ``UNIQUENESS_MAX`` of the best rival's, if its displacement lies within the range
   of its linked neighbours' (plus a margin well below a rod diameter, the size of a
   jump onto a neighbour), and if it belongs to - or lies near - a patch of touching
   rods that move alike (a rigid part of the field).  Rods left over are searched again
   about their neighbours' motion; ambiguous ones are linked only where the field of
   their neighbours tells the best peak from its rival.  One place holds one rod: two
   links landing on one place (or a link on the place of a strongly fitting ambiguous
   rod) stand only where the field tells the true owner, else both are refused.  Rods
   still left over (a rod may roll tens of degrees between photos in the shear zone)
   are searched over every angle about their neighbours' motion.  A link refused only
   by the neighbour rule stands on its own evidence where that is strong: high face
   correlation, no refined rival near it, the marker turning as the face does, and its
   place free (a small rod among large ones, a shear-zone rod moving unlike its
   neighbours).
5. **Rotation**: from the fit of the whole face (texture and marker); the end marker is
   read again in the later photo (:mod:`imaging.markers`) as an independent check
   (``dtheta_marker_deg``, the 180 deg ambiguity of a line through the centre removed).

Anything that fails is reported with its status and scores, and its displacement is
left empty (NaN): a wrong link is worse than a missing one.

Frames: image pixels x right, y down (origin at the centre of the top-left pixel);
angles counter-clockwise as seen on screen, degrees.  ``dx_m, dy_m`` are physical
(x right, y up), lens distortion removed.  Measured accuracy: ``python -m
imaging.bench_track``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numba
import numpy as np
from scipy.spatial import cKDTree

from imaging.errors import ImagingError
from imaging.io import to_float

log = logging.getLogger(__name__)

# --- thresholds and tolerances (units: rod radius _r, pixels _px, correlation 0..1) ------
#: disc mask of the template, fraction of the radius: inside the dark chamfer (0.02 cm,
#: ~0.1 r of a small rod at the paper's sizes) and far enough from the outline that a
#: neighbour never enters even with a ~1 px centre error
MASK_R = 0.85
#: high-pass of the grey image: a Gaussian of this many small radii is subtracted
#: (removes vignetting and illumination gradients, keeps the face's texture)
HIGHPASS_SIGMA_R = 1.0
#: the coarse search runs on a copy reduced so that a small rod's radius is about this
#: many pixels (a 2-3 px texture still shows; 4x fewer pixels at 60 px/cm)
COARSE_R_PX = 7.0
#: coarse angle step: the mask rim moves by this many coarse pixels per step
COARSE_ANGLE_ARC_PX = 1.0
#: half-width of the coarse search window about each candidate motion, small radii
#: (covers the spread of motion in a rigid half and the error of the phase peak)
SEARCH_R = 0.6
#: candidate motions spanning more than this many small radii are searched in separate
#: windows rather than one window over their hull (~5 cm at the paper's sizes)
MAX_SPAN_R = 20.0
#: margin of that hull window, small radii (shear-zone rods ride up or down by up to
#: about a radius relative to the rigid parts)
HULL_MARGIN_R = 1.2
#: lower bound of the search half-width [coarse px]
SEARCH_MIN_PX = 3.0
#: competing peaks are the best ones farther than this (in radii) from the best and
#: from each other; this many are refined like the best and must fit worse
SECOND_PEAK_R = 0.5
N_COMPETITORS = 3
#: a competitor is refined only if its coarse NCC reaches RIVAL_MIN_NCC and
#: RIVAL_MIN_FRAC of the best (true links reach 0.8-0.95 at the coarse level)
RIVAL_MIN_NCC = 0.3
RIVAL_MIN_FRAC = 0.6
#: competitors are refined with fewer iterations (their fit only has to be good enough
#: to compare; the winner is then converged fully)
RIVAL_TOL_PX = 0.01
RIVAL_MAX_ITER = 10
#: phase-correlation peaks weaker than this fraction of the strongest are not motions
MODE_MIN_REL = 0.12
#: at most this many rigid motions are taken from the phase correlation
MAX_MODES = 4
#: two candidate motions closer than this (small radii) are merged into one window
MODE_MERGE_R = 0.6
#: Gauss-Newton: stop when the update moves every template point by less than this [px]
GN_TOL_PX = 2e-3
GN_MAX_ITER = 30
#: the smoothed first level only has to bring the fit into the fine basin
LEVEL1_TOL_PX = 0.05
LEVEL1_MAX_ITER = 12
#: Gauss-Newton step limit [px at the mask rim] (keeps a poor start from overshooting)
GN_MAX_STEP_PX = 1.5
#: smoothing of the first Gauss-Newton level [px]: a basin of ~2 px and ~3 deg at the rim
GN_SMOOTH_PX = 1.5
#: acceptance: ZNCC of the rotating part of the face at the refined motion; true links
#: on renderer pairs reach 0.82-0.999, but a small rod whose marker lines up can reach
#: 0.97 too, so this only rejects the hopeless; uniqueness and the field decide
ZNCC_MIN = 0.75
#: acceptance: the best peak and its competitors are all refined; the residual at the
#: best, (1 - zncc_best), must stay below this fraction of the best rival's residual
#: (renderer pairs: true links <= 0.65, look-alike neighbours >= 0.95)
UNIQUENESS_MAX = 0.7
#: acceptance: the refined motion may move away from the coarse peak by at most this
#: many small radii (a larger jump means the refinement slid to another optimum)
REFINE_JUMP_R = 0.8
#: consistency: neighbours are linked rods whose centres lie within this many largest
#: radii; at least NB_MIN are needed for the test
NB_RADIUS_R = 3.2
NB_MIN = 3
#: consistency margin round the neighbours' displacement range, small radii plus a
#: fraction of the range itself (the shear zone spreads the field); a jump onto a
#: neighbour moves a link by >= 2 small radii
NB_MARGIN_R = 0.8
NB_MARGIN_SPREAD = 0.25
#: anchors: two touching rods (centre distance below ANCHOR_CONTACT x the sum of their
#: radii) move "alike" if their displacements differ by at most ANCHOR_TOL_R small radii
#: + ANCHOR_STRAIN x their distance; links in a connected patch of at least
#: ANCHOR_MIN_RODS alike rods are anchored (a rigid part of the field: renderer halves
#: agree to ~0.1 px, while chance look-alikes of another specimen scatter over the
#: search window and form no such patch)
ANCHOR_CONTACT = 1.3
ANCHOR_TOL_R = 0.15
ANCHOR_STRAIN = 0.05
ANCHOR_MIN_RODS = 10
#: a link that is not anchored must lie within this many largest radii of an anchored
#: rod (the shear zone lies between rigid parts); with no anchor at all nothing links
ANCHOR_REACH_R = 6.0
#: an ambiguous link is kept if it lies within FIELD_DEV_R small radii of the field
#: interpolated from its touching neighbours and its second peak at least
#: FIELD_DEV_RATIO times (and 2 FIELD_DEV_R radii) farther
FIELD_DEV_R = 0.5
FIELD_DEV_RATIO = 3.0
#: two links whose centres in the later photo lie closer than this fraction of the sum
#: of their radii claim one rod (touching rods are one sum apart, DEM overlaps a few
#: per cent; a look-alike link lands within ~0.2 px of the true owner's place)
COLLIDE_FRAC = 0.7
#: a link refused only by the neighbour rule stands if its rotating-face ZNCC reaches
#: STRONG_ZNCC, its residual is at most STRONG_UNIQ of the best rival's, the marker agrees
#: (MARKER_AGREE_DEG) and no link holds its place (DEM shear cases at 40 px/cm: true
#: links 0.96-0.97 with ratios <= 0.15; look-alikes reach 0.96 too, but with ratios
#: 0.3-0.5, or they land on another link's rod)
STRONG_ZNCC = 0.93
#: a link found by the search over every angle must fit this well (more angles, more
#: chance look-alikes; a rod partly hidden in the later photo fits at 0.77-0.84 and is
#: off by ~0.6 px, while rods that rolled far but show their whole face reach 0.91-0.98)
RETRY_ZNCC = 0.9
STRONG_UNIQ = 0.2
#: a class needs this many rods for its mean face (the non-rotating part) to be used
NONROT_MIN_RODS = 12
#: marker angle vs correlation angle: a difference above this is flagged [deg]
MARKER_AGREE_DEG = 3.0
#: fewer linked rods than this fraction: the later photo is probably of another
#: specimen or scale; the radii of both photos are then compared
FEW_LINKS_FRAC = 0.5
#: radii of the two photos differing by more than this ratio: another scale
SCALE_MISMATCH = 0.06

#: camera motion (:func:`camera_motion`): the fixed region (beside the upper box, above the
#: shear plane) keeps this many small radii off the specimen's sides and the shear plane
CAMERA_MARGIN_R = 2.0
#: ... and must cover at least this share of the photo to be measured on
CAMERA_MIN_AREA = 0.005
#: the fixed region of the two photos must correlate at least this well after the fit
#: (ECC; renderer pairs 0.99) for the camera's motion to be believed
CAMERA_MIN_CC = 0.9
#: the coarse level of the fit works on a copy at most this many pixels high
CAMERA_COARSE_PX = 600

STATUS_OK = "ok"

TRACK_COLUMNS = (
    "id", "x_px", "y_px", "x1_px", "y1_px", "dx_px", "dy_px", "dtheta_deg", "dx_m", "dy_m", "quality", "status",
    "zncc", "uniqueness", "dtheta_marker_deg", "r_px", "size_class", "pass",
)


# ----------------------------------------------------------------------------------------
# rods of the first photo (the one dependency on imaging.detect)
# ----------------------------------------------------------------------------------------
@dataclass
class Rods:
    """The rods to track, as found in the first photo.

    Attributes
    ----------
    xy_px : ndarray of shape (N, 2)
        Centres in the photo [px] (pixel frame, lens distortion not removed).
    r_px : ndarray of shape (N,)
        Apparent radii [px].
    marker_deg : ndarray of shape (N,)
        Marker direction [deg, CCW on screen], NaN = none.
    size_class : ndarray of shape (N,), int
    px_per_m : float or None
        Scale [px/m] for ``dx_m, dy_m``; None = pixels only.
    lens_k : tuple of float
        Radial lens coefficients ``(k1, k2)`` of :mod:`imaging.lens`.
    ids : ndarray of shape (N,), int
    tilt_deg : float
        Angle of the box in the photo [deg, CCW on screen] (``DetectionResult.tilt_deg``):
        ``dx_m, dy_m`` are turned into the levelled box frame. ``marker_deg`` stays a
        direction on screen (:func:`rods_from_table` adds the tilt back to a table's).
    """

    xy_px: np.ndarray
    r_px: np.ndarray
    marker_deg: np.ndarray | None = None
    size_class: np.ndarray | None = None
    px_per_m: float | None = None
    lens_k: tuple = (0.0, 0.0)
    ids: np.ndarray | None = None
    tilt_deg: float = 0.0

    def __post_init__(self):
        self.xy_px = np.asarray(self.xy_px, float).reshape(-1, 2)
        n = len(self.xy_px)
        self.r_px = np.broadcast_to(np.asarray(self.r_px, float), (n,)).copy()
        self.marker_deg = (np.full(n, np.nan) if self.marker_deg is None
                           else np.asarray(self.marker_deg, float).reshape(n))
        if self.size_class is None:
            self.size_class = _classes_from_radii(self.r_px)
        self.size_class = np.asarray(self.size_class, int).reshape(n)
        self.ids = np.arange(n) if self.ids is None else np.asarray(self.ids, int).reshape(n)
        if n and (not np.all(np.isfinite(self.xy_px)) or not np.all(self.r_px > 0)):
            raise ImagingError("rod centres must be finite and radii positive; check the particle table")


def _classes_from_radii(r: np.ndarray) -> np.ndarray:
    if len(r) == 0:
        return np.zeros(0, int)
    order = np.sort(r)
    # split where consecutive radii jump by > 9 % (the detector's free-size rule)
    cuts = order[1:][order[1:] / order[:-1] > 1.09]
    return np.searchsorted(cuts, r, side="right").astype(int)


def detect_rods(image: np.ndarray, **detect_kwargs) -> tuple[Rods, object]:
    """Find the rods of the first photo with :func:`imaging.detect.detect`.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
    **detect_kwargs
        Passed to :func:`imaging.detect.detect` (``px_per_cm``, ``diameters_cm``,
        ``free_sizes``, ``distortion``, ``roi_px``, ``box_width_m``).

    Returns
    -------
    rods : Rods
    detection : imaging.detect.DetectionResult
    """
    from imaging.detect import detect

    det = detect(image, **detect_kwargs)
    return rods_from_detection(det), det


def rods_from_detection(det) -> Rods:
    """:class:`Rods` from an :class:`imaging.detect.DetectionResult` (markers back on screen)."""
    return Rods(xy_px=det.xy_px, r_px=det.r_px, marker_deg=det.marker_deg + det.tilt_deg, size_class=det.size_class,
                px_per_m=float(det.px_per_m), lens_k=tuple(det.lens_k), tilt_deg=float(det.tilt_deg))


def rods_from_table(particles_csv, lens_k=(0.0, 0.0), px_per_m: float | None = None) -> Rods:
    """:class:`Rods` from a particles CSV of ``rodshear detect``, with the scale (unless
    ``px_per_m`` is given) and the tilt of its summary (:func:`particles_frame`); the
    table's markers, in the levelled frame, are turned back onto the screen.
    ``lens_k`` None: the lens the detection used, from its summary (:func:`particles_lens`)."""
    from imaging.io import csv_rows, semicolon_table

    path = Path(particles_csv)
    try:
        table = csv_rows(path)
    except OSError as exc:
        raise ImagingError(f"cannot read particles file {path}: {exc.strerror or exc}") from None
    head = [h.strip() for h in table[0]] if table else []
    rows = [dict(zip(head, r)) for r in table[1:]]
    need = ("x_px", "y_px", "r_px")

    separator = semicolon_table(path)
    if separator:
        raise ImagingError(separator)
    if not rows or any(k not in rows[0] for k in need):
        raise ImagingError(f"{path} is not a particles CSV (needs columns {', '.join(need)}); write it with rodshear detect")

    def col(name, default=np.nan):
        return np.array([float(r[name]) if r.get(name, "") not in ("", None) else default for r in rows])

    ppm, tilt = particles_frame(path)
    ids = col("id", 0).astype(int) if "id" in rows[0] else None
    sc = col("size_class", 0).astype(int) if "size_class" in rows[0] else None
    try:
        used = particles_lens(path)
    except ImagingError:  # a table of an older detection, or by hand: no lens recorded
        if lens_k is None:
            raise
        used = None
    if lens_k is None:
        lens_k = used
    k = tuple(float(v) for v in lens_k) + (0.0,) * (2 - len(lens_k))
    if used is not None and not np.allclose(used, k[:2], rtol=0.0, atol=1e-12):
        log.warning("%s was detected with the lens k1 = %g, k2 = %g, but is read with k1 = %g, k2 = %g: its rods' "
                    "positions in the later photos are then found in another frame; give the detection's "
                    "imaging.distortion (\"auto\" if it found the lens)", path.name, used[0], used[1], k[0], k[1])
    return Rods(xy_px=np.column_stack([col("x_px"), col("y_px")]), r_px=col("r_px"),
                marker_deg=col("marker_deg") + tilt if "marker_deg" in rows[0] else None, size_class=sc, ids=ids,
                px_per_m=px_per_m if px_per_m is not None else ppm, lens_k=k[:2], tilt_deg=tilt)


def particles_frame(particles_csv) -> tuple[float | None, float]:
    """Scale [px/m] (None if not recorded) and tilt [deg] of the detection that wrote a
    particles CSV, from the ``<stem>.summary.json`` beside it; (None, 0) without one."""
    import json

    path = Path(particles_csv)
    summary = path.with_name(path.stem + ".summary.json")
    if not summary.is_file():
        return None, 0.0
    s = json.loads(summary.read_text())
    ppm = float(s["px_per_m"]) if "px_per_m" in s else float(s["px_per_cm"]) * 100.0 if "px_per_cm" in s else None
    return ppm, float(s.get("tilt_deg", 0.0))


def particles_lens(particles_csv) -> tuple[float, float]:
    """Lens coefficients (k1, k2) the detection that wrote a particles CSV used (given or
    found from the box, ``distortion = "auto"``), from the ``<stem>.summary.json`` beside it."""
    import json

    path = Path(particles_csv)
    summary = path.with_name(path.stem + ".summary.json")
    lens = json.loads(summary.read_text()).get("lens") if summary.is_file() else None
    if not lens:
        raise ImagingError(f"{path} has no record of the lens its detection used ({summary.name} beside it); "
                           "detect the photo again, or give imaging.distortion as numbers")
    return float(lens["k1"]), float(lens["k2"])


def _read_markers(grey: np.ndarray, xy_px: np.ndarray, r_px: np.ndarray) -> np.ndarray:
    """Marker angles [deg] at given centres (NaN = none), by :mod:`imaging.markers`."""
    from imaging.detect import flatten
    from imaging.markers import read_markers

    if len(r_px) == 0:
        return np.zeros(0)
    flat = flatten(grey, float(np.max(r_px)))
    deg, _snr = read_markers(flat, xy_px, r_px)
    return deg


# ----------------------------------------------------------------------------------------
# compiled kernels (plain arrays and scalars only)
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _keys(t):
    # Keys' cubic convolution kernel, a = -0.5
    t = abs(t)
    if t < 1.0:
        return (1.5 * t - 2.5) * t * t + 1.0
    if t < 2.0:
        return ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0
    return 0.0


@numba.njit(cache=True)
def _bicubic(img, x, y):
    h, w = img.shape
    ix = int(math.floor(x))
    iy = int(math.floor(y))
    if ix < 1 or iy < 1 or ix >= w - 2 or iy >= h - 2:
        return np.nan
    fx = x - ix
    fy = y - iy
    wx0 = _keys(1.0 + fx)
    wx1 = _keys(fx)
    wx2 = _keys(1.0 - fx)
    wx3 = _keys(2.0 - fx)
    s = 0.0
    for j in range(4):
        wy = _keys(fy + 1.0 - j)
        row = iy - 1 + j
        s += wy * (wx0 * img[row, ix - 1] + wx1 * img[row, ix] + wx2 * img[row, ix + 1] + wx3 * img[row, ix + 2])
    return s


@numba.njit(cache=True)
def _count_points(cx, cy, rad, h, w):
    n = len(cx)
    cnt = np.zeros(n + 1, np.int64)
    for i in range(n):
        r = rad[i]
        k = 0
        for yy in range(int(math.ceil(cy[i] - r)), int(math.floor(cy[i] + r)) + 1):
            for xx in range(int(math.ceil(cx[i] - r)), int(math.floor(cx[i] + r)) + 1):
                if (xx - cx[i]) ** 2 + (yy - cy[i]) ** 2 <= r * r and 2 <= xx < w - 3 and 2 <= yy < h - 3:
                    k += 1
        cnt[i + 1] = cnt[i] + k
    return cnt


@numba.njit(cache=True)
def _fill_points(cx, cy, rad, h, w, start, img, ox, oy, tv):
    n = len(cx)
    for i in range(n):
        r = rad[i]
        k = start[i]
        for yy in range(int(math.ceil(cy[i] - r)), int(math.floor(cy[i] + r)) + 1):
            for xx in range(int(math.ceil(cx[i] - r)), int(math.floor(cx[i] + r)) + 1):
                if (xx - cx[i]) ** 2 + (yy - cy[i]) ** 2 <= r * r and 2 <= xx < w - 3 and 2 <= yy < h - 3:
                    ox[k] = xx - cx[i]
                    oy[k] = yy - cy[i]
                    tv[k] = img[yy, xx]
                    k += 1


@numba.njit(cache=True)
def _sample_grid(img, cx, cy, half, out):
    # out[i, v, u] = img at (cx[i] + u - half, cy[i] + v - half), bicubic
    n = len(cx)
    g = 2 * half + 1
    for i in range(n):
        for v in range(g):
            for u in range(g):
                out[i, v, u] = _bicubic(img, cx[i] + u - half, cy[i] + v - half)


@numba.njit(cache=True)
def _solve5(A, g, n):
    # Cholesky solve of the n x n normal equations (n <= 5); False if not positive definite
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    y = np.zeros(n)
    for i in range(n):
        s = g[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * g[k]
        g[i] = s / L[i, i]
    return True


@numba.njit(cache=True)
def _gn_kernel(after, agx, agy, start, ox, oy, tv, cx, cy, p, nonrot, nrgx, nrgy, nr_cls, nr_gain, nr_half,
               tol_px, max_iter, max_step_px, out_zncc, out_ztex, out_iter):
    """Rigid Gauss-Newton fit of every rod's face; p (N, 3) = tx, ty, theta_rad, updated in place.

    Model of the AFTER photo at the warped template point y = c + t + R(theta) x:
    ``A(y) = a * (T'(x) + g * M(R x)) + b``, with T' the rotating part of the BEFORE face
    (template minus its share g of the class-mean face M), M the part that does not turn
    with the rod (highlight, shading, rim) and (a, b) a gain and offset.  R is the
    screen-CCW rotation [[cos, sin], [-sin, cos]] (pixel frame, y down).  Forward-additive
    updates of (tx, ty, theta, a, b); the final zero-normalised correlation is returned.
    """
    n = len(cx)
    A = np.zeros((5, 5))
    gv = np.zeros(5)
    J = np.zeros(5)
    for i in range(n):
        s0 = start[i]
        s1 = start[i + 1]
        m = s1 - s0
        out_zncc[i] = np.nan
        out_ztex[i] = np.nan
        out_iter[i] = 0
        if m < 8 or not np.isfinite(p[i, 0]):
            continue
        cls = nr_cls[i]
        gain = nr_gain[i] if cls >= 0 else 0.0
        rmax = 0.0
        for k in range(s0, s1):
            rr = math.sqrt(ox[k] * ox[k] + oy[k] * oy[k])
            if rr > rmax:
                rmax = rr
        tx, ty, th = p[i, 0], p[i, 1], p[i, 2]
        ga, gb = 1.0, 0.0
        ok = True
        it = 0
        while True:
            it += 1
            c = math.cos(th)
            s = math.sin(th)
            for q in range(5):
                gv[q] = 0.0
                for r in range(5):
                    A[q, r] = 0.0
            # least squares for gain and offset first iteration: start from the means
            for k in range(s0, s1):
                rx = c * ox[k] + s * oy[k]
                ry = -s * ox[k] + c * oy[k]
                x = cx[i] + tx + rx
                y = cy[i] + ty + ry
                v = _bicubic(after, x, y)
                if not np.isfinite(v):
                    ok = False
                    break
                ax = _bicubic(agx, x, y)
                ay = _bicubic(agy, x, y)
                S = tv[k]
                dmx = 0.0
                dmy = 0.0
                if cls >= 0:
                    S += gain * _bicubic(nonrot[cls], nr_half + rx, nr_half + ry)
                    dmx = _bicubic(nrgx[cls], nr_half + rx, nr_half + ry)
                    dmy = _bicubic(nrgy[cls], nr_half + rx, nr_half + ry)
                # d(R x)/d theta = (ry, -rx)
                e = v - ga * S - gb
                J[0] = ax
                J[1] = ay
                J[2] = ax * ry - ay * rx - ga * gain * (dmx * ry - dmy * rx)
                J[3] = -S
                J[4] = -1.0
                for q in range(5):
                    gv[q] -= J[q] * e
                    for r in range(q + 1):
                        A[q, r] += J[q] * J[r]
            if not ok:
                break
            for q in range(5):
                for r in range(q + 1, 5):
                    A[q, r] = A[r, q]
            if not _solve5(A, gv, 5):
                ok = False
                break
            dt = math.sqrt(gv[0] * gv[0] + gv[1] * gv[1])
            f = 1.0
            if dt > max_step_px:
                f = max_step_px / dt
            if abs(gv[2]) * rmax * f > max_step_px:
                f = max_step_px / (abs(gv[2]) * rmax)
            tx += f * gv[0]
            ty += f * gv[1]
            th += f * gv[2]
            ga += f * gv[3]
            gb += f * gv[4]
            if f * (dt + abs(gv[2]) * rmax) < tol_px or it >= max_iter:
                break
        if not ok:
            p[i, 0] = np.nan
            continue
        # zero-normalised correlation of the photo and the model at the final warp
        c = math.cos(th)
        s = math.sin(th)
        sa = 0.0
        ss = 0.0
        saa = 0.0
        sss = 0.0
        sas = 0.0
        # the rotating part alone: photo minus the fitted non-rotating share, against T'
        su = 0.0
        suu = 0.0
        st = 0.0
        stt = 0.0
        sut = 0.0
        for k in range(s0, s1):
            rx = c * ox[k] + s * oy[k]
            ry = -s * ox[k] + c * oy[k]
            v = _bicubic(after, cx[i] + tx + rx, cy[i] + ty + ry)
            if not np.isfinite(v):
                ok = False
                break
            S = tv[k]
            mv = 0.0
            if cls >= 0:
                mv = gain * _bicubic(nonrot[cls], nr_half + rx, nr_half + ry)
                S += mv
            u = v - ga * mv
            su += u
            suu += u * u
            st += tv[k]
            stt += tv[k] * tv[k]
            sut += u * tv[k]
            sa += v
            ss += S
            saa += v * v
            sss += S * S
            sas += v * S
        if not ok:
            p[i, 0] = np.nan
            continue
        va = saa - sa * sa / m
        vs = sss - ss * ss / m
        p[i, 0] = tx
        p[i, 1] = ty
        p[i, 2] = th
        out_zncc[i] = (sas - sa * ss / m) / math.sqrt(va * vs) if va > 0 and vs > 0 else np.nan
        vu = suu - su * su / m
        vt = stt - st * st / m
        out_ztex[i] = (sut - su * st / m) / math.sqrt(vu * vt) if vu > 0 and vt > 0 else np.nan
        out_iter[i] = it if it < max_iter else -it


# ----------------------------------------------------------------------------------------
# pre-processing
# ----------------------------------------------------------------------------------------
_D5 = np.array([[1.0, -8.0, 0.0, 8.0, -1.0]], np.float32) / np.float32(12.0)


def _grey(image: np.ndarray) -> np.ndarray:
    f = to_float(np.asarray(image))
    if f.ndim == 3:
        f = f[:, :, :3] @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.ascontiguousarray(f, dtype=np.float32)


def prepare(image: np.ndarray, r_small_px: float) -> np.ndarray:
    """Grey, high-passed copy of a photo for correlation.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
    r_small_px : float
        Radius of the smallest rods [px]; sets the high-pass scale.

    Returns
    -------
    ndarray of shape (H, W), float32
    """
    g = _grey(image)
    sigma = max(HIGHPASS_SIGMA_R * r_small_px, 2.0)
    return np.ascontiguousarray(g - cv2.GaussianBlur(g, (0, 0), sigma, borderType=cv2.BORDER_REFLECT))


def _gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gx = cv2.filter2D(img, cv2.CV_32F, _D5, anchor=(2, 0), borderType=cv2.BORDER_REFLECT)
    gy = cv2.filter2D(img, cv2.CV_32F, _D5.T.copy(), anchor=(0, 2), borderType=cv2.BORDER_REFLECT)
    return gx, gy


def _smooth(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)


def _non_rotating(img0: np.ndarray, rods: Rods, rad: np.ndarray):
    """Mean face per size class about the rod centres (what does not turn with a rod).

    Returns ``grids`` (K, G, G) float64, ``half`` (grid centre index), ``cls`` (N,) int
    (-1 where the class has too few rods), ``gain`` (N,) per-rod share of the class mean.
    """
    n = len(rods.r_px)
    classes = np.unique(rods.size_class) if n else np.zeros(0, int)
    half = int(math.ceil(float(np.max(rad)) if n else 1.0)) + 3
    g = 2 * half + 1
    grids = np.zeros((max(len(classes), 1), g, g))
    cls = np.full(n, -1, np.int64)
    img64 = np.ascontiguousarray(img0, dtype=np.float64)
    for k, c in enumerate(classes):
        sel = np.nonzero(rods.size_class == c)[0]
        if len(sel) < NONROT_MIN_RODS:
            continue
        out = np.empty((len(sel), g, g))
        _sample_grid(img64, rods.xy_px[sel, 0].astype(np.float64), rods.xy_px[sel, 1].astype(np.float64), half, out)
        ok = np.all(np.isfinite(out.reshape(len(sel), -1)), axis=1)
        if ok.sum() < NONROT_MIN_RODS:
            continue
        # the median ignores the odd pit and the marker of any one rod
        grids[k] = np.median(out[ok], axis=0)
        cls[sel] = k
    return grids, half, cls


@dataclass
class _Templates:
    start: np.ndarray
    ox: np.ndarray
    oy: np.ndarray
    tv: np.ndarray
    nonrot: np.ndarray
    nrgx: np.ndarray
    nrgy: np.ndarray
    nr_half: int
    nr_cls: np.ndarray
    nr_gain: np.ndarray


def _grid_gradients(grids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gx = np.stack([cv2.filter2D(g.astype(np.float32), cv2.CV_32F, _D5, anchor=(2, 0), borderType=cv2.BORDER_REPLICATE)
                   for g in grids]).astype(np.float64)
    gy = np.stack([cv2.filter2D(g.astype(np.float32), cv2.CV_32F, _D5.T.copy(), anchor=(0, 2),
                                borderType=cv2.BORDER_REPLICATE) for g in grids]).astype(np.float64)
    return gx, gy


def _templates(img0: np.ndarray, rods: Rods, rad: np.ndarray, use_nonrot: bool = True) -> _Templates:
    """Disc-masked template points of every rod in BEFORE, split into rotating and not."""
    h, w = img0.shape
    cx = rods.xy_px[:, 0].astype(np.float64)
    cy = rods.xy_px[:, 1].astype(np.float64)
    start = _count_points(cx, cy, rad, h, w)
    m = int(start[-1])
    ox, oy, tv = (np.empty(m) for _ in range(3))
    _fill_points(cx, cy, rad, h, w, start, img0.astype(np.float64), ox, oy, tv)
    n = len(cx)
    if use_nonrot and n:
        grids, half, cls = _non_rotating(img0, rods, rad)
    else:
        grids, half, cls = np.zeros((1, 5, 5)), 2, np.full(n, -1, np.int64)
    gain = np.zeros(n)
    for i in np.nonzero(cls >= 0)[0]:
        a, b = start[i], start[i + 1]
        if b - a < 8:
            continue
        mv = _sample_many(grids[cls[i]], half + ox[a:b], half + oy[a:b])
        t = tv[a:b]
        mc = mv - mv.mean()
        den = float(mc @ mc)
        gi = float((t - t.mean()) @ mc) / den if den > 0 else 0.0
        gain[i] = gi
        tv[a:b] = t - gi * mv
    gx, gy = _grid_gradients(grids)
    return _Templates(start, ox, oy, tv, np.ascontiguousarray(grids), gx, gy, half, cls, gain)


@numba.njit(cache=True)
def _sample_many_kernel(img, x, y, out):
    for k in range(len(x)):
        out[k] = _bicubic(img, x[k], y[k])


def _sample_many(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.empty(len(x))
    _sample_many_kernel(np.ascontiguousarray(img, dtype=np.float64), np.ascontiguousarray(x, dtype=np.float64),
                        np.ascontiguousarray(y, dtype=np.float64), out)
    return out


def _refine(img1: np.ndarray, tpl: _Templates, rods: Rods, p0: np.ndarray, sel: np.ndarray,
            tol_px: float = None, max_iter: int = None):
    """Refine (tx, ty, theta_rad) of the rods `sel` from `p0`.

    Returns p (N, 3), the ZNCC of the whole face model, the ZNCC of the rotating part
    alone (texture and marker: what tells one rod from another) and the iterations
    (negative = not converged).
    """
    n = len(rods.r_px)
    p = np.full((n, 3), np.nan)
    p[sel] = p0[sel]
    z = np.full(n, np.nan)
    zt = np.full(n, np.nan)
    it = np.zeros(n, np.int64)
    a64 = np.ascontiguousarray(img1, dtype=np.float64)
    gx, gy = _gradients(np.ascontiguousarray(img1, dtype=np.float32))
    _gn_kernel(a64, gx.astype(np.float64), gy.astype(np.float64), tpl.start, tpl.ox, tpl.oy, tpl.tv,
               rods.xy_px[:, 0].astype(np.float64), rods.xy_px[:, 1].astype(np.float64), p, tpl.nonrot, tpl.nrgx,
               tpl.nrgy, tpl.nr_cls, tpl.nr_gain, float(tpl.nr_half), GN_TOL_PX if tol_px is None else tol_px,
               GN_MAX_ITER if max_iter is None else max_iter, GN_MAX_STEP_PX, z, zt, it)
    return p, z, zt, it


# ----------------------------------------------------------------------------------------
# rigid motions of the photo (phase correlation peaks)
# ----------------------------------------------------------------------------------------
def global_modes(c0: np.ndarray, c1: np.ndarray, r_small_c: float, max_modes: int = MAX_MODES) -> np.ndarray:
    """Motions of the large rigid parts between two (coarse, high-passed) photos.

    Parameters
    ----------
    c0, c1 : ndarray of shape (H, W), float32
    r_small_c : float
        Small-rod radius in these images [px] (peak separation).
    max_modes : int

    Returns
    -------
    ndarray of shape (K, 2)
        Displacements (dx, dy) [px of these images], strongest first.
    """
    h, w = c0.shape
    win = cv2.createHanningWindow((w, h), cv2.CV_32F)
    f0 = np.fft.rfft2(c0 * win)
    f1 = np.fft.rfft2(c1 * win)
    cp = np.conj(f0) * f1
    cp /= np.maximum(np.abs(cp), 1e-12)
    surf = np.fft.fftshift(np.fft.irfft2(cp, s=(h, w))).astype(np.float32)
    surf = cv2.GaussianBlur(surf, (0, 0), 0.8)
    k = max(3, int(2 * round(r_small_c) + 1))
    dil = cv2.dilate(surf, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    peaks = np.argwhere((surf >= dil) & (surf > 0))
    if len(peaks) == 0:
        return np.zeros((1, 2))
    vals = surf[peaks[:, 0], peaks[:, 1]]
    order = np.argsort(-vals)
    peaks, vals = peaks[order], vals[order]
    keep = vals >= MODE_MIN_REL * vals[0]
    out = []
    for (iy, ix), _v in zip(peaks[keep][:max_modes], vals[keep][:max_modes]):
        # sub-pixel: parabola through the peak and its neighbours
        dx = dy = 0.0
        if 0 < ix < w - 1:
            a, b, c = surf[iy, ix - 1], surf[iy, ix], surf[iy, ix + 1]
            den = a - 2 * b + c
            dx = 0.5 * (a - c) / den if den < 0 else 0.0
        if 0 < iy < h - 1:
            a, b, c = surf[iy - 1, ix], surf[iy, ix], surf[iy + 1, ix]
            den = a - 2 * b + c
            dy = 0.5 * (a - c) / den if den < 0 else 0.0
        out.append((ix + dx - w // 2, iy + dy - h // 2))
    return np.asarray(out, float)


def _merge_candidates(cands: np.ndarray, tol: float) -> np.ndarray:
    out: list = []
    for c in cands:
        if all(np.hypot(*(c - o)) > tol for o in out):
            out.append(c)
    return np.asarray(out, float).reshape(-1, 2)


# ----------------------------------------------------------------------------------------
# coarse search: masked NCC of rotated templates
# ----------------------------------------------------------------------------------------
@dataclass
class _Coarse:
    d_px: np.ndarray  # (N, 2) full-resolution displacement of the best peak
    theta_rad: np.ndarray  # (N,)
    best: np.ndarray  # (N,) best NCC
    alt_v: np.ndarray  # (N, K) NCC of the competing peaks (each farther than SECOND_PEAK_R from the others)
    alt_d_px: np.ndarray  # (N, K, 2) where they are
    alt_theta_rad: np.ndarray  # (N, K)
    inside: np.ndarray  # (N,) bool: some candidate window lay inside the photo


def _coarse_search(c0, c1, f, rods: Rods, sel, windows, angles_deg) -> _Coarse:
    """Best (position, angle) of each rod's template in AFTER over its candidate windows.

    ``windows[i]`` is a list of (centre_dx, centre_dy, half_x, half_y) in coarse px,
    displacement of the window centre from the rod's BEFORE centre; ``angles_deg[i]`` the
    angles to try.
    """
    n = len(rods.r_px)
    k = N_COMPETITORS
    res = _Coarse(np.full((n, 2), np.nan), np.full(n, np.nan), np.full(n, np.nan), np.full((n, k), np.nan),
                  np.full((n, k, 2), np.nan), np.full((n, k), np.nan), np.zeros(n, bool))
    h, w = c1.shape
    for i in sel:
        cx = (rods.xy_px[i, 0] + 0.5) / f - 0.5
        cy = (rods.xy_px[i, 1] + 0.5) / f - 0.5
        rc = MASK_R * rods.r_px[i] / f
        pc = int(math.ceil(rc))
        size = 2 * pc + 1
        yy, xx = np.mgrid[0:size, 0:size]
        disc = ((xx - pc) ** 2 + (yy - pc) ** 2 <= rc * rc)
        maskf = disc.astype(np.float32)
        nm = float(maskf.sum())
        tpls = []
        for a in angles_deg[i]:
            M = cv2.getRotationMatrix2D((float(cx), float(cy)), float(a), 1.0)
            M[0, 2] += pc - cx
            M[1, 2] += pc - cy
            t = cv2.warpAffine(c0, M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            t = np.where(disc, t - t[disc].mean(), 0.0).astype(np.float32)
            tn = float(np.sqrt((t * t).sum()))
            tpls.append((t, tn))
        maps = []  # (ncc map, x0 of map centre coords, y0)
        for (wdx, wdy, hx, hy) in windows[i]:
            ux, uy = cx + wdx, cy + wdy
            x0 = int(math.floor(ux - hx)) - pc
            x1 = int(math.ceil(ux + hx)) + pc + 1
            y0 = int(math.floor(uy - hy)) - pc
            y1 = int(math.ceil(uy + hy)) + pc + 1
            x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1c - x0c < size + 1 or y1c - y0c < size + 1:
                continue
            res.inside[i] = True
            win = c1[y0c:y1c, x0c:x1c]
            s1 = cv2.matchTemplate(win, maskf, cv2.TM_CCORR)
            s2 = cv2.matchTemplate(win * win, maskf, cv2.TM_CCORR)
            var = np.maximum(s2 - s1 * s1 / nm, 1e-12)
            for ai, (t, tn) in enumerate(tpls):
                if tn <= 0:
                    continue
                ncc = cv2.matchTemplate(win, t, cv2.TM_CCORR) / (tn * np.sqrt(var))
                maps.append((ncc, x0c + pc, y0c + pc, ai))
        if not maps:
            continue
        best = -2.0
        for ncc, mx, my, ai in maps:
            k = int(np.argmax(ncc))
            v = float(ncc.flat[k])
            if v > best:
                best, bi, bj, bmap, bang = v, k // ncc.shape[1], k % ncc.shape[1], (ncc, mx, my), ai
        ncc, mx, my = bmap
        # sub-pixel peak (parabolas) and angle (parabola over the neighbouring angles)
        px, py = float(bj), float(bi)
        if 0 < bj < ncc.shape[1] - 1:
            a, b, c = ncc[bi, bj - 1], ncc[bi, bj], ncc[bi, bj + 1]
            den = a - 2 * b + c
            px += 0.5 * (a - c) / den if den < 0 else 0.0
        if 0 < bi < ncc.shape[0] - 1:
            a, b, c = ncc[bi - 1, bj], ncc[bi, bj], ncc[bi + 1, bj]
            den = a - 2 * b + c
            py += 0.5 * (a - c) / den if den < 0 else 0.0
        bx_abs, by_abs = mx + bj, my + bi
        angs = np.asarray(angles_deg[i], float)
        ang = angs[bang]
        if 0 < bang < len(angs) - 1:
            vals = []
            for ncc2, mx2, my2, ai2 in maps:
                if ai2 in (bang - 1, bang + 1):
                    jx, jy = bx_abs - mx2, by_abs - my2
                    if 0 <= jy < ncc2.shape[0] and 0 <= jx < ncc2.shape[1]:
                        vals.append((ai2, float(ncc2[jy, jx])))
            vd = dict(vals)
            if bang - 1 in vd and bang + 1 in vd:
                a, b, c = vd[bang - 1], best, vd[bang + 1]
                den = a - 2 * b + c
                if den < 0:
                    ang += float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) * (angs[bang + 1] - angs[bang])
        # further peaks: each the best value farther than SECOND_PEAK_R radii from
        # every peak already taken (these are the competitors the link must beat)
        excl2 = (SECOND_PEAK_R * rods.r_px[i] / f) ** 2
        taken = [(bx_abs, by_abs)]
        for kk in range(N_COMPETITORS):
            v_best, s_xy, s_ang = -2.0, None, np.nan
            for ncc2, mx2, my2, ai2 in maps:
                gx_ = np.arange(ncc2.shape[1]) + mx2
                gy_ = np.arange(ncc2.shape[0]) + my2
                near = np.zeros(ncc2.shape, bool)
                for (tx_, ty_) in taken:
                    near |= (gy_[:, None] - ty_) ** 2 + (gx_[None, :] - tx_) ** 2 <= excl2
                if near.all():
                    continue
                k2 = int(np.argmax(np.where(near, -2.0, ncc2)))
                v2 = float(ncc2.flat[k2])
                if v2 > v_best:
                    v_best, s_xy, s_ang = v2, (mx2 + k2 % ncc2.shape[1], my2 + k2 // ncc2.shape[1]), angs[ai2]
            if s_xy is None:
                break
            taken.append(s_xy)
            res.alt_v[i, kk] = v_best
            res.alt_d_px[i, kk] = ((s_xy[0] + 0.5) * f - 0.5 - rods.xy_px[i, 0], (s_xy[1] + 0.5) * f - 0.5 - rods.xy_px[i, 1])
            res.alt_theta_rad[i, kk] = math.radians(s_ang)
        ux = mx + px
        uy = my + py
        res.d_px[i] = ((ux + 0.5) * f - 0.5 - rods.xy_px[i, 0], (uy + 0.5) * f - 0.5 - rods.xy_px[i, 1])
        res.theta_rad[i] = math.radians(ang)
        res.best[i] = best
    return res


# ----------------------------------------------------------------------------------------
# the public entry points
# ----------------------------------------------------------------------------------------
@dataclass
class TrackResult:
    """Links of the rods of the first photo into a later one.

    Attributes
    ----------
    ids : ndarray of shape (N,), int
        Rod ids (rows of the first photo's particle table).
    xy0_px : ndarray of shape (N, 2)
        Centres in the first photo [px].
    xy1_px : ndarray of shape (N, 2)
        Centres in the later photo [px]; NaN where not linked.
    d_px : ndarray of shape (N, 2)
        Displacement in the photo (dx, dy) [px, y down]; NaN where not linked. Where the
        camera's motion was measured (``fixed_mask`` of :func:`track`) it is removed here,
        from ``d_m`` and from the rotations, so ``d_px`` is then not ``xy1_px - xy0_px``.
    dtheta_deg : ndarray of shape (N,)
        Rotation [deg], counter-clockwise on screen positive, in (-180, 180]; NaN where
        not linked.  From the fit of the rod's face (texture and marker); the marker
        reading alone is ``dtheta_marker_deg``.
    dtheta_corr_deg, dtheta_marker_deg : ndarray of shape (N,)
        Rotation from the face correlation and from the markers [deg] (NaN if absent).
    d_m : ndarray of shape (N, 2)
        Physical displacement (dx, dy) [m, y up], lens distortion removed; NaN without a
        scale or link.
    quality : ndarray of shape (N,)
        0..1: ``zncc * (1 - uniqueness)``, clipped; also given for refused links (0
        where nothing was measured).
    status : ndarray of shape (N,), str
        ``ok`` or why the link was refused: ``left_view`` (the rod's face is not inside
        the later photo), ``low_correlation``, ``ambiguous`` (a second peak nearly as
        good), ``not_converged``, ``inconsistent`` (disagrees with its neighbours),
        ``collision`` (another link claims the same place in the later photo),
        ``unsupported`` (far from every rigid patch of the field).
    zncc : ndarray of shape (N,)
        Zero-normalised correlation of the face at the refined motion (also for refused
        links, where it was measured).
    uniqueness : ndarray of shape (N,)
        Residual ratio ``(1 - zncc_best) / (1 - zncc_rival)`` against the best-fitting
        competing peak (lower = more certain; 0 = no rival).
    cand_d_px, cand_dtheta_deg : ndarray
        The measured motion of every rod, also where the link was refused (diagnosis only).
    r_px, size_class, pass_no : ndarray of shape (N,)
        Radius, class, and the search pass that made the link (1 = rigid motions,
        2 = neighbours' motion, 3 = an ambiguous link confirmed by the field, 4 = the
        search over every angle, 5 = own evidence against the neighbour rule, 0 = none).
    modes_px : ndarray of shape (K, 2)
        Rigid motions found by phase correlation [px].
    summary : dict
        Counts per status, medians, timings.
    """

    ids: np.ndarray
    xy0_px: np.ndarray
    xy1_px: np.ndarray
    d_px: np.ndarray
    dtheta_deg: np.ndarray
    dtheta_corr_deg: np.ndarray
    dtheta_marker_deg: np.ndarray
    d_m: np.ndarray
    quality: np.ndarray
    status: np.ndarray
    zncc: np.ndarray
    uniqueness: np.ndarray
    cand_d_px: np.ndarray
    cand_dtheta_deg: np.ndarray
    r_px: np.ndarray
    size_class: np.ndarray
    pass_no: np.ndarray
    modes_px: np.ndarray
    summary: dict = field(default_factory=dict)
    #: incremental motion from the previous photo of a series (= d_px for the first)
    inc_d_px: np.ndarray | None = None
    inc_dtheta_deg: np.ndarray | None = None
    #: rotation without wrapping, accumulated over a series [deg]
    dtheta_unwrapped_deg: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def linked(self) -> np.ndarray:
        """Boolean mask of accepted links."""
        return self.status == STATUS_OK

    def rows(self, extra: dict | None = None) -> list[list]:
        """CSV rows in the order of :data:`TRACK_COLUMNS` (+ series columns); NaN -> empty."""
        def fmt(v, nd):
            return "" if not np.isfinite(v) else f"{v:.{nd}f}"

        out = []
        for i in range(len(self)):
            row = [int(self.ids[i]), fmt(self.xy0_px[i, 0], 4), fmt(self.xy0_px[i, 1], 4), fmt(self.xy1_px[i, 0], 4),
                   fmt(self.xy1_px[i, 1], 4), fmt(self.d_px[i, 0], 4), fmt(self.d_px[i, 1], 4),
                   fmt(self.dtheta_deg[i], 3), fmt(self.d_m[i, 0], 8), fmt(self.d_m[i, 1], 8),
                   f"{self.quality[i]:.3f}", str(self.status[i]), fmt(self.zncc[i], 4), fmt(self.uniqueness[i], 3),
                   fmt(self.dtheta_marker_deg[i], 3), f"{self.r_px[i]:.3f}", int(self.size_class[i]),
                   int(self.pass_no[i])]
            if self.inc_d_px is not None:
                row += [fmt(self.inc_d_px[i, 0], 4), fmt(self.inc_d_px[i, 1], 4), fmt(self.inc_dtheta_deg[i], 3),
                        fmt(self.dtheta_unwrapped_deg[i], 3)]
            out.append(row)
        return out

    def write_csv(self, path) -> None:
        """Write one row per rod, columns :data:`TRACK_COLUMNS`, atomically."""
        from imaging.io import write_csv_atomic

        cols = list(TRACK_COLUMNS)
        if self.inc_d_px is not None:
            cols += list(SERIES_COLUMNS)
        write_csv_atomic(path, cols, self.rows())


SERIES_COLUMNS = ("inc_dx_px", "inc_dy_px", "inc_dtheta_deg", "dtheta_unwrapped_deg")


def _wrap_deg(a):
    """Angles to (-180, 180]."""
    return 180.0 - np.mod(180.0 - np.asarray(a, float), 360.0)


def _angle_grid(r_c: float, centre_deg: float, half_range_deg: float) -> np.ndarray:
    step = math.degrees(COARSE_ANGLE_ARC_PX / max(MASK_R * r_c, 1.0))
    step = min(max(step, 1.0), 10.0)
    k = int(math.ceil(half_range_deg / step))
    return centre_deg + step * np.arange(-k, k + 1)


def _to_coarse(img: np.ndarray, f: int) -> np.ndarray:
    if f == 1:
        return np.ascontiguousarray(img)
    h, w = img.shape
    hc, wc = h // f, w // f
    return cv2.resize(img[: hc * f, : wc * f], (wc, hc), interpolation=cv2.INTER_AREA)


def track(before: np.ndarray, after: np.ndarray, rods: Rods | None = None, *, px_per_cm: float | None = None,
          shift_prior_px: Sequence[float] | None = None, prior_d_px: np.ndarray | None = None,
          prior_dtheta_deg: np.ndarray | None = None, max_rot_deg: float = 25.0,
          detect_kwargs: dict | None = None, fixed_mask: np.ndarray | None = None) -> TrackResult:
    """Link every rod of the first photo to the same rod in a later photo.

    Parameters
    ----------
    before, after : ndarray of shape (H, W) or (H, W, 3)
        The first photo and a later one, same camera and size (RGB if colour).
    rods : Rods, optional
        The rods of `before`; default: detected with :func:`detect_rods`.
    px_per_cm : float, optional
        Scale [px/cm] for the physical displacements; default: that of `rods` (or the
        detection).  Also passed to the detection.
    shift_prior_px : sequence of 2 float, optional
        A known relative motion of the two box halves in the photo (dx, dy) [px]: only a
        prior, it adds candidate motions beside those measured from the photos.
    prior_d_px : ndarray of shape (N, 2), optional
        Per-rod expected displacement [px] (e.g. from an earlier photo's ``d_px``, with
        the camera's motion removed, as ``d_px`` is); NaN = none.
    prior_dtheta_deg : ndarray of shape (N,), optional
        Per-rod expected rotation [deg]; NaN = none.
    max_rot_deg : float
        Largest rotation searched for a rod without a prior [deg].
    detect_kwargs : dict, optional
        Passed to :func:`imaging.detect.detect` when `rods` is None.
    fixed_mask : ndarray of shape (H, W), optional
        The part of the photos that stands still in the laboratory
        (:func:`upper_box_mask`): the camera's own motion is measured on it
        (:func:`camera_motion`) and removed from ``d_px``, ``d_m`` and the rotations
        (``xy1_px`` stays where the rod is seen); ``summary["camera"]`` reports it.
        Default: the camera is taken to have stood still.

    Returns
    -------
    TrackResult

    Raises
    ------
    ImagingError
        Photos of different sizes, no rods, or a later photo at another scale.
    """
    import time

    t0 = time.perf_counter()
    before = np.asarray(before)
    after = np.asarray(after)
    if before.ndim not in (2, 3) or after.ndim not in (2, 3):
        raise ImagingError(f"photos must be grey or RGB images, got shapes {before.shape} and {after.shape}")
    if before.shape[:2] != after.shape[:2]:
        raise ImagingError(
            f"the photos differ in size ({before.shape[1]}x{before.shape[0]} vs {after.shape[1]}x{after.shape[0]} px); "
            "track photos taken with the same camera at the same resolution (crop or resize neither)")
    if rods is None:
        kw = dict(detect_kwargs or {})
        if px_per_cm is not None:
            kw.setdefault("px_per_cm", px_per_cm)
        rods, _det = detect_rods(before, **kw)
    if px_per_cm is not None:
        rods = dataclasses.replace(rods, px_per_m=float(px_per_cm) * 100.0)
    n = len(rods.r_px)
    if n == 0:
        raise ImagingError("no rods to track in the first photo")
    h, w = before.shape[:2]
    r_small = float(np.percentile(rods.r_px, 5))
    f = max(1, int(round(r_small / COARSE_R_PX)))
    g0 = _grey(before)
    g1 = _grey(after)
    hp0 = prepare(before, r_small)
    hp1 = prepare(after, r_small)
    c0 = _to_coarse(hp0, f)
    c1 = _to_coarse(hp1, f)
    rc_small = r_small / f
    t_prep = time.perf_counter()

    modes_c = global_modes(c0, c1, rc_small)
    cands = [m for m in modes_c] + [np.zeros(2)]
    if shift_prior_px is not None:
        # the prior adds the strongest motion +- the shear displacement, unless two
        # measured motions already differ by it (then the photos have confirmed it)
        sp = np.asarray(shift_prior_px, float).reshape(2) / f
        diffs = [a - b for a in modes_c for b in modes_c]
        if not any(np.hypot(*(dd - sp)) < MODE_MERGE_R * rc_small or np.hypot(*(dd + sp)) < MODE_MERGE_R * rc_small
                   for dd in diffs):
            cands += [modes_c[0] + sp, modes_c[0] - sp]
    cands = _merge_candidates(np.asarray(cands), MODE_MERGE_R * rc_small)
    half = max(SEARCH_R * rc_small, SEARCH_MIN_PX)
    # one window spanning every candidate motion: a rod of the shear zone lies between
    # the rigid motions, and the second peak is only a fair test if the window holds
    # every place the rod can be
    lo, hi = cands.min(axis=0), cands.max(axis=0)
    if np.all(hi - lo <= MAX_SPAN_R * rc_small):
        mid = 0.5 * (lo + hi)
        hh = max(half, HULL_MARGIN_R * rc_small)
        base_windows = [(float(mid[0]), float(mid[1]), 0.5 * float(hi[0] - lo[0]) + hh,
                         0.5 * float(hi[1] - lo[1]) + hh)]
    else:
        base_windows = [(float(c[0]), float(c[1]), half, half) for c in cands]
    prior_d = None if prior_d_px is None else np.asarray(prior_d_px, float).reshape(n, 2)
    prior_t = None if prior_dtheta_deg is None else np.asarray(prior_dtheta_deg, float).reshape(n)
    cam, cam_note = None, "not measured (no fixed region given)"
    if fixed_mask is not None:
        cam, cam_note = camera_motion(g0, g1, np.asarray(fixed_mask, np.uint8), rods.lens_k, modes_c * f)
        if cam is not None:
            lens = _lens(rods.lens_k)
            if prior_d is not None:  # the priors are in the first photo's view: into the later one's
                fin = np.all(np.isfinite(prior_d), axis=1)
                seen = lens.distort(cam.forward(lens.undistort(rods.xy_px[fin] + prior_d[fin], (h, w))), (h, w))
                prior_d = prior_d.copy()
                prior_d[fin] = seen - rods.xy_px[fin]
            if prior_t is not None:
                prior_t = prior_t + cam.rot_deg
    windows, angles = [], []
    for i in range(n):
        wi = list(base_windows)
        rc = rods.r_px[i] / f
        if prior_d is not None and np.all(np.isfinite(prior_d[i])):
            wi.insert(0, (prior_d[i, 0] / f, prior_d[i, 1] / f, half, half))
        windows.append(wi)
        if prior_t is not None and np.isfinite(prior_t[i]):
            angles.append(_angle_grid(rc, float(prior_t[i]), max(8.0, 0.4 * max_rot_deg)))
        else:
            angles.append(_angle_grid(rc, 0.0, max_rot_deg))
    t_modes = time.perf_counter()

    # templates for the refinement (raw grey: a high-pass would mix in the neighbours)
    rad = MASK_R * rods.r_px
    lv1_0, lv1_1 = _smooth(g0, GN_SMOOTH_PX), _smooth(g1, GN_SMOOTH_PX)
    tpl1 = _templates(lv1_0, rods, rad, use_nonrot=False)
    tpl2 = _templates(g0, rods, rad, use_nonrot=True)

    status = np.full(n, "low_correlation", dtype=object)
    pass_no = np.zeros(n, int)
    p_fin = np.full((n, 3), np.nan)
    zncc = np.full(n, np.nan)
    uniq = np.full(n, np.nan)
    r_small_px = r_small
    second_d = np.full((n, 2), np.nan)

    def run_pass(sel, wins, angs, pno):
        co = _coarse_search(c0, c1, f, rods, sel, wins, angs)
        ok_c = np.isfinite(co.best)
        s2 = sel[ok_c[sel]]
        p0 = np.column_stack([co.d_px, co.theta_rad])
        p1, _z1, _t1, _i1 = _refine(lv1_1, tpl1, rods, p0, s2, LEVEL1_TOL_PX, LEVEL1_MAX_ITER)
        p2, z2, zt2, it2 = _refine(g1, tpl2, rods, p1, s2[np.isfinite(p1[s2, 0])])
        # the competing peaks are refined too: the link is the candidate whose face fits
        # best, and it stands only if its residual (1 - zncc) is clearly below that of
        # the best competitor (uniqueness = residual ratio)
        cand_p = [p2]
        cand_z = [zt2]
        cand_it = [it2]
        for kk in range(co.alt_v.shape[1]):
            # a competitor far weaker than the best at the coarse level is no rival
            sec = s2[np.all(np.isfinite(co.alt_d_px[s2, kk]), axis=1)
                     & (co.alt_v[s2, kk] >= np.maximum(RIVAL_MIN_NCC, RIVAL_MIN_FRAC * co.best[s2]))]
            q2 = np.full((n, 3), np.nan)
            ztq = np.full(n, np.nan)
            itq = np.zeros(n, np.int64)
            if len(sec):
                q0 = np.column_stack([co.alt_d_px[:, kk], co.alt_theta_rad[:, kk]])
                q1, _a, _b, _c = _refine(lv1_1, tpl1, rods, q0, sec, LEVEL1_TOL_PX, LEVEL1_MAX_ITER)
                q2, _zq, ztq, itq = _refine(g1, tpl2, rods, q1, sec[np.isfinite(q1[sec, 0])], RIVAL_TOL_PX,
                                            RIVAL_MAX_ITER)
            cand_p.append(q2)
            cand_z.append(ztq)
            cand_it.append(itq)
        CP = np.stack(cand_p, axis=1)  # (N, K+1, 3)
        CZ = np.stack(cand_z, axis=1)  # (N, K+1)
        CI = np.stack(cand_it, axis=1)
        u_f = np.zeros(n)
        z_rival = np.full(n, np.nan)
        swapped = []
        for i in s2:
            z_i = np.where(np.isfinite(CZ[i]) & np.isfinite(CP[i, :, 0]), CZ[i], -np.inf)
            if not np.isfinite(z_i.max()):
                continue
            kb = int(np.argmax(z_i))
            if kb != 0 and np.isfinite(p2[i, 0]) and math.hypot(CP[i, kb, 0] - p2[i, 0], CP[i, kb, 1] - p2[i, 1]) \
                    <= SECOND_PEAK_R * rods.r_px[i]:
                kb = 0  # that competitor slid onto the best peak: the same candidate
            if kb != 0:
                p2[i], zt2[i], it2[i] = CP[i, kb], CZ[i, kb], CI[i, kb]
                co.d_px[i] = co.alt_d_px[i, kb - 1]
                swapped.append(i)
            # competitors that converged onto the best are shoulders of it, not rivals
            sep = np.hypot(CP[i, :, 0] - p2[i, 0], CP[i, :, 1] - p2[i, 1])
            rival = np.isfinite(z_i) & (sep > SECOND_PEAK_R * rods.r_px[i])
            if rival.any():
                kr = int(np.argmax(np.where(rival, z_i, -np.inf)))
                second_d[i] = CP[i, kr, :2]
                zs = z_i[kr]
                z_rival[i] = zs
                u_f[i] = (1.0 - zt2[i]) / max(1.0 - zs, 1e-9) if zs > 0 else 0.0
        if swapped:
            # a competitor won: converge it fully (it was refined with fewer iterations)
            sw = np.asarray(swapped)
            pf, _zf, ztf, itf = _refine(g1, tpl2, rods, p2, sw)
            p2[sw], zt2[sw], it2[sw] = pf[sw], ztf[sw], itf[sw]
            for i in sw:
                if np.isfinite(z_rival[i]) and z_rival[i] > 0:
                    u_f[i] = (1.0 - zt2[i]) / max(1.0 - z_rival[i], 1e-9)
        for i in sel:
            if not co.inside[i]:
                status[i] = "left_view"
                continue
            if not ok_c[i]:
                continue
            u = float(u_f[i])
            uniq[i] = u
            p_fin[i] = p2[i]
            zncc[i] = zt2[i]
            if not np.isfinite(p2[i, 0]):
                status[i] = "left_view" if _disc_outside(rods, i, p1[i] if np.isfinite(p1[i, 0]) else p0[i], h, w) \
                    else "not_converged"
                continue
            jump = math.hypot(p2[i, 0] - co.d_px[i, 0], p2[i, 1] - co.d_px[i, 1])
            # (hitting the iteration cap alone is no failure: the last steps are tiny)
            if jump > REFINE_JUMP_R * max(r_small_px, rods.r_px[i] * 0.5) + f:
                status[i] = "not_converged"
            elif not zt2[i] >= ZNCC_MIN:
                status[i] = "low_correlation"
            elif not u <= UNIQUENESS_MAX:
                status[i] = "ambiguous"
            else:
                status[i] = STATUS_OK
                pass_no[i] = pno

    run_pass(np.arange(n), windows, angles, 1)
    t_p1 = time.perf_counter()

    # pass 2: rods that moved unlike the rigid parts, searched about their neighbours
    tree = cKDTree(rods.xy_px)
    r_large = float(np.max(rods.r_px))
    for _rep in range(2):
        todo = np.nonzero((status == "low_correlation") | (status == "not_converged"))[0]
        if len(todo) == 0:
            break
        ok_idx = status == STATUS_OK
        wins2, sel2 = {}, []
        for i in todo:
            nb = [j for j in tree.query_ball_point(rods.xy_px[i], NB_RADIUS_R * r_large) if j != i and ok_idx[j]]
            if len(nb) < 1:
                continue
            wins2[i] = [_neighbour_window(p_fin[nb, :2] / f, half)]
            sel2.append(i)
        if not sel2:
            break
        wl = [wins2.get(i, []) for i in range(n)]
        prev = status.copy()
        run_pass(np.asarray(sel2), wl, angles, 2)
        if np.all(prev == status):
            break
    t_p2 = time.perf_counter()

    # consistency with the neighbours' field (a jump onto a neighbour is >= 2 small radii)
    def field_range(i):
        nb = [j for j in tree.query_ball_point(rods.xy_px[i], NB_RADIUS_R * r_large) if j != i and status[j] == STATUS_OK]
        if len(nb) < NB_MIN:
            return None
        d = p_fin[nb, :2]
        lo, hi = d.min(axis=0), d.max(axis=0)
        margin = NB_MARGIN_R * r_small + NB_MARGIN_SPREAD * (hi - lo)
        return lo - margin, hi + margin

    def fits(d, rng_):
        return bool(np.all(d >= rng_[0]) and np.all(d <= rng_[1]))

    for _rep in range(2):
        changed = False
        for i in np.nonzero(status == STATUS_OK)[0]:
            rng_ = field_range(i)
            if rng_ is not None and not fits(p_fin[i, :2], rng_):
                status[i] = "inconsistent"
                changed = True
        if not changed:
            break
    # an ambiguous rod whose best peak fits its neighbours' field and whose second does
    # not (a look-alike neighbour, e.g. a small rod whose marker lines up) is linked
    for i in np.nonzero(status == "ambiguous")[0]:
        rng_ = field_range(i)
        if rng_ is None or not np.all(np.isfinite(second_d[i])):
            continue
        if fits(p_fin[i, :2], rng_) and not fits(second_d[i], rng_):
            status[i] = STATUS_OK
            pass_no[i] = 3
    anchored = _anchor_links(rods, p_fin[:, :2], status == STATUS_OK, r_small)
    # an ambiguous rod whose best peak moves like a touching anchored rod and whose
    # second peak like none is linked too (its look-alike sits across the shear plane)
    for i in np.nonzero((status == "ambiguous") & np.all(np.isfinite(second_d), axis=1))[0]:
        nb = [j for j in tree.query_ball_point(rods.xy_px[i], ANCHOR_CONTACT * (rods.r_px[i] + r_large))
              if j != i and anchored[j]]
        nb = [j for j in nb if math.dist(rods.xy_px[i], rods.xy_px[j]) <= ANCHOR_CONTACT * (rods.r_px[i] + rods.r_px[j])]
        if not nb:
            continue
        dist = np.hypot(*(rods.xy_px[nb] - rods.xy_px[i]).T)
        tol = ANCHOR_TOL_R * r_small + ANCHOR_STRAIN * dist
        like_best = np.any(np.hypot(*(p_fin[nb, :2] - p_fin[i, :2]).T) <= tol)
        like_second = np.any(np.hypot(*(p_fin[nb, :2] - second_d[i]).T) <= tol)
        if like_best and not like_second:
            status[i] = STATUS_OK
            pass_no[i] = 3
    # ... or whose best peak lies close to the field interpolated from its touching
    # linked neighbours while the second lies far from it (inside the shear zone)
    for i in np.nonzero((status == "ambiguous") & np.all(np.isfinite(second_d), axis=1))[0]:
        nb = [j for j in tree.query_ball_point(rods.xy_px[i], ANCHOR_CONTACT * (rods.r_px[i] + r_large))
              if j != i and status[j] == STATUS_OK
              and math.dist(rods.xy_px[i], rods.xy_px[j]) <= ANCHOR_CONTACT * (rods.r_px[i] + rods.r_px[j])]
        if len(nb) < NB_MIN:
            continue
        wgt = 1.0 / np.hypot(*(rods.xy_px[nb] - rods.xy_px[i]).T)
        d_int = (wgt[:, None] * p_fin[nb, :2]).sum(axis=0) / wgt.sum()
        dev_b = math.hypot(*(p_fin[i, :2] - d_int))
        dev_s = math.hypot(*(second_d[i] - d_int))
        if dev_b <= FIELD_DEV_R * r_small and dev_s >= max(FIELD_DEV_RATIO * dev_b, 2 * FIELD_DEV_R * r_small):
            status[i] = STATUS_OK
            pass_no[i] = 3
    # one place holds one rod: a link landing on another link's rod is a look-alike (the
    # true rod turned or moved beyond the search, e.g. one partly hidden by the plate)
    _resolve_collisions(rods, p_fin[:, :2], status, zncc, tree, r_small, r_large)
    # rods left over may have rolled far (shear zone: tens of degrees between photos):
    # searched again about their neighbours' motion over every angle
    retry = np.nonzero(np.isin(status, ("low_correlation", "not_converged", "inconsistent", "ambiguous",
                                        "collision")))[0]
    wins3, sel3 = {}, []
    for i in retry:
        nb = [j for j in tree.query_ball_point(rods.xy_px[i], NB_RADIUS_R * r_large)
              if j != i and status[j] == STATUS_OK]
        if len(nb) < NB_MIN:
            continue
        wins3[i] = [_neighbour_window(p_fin[nb, :2] / f, half)]
        sel3.append(i)
    if sel3:
        before_retry = status.copy()
        keep = {i: (status[i], p_fin[i].copy(), zncc[i], uniq[i], second_d[i].copy()) for i in sel3}
        wl = [wins3.get(i, []) for i in range(n)]
        wide = [_angle_grid(rods.r_px[i] / f, 0.0, 180.0) if i in wins3 else angles[i] for i in range(n)]
        run_pass(np.asarray(sel3), wl, wide, 4)
        new_ok = [i for i in sel3 if status[i] == STATUS_OK]
        for i in new_ok:
            if not zncc[i] >= RETRY_ZNCC:
                status[i] = "low_correlation"
                continue
            rng_ = field_range(i)
            if rng_ is not None and not fits(p_fin[i, :2], rng_):
                status[i] = "inconsistent"
        # a retry that found nothing better leaves the first verdict and its scores
        for i in sel3:
            if status[i] != STATUS_OK and before_retry[i] in ("inconsistent", "collision"):
                status[i], p_fin[i], zncc[i], uniq[i], second_d[i] = keep[i]
        _resolve_collisions(rods, p_fin[:, :2], status, zncc, tree, r_small, r_large)
    # a link refused only by the neighbour rule stands on its own evidence when that is
    # strong and unambiguous: the face fits well, no refined rival comes near, the marker
    # read again in the later photo turns as the face does, and no other link holds the
    # place (a rod moving unlike its neighbours: the shear zone, a small rod among large)
    strong = np.nonzero((status == "inconsistent") & (zncc >= STRONG_ZNCC) & (uniq <= STRONG_UNIQ)
                        & np.isfinite(rods.marker_deg))[0]
    if len(strong):
        xy_s = rods.xy_px[strong] + p_fin[strong, :2]
        mk = _read_markers(g1, xy_s, rods.r_px[strong])
        th_s = np.degrees(p_fin[strong, 2])
        dm = _wrap_deg(mk - rods.marker_deg[strong])
        dm = np.where(np.abs(_wrap_deg(dm + 180.0 - th_s)) < np.abs(_wrap_deg(dm - th_s)), _wrap_deg(dm + 180.0), dm)
        lo_c = (cands.min(axis=0) - HULL_MARGIN_R * rc_small) * f
        hi_c = (cands.max(axis=0) + HULL_MARGIN_R * rc_small) * f
        for k in np.argsort(-zncc[strong]):
            i = strong[k]
            if not abs(float(_wrap_deg(dm[k] - th_s[k]))) <= MARKER_AGREE_DEG:
                continue
            if not (np.all(p_fin[i, :2] >= lo_c) and np.all(p_fin[i, :2] <= hi_c)):
                continue
            if _overlaps(rods, p_fin[:, :2], status == STATUS_OK, i):
                continue
            status[i] = STATUS_OK
            pass_no[i] = 5
    if anchored.any():
        reach = cKDTree(rods.xy_px[anchored])
        dist, _ = reach.query(rods.xy_px)
        status[(status == STATUS_OK) & ~anchored & (dist > ANCHOR_REACH_R * r_large)] = "unsupported"
    else:
        status[status == STATUS_OK] = "unsupported"
    t_cons = time.perf_counter()

    ok = status == STATUS_OK
    xy1 = rods.xy_px + p_fin[:, :2]
    th_corr = np.degrees(p_fin[:, 2])
    # markers: read in the later photo where the link stands
    mk1 = np.full(n, np.nan)
    has_m = ok & np.isfinite(rods.marker_deg)
    if has_m.any():
        mk1[has_m] = _read_markers(g1, xy1[has_m], rods.r_px[has_m])
    dth_m = _wrap_deg(mk1 - rods.marker_deg)
    # a line through the centre reads 180 deg off at random: take the reading nearest
    # the correlation's rotation
    alt = _wrap_deg(dth_m + 180.0)
    use_alt = np.abs(_wrap_deg(alt - th_corr)) < np.abs(_wrap_deg(dth_m - th_corr))
    dth_m = np.where(use_alt, alt, dth_m)
    agree = np.abs(_wrap_deg(dth_m - th_corr)) <= MARKER_AGREE_DEG
    # the face model holds the marker too and measured better than the marker reading
    # alone (imaging.bench_track: 0.56 vs 0.91 deg at 30 px/cm, 0.24 vs 0.23 at 60); the
    # reading is the independent check
    dtheta = _wrap_deg(th_corr)
    n_disagree = int(np.sum(np.isfinite(dth_m) & ~agree & ok))

    cand_d = p_fin[:, :2].copy()
    cand_t = _wrap_deg(th_corr)
    xy1 = np.where(ok[:, None], xy1, np.nan)
    d_px = np.where(ok[:, None], cand_d, np.nan)
    xy1_still = xy1  # where the rod would be seen had the camera stood still
    if cam is not None:
        lens = _lens(rods.lens_k)
        xy1_still = xy1.copy()
        xy1_still[ok] = lens.distort(cam.back(lens.undistort(xy1[ok], (h, w))), (h, w))
        d_px = xy1_still - rods.xy_px
        dtheta = _wrap_deg(dtheta - cam.rot_deg)
        th_corr = th_corr - cam.rot_deg
        dth_m = _wrap_deg(dth_m - cam.rot_deg)
    dtheta = np.where(ok, dtheta, np.nan)
    d_m = _physical(rods, xy1_still, (h, w))
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    camera = {"measured": cam is not None, **(cam.as_dict(centre) if cam is not None else {"note": cam_note})}
    # measured for refused links too (their status says why they were refused)
    quality = np.clip(zncc * (1.0 - np.clip(np.nan_to_num(uniq, nan=1.0), 0.0, 1.0)), 0.0, 1.0)
    quality = np.where(np.isfinite(quality), quality, 0.0)
    counts = {s: int(np.sum(status == s)) for s in ("ok", "left_view", "low_correlation", "ambiguous",
                                                     "not_converged", "inconsistent", "collision", "unsupported")}
    t_end = time.perf_counter()
    summary = {
        "n_rods": n,
        "n_linked": int(ok.sum()),
        "n_not_linked": int(n - ok.sum()),
        "status_counts": counts,
        "modes_px": (modes_c * f).tolist(),
        "coarse_factor": f,
        "n_marker_agrees": int(np.sum(ok & np.isfinite(dth_m) & agree)),
        "n_marker_disagrees": n_disagree,
        "median_zncc": float(np.nanmedian(zncc[ok])) if ok.any() else float("nan"),
        "camera": camera,
        "seconds": {"prepare": t_prep - t0, "modes": t_modes - t_prep, "pass1": t_p1 - t_modes, "pass2": t_p2 - t_p1,
                    "consistency": t_cons - t_p2, "markers": t_end - t_cons, "total": t_end - t0},
    }
    res = TrackResult(ids=rods.ids.copy(), xy0_px=rods.xy_px.copy(), xy1_px=xy1, d_px=d_px, dtheta_deg=dtheta,
                      dtheta_corr_deg=np.where(ok, _wrap_deg(th_corr), np.nan),
                      dtheta_marker_deg=np.where(ok, dth_m, np.nan),
                      d_m=d_m, quality=quality, status=status.astype(str), zncc=zncc, uniqueness=uniq, cand_d_px=cand_d,
                      cand_dtheta_deg=cand_t, r_px=rods.r_px.copy(), size_class=rods.size_class.copy(), pass_no=pass_no,
                      modes_px=modes_c * f, summary=summary)
    if ok.sum() < FEW_LINKS_FRAC * n:
        _check_scale(before, after, rods, res)
    log.info("tracked %d of %d rods in %.2f s", int(ok.sum()), n, t_end - t0)
    return res


def _neighbour_window(d: np.ndarray, half: float) -> tuple[float, float, float, float]:
    """Search window (centre x, y, half-widths x, y) spanning the neighbours' displacements
    ``d`` (K, 2), widened by ``half`` on each side (coarse pixels)."""
    lo, hi = d.min(axis=0), d.max(axis=0)
    mid = 0.5 * (lo + hi)
    return (mid[0], mid[1], 0.5 * (hi[0] - lo[0]) + half, 0.5 * (hi[1] - lo[1]) + half)


def _anchor_links(rods: Rods, d_px: np.ndarray, linked: np.ndarray, r_small: float) -> np.ndarray:
    """Links in connected patches of at least ANCHOR_MIN_RODS touching rods that move alike."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(rods.r_px)
    idx = np.nonzero(linked)[0]
    out = np.zeros(n, bool)
    # a short rod list (a few rods picked by hand) cannot hold ANCHOR_MIN_RODS
    min_rods = min(ANCHOR_MIN_RODS, max(3, int(math.ceil(0.3 * n))))
    if len(idx) < min_rods:
        return out
    xy = rods.xy_px[idx]
    pairs = cKDTree(xy).query_pairs(ANCHOR_CONTACT * 2 * float(np.max(rods.r_px[idx])), output_type="ndarray")
    if len(pairs) == 0:
        return out
    i, j = idx[pairs[:, 0]], idx[pairs[:, 1]]
    dist = np.hypot(*(rods.xy_px[i] - rods.xy_px[j]).T)
    touch = dist <= ANCHOR_CONTACT * (rods.r_px[i] + rods.r_px[j])
    alike = np.hypot(*(d_px[i] - d_px[j]).T) <= ANCHOR_TOL_R * r_small + ANCHOR_STRAIN * dist
    e = touch & alike
    g = coo_matrix((np.ones(int(e.sum())), (i[e], j[e])), shape=(n, n))
    _nc, lab = connected_components(g, directed=False)
    size = np.bincount(lab, minlength=n)
    out[idx] = size[lab[idx]] >= min_rods
    return out


def _overlaps(rods: Rods, d_px: np.ndarray, linked: np.ndarray, i: int) -> bool:
    """True if rod ``i``'s place in the later photo overlaps that of a linked rod."""
    xy1 = rods.xy_px + d_px
    near = np.nonzero(linked & (np.hypot(*(xy1 - xy1[i]).T) < COLLIDE_FRAC * (rods.r_px + rods.r_px[i])))[0]
    return bool(np.any(near != i))


def _resolve_collisions(rods: Rods, d_px: np.ndarray, status: np.ndarray, zncc: np.ndarray, tree,
                        r_small: float, r_large: float) -> None:
    """Links whose rods would overlap in the later photo: keep the one the field confirms.

    Of two links landing on one place (centres closer than COLLIDE_FRAC of the sum of the
    radii; touching rods are a sum apart), the one within FIELD_DEV_R small radii of the
    field interpolated from its touching linked neighbours stays if the other lies
    FIELD_DEV_RATIO times (and 2 FIELD_DEV_R radii) farther from its own; otherwise both
    are refused (status ``collision``).  An ambiguous rod fitting at STRONG_ZNCC on a
    linked rod's place refuses that link unless the field confirms the link likewise.
    ``status`` is changed in place.
    """
    ok = status == STATUS_OK
    idx = np.nonzero(ok)[0]
    if len(idx) < 1:
        return
    xy1 = rods.xy_px[idx] + d_px[idx]
    pairs = cKDTree(xy1).query_pairs(COLLIDE_FRAC * 2 * r_large, output_type="ndarray") if len(idx) > 1 else []
    bad = []
    for a, b in pairs:
        i, k = idx[a], idx[b]
        if math.dist(xy1[a], xy1[b]) < COLLIDE_FRAC * (rods.r_px[i] + rods.r_px[k]):
            bad.append((i, k))
    # an ambiguous rod whose face fits strongly at a linked rod's place claims it too: it
    # may be the true owner, refused only for a look-alike rival, and the link the intruder
    # (refused rods of other kinds already failed a test of their own place)
    claim = np.nonzero((status == "ambiguous") & (zncc >= STRONG_ZNCC) & np.all(np.isfinite(d_px), axis=1))[0]
    claims = []
    if len(claim):
        xy_c = rods.xy_px[claim] + d_px[claim]
        for a, near in enumerate(cKDTree(xy1).query_ball_point(xy_c, COLLIDE_FRAC * 2 * r_large)):
            k = claim[a]
            for b in near:
                i = idx[b]
                if math.dist(xy_c[a], xy1[b]) < COLLIDE_FRAC * (rods.r_px[i] + rods.r_px[k]):
                    claims.append((i, k))
    if not bad and not claims:
        return
    involved = {i for pr in bad + claims for i in pr}

    def dev(i):
        nb = [j for j in tree.query_ball_point(rods.xy_px[i], ANCHOR_CONTACT * (rods.r_px[i] + r_large))
              if j != i and ok[j] and j not in involved
              and math.dist(rods.xy_px[i], rods.xy_px[j]) <= ANCHOR_CONTACT * (rods.r_px[i] + rods.r_px[j])]
        if not nb:
            return math.inf
        wgt = 1.0 / np.hypot(*(rods.xy_px[nb] - rods.xy_px[i]).T)
        d_int = (wgt[:, None] * d_px[nb]).sum(axis=0) / wgt.sum()
        return math.hypot(*(d_px[i] - d_int))

    def clearly(da, db):
        return da <= FIELD_DEV_R * r_small and db >= max(FIELD_DEV_RATIO * da, 2 * FIELD_DEV_R * r_small)

    refuse, keep = set(), set()
    for i, k in bad:
        di, dk = dev(i), dev(k)
        for a, da, db in ((i, di, dk), (k, dk, di)):
            if clearly(da, db):
                keep.add(a)
        refuse.update((i, k))
    for i, k in claims:
        # the link stays only where the field confirms it against the claim
        if not clearly(dev(i), dev(k)):
            refuse.add(i)
    for i in refuse - keep:
        status[i] = "collision"


def _disc_outside(rods: Rods, i: int, p: np.ndarray, h: int, w: int) -> bool:
    x = rods.xy_px[i, 0] + p[0]
    y = rods.xy_px[i, 1] + p[1]
    r = MASK_R * rods.r_px[i] + 2
    return bool(x - r < 0 or y - r < 0 or x + r > w - 1 or y + r > h - 1)


def _lens(lens_k):
    """The :class:`imaging.lens.LensModel` of radial coefficients ``(k1[, k2])``."""
    from imaging.lens import LensModel

    return LensModel(float(lens_k[0]), float(lens_k[1]) if len(lens_k) > 1 else 0.0)


def _physical(rods: Rods, xy1: np.ndarray, shape) -> np.ndarray:
    if rods.px_per_m is None or not rods.px_per_m > 0:
        return np.full((len(rods.r_px), 2), np.nan)
    lens = _lens(rods.lens_k)
    u0 = lens.undistort(rods.xy_px, shape)
    fin = np.all(np.isfinite(xy1), axis=1)
    u1 = np.full_like(xy1, np.nan)
    if fin.any():
        u1[fin] = lens.undistort(xy1[fin], shape)
    d = u1 - u0
    if rods.tilt_deg:
        from imaging.detect import level

        d = level(d, -math.radians(rods.tilt_deg))
    return np.column_stack([d[:, 0] / rods.px_per_m, -d[:, 1] / rods.px_per_m])


# ----------------------------------------------------------------------------------------
# the camera's own motion between photos
# ----------------------------------------------------------------------------------------
@dataclass
class CameraMotion:
    """Rigid motion of what is fixed in the laboratory, from the first photo to a later one.

    A camera bumped or remounted between photos moves every rod in the later photo by the
    same rigid motion; :func:`track` with a ``fixed_mask`` removes it from the
    displacements and rotations.

    Attributes
    ----------
    matrix : ndarray of shape (2, 3)
        In undistorted pixels (:mod:`imaging.lens`): a fixed point at ``u`` in the first
        photo appears at ``matrix[:, :2] @ u + matrix[:, 2]`` in the later one.
    cc : float
        Correlation of the fixed region of the two photos at the fitted motion (ECC).
    """

    matrix: np.ndarray
    cc: float

    @property
    def rot_deg(self) -> float:
        """Rotation of the view, counter-clockwise on screen positive [deg]."""
        return -math.degrees(math.atan2(self.matrix[1, 0], self.matrix[0, 0]))

    def forward(self, u: np.ndarray) -> np.ndarray:
        """Where points ``u`` (N, 2) of the first photo appear in the later one."""
        return u @ self.matrix[:, :2].T + self.matrix[:, 2]

    def back(self, u: np.ndarray) -> np.ndarray:
        """Points ``u`` (N, 2) of the later photo in the first photo's view."""
        return (u - self.matrix[:, 2]) @ np.linalg.inv(self.matrix[:, :2]).T

    def as_dict(self, at_px) -> dict:
        """JSON summary; the shift is that of the point ``at_px`` (e.g. the specimen's centre)."""
        d = self.forward(np.asarray(at_px, float).reshape(1, 2))[0] - np.asarray(at_px, float)
        return {"dx_px": float(d[0]), "dy_px": float(d[1]), "rot_deg": self.rot_deg, "cc": self.cc}


def upper_box_mask(shape, rods: Rods, lower_depth_m: float) -> np.ndarray:
    """The part of the photo that stands still in the laboratory: beside the upper (fixed)
    half of the box and above the shear plane, with the specimen, the loading plate and
    the moving lower half left out.

    The specimen's sides and floor are found from the rods (levelled and undistorted
    with ``rods.tilt_deg`` and ``rods.lens_k``); the shear plane lies ``lower_depth_m``
    above the floor. The region keeps :data:`CAMERA_MARGIN_R` small radii off both.

    Parameters
    ----------
    shape : tuple
        (H, W) of the photos.
    rods : Rods
        The rods of the first photo, with their scale.
    lower_depth_m : float
        Depth of the lower half (``apparatus.lower_depth_m``) [m].

    Returns
    -------
    ndarray of shape (H, W), uint8
        1 on the fixed region.
    """
    from imaging.detect import level

    if rods.px_per_m is None or not rods.px_per_m > 0:
        raise ImagingError("the camera's motion needs the photo's scale; give --px-per-cm or the case's px_per_cm")
    h, w = int(shape[0]), int(shape[1])
    lens = _lens(rods.lens_k)
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    beta = -math.radians(rods.tilt_deg)

    def box_frame(p):
        return level(lens.undistort(p, (h, w)), beta, centre)

    v = box_frame(rods.xy_px)
    r = rods.r_px
    margin = CAMERA_MARGIN_R * float(np.percentile(r, 5))
    plane = float(np.max(v[:, 1] + r)) - lower_depth_m * rods.px_per_m  # y down
    x_lo, x_hi = float(np.min(v[:, 0] - r)), float(np.max(v[:, 0] + r))
    step = 4  # the region's outline needs no finer grid
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    q = box_frame(np.column_stack([xs.ravel(), ys.ravel()]).astype(float))
    on = ((q[:, 0] < x_lo - margin) | (q[:, 0] > x_hi + margin)) & (q[:, 1] < plane - margin)
    mask = cv2.resize(on.reshape(xs.shape).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    edge = max(2, int(0.01 * min(h, w)))  # the fit samples the later photo beyond the region
    mask[:edge] = 0
    mask[-edge:] = 0
    mask[:, :edge] = 0
    mask[:, -edge:] = 0
    return mask


def _ecc(t, img, mask, warp, iters):
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, iters, 1e-6)
    try:
        cc, warp = cv2.findTransformECC(t, img, warp.astype(np.float32), cv2.MOTION_EUCLIDEAN, crit, mask, 5)
    except cv2.error:  # the fit diverged or the region holds no texture
        return -1.0, warp
    return float(cc), warp


def camera_motion(before_grey: np.ndarray, after_grey: np.ndarray, mask: np.ndarray, lens_k=(0.0, 0.0),
                  starts_px=()) -> tuple[CameraMotion | None, str]:
    """Measure the rigid motion of the photo's fixed region between two photos.

    The region (:func:`upper_box_mask`) of the first photo is fitted into the later one
    by the enhanced correlation coefficient (OpenCV's ECC, translation and rotation),
    first on a reduced copy from each start, then at full resolution from the best. The
    motion fitted in the photo's pixels is turned into undistorted pixels by a rigid
    least-squares fit over the region.

    Parameters
    ----------
    before_grey, after_grey : ndarray of shape (H, W), float32
    mask : ndarray of shape (H, W), uint8
    lens_k : tuple of float
        Radial lens coefficients.
    starts_px : sequence of (2,)
        Further start shifts [px] beside none (the whole photos' rigid motions).

    Returns
    -------
    motion : CameraMotion or None
        None where the region is too small or its fit too poor to believe.
    reason : str
        Why there is no motion ("" when there is one).
    """
    h, w = mask.shape
    if mask.mean() < CAMERA_MIN_AREA:
        return None, (f"the photo shows too little beside the upper box ({100 * mask.mean():.1f}% of it; "
                      f"needs {100 * CAMERA_MIN_AREA:g}%)")
    f = max(1, int(math.ceil(h / CAMERA_COARSE_PX)))
    size = (max(1, w // f), max(1, h // f))
    t_c = cv2.resize(before_grey, size, interpolation=cv2.INTER_AREA)
    i_c = cv2.resize(after_grey, size, interpolation=cv2.INTER_AREA)
    m_c = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    best_cc, best = -1.0, None
    for s in [(0.0, 0.0)] + [tuple(map(float, s)) for s in starts_px]:
        warp = np.array([[1.0, 0.0, s[0] / f], [0.0, 1.0, s[1] / f]])
        cc, warp = _ecc(t_c, i_c, m_c, warp, 100)
        if cc > best_cc:
            best_cc, best = cc, warp
    if best is None or best_cc < 0:
        return None, "the region beside the upper box could not be fitted (no texture?)"
    warp = np.asarray(best, float).copy()
    warp[:, 2] *= f
    if f > 1:
        best_cc, warp = _ecc(before_grey, after_grey, mask, warp, 50)
        warp = np.asarray(warp, float)
    if not best_cc >= CAMERA_MIN_CC:
        return None, (f"the region beside the upper box fits at a correlation of only {best_cc:.2f} "
                      f"(needs {CAMERA_MIN_CC:g}): something there moved, or the light changed")
    # the fit's rigid motion in the photo's pixels -> undistorted pixels (a camera's
    # motion is rigid in the undistorted view): least squares over the region
    ys, xs = np.nonzero(mask[::8, ::8])
    p = np.column_stack([xs, ys]).astype(float) * 8.0
    q = p @ warp[:, :2].T + warp[:, 2]
    lens = _lens(lens_k)
    p, q = lens.undistort(p, (h, w)), lens.undistort(q, (h, w))
    pc, qc = p - p.mean(axis=0), q - q.mean(axis=0)
    phi = math.atan2(float(np.sum(pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0])), float(np.sum(pc * qc)))
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    shift = q.mean(axis=0) - p.mean(axis=0) @ rot.T
    return CameraMotion(matrix=np.column_stack([rot, shift]), cc=float(best_cc)), ""


def _check_scale(before, after, rods: Rods, res: TrackResult) -> None:
    """Few links: tell another scale apart from another specimen (or a changed view)."""
    from imaging.detect import detect

    n_ok = int(res.linked.sum())
    try:
        d0 = detect(before, free_sizes=True, diameters_cm=None, markers=False, _quiet=True)
        d1 = detect(after, free_sizes=True, diameters_cm=None, markers=False, _quiet=True)
        ratio = float(np.median(d1.r_px) / np.median(d0.r_px))
    except ImagingError:
        ratio = float("nan")
    res.summary["radius_ratio_after_before"] = ratio
    if np.isfinite(ratio) and abs(ratio - 1.0) > SCALE_MISMATCH:
        raise ImagingError(
            f"the later photo is at another scale: its rods appear {ratio:.2f}x the size of the first photo's "
            f"(only {n_ok} of {len(res)} rods link); use photos taken at the same zoom and camera distance")
    res.summary["warning"] = (
        f"only {n_ok} of {len(res)} rods link: the later photo may show another specimen or another field of view")
    log.warning("%s", res.summary["warning"])


def track_series(before: np.ndarray, afters: Sequence[np.ndarray], rods: Rods | None = None, *,
                 shift_priors_px: Sequence | None = None, progress=None, **kwargs) -> list[TrackResult]:
    """Track the rods of the first photo through several later photos.

    Each later photo is matched against the first one (cumulative field, no drift), with
    the previous photo's result as the per-rod prior; the incremental field is the
    difference of consecutive cumulative fields.

    Parameters
    ----------
    before : ndarray of shape (H, W) or (H, W, 3)
    afters : sequence of ndarray
        Later photos in the order they were taken.
    rods : Rods, optional
        Rods of `before` (default: detected once).
    shift_priors_px : sequence of (2,) or None, optional
        Known relative motion of the halves for each later photo [px] (see :func:`track`).
    progress : callable, optional
        Called as ``progress(k)`` after each photo.
    **kwargs
        Passed to :func:`track` (``px_per_cm``, ``max_rot_deg``, ``detect_kwargs``).

    Returns
    -------
    list of TrackResult
        With ``inc_d_px``, ``inc_dtheta_deg`` and ``dtheta_unwrapped_deg`` set.
    """
    if rods is None:
        kw = dict(kwargs.get("detect_kwargs") or {})
        if kwargs.get("px_per_cm") is not None:
            kw.setdefault("px_per_cm", kwargs["px_per_cm"])
        rods, _det = detect_rods(before, **kw)
    out: list[TrackResult] = []
    prev_d = prev_t = None
    for k, after in enumerate(afters):
        sp = None if shift_priors_px is None else shift_priors_px[k]
        res = track(before, after, rods, shift_prior_px=sp, prior_d_px=prev_d, prior_dtheta_deg=prev_t, **kwargs)
        th = res.dtheta_deg
        if prev_t is not None:
            unw = np.where(np.isfinite(prev_t), prev_t + _wrap_deg(th - prev_t), th)
        else:
            unw = th.copy()
        if prev_d is None:
            res.inc_d_px, res.inc_dtheta_deg = res.d_px.copy(), unw.copy()
        else:
            res.inc_d_px = res.d_px - out[-1].d_px
            res.inc_dtheta_deg = unw - out[-1].dtheta_unwrapped_deg
        res.dtheta_unwrapped_deg = unw
        out.append(res)
        # the prior of the next photo: this one where linked, else the one before
        prev_d = res.d_px if prev_d is None else np.where(np.isfinite(res.d_px), res.d_px, prev_d)
        prev_t = unw if prev_t is None else np.where(np.isfinite(unw), unw, prev_t)
        if progress is not None:
            progress(k)
    return out
