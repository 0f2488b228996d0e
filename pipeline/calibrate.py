"""Calibration: the parameter value(s) that make the model reproduce the apparatus record.

``rodshear calibrate CASE_DIR --fit material.phi_mu_deg=6:20 -o OUT`` runs the model stages
(settle + shear, as in :mod:`pipeline.sweep`, one Dask task per evaluation) for trial values
and keeps the one whose curves (τ/σ)_a–x and y–x lie closest to the case's apparatus record
(``apparatus.csv``: ``x_m, y_m, shear_force_N_per_m``).

Misfit (dimensionless, :func:`misfit`), on the record's samples with ``0 < x <= x_end``
(``x_end`` the shorter of the record and the model's test)::

    J = W_RATIO * mean(((r_sim - r_rec) / S_r)^2) + W_Y * mean(((y_sim - y_rec) / S_y)^2)

where ``r_rec = shear force / normal load`` (the model's normal load: surcharge x width +
plate weight, as :func:`pipeline.figures.fig06_ratio_dilatancy` draws the record),
``r_sim`` and ``y_sim`` the model's ``ratio_apparent`` and ``y_m`` interpolated linearly to
the record's x, ``S_r`` the record's largest |ratio| and ``S_y`` its largest |y| (at least
:data:`Y_SCALE_FLOOR_M`). Both curves weigh equally, each relative to its own size.

Search (:func:`calibrate`), each evaluation a task, each round's evaluations in parallel:

1. a coarse grid of ``coarse`` values per fitted key over [lo, hi] (their product for
   several keys);
2. ``rounds`` refinement rounds: the step halves, and the best point so far is tried at
   plus and minus the step along each key (a compass search; in one dimension the best
   bracket is bisected on both sides each round).

So one key costs ``coarse + 2 * rounds`` evaluations (fewer where a trial was already
run); the best value is known to within the last step, ``(hi - lo) / (coarse - 1) /
2**rounds``. A DEM test is chaotic at the grain scale, so the misfit is a slightly rough
function of the parameter; the coarse grid guards against stopping at a local wiggle, and
``calibration.json`` keeps every evaluation so the roughness can be seen.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from pipeline.case import SCHEMA
from pipeline.errors import ConfigError
from pipeline.stages import hold_folder
from pipeline.sweep import (canonical_key, dask_client, format_value, gather_runs, one_line,
                            plan_points, save_figure_formats, write_rows)

log = logging.getLogger(__name__)

#: Weights of the ratio and settlement curves in the misfit (equal: both are measured).
W_RATIO = 0.5
W_Y = 0.5
#: Smallest scale of the y curve, m: a dial gauge's resolution (0.01 mm), so that a record
#: that barely moves does not make noise dominate the misfit.
Y_SCALE_FLOOR_M = 1.0e-5
#: Default ranges of keys a user may fit without giving one (degrees): rod friction
#: angles measured on metals and plastics lie well inside.
DEFAULT_RANGES = {"material.phi_mu_deg": (4.0, 30.0), "material.phi_uw_deg": (4.0, 30.0),
                  "material.phi_plate_deg": (4.0, 30.0)}
#: Significant digits of trial values (folder names and reuse between runs).
TRIAL_DIGITS = 6
#: Below this relative rise of the misfit one coarse grid step either side of the best value,
#: the fit is flagged as poorly constrained (the record does not tell the values apart).
#: Measured (coarse grid of 6 over 6-20 deg): sample case 1 rose by 106 %, the 63-rod test
#: case by 720 %; a 63-rod specimen whose ratio stayed near 0.2 whatever the friction, by 8 %.
MIN_CONTRAST = 0.1
DEFAULT_COARSE = 6
DEFAULT_ROUNDS = 3


def parse_fit(text: str) -> tuple[str, tuple[float, float]]:
    """Parse ``section.key`` or ``section.key=lo:hi`` into ``(name, (lo, hi))``.

    Raises
    ------
    ConfigError
        Bad syntax, unknown or non-numeric key, ``lo >= hi``, or no default range.
    """
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not name:
        raise ConfigError(f"--fit expects section.key[=lo:hi] (e.g. material.phi_mu_deg=6:20), got {text!r}")
    key = canonical_key(name, "--fit")
    if not sep:
        if key not in DEFAULT_RANGES:
            raise ConfigError(f"--fit {name} has no default range; give one: --fit {name}=lo:hi")
        return name, DEFAULT_RANGES[key]
    lo_s, colon, hi_s = raw.partition(":")
    try:
        if not colon:
            raise ValueError
        lo, hi = float(lo_s), float(hi_s)
    except ValueError:
        raise ConfigError(f"--fit expects a range lo:hi of numbers (e.g. {name}=6:20), got {raw!r}") from None
    check_range(name, lo, hi)
    return name, (lo, hi)


def check_range(name: str, lo: float, hi: float) -> None:
    """A fitted key must be a number and its range ordered, finite and inside the schema's."""
    key = canonical_key(name, "--fit")
    section, _, k = key.partition(".")
    field = SCHEMA[section][k]
    if field.kind not in ("float", "float_or_floats"):
        raise ConfigError(f"--fit {name}: only real-valued keys can be fitted ({name} is {field.kind})")
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
        raise ConfigError(f"--fit {name}={lo:g}:{hi:g}: the range must be finite with lo < hi")
    if (field.lo is not None and lo < field.lo) or (field.hi is not None and hi > field.hi):
        raise ConfigError(f"--fit {name}={lo:g}:{hi:g} leaves the admissible range "
                          f"[{field.lo:g}, {field.hi:g}] of {key}")


def _trial(x: float) -> float:
    return float(f"{x:.{TRIAL_DIGITS}g}")


def load_record(case_dir, width_m: float | None = None) -> dict:
    """The case's apparatus record (``apparatus.csv``) as arrays, checked against the box's
    inner width ``width_m`` where given; ConfigError if absent."""
    from pipeline.figures import load_apparatus_record

    path = Path(case_dir) / "apparatus.csv"
    rec = load_apparatus_record(path, width_m)
    if rec is None:
        raise ConfigError(f"{case_dir} has no apparatus.csv (x_m, y_m, shear_force_N_per_m); "
                          "calibration needs the apparatus record")
    order = np.argsort(rec["x_m"], kind="stable")
    out = {k: np.asarray(rec[k], dtype=np.float64)[order] for k in ("x_m", "y_m", "shear_force_N_per_m")}
    if not np.all(np.isfinite(out["x_m"])) or out["x_m"].size < 3:
        raise ConfigError(f"{path}: need at least 3 rows of finite x_m to calibrate against")
    return out


def misfit(record: Mapping[str, np.ndarray], sim: Mapping[str, np.ndarray]) -> dict:
    """The misfit between an apparatus record and a simulated record (module docstring).

    Parameters
    ----------
    record : mapping of ndarray
        ``x_m``, ``y_m`` (m) and ``shear_force_N_per_m`` (N/m) of the apparatus.
    sim : mapping of ndarray
        The model's time series: ``x_m``, ``y_m``, ``ratio_apparent``,
        ``normal_load_N_per_m``.

    Returns
    -------
    dict
        ``misfit`` (J), its parts ``misfit_ratio`` and ``misfit_y`` (before weighting),
        ``n`` (record samples used), ``x_end_m``.
    """
    xs = np.asarray(sim["x_m"], float)
    load = float(np.nanmedian(np.asarray(sim["normal_load_N_per_m"], float)))
    x_end = min(float(np.nanmax(xs)), float(np.nanmax(record["x_m"])))
    use = (record["x_m"] > 0) & (record["x_m"] <= x_end + 1e-12)
    use &= np.isfinite(record["y_m"]) & np.isfinite(record["shear_force_N_per_m"])
    if use.sum() < 2 or not load > 0:
        return {"misfit": math.nan, "misfit_ratio": math.nan, "misfit_y": math.nan, "n": int(use.sum()),
                "x_end_m": x_end}
    x = record["x_m"][use]
    r_rec = record["shear_force_N_per_m"][use] / load
    y_rec = record["y_m"][use]
    r_sim = np.interp(x, xs, np.asarray(sim["ratio_apparent"], float))
    y_sim = np.interp(x, xs, np.asarray(sim["y_m"], float))
    s_r = float(np.max(np.abs(r_rec))) or 1.0
    s_y = max(float(np.max(np.abs(y_rec))), Y_SCALE_FLOOR_M)
    jr = float(np.mean(((r_sim - r_rec) / s_r) ** 2))
    jy = float(np.mean(((y_sim - y_rec) / s_y) ** 2))
    return {"misfit": W_RATIO * jr + W_Y * jy, "misfit_ratio": jr, "misfit_y": jy, "n": int(use.sum()),
            "x_end_m": x_end}


def calibrate(case_dir, fit: Mapping[str, tuple[float, float]], out_dir, overrides=None, scheduler=None,
              workers: int | None = None, coarse: int = DEFAULT_COARSE, rounds: int = DEFAULT_ROUNDS,
              progress: Callable | None = None) -> dict:
    """Fit ``fit``'s keys so the model's (τ/σ)_a–x and y–x curves match the apparatus record.

    Parameters
    ----------
    case_dir : path
        A case folder with ``apparatus.csv``.
    fit : mapping of str to (float, float)
        Fitted key (``section.key``) -> its range ``(lo, hi)`` in the key's unit.
    out_dir : path
        Output folder: ``calibration.json``, ``calibration.csv``, ``calibration.png/.pdf``,
        and the evaluations' run folders (as :func:`pipeline.sweep.run_sweep` lays them out).
    overrides : list of str or mapping, optional
        ``section.key=value`` for every evaluation (``--set``).
    scheduler, workers
        As for :func:`pipeline.sweep.run_sweep`.
    coarse : int
        Grid values per key (>= 3).
    rounds : int
        Refinement rounds (>= 0).
    progress : callable, optional
        ``progress(done, total_planned, values, result)`` after each evaluation.

    Returns
    -------
    dict
        ``best`` ({key: value}), ``misfit``, ``resolution`` ({key: last step}),
        ``parabolic_estimate`` (one key: the vertex of the parabola through the best point
        and its neighbours, or None), ``evaluations`` (list of dicts), ``n_evaluations``,
        ``failed``, ``on_edge`` (keys whose best value is an end of the range),
        ``contrast`` (smallest relative rise of the misfit one coarse step from the best) and
        ``poorly_constrained`` (contrast below :data:`MIN_CONTRAST`), paths.

    Raises
    ------
    ConfigError
        Bad keys or ranges, no apparatus record, Dask missing, or no evaluation succeeded.
    """
    t0 = time.perf_counter()
    if not fit:
        raise ConfigError("--fit: name at least one key to fit, e.g. --fit material.phi_mu_deg=6:20")
    names = list(fit)
    for n in names:
        lo, hi = fit[n]
        check_range(n, float(lo), float(hi))
    if coarse < 3:
        raise ConfigError(f"--coarse must be at least 3, got {coarse}")
    if rounds < 0:
        raise ConfigError(f"--rounds must be 0 or more, got {rounds}")
    case_dir = Path(case_dir)
    out = Path(out_dir)
    from pipeline.figures import record_ratio_note
    from pipeline.run_case import load_case

    cfg = load_case(case_dir, overrides)[0]
    record = load_record(case_dir, cfg["apparatus"]["width_m"])
    note = record_ratio_note(record, cfg["test"]["surcharge_Pa"], cfg["apparatus"]["width_m"])
    if note:
        log.warning("%s", note)
    lo = np.array([float(fit[n][0]) for n in names])
    hi = np.array([float(fit[n][1]) for n in names])
    grids = [np.linspace(a, b, coarse) for a, b in zip(lo, hi)]
    step = (hi - lo) / (coarse - 1)
    planned = coarse ** len(names) + 2 * len(names) * rounds
    # check every key and the case once before any task runs
    plan_points([case_dir], names, [tuple(_trial(g[0]) for g in grids)], out, overrides, compare=False,
                option="--fit")
    evals: dict[tuple, dict] = {}
    done = [0]

    with hold_folder(out):  # a second calibration into the same folder is refused
        with dask_client(scheduler, workers) as client:
            def evaluate(points, round_no):
                points = [p for p in dict.fromkeys(points) if p not in evals]
                if not points:
                    return
                runs = plan_points([case_dir], names, points, out, overrides, compare=False, option="--fit")

                def report(k, n, spec, res):
                    done[0] += 1
                    if progress is not None:
                        progress(done[0], planned, spec.values, res)

                results = gather_runs(client, runs, report)
                for p, spec, res in zip(points, runs, results):
                    evals[p] = _evaluation(p, names, spec, res, record, round_no)

            evaluate([tuple(_trial(v) for v in combo) for combo in itertools.product(*grids)], 0)
            for r in range(1, rounds + 1):
                best = _best(evals)
                if best is None:
                    break
                step = step / 2.0
                trials = []
                for k in range(len(names)):
                    for sign in (-1.0, 1.0):
                        v = list(best)
                        v[k] = _trial(best[k] + sign * step[k])
                        if lo[k] - 1e-12 <= v[k] <= hi[k] + 1e-12:
                            trials.append(tuple(v))
                evaluate(trials, r)
        best = _best(evals)
        rows = [evals[p] for p in sorted(evals, key=lambda p: (evals[p]["round"], p))]
        failed = sum(e["status"] != "ok" for e in rows)
        if best is None:
            raise ConfigError(f"calibration of {', '.join(names)}: every evaluation failed "
                              f"(first error: {rows[0]['error'] if rows else 'none'}); see {out / 'runs'}")
        parabola = _parabolic_estimate(evals, best) if len(names) == 1 else None
        contrast = _contrast(evals, best, (hi - lo) / (coarse - 1))
        if math.isfinite(contrast) and contrast < MIN_CONTRAST:
            log.warning("the misfit changes by only %.0f %% one grid step from the best value: the record "
                        "hardly constrains %s", 100 * contrast, ", ".join(names))
        on_edge = [n for k, n in enumerate(names) if best[k] in (_trial(lo[k]), _trial(hi[k]))]
        if on_edge:
            log.warning("best %s at the end of the range: widen --fit", ", ".join(on_edge))
        result = {
            "case": str(case_dir), "fit": {n: [float(a), float(b)] for n, a, b in zip(names, lo, hi)},
            "best": {n: best[k] for k, n in enumerate(names)}, "misfit": evals[best]["misfit"],
            "misfit_ratio": evals[best]["misfit_ratio"], "misfit_y": evals[best]["misfit_y"],
            "best_folder": evals[best]["folder"],
            "resolution": {n: float(step[k]) for k, n in enumerate(names)},
            "parabolic_estimate": parabola, "on_edge": on_edge, "contrast": contrast,
            "poorly_constrained": bool(math.isfinite(contrast) and contrast < MIN_CONTRAST),
            "coarse": coarse, "rounds": rounds, "n_evaluations": len(rows), "failed": failed,
            "misfit_definition": (f"J = {W_RATIO:g}*mean(((r_sim-r_rec)/S_r)^2) + {W_Y:g}*mean(((y_sim-y_rec)/S_y)^2) "
                                  f"on the record's samples 0 < x <= x_end; S_r = max|r_rec|, "
                                  f"S_y = max(max|y_rec|, {Y_SCALE_FLOOR_M:g} m)"),
            "evaluations": rows, "wall_time_s": time.perf_counter() - t0,
        }
        columns = names + ["round", "misfit", "misfit_ratio", "misfit_y", "peak_ratio_apparent", "runtime_s",
                           "status", "error"]
        write_rows(out / "calibration.csv", columns, rows)
        from pipeline.model_stages import _provenance
        from pipeline.stages import write_json

        figs = []
        try:
            figs = [str(p) for p in save_figure_formats(calibration_figure(record, result, names),
                                                         out / "calibration")]
        except Exception as exc:  # the numbers are the result; a figure problem must not lose them
            log.warning("calibration figure not written: %s", one_line(exc))
        result["figure"] = figs
        result["csv"] = str(out / "calibration.csv")
        result["json"] = str(out / "calibration.json")
        cfg = plan_points([case_dir], names, [best], out, overrides, compare=False, option="--fit")[0].cfg
        write_json(out / "calibration.json", _provenance("calibrate", cfg, True, **result))
        return result


def _evaluation(point: tuple, names: Sequence[str], spec, res: dict, record: dict, round_no: int) -> dict:
    from dem.shear import read_timeseries

    row = {n: point[k] for k, n in enumerate(names)}
    row.update({"round": round_no, "folder": str(spec.run_dir), "misfit": math.nan, "misfit_ratio": math.nan,
                "misfit_y": math.nan, "peak_ratio_apparent": math.nan,
                "runtime_s": sum(s["wall_time_s"] for s in res.get("stages", [])),
                "status": "ok" if res["ok"] else "failed", "error": "" if res["ok"] else
                f"{res.get('stage', '')}: {res['error']}"})
    if res["ok"]:
        try:
            sim = read_timeseries(spec.run_dir / "shear" / "timeseries.csv")
            row.update({k: v for k, v in misfit(record, sim).items() if k.startswith("misfit")})
            row["peak_ratio_apparent"] = res["summary"]["peak_ratio_apparent"]
        except Exception as exc:  # an unreadable record is this evaluation's failure
            row["status"], row["error"] = "failed", f"misfit: {one_line(exc)}"
    return row


def _best(evals: dict):
    ok = [(e["misfit"], p) for p, e in evals.items() if e["status"] == "ok" and math.isfinite(e["misfit"])]
    return min(ok)[1] if ok else None


def _contrast(evals: dict, best: tuple, coarse_step) -> float:
    """Smallest relative rise of the misfit from the best point to the nearest evaluations at
    least one coarse step away on either side along each key (NaN when there is none)."""
    f0 = evals[best]["misfit"]
    rises = []
    for k in range(len(best)):
        for sign in (-1.0, 1.0):
            line = [(sign * (p[k] - best[k]), e["misfit"]) for p, e in evals.items()
                    if all(p[j] == best[j] for j in range(len(best)) if j != k)
                    and sign * (p[k] - best[k]) >= 0.999 * coarse_step[k]
                    and e["status"] == "ok" and math.isfinite(e["misfit"])]
            if line and f0 > 0:
                rises.append(min(line)[1] / f0 - 1.0)
    return float(min(rises)) if rises else math.nan


def _parabolic_estimate(evals: dict, best: tuple) -> float | None:
    """Vertex of the parabola through the best point and its nearest evaluated neighbours."""
    pts = sorted((p[0], e["misfit"]) for p, e in evals.items() if e["status"] == "ok" and math.isfinite(e["misfit"]))
    xs = [p for p, _ in pts]
    k = xs.index(best[0])
    if k == 0 or k == len(xs) - 1:
        return None
    (x0, f0), (x1, f1), (x2, f2) = pts[k - 1], pts[k], pts[k + 1]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (f1 - f0) + x1 * (f0 - f2) + x0 * (f2 - f1)) / den
    b = (x2**2 * (f0 - f1) + x1**2 * (f2 - f0) + x0**2 * (f1 - f2)) / den
    if not a > 0:
        return None
    return float(-b / (2 * a))


def calibration_figure(record: dict, result: dict, names: Sequence[str]):
    """(a) (τ/σ)_a and (b) y against x, record and best fit; then the misfit against each
    fitted key (every evaluation; the best filled)."""
    from dem.shear import read_timeseries
    from pipeline.figures import (COLUMN_WIDTH_IN, DOUBLE_WIDTH_IN, EXPERIMENT_COLOUR, LABELS, MM, PALETTE,
                                  _figure, _label_panels, style)
    from pipeline.sweep import AXIS_LABELS

    with style():
        fig = _figure(DOUBLE_WIDTH_IN, 0.8 * COLUMN_WIDTH_IN)
        axes = fig.subplots(1, 2 + len(names), squeeze=False).ravel()
        sim = read_timeseries(Path(result["best_folder"]) / "shear" / "timeseries.csv")
        load = float(np.nanmedian(sim["normal_load_N_per_m"]))
        best_text = ", ".join(f"{n} = {format_value(v)}" for n, v in result["best"].items())
        x_end = float(sim["x_m"].max())
        shown = record["x_m"] <= x_end * (1 + 1e-9)   # the record where the model ran
        rec = {k: v[shown] for k, v in record.items()}
        ax = axes[0]
        ax.plot(rec["x_m"] * MM, rec["shear_force_N_per_m"] / load, color=EXPERIMENT_COLOUR, lw=1.0,
                label="apparatus record")
        ax.plot(sim["x_m"] * MM, sim["ratio_apparent"], color=PALETTE[0], label="model, best fit")
        ax.set_xlabel(LABELS["x"])
        ax.set_ylabel(LABELS["ratio_a"])
        ax.set_ylim(bottom=0)
        ax.set_xlim(0, x_end * MM)
        ax.legend(loc="lower right")
        ax = axes[1]
        ax.plot(rec["x_m"] * MM, rec["y_m"] * MM, color=EXPERIMENT_COLOUR, lw=1.0)
        ax.plot(sim["x_m"] * MM, sim["y_m"] * MM, color=PALETTE[0])
        ax.axhline(0, color="0.6", lw=0.5, zorder=0)
        ax.set_xlabel(LABELS["x"])
        ax.set_ylabel(LABELS["y"])
        ax.set_xlim(0, x_end * MM)
        ok = [e for e in result["evaluations"] if e["status"] == "ok"]
        for k, n in enumerate(names):
            ax = axes[2 + k]
            key = canonical_key(n, "--fit")
            pts = sorted((e[n], e["misfit"]) for e in ok)
            ax.plot([p for p, _ in pts], [m for _, m in pts], "o", color=PALETTE[1], mfc="white", ms=3.5,
                    label="evaluations")
            ax.plot([result["best"][n]], [result["misfit"]], "o", color=PALETTE[1], ms=5, label="best")
            ax.set_xlabel(AXIS_LABELS.get(key, n))
            ax.set_ylabel("misfit J (–)")
            ax.set_yscale("log")
            ms = [m for _, m in pts if m > 0]
            if ms:  # room above the points for the panel letter and the legend
                ax.set_ylim(min(ms) / 1.5, max(ms) * 4.0)
            a, b = result["fit"][n]
            ax.set_xlim(a - 0.04 * (b - a), b + 0.04 * (b - a))
            ax.legend(loc="upper center")
        fig.suptitle(f"calibration: {best_text}, J = {result['misfit']:.3g}")
        _label_panels(axes)
    return fig

