"""Settle the rods of a particle table in the model box under gravity and the surcharge.

Digitisation overlaps exert no force (they become reference overlaps); the run ends at
equilibrium or fails with its diagnostics and the last state saved.
"""

from __future__ import annotations

import json

from pipeline.case import load_config
from pipeline.cli_common import add_config_arguments, progress_bar


def add_arguments(parser):
    parser.add_argument("particles", help="particles.csv from `rodshear detect`")
    parser.add_argument("-o", "--out", required=True, help="output folder (state.npz, settle_report.json, run.json)")
    add_config_arguments(parser)


def run(args) -> int:
    from pipeline.model_stages import run_settle

    cfg = load_config(args.meta, args.set)
    with progress_bar("settling", total=1.0, unit="of max time", enabled=not args.quiet) as bar:
        report = run_settle(args.particles, args.out, cfg, progress=bar.to)
    m = report["movement"]
    print(
        f"settled {report['n_rods']} rods in {report['time_s']:.3f} s simulated ({report['wall_time_s']:.1f} s): "
        f"moved mean {m['mean_mm']:.3f} mm / p95 {m['p95_mm']:.3f} mm / max {m['max_mm']:.3f} mm "
        f"({m['mean_radii']:.3f} / {m['p95_radii']:.3f} / {m['max_radii']:.3f} radii); packing fraction "
        f"{report['packing_fraction']:.3f}, coordination {report['coordination_mechanical']:.2f}; "
        f"{report['remaining_overlaps']['count']} reference overlaps remain (max "
        f"{report['remaining_overlaps']['max_m'] * 1e6:.1f} um) -> {args.out}"
    )
    if args.verbose_json:
        print(json.dumps({k: v for k, v in report.items() if k != "history"}, indent=2))
    return 0
