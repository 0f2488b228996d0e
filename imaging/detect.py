"""Rod detection: specimen photo -> centre, radius, size class and marker angle per rod.

The steps, each a function of this module:

1. :func:`face_image` picks the grey channel that separates faces from gaps best
   (Otsu separability of luminance, R, G, B and max).
2. :func:`flatten` removes uneven lighting: local face and gap levels from tile
   percentiles, interpolated smoothly, map the photo to 0 (gap) .. 1 (face).
3. :func:`find_seeds` thresholds faces and takes maxima of the distance transform,
   thinned by a greedy non-maximum suppression, as seeds; this splits touching faces.
   A second, coarse seed set (closing and hole filling at the large-rod scale) seeds
   large faces that dark texture cuts into pieces.
4. :func:`fit_circles` casts 72 rays from every seed (all rods at once, one
   ``cv2.remap``), locates the face/gap edge on every ray to sub-pixel precision (the
   first down-crossing of a level set at 0.65 of that ray's own face level, linearly
   interpolated), and fits a circle by iteratively reweighted geometric least squares
   (Tukey), which rejects rays that hit the marker, a pit or a neighbour's contact.
   The rays are re-cast from the fitted centre (three passes, the last in a narrow
   band), so that they cross the edge at right angles.  A per-ray level matters: the
   highlight and the lit side of a chamfer make one side of every face brighter, and a
   level per rod moved the centres ~0.12 px towards the light.
5. :func:`_select` keeps non-conflicting fits by quality (and tries the merged circle
   of two deeply overlapping fits: halves of one textured face).
6. The specimen region is the cluster of touching rods plus whatever lies inside the
   box walls that their outer rods line up with (bolt heads, frame and plate give no
   rods); the radius bias of the edge detector (dark rim, blur, edge level) is
   measured per photo against the nominal sizes and removed; size classes and markers
   (:mod:`imaging.markers`) are read; pixel positions go to the physical frame
   (lens undistortion, scale given or from the box's inner width).
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from imaging import config as C
from imaging.errors import ImagingError
from imaging.io import to_float

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------------------
# grey image and lighting
# ----------------------------------------------------------------------------------------
def _otsu_separability(g: np.ndarray) -> float:
    if not float(g.max()) - float(g.min()) > 1e-6:
        return 0.0
    hist, edges = np.histogram(g, bins=128, range=(float(g.min()), float(g.max()) + 1e-9))
    p = hist.astype(np.float64) / max(hist.sum(), 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(p)
    mu = np.cumsum(p * centres)
    mu_t = mu[-1]
    var_t = float(np.sum(p * (centres - mu_t) ** 2))
    if var_t <= 0:
        return 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        sb = (mu_t * w0 - mu) ** 2 / (w0 * (1 - w0))
    return float(np.nanmax(sb) / var_t)


def face_image(img: np.ndarray, channel: str = "auto") -> tuple[np.ndarray, str]:
    """Grey image in which rod faces are bright and gaps dark.

    Parameters
    ----------
    img : ndarray of shape (H, W) or (H, W, 3)
        Photo (RGB if colour), any integer or float dtype.
    channel : {"auto", "lum", "R", "G", "B", "max"}
        ``auto`` picks the candidate with the best Otsu separability.

    Returns
    -------
    grey : ndarray of shape (H, W), float32 in [0, 1]
    channel : str
        The channel used.
    """
    f = to_float(img)
    if f.ndim == 2:
        return np.ascontiguousarray(f), "grey"
    f = f[:, :, :3]
    cands = {
        "lum": lambda: f @ np.array([0.299, 0.587, 0.114], np.float32),
        "R": lambda: f[:, :, 0],
        "G": lambda: f[:, :, 1],
        "B": lambda: f[:, :, 2],
        "max": lambda: f.max(axis=2),
    }
    if channel != "auto":
        if channel not in cands:
            raise ImagingError(f"unknown grey channel {channel!r}; use one of auto, {', '.join(cands)}")
        return np.ascontiguousarray(cands[channel]()), channel
    step = max(1, int(math.sqrt(f.shape[0] * f.shape[1] / 250_000)))
    fsub = f[::step, ::step]
    sub = {
        "lum": lambda: fsub @ np.array([0.299, 0.587, 0.114], np.float32),
        "R": lambda: fsub[:, :, 0], "G": lambda: fsub[:, :, 1], "B": lambda: fsub[:, :, 2],
        "max": lambda: fsub.max(axis=2),
    }
    best, best_s = "lum", -1.0
    for name in C.GREY_CANDIDATES:
        g = sub[name]()
        lo, hi = np.percentile(g, (1, 99))
        if hi - lo < C.BLANK_RANGE:
            # a channel the light hardly reaches (a photo lit in one colour): its few grey
            # levels split cleanly, so Otsu's measure favours it, but it shows nothing
            continue
        s = _otsu_separability(g)
        if s > best_s + 0.01:  # prefer the earlier (less noisy) candidate on ties
            best, best_s = name, s
    return np.ascontiguousarray(cands[best]()), best


def flatten(grey: np.ndarray, r_max_px: float) -> np.ndarray:
    """Map a photo with uneven lighting to 0 (gap level) .. 1 (face level).

    Parameters
    ----------
    grey : ndarray of shape (H, W), float
    r_max_px : float
        Radius of the largest rods [px]; sets the tile size of the level estimate.

    Returns
    -------
    ndarray of shape (H, W), float32 (not clipped)
    """
    h, w = grey.shape
    step = int(max(8, round(C.FLAT_TILE_R * r_max_px / 2)))
    ny, nx = max(1, math.ceil(h / step)), max(1, math.ceil(w / step))
    pad_y, pad_x = ny * step - h, nx * step - w
    g = np.pad(grey, ((0, pad_y), (0, pad_x)), mode="reflect") if (pad_y or pad_x) else grey
    # tiles of 2 x 2 steps centred on the step grid: overlap gives a smoother estimate
    gp = np.pad(g, ((step // 2, step - step // 2), (step // 2, step - step // 2)), mode="reflect")
    hi = np.empty((ny, nx), np.float32)
    lo = np.empty((ny, nx), np.float32)
    sub = max(1, step // 24)  # percentiles of a subsample are as good and much faster
    for iy in range(ny):
        rows = gp[iy * step : iy * step + 2 * step : sub]
        for ix in range(nx):
            t = rows[:, ix * step : ix * step + 2 * step : sub]
            lo[iy, ix], hi[iy, ix] = np.percentile(t, (C.FLAT_GAP_PCT, C.FLAT_FACE_PCT))
    contrast = hi - lo
    good = contrast > C.FLAT_MIN_CONTRAST_FRAC * np.median(contrast[contrast > 0]) if np.any(contrast > 0) else contrast > 0
    if not np.any(good):
        raise ImagingError("photo has no contrast between rod faces and gaps (blank or uniform image)")
    if not np.all(good):
        # empty tiles borrow the levels of the nearest textured tile
        _, (iy, ix) = ndimage.distance_transform_edt(~good, return_indices=True)
        hi, lo = hi[iy, ix], lo[iy, ix]
    hi = cv2.GaussianBlur(hi, (0, 0), 0.7) if min(ny, nx) > 2 else hi
    lo = cv2.GaussianBlur(lo, (0, 0), 0.7) if min(ny, nx) > 2 else lo
    hi_f = cv2.resize(hi, (nx * step, ny * step), interpolation=cv2.INTER_LINEAR)[:h, :w]
    lo_f = cv2.resize(lo, (nx * step, ny * step), interpolation=cv2.INTER_LINEAR)[:h, :w]
    den = np.maximum(hi_f - lo_f, 1e-3)
    return ((grey - lo_f) / den).astype(np.float32)


# ----------------------------------------------------------------------------------------
# seeds
# ----------------------------------------------------------------------------------------
def exact_distance(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance of every nonzero pixel to the nearest zero pixel [px], float32.

    OpenCV's precise transform is exact but for its last step: with one thread its square
    root differs by one ulp from call to call (the same mask gives different seeds). The
    squared distances are integers, so rounding them back and taking the root here gives
    the exact transform, the same on every call (a root one ulp off still rounds back to its
    integer up to distances of 1,365 px, checked for every integer; a rod's face is far
    smaller).
    """
    dt = cv2.distanceTransform(np.ascontiguousarray(mask, np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.sqrt(np.rint(dt.astype(np.float64) ** 2)).astype(np.float32)


def find_seeds(mask: np.ndarray, min_dt_px: float, close_px: float = 0.0, fill_area_px: float = 0.0,
               fill_thin_px: float = 0.0, max_dt_px: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """One seed per face blob (touching faces split) from distance-transform maxima.

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
        Face pixels.
    min_dt_px : float
        Smallest distance-transform value a seed may have [px].
    close_px : float
        Radius of the morphological closing that bridges thin dark lines [px].
    fill_area_px : float
        Dark components smaller than this [px^2] are filled (specks inside faces).
    fill_thin_px : float
        Dark components whose largest inscribed circle has a radius below this [px]
        are filled (painted marker lines).
    max_dt_px : float
        Maxima above this [px] are not rods (frame, plate) and suppress nothing.

    Returns
    -------
    xy_px : ndarray of shape (N, 2)
        Seed positions (pixel frame).
    dt_px : ndarray of shape (N,)
        Distance to the nearest gap pixel [px] (an under-estimate of the radius).
    """
    m = np.ascontiguousarray(mask.astype(np.uint8))
    if close_px >= 1:
        # thin dark features inside faces (markers, scratches) would split a face
        k = int(round(close_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1)))
    if fill_area_px > 0 or fill_thin_px > 0:
        # dark specks and painted lines enclosed by a face are holes, not gaps: a hole is
        # filled if it is small or thin (its largest inscribed circle is narrow); the
        # voids between touching rods are wider than any marker line
        nlab, lab, stats, _ = cv2.connectedComponentsWithStats(1 - m, connectivity=4)
        fill = stats[:, cv2.CC_STAT_AREA] < fill_area_px
        if fill_thin_px > 0:
            dt_dark = exact_distance(1 - m)
            thick = ndimage.maximum(dt_dark, lab, index=np.arange(nlab))
            fill |= np.asarray(thick) < fill_thin_px
        # holes touching the photo border are open gaps
        border = np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))
        fill[border] = False
        fill[0] = False  # label 0 = the face pixels themselves
        m = np.where(fill[lab], 1, m).astype(np.uint8)
    dt = exact_distance(m)
    dts = cv2.GaussianBlur(dt, (0, 0), 0.7)
    dil = cv2.dilate(dts, np.ones((3, 3), np.uint8))
    cand = (dts >= dil - 1e-6) & (dt >= min_dt_px) & (dt <= max_dt_px)
    ys, xs = np.nonzero(cand)
    if xs.size == 0:
        return np.zeros((0, 2)), np.zeros(0)
    vals = dt[ys, xs]
    order = np.argsort(-vals, kind="stable")
    xy = np.column_stack([xs, ys]).astype(np.float64)[order]
    vals = vals[order]
    tree = cKDTree(xy)
    alive = np.ones(len(xy), bool)
    keep = []
    for i in range(len(xy)):
        if not alive[i]:
            continue
        keep.append(i)
        for j in tree.query_ball_point(xy[i], C.SEED_NMS_R * vals[i]):
            alive[j] = False
    keep = np.asarray(keep, int)
    # sub-pixel seed: centroid of the DT around the maximum (3x3)
    xy_k = xy[keep]
    xi, yi = xy_k[:, 0].astype(int), xy_k[:, 1].astype(int)
    h, w = dt.shape
    acc = np.zeros_like(xy_k)
    wsum = np.zeros(len(keep))
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            yy, xx = np.clip(yi + dy, 0, h - 1), np.clip(xi + dx, 0, w - 1)
            wgt = dts[yy, xx]
            acc[:, 0] += wgt * xx
            acc[:, 1] += wgt * yy
            wsum += wgt
    return acc / np.maximum(wsum, 1e-9)[:, None], vals[keep].astype(np.float64)


# ----------------------------------------------------------------------------------------
# sub-pixel circle fit
# ----------------------------------------------------------------------------------------
@dataclass
class CircleFit:
    """Result of :func:`fit_circles` (one entry per input seed)."""

    xy_px: np.ndarray  # (N, 2)
    r_px: np.ndarray  # (N,)
    inlier_frac: np.ndarray  # (N,)
    rms_px: np.ndarray  # (N,)
    ok: np.ndarray  # (N,) bool
    face_level: np.ndarray  # (N,)
    r_half_px: np.ndarray  # (N,) radius at the half level between face and gap


def _sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples at pixel-frame positions; NaN outside the photo."""
    from imaging.markers import sample_bilinear

    return sample_bilinear(img, x, y)


def _edge_on_rays(prof: np.ndarray, rho: np.ndarray, level: np.ndarray) -> np.ndarray:
    """First down-crossing of ``level`` along each ray, linearly interpolated.

    prof : (N, M, K) samples; rho : (N, K) radii of the samples; level : (N, M) or (N,).
    Returns (N, M) edge radii, NaN where a ray has no crossing.
    """
    lv2 = level if level.ndim == 2 else np.broadcast_to(level[:, None], prof.shape[:2])
    lv = lv2[:, :, None]
    above = prof >= lv
    cross = above[:, :, :-1] & ~above[:, :, 1:]
    has = cross.any(axis=2)
    k = np.argmax(cross, axis=2)  # first crossing
    p0 = np.take_along_axis(prof, k[..., None], axis=2)[..., 0]
    p1 = np.take_along_axis(prof, (k + 1)[..., None], axis=2)[..., 0]
    t = (p0 - lv2) / np.where(p0 - p1 > 1e-9, p0 - p1, 1.0)
    r0 = rho[np.arange(len(rho))[:, None], k]
    dr = (rho[:, 1] - rho[:, 0])[:, None]
    edge = r0 + np.clip(t, 0.0, 1.0) * dr
    return np.where(has, edge, np.nan)


def _nanmedian_last(a: np.ndarray) -> np.ndarray:
    """Median along the last axis ignoring NaN (NaN where a row has none).

    ``np.nanmedian`` goes through masked arrays for short rows and is ~10x slower.
    """
    srt = np.sort(a, axis=-1)  # NaN sort to the end
    k = np.sum(np.isfinite(a), axis=-1)
    lo = np.clip((k - 1) // 2, 0, a.shape[-1] - 1)
    hi = np.clip(k // 2, 0, a.shape[-1] - 1)
    m = 0.5 * (np.take_along_axis(srt, lo[..., None], -1)[..., 0] + np.take_along_axis(srt, hi[..., None], -1)[..., 0])
    return np.where(k > 0, m, np.nan)


def _fit_circle_irls(px: np.ndarray, py: np.ndarray, valid: np.ndarray, n_iter: int = 8):
    """Batched robust geometric circle fit.

    px, py, valid : (N, M).  Returns cx, cy, r, inlier fraction, weighted rms, ok.
    """
    w = valid.astype(np.float64)
    pxz, pyz = np.where(valid, px, 0.0), np.where(valid, py, 0.0)
    # algebraic (Kasa) start: x^2 + y^2 + D x + E y + F = 0, centred for conditioning
    n = np.maximum(w.sum(1), 1.0)
    mx, my = (w * pxz).sum(1) / n, (w * pyz).sum(1) / n
    u, v = pxz - mx[:, None], pyz - my[:, None]
    A = np.stack([u, v, np.ones_like(u)], axis=2) * w[..., None]
    b = -(u * u + v * v) * w
    ATA = np.einsum("nmi,nmj->nij", A, A) + np.eye(3) * 1e-9
    ATb = np.einsum("nmi,nm->ni", A, b)
    sol = np.linalg.solve(ATA, ATb[..., None])[..., 0]
    cx = mx - sol[:, 0] / 2
    cy = my - sol[:, 1] / 2
    r = np.sqrt(np.maximum(sol[:, 0] ** 2 / 4 + sol[:, 1] ** 2 / 4 - sol[:, 2], 1e-12))
    wt = w.copy()
    scale = np.full(len(cx), 1.0)
    for it in range(n_iter):
        dx, dy = pxz - cx[:, None], pyz - cy[:, None]
        d = np.sqrt(dx * dx + dy * dy) + 1e-12
        e = d - r[:, None]
        if True:
            ae = np.where(valid, np.abs(e), np.nan)
            en = np.where(valid, e, np.nan)
            med = _nanmedian_last(en)
            mad = _nanmedian_last(np.abs(en - med[:, None]))
            scale = np.maximum(1.4826 * np.nan_to_num(mad, nan=1.0), C.RESID_SCALE_FLOOR_PX)
            z = np.nan_to_num(ae / (C.TUKEY_C * scale[:, None]), nan=2.0)
            wt = np.where(z < 1.0, (1 - z * z) ** 2, 0.0) * w
        jx, jy = -dx / d, -dy / d  # Jacobian columns (the third is -1)
        wx, wy = wt * jx, wt * jy
        sxx, sxy, syy = (wx * jx).sum(1), (wx * jy).sum(1), (wy * jy).sum(1)
        sx, sy, s1 = -wx.sum(1), -wy.sum(1), wt.sum(1)
        JTJ = np.stack([np.stack([sxx, sxy, sx], 1), np.stack([sxy, syy, sy], 1), np.stack([sx, sy, s1], 1)], 1)
        JTJ = JTJ + np.eye(3) * 1e-9
        we = wt * e
        JTe = np.stack([(we * jx).sum(1), (we * jy).sum(1), -we.sum(1)], 1)
        delta = np.linalg.solve(JTJ, -JTe[..., None])[..., 0]
        cx, cy, r = cx + delta[:, 0], cy + delta[:, 1], r + delta[:, 2]
    dx, dy = pxz - cx[:, None], pyz - cy[:, None]
    e = np.sqrt(dx * dx + dy * dy) - r[:, None]
    inl = valid & (np.abs(e) < C.TUKEY_C * scale[:, None])
    m = valid.shape[1]
    inlier_frac = inl.sum(1) / m
    rms = np.sqrt((np.where(inl, e * e, 0.0)).sum(1) / np.maximum(inl.sum(1), 1))
    ok = np.isfinite(cx) & np.isfinite(cy) & np.isfinite(r) & (r > 0)
    return cx, cy, r, inlier_frac, rms, ok


def fit_circles(flat_s: np.ndarray, xy0_px: np.ndarray, r0_px: np.ndarray) -> CircleFit:
    """Sub-pixel circle fit of every rod from its face/gap edge.

    Parameters
    ----------
    flat_s : ndarray of shape (H, W), float32
        Flattened (0 gap .. 1 face), lightly smoothed image.
    xy0_px : ndarray of shape (N, 2)
        Start centres (pixel frame).
    r0_px : ndarray of shape (N,)
        Start radii [px].

    Returns
    -------
    CircleFit
    """
    n = len(r0_px)
    theta = np.arange(C.N_RAYS) * (2 * np.pi / C.N_RAYS)
    ct, st = np.cos(theta).astype(np.float32), np.sin(theta).astype(np.float32)
    cx, cy, r = xy0_px[:, 0].astype(np.float64), xy0_px[:, 1].astype(np.float64), r0_px.astype(np.float64)
    level = np.full(n, C.FACE_THRESHOLD)
    inl = np.zeros(n)
    rms = np.zeros(n)
    ok = np.ones(n, bool)
    half_off = np.zeros(n)
    n_pass = 1 + C.N_REFINE
    for ipass in range(n_pass):
        # later passes only for the rods still alive (most failed seeds die in pass 0)
        idx = np.arange(n) if ipass == 0 else np.nonzero(ok)[0]
        if idx.size == 0:
            break
        ci, si, ri = cx[idx], cy[idx], r[idx]
        if ipass < n_pass - 1:
            a, b = C.SEARCH_FIRST_R if ipass == 0 else C.SEARCH_REFINE_R
            rho = ri[:, None] * np.linspace(a, b, C.N_SAMPLES)[None, :]  # (n, K)
        else:
            # a band of fixed width in px around the fitted edge: fine sampling on small
            # rods, enough face inside it on large ones
            hw = np.clip(C.REFINE_HALF_R * ri, C.REFINE_HALF_PX[0], C.REFINE_HALF_PX[1])
            rho = ri[:, None] + hw[:, None] * np.linspace(-1.0, 1.0, C.N_SAMPLES_REFINE)[None, :]
        rho32 = rho.astype(np.float32)
        X = ci.astype(np.float32)[:, None, None] + ct[None, :, None] * rho32[:, None, :]
        Y = si.astype(np.float32)[:, None, None] + st[None, :, None] * rho32[:, None, :]
        prof = _sample(flat_s, X, Y)
        K = prof.shape[2]
        if ipass == 0:
            # face level of each rod: median of its inner samples; the edge is half-way to
            # the gap level (0 after flattening)
            inner = prof[:, :, : K // 5]
            with warnings.catch_warnings():  # rods entirely outside the photo: all NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                fl = np.nanmedian(inner.reshape(len(idx), -1), axis=1)
            level = 0.5 * np.clip(np.nan_to_num(fl, nan=1.0), 0.3, 3.0)
            ray_level = level
        else:
            # each ray's own face level just inside the edge: the highlight, shading and
            # the lit side of the chamfer make one side of a face brighter, and a level
            # set per rod would push that side's edge outwards (a centre bias towards the
            # light); a level high on the face->rim step is least affected by the rim
            f_ray = _nanmedian_last(prof[:, :, : max(2, K // 6)])
            f_rod = 2 * level[idx, None]
            f_ray = np.clip(np.nan_to_num(f_ray, nan=1.0), 0.75 * f_rod, 1.3 * f_rod)
            ray_level = C.EDGE_LEVEL * f_ray
        prof = np.nan_to_num(prof, nan=-1.0)
        edge = _edge_on_rays(prof, rho, ray_level)
        if ipass == n_pass - 1 and ipass > 0:
            # the half-level edge (face/gap boundary of a blurred step) for the radius
            # where no nominal size fixes the bias: offset from the fitted edge level
            e50 = _edge_on_rays(prof, rho, 0.5 * f_ray)
            half_off[idx] = np.nan_to_num(_nanmedian_last(e50 - edge), nan=0.0)
        valid = np.isfinite(edge)
        px = ci[:, None] + ct[None, :] * np.nan_to_num(edge)
        py = si[:, None] + st[None, :] * np.nan_to_num(edge)
        ncx, ncy, nr, inl_i, rms_i, okp = _fit_circle_irls(px, py, valid, C.IRLS_ITER)
        okp &= valid.sum(1) >= 8
        move = np.hypot(ncx - ci, ncy - si)
        # the seed radius (distance transform) can be half the true one where a marker
        # cuts the face, so the first pass may grow a lot; later passes only refine
        lim_move, lim_lo, lim_hi = (1.5, 0.5, 2.6) if ipass == 0 else (0.4, 0.7, 1.3)
        okp &= (move < lim_move * ri) & (nr > lim_lo * ri) & (nr < lim_hi * ri)
        ok[idx] &= okp
        good = idx[okp]
        cx[good], cy[good], r[good] = ncx[okp], ncy[okp], nr[okp]
        inl[idx], rms[idx] = inl_i, rms_i
    return CircleFit(np.column_stack([cx, cy]), r, inl, rms, ok, 2 * level, r + half_off)


# ----------------------------------------------------------------------------------------
# size classes
# ----------------------------------------------------------------------------------------
def classify_nominal(r_px: np.ndarray, r_nom_px: np.ndarray) -> np.ndarray:
    """Index of the nearest nominal radius (log ratio), -1 where none is within tolerance."""
    ratio = np.log(r_px[:, None] / r_nom_px[None, :])
    k = np.argmin(np.abs(ratio), axis=1)
    good = np.abs(np.take_along_axis(ratio, k[:, None], 1)[:, 0]) < math.log1p(C.CLASS_TOL)
    return np.where(good, k, -1)


def _offset_counts(r_px: np.ndarray, r_nom_px: np.ndarray, n_offsets: int = 121) -> tuple[np.ndarray, np.ndarray]:
    """Additive radius offsets [px] that may stand for the edge fit's bias, and for each
    the number of radii ``r_px - offset`` that match a nominal class (:func:`classify_nominal`)."""
    lo = -(C.CLASS_OFFSET_MAX_R * float(np.min(r_nom_px)) + C.CLASS_OFFSET_MAX_PX)
    grid = np.linspace(lo, C.CLASS_OFFSET_POS_PX, n_offsets)
    r = np.maximum(r_px[None, :] - grid[:, None], 1e-300)
    ratio = np.abs(np.log(r[:, :, None] / r_nom_px[None, None, :])).min(axis=2)
    return grid, (ratio < math.log1p(C.CLASS_TOL)).sum(axis=1)


def _class_offset(r_px: np.ndarray, r_nom_px: np.ndarray) -> float:
    """Additive radius offset [px] that makes the most radii match a nominal class."""
    grid, counts = _offset_counts(r_px, r_nom_px)
    return float(np.median(grid[counts == counts.max()]))


def classify_free(r_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split radii into classes at relative gaps; returns (class index, class radii)."""
    if len(r_px) == 0:
        return np.zeros(0, int), np.zeros(0)
    order = np.argsort(r_px)
    rs = r_px[order]
    jumps = np.nonzero(np.diff(np.log(rs)) > math.log1p(C.FREE_CLASS_GAP))[0]
    cls_sorted = np.zeros(len(rs), int)
    for j in jumps:
        cls_sorted[j + 1 :] += 1
    cls = np.empty_like(cls_sorted)
    cls[order] = cls_sorted
    centres = np.array([np.median(r_px[cls == k]) for k in range(cls.max() + 1)])
    return cls, centres


# ----------------------------------------------------------------------------------------
# the public entry point
# ----------------------------------------------------------------------------------------
CSV_COLUMNS = (
    "id", "x_px", "y_px", "r_px", "x_m", "y_m", "r_m", "size_class", "marker_deg", "quality",
    "r_px_fit", "r_m_measured", "marker_snr", "inlier_frac", "fit_rms_px",
)


@dataclass
class DetectionResult:
    """Rods found in one photo.

    Attributes
    ----------
    xy_px : ndarray of shape (N, 2)
        Centres in the photo (pixel frame: x right, y down, origin at the centre of the
        top-left pixel), as they appear (lens distortion not removed).
    r_px : ndarray of shape (N,)
        Radii as they appear [px], edge-detector bias removed.
    r_px_fit : ndarray of shape (N,)
        Radii of the edge fit before the bias correction [px].
    xy_m : ndarray of shape (N, 2)
        Centres in the physical frame [m] (x right, y up, origin at the inner bottom-left
        corner of the box), lens distortion removed.
    r_m : ndarray of shape (N,)
        Radii [m]: the nominal class radius where nominal diameters are used, the
        measured radius otherwise.
    r_m_measured : ndarray of shape (N,)
        Measured radius [m] (bias-corrected, lens distortion removed) in every case.
    size_class : ndarray of shape (N,), int
        Index into ``class_diameters_m`` (0 = smallest).
    marker_deg : ndarray of shape (N,)
        Direction centre -> marker [deg], CCW on screen, 0 = +x, in [0, 360); NaN = none.
        With a lens model, the direction in the undistorted (physical) frame.
    quality : ndarray of shape (N,)
        0..1, how much to trust the row (fraction of edge rays that agree with the circle,
        reduced by the fit residual, cut-off by the photo border and size mismatch).
    class_diameters_m : ndarray of shape (K,)
        Diameter of each size class [m] (nominal, or measured median with free sizes).
    px_per_m : float
        Scale [px/m] (given or measured from the box's inner width).
    origin_px : ndarray of shape (2,)
        Position of the physical origin in undistorted pixels, levelled by ``tilt_deg``
        about the photo's centre (:func:`level`).
    roi_px : ndarray of shape (4, 2)
        Specimen region (box interior) in the photo, corners in pixels.
    tilt_deg : float
        Angle of the box in the photo [deg, CCW on screen] that the physical frame was
        levelled by (0 where below :data:`config.TILT_MIN_DEG` or with a given ROI);
        ``xy_m`` and ``marker_deg`` are in the levelled frame.
    summary : dict
        Counts per class, mass ratio, overlaps/gaps between fitted neighbours, timings.
    """

    xy_px: np.ndarray
    r_px: np.ndarray
    r_px_fit: np.ndarray
    xy_m: np.ndarray
    r_m: np.ndarray
    r_m_measured: np.ndarray
    size_class: np.ndarray
    marker_deg: np.ndarray
    marker_snr: np.ndarray
    quality: np.ndarray
    inlier_frac: np.ndarray
    fit_rms_px: np.ndarray
    class_diameters_m: np.ndarray
    px_per_m: float
    origin_px: np.ndarray
    roi_px: np.ndarray
    lens_k: tuple[float, float]
    image_shape: tuple[int, ...]
    channel: str
    scale_source: str
    tilt_deg: float = 0.0
    summary: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.r_px)

    @property
    def ids(self) -> np.ndarray:
        return np.arange(len(self.r_px))

    def rows(self) -> list[list]:
        """CSV rows in the order of :data:`CSV_COLUMNS` (NaN -> empty field)."""
        out = []
        for i in range(len(self)):
            md = self.marker_deg[i]
            out.append([
                i, f"{self.xy_px[i, 0]:.4f}", f"{self.xy_px[i, 1]:.4f}", f"{self.r_px[i]:.4f}",
                f"{self.xy_m[i, 0]:.7f}", f"{self.xy_m[i, 1]:.7f}", f"{self.r_m[i]:.7f}",
                int(self.size_class[i]), "" if not np.isfinite(md) else f"{md:.3f}", f"{self.quality[i]:.3f}",
                f"{self.r_px_fit[i]:.4f}", f"{self.r_m_measured[i]:.7f}", f"{self.marker_snr[i]:.2f}",
                f"{self.inlier_frac[i]:.3f}", f"{self.fit_rms_px[i]:.4f}",
            ])
        return out

    def write_csv(self, path) -> None:
        """Write one row per rod (columns :data:`CSV_COLUMNS`) atomically."""
        from imaging.io import write_csv_atomic

        write_csv_atomic(path, CSV_COLUMNS, self.rows())

    def write_outputs(self, csv_path, image=None, overlay_path=None) -> dict:
        """Write the overlay (if asked), ``<stem>.summary.txt`` and ``.summary.json`` and, last,
        the CSV — each atomically — and return the summary as plain JSON types."""
        import json
        from pathlib import Path

        from imaging.io import write_image_atomic, write_text_atomic

        stem = str(Path(csv_path).with_suffix(""))
        if overlay_path is not None:
            write_image_atomic(overlay_path, self.overlay(image))
        write_text_atomic(stem + ".summary.txt", format_summary(self.summary) + "\n")
        summary = _jsonable(self.summary)
        write_text_atomic(stem + ".summary.json", json.dumps(summary, indent=2, default=str) + "\n")
        self.write_csv(csv_path)
        return summary

    def summary_text(self) -> str:
        """The summary as human-readable lines."""
        return format_summary(self.summary)

    def overlay(self, image: np.ndarray) -> np.ndarray:
        """The photo with fitted circles, ids, marker directions and the specimen region.

        Parameters
        ----------
        image : ndarray of shape (H, W) or (H, W, 3)
            The photo the detection ran on.

        Returns
        -------
        ndarray of shape (H, W, 3), uint8 RGB
        """
        return draw_overlay(image, self)


_CLASS_COLOURS = [(0, 255, 0), (0, 170, 255), (255, 64, 255), (255, 200, 0), (0, 255, 255), (255, 96, 96)]


def draw_overlay(image: np.ndarray, res: DetectionResult) -> np.ndarray:
    """See :meth:`DetectionResult.overlay`."""
    f = to_float(image)
    if f.ndim == 2:
        f = np.repeat(f[:, :, None], 3, axis=2)
    lo, hi = np.percentile(f, (0.5, 99.5))
    base = np.clip((f[:, :, :3] - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    out = np.ascontiguousarray(base)
    sh = 4  # cv2 drawing with 4 fractional bits (1/16 px)
    mul = 1 << sh
    poly = np.round(res.roi_px * mul).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(out, [poly], True, (255, 255, 0), 1, cv2.LINE_AA, sh)
    rmin = float(np.min(res.r_px)) if len(res) else 10.0
    font_scale = float(np.clip(rmin / 30.0, 0.25, 0.8))
    for i in range(len(res)):
        x, y = res.xy_px[i]
        r = res.r_px[i]
        col = _CLASS_COLOURS[int(res.size_class[i]) % len(_CLASS_COLOURS)]
        if res.quality[i] < 0.5:
            col = (255, 0, 0)
        c = (int(round(x * mul)), int(round(y * mul)))
        cv2.circle(out, c, int(round(r * mul)), col, 1, cv2.LINE_AA, sh)
        md = res.marker_deg[i]
        if np.isfinite(md):
            a = math.radians(md)
            e = (int(round((x + 0.9 * r * math.cos(a)) * mul)), int(round((y - 0.9 * r * math.sin(a)) * mul)))
            cv2.line(out, c, e, (255, 255, 0), 1, cv2.LINE_AA, sh)
        cv2.putText(out, str(i), (int(x - 0.4 * r), int(y + 0.2 * r)), cv2.FONT_HERSHEY_SIMPLEX, font_scale,
                    (255, 255, 255), 1, cv2.LINE_AA)
    for x, y in res.summary.get("unfitted_faces_px", []):  # what looks like a rod without a fit: a red X
        a = 0.6 * rmin
        for dx, dy in ((a, a), (a, -a)):
            cv2.line(out, (int(round((x - dx) * mul)), int(round((y - dy) * mul))),
                     (int(round((x + dx) * mul)), int(round((y + dy) * mul))), (255, 0, 0), 2, cv2.LINE_AA, sh)
    return out


def _jsonable(obj):
    """Nested dicts/lists of NumPy values as plain Python values (for JSON)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def lens_text(lens: dict) -> str:
    """The lens of a detection (its summary's "lens") in words."""
    from imaging.calibrate import rods_text

    if lens.get("source") == "box":
        return (f"k1 = {lens['k1']:.5f} +- {lens['k1_sd']:.5f} found by straightening the box's edges "
                f"({rods_text(lens['rods'])}; "
                f"outline scatter {lens['rms_px']:.3f} px, {lens['rms_px_uncorrected']:.3f} px uncorrected)")
    text = f"k1 = {lens['k1']:g}, k2 = {lens['k2']:g} given"
    if "box_k1" in lens:
        text += f" (the box's edges are straightest at k1 = {lens['box_k1']:.5f} +- {lens['box_k1_sd']:.5f})"
    return text


def format_summary(s: dict) -> str:
    """Summary dict -> text lines (also logged by the CLI)."""
    lines = [f"rods: {s.get('n_rods', 0)}  scale: {s.get('px_per_cm', float('nan')):.3f} px/cm ({s.get('scale_source', '?')})"]
    if s.get("tilt_deg"):
        lines.append(f"box tilted by {s['tilt_deg']:+.3f} deg in the photo (CCW positive): frame levelled")
    for k, (cnt, d_cm) in enumerate(zip(s.get("count_per_class", []), s.get("class_diameters_cm", []))):
        lines.append(f"class {k}: {cnt} rods, diameter {d_cm:.4f} cm")
    if s.get("mass_ratio"):
        lines.append("mass ratio of the classes: " + " : ".join(f"{m:.3f}" for m in s["mass_ratio"]))
    g = s.get("neighbour_gaps")
    if g:
        lines.append(
            f"fitted neighbours: {g['n_pairs']} pairs within {g['window_px']:.2f} px of contact; "
            f"overlapping {g['n_overlap']} (max {g['max_overlap_px']:.3f} px = {g['max_overlap_m'] * 1e3:.4f} mm), "
            f"gap median {g['median_gap_px']:.3f} px, rms |gap| {g['rms_gap_px']:.3f} px = {g['rms_gap_m'] * 1e3:.4f} mm"
        )
    if s.get("lens"):
        lines.append(f"lens: {lens_text(s['lens'])}")
    lines.append(f"markers read: {s.get('n_markers', 0)} of {s.get('n_rods', 0)}")
    if s.get("unfitted_faces_px"):
        lines.append(f"places that look like rods without a fitted circle: {len(s['unfitted_faces_px'])}")
    lines += [f"warning: {w}" for w in s.get("warnings", [])]
    return "\n".join(lines)


def _region_from_rods(xy: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rods that form the specimen: the big clusters of near-touching rods."""
    n = len(r)
    if n < 3:
        return np.ones(n, bool)
    tree = cKDTree(xy)
    rmax = float(np.max(r))
    pairs = tree.query_pairs(2 * rmax + C.REGION_LINK_GAP_R * rmax, output_type="ndarray")
    if len(pairs) == 0:
        return np.ones(n, bool)
    i, j = pairs[:, 0], pairs[:, 1]
    gap = np.hypot(*(xy[i] - xy[j]).T) - r[i] - r[j]
    link = gap < C.REGION_LINK_GAP_R * np.minimum(r[i], r[j])
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(int(link.sum())), (i[link], j[link])), shape=(n, n))
    ncomp, lab = connected_components(g, directed=False)
    sizes = np.bincount(lab, minlength=ncomp)
    big = sizes >= max(3, C.REGION_MIN_FRAC * n)
    if not np.any(big):
        big = sizes == sizes.max()
    keep = big[lab]
    # rods inside the convex hull of the clusters belong too (rattlers)
    pts = xy[keep].astype(np.float32)
    if len(pts) >= 3:
        hull = cv2.convexHull(pts)
        inside = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in xy])
        keep |= inside
    return keep


def _floor_tilt(xy_u: np.ndarray, r_u: np.ndarray, r_small: float, r_max: float) -> tuple[float, int]:
    """Slope angle [rad] of the box floor in undistorted pixels (y down; > 0: the floor
    falls to the right on screen) and how many rods rest on it; (0, 0) where no floor
    lines up (:data:`config.TILT_MIN_SUPPORT`, :data:`config.TILT_MIN_SPAN`).

    The lowest rod outline of each strip of the specimen 2 large diameters wide gives a
    robust (Theil-Sen) first line; the rods whose lowest points lie within
    :data:`config.TILT_FLOOR_TOL_R` small radii of it are then fitted by least squares.
    """
    from scipy.stats import theilslopes

    if len(r_u) < C.TILT_MIN_SUPPORT:
        return 0.0, 0
    x, b = xy_u[:, 0], xy_u[:, 1] + r_u
    lo, hi = float(x.min()), float(x.max())
    n_strips = max(4, int((hi - lo) / (4.0 * r_max)))
    strip = np.minimum(((x - lo) / max(hi - lo, 1e-9) * n_strips).astype(int), n_strips - 1)
    lowest = [np.nonzero(strip == k)[0][np.argmax(b[strip == k])] for k in range(n_strips) if np.any(strip == k)]
    if len(lowest) < 3:
        return 0.0, 0
    slope, icpt = theilslopes(b[lowest], x[lowest])[:2]
    for _ in range(2):
        on = np.abs(b - (icpt + slope * x)) < C.TILT_FLOOR_TOL_R * r_small
        if on.sum() < C.TILT_MIN_SUPPORT:
            return 0.0, 0
        icpt, slope = np.linalg.lstsq(np.column_stack([np.ones(on.sum()), x[on]]), b[on], rcond=None)[0]
    if np.ptp(x[on]) < C.TILT_MIN_SPAN * (hi - lo):
        return 0.0, 0
    return float(math.atan(slope)), int(on.sum())


def level(p: np.ndarray, beta: float, centre=(0.0, 0.0)) -> np.ndarray:
    """Points (or, with centre 0, vectors) of the photo (y down) turned about ``centre`` so
    that a line of slope angle ``beta`` becomes level; ``-beta`` turns them back."""
    c, s = math.cos(beta), math.sin(beta)
    d = np.asarray(p, float) - centre
    return np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c]) + centre


def _wall(a: np.ndarray, tol: float, side: int) -> tuple[float, bool]:
    """Position of a straight wall from the rod extents ``a`` towards it.

    The wall is the outermost value that at least ``WALL_MIN_SUPPORT`` rods reach within
    ``tol`` (rods settled against a wall touch it); returns (position, supported).
    ``side`` = -1 for a wall at small values (left, top), +1 at large values.
    """
    v = np.sort(a * -side)  # ascending distance inwards from the wall side
    k = C.WALL_MIN_SUPPORT
    if len(v) >= k:
        span = v[k - 1 :] - v[: len(v) - k + 1]
        ok = np.nonzero(span <= tol)[0]
        if ok.size:
            i = int(ok[0])
            return float(-side * np.median(v[i : i + k])), True
    return float(-side * v[0]), False


def _walls(xy_u: np.ndarray, r_u: np.ndarray, r_small: float):
    """Box walls (left, right, top, bottom) [undistorted px] and the rods inside them.

    Rods against the side walls and the floor touch them, so each wall is where several
    rod outlines line up; a detection beyond a wall so found (a bolt head, the frame) is
    dropped.  Where no wall lines up (a crop of a packing), the outermost rod sets it.
    """
    tol = C.WALL_TOL_R * r_small
    left, ok_l = _wall(xy_u[:, 0] - r_u, tol, -1)
    right, ok_r = _wall(xy_u[:, 0] + r_u, tol, +1)
    bottom, ok_b = _wall(xy_u[:, 1] + r_u, tol, +1)
    out = C.WALL_OUTSIDE_R * r_small
    inside = np.ones(len(r_u), bool)
    if ok_l:
        inside &= xy_u[:, 0] - r_u > left - out
    if ok_r:
        inside &= xy_u[:, 0] + r_u < right + out
    if ok_b:
        inside &= xy_u[:, 1] + r_u < bottom + out
    if not inside.any():
        inside[:] = True
    top = float(np.min(xy_u[inside, 1] - r_u[inside]))
    if not ok_l:
        left = float(np.min(xy_u[inside, 0] - r_u[inside]))
    if not ok_r:
        right = float(np.max(xy_u[inside, 0] + r_u[inside]))
    if not ok_b:
        bottom = float(np.max(xy_u[inside, 1] + r_u[inside]))
    return (left, right, top, bottom), inside


def _neighbour_gaps(xy_m: np.ndarray, r_m: np.ndarray, px_per_m: float) -> dict:
    """Gaps (negative = overlaps) between fitted neighbours, in m and px.

    Pairs nearer contact than a quarter of the smallest radius count as touching
    neighbours: in a settled packing they are in contact, so their gap is the
    digitisation error the DEM model would inherit.
    """
    if len(r_m) < 2:
        return {}
    window = 0.25 * float(np.min(r_m))
    tree = cKDTree(xy_m)
    pairs = tree.query_pairs(2 * float(np.max(r_m)) + window, output_type="ndarray")
    if len(pairs) == 0:
        return {}
    i, j = pairs[:, 0], pairs[:, 1]
    gap = np.hypot(*(xy_m[i] - xy_m[j]).T) - r_m[i] - r_m[j]
    gap = gap[gap < window]
    if gap.size == 0:
        return {}
    ov = gap[gap < 0]
    out = {
        "n_pairs": int(gap.size),
        "n_overlap": int(ov.size),
        "window_m": window,
        "max_overlap_m": float(-ov.min()) if ov.size else 0.0,
        "median_gap_m": float(np.median(gap)),
        "rms_gap_m": float(np.sqrt(np.mean(gap**2))),
    }
    for key in ("window", "max_overlap", "median_gap", "rms_gap"):
        out[key + "_px"] = out[key + "_m"] * px_per_m
    return out


def _core(grey: np.ndarray, r_small: float, r_max: float, roi_mask: np.ndarray | None):
    """Flatten, segment, seed and fit with the given size hints.

    Returns (flat_smoothed, flat, fit); fit is None where there is no seed.
    """
    flat = flatten(grey, r_max)
    fs = cv2.GaussianBlur(flat, (0, 0), C.RAY_SMOOTH_SIGMA_PX)
    mask = fs > C.FACE_THRESHOLD
    if roi_mask is not None:
        mask &= roi_mask
    seeds, dt = find_seeds(
        mask,
        max(C.SEED_MIN_DT_PX, C.SEED_MIN_DT_R * r_small),
        close_px=C.SEED_CLOSE_R * r_small,
        fill_area_px=C.SEED_FILL_AREA_R2 * r_small * r_small,
        fill_thin_px=C.SEED_FILL_THIN_R * r_small,
        max_dt_px=C.SEED_MAX_DT_R * r_max,
    )
    if len(seeds) == 0:
        return fs, flat, None
    fit = fit_circles(fs, seeds, dt + 1.0)
    extra = []
    if r_max > C.SEED_COARSE_MIN_RATIO * r_small:
        # a coarser seed set for the large rods: dark blotches of texture split a large
        # face into pieces that each seed a small circle; closing and filling at the
        # large scale gives one seed per large face
        # (on a subsampled mask: a seed needs no sub-pixel position)
        f = max(1, int(r_max // C.SEED_COARSE_PX_PER_CELL))
        rm = r_max / f
        m_c = mask if f == 1 else cv2.resize(mask.astype(np.float32), (mask.shape[1] // f, mask.shape[0] // f),
                                             interpolation=cv2.INTER_AREA) > 0.5
        sc, dc = find_seeds(
            np.ascontiguousarray(m_c),
            C.SEED_COARSE_MIN_DT_R * rm,
            close_px=C.SEED_COARSE_CLOSE_R * rm,
            fill_area_px=C.SEED_FILL_AREA_R2 * rm * rm,
            max_dt_px=C.SEED_MAX_DT_R * rm,
        )
        extra.append((sc * f + 0.5 * (f - 1), dc * f))
    # a seed set from a higher threshold: faces without a dark chamfer merge with a
    # bright wall or plate they touch at the half level, not at this one
    mask_hi = fs > C.SEED_HIGH_THRESHOLD
    if roi_mask is not None:
        mask_hi &= roi_mask
    extra.append(find_seeds(
        mask_hi,
        max(C.SEED_MIN_DT_PX, C.SEED_MIN_DT_R * r_small),
        close_px=C.SEED_CLOSE_R * r_small,
        fill_area_px=C.SEED_FILL_AREA_R2 * r_small * r_small,
        max_dt_px=C.SEED_MAX_DT_R * r_max,
    ))
    # extra seeds inside a face the first set already fitted well are skipped; the rest
    # compete with it in _select
    q, _ = _quality(fit, mask.shape)
    good = fit.ok & (q >= C.SEED_COARSE_SKIP_QUALITY)
    s_all = np.concatenate([e[0] for e in extra]) if extra else np.zeros((0, 2))
    d_all = np.concatenate([e[1] for e in extra]) if extra else np.zeros(0)
    if len(s_all) and good.any():
        dist, j = cKDTree(fit.xy_px[good]).query(s_all)
        covered = dist < 0.5 * fit.r_px[good][j]
        s_all, d_all = s_all[~covered], d_all[~covered]
    if len(s_all):
        fit = _concat_fits(fit, fit_circles(fs, s_all, d_all + 1.0))
    return fs, flat, fit


def _quality(fit: CircleFit, shape) -> tuple[np.ndarray, np.ndarray]:
    """Quality score and fraction of the circle outside the photo, per fit."""
    h, w = shape[:2]
    x, y, r = fit.xy_px[:, 0], fit.xy_px[:, 1], fit.r_px
    q = fit.inlier_frac / (1.0 + (fit.rms_px / C.QUALITY_RMS_REF_PX) ** 2)
    out = np.maximum.reduce([-x + r - 0.5, x + r - (w - 0.5), -y + r - 0.5, y + r - (h - 0.5), np.zeros_like(x)])
    cut = out / np.maximum(r, 1e-9)
    return q * np.clip(1.0 - cut, 0.0, 1.0), cut


def _cut_by_the_edges(fit: CircleFit, shape, r_lo: float, r_hi: float, r_small: float) -> dict:
    """Rods left out because the photo's edge cuts them (more than :data:`config.EDGE_CUT_R`
    of a radius outside it), per side: fits of a rod's size, one per place."""
    h, w = shape[:2]
    x, y, r = fit.xy_px[:, 0], fit.xy_px[:, 1], fit.r_px
    _q, cut = _quality(fit, shape)
    idx = np.nonzero(fit.ok & (cut > C.EDGE_CUT_R) & (r >= r_lo) & (r <= r_hi))[0]
    places: list[int] = []  # competing fits of one rod count once
    for i in idx:
        if all(math.hypot(x[i] - x[j], y[i] - y[j]) > max(r[i], r[j]) for j in places):
            places.append(i)
    out = {"left": 0, "right": 0, "top": 0, "bottom": 0}
    for i in places:
        beyond = {"left": r[i] - x[i], "right": x[i] + r[i] - w, "top": r[i] - y[i], "bottom": y[i] + r[i] - h}
        out[max(beyond, key=beyond.get)] += 1
    return out


def _unfitted_faces(fs: np.ndarray, xy: np.ndarray, r: np.ndarray, r_small: float, r_max: float) -> np.ndarray:
    """Places that look like rod faces but hold no fitted rod [px, (K, 2)]: inside the hull
    of the fitted centres (not the free surface or the plate), the face mask of ``fs``
    bright and outside every fitted circle (``xy``, ``r`` + 1.5 px) over a disc of
    :data:`config.UNFITTED_FACE_R` of the small radius. One place per such patch. A bright
    patch larger than a large rod's face (a wall beside the rods of a sheared photo) or one
    that reaches the photo's edge (a rod the edge cuts, warned about on its own) is none."""
    if len(xy) < 3:
        return np.zeros((0, 2))
    sh = 4  # cv2 drawing with 4 fractional bits
    mul = 1 << sh
    face = (fs > C.FACE_THRESHOLD).astype(np.uint8)
    covered = np.zeros_like(face)
    for (x, y), rr in zip(xy, r):
        cv2.circle(covered, (int(round(x * mul)), int(round(y * mul))), int(round((rr + 1.5) * mul)), 1, -1,
                   cv2.LINE_8, sh)
    region = np.zeros_like(face)
    cv2.fillPoly(region, [cv2.convexHull(np.round(xy).astype(np.int32).reshape(-1, 1, 2))], 1)
    free = face & (1 - covered)
    n, lab, stats, _c = cv2.connectedComponentsWithStats(free, connectivity=8)
    h, w = free.shape
    x0, y0, bw, bh, area = (stats[:, k] for k in range(5))
    keep = (area <= 1.5 * math.pi * r_max**2) & (x0 > 0) & (y0 > 0) & (x0 + bw < w) & (y0 + bh < h)
    keep[0] = False  # the background label
    free = keep[lab].astype(np.uint8) & region
    dt = cv2.distanceTransform(free, cv2.DIST_L2, 5)
    n, core = cv2.connectedComponents((dt >= C.UNFITTED_FACE_R * r_small).astype(np.uint8))
    if n < 2:
        return np.zeros((0, 2))
    # the deepest point of each patch, inside a face (two lost neighbours make one patch,
    # whose centroid would fall on their contact)
    rc = ndimage.maximum_position(dt, core, np.arange(1, n))
    return np.array([[c, r_] for r_, c in rc], np.float64)


def _concat_fits(a: CircleFit, b: CircleFit) -> CircleFit:
    return CircleFit(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in
                       ("xy_px", "r_px", "inlier_frac", "rms_px", "ok", "face_level", "r_half_px")))


def _acceptable(fit: CircleFit, cut: np.ndarray, r_lo: float, r_hi: float) -> np.ndarray:
    """Fits that may be rods: enough agreeing rays, a round outline, plausible size."""
    round_ = fit.rms_px <= np.maximum(C.MAX_RMS_R * fit.r_px, C.MAX_RMS_PX)
    return (fit.ok & (fit.inlier_frac >= C.MIN_INLIER_FRAC) & round_ & (fit.r_px >= r_lo) & (fit.r_px <= r_hi)
            & (cut <= C.EDGE_CUT_R))


def _select(fs: np.ndarray, fit: CircleFit, shape, r_lo: float, r_hi: float) -> tuple[CircleFit, np.ndarray, np.ndarray]:
    """Accepted, non-conflicting fits and their quality.

    Real rods never overlap by more than a sliver, so two fits that overlap deeply
    are competing hypotheses: a face split in two by a dark blotch gives two small
    circles where one large rod is.  For every such pair the merged circle is fitted
    too, and the hypotheses are chosen greedily by quality.
    """
    for _round in range(2):
        q, cut = _quality(fit, shape)
        ok = _acceptable(fit, cut, r_lo, r_hi)
        idx = np.nonzero(ok)[0]
        if idx.size < 2:
            break
        xy, r = fit.xy_px[idx], fit.r_px[idx]
        tree = cKDTree(xy)
        pairs = tree.query_pairs(2 * float(r.max()), output_type="ndarray")
        if len(pairs) == 0:
            break
        i, j = pairs[:, 0], pairs[:, 1]
        d = np.hypot(*(xy[i] - xy[j]).T)
        conflict = (r[i] + r[j] - d) > C.CONFLICT_OVERLAP_R * np.minimum(r[i], r[j])
        # only pairs of comparable fits, where neither is inside the other, can be halves
        conflict &= d > C.DUPLICATE_R * np.minimum(r[i], r[j])
        if _round == 1 or not np.any(conflict):
            break
        i, j, d = i[conflict], j[conflict], d[conflict]
        u = (xy[j] - xy[i]) / np.maximum(d, 1e-9)[:, None]
        e0 = xy[i] - r[i][:, None] * u
        e1 = xy[j] + r[j][:, None] * u
        merged = fit_circles(fs, 0.5 * (e0 + e1), 0.5 * (d + r[i] + r[j]))
        fit = _concat_fits(fit, merged)
    q, cut = _quality(fit, shape)
    ok = _acceptable(fit, cut, r_lo, r_hi)
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return fit, idx, q[idx]
    order = idx[np.argsort(-q[idx], kind="stable")]
    xy, r = fit.xy_px, fit.r_px
    tree = cKDTree(xy[order])
    rmax = float(r[order].max())
    taken = np.zeros(len(order), bool)
    for a in range(len(order)):
        ia = order[a]
        clash = False
        for b in tree.query_ball_point(xy[ia], r[ia] + rmax):
            if taken[b]:
                ib = order[b]
                ov = r[ia] + r[ib] - math.hypot(*(xy[ia] - xy[ib]))
                if ov > C.CONFLICT_OVERLAP_R * min(r[ia], r[ib]):
                    clash = True
                    break
        taken[a] = not clash
    keep = np.sort(order[taken])
    return fit, keep, q[keep]


def detect(
    image: np.ndarray,
    *,
    px_per_cm: float | None = None,
    diameters_cm: Sequence[float] | None = (0.5, 0.9),
    free_sizes: bool = False,
    distortion: Sequence[float] | str = (0.0, 0.0),
    roi_px: Sequence[float] | None = None,
    box_width_m: float = 0.20,
    channel: str = "auto",
    markers: bool = True,
    _quiet: bool = False,
) -> DetectionResult:
    """Find every rod of a specimen photo.

    Parameters
    ----------
    image : ndarray of shape (H, W) or (H, W, 3)
        The photo (RGB if colour), uint8/uint16/float.
    px_per_cm : float, optional
        Image scale [px/cm]; None = measured from the box's inner width `box_width_m`.
    diameters_cm : sequence of float, optional
        Nominal rod diameters [cm]; rods are classified and their radius bias is
        corrected with them.  Ignored with `free_sizes`.
    free_sizes : bool
        Rods of any size: classes are found from the measured radii.
    distortion : sequence of float or "auto"
        Radial lens coefficients ``(k1[, k2])`` of :mod:`imaging.lens` (0 = none), or
        ``"auto"``: k1 that makes the box's floor and walls straight
        (:func:`imaging.calibrate.distortion_from_box`, on a first detection without lens
        correction; k2 = 0), reported in ``summary["lens"]``. A given lens is checked the
        same way and warned about where the box's edges disagree with it.
    roi_px : sequence of 4 float, optional
        Specimen region ``x0, y0, x1, y1`` [px] (the box interior); None = found
        from the photo.
    box_width_m : float
        Inner width of the box [m] (for the scale when `px_per_cm` is None).
    channel : str
        Grey channel, see :func:`face_image`.
    markers : bool
        Read the marker angles.
    _quiet : bool
        Internal detections (the first pass of ``"auto"``, tracking's scale check): no
        lens check and no warnings logged (they stay in the summary).

    Returns
    -------
    DetectionResult

    Raises
    ------
    ImagingError
        Blank photo, no rods, or a scale at which no rod matches the nominal sizes.
    """
    import time

    from imaging.lens import LensModel

    if isinstance(distortion, str):
        return _detect_with_box_lens(image, distortion, px_per_cm=px_per_cm, diameters_cm=diameters_cm,
                                     free_sizes=free_sizes, roi_px=roi_px, box_width_m=box_width_m, channel=channel,
                                     markers=markers)
    t0 = time.perf_counter()
    img = np.asarray(image)
    if img.ndim not in (2, 3) or min(img.shape[:2]) < 8:
        raise ImagingError(f"image must be a 2D grey or RGB array of at least 8x8 px, got shape {img.shape}")
    grey, chan = face_image(img, channel)
    p1, p99 = np.percentile(grey[:: max(1, grey.shape[0] // 400), :: max(1, grey.shape[1] // 400)], (1, 99))
    if p99 - p1 < C.BLANK_RANGE:
        what = "all black" if p99 < 0.1 else ("all white" if p1 > 0.9 else "uniform")
        raise ImagingError(f"photo is blank ({what}, grey range {p99 - p1:.3f}); no rods can be seen")
    nominal = (not free_sizes) and diameters_cm is not None and len(diameters_cm) > 0
    if nominal:
        d_nom_cm = np.sort(np.asarray(diameters_cm, float))
        if np.any(d_nom_cm <= 0):
            raise ImagingError(f"diameters must be positive, got {list(diameters_cm)}")
    if px_per_cm is not None and not (px_per_cm > 0 and math.isfinite(px_per_cm)):
        raise ImagingError(f"px_per_cm must be a positive number, got {px_per_cm}")
    roi_mask = None
    roi_rect = None
    if roi_px is not None:
        x0, y0, x1, y1 = (float(v) for v in roi_px)
        if not (x1 > x0 and y1 > y0):
            raise ImagingError(f"roi must be x0, y0, x1, y1 with x1 > x0 and y1 > y0, got {list(roi_px)}")
        roi_rect = (x0, y0, x1, y1)
        yy, xx = np.mgrid[0 : grey.shape[0], 0 : grey.shape[1]]
        roi_mask = (xx >= x0) & (xx <= x1) & (yy >= y0) & (yy <= y1)

    def estimate_sizes():
        """Size hints from the photo itself (free sizes or unknown scale)."""
        # a first pass with weak hints, on the Otsu-scaled image
        r_lo = C.SEED_MIN_DT_PX
        big = 0.25 * min(grey.shape[:2])
        fs, _flat, fit = _core(grey, r_lo / C.SEED_MIN_DT_R, big, roi_mask)
        if fit is None:
            return None
        fit, keep, q = _select(fs, fit, grey.shape, 2.0, big)
        keep = keep[q > C.ESTIMATE_MIN_QUALITY]
        if keep.size == 0:
            return None
        rr = fit.r_px[keep]
        # slivers between rods give a few tiny fits: the small size is not below 0.6 x
        # the median (the paper's sizes are 0.56 apart, the real Schneebeli ones 0.4-1)
        r_lo = max(float(np.percentile(rr, 5)), C.ESTIMATE_SMALL_MEDIAN_FRAC * float(np.median(rr)))
        return r_lo, float(np.percentile(rr, 98)), rr

    est = None
    if nominal and px_per_cm is not None:
        _check_resolution(float(d_nom_cm[0]) * px_per_cm, px_per_cm, float(d_nom_cm[0]))
        r_nom_px = d_nom_cm / 2 * px_per_cm
        r_small, r_max = float(r_nom_px[0]), float(r_nom_px[-1])
    else:
        est = estimate_sizes()
        if est is None:
            raise ImagingError("no rods found in the photo (no round bright faces on a dark background)")
        r_small, r_max = est[0], est[1]
    t_setup = time.perf_counter()
    fs, flat_raw, fit = _core(grey, r_small, r_max, roi_mask)
    if fit is None:
        raise ImagingError("no rods found in the photo (no round bright faces on a dark background)")
    fit, keep, q = _select(fs, fit, grey.shape, 0.6 * r_small, 1.5 * r_max)
    edge_cut = _cut_by_the_edges(fit, grey.shape, 0.6 * r_small, 1.5 * r_max, r_small)
    if keep.size == 0:
        if nominal and px_per_cm is not None:
            _raise_no_match(estimate_sizes(), px_per_cm, d_nom_cm)
        raise ImagingError("no rods found in the photo (no round bright faces on a dark background)")
    # nominal sizes correct the radius bias, and the radius of the edge level the centre
    # is fitted at scatters least; without them the half-level radius (the face/gap
    # boundary of a blurred step) is the best estimate of the outline
    xy, r_fit = fit.xy_px[keep], (fit.r_px if nominal else fit.r_half_px)[keep]
    inl, rms, face = fit.inlier_frac[keep], fit.rms_px[keep], fit.face_level[keep]
    t_fit = time.perf_counter()

    # lens and box frame (undistorted pixels)
    k = tuple(float(v) for v in distortion) + (0.0,) * (2 - len(distortion))
    lens = LensModel(k[0], k[1])
    xy_u = lens.undistort(xy, grey.shape)
    m_rad, m_tan = lens.magnification(xy_u, grey.shape)
    mag = np.sqrt(m_rad * m_tan)  # apparent radius of the (slightly elliptic) face
    r_u = r_fit / mag
    # a camera turned about its axis turns the box in the photo: the floor the lowest rods
    # rest on gives the angle, and the frame is levelled on it (not with a given ROI, which
    # sets the frame itself: then only a warning)
    centre = ((grey.shape[1] - 1) / 2.0, (grey.shape[0] - 1) / 2.0)
    beta = 0.0
    if roi_rect is not None:
        x0, y0, x1, y1 = roi_rect
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        b_roi, _ = _floor_tilt(xy_u[inside], r_u[inside], r_small, r_max)
        if abs(math.degrees(b_roi)) >= C.TILT_MIN_DEG:
            log.warning("the box floor is tilted by %.2f deg in the photo; with a given ROI the frame is not "
                        "levelled (leave out --roi to level it)", -math.degrees(b_roi))
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
        cu = lens.undistort(corners, grey.shape)
        left, right, bottom = float(cu[:, 0].min()), float(cu[:, 0].max()), float(cu[:, 1].max())
        top = float(cu[:, 1].min())
    else:
        # specimen region: the clusters of touching rods; the walls line up with their
        # outer rods; rods inside the walls that touch no other rod (rattlers in a
        # corner) belong too, bolt heads and frame texture outside do not
        inreg = _region_from_rods(xy, r_fit)
        b_fit, n_floor = _floor_tilt(xy_u[inreg], r_u[inreg], r_small, r_max)
        if abs(math.degrees(b_fit)) > C.TILT_MAX_DEG:
            log.warning("the rods' lowest outlines line up at %.1f deg, more than a camera tilt of %g deg; the "
                        "frame is not levelled: check the photo", -math.degrees(b_fit), C.TILT_MAX_DEG)
        elif abs(math.degrees(b_fit)) >= C.TILT_MIN_DEG:
            beta = b_fit
            xy_u = level(xy_u, beta, centre)
            log.info("camera tilt %.3f deg (floor of %d rods): frame levelled", -math.degrees(beta), n_floor)
        (left, right, top, bottom), inside_w = _walls(xy_u[inreg], r_u[inreg], r_small)
        out = C.WALL_OUTSIDE_R * r_small
        inside = ((xy_u[:, 0] - r_u > left - out) & (xy_u[:, 0] + r_u < right + out)
                  & (xy_u[:, 1] + r_u < bottom + out) & (xy_u[:, 1] - r_u > top - out))
        # a clustered detection beyond a wall is dropped only if it is also dull (frame
        # plate or bolt next to the box): during shearing the lower half's rods lie
        # beyond the upper half's wall line and are kept
        dull = face < C.WALL_DULL_FACE_FRAC * float(np.median(face[inreg]))
        inreg_kept = inreg.copy()
        inreg_kept[np.nonzero(inreg)[0][~inside_w]] = False
        inside |= inreg & ~(~inreg_kept & dull)
    if not inside.any():
        raise ImagingError("no rods found inside the specimen region; check --roi")
    xy, xy_u, r_fit, r_u, mag, q, inl, rms = (a[inside] for a in (xy, xy_u, r_fit, r_u, mag, q, inl, rms))
    if px_per_cm is not None:
        px_per_m = px_per_cm * 100.0
        scale_source = "given"
    else:
        width_px = right - left  # refined below with the radius bias when sizes are nominal
        px_per_m = width_px / box_width_m
        scale_source = f"box width {box_width_m * 100:.2f} cm = {width_px:.1f} px"

    # size classes and radius bias
    if nominal:
        r_nom_u = d_nom_cm / 2 * px_per_m / 100.0
        # the edge fit sits inside the true outline by a bias of up to a few px (rim,
        # blur, edge level); find the offset that lets most rods match a class first
        b0 = _class_offset(r_u, r_nom_u)
        cls = classify_nominal(r_u - b0, r_nom_u)
        if np.mean(cls >= 0) < 0.5:
            _raise_no_match(est or estimate_sizes(), px_per_m / 100.0, d_nom_cm)
        good = cls >= 0
        per_class = np.bincount(cls[good], minlength=len(r_nom_u))
        suspect = np.mean(good) < 1.0 - C.SCALE_CHECK_UNMATCHED_FRAC or (
            len(per_class) > 1 and per_class.min() < C.SCALE_CHECK_CLASS_FRAC * per_class.sum())
        if px_per_cm is not None and suspect:
            # a scale off by ~1.5-2x can still let one size pass as another nominal one, which
            # leaves a class (nearly) empty; a second, size-agnostic pass (as long as the first)
            # tells
            est = est or estimate_sizes()
            if est is not None:
                _check_scale_by_sizes(est[2], px_per_cm, d_nom_cm)
        xy, xy_u, r_fit, r_u, mag, q, inl, rms, cls = (a[good] for a in (xy, xy_u, r_fit, r_u, mag, q, inl, rms, cls))
        # per-class median offset of the edge fit from the nominal radius: the rim/blur
        # bias of the edge detector at this scale (pooled where a class has few rods)
        off = r_u - r_nom_u[cls]
        pooled = float(np.median(off))
        bias = np.array([float(np.median(off[cls == c])) if np.sum(cls == c) >= 10 else pooled for c in range(len(r_nom_u))])
        if px_per_cm is None and roi_rect is None:
            # the walls were placed at the biased rod edges: move them by the bias
            (left_c, right_c, _t, _b), _ = _walls(xy_u, r_u - bias[cls], r_small)
            px_per_m = (right_c - left_c) / box_width_m
            scale_source = f"box width {box_width_m * 100:.2f} cm = {right_c - left_c:.1f} px"
            r_nom_u = d_nom_cm / 2 * px_per_m / 100.0
            off = r_u - r_nom_u[cls]
            bias = np.array([float(np.median(off[cls == c])) if np.sum(cls == c) >= 10 else float(np.median(off))
                             for c in range(len(r_nom_u))])
        if px_per_cm is None:  # the scale measured from the box width
            _check_resolution(float(d_nom_cm[0]) * px_per_m / 100.0, px_per_m / 100.0, float(d_nom_cm[0]))
        r_corr_u = r_u - bias[cls]
        bias_report = [float(b) for b in bias]
        r_px = r_corr_u * mag
        r_m = d_nom_cm[cls] / 2 / 100.0
        class_d_m = d_nom_cm / 100.0
        q = q * np.exp(-np.abs(r_corr_u / r_nom_u[cls] - 1.0) / 0.05)
    else:
        bias_px = -C.FREE_RADIUS_BIAS_CM * px_per_cm if px_per_cm is not None else 0.0
        r_corr_u = r_u - bias_px
        bias_report = [float(bias_px)]
        r_px = r_corr_u * mag
        cls, cls_r = classify_free(r_corr_u)
        share = np.bincount(cls, minlength=len(cls_r)) / len(cls)
        _check_resolution(2.0 * float(np.min(cls_r[share >= C.MIN_CLASS_FRAC_FREE], initial=np.inf)))
        r_m = r_corr_u / px_per_m
        class_d_m = 2 * cls_r / px_per_m
    if roi_rect is None:
        (left, right, top, bottom), _ = _walls(xy_u, r_corr_u, r_small)
    origin = np.array([left, bottom])
    xy_m = np.column_stack([(xy_u[:, 0] - origin[0]) / px_per_m, (origin[1] - xy_u[:, 1]) / px_per_m])
    roi_u = np.array([[left, top], [right, top], [right, bottom], [left, bottom]])
    if beta:
        roi_u = level(roi_u, -beta, centre)
    roi_poly = lens.distort(roi_u, grey.shape)
    t_cls = time.perf_counter()

    if markers:
        mdeg, msnr = _markers(flat_raw, xy, r_px)
        if (beta or not lens.is_identity) and len(mdeg):
            # the lens bends directions (radial and tangential magnification differ, up
            # to ~1 deg near the corners at k1 = -0.02): report the physical direction
            a = np.radians(np.nan_to_num(mdeg))
            tip = xy + 0.5 * r_px[:, None] * np.column_stack([np.cos(a), -np.sin(a)])
            tip_u = lens.undistort(tip, grey.shape)
            d_u = (level(tip_u, beta, centre) if beta else tip_u) - xy_u
            mdeg = np.where(np.isfinite(mdeg), np.mod(np.degrees(np.arctan2(-d_u[:, 1], d_u[:, 0])), 360.0), np.nan)
    else:
        mdeg, msnr = np.full(len(xy), np.nan), np.zeros(len(xy))
    t_mk = time.perf_counter()

    r_m_meas = r_corr_u / px_per_m
    order = np.lexsort((xy[:, 0], np.round(xy[:, 1] / max(r_small, 1.0))))
    arrays = [xy, r_px, r_fit, xy_m, r_m, r_m_meas, cls, mdeg, msnr, q, inl, rms]
    xy, r_px, r_fit, xy_m, r_m, r_m_meas, cls, mdeg, msnr, q, inl, rms = (a[order] for a in arrays)
    gaps = _neighbour_gaps(xy_m, r_m, px_per_m)
    warnings = []
    if nominal and px_per_cm is not None and not _quiet:
        # (not in the first pass of "auto": a strong lens left uncorrected presses the rods together)
        warnings.append(_check_overlaps(gaps, xy_m, r_m, px_per_m))
    unfitted = _unfitted_faces(fs, xy, r_px, r_small, r_max)
    if len(unfitted):
        at = ", ".join(f"({x:.0f}, {y:.0f})" for x, y in unfitted[:5]) + (", ..." if len(unfitted) > 5 else "")
        warnings.append(f"{len(unfitted)} place(s) among the rods look like rod faces but hold no fitted rod, at "
                        f"{at} px (marked on the overlay): a model built from this photo misses those rods; check "
                        "the overlay, or use a sharper photo")
    sharp = float(np.median(inl)) if len(inl) else 1.0
    if sharp < C.UNSHARP_INLIER_FRAC:
        warnings.append(f"the rod outlines are unsharp (a median {100 * sharp:.0f} % of the edge rays agree with each "
                        "fitted circle; sharp photos give 86-99 %): blur makes detection miss rods, so some may be "
                        "missing; check the overlay, or use a sharper photo")
    if sum(edge_cut.values()) >= C.EDGE_CUT_WARN_RODS:
        sides = ", ".join(f"{n} at the {side}" for side, n in edge_cut.items() if n)
        # a rod mostly outside leaves no trace to count, so the count may fall short
        warnings.append(f"the photo cuts through the specimen: about {sum(edge_cut.values())} rods are cut by its "
                        f"edges ({sides}) and left out, so a model built from it misses them; photograph the whole box")
    lens_info = {"k1": k[0], "k2": k[1], "source": "given"}
    if not _quiet:
        warnings.append(_lens_check(xy, r_m * px_per_m, grey.shape, lens,
                                    float(np.min(class_d_m)) / 2 * px_per_m, lens_info))
    warnings = [w for w in warnings if w]
    for w in warnings if not _quiet else ():
        log.warning("%s", w)
    n_cls = len(class_d_m)
    counts = [int(np.sum(cls == c)) for c in range(n_cls)]
    mass = np.array([np.sum(r_m[cls == c] ** 2) for c in range(n_cls)], float)
    summary = {
        "n_rods": int(len(r_px)),
        "px_per_cm": px_per_m / 100.0,
        "scale_source": scale_source,
        "tilt_deg": -math.degrees(beta) if beta else 0.0,
        "channel": chan,
        "class_diameters_cm": [float(d * 100) for d in class_d_m],
        "count_per_class": counts,
        "radius_bias_px": bias_report,
        "mass_ratio": [float(m / mass.sum()) for m in mass] if mass.sum() > 0 else [],
        "neighbour_gaps": gaps,
        "n_markers": int(np.sum(np.isfinite(mdeg))),
        "unfitted_faces_px": np.round(unfitted, 1).tolist(),
        "edge_agreement_median": sharp,
        "lens": lens_info,
        "warnings": warnings,
        "seconds": {"setup": t_setup - t0, "fit": t_fit - t_setup, "classify": t_cls - t_fit, "markers": t_mk - t_cls,
                    "total": time.perf_counter() - t0},
    }
    log.info("detected %d rods in %.2f s", len(r_px), summary["seconds"]["total"])
    return DetectionResult(
        xy_px=xy, r_px=r_px, r_px_fit=r_fit, xy_m=xy_m, r_m=r_m, r_m_measured=r_m_meas, size_class=cls.astype(int), marker_deg=mdeg,
        marker_snr=msnr, quality=np.clip(q, 0, 1), inlier_frac=inl, fit_rms_px=rms, class_diameters_m=class_d_m,
        px_per_m=float(px_per_m), origin_px=origin, roi_px=roi_poly, lens_k=(k[0], k[1]), image_shape=tuple(img.shape),
        channel=chan, scale_source=scale_source, tilt_deg=summary["tilt_deg"], summary=summary,
    )


def _detect_with_box_lens(image, word: str, **kw) -> DetectionResult:
    """:func:`detect` with ``distortion="auto"``: a first detection without lens correction
    (its warnings not logged), k1 from the box's straight edges, then the detection with it."""
    from imaging.calibrate import distortion_from_box

    if word.strip().lower() != "auto":
        raise ImagingError(f"distortion must be k1[, k2] or \"auto\", got {word!r}")
    first = detect(image, distortion=(0.0, 0.0), _quiet=True, **dict(kw, markers=False))
    r_small = float(np.min(first.class_diameters_m)) / 2 * first.px_per_m
    fit = distortion_from_box(first.xy_px, first.r_m * first.px_per_m, first.image_shape, r_small)
    log.info("lens distortion from the box's straight edges: k1 = %.5f +- %.5f (%s)", fit.k1, fit.k1_sd,
             fit.rods_text())
    # the second pass judges the scale and warns as any detection (its own lens check finds
    # the box straight at this k1)
    res = detect(image, distortion=(fit.k1, 0.0), **kw)
    res.summary["lens"] = {"k1": fit.k1, "k2": 0.0, "source": "box", **fit.summary()}
    return res


def _lens_check(xy_px, r_px, shape, lens, r_small_px: float, info: dict) -> str | None:
    """A warning when the box's floor and walls, straightened (:func:`imaging.calibrate.
    distortion_from_box`), put the rods elsewhere than the given ``lens`` does; ``info``
    (the summary's "lens") gets the box's k1. None where they agree or the photo shows
    too little of the box to tell."""
    from imaging.calibrate import distortion_from_box
    from imaging.lens import LensModel, default_center_norm

    try:
        fit = distortion_from_box(xy_px, r_px, shape, r_small_px)
    except ImagingError:
        return None
    info.update(box_k1=fit.k1, box_k1_sd=fit.k1_sd, box_rods=fit.rods)
    shift = float(np.max(np.hypot(*(lens.undistort(xy_px, shape) - LensModel(fit.k1).undistort(xy_px, shape)).T)))
    c, n = default_center_norm(shape)
    rho = float(np.max(np.hypot(*((np.asarray(xy_px) - c) / n).T)))
    noise = fit.k1_sd * rho ** 3 * n  # the fit's uncertainty as a shift of the outermost rod
    info.update(box_shift_px=shift, box_disagrees=bool(shift > C.LENS_WARN_SHIFT_PX and shift > C.LENS_WARN_SIGMAS
                                                           * noise))
    if not info["box_disagrees"]:
        return None
    given = "no lens correction" if lens.is_identity else f"the lens correction k1 = {lens.k1:g}, k2 = {lens.k2:g}"
    return (f"the box's floor and walls are bent in this photo with {given}: they are straight at k1 = "
            f"{fit.k1:.4f} +- {fit.k1_sd:.4f} ({fit.rods_text()}), "
            f"which puts rods up to {shift:.1f} px elsewhere; set imaging.distortion = \"auto\" (--distortion auto) "
            f"or [{fit.k1:.4f}, 0], or calibrate the lens with a checkerboard")


def _markers(fs, xy, r):
    from imaging.markers import read_markers

    return read_markers(fs, xy, r)


def _check_scale_by_sizes(r_seen_px: np.ndarray, px_per_cm: float, d_nom_cm: np.ndarray):
    """Refuse a given scale at which clearly fewer of the round faces seen match the nominal
    sizes than at another scale (from 1/3 to 3 times it).

    At half the true scale the small rods pass for large ones and only the large ones are
    lost; the scale at which most faces match is then the true one.
    """
    r_nom_cm = d_nom_cm / 2
    n_given = _offset_counts(r_seen_px, r_nom_cm * px_per_cm, 41)[1].max()
    scales = px_per_cm * np.geomspace(1 / 3, 3, 56)  # steps of 4 %, a third of the class tolerance
    counts = np.array([_offset_counts(r_seen_px, r_nom_cm * s, 41)[1].max() for s in scales])
    # the faces match over a band of scales (class tolerance, radius-bias offsets): its middle
    best = float(np.median(scales[counts == counts.max()]))
    if n_given < C.SCALE_SIZES_MATCH_FRAC * counts.max():
        nom = ", ".join(f"{d:g}" for d in d_nom_cm)
        raise ImagingError(
            f"at {px_per_cm:.3g} px/cm only {n_given} of {len(r_seen_px)} round faces match the nominal diameters "
            f"({nom} cm), {int(counts.max())} at ~{best:.3g} px/cm; check --px-per-cm and --diameters-cm"
        )


def _check_overlaps(gaps: dict, xy_m: np.ndarray, r_m: np.ndarray, px_per_m: float) -> str | None:
    """Refuse a given scale at which neighbouring rods of nominal size overlap deeply.

    The scale the rods' contacts imply is the median over rods of the centre distance
    to the nearest neighbour (in px) over the two nominal radii. Returns a warning where
    the rods stand apart (possible in a loose specimen), else None.
    """
    if len(r_m) < 2:
        return None
    dist, idx = cKDTree(xy_m).query(xy_m, k=2)
    implied = np.median(dist[:, 1] * px_per_m / (r_m + r_m[idx[:, 1]])) / 100.0
    if not gaps or gaps["median_gap_m"] >= -C.SCALE_MAX_MEDIAN_OVERLAP_R * float(np.min(r_m)):
        if implied > (1.0 + C.SCALE_APART_WARN) * px_per_m / 100.0:
            # gaps are possible (a loose specimen), overlaps are not: only a warning
            return (f"at {px_per_m / 100.0:.3g} px/cm the rods stand apart from their nearest neighbours; if the "
                    f"specimen is dense, its contacts give ~{implied:.3g} px/cm: check the scale")
        return None
    raise ImagingError(
        f"at {px_per_m / 100:.3g} px/cm neighbouring rods overlap by {-gaps['median_gap_m'] * 1000:.2g} mm "
        f"(median): the scale is too large (the rods' contacts give ~{implied:.3g} px/cm); check --px-per-cm "
        "and --diameters-cm"
    )


def _check_resolution(d_px: float, px_per_cm: float | None = None, d_cm: float | None = None) -> None:
    """Refuse a photo whose smallest rods are below :data:`config.MIN_ROD_DIAMETER_PX` across
    at ``px_per_cm`` for nominal rods of ``d_cm``; without them, ``d_px`` is a measured
    diameter (free sizes) held to :data:`config.MIN_ROD_DIAMETER_FREE_PX`."""
    free = px_per_cm is None or d_cm is None
    need = C.MIN_ROD_DIAMETER_FREE_PX if free else C.MIN_ROD_DIAMETER_PX
    if d_px >= need:
        return
    if free:
        raise ImagingError(f"the smallest rods measure only {d_px:.1f} px across (at half the face level); "
                           f"detection needs at least {need:g} px on that measure and loses rods below it: use a "
                           "photo of higher resolution")
    raise ImagingError(f"at {px_per_cm:.3g} px/cm the {d_cm:g} cm rods are only {d_px:.1f} px across; detection "
                       f"needs at least {need:g} px ({need / d_cm:.3g} px/cm for {d_cm:g} cm rods) and loses rods "
                       "below that: use a photo of higher resolution, or check --px-per-cm")


def _raise_no_match(est, px_per_cm: float, d_nom_cm: np.ndarray):
    nom = ", ".join(f"{d:g}" for d in d_nom_cm)
    if est is None:
        raise ImagingError(
            f"no rod matches the nominal diameters ({nom} cm) at {px_per_cm:.3g} px/cm, and no rods were found at any "
            "size; check the photo"
        )
    seen = ", ".join(f"{2 * v / px_per_cm:.3g}" for v in np.percentile(est[2], (10, 50, 90)))
    raise ImagingError(
        f"no rod matches the nominal diameters ({nom} cm) at {px_per_cm:.3g} px/cm: the rods seen measure ~{seen} cm "
        "at that scale; check --px-per-cm and --diameters-cm (or use --free-sizes)"
    )
