"""Write a LAMMPS deck of the direct shear test of a settled specimen.

Writes OUT/in.shear (the deck, with a comment header that explains it), OUT/data.shear
(rods, wall particles of both box halves, plate particles), OUT/plate.rigid and
OUT/export.json; the test settings come from the case file (--meta / --set) as for
`rodshear shear`. With --run, runs `lmp` on it and writes OUT/timeseries_lammps.csv in the
column names of our timeseries.csv: the record of the deck plus ratio_true and
contacts_across_plane (from the rod-rod contacts LAMMPS dumps near the shear plane),
dilatancy_rate and ratio_corrected (material.phi_uw_deg), as `rodshear shear` defines them.
Run it yourself with `lmp -in in.shear`, or in parallel with `mpirun -np 8 lmp -in in.shear`;
dem.lammps_shear.lammps_time_series(OUT) then reads the same columns.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from pipeline.case import friction_angles, load_config
from pipeline.cli_common import add_config_arguments
from pipeline.errors import ConfigError

SERIES_CSV = "timeseries_lammps.csv"


def add_arguments(parser):
    parser.add_argument("settled", help="folder written by `rodshear settle` (or its state.npz)")
    parser.add_argument("-o", "--out", required=True, help="output folder of the deck")
    parser.add_argument("--run", action="store_true", help=f"run `lmp` on the deck and write {SERIES_CSV}")
    parser.add_argument("--reference-overlaps", choices=("error", "shrink"), default="error",
                        help="reference overlaps of the settled state (no force in rodshear, repulsive in "
                             "LAMMPS): refuse them (default) or shrink those rods to remove them")
    parser.add_argument("--np", type=int, default=1, metavar="N", help="MPI processes for --run (mpirun -np N)")
    parser.add_argument("--wall-spacing-mm", type=float, default=None, metavar="MM",
                        help="spacing of the wall particles that line the box and the plate, mm (default: "
                             "dem.lammps_shear.WALL_SPACING_FRACTION of the smallest rod radius, 0.1 mm for "
                             "0.5 cm rods); larger is bumpier and cheaper")
    add_config_arguments(parser)


def _write_csv(path: Path, series: dict) -> None:
    import numpy as np

    from dem import io as dem_io
    from dem.lammps_shear import TIMESERIES_COLUMNS

    cols = [c for c in TIMESERIES_COLUMNS if c != "step"]
    data = np.column_stack([series[c] for c in cols])
    dem_io.atomic_write(path, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(cols), comments="",
                                                      fmt="%.10g"))


def run(args) -> int:
    from dem.io import LOCK_FILE
    from pipeline.model_stages import contact_law, load_settled
    from pipeline.stages import hold_folder

    cfg = load_config(args.meta, args.set)
    phis = friction_angles(cfg)
    loaded, app, path = load_settled(args.settled)
    law = contact_law(cfg, phis[0])
    out = Path(args.out)
    spacing = args.wall_spacing_mm
    if spacing is not None and not (spacing > 0 and math.isfinite(spacing)):
        raise ConfigError(f"--wall-spacing-mm must be > 0, got {spacing!r}; try 0.1")
    # held like the other commands' folders: a second export (or run of the deck) into it is
    # refused. The deck's checks run inside the export, after the folder is made, so a
    # refused export takes away a folder it made that holds only the lock.
    created = not out.exists()
    try:
        with hold_folder(out):
            return _export(args, cfg, phis, loaded, app, path, law, out, spacing)
    except BaseException:
        if created and out.is_dir() and [p.name for p in out.iterdir()] == [LOCK_FILE]:
            (out / LOCK_FILE).unlink()
            out.rmdir()
        raise


def _export(args, cfg, phis, loaded, app, path, law, out, spacing) -> int:
    from dem.lammps_shear import export_shear_deck, run_shear_deck
    from dem.shear import git_revision, versions
    from pipeline.stages import write_json

    t = cfg["test"]
    info = export_shear_deck(loaded.state, app, law, out, rate=t["rate_m_per_s"], x_max=t["x_max_m"],
                             surcharge_Pa=t["surcharge_Pa"], dt=t["dt_s"], record_every=t["record_every_m"],
                             ramp=t["ramp_m"], reference_overlaps=args.reference_overlaps,
                             wall_spacing=None if spacing is None else spacing * 1e-3,
                             phi_uw_deg=cfg["material"]["phi_uw_deg"])
    record = {"stage": "export-lammps", "settled": str(path), "config": cfg, "phi_mu_deg": phis[0],
              "export": {k: (str(v) if isinstance(v, Path) else v) for k, v in info.items()},
              "versions": versions(), "git_revision": git_revision()}
    if len(phis) > 1:
        print(f"note: material.phi_mu_deg lists {phis}; the deck uses the first, {phis[0]} deg")
    print(
        f"wrote {info['deck']} for {info['n_rods']} rods, {info['n_lower']} + {info['n_upper']} box and "
        f"{info['n_plate']} plate particles (spacing {info['wall_spacing_m'] * 1e3:.3g} mm, bumps "
        f"{info['bump_height_m'] * 1e6:.2g} um): {info['n_steps']} steps of {info['dt_s']:.3g} s to x = "
        f"{t['x_max_m'] * 100:.3g} cm; tangential history of {info['history_dropped']} contacts not carried over"
        + (f"; {info['shrunk_rods']} rods shrunk by up to {info['max_shrink_m'] * 1e6:.2g} um for reference overlaps"
           if info["shrunk_rods"] else "")
    )
    write_json(out / "export.json", record)
    if args.verbose_json:
        print(json.dumps(record["export"], indent=2, sort_keys=True))
    if args.run:
        import numpy as np

        res = run_shear_deck(out, processes=args.np)
        _write_csv(out / SERIES_CSV, res)
        record["lammps"] = {"wall_time_s": res["wall_time_s"], "version": res["version"], "processes": args.np}
        peak = float(max(res["ratio_apparent"][1:])) if len(res["ratio_apparent"]) > 1 else float("nan")
        peak_t = float(np.nanmax(res["ratio_true"][1:])) if np.isfinite(res["ratio_true"][1:]).any() else float("nan")
        print(f"LAMMPS ran in {res['wall_time_s']:.1f} s ({res['version']}): peak (t/s)_a {peak:.3f}, "
              f"(t/s)_t {peak_t:.3f} -> {out / SERIES_CSV}")
        write_json(out / "export.json", record)
    return 0
