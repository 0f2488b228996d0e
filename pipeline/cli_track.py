"""Track the rods of the first photo into later photos: displacement and rotation per rod.

Writes TRACKS.csv with one row per rod and later photo: frame, file, id, x_px, y_px
(first photo), x1_px, y1_px (later photo), dx_px, dy_px, dtheta_deg (CCW positive, in
(-180, 180]), dx_m, dy_m (physical, y up), quality, status (``ok`` or why the link was
refused), zncc, uniqueness, ..., and the incremental motion since the previous photo.
Refused links have empty displacements.  Later photos come from the command line or
from ``[[photos.during]]`` of the case file (--meta), whose ``x_m`` serve as priors.
With ``--set imaging.correct_camera_motion=true`` the camera's own motion between the
photos is measured beside the upper half and removed from dx, dy and dtheta (x1_px,
y1_px stay where the rod is seen).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

from dem.errors import DEMError
from imaging.errors import ImagingError
from pipeline.cli_common import add_config_arguments, progress_bar
from pipeline.errors import ConfigError

log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    p.add_argument("before", help="photo before shearing (the rods are detected in it)")
    p.add_argument("after", nargs="*", help="later photo(s), in the order taken (default: photos.during of --meta)")
    p.add_argument("-o", "--output", required=True, help="tracks CSV to write")
    p.add_argument("--px-per-cm", type=float, default=None, help="image scale [px/cm] (default: case file or box width)")
    p.add_argument("--particles", default=None, help="particles CSV of the first photo from `rodshear detect` "
                   "(default: detect now)")
    p.add_argument("--shift-cm", type=float, default=None,
                   help="known shear displacement of the later photo [cm]; a prior only")
    p.add_argument("--max-rot-deg", type=float, default=25.0, help="largest rotation searched without a prior [deg]")
    add_config_arguments(p)


def run(args) -> int:
    from imaging.io import read_image, write_csv_atomic
    from imaging.track import SERIES_COLUMNS, TRACK_COLUMNS, detect_rods, rods_from_table, track_series
    from pipeline.case import detect_options, load_config, table_lens
    from pipeline.model_stages import read_particle_table
    from pipeline.track_checks import camera_mask, camera_note, detection_table, lower_half, tracking_notes

    cfg = load_config(args.meta, args.set)
    img_cfg = cfg["imaging"]
    px_per_cm = args.px_per_cm if args.px_per_cm is not None else img_cfg["px_per_cm"]
    if px_per_cm is not None and not px_per_cm > 0:
        raise ConfigError(f"--px-per-cm must be positive, got {px_per_cm}")
    out = Path(args.output)
    if out.exists() and out.is_dir():
        raise ImagingError(f"output path is a folder: {out}; give a file name such as tracks.csv")
    afters = list(args.after)
    shifts_m = [args.shift_cm / 100.0 if args.shift_cm is not None else None] * len(afters)
    if not afters:
        during = cfg["photos"]["during"]
        if not during:
            raise ConfigError("no later photo: give AFTER on the command line or [[photos.during]] in the case file")
        from pipeline.case import case_path

        base = Path(args.meta).parent if args.meta else Path(".")
        afters = [str(case_path(base, d["file"], "photo")) for d in during]
        shifts_m = [d["x_m"] for d in during]
    mirror = img_cfg["mirror"]
    before = read_image(args.before, mirror=mirror)
    if args.particles:
        rods = rods_from_table(args.particles, lens_k=table_lens(img_cfg),
                               px_per_m=px_per_cm * 100.0 if px_per_cm is not None else None)
        try:
            table = read_particle_table(args.particles)
        except DEMError:  # a table of pixel positions only: tracked all the same, x_m not checked
            table = None
    else:
        rods, det = detect_rods(before, **detect_options(dict(img_cfg, px_per_cm=px_per_cm), cfg["apparatus"]["width_m"],
                                                         before.shape[1]))
        table = detection_table(rods, det)
    images = [read_image(a, mirror=mirror) for a in afters]
    ppm = rods.px_per_m
    # the box's x axis on screen (y down), turned by the tilt the frame was levelled by
    ex, ey = math.cos(math.radians(rods.tilt_deg)), -math.sin(math.radians(rods.tilt_deg))
    priors = [None if (s is None or ppm is None) else (s * ppm * ex, s * ppm * ey) for s in shifts_m]
    fixed = camera_mask(cfg, before.shape, rods)
    with progress_bar("track", len(images), "photos", enabled=not args.quiet) as bar:
        results = track_series(before, images, rods, shift_priors_px=priors, max_rot_deg=args.max_rot_deg,
                               progress=lambda k: bar.to(k + 1), fixed_mask=fixed)
    header = ["frame", "file"] + list(TRACK_COLUMNS) + list(SERIES_COLUMNS)
    rows = []
    for k, (name, res) in enumerate(zip(afters, results)):
        rows += [[k + 1, Path(name).name] + r for r in res.rows()]
    write_csv_atomic(out, header, rows)
    for name, res, x_m in zip(afters, results, shifts_m):
        s = res.summary
        bad = {k: v for k, v in s["status_counts"].items() if k != "ok" and v}
        text = f"{Path(name).name}: {s['n_linked']} of {s['n_rods']} rods linked"
        if bad:
            text += " (not linked: " + ", ".join(f"{v} {k}" for k, v in bad.items()) + ")"
        print(text)
        if fixed is not None:
            print(("" if s["camera"]["measured"] else "warning: ") + camera_note(s["camera"]))
        if rods.px_per_m is not None and table is not None:  # the scale check needs no x_m
            for note in tracking_notes({"file": Path(name).name, "x_m": float("nan") if x_m is None else x_m,
                                        **lower_half(res, table, cfg["apparatus"]["lower_depth_m"])}):
                print(f"warning: {note}")
        if "warning" in s:
            print(f"warning: {s['warning']}")
    if args.verbose_json:
        print(json.dumps([r.summary for r in results], indent=2, default=float))
    print(f"-> {out}")
    return 0
