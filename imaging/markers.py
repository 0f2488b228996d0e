"""Reading each rod's painted end marker (a dark radial line) to sub-degree precision.

For every rod, grey levels are sampled on rings between 0.25 and 0.85 of the radius
(all rods in one ``map_coordinates`` call).  The darkest direction of the summed
angular profile is the coarse marker angle; on every ring the centroid of the dip
near it then gives one point of the line, and a straight line fitted through these
points (not forced through the fitted centre, so a small centre error does not tilt
it) gives the direction.  A line through the centre (diametral) has two dips; the
darker one is reported.

Angles: counter-clockwise as seen on screen, 0 deg = +x, in [0, 360).  On screen
(pixel frame, y down) the direction ``phi`` is the vector ``(cos phi, -sin phi)``.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np

from imaging import config as C


_REMAP_COLS = 4096  # cv2.remap maps must stay below 32767 in each dimension


def sample_bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at pixel-frame positions; NaN outside.

    Parameters
    ----------
    img : ndarray of shape (H, W), float32
    x, y : ndarray, any (equal) shape
        Pixel positions (x right, y down, origin at the centre of the top-left pixel).

    Returns
    -------
    ndarray of the shape of `x`, float32

    Notes
    -----
    ``cv2.remap`` interpolates with weights quantised to 1/32 px; the resulting
    position error (< 0.016 px, uncorrelated between rays) averages out in the fits and
    is ~20x faster than ``scipy.ndimage.map_coordinates``.
    """
    shp = x.shape
    n = x.size
    rows = -(-n // _REMAP_COLS)
    xm = np.full(rows * _REMAP_COLS, -10.0, np.float32)
    ym = np.full(rows * _REMAP_COLS, -10.0, np.float32)
    xm[:n] = x.ravel()
    ym[:n] = y.ravel()
    xm, ym = xm.reshape(rows, _REMAP_COLS), ym.reshape(rows, _REMAP_COLS)
    out = cv2.remap(np.ascontiguousarray(img, dtype=np.float32), xm, ym, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    return out.ravel()[:n].reshape(shp)


_sample = sample_bilinear


def read_markers(flat: np.ndarray, xy_px: np.ndarray, r_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker direction of every rod.

    Parameters
    ----------
    flat : ndarray of shape (H, W), float
        Flattened photo (faces ~1, gaps ~0), not smoothed.
    xy_px : ndarray of shape (N, 2)
        Rod centres, pixel frame.
    r_px : ndarray of shape (N,)
        Rod radii [px].

    Returns
    -------
    marker_deg : ndarray of shape (N,)
        Direction centre -> marker [deg], CCW on screen, 0 = +x, in [0, 360);
        NaN where no marker stands out of the face texture.
    snr : ndarray of shape (N,)
        Depth of the marker dip in robust standard deviations of the angular profile.
    """
    n = len(r_px)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    flat = np.ascontiguousarray(flat, dtype=np.float32)
    cx, cy, r = xy_px[:, 0], xy_px[:, 1], r_px
    phi0, snr = _coarse(flat, cx, cy, r)
    ang = phi0
    for _ in range(C.MARKER_REFINE_ITER):
        ang, coverage, resid = _refine(flat, cx, cy, r, ang)
    deg = np.mod(np.degrees(ang), 360.0)
    # a weaker dip still counts when it is a straight stripe along most of the radius
    # (low contrast); a pit or a speck is short and its row centroids scatter
    line_like = (coverage >= C.MARKER_LINE_COVERAGE) & (resid <= C.MARKER_LINE_RESID_PX)
    found = (snr >= C.MARKER_MIN_SNR) | ((snr >= C.MARKER_MIN_SNR_LINE) & line_like)
    deg = np.where(found, deg, np.nan)
    return deg, snr


def _coarse(flat, cx, cy, r):
    """Darkest direction of the ring-averaged angular profile, and its SNR."""
    n = len(r)
    na = C.MARKER_N_ANGLES
    phi = np.arange(na) * (2 * np.pi / na)
    a, b = C.MARKER_BAND_R
    s = np.linspace(a, b, C.MARKER_N_RINGS)
    rho = r[:, None] * s[None, :]
    X = cx[:, None, None] + rho[:, :, None] * np.cos(phi)[None, None, :]
    Y = cy[:, None, None] - rho[:, :, None] * np.sin(phi)[None, None, :]
    P = sample_bilinear(flat, X, Y)
    with np.errstate(invalid="ignore"):
        ring_med = np.nanmedian(P, axis=2, keepdims=True) if np.isnan(P).any() else np.median(P, axis=2, keepdims=True)
    P = np.where(np.isfinite(P), P, ring_med)
    dark = ring_med - P  # (N, R, A), > 0 where darker than the ring
    # band-pass in angle (difference of Gaussians), ring by ring: keeps a line a few
    # degrees wide, removes the slow variation round the face (highlight, shading)
    F = np.fft.rfft(dark, axis=2)
    k = np.arange(F.shape[2])[None, None, :]
    # widths as arc lengths (px), so they follow the line's width on every ring
    s1 = (np.maximum(C.MARKER_SMOOTH_PX, C.MARKER_SMOOTH_R * r)[:, None] / np.maximum(rho, 1.0))[:, :, None]
    s2 = (np.maximum(C.MARKER_BACKGROUND_PX, C.MARKER_BACKGROUND_R * r)[:, None] / np.maximum(rho, 1.0))[:, :, None]
    F *= np.exp(-0.5 * (k * s1) ** 2) - np.exp(-0.5 * (k * s2) ** 2)
    Dr = np.fft.irfft(F, n=na, axis=2)  # (N, R, A)
    D = Dr.mean(axis=1)
    kmax = np.argmax(D, axis=1)
    # noise of each ring: robust spread away from the dip
    dist = np.abs(((np.arange(na)[None, :] - kmax[:, None]) + na // 2) % na - na // 2)
    away = (dist > na * C.MARKER_EXCLUDE_DEG / 360.0)[:, None, :]
    Dm = np.where(away, Dr, np.nan)
    with np.errstate(invalid="ignore"):
        med = np.nanmedian(Dm, axis=2)
        mad = np.nanmedian(np.abs(Dm - med[:, :, None]), axis=2)
    # a painted line is dark on every ring; a pit or a speck only on one or two: the
    # score is a low quantile over rings of each ring's dip in its own noise units
    ring_snr = (Dr[np.arange(n), :, kmax] - med) / np.maximum(1.4826 * mad, 1e-4)
    snr = np.quantile(ring_snr, C.MARKER_RING_QUANTILE, axis=1)
    return phi[kmax], snr


def _refine(flat, cx, cy, r, phi0):
    """Direction of the straight line through the dark stripe near ``phi0``.

    In a frame along ``phi0`` (u outwards, v perpendicular, CCW), the darkness
    centroid across the stripe is taken on rows u = const and a straight line
    v = a + b u is fitted through them; the line is not forced through the fitted
    centre, so a small centre error does not tilt it.
    """
    nu, nv = C.MARKER_ROWS, C.MARKER_COLS
    u0, u1 = C.MARKER_ALONG_R
    u = r[:, None] * np.linspace(u0, u1, nu)[None, :]  # (N, U)
    h = np.maximum(C.MARKER_HALF_WIDTH_PX, C.MARKER_HALF_WIDTH_R * r)  # (N,)
    v = h[:, None] * np.linspace(-1.0, 1.0, nv)[None, :]  # (N, V)
    ex, ey = np.cos(phi0), -np.sin(phi0)  # screen direction of phi0
    px, py = -np.sin(phi0), -np.cos(phi0)  # screen direction of phi0 + 90 deg
    X = cx[:, None, None] + u[:, :, None] * ex[:, None, None] + v[:, None, :] * px[:, None, None]
    Y = cy[:, None, None] + u[:, :, None] * ey[:, None, None] + v[:, None, :] * py[:, None, None]
    P = sample_bilinear(flat, X, Y)
    # face level of each row from both window ends; darkness above a pedestal
    # face level across each row: a straight line through both window ends, so that a
    # brightness gradient across the stripe (highlight, shading) does not pull the centroid
    m = max(2, nv // 8)
    with warnings.catch_warnings():  # rows off the photo (a rod at its edge): all NaN, no level
        warnings.simplefilter("ignore", RuntimeWarning)
        left = np.nanmean(P[:, :, :m], axis=2)
        right = np.nanmean(P[:, :, -m:], axis=2)
    tt = np.linspace(0.0, 1.0, nv)[None, None, :]
    base = left[:, :, None] * (1 - tt) + right[:, :, None] * tt
    w = np.maximum(base - P, 0.0)
    w = np.where(np.isfinite(w), w, 0.0)
    ws = w.sum(axis=2)
    vc = (w * v[:, None, :]).sum(axis=2) / np.maximum(ws, 1e-12)  # (N, U)
    # weighted straight line v = a + b u (row weight: stripe darkness)
    W = ws
    sw = np.maximum(W.sum(1), 1e-12)
    mu = (W * u).sum(1) / sw
    mv = (W * vc).sum(1) / sw
    suu = (W * (u - mu[:, None]) ** 2).sum(1)
    suv = (W * (u - mu[:, None]) * (vc - mv[:, None])).sum(1)
    b = suv / np.maximum(suu, 1e-12)
    free = np.arctan(b)
    # through the centre: mean of the row angles (robust when the stripe is short)
    through = (W * np.arctan2(vc, u)).sum(1) / sw
    wf = C.MARKER_FREE_WEIGHT
    dphi = wf * free + (1 - wf) * through
    # stripe quality: share of rows that are clearly dark, and the scatter of the row
    # centroids about the fitted line
    depth = w.max(axis=2)  # (N, U)
    ref = np.quantile(depth, 0.8, axis=1)
    coverage = np.mean(depth > 0.5 * ref[:, None], axis=1)
    line_v = mv[:, None] + b[:, None] * (u - mu[:, None])
    resid = np.sqrt((W * (vc - line_v) ** 2).sum(1) / sw)
    return phi0 + np.clip(dphi, -0.3, 0.3), coverage, resid
