"""The case report: one self-contained HTML page (opens offline).

Figures are embedded as base64 PNG data URIs, the CSS is inline and nothing is fetched
from elsewhere, so ``report.html`` can be mailed or archived on its own. The page holds
a summary table (rods per class, detection quality, settling movement, peak and residual
ratios, energy balance), the per-photo comparison metrics, the figures with captions
that name their files, warnings, provenance (versions, git revision, seed, configuration)
and timings.

:func:`write_report` takes the sections as data; :func:`write_case_report` reads them
from the stage folders of a case (detect, settle, shear, compare) and calls it.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import logging
import math
import os
from pathlib import Path

import numpy as np

from dem import io as dem_io
from pipeline import figures as figs

log = logging.getLogger(__name__)

#: Energy-balance residual (share of the external work) above which the report warns:
#: the paper chose its time step so that the energy terms balance; 1 % is the usual bound.
ENERGY_WARN = 0.01
#: Detection quality below which a rod counts as poorly fitted (quality is in [0, 1]).
LOW_QUALITY = 0.5

_CSS = """
body{font-family:"DejaVu Sans",Helvetica,Arial,sans-serif;margin:2em auto;max-width:62em;color:#222;
line-height:1.4;padding:0 1em}
h1{font-size:1.5em;border-bottom:2px solid #0072B2;padding-bottom:.2em}
h2{font-size:1.2em;margin-top:1.8em;color:#0b3d63}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#eef3f8}
td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.section td{background:#f6f6f6;font-weight:bold}
figure{margin:1.2em 0;page-break-inside:avoid}
figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:.92em;margin-top:.3em}
figcaption code{font-weight:bold}
.warn{background:#fff4e5;border-left:4px solid #D55E00;padding:.5em 1em}
.ok{background:#eef8f0;border-left:4px solid #009E73;padding:.5em 1em}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.85em;max-height:30em}
.small{font-size:.85em;color:#555}
"""


# --------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------
def _fmt(value, digits: int = 3) -> str:
    """A number (or anything) as short text; NaN/None as an en dash."""
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return "–"
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
            return f"{v:.{digits}g}"
        return f"{v:.{digits}f}".rstrip("0").rstrip(".") if "." in f"{v:.{digits}f}" else f"{v:.{digits}f}"
    return str(value)


def _mm(value) -> str:
    """Two decimals (lengths in mm, shares)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "–"
    return f"{v:.2f}" if math.isfinite(v) else "–"


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _table(header, rows, numeric_cols=()) -> str:
    out = ["<table>", "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr>"]
    for row in rows:
        if isinstance(row, dict) and row.get("section"):
            out.append(f'<tr class="section"><td colspan="{len(header)}">{_e(row["section"])}</td></tr>')
            continue
        cells = []
        for k, v in enumerate(row):
            cls = ' class="num"' if k in numeric_cols else ""
            cells.append(f"<td{cls}>{_e(v)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def embed_png(path) -> str:
    """A PNG file as a ``data:image/png;base64,...`` URI."""
    data = Path(path).read_bytes()
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        from pipeline.errors import ConfigError

        raise ConfigError(f"{path} is not a PNG file; the report embeds PNG figures only")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


# --------------------------------------------------------------------------------------
# Sections from stage outputs
# --------------------------------------------------------------------------------------
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _sci(value: float, digits: int = 3) -> str:
    """``value`` as a × 10ⁿ with ``digits`` significant digits (9.00 × 10⁹)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value)) or value == 0:
        return _fmt(value)
    exp = int(math.floor(math.log10(abs(value))))
    mant = round(value / 10.0**exp, digits - 1)
    if abs(mant) >= 10.0:
        mant, exp = mant / 10.0, exp + 1
    return f"{mant:.{digits - 1}f} × 10{str(exp).translate(_SUPERSCRIPT)}"


def constant_rows(law, preset: str | None = None, density: float | None = None) -> list:
    """Rows (quantity, value) of a contact law, per contact type, in SI per metre of rod: what
    a paper's methods section lists for the model."""
    rows = []
    if preset:
        rows.append(("contact constants", str(preset)))
    if density is not None:
        rows.append(("rod density", f"{density:g} kg/m³"))
    for name, p in (("rod–rod", law.disc_disc), ("rod–box", law.disc_box), ("rod–plate", law.disc_plate)):
        rows.append((f"{name}: k_n / k_s / η_n / η_s / φ",
                     f"{_sci(p.kn)} Pa / {_sci(p.ks)} Pa / {_sci(p.eta_n)} Pa·s / {_sci(p.eta_s)} Pa·s / "
                     f"{math.degrees(math.atan(p.mu)):.1f}°"))
    return rows


def summary_rows(*, detection: dict | None = None, particles: dict | None = None, settle: dict | None = None,
                 runs=None, metrics=None, constants: dict | None = None) -> list:
    """Rows (quantity, value) of the summary table, with section rows ``{"section": name}``.

    Parameters
    ----------
    detection : dict, optional
        The detection summary (``particles.summary.json``).
    particles : dict, optional
        ``particles.csv`` columns (for the quality distribution).
    settle : dict, optional
        ``settle_report.json``.
    runs : list of (label, summary dict), optional
        Shear summaries (``summary.json``), one per friction angle.
    metrics : list of dict, optional
        ``metrics.csv`` rows; summarised per photo over the regions (n-weighted).
    constants : dict, optional
        Label of a shear test -> its :func:`constant_rows`, shown in its section.
    """
    rows: list = []
    if detection or particles:
        rows.append({"section": "Detection"})
        d = detection or {}
        if "n_rods" in d:
            rows.append(("rods detected", _fmt(d["n_rods"])))
        for k, (n, dia) in enumerate(zip(d.get("count_per_class", []), d.get("class_diameters_cm", []))):
            rows.append((f"class {k}: diameter {dia * 10:.2f} mm", f"{n} rods"))
        if d.get("mass_ratio"):
            rows.append(("mass ratio of the classes", " : ".join(f"{m:.3f}" for m in d["mass_ratio"])))
        if "px_per_cm" in d:
            src = f" ({d['scale_source']})" if d.get("scale_source") else ""
            rows.append(("image scale", f"{d['px_per_cm']:.2f} px/cm{src}"))
        if d.get("lens"):
            from imaging.detect import lens_text

            rows.append(("lens distortion", lens_text(d["lens"])))
        if "n_markers" in d:
            rows.append(("markers read", f"{d['n_markers']} of {d.get('n_rods', '?')}"))
        g = d.get("neighbour_gaps") or {}
        if g:
            rows.append(("fitted neighbours overlapping", f"{g.get('n_overlap', '?')} of {g.get('n_pairs', '?')} pairs, "
                         f"max {_fmt(g.get('max_overlap_m', math.nan) * 1e3)} mm"))
            rows.append(("rms gap between fitted neighbours", f"{_fmt(g.get('rms_gap_m', math.nan) * 1e3)} mm"))
        if particles is not None and "quality" in particles:
            q = np.asarray(particles["quality"], float)
            q = q[np.isfinite(q)]
            if q.size:
                rows.append(("detection quality (0-1): median / min",
                             f"{_fmt(float(np.median(q)))} / {_fmt(float(q.min()))}"))
                rows.append((f"rods with quality < {LOW_QUALITY:g}", _fmt(int((q < LOW_QUALITY).sum()))))
    if settle:
        rows.append({"section": "Settling"})
        mv = settle.get("movement") or {}
        if mv:
            rows.append(("settling movement: mean / 95 % / max",
                         " / ".join(_mm(mv.get(k)) for k in ("mean_mm", "p95_mm", "max_mm")) + " mm"))
            rows.append(("settling movement in radii: mean / max",
                         " / ".join(_mm(mv.get(k)) for k in ("mean_radii", "max_radii"))))
        for key, label in (("converged", "equilibrium reached"), ("packing_fraction", "packing fraction"),
                           ("coordination_mechanical", "mechanical coordination number"), ("rattlers", "rattlers")):
            if key in settle:
                rows.append((label, _fmt(settle[key])))
        ro = settle.get("remaining_overlaps") or {}
        if ro:
            rows.append(("digitisation overlaps kept as reference (no force)",
                         f"{ro.get('count', '?')}, max {_fmt(ro.get('max_m', math.nan) * 1e3)} mm"))
    for label, s in runs or []:
        rows.append({"section": f"Shear test, {label}"})
        rows += (constants or {}).get(label, [])
        spec = (("peak (τ/σ)a", "peak_ratio_apparent", 1.0, ""), ("at x", "x_peak_m", 1e3, " mm"),
                ("peak (τ/σ)t", "peak_ratio_true", 1.0, ""), ("(τ/σ)t at the peak of (τ/σ)a", "ratio_true_at_peak", 1.0, ""),
                ("residual (τ/σ)a (last 20 % of x)", "residual_ratio_apparent", 1.0, ""),
                ("residual (τ/σ)t", "residual_ratio_true", 1.0, ""),
                ("max dilatancy rate dy/dx", "max_dilatancy_rate", 1.0, ""),
                ("RMS(corrected (τ/σ)a − (τ/σ)t)", "rms_corrected_minus_true", 1.0, ""),
                ("energy balance: max residual / external work", "max_energy_error", 1.0, ""),
                ("inertial number", "inertial_number", 1.0, ""), ("time step", "dt_s", 1.0, " s"),
                ("wall time", "wall_time_s", 1.0, " s"))
        for name, key, mult, unit in spec:
            if key in s and s[key] is not None:
                v = s[key]
                rows.append((name, _fmt(v * mult if isinstance(v, (int, float)) else v) + unit))
    pooled = pooled_metrics(metrics or [])
    if pooled:
        rows.append({"section": "Comparison with the photos (all regions)"})
        for tag, m in pooled.items():
            rows.append((f"{tag}: links / displacement RMSE / rotation sign agreement / rotation RMSE",
                         f"{int(m['n'])} / {_mm(m['rmse_m'] * 1e3)} mm / {_mm(m['rotation_sign_agreement'])} / "
                         f"{_mm(m['rotation_rmse_deg'])}°"))
    return rows


def pooled_metrics(metrics: list[dict]) -> dict:
    """Per photo tag: links n and the n-weighted pool of the regions' metrics.

    RMSEs pool as sqrt(sum n rmse^2 / sum n); shares and means as n-weighted means. Where a
    photo has a row of all its rods (``region = "all"``, as :func:`pipeline.compare.metrics_rows`
    writes), that row is the pool: adding the regions to it counted every link twice.
    """
    whole = {float(m["x_m"]) for m in metrics if m.get("region") == "all" and "x_m" in m}
    out: dict = {}
    for m in metrics:
        if m.get("x_m") is not None and float(m["x_m"]) in whole and m.get("region") != "all":
            continue
        try:
            x, n = float(m["x_m"]), float(m.get("n", 0) or 0)
        except (KeyError, TypeError, ValueError):
            continue
        if not (math.isfinite(x) and math.isfinite(n) and n > 0):
            continue
        acc = out.setdefault(photo_tag(x), {"n": 0.0, "rmse_m": 0.0, "rotation_rmse_deg": 0.0,
                                            "rotation_sign_agreement": 0.0})
        acc["n"] += n
        for key in ("rmse_m", "rotation_rmse_deg"):
            v = float(m.get(key, math.nan))
            acc[key] += n * v * v
        acc["rotation_sign_agreement"] += n * float(m.get("rotation_sign_agreement", math.nan))
    for acc in out.values():
        n = acc["n"]
        acc["rmse_m"] = math.sqrt(acc["rmse_m"] / n)
        acc["rotation_rmse_deg"] = math.sqrt(acc["rotation_rmse_deg"] / n)
        acc["rotation_sign_agreement"] /= n
    return out


def photo_tag(x_m: float) -> str:
    """Photo tag of a shear displacement: 0.004 m -> ``x040`` (tenths of a mm)."""
    return f"x{round(float(x_m) * 1e4):03d}"


def metrics_rows(metrics: list[dict]) -> list:
    """Rows of the comparison-metrics table from ``metrics.csv`` rows (dicts)."""
    out = []
    for m in metrics:
        x = float(m.get("x_m", math.nan))
        out.append((photo_tag(x) if math.isfinite(x) else "?", _fmt(x * 1e3), m.get("region", ""), _fmt(m.get("n")),
                    _fmt(float(m.get("rmse_m", math.nan)) * 1e3), _fmt(m.get("mean_angle_deg")),
                    _fmt(m.get("correlation")), _fmt(m.get("rotation_sign_agreement")),
                    _fmt(m.get("rotation_rmse_deg"))))
    return out


METRICS_HEADER = ("photo", "x (mm)", "region", "links n", "RMSE of displacement (mm)", "mean vector angle (°)",
                  "correlation (–)", "rotation sign agreement (–)", "RMSE of rotation (°)")


def collect_warnings(*, detection: dict | None = None, particles: dict | None = None, settle: dict | None = None,
                     runs=None, metrics=None, few_links: int = figs.FEW_LINKS) -> list[str]:
    """Plain-language warnings about the case's results (empty list if none)."""
    out = []
    d = detection or {}
    if d.get("n_rods") and "n_markers" in d and d["n_markers"] < d["n_rods"]:
        out.append(f"markers read on {d['n_markers']} of {d['n_rods']} rods: rotations are missing for the rest")
    if particles is not None and "quality" in particles:
        q = np.asarray(particles["quality"], float)
        low = int((q[np.isfinite(q)] < LOW_QUALITY).sum())
        if low:
            out.append(f"{low} rods detected with quality < {LOW_QUALITY:g}: check the overlay")
    if settle:
        if settle.get("converged") is False:
            out.append("settling did not reach equilibrium: the model's initial state is not at rest")
        mv = settle.get("movement") or {}
        if mv.get("max_radii", 0) > 0.5:
            out.append(f"settling moved a rod by {mv['max_radii']:.2f} radii ({mv.get('max_mm', math.nan):.2f} mm): "
                       "the model's start differs visibly from the photo there")
    for label, s in runs or []:
        e = s.get("max_energy_error")
        if e is not None and math.isfinite(e) and e > ENERGY_WARN:
            out.append(f"{label}: energy balance residual {e:.2%} of the external work (> {ENERGY_WARN:.0%}); "
                       "use a smaller time step")
        if s.get("quasi_static") is False:
            out.append(f"{label}: inertial number {s.get('inertial_number', math.nan):.2g} — not quasi-static; "
                       "lower the shear rate")
    per_photo: dict = {}
    for m in metrics or []:
        x = float(m.get("x_m", math.nan))
        n = float(m.get("n", 0) or 0)
        if math.isfinite(x):
            per_photo[photo_tag(x)] = per_photo.get(photo_tag(x), 0) + (n if math.isfinite(n) else 0)
    for tag, n in per_photo.items():
        if n < few_links:
            out.append(f"few links in photo {tag} (n = {int(n)}): its comparison metrics are uncertain")
    return out


def read_metrics(path) -> list[dict]:
    """``compare/metrics.csv`` as a list of row dicts (numbers as float)."""
    cols = figs.read_csv_columns(path)
    if not cols:
        return []
    n = len(next(iter(cols.values())))
    return [{k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in cols.items()} for i in range(n)]


def provenance_from_runs(run_infos: dict) -> dict:
    """Versions, git revision, seed and configuration from stage ``run.json`` files (stage -> dict)."""
    prov: dict = {}
    for stage, info in run_infos.items():
        if not info:
            continue
        for key in ("versions", "git_revision", "seed"):
            if key in info and key not in prov and info[key] is not None:
                prov[key] = info[key]
        if info.get("config") and "config" not in prov:
            prov["config"] = info["config"]
        if "seed" not in prov and isinstance(info.get("config"), dict):
            seed = (info["config"].get("run") or {}).get("seed")
            if seed is not None:
                prov["seed"] = seed
    return prov


# --------------------------------------------------------------------------------------
# The page
# --------------------------------------------------------------------------------------
def _figure_entries(out_dir: Path, figures) -> list[tuple[Path, str]]:
    if figures is None:
        folder = out_dir / "figures"
        paths = sorted(folder.glob("*.png")) if folder.is_dir() else []
        return [(p, figs.caption_for(p.stem)) for p in paths]
    out = []
    for item in figures:
        if isinstance(item, (str, os.PathLike)):
            p = Path(item)
            out.append((p, figs.caption_for(p.stem)))
        else:
            p, cap = item
            out.append((Path(p), cap or figs.caption_for(Path(p).stem)))
    return out


def write_report(out_dir, *, title: str = "rodshear report", figures=None, summary=None, metrics=None,
                 provenance: dict | None = None, timings: dict | None = None, warnings=None, notes=None,
                 filename: str = "report.html") -> Path:
    """Write one self-contained ``report.html`` (atomically) and return its path.

    Parameters
    ----------
    out_dir : path
        Case output folder; ``report.html`` goes there.
    title : str
    figures : sequence of path or (path, caption), optional
        PNG figures to embed, in order; default every ``out_dir/figures/*.png`` with the
        captions of :func:`pipeline.figures.caption_for`. Each caption names its file.
    summary : list, optional
        Rows ``(quantity, value)`` and section rows ``{"section": name}``
        (:func:`summary_rows`).
    metrics : list of dict, optional
        Comparison metrics, one dict per photo and region (``metrics.csv`` rows).
    provenance : dict, optional
        ``versions``, ``git_revision``, ``seed``, ``config`` (:func:`provenance_from_runs`).
    timings : dict, optional
        Stage -> wall time, s.
    warnings : list of str, optional
    notes : list of str, optional
        Figures skipped or drawn without an input (``FigureSet.notes``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{_e(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>", f"<h1>{_e(title)}</h1>"]
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    parts.append(f'<p class="small">Written {stamp} from <code>{_e(out_dir.resolve())}</code>. '
                 "Units: mm for lengths, degrees counter-clockwise positive; stress ratios are dimensionless.</p>")
    entries = _figure_entries(out_dir, figures)
    # contents
    toc = ["summary", "warnings", "comparison metrics", "figures", "provenance", "timings"]
    parts.append("<p>" + " · ".join(f'<a href="#{t.replace(" ", "-")}">{_e(t)}</a>' for t in toc) + "</p>")

    parts.append('<h2 id="summary">Summary</h2>')
    if summary:
        parts.append(_table(("quantity", "value"), summary, numeric_cols=(1,)))
    else:
        parts.append("<p>No stage summaries were given.</p>")

    parts.append('<h2 id="warnings">Warnings</h2>')
    items = list(warnings or []) + [f"figure: {n}" for n in (notes or [])]
    if items:
        parts.append('<div class="warn"><ul>' + "".join(f"<li>{_e(w)}</li>" for w in items) + "</ul></div>")
    else:
        parts.append('<div class="ok">No warnings.</div>')

    parts.append('<h2 id="comparison-metrics">Comparison metrics (photos against the model)</h2>')
    if metrics:
        parts.append(_table(METRICS_HEADER, metrics_rows(metrics), numeric_cols=(1, 3, 4, 5, 6, 7, 8)))
        parts.append('<p class="small">Regions: lower box, shear zone, upper box. RMSE: root mean square of the '
                     "difference of the displacement vectors; rotation sign agreement: share of rods whose rotation "
                     "has the same sign in photo and model.</p>")
    else:
        parts.append("<p>No comparison metrics (no later photos, or the comparison stage has not run).</p>")

    parts.append('<h2 id="figures">Figures</h2>')
    if not entries:
        parts.append("<p>No figures.</p>")
    for k, (path, caption) in enumerate(entries, 1):
        if not path.is_file():
            parts.append(f"<p class=\"warn\">Figure file missing: <code>{_e(path.name)}</code></p>")
            continue
        parts.append(f'<figure id="{_e(path.stem)}"><img src="{embed_png(path)}" alt="{_e(path.name)}">'
                     f"<figcaption>Figure {k}. <code>{_e(path.name)}</code> — {_e(caption)}</figcaption></figure>")

    parts.append('<h2 id="provenance">Provenance</h2>')
    prov = dict(provenance or {})
    if prov:
        rows = []
        for key in ("git_revision", "seed"):
            if key in prov:
                rows.append((key.replace("_", " "), _fmt(prov[key])))
        for name, ver in (prov.get("versions") or {}).items():
            rows.append((f"version: {name}", _fmt(ver)))
        for key, val in prov.items():
            if key not in ("git_revision", "seed", "versions", "config"):
                rows.append((key, _fmt(val) if not isinstance(val, (dict, list)) else json.dumps(val, default=str)))
        parts.append(_table(("item", "value"), rows))
        if "config" in prov:
            parts.append("<p>Configuration:</p><pre>" + _e(json.dumps(prov["config"], indent=2, sort_keys=True,
                                                                      default=str)) + "</pre>")
    else:
        parts.append("<p>No provenance records were given.</p>")

    parts.append('<h2 id="timings">Timings</h2>')
    if timings:
        rows = [(stage, _fmt(float(t), 4)) for stage, t in timings.items() if t is not None]
        total = sum(float(t) for t in timings.values() if t is not None)
        # not the run's duration: stages of the friction angles run side by side
        rows.append(("sum of the stages' times", _fmt(total, 4)))
        parts.append(_table(("stage", "wall time (s)"), rows, numeric_cols=(1,)))
    else:
        parts.append("<p>No timings were given.</p>")
    parts += ["</body>", "</html>"]
    text = "\n".join(parts) + "\n"
    from pipeline.stages import write_text

    return write_text(out_dir / filename, text)


def _json(path) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError):
        return {}


def write_case_report(out_dir, *, particles_csv=None, settle_dir=None, shear_dirs=(), compare_dir=None,
                      figure_set: figs.FigureSet | None = None, timings: dict | None = None, extra_warnings=(),
                      title: str = "rodshear report") -> Path:
    """Read the stage folders of a case and write its ``report.html``.

    Parameters
    ----------
    out_dir : path
        Case output folder (figures in ``out_dir/figures``).
    particles_csv : path, optional
        ``particles.csv``; its summary ``particles.summary.json`` is read beside it.
    settle_dir, shear_dirs, compare_dir : path, optional
        Stage folders.
    figure_set : FigureSet, optional
        What :func:`pipeline.figures.write_figures` wrote (its notes become warnings).
    timings : dict, optional
        Stage -> wall time, s (default: the wall times in the stage records).
    extra_warnings : sequence of str
    """
    detection = particles = None
    infos: dict = {}
    if particles_csv is not None and Path(particles_csv).is_file():
        particles = figs.read_csv_columns(particles_csv)
        detection = _json(Path(particles_csv).with_suffix("").as_posix() + ".summary.json") or None
    settle = _json(Path(settle_dir) / "settle_report.json") if settle_dir is not None else {}
    if settle_dir is not None:
        infos["settle"] = _json(Path(settle_dir) / "run.json")
    runs = []
    constants: dict = {}
    auto_t: dict = {}
    if detection and (detection.get("seconds") or {}).get("total") is not None:
        auto_t["detect"] = detection["seconds"]["total"]
    if settle.get("wall_time_s") is not None:
        auto_t["settle"] = settle["wall_time_s"]
    for d in shear_dirs:
        d = Path(d)
        s = _json(d / "summary.json")
        info = _json(d / "run.json")
        infos[f"shear {d.name}"] = info
        label = d.name
        if (d / "final_state.npz").is_file():
            try:
                run = figs.load_shear_run(d)
                label = run.label.replace("$\\phi_\\mu$", "φμ")
            except Exception as exc:  # the report still lists the summary
                log.warning("cannot read %s for its label: %s", d, exc)
        if s:
            runs.append((label, s))
            try:
                law = dem_io.read_state_file(d / "final_state.npz").law
            except Exception as exc:  # the report still lists the summary
                log.warning("cannot read the contact law of %s: %s", d, exc)
                law = None
            if law is not None:
                material = (info.get("config") or {}).get("material") or {}
                constants[label] = constant_rows(law, material.get("preset"), material.get("density_kg_m3"))
            if s.get("wall_time_s") is not None:
                auto_t[f"shear ({label})"] = s["wall_time_s"]
    metrics = read_metrics(Path(compare_dir) / "metrics.csv") if compare_dir is not None and \
        (Path(compare_dir) / "metrics.csv").is_file() else []
    warnings = collect_warnings(detection=detection, particles=particles, settle=settle, runs=runs, metrics=metrics)
    warnings += list(extra_warnings)
    figures = None
    if figure_set is not None:
        figures = [(paths[0], figs.caption_for(stem)) for stem, paths in sorted(figure_set.files.items()) if paths]
    return write_report(out_dir, title=title, figures=figures,
                        summary=summary_rows(detection=detection, particles=particles, settle=settle, runs=runs,
                                             metrics=metrics, constants=constants),
                        metrics=metrics, provenance=provenance_from_runs(infos), timings=timings or auto_t,
                        warnings=warnings, notes=figure_set.notes if figure_set is not None else None)
