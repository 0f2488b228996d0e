"""The model stages as functions of files: particle table -> settled state -> shear record.

These are what ``rodshear settle`` and ``rodshear shear`` call; each takes the case
configuration (:func:`pipeline.case.load_config`) and writes its outputs atomically into
its own folder, with a ``run.json`` provenance file.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from dem import io as dem_io
from dem import materials
from dem.apparatus import Apparatus
from dem.errors import DEMError
from dem.model import ContactLaw
from dem.settle import SettleError, settle
from dem.shear import ShearTest, git_revision, versions
from pipeline.case import resolve_threads
from pipeline.errors import ConfigError
from pipeline.stages import hold_folder, output_folder, write_json

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("x_m", "y_m", "r_m", "size_class")
#: Checkpoint of a long settling run in its stage folder (resumed by the next run of the stage).
SETTLE_CHECKPOINT = "checkpoint.npz"
#: a specimen whose rods span less than this fraction of the box width is warned about: the
#: rods of a photographed specimen fill its box (the sample photo turned to portrait gives
#: 45 %: a specimen 9 cm wide and 19.6 cm high in the 20 cm box)
MIN_SPAN_OF_WIDTH = 0.8
#: Room above the specimen in the upper half when its height is not given, m.
UPPER_MARGIN_M = 0.02
#: Share by which the largest rods may differ from the paper's 0.9 cm before its preset is
#: warned about (:func:`preset_note`): 0.75-1.1 cm rods pass.
PRESET_DIAMETER_TOLERANCE = 0.2


def read_particle_table(path) -> dict[str, np.ndarray]:
    """Read the imaging stage's ``particles.csv`` (columns of :data:`REQUIRED_COLUMNS`)."""
    path = Path(path)
    from imaging.io import csv_rows, near_names, semicolon_table

    if not path.is_file():
        raise DEMError(f"particle table not found: {path}{near_names(path)}; run `rodshear detect` first")

    separator = semicolon_table(path)
    if separator:
        raise DEMError(separator)
    try:
        lines = [",".join(row) for row in csv_rows(path)]  # empty rows left out
        data = np.genfromtxt(lines, delimiter=",", names=True, dtype=None, encoding=None, missing_values="",
                             filling_values=np.nan)
    except (ValueError, OSError) as exc:
        # genfromtxt lists every bad line: the first two say what is wrong
        first = " ".join(str(exc).split("\n")[:2]).strip()
        raise DEMError(f"cannot read the particle table {path}: {first}; expected the output of `rodshear detect`") from None
    names = data.dtype.names or ()
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise DEMError(f"{path} lacks the column(s) {', '.join(missing)}; expected the output of `rodshear detect`")
    data = np.atleast_1d(data)
    if data.size == 0:
        raise DEMError(f"the particle table {path} is empty: no rods to settle")
    out = {name: np.asarray(data[name]) for name in names}
    for c in ("x_m", "y_m", "r_m", "size_class"):
        try:
            out[c] = out[c].astype(np.float64)
        except ValueError:
            raise DEMError(f"{path}: column {c} has non-numeric entries; expected the output of `rodshear detect`") from None
        if not np.all(np.isfinite(out[c])):
            raise DEMError(f"{path}: column {c} has empty or non-numeric entries")
    out["size_class"] = out["size_class"].astype(np.int64)
    return out


def span_warning(table: dict, width_m: float) -> str | None:
    """A warning when the rods of a particle table span less than :data:`MIN_SPAN_OF_WIDTH`
    of the box width (a photo turned by 90 deg, a crop, a wrong scale or box width), else None."""
    x, r = np.asarray(table["x_m"], float), np.asarray(table["r_m"], float)
    if x.size == 0 or not width_m > 0:
        return None
    span = float(np.max(x + r) - np.min(x - r))
    if span >= MIN_SPAN_OF_WIDTH * width_m:
        return None
    return (f"the rods span only {span * 100:.3g} cm of the box's {width_m * 100:.3g} cm width ({span / width_m:.0%}): "
            "a photo turned by 90 deg, a crop, or a wrong scale or apparatus.width_m puts them so; check them")


def contact_law(cfg: dict, phi_mu_deg: float | None = None) -> ContactLaw:
    """The contact law of a configuration (preset, friction angles)."""
    m = cfg["material"]
    phi = m["phi_mu_deg"] if phi_mu_deg is None else phi_mu_deg
    if isinstance(phi, list):
        phi = phi[0]
    if m["preset"] == materials.DERIVED_PRESET_NAME:
        try:
            pre = materials.derived_preset(np.asarray(cfg["imaging"]["diameters_cm"], float) / 100.0,
                                           surcharge_Pa=cfg["test"]["surcharge_Pa"], density=m["density_kg_m3"],
                                           young=m["young_modulus_Pa"], poisson=m["poisson_ratio"],
                                           ks_kn_ratio=m["ks_kn_ratio"], phi_mu_deg=phi, phi_uw_deg=m["phi_uw_deg"])
        except DEMError as exc:
            raise ConfigError(f"material.preset = \"derived\": {exc}") from None
    else:
        pre = materials.preset(m["preset"], phi_mu_deg=phi, phi_uw_deg=m["phi_uw_deg"])
    law = pre.contact_law()
    law.disc_plate = replace(law.disc_plate, mu=math.tan(math.radians(m["phi_plate_deg"])))
    return law


def apparatus(cfg: dict, specimen_top_m: float | None = None) -> Apparatus:
    """The apparatus of a configuration; the upper height defaults to the specimen's + room."""
    a = cfg["apparatus"]
    upper = a["upper_height_m"]
    if upper is None:
        top = a["lower_depth_m"] if specimen_top_m is None else specimen_top_m
        upper = max(top - a["lower_depth_m"] - a["gap_m"], 0.0) + a["plate_thickness_m"] + UPPER_MARGIN_M
    try:
        return Apparatus(width=a["width_m"], lower_depth=a["lower_depth_m"], upper_height=upper, gap=a["gap_m"],
                         plate_clearance=a["plate_clearance_m"], plate_thickness=a["plate_thickness_m"],
                         plate_density=a["plate_density_kg_m3"], wall_thickness=a["wall_thickness_m"])
    except DEMError as exc:
        raise ConfigError(str(exc)) from None


def model_radii(table: dict, cfg: dict) -> np.ndarray:
    """Nominal class radii (default) or the measured ones, m."""
    if cfg["material"]["use_measured_radius"] or cfg["imaging"]["free_sizes"]:
        # with nominal diameters the detection's r_m is the class radius; the fit is r_m_measured
        return table.get("r_m_measured", table["r_m"]).astype(np.float64).copy()
    d = np.sort(np.asarray(cfg["imaging"]["diameters_cm"], dtype=np.float64)) / 100.0
    cls = table["size_class"]
    if cls.min() < 0 or cls.max() >= d.size:
        raise DEMError(f"size classes {sorted(set(cls.tolist()))} do not match the {d.size} nominal diameters "
                       "imaging.diameters_cm; set material.use_measured_radius=true to use measured radii")
    return 0.5 * d[cls]


def _provenance(stage: str, cfg: dict, completed: bool, **extra) -> dict:
    return {"stage": stage, "completed": completed, "config": cfg, "seed": cfg["run"]["seed"],
            "versions": versions(), "git_revision": git_revision(), **extra}


def preset_note(cfg: dict) -> str | None:
    """A warning when the paper's preset is used for rods far from its 0.9 cm reference (its
    dashpots are critical for one 0.9 cm disc), else None."""
    if cfg["material"]["preset"] != materials.PAPER_PRESET.name:
        return None
    d = max(cfg["imaging"]["diameters_cm"]) / 100.0
    ref = materials.PAPER_PRESET.reference_diameter
    if abs(d / ref - 1.0) <= PRESET_DIAMETER_TOLERANCE:
        return None
    return (f"material.preset = {materials.PAPER_PRESET.name} is the paper's Table 1 for 0.5 / 0.9 cm rods; the largest "
            f"rods here are {d * 100:.3g} cm, on which its dashpots are {ref / d:.2g} times critical (its springs "
            "hardly depend on the size): set material.preset = \"derived\" to derive the constants for these rods")


def run_settle(particles_csv, out_dir, cfg: dict, progress=None, check_span: bool = True) -> dict:
    """Settle the rods of a particle table; write ``state.npz``, ``settle_report.json``, ``run.json``.

    Returns the settling report. On failure to reach equilibrium the last state is saved
    as ``unsettled_state.npz`` and the error is re-raised. ``check_span``: warn when the
    rods span too little of the box (:func:`span_warning`) and when the preset does not fit
    the rods (:func:`preset_note`); a caller that settles one table several times checks
    them once itself.
    """
    out = output_folder(out_dir)
    t0 = time.perf_counter()
    cfg = resolve_threads(cfg)
    table = read_particle_table(particles_csv)
    for note in (span_warning(table, cfg["apparatus"]["width_m"]), preset_note(cfg)) if check_span else ():
        if note:
            log.warning("%s", note)
    r = model_radii(table, cfg)
    xy = np.column_stack([table["x_m"], table["y_m"]])
    app = apparatus(cfg, specimen_top_m=float(np.max(xy[:, 1] + r)))
    law = contact_law(cfg)
    # the folder is made only once the inputs have passed their checks; held while written
    with hold_folder(out):
        write_json(out / "run.json", _provenance("settle", cfg, False))
        ids = table["id"].astype(np.int64) if "id" in table else None
        theta = None
        if "marker_deg" in table:
            mk = np.asarray(table["marker_deg"], dtype=np.float64)
            theta = np.where(np.isfinite(mk), np.radians(mk), 0.0)
        s = cfg["settle"]
        try:
            res = settle(xy, r, app, law, surcharge_Pa=cfg["test"]["surcharge_Pa"],
                         density=cfg["material"]["density_kg_m3"], ids=ids, group=table["size_class"], theta=theta,
                         dt=cfg["test"]["dt_s"], unbalanced_tol=s["unbalanced_ratio"], max_time_s=s["max_time_s"],
                         ramp_time_s=s["surcharge_ramp_s"], threads=cfg["run"]["threads"], progress=progress,
                         checkpoint=out / SETTLE_CHECKPOINT, resume=True)
        except SettleError as exc:
            dem_io.save_state(out / "unsettled_state.npz", exc.state, law=law)
            write_json(out / "settle_report.json", exc.report)
            raise
        if progress is not None:
            progress(1.0)  # equilibrium reached: the bar runs on the share of the allowed time
        report = res.report
        meta = {"apparatus": {f.name: getattr(app, f.name) for f in fields(app)}, "photo_xy_m": xy.tolist()}
        dem_io.save_state(out / "state.npz", res.state, law=law, metadata=meta)
        report["apparatus"] = meta["apparatus"]
        write_json(out / "settle_report.json", report)
        write_json(out / "run.json", _provenance("settle", cfg, True, wall_time_s=time.perf_counter() - t0,
                                                  dt_s=report["dt_s"], summary={k: v for k, v in report.items()
                                                                                if k != "history"}))
        return report


def load_settled(settled_dir):
    """The state written by ``rodshear settle`` (its folder or ``state.npz``) and its apparatus.

    Returns
    -------
    (dem.io.LoadedState, Apparatus, Path)
        The checked state file's content, the apparatus it was settled in, the file's path.
    """
    settled = Path(settled_dir)
    path = settled / "state.npz" if settled.is_dir() else settled
    if not path.is_file():
        raise DEMError(f"no settled state at {path}; run `rodshear settle` first")
    loaded = dem_io.read_state_file(path)
    app_meta = loaded.metadata.get("apparatus")
    if not app_meta:
        raise DEMError(f"{path} has no apparatus record; it was not written by `rodshear settle`")
    return loaded, Apparatus(**app_meta), path


def run_shear(settled_dir, out_dir, cfg: dict, phi_mu_deg: float | None = None, resume: bool = False,
              progress=None) -> dict:
    """Run the direct shear test on a settled state; returns the test summary."""
    output_folder(out_dir)
    cfg = resolve_threads(cfg)
    loaded, app, _ = load_settled(settled_dir)
    law = contact_law(cfg, phi_mu_deg)
    t = cfg["test"]
    test = ShearTest(loaded.state, app, law, out_dir, rate=t["rate_m_per_s"], x_max=t["x_max_m"],
                     record_every=t["record_every_m"], snapshots_at=t["snapshots_m"], ramp=t["ramp_m"],
                     phi_uw_deg=cfg["material"]["phi_uw_deg"], surcharge_Pa=t["surcharge_Pa"], dt=t["dt_s"],
                     threads=cfg["run"]["threads"], config=cfg)
    return test.run(resume=resume, progress=progress).summary
