"""Photo-realistic synthetic photos of a rod specimen in a direct shear box, with truth.

The scene is built as a radiance image (float, 0..1 display-referred) in the *ideal*
(undistorted) pixel frame, then passed through the camera in a physically ordered
chain: PSF blur -> barrel lens distortion (``cv2.remap`` with the inverse mapping) ->
vignetting -> illumination gradient -> signal-dependent noise -> 8-bit quantisation ->
JPEG. Disc edges are drawn with analytic (ramp) coverage, so in the ideal frame the
truth is exact (area centroid within ~0.01 px, radius within ~0.01 px); each rod's
photo position is ``lens.distort(ideal centre)``, its apparent radius the ideal one
times the local magnification, and the area centroid of its distorted image is given
too (``x_px_centroid``), since it differs from the distorted centre at second order.

Frames: image pixels x right, y down, origin at the centre of the top-left pixel;
physical specimen frame metres, x right, y up, origin at the inner bottom-left corner
of the (unsheared) shear box. Ideal pixel <- physical::

    x_px = origin_x + x_m * px_per_m,    y_px = origin_y - y_m * px_per_m

The upper half of the box is fixed; the lower half, and so its interior, is drawn
shifted by ``lower_shift_m`` along +x (the origin stays with the fixed upper half).

Run ``python -m imaging.render --out DIR --seed S --px-per-cm 60`` to write a sample
photo, ``truth.csv`` and ``meta.json``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from imaging.errors import ImagingError
from imaging.io import write_bytes_atomic
from imaging.lens import LensModel

logger = logging.getLogger(__name__)

# --- Scene constants (radiance is display-referred, 0 = black, 1 = white) -----------
# The values are a design choice for a well-exposed lab photo, not measurements.
#: Mean radiance of a machined aluminium face: ~200-230 grey levels, so only the
#: specular highlight comes near saturation.
FACE_RADIANCE = 0.80
#: Tint of aluminium faces (slightly cool) and of the marker paint (black marker ink).
FACE_TINT = (0.97, 0.99, 1.02)
PAINT_RGB = (0.09, 0.09, 0.12)
#: Chamfer: reflects the light away from the camera -> dark ring; fraction of the face.
RIM_RADIANCE_FRAC = 0.16
#: Default chamfer width: a deburred edge of ~0.2 mm (0.02 cm).
RIM_WIDTH_CM = 0.02
#: Deep gaps between 5 cm long rods are in shadow.
GAP_RGB = (0.035, 0.035, 0.04)
#: Frame (aluminium plates seen from the front) and loading plate, darker than faces.
FRAME_RGB = (0.50, 0.51, 0.53)
PLATE_RGB = (0.60, 0.61, 0.63)
BOLT_RGB = (0.93, 0.93, 0.95)
BACKGROUND_RGB = (0.20, 0.19, 0.18)
#: Marker geometry as fractions of the rod radius: a line from MARKER_R0 to MARKER_R1,
#: MARKER_WIDTH wide (a hand-painted line ~0.5-0.7 mm on a 9 mm rod); dot at MARKER_DOT_R.
MARKER_R0, MARKER_R1, MARKER_WIDTH = 0.10, 0.82, 0.14
MARKER_DOT_R, MARKER_DOT_RADIUS = 0.58, 0.16
#: Specular highlight: centre offset from the rod centre towards the light (fraction of
#: r) and its Gaussian width (fraction of r).
HIGHLIGHT_OFFSET, HIGHLIGHT_SIGMA = 0.30, 0.32
#: Per-rod texture grid: samples across [-TEX_EXTENT, TEX_EXTENT] rod radii.
TEX_N, TEX_EXTENT = 64, 1.1
#: Frame geometry (m): wall and floor thickness of the box halves, loading plate
#: thickness, clearance plate-wall, gap between the halves at the shear plane,
#: bolt-head radius.
WALL_THICKNESS_M = 0.015
FLOOR_THICKNESS_M = 0.015
PLATE_THICKNESS_M = 0.012
PLATE_CLEARANCE_M = 0.001
SHEAR_GAP_M = 0.001
BOLT_RADIUS_M = 0.0028
#: Rod side (cylinder seen obliquely with camera_distance_m): fraction of the face.
SIDE_RADIANCE_FRAC = 0.35
#: Tone curve midpoint about which `contrast` scales.
TONE_MID = 0.40
#: Read-noise share of the noise variance at mid grey; the rest is shot noise.
READ_NOISE_SHARE = 0.25


@dataclass(frozen=True)
class RenderOptions:
    """Options of :func:`render_specimen` (all have defaults).

    Parameters
    ----------
    px_per_cm : float
        Scale in the ideal frame, pixels per centimetre.
    blur_sigma_px : float
        Gaussian PSF standard deviation, pixels (0 = none).
    distortion : tuple of float
        ``(k1, k2)`` of :class:`imaging.lens.LensModel` (barrel for k1 < 0).
    vignetting : float
        Fractional brightness loss at the image corners (0 = none).
    illumination_gradient : tuple of float
        ``(gx, gy)``: relative brightness change from left to right edge and from top to
        bottom edge.
    noise_sigma : float
        Noise standard deviation at mid grey, grey levels (Poisson-Gaussian model).
    jpeg_quality : int or None
        JPEG quality 1..100 applied to `image`; None = no JPEG.
    marker, marker_dot : bool
        Paint the radial marker line / an off-centre dot on each rod.
    contrast : float
        Tone-curve contrast, 1 = nominal.
    rim_px : float or None
        Width of the dark chamfer ring, pixels; None = 0.2 mm at the given scale.
    colour : bool
        RGB output (H, W, 3); False = grey (H, W).
    margin_cm : float
        Background around the frame, cm.
    draw_frame, draw_plate : bool
        Draw the shear box halves (with bolt heads) / the loading plate.
    lower_shift_m : float
        Shear displacement of the lower half along +x, m.
    plate_y_m : float or None
        Height of the plate underside (= top of the specimen), m; None = highest rod top.
    upper_depth_m : float or None
        Inner height of the upper half, m; None = so that the plate sticks out by half
        its thickness.
    plate_shift_m : float
        Horizontal offset of the loading plate from the box centre, m.
    view_m : tuple of 4 float or None
        Field of view ``(x_min, x_max, y_min, y_max)`` in the physical frame, m: a camera
        that stays put gives photos of one size whatever the box does. None = the frame,
        the rods and the plate with ``margin_cm`` around them.
    light_deg : float
        Direction of the light in the image plane (CCW from +x, 135 = upper left); the
        specular highlight sits on that side of every rod.
    highlight : float
        Peak radiance added by the specular highlight (0 = none).
    shading : float
        Radial fall-off of face radiance from centre to rim (0 = flat face).
    texture : float
        Scale of surface texture and pits (0 = none, 1 = nominal).
    reflectance_spread : float
        Relative standard deviation of per-rod reflectance.
    exposure : float
        Multiplies all radiance.
    camera_distance_m : float or None
        Distance of the camera's centre of projection from the rods' front faces, m.
        If set, each rod's cylindrical side shows (parallax: the back end appears
        closer to the image centre) as a dim grey sleeve in the gaps, strongest near the
        image edges. None = orthographic view (dark gaps everywhere). Truth is always
        the front face.
    rod_length_m : float
        Rod length for the parallax, m (the paper's rods: 5 cm).
    """

    px_per_cm: float = 60.0
    blur_sigma_px: float = 0.8
    distortion: tuple[float, float] = (-0.02, 0.0)
    vignetting: float = 0.20
    illumination_gradient: tuple[float, float] = (0.08, -0.04)
    noise_sigma: float = 2.0
    jpeg_quality: int | None = 92
    marker: bool = True
    marker_dot: bool = False
    contrast: float = 1.0
    rim_px: float | None = None
    colour: bool = True
    margin_cm: float = 1.0
    draw_frame: bool = True
    draw_plate: bool = True
    lower_shift_m: float = 0.0
    plate_y_m: float | None = None
    upper_depth_m: float | None = None
    plate_shift_m: float = 0.0
    view_m: tuple[float, float, float, float] | None = None
    light_deg: float = 135.0
    highlight: float = 0.22
    shading: float = 0.10
    texture: float = 1.0
    reflectance_spread: float = 0.05
    exposure: float = 1.0
    camera_distance_m: float | None = None
    rod_length_m: float = 0.05

    @classmethod
    def ideal(cls, **kw) -> "RenderOptions":
        """Options for an idealised photo: no blur, distortion, vignetting, noise, JPEG."""
        base = dict(blur_sigma_px=0.0, distortion=(0.0, 0.0), vignetting=0.0,
                    illumination_gradient=(0.0, 0.0), noise_sigma=0.0, jpeg_quality=None)
        base.update(kw)
        return cls(**base)


TRUTH_COLUMNS = ("id", "x_px", "y_px", "r_px", "marker_deg", "size_class",
                 "x_px_ideal", "y_px_ideal", "r_px_ideal", "x_m", "y_m", "r_m", "orientation_deg",
                 "x_px_centroid", "y_px_centroid")


@dataclass
class RenderResult:
    """A rendered photo and its ground truth.

    Attributes
    ----------
    image : ndarray of shape (H, W, 3) uint8 RGB, or (H, W) uint8 if not colour
    truth : dict of str -> ndarray of shape (N,)
        ``id, x_px, y_px`` (where the rod centre appears in the photo, after distortion),
        ``r_px`` (apparent radius: ideal radius x sqrt(local area magnification)),
        ``marker_deg`` (CCW, NaN = no marker), ``size_class``, ``x_px_ideal,
        y_px_ideal, r_px_ideal`` (undistorted), ``x_m, y_m, r_m`` (physical input),
        ``orientation_deg`` (rotation of the texture), ``x_px_centroid, y_px_centroid``
        (area centroid of the rod's image in the photo, which a blob detector without
        undistortion sees; it differs from ``x_px, y_px`` by second order in the
        distortion, <= ~0.05 px at the default settings).
    px_per_m : float
        Scale in the ideal frame, pixels per metre.
    origin_px : ndarray of shape (2,)
        Ideal (undistorted) pixel position of the physical origin.
    roi_px : ndarray of shape (4, 2)
        Photo (distorted) positions of the corners of the specimen region: the box
        interior from the floor to the plate underside, corners (0,0), (W,0),
        (W,plate_y), (0,plate_y) of the physical frame (fixed upper-half walls).
    lens : LensModel
    options : RenderOptions
    plate_y_m : float
        Plate underside height, m.
    box_height_m : float
        Inner height of the whole box, m.
    jpeg_bytes : bytes or None
        The encoded JPEG when `options.jpeg_quality` is set (`image` is its decode).
    geometry : dict
        What was drawn besides the rods, physical frame (m): ``frame_m`` (list of
        (x0, x1, y0, y1) frame pieces), ``bolts_m`` (list of bolt-head centres, radius
        ``BOLT_RADIUS_M``), ``plate_m`` (x0, x1, y0, y1).
    """

    image: np.ndarray
    truth: dict
    px_per_m: float
    origin_px: np.ndarray
    roi_px: np.ndarray
    lens: LensModel
    options: RenderOptions
    plate_y_m: float = 0.0
    box_height_m: float = 0.0
    box_width_m: float = 0.0
    lower_depth_m: float = 0.0
    jpeg_bytes: bytes | None = field(default=None, repr=False)
    geometry: dict = field(default_factory=dict, repr=False)

    def m_to_px(self, xy_m) -> np.ndarray:
        """Physical (m, y up) -> photo pixel positions (after distortion), (N, 2)."""
        xy_m = np.asarray(xy_m, dtype=float)
        ideal = np.stack([self.origin_px[0] + xy_m[..., 0] * self.px_per_m,
                          self.origin_px[1] - xy_m[..., 1] * self.px_per_m], axis=-1)
        return self.lens.distort(ideal, self.image.shape)

    def px_to_m(self, xy_px) -> np.ndarray:
        """Photo pixel positions -> physical (m, y up), (N, 2); inverse of :meth:`m_to_px`."""
        ideal = self.lens.undistort(np.asarray(xy_px, dtype=float), self.image.shape)
        return np.stack([(ideal[..., 0] - self.origin_px[0]) / self.px_per_m,
                         (self.origin_px[1] - ideal[..., 1]) / self.px_per_m], axis=-1)

    def write(self, path) -> None:
        """Write the photo; PNG or JPEG by suffix (the stored JPEG bytes if available)."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix in (".jpg", ".jpeg"):
            if self.jpeg_bytes is not None:
                data = self.jpeg_bytes
            else:
                data = _encode(self.image, ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95])
        elif suffix == ".png":
            data = _encode(self.image, ".png", [])
        else:
            raise ImagingError(f"cannot write photo with suffix {path.suffix!r}; use .png or .jpg")
        write_bytes_atomic(path, data)

    def write_truth(self, path_csv) -> None:
        """Write the truth table as CSV, one row per rod, columns :data:`TRUTH_COLUMNS`."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(TRUTH_COLUMNS)
        cols = [self.truth[c] for c in TRUTH_COLUMNS]
        for row in zip(*cols):
            w.writerow([int(v) if c in ("id", "size_class") else f"{float(v):.6f}" if "_px" in c or c.endswith("deg") else repr(float(v))
                        for c, v in zip(TRUTH_COLUMNS, row)])
        write_bytes_atomic(Path(path_csv), buf.getvalue().encode())

    def meta(self) -> dict:
        """JSON-serialisable description: scale, origin, ROI, lens, box, options."""
        return {
            "px_per_m": self.px_per_m,
            "px_per_cm": self.px_per_m / 100.0,
            "origin_px": [float(v) for v in self.origin_px],
            "roi_px": self.roi_px.tolist(),
            "lens": {"k1": self.lens.k1, "k2": self.lens.k2,
                     "center_px": [float(v) for v in self.lens.center_norm(self.image.shape)[0]],
                     "norm_px": float(self.lens.center_norm(self.image.shape)[1])},
            "image_shape": list(self.image.shape),
            "box_width_m": self.box_width_m,
            "lower_depth_m": self.lower_depth_m,
            "box_height_m": self.box_height_m,
            "plate_y_m": self.plate_y_m,
            "options": dataclasses.asdict(self.options),
        }


def _encode(img, ext, params) -> bytes:
    bgr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(ext, bgr, params)
    if not ok:
        raise ImagingError(f"OpenCV could not encode the image as {ext}; check the image dtype (uint8)")
    return buf.tobytes()


# --- drawing helpers (canvas coordinates: pixel centres at integers) ----------------

def _cov1(centres: np.ndarray, a: float, b: float) -> np.ndarray:
    """Exact 1-D coverage of unit pixels centred at `centres` by the interval [a, b]."""
    return np.clip(np.minimum(centres + 0.5, b) - np.maximum(centres - 0.5, a), 0.0, 1.0)


def _draw_rect(canvas, x0, x1, y0, y1, rgb, tex=None, edge_px=1.5, edge_dark=0.35):
    """Composite an axis-aligned rectangle [x0,x1] x [y0,y1] (canvas px) with exact coverage."""
    h, w = canvas.shape[:2]
    i0, i1 = max(int(np.floor(y0 - 1)), 0), min(int(np.ceil(y1 + 1)) + 1, h)
    j0, j1 = max(int(np.floor(x0 - 1)), 0), min(int(np.ceil(x1 + 1)) + 1, w)
    if i0 >= i1 or j0 >= j1:
        return
    ys = np.arange(i0, i1, dtype=np.float32)
    xs = np.arange(j0, j1, dtype=np.float32)
    cov = np.outer(_cov1(ys, y0, y1), _cov1(xs, x0, x1))
    inner = np.outer(_cov1(ys, y0 + edge_px, y1 - edge_px), _cov1(xs, x0 + edge_px, x1 - edge_px))
    shade = 1.0 - edge_dark * (cov - inner)  # a darker bevel along the outline
    if tex is not None:
        shade = shade * (1.0 + tex[i0:i1, j0:j1])
    val = shade[..., None] * np.asarray(rgb, dtype=np.float32)
    sub = canvas[i0:i1, j0:j1]
    sub *= (1.0 - cov)[..., None]
    sub += cov[..., None] * val


def _disc_window(canvas, cx, cy, r):
    """Pixel window of a disc (2 px margin) clipped to the canvas: (i0, i1, j0, j1, yy, xx), or
    None where the disc lies outside; ``yy``, ``xx`` are float32 pixel-centre grids."""
    h, w = canvas.shape[:2]
    i0, i1 = max(int(np.floor(cy - r - 2)), 0), min(int(np.ceil(cy + r + 2)) + 1, h)
    j0, j1 = max(int(np.floor(cx - r - 2)), 0), min(int(np.ceil(cx + r + 2)) + 1, w)
    if i0 >= i1 or j0 >= j1:
        return None
    yy, xx = np.mgrid[i0:i1, j0:j1].astype(np.float32)
    return i0, i1, j0, j1, yy, xx


def _draw_disc(canvas, cx, cy, r, rgb, inner_frac=0.0, inner_rgb=None):
    win = _disc_window(canvas, cx, cy, r)
    if win is None:
        return
    i0, i1, j0, j1, yy, xx = win
    d = np.hypot(xx - cx, yy - cy)
    cov = np.clip(r - d + 0.5, 0.0, 1.0)
    val = np.empty(d.shape + (3,), np.float32)
    # a domed head: brighter towards the upper left light
    dome = 1.0 - 0.25 * np.clip(((xx - cx) - (yy - cy)) / (1.5 * r), -1, 1)
    val[:] = dome[..., None] * np.asarray(rgb, np.float32)
    if inner_frac > 0:
        ci = np.clip(inner_frac * r - d + 0.5, 0.0, 1.0)[..., None]
        val = val * (1 - ci) + ci * np.asarray(inner_rgb, np.float32)
    sub = canvas[i0:i1, j0:j1]
    sub *= (1.0 - cov)[..., None]
    sub += cov[..., None] * val


def _smooth_noise(rng, shape, sigma_yx, amp) -> np.ndarray:
    n = rng.standard_normal(shape).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigmaX=float(sigma_yx[1]), sigmaY=float(sigma_yx[0]))
    s = float(n.std())
    return n * (amp / s) if s > 0 else n


@functools.lru_cache(maxsize=2048)  # ~32 MB; photo series re-render the same rods
def rod_texture(seed: int, amplitude: float = 1.0) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Per-rod face texture in the rod's own frame, reflectance and marker variation.

    Parameters
    ----------
    seed : int
        The rod's texture seed (the same rod keeps its look between photos).
    amplitude : float
        Scale of texture and pits.

    Returns
    -------
    tex : ndarray of shape (TEX_N, TEX_N), float32
        Relative radiance modulation on the grid covering ``[-TEX_EXTENT, TEX_EXTENT]``
        rod radii in rod-local coordinates (column = local x, row = local y, local y
        pointing CCW of local x).
    refl_z : float
        A standard-normal number that sets the rod's reflectance.
    marker_var : tuple of float
        (width factor, length factor) of the hand-painted marker line.
    """
    g = np.random.default_rng(np.uint64(seed))
    refl_z = float(g.standard_normal())
    marker_var = (float(g.uniform(0.8, 1.2)), float(g.uniform(0.92, 1.04)))
    n = g.standard_normal((TEX_N, TEX_N)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), 1.6)
    n *= 1.0 / max(float(n.std()), 1e-12)
    tex = 0.022 * n
    coords = (np.arange(TEX_N, dtype=np.float32) / (TEX_N - 1) * 2 - 1) * TEX_EXTENT
    ly, lx = np.meshgrid(coords, coords, indexing="ij")
    # saw/grinding marks: parallel striations in one direction of the rod frame
    phi = g.uniform(0, np.pi)
    across = -lx * np.sin(phi) + ly * np.cos(phi)
    for _ in range(4):
        f = g.uniform(3.0, 9.0)
        tex += np.float32(g.uniform(0.006, 0.014)) * np.cos(2 * np.pi * f * across + g.uniform(0, 2 * np.pi)).astype(np.float32)
    # a couple of scratches: thin dark lines in random directions
    for _ in range(int(g.integers(0, 3))):
        a = g.uniform(0, np.pi)
        off = g.uniform(-0.6, 0.6)
        dist = np.abs(-lx * np.sin(a) + ly * np.cos(a) - off)
        along = lx * np.cos(a) + ly * np.sin(a)
        half = g.uniform(0.2, 0.6)
        c0 = g.uniform(-0.4, 0.4)
        tex -= (0.05 * np.exp(-(dist / 0.025) ** 2) * (np.abs(along - c0) < half)).astype(np.float32)
    # pits: small dark dents with a bright lip on the light side
    for _ in range(int(g.integers(2, 5))):
        rr = 0.8 * np.sqrt(g.uniform())
        aa = g.uniform(0, 2 * np.pi)
        s = g.uniform(0.03, 0.06)
        px, py = rr * np.cos(aa), rr * np.sin(aa)
        q = ((lx - px) ** 2 + (ly - py) ** 2) / (2 * s * s)
        tex -= (g.uniform(0.2, 0.4) * np.exp(-q)).astype(np.float32)
    out = (amplitude * tex).astype(np.float32)
    out.flags.writeable = False  # shared through the cache
    return out, refl_z, marker_var


def _draw_rod(canvas, cx, cy, r, rim, theta_deg, marker_deg, tex, refl, opt, light_xy, marker_var=(1.0, 1.0)):
    """Composite one rod face into the canvas (radiance, ideal frame)."""
    win = _disc_window(canvas, cx, cy, r)
    if win is None:
        return
    i0, i1, j0, j1, yy, xx = win
    dx = xx - np.float32(cx)
    dy = yy - np.float32(cy)
    d = np.sqrt(dx * dx + dy * dy)
    cov = np.clip(r - d + 0.5, 0.0, 1.0)
    rn = d / r
    # physical (y up) offsets, then rotate into the rod frame by -theta
    th = np.deg2rad(theta_deg)
    ct, st = np.float32(np.cos(th)), np.float32(np.sin(th))
    pxu, pyu = dx / r, -dy / r
    lx = pxu * ct + pyu * st
    ly = -pxu * st + pyu * ct

    lum = np.float32(FACE_RADIANCE * refl) * (1.0 - np.float32(opt.shading) * rn * rn)
    if tex is not None:
        scale = (TEX_N - 1) / (2 * TEX_EXTENT)
        mx = (lx + TEX_EXTENT) * scale
        my = (ly + TEX_EXTENT) * scale
        t = cv2.remap(tex, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REFLECT)
        lum = lum * (1.0 + t)
        # lathe-like concentric rings (rotation invariant, faint)
        lum = lum * (1.0 + 0.01 * opt.texture * np.cos(2 * np.pi * 7.0 * rn))
    if opt.highlight > 0:
        hx, hy = light_xy
        q = (dx / r - hx) ** 2 + (dy / r - hy) ** 2
        lum = lum + np.float32(opt.highlight) * np.exp(-q / np.float32(2 * HIGHLIGHT_SIGMA ** 2))
    if rim > 0:
        # chamfer ring: dark, with a glint on the side facing the light
        rc = np.clip(d - (r - rim) + 0.5, 0.0, 1.0)
        facing = np.clip((dx * light_xy[0] + dy * light_xy[1]) / (np.maximum(d, 1e-3) * HIGHLIGHT_OFFSET), 0, 1)
        rim_lum = np.float32(FACE_RADIANCE * refl * RIM_RADIANCE_FRAC) * (1.0 + 1.2 * facing)
        lum = lum * (1.0 - rc) + rim_lum * rc
    val = lum[..., None] * np.asarray(FACE_TINT, np.float32)
    if not np.isnan(marker_deg) and (opt.marker or opt.marker_dot):
        mth = np.deg2rad(marker_deg - theta_deg)
        cm, sm = np.float32(np.cos(mth)), np.float32(np.sin(mth))
        ax = lx * cm + ly * sm    # along the marker
        ay = -lx * sm + ly * cm   # across the marker
        paint = np.zeros_like(d)
        if opt.marker:
            t = np.clip(ax, MARKER_R0, MARKER_R1 * marker_var[1])
            dist = np.hypot(ax - t, ay) * r
            # hand-painted: slightly thinner towards the rim
            half_w = 0.5 * MARKER_WIDTH * marker_var[0] * r * (1.1 - 0.2 * t / MARKER_R1)
            paint = np.maximum(paint, np.clip(half_w - dist + 0.5, 0.0, 1.0))
        if opt.marker_dot:
            dist = np.hypot(ax - MARKER_DOT_R, ay) * r
            paint = np.maximum(paint, np.clip(MARKER_DOT_RADIUS * r - dist + 0.5, 0.0, 1.0))
        val = val * (1.0 - paint[..., None]) + paint[..., None] * np.asarray(PAINT_RGB, np.float32)
    sub = canvas[i0:i1, j0:j1]
    sub *= (1.0 - cov)[..., None]
    sub += cov[..., None] * val


def _draw_rod_side(canvas, cx, cy, r, bx, by, rb, refl):
    """The rod's visible side: a tapered capsule from the front face to the back end."""
    h, w = canvas.shape[:2]
    i0 = max(int(np.floor(min(cy - r, by - rb) - 2)), 0)
    i1 = min(int(np.ceil(max(cy + r, by + rb) + 2)) + 1, h)
    j0 = max(int(np.floor(min(cx - r, bx - rb) - 2)), 0)
    j1 = min(int(np.ceil(max(cx + r, bx + rb) + 2)) + 1, w)
    if i0 >= i1 or j0 >= j1:
        return
    yy, xx = np.mgrid[i0:i1, j0:j1].astype(np.float32)
    ex, ey = np.float32(bx - cx), np.float32(by - cy)
    e2 = max(float(ex * ex + ey * ey), 1e-9)
    t = np.clip(((xx - cx) * ex + (yy - cy) * ey) / np.float32(e2), 0.0, 1.0)
    dist = np.hypot(xx - cx - t * ex, yy - cy - t * ey)
    cov = np.clip(r + (rb - r) * t - dist + 0.5, 0.0, 1.0)
    # lit from the front: bright next to the front face, fading into the depth of the box
    depth = np.clip((np.hypot(xx - cx, yy - cy) - r) / np.float32(np.sqrt(e2)), 0.0, 1.0)
    lum = np.float32(FACE_RADIANCE * refl * SIDE_RADIANCE_FRAC) * (1.0 - 0.7 * depth)
    val = lum[..., None] * np.asarray(FACE_TINT, np.float32)
    sub = canvas[i0:i1, j0:j1]
    sub *= (1.0 - cov)[..., None]
    sub += cov[..., None] * val


def _image_centroids(lens, ideal_px, r_px, shape, n_rings=8, n_az=32):
    """Area centroid of each disc's image under the lens (equal-area polar quadrature).

    Differs from ``distort(centre)`` by second order in r/norm: up to ~0.05 px for a
    0.9 cm rod in a corner at 60 px/cm and k1 = -0.03.
    """
    n = len(ideal_px)
    if n == 0 or lens.is_identity:
        return np.asarray(ideal_px, float).reshape(-1, 2).copy()
    rho = np.sqrt((np.arange(n_rings) + 0.5) / n_rings)
    phi = 2 * np.pi * (np.arange(n_az) + 0.5) / n_az
    unit = (rho[:, None, None] * np.stack([np.cos(phi), np.sin(phi)], -1)[None]).reshape(-1, 2)
    pts = ideal_px[:, None, :] + r_px[:, None, None] * unit[None]
    m_rad, m_tan = lens.magnification(pts, shape)
    w = m_rad * m_tan  # Jacobian determinant of a radial mapping
    d = lens.distort(pts, shape)
    return np.sum(w[..., None] * d, axis=1) / np.sum(w, axis=1)[:, None]


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def _validate(xy_m, r_m, marker_deg, box_width_m, lower_depth_m, opt):
    xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2) if np.size(xy_m) else np.zeros((0, 2))
    r_m = np.asarray(r_m, dtype=float).reshape(-1)
    n = len(xy_m)
    if len(r_m) != n:
        raise ImagingError(f"xy_m has {n} rows but r_m has {len(r_m)}; pass one radius per rod")
    marker_deg = np.broadcast_to(np.asarray(marker_deg, dtype=float), (n,)).copy() if n else np.zeros(0)
    if np.any(~np.isfinite(xy_m)) or np.any(~(r_m > 0)):
        raise ImagingError("rod positions must be finite and radii positive; check the particle table")
    if not (box_width_m > 0 and lower_depth_m > 0):
        raise ImagingError("box_width_m and lower_depth_m must be positive (metres)")
    if not opt.px_per_cm > 0:
        raise ImagingError(f"px_per_cm must be positive, got {opt.px_per_cm}")
    if opt.jpeg_quality is not None and not (1 <= int(opt.jpeg_quality) <= 100):
        raise ImagingError(f"jpeg_quality must be in 1..100 or None, got {opt.jpeg_quality}")
    return xy_m, r_m, marker_deg


def render_specimen(xy_m, r_m, marker_deg, *, box_width_m: float = 0.20, lower_depth_m: float = 0.05,
                    options: RenderOptions = RenderOptions(), rng=0, texture_seed=None,
                    orientation_deg=None, size_class=None) -> RenderResult:
    """Render a photo of rods in the shear box, with ground truth.

    Parameters
    ----------
    xy_m : array_like of shape (N, 2)
        Rod centres in the physical frame, m (y up, origin inner bottom-left corner).
    r_m : array_like of shape (N,)
        Rod radii, m.
    marker_deg : array_like of shape (N,) or scalar
        Marker direction (centre -> marker), degrees CCW from +x, NaN = no marker.
    box_width_m : float
        Inner width of the shear box, m.
    lower_depth_m : float
        Inner height of the lower half (height of the shear plane), m.
    options : RenderOptions
    rng : numpy Generator or int
        Randomness of the scene (frame texture, noise, and texture seeds if not given).
    texture_seed : array_like of shape (N,) of int, optional
        Per-rod seeds for face texture, pits and reflectance, so the same rod looks the
        same in every photo. Default: drawn from `rng`.
    orientation_deg : array_like of shape (N,), optional
        Rotation of each rod's texture, degrees CCW; default `marker_deg` (0 where NaN).
    size_class : array_like of shape (N,) of int, optional
        Default: 0 for radii below the midpoint of the smallest and largest, else 1.

    Returns
    -------
    RenderResult
    """
    opt = options
    xy_m, r_m, marker_deg = _validate(xy_m, r_m, marker_deg, box_width_m, lower_depth_m, opt)
    marker_deg = np.mod(marker_deg, 360.0)  # NaN stays NaN
    g = _as_rng(rng)
    n = len(xy_m)
    ppm = float(opt.px_per_cm) * 100.0
    if texture_seed is None:
        texture_seed = g.integers(0, 2**63 - 1, size=n)
    texture_seed = np.asarray(texture_seed).astype(np.uint64).reshape(-1)
    if len(texture_seed) != n:
        raise ImagingError(f"texture_seed has {len(texture_seed)} entries for {n} rods; pass one per rod")
    if orientation_deg is None:
        orientation_deg = np.where(np.isnan(marker_deg), 0.0, marker_deg)
    orientation_deg = np.broadcast_to(np.asarray(orientation_deg, float), (n,))
    if size_class is None:
        if n and r_m.max() > r_m.min() * (1 + 1e-6):
            size_class = (r_m > 0.5 * (r_m.min() + r_m.max())).astype(int)
        else:
            size_class = np.zeros(n, int)
    size_class = np.asarray(size_class, int).reshape(-1)

    # --- geometry (physical, m) ------------------------------------------------------
    W = float(box_width_m)
    s = float(opt.lower_shift_m)
    plate_y = float(opt.plate_y_m) if opt.plate_y_m is not None else (
        float(np.max(xy_m[:, 1] + r_m)) if n else lower_depth_m)
    upper = opt.upper_depth_m if opt.upper_depth_m is not None else max(
        plate_y + 0.5 * PLATE_THICKNESS_M - lower_depth_m, 0.02)
    box_h = lower_depth_m + float(upper)
    tw, tf, m = WALL_THICKNESS_M, FLOOR_THICKNESS_M, opt.margin_cm / 100.0
    x_min = -tw - m + min(0.0, s)
    x_max = W + tw + m + max(0.0, s)
    y_min = -tf - m
    y_top = max(box_h, plate_y + PLATE_THICKNESS_M) if opt.draw_plate else box_h
    y_max = y_top + m
    if n:
        x_min = min(x_min, float(np.min(xy_m[:, 0] - r_m)) - m)
        x_max = max(x_max, float(np.max(xy_m[:, 0] + r_m)) + m)
        y_min = min(y_min, float(np.min(xy_m[:, 1] - r_m)) - m)
    if opt.view_m is not None:
        x_min, x_max, y_min, y_max = (float(v) for v in opt.view_m)
        if not (x_max > x_min and y_max > y_min):
            raise ImagingError(f"view_m {opt.view_m} must be (x_min, x_max, y_min, y_max) with max > min")
    w_px = int(np.ceil((x_max - x_min) * ppm))
    h_px = int(np.ceil((y_max - y_min) * ppm))
    if w_px * h_px > 60e6:
        raise ImagingError(f"image would be {w_px}x{h_px} px; lower px_per_cm or the box size")
    origin = np.array([-0.5 + (0.0 - x_min) * ppm, -0.5 + (y_max - 0.0) * ppm])
    shape = (h_px, w_px)
    lens = LensModel(float(opt.distortion[0]), float(opt.distortion[1]) if len(opt.distortion) > 1 else 0.0)

    # --- ideal canvas with padding so that the remap never samples outside -----------
    pad = 2
    if not lens.is_identity:
        border = np.concatenate([
            np.stack([np.arange(w_px), np.zeros(w_px)], 1), np.stack([np.arange(w_px), np.full(w_px, h_px - 1)], 1),
            np.stack([np.zeros(h_px), np.arange(h_px)], 1), np.stack([np.full(h_px, w_px - 1), np.arange(h_px)], 1)])
        und = lens.undistort(border, shape)
        excess = max(0.0, float(np.max(-und)), float(np.max(und[:, 0] - (w_px - 1))),
                     float(np.max(und[:, 1] - (h_px - 1))))
        pad = int(np.ceil(excess)) + 3
    pad += int(np.ceil(3 * opt.blur_sigma_px))
    ch, cw = h_px + 2 * pad, w_px + 2 * pad
    ox, oy = origin[0] + pad, origin[1] + pad

    def X(x):  # physical x -> canvas px
        return ox + x * ppm

    def Y(y):
        return oy - y * ppm

    canvas = np.empty((ch, cw, 3), np.float32)
    canvas[:] = np.asarray(BACKGROUND_RGB, np.float32)
    canvas *= (1.0 + _smooth_noise(g, (ch // 8 + 1, cw // 8 + 1), (6, 6), 0.08)
               )[np.arange(ch) // 8][:, np.arange(cw) // 8][..., None]

    # box interior (shadowed gaps between the rods)
    lower_x = (s, W + s)
    _draw_rect(canvas, X(0), X(W), Y(box_h), Y(lower_depth_m), GAP_RGB, edge_px=0)
    _draw_rect(canvas, X(lower_x[0]), X(lower_x[1]), Y(lower_depth_m), Y(0), GAP_RGB, edge_px=0)

    geometry = {}
    if opt.draw_frame:
        brushed = _smooth_noise(g, (ch, cw), (0.7, 25.0), 0.035)
        gap = SHEAR_GAP_M / 2
        pieces = [  # (x0, x1, y0, y1) physical, brightness factor
            (lower_x[0] - tw, lower_x[0], -tf, lower_depth_m - gap, 1.00),
            (lower_x[1], lower_x[1] + tw, -tf, lower_depth_m - gap, 0.97),
            (lower_x[0], lower_x[1], -tf, 0.0, 0.93),
            (-tw, 0.0, lower_depth_m + gap, box_h, 1.04),
            (W, W + tw, lower_depth_m + gap, box_h, 1.01),
        ]
        for (a, b, c, d_, f) in pieces:
            _draw_rect(canvas, X(a), X(b), Y(d_), Y(c), np.asarray(FRAME_RGB) * f, tex=brushed)
        geometry["frame_m"] = [p[:4] for p in pieces]
        bolts = []
        for (a, b, c, d_, _f) in pieces[:2] + pieces[3:]:
            xm = 0.5 * (a + b)
            for yf in (0.25, 0.75):
                bolts.append((xm, c + yf * (d_ - c)))
        for xf in (0.15, 0.5, 0.85):
            bolts.append((lower_x[0] + xf * W, -0.5 * tf))
        for (bx, by) in bolts:
            _draw_disc(canvas, X(bx), Y(by), BOLT_RADIUS_M * ppm, BOLT_RGB, inner_frac=0.4,
                       inner_rgb=(0.25, 0.25, 0.27))
        geometry["bolts_m"] = bolts

    # --- rods -------------------------------------------------------------------------
    rim_px = opt.rim_px if opt.rim_px is not None else RIM_WIDTH_CM * opt.px_per_cm
    L = np.deg2rad(opt.light_deg)
    light_xy = (HIGHLIGHT_OFFSET * np.cos(L), -HIGHLIGHT_OFFSET * np.sin(L))  # screen, y down
    cx_all = X(xy_m[:, 0]) if n else np.zeros(0)
    cy_all = Y(xy_m[:, 1]) if n else np.zeros(0)
    r_px_ideal = r_m * ppm
    looks = [rod_texture(int(texture_seed[i]), float(opt.texture)) for i in range(n)]
    refls = [float(np.clip(1.0 + opt.reflectance_spread * z, 0.6, 1.3)) for _t, z, _m in looks]
    if opt.camera_distance_m is not None and n:
        if not opt.camera_distance_m > 0:
            raise ImagingError(f"camera_distance_m must be positive, got {opt.camera_distance_m}")
        # the back end, rod_length further away, is imaged closer to the principal point
        shrink = opt.camera_distance_m / (opt.camera_distance_m + opt.rod_length_m)
        c0x, c0y = (w_px - 1) / 2 + pad, (h_px - 1) / 2 + pad
        for i in range(n):
            _draw_rod_side(canvas, cx_all[i], cy_all[i], r_px_ideal[i], c0x + (cx_all[i] - c0x) * shrink,
                           c0y + (cy_all[i] - c0y) * shrink, r_px_ideal[i] * shrink, refls[i])
    for i in range(n):
        tex, _z, mvar = looks[i]
        if opt.texture <= 0:
            tex = None
        refl = refls[i]
        _draw_rod(canvas, cx_all[i], cy_all[i], r_px_ideal[i], min(rim_px, 0.5 * r_px_ideal[i]),
                  orientation_deg[i], marker_deg[i], tex, refl, opt, light_xy, mvar)

    if opt.draw_plate:
        px0 = PLATE_CLEARANCE_M + opt.plate_shift_m
        px1 = W - PLATE_CLEARANCE_M + opt.plate_shift_m
        plate_tex = _smooth_noise(g, (ch, cw), (0.7, 30.0), 0.03)
        _draw_rect(canvas, X(px0), X(px1), Y(plate_y + PLATE_THICKNESS_M), Y(plate_y), PLATE_RGB, tex=plate_tex)
        geometry["plate_m"] = (px0, px1, plate_y, plate_y + PLATE_THICKNESS_M)

    # --- camera chain -------------------------------------------------------------------
    canvas *= np.float32(opt.exposure)
    if opt.blur_sigma_px > 0:
        canvas = cv2.GaussianBlur(canvas, (0, 0), float(opt.blur_sigma_px), borderType=cv2.BORDER_REFLECT)
    if lens.is_identity:
        img = canvas[pad:pad + h_px, pad:pad + w_px]
    else:
        mx, my = lens.remap_tables(shape, inverse=True)
        img = cv2.remap(canvas, mx + np.float32(pad), my + np.float32(pad), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REFLECT)
    img = np.ascontiguousarray(img)
    yy = (np.arange(h_px, dtype=np.float32) - (h_px - 1) / 2)[:, None]
    xx = (np.arange(w_px, dtype=np.float32) - (w_px - 1) / 2)[None, :]
    gain = np.ones((h_px, w_px), np.float32)
    if opt.vignetting:
        rho2 = (xx * xx + yy * yy) / np.float32(0.25 * (w_px * w_px + h_px * h_px))
        gain *= 1.0 - np.float32(opt.vignetting) * rho2
    gx, gy = opt.illumination_gradient
    if gx or gy:
        gain *= 1.0 + np.float32(gx) * xx / np.float32(w_px) + np.float32(gy) * yy / np.float32(h_px)
    img *= gain[..., None]
    if not opt.colour:
        img = img @ np.array([0.299, 0.587, 0.114], np.float32)
    v = 255.0 * (TONE_MID + np.float32(opt.contrast) * (img - np.float32(TONE_MID)))
    if opt.noise_sigma > 0:
        var = np.float32(opt.noise_sigma ** 2) * (READ_NOISE_SHARE + (1 - READ_NOISE_SHARE)
                                                  * np.clip(v, 0, 255) / np.float32(128.0))
        v = v + np.sqrt(var) * g.standard_normal(v.shape, dtype=np.float32)
    out = np.clip(np.rint(v), 0, 255).astype(np.uint8)
    jpeg = None
    if opt.jpeg_quality is not None:
        jpeg = _encode(out, ".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(opt.jpeg_quality)])
        dec = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED if not opt.colour
                           else cv2.IMREAD_COLOR)
        out = dec if not opt.colour else cv2.cvtColor(dec, cv2.COLOR_BGR2RGB)
        if out.ndim == 3 and not opt.colour:
            out = out[..., 0]

    # --- truth ------------------------------------------------------------------------
    ideal = np.stack([origin[0] + xy_m[:, 0] * ppm, origin[1] - xy_m[:, 1] * ppm], axis=1) if n \
        else np.zeros((0, 2))
    photo = lens.distort(ideal, shape)
    m_rad, m_tan = lens.magnification(ideal, shape)
    cen = _image_centroids(lens, ideal, r_px_ideal, shape)
    truth = {
        "id": np.arange(n),
        "x_px": photo[:, 0], "y_px": photo[:, 1],
        "r_px": r_px_ideal * np.sqrt(m_rad * m_tan),
        "marker_deg": marker_deg.copy(),
        "size_class": size_class,
        "x_px_ideal": ideal[:, 0], "y_px_ideal": ideal[:, 1], "r_px_ideal": r_px_ideal,
        "x_m": xy_m[:, 0].copy(), "y_m": xy_m[:, 1].copy(), "r_m": r_m.copy(),
        "orientation_deg": np.asarray(orientation_deg, float).copy(),
        "x_px_centroid": cen[:, 0], "y_px_centroid": cen[:, 1],
    }
    corners_m = np.array([[0.0, 0.0], [W, 0.0], [W, plate_y], [0.0, plate_y]])
    corners_ideal = np.stack([origin[0] + corners_m[:, 0] * ppm, origin[1] - corners_m[:, 1] * ppm], 1)
    roi = lens.distort(corners_ideal, shape)
    return RenderResult(image=out, truth=truth, px_per_m=ppm, origin_px=origin, roi_px=roi, lens=lens,
                        options=opt, plate_y_m=plate_y, box_height_m=box_h, box_width_m=W,
                        lower_depth_m=float(lower_depth_m), jpeg_bytes=jpeg, geometry=geometry)


# --- command line -------------------------------------------------------------------------

def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m imaging.render",
                                description="Render a sample specimen photo with truth CSV.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--px-per-cm", type=float, default=60.0)
    p.add_argument("--width-cm", type=float, default=20.0)
    p.add_argument("--height-cm", type=float, default=10.0, help="specimen height")
    p.add_argument("--lower-depth-cm", type=float, default=5.0)
    p.add_argument("--format", choices=("jpg", "png"), default="jpg")
    p.add_argument("--bench", action="store_true", help="print packing and render wall times")
    args = p.parse_args(argv)
    import time

    from imaging.packing import bidisperse_packing

    try:
        rng = np.random.default_rng(args.seed)
        t0 = time.perf_counter()
        pk = bidisperse_packing(width_m=args.width_cm / 100, height_m=args.height_cm / 100, rng=rng)
        t1 = time.perf_counter()
        marker = rng.uniform(0, 360, len(pk.r_m))
        opt = RenderOptions(px_per_cm=args.px_per_cm, jpeg_quality=92 if args.format == "jpg" else None)
        res = render_specimen(pk.xy_m, pk.r_m, marker, box_width_m=args.width_cm / 100,
                              lower_depth_m=args.lower_depth_cm / 100, options=opt, rng=rng,
                              size_class=pk.size_class)
        t2 = time.perf_counter()
    except ImagingError as exc:
        print(f"error: {exc}")
        return 2
    if args.bench:
        print(f"packing: {len(pk.r_m)} rods, fraction {pk.fraction:.4f}, {pk.steps} FIRE steps, {t1 - t0:.2f} s")
        print(f"render: {res.image.shape[1]}x{res.image.shape[0]} px, {t2 - t1:.2f} s")
    out = Path(args.out)
    res.write(out / f"photo.{args.format}")
    res.write_truth(out / "truth.csv")
    meta = res.meta()
    meta.update(seed=args.seed, packing_fraction=float(pk.fraction))
    write_bytes_atomic(out / "meta.json", json.dumps(meta, indent=2).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
