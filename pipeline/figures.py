"""Figures of a rodshear case (Figs. 3-13 of the paper's layout), in one style.

Every panel type is a function that draws on ``ax=`` (a new Axes is made if None) and
returns its artists; the figure builders ``fig03_initial`` ... ``fig13_micro`` compose
them from loaded data (not paths) and return a :class:`matplotlib.figure.Figure`;
:func:`save_figure` writes PNG (and SVG) atomically. :func:`write_figures` is the
file-to-file convenience for the stage runner: it loads what a case folder holds, builds
every figure it can and says what it could not.

Conventions of the figures (one style throughout, :data:`STYLE`):

- positions and displacements in mm, angles in degrees, counter-clockwise positive, in the
  physical frame (x right, y up, origin at the inner bottom-left corner of the box);
- stress ratios are dimensionless, written ``(–)``;
- experiment (photos, apparatus record) in black, analysis in the colours of
  :data:`PALETTE` (colour-blind safe, Okabe & Ito 2008), one colour per friction angle;
- column width :data:`COLUMN_WIDTH_IN`, double column :data:`DOUBLE_WIDTH_IN`, fonts of
  8 pt or more, so a figure printed at its size is legible.

Figures are :class:`matplotlib.figure.Figure` objects made without pyplot, so they render
through Agg (PNG) or the SVG backend whatever backend the session uses, and no global
pyplot state is touched (nothing to close, safe in threads of a sweep).

The "surcharge load" of the paper's Fig. 12 threshold is the total normal load on the
specimen per metre of rod, ``normal_load_N_per_m`` of the shear record (surcharge x box
width + plate weight); strong contacts are those with ``|F| > STRONG_SHARE x`` that load.
Fig. 12 counts the interparticle (disc-disc) contacts whose contact point lies in the
shear zone, a band of ``BAND_DIAMETERS`` mean rod diameters either side of the shear
plane: the paper's "contacts on the shear plane", widened so that a specimen of a few
hundred rods gives enough contacts for a rose diagram (the paper itself notes that its
contacts on the plane were too few to show the trend clearly).
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import matplotlib.colors as mcolors
import numpy as np
from cycler import cycler
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------
# Style and thresholds (one place)
# --------------------------------------------------------------------------------------
#: Width of one journal column, inches (Elsevier/ASCE single column ~ 90 mm).
COLUMN_WIDTH_IN = 3.5
#: Width of a double-column figure, inches (~ 183 mm).
DOUBLE_WIDTH_IN = 7.2
#: Smallest font, points: the usual journal minimum for text in figures at print size.
FONT_PT = 8
#: PNG resolution, dots per inch (journal line-art minimum is 300-600).
PNG_DPI = 300
#: Okabe & Ito colour-blind-safe palette: analysis runs in this order.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9")
#: Colour of experimental data (photos, apparatus record).
EXPERIMENT_COLOUR = "black"
#: Displacement vectors are drawn this many times their length (the paper's Fig. 4: x2).
VECTOR_SCALE = 2.0
#: Share of the surcharge (normal) load above which a contact is "strong" (paper, Fig. 12: 8 %).
STRONG_SHARE = 0.08
#: Half-thickness of the shear zone of Fig. 12 and of the model fields, in mean rod
#: diameters: 2D shear bands are some 5-10 diameters thick (so +-3 d covers the band).
BAND_DIAMETERS = 3.0
#: Bins of the rose diagrams over 0-180 degrees (15 degree bins, as in fabric studies).
ROSE_BINS = 12
#: Thickest force-chain line, points (for the largest force of the A/B/C snapshots).
CHAIN_LW_MAX = 3.0
#: Percentile of |rotation| that sets the symmetric colour limit of rotation maps: the
#: robust maximum, so one mis-tracked rod does not wash out the scale (colour bar extends).
ROTATION_PERCENTILE = 98.0
#: Fewer tracked links than this in a photo's comparison gives a report warning.
FEW_LINKS = 20

MM = 1.0e3  # m -> mm for display

STYLE = {
    "font.family": "DejaVu Sans",
    "mathtext.fontset": "dejavusans",
    "font.size": FONT_PT,
    "axes.titlesize": FONT_PT + 1,
    "axes.labelsize": FONT_PT,
    "xtick.labelsize": FONT_PT,
    "ytick.labelsize": FONT_PT,
    "legend.fontsize": FONT_PT,
    "figure.titlesize": FONT_PT + 1,
    "legend.frameon": False,
    "legend.handlelength": 1.8,
    "axes.linewidth": 0.6,
    "axes.prop_cycle": cycler(color=list(PALETTE)),
    "lines.linewidth": 1.2,
    "lines.markersize": 4,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.minor.visible": False,
    "axes.grid": False,
    "savefig.dpi": PNG_DPI,
    "figure.dpi": 100,
    "svg.fonttype": "none",  # text stays text in the SVG
    # TrueType fonts embedded (subset) in PDF and EPS: journals' checks refuse Type 3 fonts,
    # matplotlib's default
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "image.interpolation": "antialiased",
}

LABELS = {
    "x": "shear displacement x (mm)",
    "y": "vertical displacement y (mm)",
    "ratio_a": r"stress ratio $(\tau/\sigma)_a$ (–)",
    "ratio_t": r"true stress ratio $(\tau/\sigma)_t$ (–)",
    "ratio": r"stress ratio $\tau/\sigma$ (–)",
    "dydx": r"dilatancy rate $\Delta y/\Delta x$ (–)",
    "pos_x": "x (mm)",
    "pos_y": "y (mm)",
    "rotation": "rotation Δθ (°, CCW +)",
    "coordination": "coordination number (–)",
    "sliding": "sliding contacts (%)",
    "mobilised": r"mobilised friction $|F_t|/(\mu F_n)$ (–)",
}


def style():
    """The style as a context manager: ``with style(): ...`` (``matplotlib.rc_context``)."""
    return matplotlib.rc_context(STYLE)


def _styled(func):
    """Build the figure inside the style context."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with style():
            return func(*args, **kwargs)

    return wrapper


def _figure(width_in: float, height_in: float) -> Figure:
    return Figure(figsize=(width_in, height_in), layout="constrained")


def _new_ax(ax, polar: bool = False, size=(COLUMN_WIDTH_IN, 0.75 * COLUMN_WIDTH_IN)):
    if ax is not None:
        return ax
    with style():
        fig = _figure(*size)
        return fig.add_subplot(projection="polar" if polar else None)


def _note(fig_or_ax, text: str):
    """A visible note in a panel (and the figure's list of notes)."""
    ax = fig_or_ax
    fig = ax.figure
    notes = getattr(fig, "_rodshear_notes", [])
    notes.append(text)
    fig._rodshear_notes = notes
    return ax.text(0.5, 0.02, text, transform=ax.transAxes, ha="center", va="bottom", fontsize=FONT_PT,
                   color="0.35", style="italic", wrap=True)


def figure_notes(fig: Figure) -> list[str]:
    """Notes a builder put on the figure (missing inputs and the like)."""
    return list(getattr(fig, "_rodshear_notes", []))


def _fit_height(fig: Figure, ax, ncols: int, extra_in: float, colorbar_in: float = 0.0) -> None:
    """Set the figure height so that equal-aspect map panels fill their width."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    aspect = abs(y1 - y0) / max(abs(x1 - x0), 1e-12)
    w = fig.get_figwidth()
    panel_w = (w - colorbar_in - 0.55 * ncols) / ncols  # ~0.55 in of y labels and ticks per panel
    fig.set_figheight(max(1.2, panel_w * aspect + extra_in))


def _key_room(ax, share: float = 0.10) -> None:
    """Room above the specimen for a scale arrow."""
    y0, y1 = ax.get_ylim()
    ax.set_ylim(y0, y1 + share * (y1 - y0))


def _label_panels(axes, start: str = "a"):
    for k, ax in enumerate(axes):
        ax.text(0.025, 0.965, f"({chr(ord(start) + k)})", transform=ax.transAxes, ha="left", va="top",
                fontsize=FONT_PT + 1, fontweight="bold", zorder=10,
                bbox=dict(boxstyle="square,pad=0.1", facecolor="white", edgecolor="none", alpha=0.8))


# --------------------------------------------------------------------------------------
# Loaded data
# --------------------------------------------------------------------------------------
@dataclass
class BodyShape:
    """Outline of a rigid body in its own frame (to draw it at any snapshot's pose).

    Attributes
    ----------
    name : str
    vertices_m : ndarray of shape (M, 2)
        Outline in the body frame, m.
    closed : bool
    pose : ndarray of shape (3,)
        Pose [x_m, y_m, angle_rad] of the state it was read from.
    """

    name: str
    vertices_m: np.ndarray
    closed: bool
    pose: np.ndarray

    def world(self, pose=None) -> np.ndarray:
        """World vertices, m, at ``pose`` ([x, y, angle]; default the stored pose)."""
        x, y, a = self.pose if pose is None else pose
        c, s = math.cos(a), math.sin(a)
        v = self.vertices_m
        return np.column_stack([x + c * v[:, 0] - s * v[:, 1], y + s * v[:, 0] + c * v[:, 1]])


@dataclass
class Model:
    """The settled model: rods and box.

    Attributes
    ----------
    xy_m : ndarray of shape (N, 2)
        Rod centres, m.
    r_m : ndarray of shape (N,)
        Radii, m.
    size_class : ndarray of shape (N,) of int
    ids : ndarray of shape (N,) of int
        Particle ids of the photo (row ids of ``particles.csv``).
    bodies : list of BodyShape
    apparatus : dict
        Box dimensions, m (``width``, ``lower_depth``, ``gap``, ...).
    photo_xy_m : ndarray of shape (N, 2) or None
        Rod centres in the photo before settling, m.
    report : dict
        ``settle_report.json``.
    """

    xy_m: np.ndarray
    r_m: np.ndarray
    size_class: np.ndarray
    ids: np.ndarray
    bodies: list = field(default_factory=list)
    apparatus: dict = field(default_factory=dict)
    photo_xy_m: np.ndarray | None = None
    report: dict = field(default_factory=dict)

    @property
    def y_plane_m(self) -> float | None:
        a = self.apparatus
        return a["lower_depth"] + 0.5 * a.get("gap", 0.0) if a else None


@dataclass
class ShearRun:
    """One shear test as the figures need it.

    Attributes
    ----------
    record : dict of str -> ndarray
        The time series (``dem.shear.read_timeseries``).
    summary : dict
        ``summary.json``.
    snapshots : dict of str -> dict of ndarray
        Snapshot name (A, B, C, x040, ...) -> its arrays.
    phi_mu_deg : float or None
        Interparticle friction angle, degrees.
    r_m : ndarray of shape (N,) or None
        Rod radii, m.
    bodies : list of BodyShape
    y_plane_m : float or None
        Height of the shear plane, m.
    label : str
    run_info : dict
        ``run.json``.
    """

    record: dict
    summary: dict = field(default_factory=dict)
    snapshots: dict = field(default_factory=dict)
    phi_mu_deg: float | None = None
    r_m: np.ndarray | None = None
    bodies: list = field(default_factory=list)
    y_plane_m: float | None = None
    label: str = ""
    run_info: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.label:
            self.label = f"analysis, $\\phi_\\mu$ = {self.phi_mu_deg:g}°" if self.phi_mu_deg is not None else "analysis"

    @property
    def peak_index(self) -> int:
        """Record index of the apparent-ratio peak (the first record is the unsheared state)."""
        a = self.record["ratio_apparent"]
        return int(np.nanargmax(a[1:]) + 1) if a.size > 1 else 0


def _json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def load_snapshot(path) -> dict:
    """The arrays of one snapshot file (``np.load(allow_pickle=False)``)."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _bodies(state) -> list:
    return [BodyShape(b.name, np.asarray(b.vertices, float), bool(b.closed),
                      np.array([b.position[0], b.position[1], b.angle], float)) for b in state.bodies]


def load_model(settle_dir) -> Model:
    """The settled model of a settle folder (``state.npz``, ``settle_report.json``)."""
    from dem import io as dem_io

    folder = Path(settle_dir)
    loaded = dem_io.read_state_file(folder / "state.npz")
    st = loaded.state
    meta = loaded.metadata
    photo = meta.get("photo_xy_m")
    report = _json(folder / "settle_report.json")
    group = getattr(st.discs, "group", None)
    ids = getattr(st.discs, "ids", None)
    return Model(xy_m=st.discs.xy.copy(), r_m=st.discs.r.copy(),
                 size_class=np.zeros(st.discs.n, int) if group is None else np.asarray(group, int).copy(),
                 ids=np.arange(st.discs.n) if ids is None else np.asarray(ids, int).copy(), bodies=_bodies(st),
                 apparatus=dict(meta.get("apparatus") or report.get("apparatus") or {}),
                 photo_xy_m=np.asarray(photo, float) if photo is not None else None, report=report)


def load_shear_run(folder, model: Model | None = None, label: str | None = None) -> ShearRun:
    """A shear run folder (``timeseries.csv``, ``summary.json``, ``snapshots/``, ``final_state.npz``).

    Parameters
    ----------
    folder : path
    model : Model, optional
        The settled model, for the shear-plane height when the run folder does not give it.
    label : str, optional
        Legend label (default from the friction angle).
    """
    from dem import io as dem_io
    from dem.shear import read_timeseries

    folder = Path(folder)
    rec = read_timeseries(folder / "timeseries.csv")
    snaps = {p.stem: load_snapshot(p) for p in sorted((folder / "snapshots").glob("*.npz"))}
    phi = r = None
    bodies: list = []
    final = folder / "final_state.npz"
    if final.is_file():
        loaded = dem_io.read_state_file(final)
        r = loaded.state.discs.r.copy()
        bodies = _bodies(loaded.state)
        if loaded.law is not None:
            phi = math.degrees(math.atan(loaded.law.disc_disc.mu))
    run = _json(folder / "run.json")
    y_plane = model.y_plane_m if model is not None else None
    if y_plane is None:
        app = (run.get("config") or {}).get("apparatus") or {}
        if "lower_depth_m" in app:
            y_plane = app["lower_depth_m"] + 0.5 * app.get("gap_m", 0.0)
    if r is None and model is not None:
        r = model.r_m
    return ShearRun(record=rec, summary=_json(folder / "summary.json"), snapshots=snaps,
                    phi_mu_deg=None if phi is None else round(phi, 3), r_m=r, bodies=bodies, y_plane_m=y_plane,
                    label=label or "", run_info=run)


def read_csv_columns(path) -> dict:
    """A CSV with a header as a dict of columns (floats where every entry parses, else str);
    empty rows are skipped (:func:`imaging.io.csv_rows`: read as rows of NaN they made
    calibration refuse the record)."""
    from imaging.io import csv_rows

    rows = csv_rows(path)
    if not rows:
        return {}
    head = [h.strip() for h in rows[0]]
    cols = {h: [r[k].strip() if k < len(r) else "" for r in rows[1:]] for k, h in enumerate(head)}
    out = {}
    for h, vals in cols.items():
        try:
            out[h] = np.array([float(v) if v != "" else np.nan for v in vals], dtype=np.float64)
        except ValueError:
            out[h] = np.array(vals, dtype=str)
    return out


def load_compare_table(path) -> dict:
    """``compare/compare_xNNN.csv`` as columns (``region`` as str, the rest float)."""
    t = read_csv_columns(path)
    if "id" in t:
        t["id"] = t["id"].astype(np.int64)
    if "region" in t:
        t["region"] = t["region"].astype(str)
    return t


def load_apparatus_record(path, width_m: float | None = None) -> dict | None:
    """The lab's apparatus record (``x_m, y_m, shear_force_N_per_m``), or None if absent.

    With the box's inner width ``width_m`` [m], displacements of half of it or more are
    refused as a unit slip (a column in cm or mm)."""
    if path is None or not Path(path).is_file():
        return None
    from pipeline.errors import ConfigError

    from imaging.io import semicolon_table

    separator = semicolon_table(path)
    if separator:
        raise ConfigError(separator)
    t = read_csv_columns(path)
    need = ("x_m", "y_m", "shear_force_N_per_m")
    missing = [c for c in need if c not in t]
    if missing:
        raise ConfigError(f"{path} lacks column(s) {', '.join(missing)}; expected x_m, y_m, shear_force_N_per_m")
    text = [c for c in need if t[c].dtype.kind != "f"]
    if text:
        raise ConfigError(f"{path}: column {text[0]} has entries that are not numbers; give metres and N/m as plain "
                          "numbers")
    if width_m is not None:
        for c in ("x_m", "y_m"):
            big = np.nanmax(np.abs(t[c])) if np.isfinite(t[c]).any() else 0.0
            if big >= 0.5 * width_m:
                raise ConfigError(f"{path}: column {c} reaches {big:.4g} m, half the box's {width_m * 100:.3g} cm "
                                  "width or more: give displacements in metres (is the column in cm or mm?)")
    return t


#: the range of peak stress ratios (shear force / normal load) a direct shear test of rods
#: gives; an apparatus record outside it is warned about as a unit slip in its force
RECORD_RATIO_RANGE = (0.05, 3.0)


def record_ratio_note(record: dict | None, surcharge_Pa: float, width_m: float) -> str | None:
    """A warning where the record's peak shear force is implausible against the surcharge's
    normal load (``surcharge_Pa`` on the box's ``width_m``, N per metre of rod length): a
    force in N or kgf instead of N/m. None where it is plausible, or cannot be judged."""
    load = float(surcharge_Pa) * float(width_m)
    if record is None or not load > 0:
        return None
    force = np.asarray(record["shear_force_N_per_m"], float)
    if not np.isfinite(force).any():
        return None
    peak = float(np.nanmax(np.abs(force))) / load
    lo, hi = RECORD_RATIO_RANGE
    if lo <= peak <= hi:
        return None
    return (f"apparatus.csv: the peak shear force is {peak:.3g} times the normal load ({load:.4g} N/m from "
            "test.surcharge_Pa and apparatus.width_m), outside the usual 0.05-3: shear_force_N_per_m is per metre "
            "of rod length (a force in N divided by the rods' length in m; kgf times 9.81)")


def photo_extent_m(particles: dict, image_shape) -> tuple[float, float, float, float] | None:
    """Extent (left, right, bottom, top) of a photo in the physical frame, m.

    Fitted by least squares to the detected rods' pixel and physical positions
    (``x_m = a x_px + b``, ``y_m = c y_px + d``), so the photo and the model share axes.
    Lens distortion leaves this map approximate (a few px at the corners).
    """
    need = ("x_px", "y_px", "x_m", "y_m")
    if particles is None or any(k not in particles for k in need) or len(particles["x_px"]) < 3:
        return None
    ax_, bx = np.polyfit(particles["x_px"], particles["x_m"], 1)
    ay, by = np.polyfit(particles["y_px"], particles["y_m"], 1)
    h, w = image_shape[:2]
    return (bx + ax_ * -0.5, bx + ax_ * (w - 0.5), by + ay * (h - 0.5), by + ay * -0.5)


# --------------------------------------------------------------------------------------
# Small numerical helpers (tested)
# --------------------------------------------------------------------------------------
def fit_line(x, y) -> tuple[float, float]:
    """Least-squares straight line ``y = slope x + intercept`` over the finite pairs.

    Returns
    -------
    slope, intercept : float
        NaN if fewer than two finite pairs or no spread in x.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(x[ok]) == 0:
        return math.nan, math.nan
    slope, intercept = np.polyfit(x[ok], y[ok], 1)
    return float(slope), float(intercept)


def contact_angles(normals) -> np.ndarray:
    """Contact-normal directions folded into [0, pi), rad (a normal and its opposite are one)."""
    n = np.asarray(normals, float).reshape(-1, 2)
    return np.mod(np.arctan2(n[:, 1], n[:, 0]), np.pi)


def rose_histogram(normals, bins: int = ROSE_BINS) -> tuple[np.ndarray, np.ndarray]:
    """Histogram of contact-normal directions over 0-180 degrees.

    Parameters
    ----------
    normals : ndarray of shape (C, 2)
    bins : int

    Returns
    -------
    edges_rad : ndarray of shape (bins + 1,)
        Bin edges over [0, pi], rad.
    counts : ndarray of shape (bins,) of int
        Contacts per bin; they sum to C.
    """
    edges = np.linspace(0.0, np.pi, bins + 1)
    ang = contact_angles(normals)
    k = np.minimum((ang / np.pi * bins).astype(np.int64), bins - 1)
    return edges, np.bincount(k, minlength=bins).astype(np.int64)


def up_to_peak(record: dict, ratio: str = "ratio_apparent") -> np.ndarray:
    """Indices of the records from the first sheared one up to the apparent-ratio peak."""
    a = np.asarray(record["ratio_apparent"], float)
    if a.size < 2:
        return np.arange(0)
    k = int(np.nanargmax(a[1:]) + 1)
    return np.arange(1, k + 1)


def shear_zone_contacts(snap: dict, y_plane_m: float, band_m: float, strong_N_per_m: float | None = None) -> np.ndarray:
    """Indices of the interparticle contacts of a snapshot inside the shear zone.

    Parameters
    ----------
    snap : dict of ndarray
        Snapshot arrays (``contact_kind``, ``contact_point``, ``contact_force``).
    y_plane_m : float
        Height of the shear plane, m.
    band_m : float
        Half-thickness of the zone, m.
    strong_N_per_m : float, optional
        Keep only contacts with |F| above this, N/m.
    """
    kind = np.asarray(snap["contact_kind"])
    pt = np.asarray(snap["contact_point"], float).reshape(-1, 2)
    keep = (kind == 0) & (np.abs(pt[:, 1] - y_plane_m) <= band_m)
    if strong_N_per_m is not None:
        f = np.hypot(*np.asarray(snap["contact_force"], float).reshape(-1, 2).T)
        keep &= f > strong_N_per_m
    return np.flatnonzero(keep)


def robust_symmetric_limit(*arrays, percentile: float = ROTATION_PERCENTILE) -> float:
    """Symmetric colour limit: the given percentile of |values| over all arrays (>0)."""
    vals = np.concatenate([np.abs(np.asarray(a, float)).ravel() for a in arrays]) if arrays else np.zeros(0)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return 1.0
    lim = float(np.percentile(vals, percentile))
    return lim if lim > 0 else max(float(vals.max()), 1.0)


def _num(v: float, digits: int = 3) -> str:
    """A number with a true minus sign (U+2212), as typeset text has."""
    return f"{v:.{digits}f}".replace("-", "−")


def _nice(value: float) -> float:
    """1, 2 or 5 times a power of ten, not above value (for scale arrows and keys)."""
    if not value > 0:
        return 1.0
    p = 10 ** math.floor(math.log10(value))
    for m in (5, 2, 1):
        if m * p <= value:
            return m * p
    return p


# --------------------------------------------------------------------------------------
# Panel functions: each takes ax=, returns its artists
# --------------------------------------------------------------------------------------
def _specimen_axes(ax, title: str | None = None):
    ax.set_aspect("equal")
    ax.set_xlabel(LABELS["pos_x"])
    ax.set_ylabel(LABELS["pos_y"])
    if title:
        ax.set_title(title)


def plot_rods(xy_m, r_m, *, ax=None, values=None, cmap=None, norm=None, facecolor="0.85", edgecolor="0.45",
              linewidth=0.3, zorder=1):
    """Rods as circles (physical frame, drawn in mm).

    Parameters
    ----------
    xy_m : ndarray of shape (N, 2)
        Centres, m.
    r_m : ndarray of shape (N,)
        Radii, m.
    values : ndarray of shape (N,), optional
        Colour each rod by value (with ``cmap`` and ``norm``; NaN drawn in the map's
        "bad" colour).

    Returns
    -------
    matplotlib.collections.EllipseCollection
    """
    ax = _new_ax(ax)
    xy = np.asarray(xy_m, float).reshape(-1, 2) * MM
    d = 2 * np.broadcast_to(np.asarray(r_m, float), (len(xy),)) * MM
    coll = EllipseCollection(d, d, np.zeros(len(xy)), units="xy", offsets=xy, offset_transform=ax.transData,
                             edgecolors=edgecolor, linewidths=linewidth, zorder=zorder)
    if values is not None:
        coll.set_array(np.ma.masked_invalid(np.asarray(values, float)))
        coll.set_cmap(cmap)
        coll.set_norm(norm)
    else:
        coll.set_facecolor(facecolor)
    ax.add_collection(coll)
    if len(xy):
        rmax = d.max() / 2
        ax.update_datalim(np.vstack([xy.min(0) - rmax, xy.max(0) + rmax]))
        ax.autoscale_view()
    return coll


#: Fill of the box walls and of the loading plate.
WALL_FILL, PLATE_FILL = "0.86", "0.70"


def plot_bodies(bodies, *, ax=None, poses=None, color="0.25", linewidth=0.6, alpha=1.0):
    """The box halves and plate (list of :class:`BodyShape`) as filled outlines, in mm.

    ``poses`` maps body index -> [x, y, angle] (e.g. a snapshot's ``body{k}_pose``).
    Closed outlines are filled (walls light grey, the plate darker); open ones are lines.

    Returns
    -------
    list of artists
    """
    from matplotlib.patches import Polygon

    ax = _new_ax(ax)
    out = []
    for k, b in enumerate(bodies):
        v = b.world(None if poses is None or k not in poses else poses[k]) * MM
        if b.closed:
            patch = Polygon(v, closed=True, facecolor=PLATE_FILL if b.name == "plate" else WALL_FILL,
                            edgecolor=color, linewidth=linewidth, joinstyle="miter", zorder=0.5, alpha=alpha)
            ax.add_patch(patch)
            out.append(patch)
        else:
            (ln,) = ax.plot(v[:, 0], v[:, 1], color=color, lw=linewidth, solid_joinstyle="miter", zorder=3)
            out.append(ln)
        ax.update_datalim(v)
    ax.autoscale_view()
    return out


def bodies_extent_m(bodies) -> tuple[float, float, float, float] | None:
    """(left, right, bottom, top) of the bodies' outlines, m."""
    if not bodies:
        return None
    v = np.vstack([b.world() for b in bodies])
    return float(v[:, 0].min()), float(v[:, 0].max()), float(v[:, 1].min()), float(v[:, 1].max())


def plot_box(width_m: float, top_m: float, *, ax=None, y_plane_m: float | None = None, shift_m: float = 0.0):
    """The inner outline of the box (and the shear plane, dashed) when no bodies are known."""
    ax = _new_ax(ax)
    w, t = width_m * MM, top_m * MM
    arts = ax.plot([0, 0, w, w], [t, 0, 0, t], color="0.2", lw=0.8, zorder=3)
    if y_plane_m is not None:
        yp = y_plane_m * MM
        arts += ax.plot([min(0, shift_m * MM), w + max(0, shift_m * MM)], [yp, yp], color="0.3", lw=0.6, ls="--",
                        zorder=3)
    return arts


def plot_photo(image, *, ax=None, extent_m=None):
    """The specimen photo; in the physical frame (mm) when ``extent_m`` is known, else in pixels."""
    ax = _new_ax(ax)
    img = np.asarray(image)
    kw = dict(cmap="gray") if img.ndim == 2 else {}
    if extent_m is not None:
        im = ax.imshow(img, extent=[e * MM for e in extent_m], origin="upper", **kw)
        ax.set_xlabel(LABELS["pos_x"])
        ax.set_ylabel(LABELS["pos_y"])
    else:
        im = ax.imshow(img, origin="upper", **kw)
        ax.set_xlabel("image x (px)")
        ax.set_ylabel("image y (px)")
    return im


def plot_displacement(xy_m, r_m, dxy_m, *, ax=None, scale: float = VECTOR_SCALE, key_m: float | None = None,
                      color=EXPERIMENT_COLOUR, key_label: bool = True):
    """Rods at their initial positions with displacement arrows drawn ``scale`` times.

    Parameters
    ----------
    xy_m : ndarray of shape (N, 2)
        Initial centres, m.
    r_m : ndarray of shape (N,)
    dxy_m : ndarray of shape (N, 2)
        Displacements, m (NaN rows: rod not tracked, drawn hollow without an arrow).
    scale : float
        Drawing magnification of the vectors (the same in every panel to be compared).
    key_m : float, optional
        Length of the scale arrow, m (default: a round number near the median length).

    Returns
    -------
    dict with ``rods`` (EllipseCollection), ``arrows`` (Quiver), ``key`` (QuiverKey or None)
    """
    ax = _new_ax(ax)
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    d = np.asarray(dxy_m, float).reshape(-1, 2)
    ok = np.all(np.isfinite(d), axis=1)
    rods = plot_rods(xy[ok], np.asarray(r_m, float)[ok], ax=ax, facecolor="0.9", edgecolor="0.55")
    lost = None
    if (~ok).any():
        lost = plot_rods(xy[~ok], np.asarray(r_m, float)[~ok], ax=ax, facecolor="none", edgecolor="0.6")
        lost.set_linestyle((0, (2, 2)))
    q = ax.quiver(xy[ok, 0] * MM, xy[ok, 1] * MM, d[ok, 0] * MM, d[ok, 1] * MM, angles="xy", scale_units="xy",
                  scale=1.0 / scale, color=color, width=0.0028, headwidth=3.2, headlength=3.6, headaxislength=3.2,
                  minlength=0.3, zorder=4)
    key = None
    if key_label:
        if key_m is None:
            lengths = np.hypot(*d[ok].T) if ok.any() else np.array([1e-3])
            key_m = _nice(float(np.percentile(lengths, 90)) if lengths.size else 1e-3)
        _specimen_axes(ax)
        ax.autoscale_view()
        _key_room(ax)
        # the arrow of the key is drawn to the same scale as the field
        key = ax.quiverkey(q, 0.93, 0.955, key_m * MM, f"{key_m * MM:g} mm (drawn ×{scale:g})", labelpos="W",
                           coordinates="axes", fontproperties={"size": FONT_PT}, color=color, labelsep=0.05)
    _specimen_axes(ax)
    return {"rods": rods, "lost": lost, "arrows": q, "key": key}


def rotation_norm(vmax_deg: float) -> mcolors.Normalize:
    """Symmetric colour normalisation [-vmax, vmax] degrees."""
    return mcolors.Normalize(vmin=-vmax_deg, vmax=vmax_deg)


def rotation_cmap():
    """RdBu_r (NaN in light grey)."""
    return matplotlib.colormaps["RdBu_r"].with_extremes(bad="0.92")


def plot_rotation(xy_m, r_m, dtheta_deg, *, ax=None, vmax_deg: float | None = None):
    """Rods filled by rotation, degrees CCW positive, on a symmetric diverging scale.

    Returns
    -------
    EllipseCollection (pass it to ``fig.colorbar``)
    """
    ax = _new_ax(ax)
    vals = np.asarray(dtheta_deg, float)
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(r_m, float), vals.shape)
    vmax = robust_symmetric_limit(vals) if vmax_deg is None else float(vmax_deg)
    ok = np.isfinite(vals)
    coll = plot_rods(xy[ok], r[ok], ax=ax, values=vals[ok], cmap=rotation_cmap(), norm=rotation_norm(vmax),
                     edgecolor="0.4", linewidth=0.25)
    if (~ok).any():  # not read: hollow and dotted, as in the displacement maps
        lost = plot_rods(xy[~ok], r[~ok], ax=ax, facecolor="none", edgecolor="0.5")
        lost.set_linestyle((0, (2, 2)))
    _specimen_axes(ax)
    return coll


def plot_series(x_m, values, *, ax=None, x_scale: float = MM, y_scale: float = 1.0, **kw):
    """A record against shear displacement (x in mm); returns the Line2D."""
    ax = _new_ax(ax)
    x = np.asarray(x_m, float) * x_scale
    (ln,) = ax.plot(x, np.asarray(values, float) * y_scale, **kw)
    return ln


def mark_points(x_m, values, names, *, ax=None, color="k", below: bool = False):
    """Points A, B, C ... on a curve: a marker and its letter (above it, or ``below``)."""
    ax = _new_ax(ax)
    arts = []
    for x, v, n in zip(x_m, values, names):
        if not np.isfinite(v):
            continue
        arts += ax.plot([x * MM], [v], "o", ms=4.5, mfc="white", mec=color, mew=1.0, zorder=5)
        arts.append(ax.annotate(n, (x * MM, v), xytext=(0, -6 if below else 6), textcoords="offset points",
                                ha="center", va="top" if below else "bottom", fontsize=FONT_PT + 1,
                                fontweight="bold", color=color, zorder=6))
    return arts


def plot_ratio_vs_dydx(dydx, ratio, *, ax=None, color=None, label: str = "", marker="o", fit: bool = True):
    """Stress ratio against dilatancy rate with its least-squares straight line.

    Returns
    -------
    dict with ``points`` (Line2D), ``line`` (Line2D or None), ``slope``, ``intercept``
    """
    ax = _new_ax(ax)
    x = np.asarray(dydx, float)
    y = np.asarray(ratio, float)
    (pts,) = ax.plot(x, y, ls="none", marker=marker, ms=3.2, mfc="none", mew=0.8, color=color, alpha=0.9)
    slope, icpt = fit_line(x, y) if fit else (math.nan, math.nan)
    line = None
    if np.isfinite(slope):
        ok = np.isfinite(x) & np.isfinite(y)
        xs = np.array([x[ok].min(), x[ok].max()])
        (line,) = ax.plot(xs, icpt + slope * xs, color=pts.get_color(), lw=1.2,
                          label=f"{label}: slope {_num(slope)}, intercept {_num(icpt)} (n = {int(ok.sum())})")
    else:
        pts.set_label(f"{label} (too few points to fit)")
    ax.set_xlabel(LABELS["dydx"])
    return {"points": pts, "line": line, "slope": slope, "intercept": icpt}


def plot_force_chains(snap: dict, *, ax=None, y_plane_m: float, band_m: float, f_ref_N_per_m: float,
                      strong_N_per_m: float | None = None, r_m=None, lw_max: float = CHAIN_LW_MAX, x_lim_m=None):
    """Force chains in the shear zone: centre-to-centre segments, width proportional to |F|.

    Parameters
    ----------
    snap : dict of ndarray
        Snapshot arrays.
    y_plane_m, band_m : float
        Shear plane height and zone half-thickness, m.
    f_ref_N_per_m : float
        Force drawn at ``lw_max`` points (share it between panels to compare them).
    strong_N_per_m : float, optional
        Contacts above this are drawn dark (the strong network), the others grey.
    r_m : ndarray of shape (N,), optional
        Radii, to draw the rods of the zone underneath.

    Returns
    -------
    dict with ``weak`` and ``strong`` LineCollections and ``rods``
    """
    ax = _new_ax(ax)
    xy = np.asarray(snap["xy_m"], float)
    idx = shear_zone_contacts(snap, y_plane_m, band_m)
    i = np.asarray(snap["contact_i"])[idx]
    j = np.asarray(snap["contact_j"])[idx]
    f = np.hypot(*np.asarray(snap["contact_force"], float).reshape(-1, 2)[idx].T)
    seg = np.stack([xy[i], xy[j]], axis=1) * MM
    lw = lw_max * f / max(f_ref_N_per_m, 1e-300)
    strong = f > strong_N_per_m if strong_N_per_m is not None else np.zeros(f.size, bool)
    rods = None
    if r_m is not None:
        near = np.abs(xy[:, 1] - y_plane_m) <= band_m + np.asarray(r_m) * 2
        rods = plot_rods(xy[near], np.asarray(r_m)[near], ax=ax, facecolor="0.95", edgecolor="0.75",
                         linewidth=0.25)
    weak_c = LineCollection(seg[~strong], linewidths=lw[~strong], colors="0.55", capstyle="round", zorder=3)
    strong_c = LineCollection(seg[strong], linewidths=lw[strong], colors="#B2182B", capstyle="round", zorder=4)
    ax.add_collection(weak_c)
    ax.add_collection(strong_c)
    yp = y_plane_m * MM
    ax.axhline(yp, color="0.2", lw=0.6, ls="--", zorder=2)
    ax.set_aspect("equal")
    if x_lim_m is not None:
        ax.set_xlim(x_lim_m[0] * MM, x_lim_m[1] * MM)
    ax.set_ylim((y_plane_m - band_m) * MM, (y_plane_m + band_m) * MM)
    ax.set_xlabel(LABELS["pos_x"])
    ax.set_ylabel(LABELS["pos_y"])
    return {"weak": weak_c, "strong": strong_c, "rods": rods}


def plot_rose(normals, *, ax=None, bins: int = ROSE_BINS, color="#0072B2", r_max: float | None = None,
              title: str | None = None):
    """Rose diagram of contact normals on polar axes (0-180 degrees, mirrored to 180-360).

    Returns
    -------
    dict with ``bars`` (BarContainer of both halves), ``counts`` (per 0-180 bin),
    ``edges_rad``
    """
    ax = _new_ax(ax, polar=True, size=(0.5 * COLUMN_WIDTH_IN, 0.5 * COLUMN_WIDTH_IN))
    edges, counts = rose_histogram(normals, bins)
    width = np.diff(edges)
    centres = edges[:-1] + 0.5 * width
    th = np.concatenate([centres, centres + np.pi])
    bars = ax.bar(th, np.concatenate([counts, counts]), width=np.concatenate([width, width]), bottom=0.0,
                  color=color, alpha=0.75, edgecolor="white", linewidth=0.4)
    ax.set_theta_zero_location("E")
    ax.set_theta_direction(1)  # CCW positive, as in the physical frame
    ax.set_thetagrids([0, 45, 90, 135, 180, 225, 270, 315], ["0°", "45°", "90°", "135°", "", "", "", ""])
    top = max(1.0, float(counts.max()) if r_max is None else float(r_max))
    ax.set_ylim(0, top)
    step = max(1, int(_nice(top / 2)))
    ticks = np.arange(step, 0.9 * top + 1e-9, step)  # none at the rim, where the angle labels are
    ax.set_rgrids(ticks if ticks.size else [top / 2], labels=[f"{t:g}" for t in ticks] if ticks.size else [""],
                  angle=112.5, fontsize=FONT_PT, color="0.35")
    ax.tick_params(axis="x", pad=1)
    ax.grid(lw=0.4, color="0.8")
    if title:
        ax.set_title(title, pad=9)
    return {"bars": bars, "counts": counts, "edges_rad": edges}


# --------------------------------------------------------------------------------------
# Figure builders (loaded data -> Figure)
# --------------------------------------------------------------------------------------
def _runs_list(runs) -> list:
    if runs is None:
        return []
    if isinstance(runs, ShearRun):
        return [runs]
    return [r for r in runs if r is not None]


def _colour(k: int) -> str:
    return PALETTE[k % len(PALETTE)]


def size_classes(r_m, size_class=None) -> np.ndarray:
    """Size class per rod: the given classes, or (if they are all one) distinct radii (1 % apart)."""
    r = np.asarray(r_m, float)
    if size_class is not None and np.unique(size_class).size > 1:
        return np.asarray(size_class, int)
    if r.size == 0:
        return np.zeros(0, int)
    levels = np.unique(np.round(np.log(r) / 0.01))
    return np.searchsorted(levels, np.round(np.log(r) / 0.01)).astype(int)


#: Fill colours of the size classes in the model panels (light to dark blue).
CLASS_FILLS = ("#C6DBEF", "#6BAED6", "#2171B5", "#08306B")


@_styled
def fig03_initial(photo, model: Model, *, particles: dict | None = None, extent_m=None) -> Figure:
    """Fig. 3: the photo before shearing beside the settled model.

    Parameters
    ----------
    photo : ndarray (H, W[, 3]) or None
        The photo before shearing.
    model : Model
        The settled model.
    particles : dict, optional
        ``particles.csv`` columns, to put the photo in the physical frame.
    extent_m : tuple, optional
        Photo extent (left, right, bottom, top), m, instead of the fit to ``particles``.
    """
    fig = _figure(DOUBLE_WIDTH_IN, 0.40 * DOUBLE_WIDTH_IN)
    ax1, ax2 = fig.subplots(1, 2)
    ext = None
    if photo is not None:
        ext = extent_m if extent_m is not None else photo_extent_m(particles, np.shape(photo))
        plot_photo(photo, ax=ax1, extent_m=ext)
        ax1.set_title("(a) photo before shearing", loc="left")
    else:
        ax1.set_axis_off()
        _note(ax1, "no photo given")
    if model.bodies:
        plot_bodies(model.bodies, ax=ax2)
    elif model.apparatus:
        plot_box(model.apparatus["width"], float(np.max(model.xy_m[:, 1] + model.r_m)), ax=ax2,
                 y_plane_m=model.y_plane_m)
    cls = size_classes(model.r_m, model.size_class)
    handles = []
    for c in np.unique(cls):
        sel = cls == c
        d_mm = 2 * np.median(model.r_m[sel]) * MM
        fill = CLASS_FILLS[int(c) % len(CLASS_FILLS)]
        plot_rods(model.xy_m[sel], model.r_m[sel], ax=ax2, facecolor=fill, edgecolor="0.3")
        handles.append(Line2D([], [], marker="o", ms=6, mfc=fill, mec="0.3", ls="none",
                              label=f"D = {d_mm:.1f} mm, n = {int(sel.sum())}"))
    if model.y_plane_m is not None:
        ax2.axhline(model.y_plane_m * MM, color="0.3", lw=0.6, ls="--", zorder=3)
    _specimen_axes(ax2)
    mv = model.report.get("movement", {})
    ax2.set_title("(b) settled model", loc="left")
    if mv:
        handles.append(Line2D([], [], ls="none", label=f"settling movement: mean {mv.get('mean_mm', math.nan):.2f} mm, "
                              f"95% {mv.get('p95_mm', math.nan):.2f} mm, max {mv.get('max_mm', math.nan):.2f} mm"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=FONT_PT, handletextpad=0.2,
               columnspacing=1.2)
    # one physical window for both panels: the box (and the photo where it covers it)
    box = bodies_extent_m(model.bodies)
    if box is None:
        xy, r = model.xy_m, model.r_m
        box = (float((xy[:, 0] - r).min()), float((xy[:, 0] + r).max()), float((xy[:, 1] - r).min()),
               float((xy[:, 1] + r).max()))
    left, right, bottom, top = box
    if ext is not None:
        left, right = max(left, min(ext[:2])), min(right, max(ext[:2]))
        bottom, top = max(bottom, min(ext[2:])), min(top, max(ext[2:]))
    for ax in ((ax1, ax2) if ext is not None else (ax2,)):
        ax.set_xlim(left * MM, right * MM)
        ax.set_ylim(bottom * MM, top * MM)
    return fig


def _compare_geometry(table: dict, r_m):
    xy = np.column_stack([table["x_m"], table["y_m"]])
    if r_m is None:
        r = np.full(len(xy), 0.5 * _typical_spacing(xy))
    else:
        r = np.array(r_m, float)
        bad = ~np.isfinite(r)
        if bad.any():  # rods the model does not know: drawn at the typical size
            r[bad] = np.nanmedian(r) if (~bad).any() else 0.5 * _typical_spacing(xy)
    return xy, r


def _empty_table(fig: Figure, table: dict) -> bool:
    if len(table.get("x_m", ())) == 0:
        ax = fig.add_subplot()
        ax.set_axis_off()
        _note(ax, "the comparison table has no rods")
        return True
    return False


def _typical_spacing(xy: np.ndarray) -> float:
    if len(xy) < 2:
        return 1e-3
    from scipy.spatial import cKDTree

    d, _ = cKDTree(xy).query(xy, k=2)
    return float(np.median(d[:, 1]))


def radii_for_ids(ids, model_ids, model_r_m) -> np.ndarray:
    """Radii of the rods ``ids`` from the model's id -> radius table (NaN if unknown)."""
    lut = {int(i): float(r) for i, r in zip(model_ids, model_r_m)}
    return np.array([lut.get(int(i), math.nan) for i in ids], float)


def _decorate_box(ax, apparatus: dict | None, xy_m, r_m, shift_m: float = 0.0):
    if apparatus:
        top = float(np.nanmax(np.asarray(xy_m)[:, 1] + r_m)) if len(xy_m) else apparatus["lower_depth"]
        plot_box(apparatus["width"], top, ax=ax, y_plane_m=apparatus["lower_depth"] + 0.5 * apparatus.get("gap", 0.0),
                 shift_m=shift_m)


@_styled
def fig04_displacement(table: dict, *, r_m=None, x_m: float | None = None, scale: float = VECTOR_SCALE,
                       apparatus: dict | None = None) -> Figure:
    """Fig. 4: displacement vectors, experiment beside analysis, one later photo.

    Parameters
    ----------
    table : dict
        A ``compare_xNNN.csv`` (columns ``x_m, y_m, dx_exp_m, dy_exp_m, dx_sim_m, dy_sim_m``).
    r_m : ndarray of shape (N,), optional
        Radii of the table's rods, m (:func:`radii_for_ids`).
    x_m : float, optional
        Shear displacement of the photo, m (title).
    scale : float
        Vector magnification (the same in both panels).
    apparatus : dict, optional
        Box dimensions, m, to draw the box and the shear plane.
    """
    fig = _figure(DOUBLE_WIDTH_IN, 0.40 * DOUBLE_WIDTH_IN)
    if _empty_table(fig, table):
        return fig
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    xy, r = _compare_geometry(table, r_m)
    exp = np.column_stack([table["dx_exp_m"], table["dy_exp_m"]])
    sim = np.column_stack([table["dx_sim_m"], table["dy_sim_m"]])
    both = np.concatenate([np.hypot(*exp.T), np.hypot(*sim.T)])
    both = both[np.isfinite(both)]
    key = _nice(float(np.percentile(both, 90))) if both.size else 1e-3
    n_exp = int(np.all(np.isfinite(exp), axis=1).sum())
    lost = f" (dotted: {len(xy) - n_exp} untracked)" if n_exp < len(xy) else ""
    for ax, d, name, col in ((axes[0], exp, f"(a) experiment{lost}", EXPERIMENT_COLOUR),
                             (axes[1], sim, "(b) analysis (DEM)", PALETTE[0])):
        _set_window(ax, xy, r, np.vstack([xy + scale * exp, xy + scale * sim]))
        plot_displacement(xy, r, d, ax=ax, scale=scale, key_m=key, color=col)
        _decorate_box(ax, apparatus, xy, r)
        ax.set_title(name, loc="left")
    axes[1].set_ylabel("")
    _fit_height(fig, axes[0], 2, 0.95 if x_m is not None else 0.75)
    if x_m is not None:
        fig.suptitle(f"Displacement at x = {x_m * MM:.1f} mm (vectors ×{scale:g})")
    if n_exp == 0:
        _note(axes[0], "no rod tracked in this photo")
    return fig


@_styled
def fig05_rotation(table: dict, *, r_m=None, x_m: float | None = None, apparatus: dict | None = None,
                   vmax_deg: float | None = None) -> Figure:
    """Fig. 5: rod rotations, experiment beside analysis, on one shared symmetric colour scale."""
    fig = _figure(DOUBLE_WIDTH_IN, 0.40 * DOUBLE_WIDTH_IN)
    if _empty_table(fig, table):
        return fig
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    xy, r = _compare_geometry(table, r_m)
    exp = np.asarray(table["dtheta_exp_deg"], float)
    sim = np.asarray(table["dtheta_sim_deg"], float)
    vmax = robust_symmetric_limit(exp, sim) if vmax_deg is None else float(vmax_deg)
    colls = []
    n_exp = int(np.isfinite(exp).sum())
    lost = f" (dotted: {len(xy) - n_exp} not read)" if n_exp < len(xy) else ""
    for ax, v, name in ((axes[0], exp, f"(a) experiment{lost}"), (axes[1], sim, "(b) analysis (DEM)")):
        _set_window(ax, xy, r)
        colls.append(plot_rotation(xy, r, v, ax=ax, vmax_deg=vmax))
        _decorate_box(ax, apparatus, xy, r)
        ax.set_title(name, loc="left")
    axes[1].set_ylabel("")
    over = np.nanmax(np.abs(np.concatenate([exp, sim]))) > vmax if np.isfinite(np.concatenate([exp, sim])).any() else False
    cb = fig.colorbar(colls[0], ax=list(axes), shrink=0.85, pad=0.01, aspect=25, extend="both" if over else "neither")
    cb.set_label(LABELS["rotation"])
    _fit_height(fig, axes[0], 2, 1.15 if x_m is not None else 0.95, colorbar_in=0.7)
    if x_m is not None:
        fig.suptitle(f"Rotation at x = {x_m * MM:.1f} mm")
    if n_exp == 0:
        _note(axes[0], "no rotation read from this photo")
    return fig


def _apparatus_ratio(record: dict | None, normal_load: float | None):
    if record is None or normal_load is None or not normal_load > 0:
        return None
    return np.asarray(record["shear_force_N_per_m"], float) / normal_load


def _normal_load(runs) -> float | None:
    for run in runs:
        n = run.record.get("normal_load_N_per_m")
        if n is not None and np.isfinite(n).any():
            return float(np.nanmedian(n))
    return None


@_styled
def fig06_ratio_dilatancy(runs, apparatus_record: dict | None = None, *, normal_load_N_per_m: float | None = None) -> Figure:
    """Fig. 6: (τ/σ)_a and y against x, apparatus record and analysis.

    Parameters
    ----------
    runs : ShearRun or list of ShearRun
    apparatus_record : dict, optional
        ``apparatus.csv`` columns (x_m, y_m, shear_force_N_per_m).
    normal_load_N_per_m : float, optional
        Normal load for the record's ratio (default: the runs' normal load).
    """
    runs = _runs_list(runs)
    fig = _figure(COLUMN_WIDTH_IN, 1.15 * COLUMN_WIDTH_IN)
    ax1, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=[1.3, 1])
    load = normal_load_N_per_m if normal_load_N_per_m is not None else _normal_load(runs)
    ratio_exp = _apparatus_ratio(apparatus_record, load)
    if ratio_exp is not None:
        x = apparatus_record["x_m"]
        plot_series(x, ratio_exp, ax=ax1, color=EXPERIMENT_COLOUR, lw=1.0, label="experiment (apparatus)")
        plot_series(x, apparatus_record["y_m"], ax=ax2, y_scale=MM, color=EXPERIMENT_COLOUR, lw=1.0)
    for k, run in enumerate(runs):
        rec = run.record
        plot_series(rec["x_m"], rec["ratio_apparent"], ax=ax1, color=_colour(k), label=run.label)
        plot_series(rec["x_m"], rec["y_m"], ax=ax2, y_scale=MM, color=_colour(k))
    ax1.set_ylabel(LABELS["ratio_a"])
    ax2.set_ylabel(LABELS["y"])
    ax2.set_xlabel(LABELS["x"])
    ax2.axhline(0, color="0.6", lw=0.5, zorder=0)
    ax1.set_ylim(bottom=0)
    ax1.set_xlim(left=0)
    if ax1.get_legend_handles_labels()[0]:
        ax1.legend(loc="best")
    if apparatus_record is None:
        _note(ax1, "no apparatus record: analysis only")
    elif ratio_exp is None:
        _note(ax1, "normal load unknown: apparatus ratio not drawn")
    if not runs:
        _note(ax2, "no analysis run")
    _label_panels([ax1, ax2])
    return fig


def _abc(run: ShearRun):
    """(x_m, true ratio, name) of the A/B/C snapshots of a run."""
    rec = run.record
    out = []
    for name in ("A", "B", "C"):
        s = run.snapshots.get(name)
        if s is None:
            continue
        k = int(s["record_index"]) if "record_index" in s else int(np.argmin(np.abs(rec["x_m"] - float(s["x_m"]))))
        v = rec["ratio_true"][k]
        if not np.isfinite(v) and "ratio_true_instant" in rec:
            v = rec["ratio_true_instant"][k]
        out.append((float(rec["x_m"][k]), float(v), name))
    return out


@_styled
def fig07_true_ratio(runs) -> Figure:
    """Fig. 7: the true ratio on the shear plane against x, with the snapshots A, B, C marked."""
    runs = _runs_list(runs)
    fig = _figure(COLUMN_WIDTH_IN, 0.78 * COLUMN_WIDTH_IN)
    ax = fig.subplots()
    for k, run in enumerate(runs):
        rec = run.record
        plot_series(rec["x_m"], rec["ratio_true"], ax=ax, color=_colour(k), label=run.label)
        pts = _abc(run)
        if pts:
            xs, vs, names = zip(*pts)
            mark_points(xs, vs, names, ax=ax, color=_colour(k), below=k % 2 == 1)
    ax.set_xlabel(LABELS["x"])
    ax.set_ylabel(LABELS["ratio_t"])
    ax.set_xlim(left=0)
    ax.axhline(0, color="0.6", lw=0.5, zorder=0)
    ax.margins(y=0.12)
    if runs:
        ax.legend(loc="best", title="A initial, B peak of $(\\tau/\\sigma)_a$, C end", title_fontsize=FONT_PT)
    else:
        _note(ax, "no analysis run")
    return fig


def _dydx_ratio_plot(runs, ratio_key: str, ylabel: str, apparatus_record=None, normal_load=None) -> Figure:
    fig = _figure(COLUMN_WIDTH_IN, 0.9 * COLUMN_WIDTH_IN)
    ax = fig.subplots()
    fits = []
    if apparatus_record is not None:
        from dem.shear import dilatancy_rate

        load = normal_load if normal_load is not None else _normal_load(runs)
        ratio = _apparatus_ratio(apparatus_record, load)
        if ratio is not None:
            x = np.asarray(apparatus_record["x_m"], float)
            rate = dilatancy_rate(x, np.asarray(apparatus_record["y_m"], float))
            kp = int(np.nanargmax(ratio)) if ratio.size else 0
            sel = np.arange(0, kp + 1)
            sel = sel[x[sel] > 0]
            res = plot_ratio_vs_dydx(rate[sel], ratio[sel], ax=ax, color=EXPERIMENT_COLOUR, label="experiment",
                                     marker="s")
            fits.append(("experiment", res["slope"], res["intercept"]))
    for k, run in enumerate(runs):
        sel = up_to_peak(run.record)
        res = plot_ratio_vs_dydx(run.record["dilatancy_rate"][sel], run.record[ratio_key][sel], ax=ax,
                                 color=_colour(k), label=run.label)
        fits.append((run.label, res["slope"], res["intercept"]))
    ax.set_ylabel(ylabel)
    ax.axvline(0, color="0.6", lw=0.5, zorder=0)
    if fits:
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=1, fontsize=FONT_PT,
                   handlelength=1.5)
    ax.set_title("up to the peak of $(\\tau/\\sigma)_a$; lines: least squares", fontsize=FONT_PT, loc="left")
    fig._rodshear_fits = fits
    return fig


def figure_fits(fig: Figure) -> list:
    """(label, slope, intercept) of the straight lines fitted in a figure (fig08, fig09)."""
    return list(getattr(fig, "_rodshear_fits", []))


@_styled
def fig08_ratio_vs_dydx(runs, apparatus_record: dict | None = None, *, normal_load_N_per_m: float | None = None) -> Figure:
    """Fig. 8: (τ/σ)_a against Δy/Δx up to the peak, experiment and analysis, fitted lines."""
    runs = _runs_list(runs)
    fig = _dydx_ratio_plot(runs, "ratio_apparent", LABELS["ratio_a"], apparatus_record, normal_load_N_per_m)
    ax = fig.axes[0]
    if apparatus_record is None:
        _note(ax, "no apparatus record: analysis only")
    if not runs and apparatus_record is None:
        _note(ax, "nothing to plot")
    return fig


@_styled
def fig09_true_ratio_vs_dydx(runs) -> Figure:
    """Fig. 9: (τ/σ)_t against Δy/Δx up to the peak (analysis), fitted lines."""
    runs = _runs_list(runs)
    fig = _dydx_ratio_plot(runs, "ratio_true", LABELS["ratio_t"])
    if not runs:
        _note(fig.axes[0], "no analysis run")
    return fig


@_styled
def fig10_friction_effect(runs) -> Figure:
    """Fig. 10: effect of the interparticle friction angle (e.g. 8° vs 16°) on ratio and dilatancy."""
    runs = sorted(_runs_list(runs), key=lambda r: -(r.phi_mu_deg or 0.0))
    fig = _figure(DOUBLE_WIDTH_IN, 0.36 * DOUBLE_WIDTH_IN)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    for k, run in enumerate(runs):
        rec = run.record
        col = _colour(k)
        plot_series(rec["x_m"], rec["ratio_apparent"], ax=ax1, color=col, label=run.label)
        plot_series(rec["x_m"], rec["ratio_true"], ax=ax2, color=col, label=run.label)
        plot_series(rec["x_m"], rec["y_m"], ax=ax3, y_scale=MM, color=col, label=run.label)
    for ax, lab in ((ax1, LABELS["ratio_a"]), (ax2, LABELS["ratio_t"]), (ax3, LABELS["y"])):
        ax.set_xlabel(LABELS["x"])
        ax.set_ylabel(lab)
        ax.set_xlim(left=0)
    ax3.axhline(0, color="0.6", lw=0.5, zorder=0)
    _share_ylim(ax1, ax2)
    if runs:
        ax1.legend(loc="lower right")
    phis = {r.phi_mu_deg for r in runs}
    if len(phis) < 2:
        _note(ax2, "one friction angle only: no comparison" if runs else "no analysis run")
    _label_panels([ax1, ax2, ax3])
    return fig


def _share_ylim(*axes):
    lo = min(a.get_ylim()[0] for a in axes)
    hi = max(a.get_ylim()[1] for a in axes)
    for a in axes:
        a.set_ylim(lo, hi)


@_styled
def fig11_corrected_vs_true(runs) -> Figure:
    """Fig. 11: the box-friction-corrected apparent ratio against the true ratio."""
    runs = _runs_list(runs)
    fig = _figure(DOUBLE_WIDTH_IN, 0.40 * DOUBLE_WIDTH_IN)
    ax1, ax2 = fig.subplots(1, 2, width_ratios=[1.5, 1])
    lim = [np.inf, -np.inf]
    for k, run in enumerate(runs):
        rec = run.record
        col = _colour(k)
        plot_series(rec["x_m"], rec["ratio_corrected"], ax=ax1, color=col)
        plot_series(rec["x_m"], rec["ratio_true"], ax=ax1, color=col, ls=":", lw=1.4)
        sel = np.arange(1, rec["x_m"].size)
        c, t = rec["ratio_corrected"][sel], rec["ratio_true"][sel]
        ok = np.isfinite(c) & np.isfinite(t)
        rms = float(np.sqrt(np.mean((c[ok] - t[ok]) ** 2))) if ok.any() else math.nan
        ax2.plot(t, c, ls="none", marker="o", ms=2.8, mfc="none", mew=0.7, color=col,
                 label=f"RMS(corrected − true) = {rms:.3f}")
        if ok.any():
            lim = [min(lim[0], c[ok].min(), t[ok].min()), max(lim[1], c[ok].max(), t[ok].max())]
    ax1.set_xlabel(LABELS["x"])
    ax1.set_ylabel(LABELS["ratio"])
    ax1.set_xlim(left=0)
    if np.isfinite(lim).all():
        pad = 0.05 * (lim[1] - lim[0] or 1.0)
        lo, hi = lim[0] - pad, lim[1] + pad
        ax2.plot([lo, hi], [lo, hi], color="0.4", lw=0.7, ls="--", zorder=0)
        ax2.annotate("1:1", (hi, hi), xytext=(-3, -3), textcoords="offset points", ha="right", va="top",
                     fontsize=FONT_PT, color="0.4")
        ax2.set_xlim(lo, hi)
        ax2.set_ylim(lo, hi)
    ax2.set_aspect("equal", adjustable="box")
    ax2.set_xlabel(LABELS["ratio_t"])
    ax2.set_ylabel(r"corrected $(\tau/\sigma)_a$ (–)")
    if runs:
        handles = [Line2D([], [], color=_colour(k), label=run.label) for k, run in enumerate(runs)]
        handles += [Line2D([], [], color="0.3", label="corrected $(\\tau/\\sigma)_a$, eq. (1)/(2)"),
                    Line2D([], [], color="0.3", ls=":", lw=1.4, label="true $(\\tau/\\sigma)_t$")]
        fig.legend(handles=handles, loc="outside lower center", ncol=min(4, len(handles)), fontsize=FONT_PT)
        ax2.legend(loc="best", fontsize=FONT_PT, handletextpad=0.2, borderaxespad=0.3)
    else:
        _note(ax1, "no analysis run")
    _label_panels([ax1, ax2])
    return fig


@_styled
def fig12_fabric(run: ShearRun, *, band_diameters: float = BAND_DIAMETERS, strong_share: float = STRONG_SHARE,
                 bins: int = ROSE_BINS, names=("A", "B", "C")) -> Figure:
    """Fig. 12: force chains in the shear zone and contact-normal roses at A, B, C.

    (a) Force chains of the snapshots, one panel each (line width ∝ |F|, contacts above
    ``strong_share`` x normal load dark red). (b) Rose diagrams, one column per snapshot
    as in the paper: upper row all interparticle contacts of the zone, lower row those
    with |F| > ``strong_share`` x normal load; the radial scale is shared along a row.
    """
    snaps = [(n, run.snapshots[n]) for n in names if n in run.snapshots]
    if not snaps or run.y_plane_m is None:
        fig = _figure(DOUBLE_WIDTH_IN, 2.0)
        ax = fig.add_subplot()
        ax.set_axis_off()
        _note(ax, "no A/B/C snapshots" if not snaps else "shear-plane height unknown: no fabric figure")
        return fig
    r = run.r_m
    d_mean = 2 * float(np.mean(r)) if r is not None else 2 * 0.5 * _typical_spacing(snaps[0][1]["xy_m"])
    band = band_diameters * d_mean
    load = _normal_load([run]) or 1.0
    strong = strong_share * load
    sel_all = [shear_zone_contacts(s, run.y_plane_m, band) for _, s in snaps]
    sel_strong = [shear_zone_contacts(s, run.y_plane_m, band, strong) for _, s in snaps]
    f_all = [np.hypot(*np.asarray(s["contact_force"], float).reshape(-1, 2)[i].T) for (_, s), i in zip(snaps, sel_all)]
    f_ref = max([float(f.max()) for f in f_all if f.size] + [strong])
    rmax_all = max([rose_histogram(s["contact_normal"][i], bins)[1].max() for (_, s), i in zip(snaps, sel_all)] + [1])
    rmax_st = max([rose_histogram(s["contact_normal"][i], bins)[1].max() for (_, s), i in zip(snaps, sel_strong)] + [1])
    xs = np.concatenate([s["xy_m"][:, 0] for _, s in snaps])
    x_lim = (float(xs.min() - d_mean), float(xs.max() + d_mean))
    # heights: chain panels as tall as their aspect asks (within limits), roses ~1.6 in
    aspect = 2 * band / (x_lim[1] - x_lim[0])
    h_chain = min(max((DOUBLE_WIDTH_IN - 0.7) * aspect, 0.55), 1.25) + 0.32  # page height <= ~9 in
    n = len(snaps)
    h_top = n * h_chain + 0.75
    h_rose = 1.85
    fig = _figure(DOUBLE_WIDTH_IN, h_top + 2 * h_rose + 0.45)
    top, bottom = fig.subfigures(2, 1, height_ratios=[h_top, 2 * h_rose + 0.45])
    chain_axes = top.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    rose_axes = bottom.subplots(2, n, squeeze=False, subplot_kw={"projection": "polar"})
    counts = {}
    for col, ((name, s), ia, ist) in enumerate(zip(snaps, sel_all, sel_strong)):
        ax = chain_axes[col]
        plot_force_chains(s, ax=ax, y_plane_m=run.y_plane_m, band_m=band, f_ref_N_per_m=f_ref, strong_N_per_m=strong,
                          r_m=r, x_lim_m=x_lim)
        x_here = float(s["x_m"]) * MM if "x_m" in s else math.nan
        ax.set_title(f"{name}: x = {x_here:.2f} mm", loc="left")
        if col < n - 1:
            ax.set_xlabel("")
        ra = plot_rose(s["contact_normal"][ia], ax=rose_axes[0, col], bins=bins, color=PALETTE[0], r_max=rmax_all,
                       title=f"{name}: all contacts, n = {ia.size}")
        rs = plot_rose(s["contact_normal"][ist], ax=rose_axes[1, col], bins=bins, color="#B2182B", r_max=rmax_st,
                       title=f"{name}: |F| > {strong_share * 100:g}% load, n = {ist.size}")
        counts[name] = {"all": ra["counts"], "strong": rs["counts"]}
    key = [Line2D([], [], color="0.55", lw=CHAIN_LW_MAX * strong / f_ref),
           Line2D([], [], color="#B2182B", lw=CHAIN_LW_MAX * 0.5 * (1 + strong / f_ref)),
           Line2D([], [], color="#B2182B", lw=CHAIN_LW_MAX)]
    top.legend(key, [f"|F| ≤ {strong:.0f} N/m = {strong_share * 100:g}% of the normal load {load:.0f} N/m",
                     "stronger contacts", f"{f_ref:.0f} N/m (largest); width ∝ |F|"],
               loc="outside lower center", ncol=3, fontsize=FONT_PT, handlelength=2.2)
    top.suptitle(f"(a) Force chains: interparticle contacts within ±{band * MM:.1f} mm ({band_diameters:g} mean "
                 "diameters) of the shear plane (dashed)", fontsize=FONT_PT + 1, x=0.01, ha="left")
    bottom.suptitle(f"(b) Contact-normal roses of the same contacts: contacts per {180 / bins:g}° bin, "
                    "angle CCW from +x", fontsize=FONT_PT + 1, x=0.01, ha="left")
    fig._rodshear_roses = counts
    return fig


def figure_roses(fig: Figure) -> dict:
    """Rose counts drawn by :func:`fig12_fabric`: name -> {"all": counts, "strong": counts}."""
    return dict(getattr(fig, "_rodshear_roses", {}))


@_styled
def fig13_micro(run: ShearRun, *, initial: str = "A", final: str = "C", scale: float = VECTOR_SCALE) -> Figure:
    """Fig. 13: micro-scale records against x and the model's displacement and rotation fields.

    Top: coordination number, share of sliding contacts and mobilised friction, for all
    interparticle contacts (solid) and those across the shear plane (dashed). Bottom:
    displacement (vectors x ``scale``) and rotation of every rod between the snapshots
    ``initial`` and ``final``.
    """
    rec = run.record
    fig = _figure(DOUBLE_WIDTH_IN, 0.62 * DOUBLE_WIDTH_IN)
    gs = fig.add_gridspec(2, 6, height_ratios=[1, 1])
    top = [fig.add_subplot(gs[0, 2 * k:2 * k + 2]) for k in range(3)]
    spec = (("coordination", "coordination_plane", 1.0, LABELS["coordination"]),
            ("sliding_fraction", "sliding_fraction_plane", 100.0, LABELS["sliding"]),
            ("mobilised_friction", "mobilised_friction_plane", 1.0, LABELS["mobilised"]))
    for ax, (a, b, mult, lab) in zip(top, spec):
        if a in rec:
            plot_series(rec["x_m"], rec[a], ax=ax, y_scale=mult, color=PALETTE[0], label="all contacts")
        if b in rec:
            plot_series(rec["x_m"], rec[b], ax=ax, y_scale=mult, color=PALETTE[1], ls="--", label="across the plane")
        ax.set_xlabel(LABELS["x"])
        ax.set_ylabel(lab)
        ax.set_xlim(left=0)
    top[0].legend(loc="best", fontsize=FONT_PT)
    ax_d = fig.add_subplot(gs[1, 0:3])
    ax_r = fig.add_subplot(gs[1, 3:6], sharex=ax_d, sharey=ax_d)
    s0, s1 = run.snapshots.get(initial), run.snapshots.get(final)
    if s0 is None or s1 is None or run.r_m is None:
        for ax in (ax_d, ax_r):
            ax.set_axis_off()
        _note(ax_d, f"snapshots {initial}/{final} or radii missing: no fields")
        _label_panels(top + [ax_d, ax_r])
        return fig
    xy0 = s0["xy_m"]
    dxy = s1["xy_m"] - xy0
    dth = np.degrees(s1["theta_rad"] - s0["theta_rad"])
    x_final = float(s1["x_m"]) * MM
    poses0 = {k: s0[f"body{k}_pose"] for k in range(len(run.bodies)) if f"body{k}_pose" in s0}
    window = list(_specimen_window(xy0, run.r_m, run.bodies, poses0))
    tips = xy0 + scale * dxy
    margin = 0.01 * (window[1] - window[0])
    window[0], window[1] = min(window[0], tips[:, 0].min() - margin), max(window[1], tips[:, 0].max() + margin)
    for ax in (ax_d, ax_r):
        if run.bodies:
            plot_bodies(run.bodies, ax=ax, poses=poses0, linewidth=0.6)
        if run.y_plane_m is not None:
            ax.axhline(run.y_plane_m * MM, color="0.3", lw=0.6, ls="--", zorder=3)
        ax.set_xlim(window[0] * MM, window[1] * MM)
        ax.set_ylim(window[2] * MM, window[3] * MM)
    plot_displacement(xy0, run.r_m, dxy, ax=ax_d, scale=scale, color=PALETTE[0])
    coll = plot_rotation(xy0, run.r_m, dth, ax=ax_r)
    for ax in (ax_d, ax_r):
        ax.set_xlim(window[0] * MM, window[1] * MM)
    ax_d.set_ylim(window[2] * MM, window[3] * MM)
    _key_room(ax_d)
    ax_r.set_ylim(*ax_d.get_ylim())
    ax_d.set_title(f"(d) model displacement, x = 0 → {x_final:.2f} mm", loc="left")
    ax_r.set_title(f"(e) model rotation, x = 0 → {x_final:.2f} mm", loc="left")
    ax_r.set_ylabel("")
    vmax = coll.norm.vmax
    cax = ax_r.inset_axes([1.03, 0.0, 0.04, 1.0])
    cb = fig.colorbar(coll, cax=cax, extend="both" if np.nanmax(np.abs(dth)) > vmax else "neither")
    cb.set_label(LABELS["rotation"])
    _label_panels(top)
    return fig


def _set_window(ax, xy_m, r_m, tips_m=None) -> None:
    """Fix the axes limits to the rods and the arrow tips ``tips_m`` (N, 2), m, if given."""
    ok = np.isfinite(np.asarray(r_m, float))
    left, right, bottom, top = _specimen_window(np.asarray(xy_m)[ok], np.asarray(r_m)[ok], None)
    if tips_m is not None:
        t = np.asarray(tips_m, float).reshape(-1, 2)
        t = t[np.all(np.isfinite(t), axis=1)]
        if t.size:
            m = 0.01 * (right - left)
            left, right = min(left, t[:, 0].min() - m), max(right, t[:, 0].max() + m)
            bottom, top = min(bottom, t[:, 1].min() - m), max(top, t[:, 1].max() + m)
    ax.set_xlim(left * MM, right * MM)
    ax.set_ylim(bottom * MM, top * MM)


def _specimen_window(xy_m, r_m, bodies, poses=None, pad: float = 0.04):
    """(left, right, bottom, top) around the rods and the plate, m, with a margin of ``pad`` x width."""
    xy = np.asarray(xy_m, float)
    r = np.asarray(r_m, float)
    left, right = float((xy[:, 0] - r).min()), float((xy[:, 0] + r).max())
    bottom, top = float((xy[:, 1] - r).min()), float((xy[:, 1] + r).max())
    for k, b in enumerate(bodies or []):
        if b.name == "plate":
            v = b.world(None if poses is None or k not in poses else poses[k])
            top = max(top, float(v[:, 1].max()))
    m = pad * (right - left)
    return left - m, right + m, bottom - m, top + m


# --------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------
def save_figure(fig: Figure, path_without_suffix, vector: bool = False, dpi: int = PNG_DPI,
                formats: tuple[str, ...] | None = None) -> list[Path]:
    """Write ``PATH.png`` (and ``PATH.svg`` and ``PATH.pdf`` with ``vector``) atomically.

    ``formats`` (e.g. ``("png", "pdf")``) replaces the PNG/SVG choice. Metadata are fixed
    (no dates), so the same figure gives the same bytes.

    Returns
    -------
    list of Path
        The files written (PNG first).
    """
    base = Path(path_without_suffix)
    base.parent.mkdir(parents=True, exist_ok=True)
    out = []
    from pipeline.stages import atomic_write

    if formats is None:
        formats = ("png", "svg", "pdf") if vector else ("png",)
    for fmt in formats:
        final = base.with_name(base.name + f".{fmt}")

        def write(tmp, fmt=fmt):
            with style():
                fig.savefig(tmp, format=fmt, dpi=dpi, facecolor="white", metadata=_metadata(fmt))

        atomic_write(final, write)
        out.append(final)
    return out


def _metadata(fmt: str) -> dict:
    # fixed metadata so repeated runs give identical files (no creation date)
    if fmt == "svg":
        return {"Date": None, "Creator": "rodshear"}
    if fmt == "pdf":
        return {"CreationDate": None, "Creator": "rodshear"}
    return {"Software": "rodshear (matplotlib)"}


CAPTIONS = {
    "fig03_initial": "Initial arrangement: (a) the photo before shearing, (b) the settled model.",
    "fig04_displacement": "Absolute displacement of every rod, (a) read from the photos, (b) from the analysis; "
                          "vectors drawn ×{scale:g}.",
    "fig05_rotation": "Rotation of every rod, (a) read from the photos, (b) from the analysis; "
                      "red counter-clockwise, blue clockwise, one symmetric scale for both panels.",
    "fig06_ratio_dilatancy": "(a) Apparent stress ratio and (b) vertical displacement against shear displacement, "
                             "apparatus record (black) and analysis.",
    "fig07_true_ratio": "True stress ratio on the shear plane against shear displacement; "
                        "A initial, B peak, C end of the test.",
    "fig08_ratio_vs_dydx": "Apparent stress ratio against dilatancy rate up to the peak, "
                           "with least-squares straight lines (intercept, slope in the legend).",
    "fig09_true_ratio_vs_dydx": "True stress ratio against dilatancy rate up to the peak, "
                                "with least-squares straight lines.",
    "fig10_friction_effect": "Effect of the interparticle friction angle on (a) the apparent and (b) the true "
                             "stress ratio and (c) dilatancy.",
    "fig11_corrected_vs_true": "Apparent ratio corrected for box friction (eq. 1/2, solid) against the true "
                               "ratio (dotted); (b) one against the other.",
    "fig12_fabric": "(a) Force chains in the shear zone at A (initial), B (peak) and C (end): line width ∝ |F|, "
                    "red above 8% of the normal load; (b) contact-normal rose diagrams, upper row all contacts, "
                    "lower row contacts above 8% of the normal load.",
    "fig13_micro": "Coordination number, sliding contacts and mobilised friction against shear displacement; "
                   "model displacement and rotation fields at the end of the test.",
}


def caption_for(stem: str, scale: float = VECTOR_SCALE) -> str:
    """Caption of a figure file stem (``fig04_displacement_x040`` -> the fig04 caption + photo)."""
    for key, text in CAPTIONS.items():
        if stem == key or stem.startswith(key + "_"):
            text = text.format(scale=scale)
            rest = stem[len(key) + 1:]
            if rest.startswith("x") and rest[1:].isdigit():
                text += f" Photo at x = {int(rest[1:]) / 10:g} mm."
            return text
    return stem


@dataclass
class FigureSet:
    """What :func:`write_figures` wrote.

    Attributes
    ----------
    files : dict of str -> list of Path
        Figure stem -> files written (PNG, SVG).
    notes : list of str
        Figures skipped or drawn without an input, one line each.
    fits : dict
        Stem -> [(label, slope, intercept)] of fig08 / fig09.
    """

    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    fits: dict = field(default_factory=dict)


def write_figures(out_dir, *, settle_dir=None, shear_dirs=(), photo=None, particles_csv=None, compare_dir=None,
                  apparatus_csv=None, vector: bool = False, scale: float = VECTOR_SCALE, dpi: int = PNG_DPI) -> FigureSet:
    """Build every figure the inputs allow and write them to ``out_dir/figures``.

    Parameters
    ----------
    out_dir : path
        Case output folder (figures go to ``out_dir/figures``).
    settle_dir : path, optional
        Settle folder (``state.npz``, ``settle_report.json``).
    shear_dirs : sequence of path
        Shear run folders (one per friction angle); the first is the main run (fig07, 12, 13).
    photo : path or ndarray, optional
        The photo before shearing.
    particles_csv : path, optional
        ``particles.csv`` of the photo (to put it in the physical frame and to find radii).
    compare_dir : path, optional
        Folder of ``compare_xNNN.csv``.
    apparatus_csv : path, optional
        The lab's apparatus record.
    vector : bool
        Also write SVG.
    scale : float
        Vector magnification of the displacement maps.
    dpi : int
        PNG resolution.
    """
    out = Path(out_dir) / "figures"
    fs = FigureSet()
    model = load_model(settle_dir) if settle_dir is not None and (Path(settle_dir) / "state.npz").is_file() else None
    if settle_dir is not None and model is None:
        fs.notes.append(f"no settled state in {settle_dir}: fig03 and radii skipped")
    runs = []
    for d in shear_dirs:
        if (Path(d) / "timeseries.csv").is_file():
            runs.append(load_shear_run(d, model))
        else:
            fs.notes.append(f"no timeseries.csv in {d}: run left out of the figures")
    app_rec = load_apparatus_record(apparatus_csv)
    particles = read_csv_columns(particles_csv) if particles_csv and Path(particles_csv).is_file() else None
    image = photo
    if isinstance(photo, (str, os.PathLike)):
        from imaging.io import read_image

        image = read_image(photo) if Path(photo).is_file() else None

    def emit(stem, fig):
        fs.files[stem] = save_figure(fig, out / stem, vector=vector, dpi=dpi)
        fs.notes.extend(f"{stem}: {n}" for n in figure_notes(fig))
        if figure_fits(fig):
            fs.fits[stem] = figure_fits(fig)

    if model is not None:
        emit("fig03_initial", fig03_initial(image, model, particles=particles))
    app = model.apparatus if model is not None else None
    if compare_dir is not None and Path(compare_dir).is_dir():
        tables = sorted(Path(compare_dir).glob("compare_x*.csv"))
        if not tables:
            fs.notes.append(f"no compare_x*.csv in {compare_dir}: fig04/fig05 skipped")
        for path in tables:
            tag = path.stem.replace("compare_", "")
            t = load_compare_table(path)
            r = radii_for_ids(t["id"], model.ids, model.r_m) if model is not None else None
            x_m = int(tag[1:]) * 1e-4 if tag[1:].isdigit() else None
            emit(f"fig04_displacement_{tag}", fig04_displacement(t, r_m=r, x_m=x_m, scale=scale, apparatus=app))
            emit(f"fig05_rotation_{tag}", fig05_rotation(t, r_m=r, x_m=x_m, apparatus=app))
    else:
        fs.notes.append("no comparison tables: fig04/fig05 skipped")
    if runs or app_rec is not None:
        emit("fig06_ratio_dilatancy", fig06_ratio_dilatancy(runs, app_rec))
        emit("fig08_ratio_vs_dydx", fig08_ratio_vs_dydx(runs, app_rec))
    if runs:
        emit("fig07_true_ratio", fig07_true_ratio(runs))
        emit("fig09_true_ratio_vs_dydx", fig09_true_ratio_vs_dydx(runs))
        emit("fig10_friction_effect", fig10_friction_effect(runs))
        emit("fig11_corrected_vs_true", fig11_corrected_vs_true(runs))
        emit("fig12_fabric", fig12_fabric(runs[0]))
        emit("fig13_micro", fig13_micro(runs[0], scale=scale))
    else:
        fs.notes.append("no shear run: fig07 and fig09-fig13 skipped")
    return fs
