"""Run the direct shear test on a settled specimen.

The lower half moves at the shear rate, the upper half is fixed, the plate is free under the
surcharge; writes timeseries.csv, snapshots/, summary.json, run.json (with --vtk also vtk/, the
snapshots as a ParaView time series). Checkpoints during
the run; --resume continues an interrupted run with the same record, bit for bit.
"""

from __future__ import annotations

from pipeline.case import friction_angles, load_config
from pipeline.cli_common import add_config_arguments, progress_bar


def add_arguments(parser):
    parser.add_argument("settled", help="folder written by `rodshear settle` (or its state.npz)")
    parser.add_argument("-o", "--out", required=True, help="output folder")
    parser.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    parser.add_argument("--vtk", action="store_true",
                        help="also write the snapshots for ParaView (OUT/vtk/shear_particles.pvd, contacts, bodies)")
    add_config_arguments(parser)


def run(args) -> int:
    from pipeline.model_stages import run_shear

    cfg = load_config(args.meta, args.set)
    phis = friction_angles(cfg)
    if len(phis) > 1:
        print(f"note: material.phi_mu_deg lists {phis}; `rodshear shear` runs the first, {phis[0]} deg "
              "(`rodshear run` runs each)")
    x_max = cfg["test"]["x_max_m"]
    with progress_bar("shearing", total=x_max * 100, unit="cm", enabled=not args.quiet) as bar:
        s = run_shear(args.settled, args.out, cfg, phi_mu_deg=phis[0], resume=args.resume,
                      progress=lambda x, xm: bar.to(x * 100))
    print(
        f"sheared to x = {x_max * 100:.3g} cm in {s['wall_time_s']:.1f} s: peak (t/s)_a {s['peak_ratio_apparent']:.3f} "
        f"at x = {s['x_peak_m'] * 100:.3f} cm, residual {s['residual_ratio_apparent']:.3f}; peak (t/s)_t "
        f"{s['peak_ratio_true']:.3f}; max dy/dx {s['max_dilatancy_rate']:.3f}; RMS(corrected - true) "
        f"{s['rms_corrected_minus_true']:.3f}; energy error {s['max_energy_error']:.2e}; inertial number "
        f"{s['inertial_number']:.1e} -> {args.out}"
    )
    if args.vtk:
        from dem.shear import write_vtk

        print(f"ParaView: {write_vtk(args.out)}")
    return 0
