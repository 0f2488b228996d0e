"""Fit model parameters (e.g. the interparticle friction angle) so that the simulated
(τ/σ)_a–x and y–x curves match the case's apparatus record (apparatus.csv).

Example: rodshear calibrate sample_images/case1 --fit material.phi_mu_deg=6:20 -o out/calib

A coarse grid over [lo, hi] (--coarse values per key) is followed by --rounds refinement
rounds that halve the step around the best value; every evaluation is a settle + shear run
on Dask (a local cluster of one single-threaded process per core, or --scheduler). The
misfit is defined in pipeline.calibrate. Results: OUT/calibration.json (best value, misfit,
every evaluation), OUT/calibration.csv, OUT/calibration.png/.pdf. A re-run reuses finished
evaluations. Exit code 0 when every evaluation succeeded, 1 when any failed (listed on
stderr; the best of the others is still reported), 2 on bad input or without Dask
(install rodshear[cluster]).
"""

from __future__ import annotations

import sys
from pathlib import Path


def add_arguments(parser):
    from pipeline.cli_common import add_cluster_arguments

    from pipeline.calibrate import DEFAULT_COARSE, DEFAULT_ROUNDS

    parser.add_argument("case", metavar="CASE_DIR", help="case folder with case.toml, photos and apparatus.csv")
    parser.add_argument("--fit", action="append", default=[], required=True, metavar="SECTION.KEY[=LO:HI]",
                        help="a key to fit and its range (repeatable), e.g. material.phi_mu_deg=6:20")
    parser.add_argument("-o", "--out", required=True, help="output folder")
    add_cluster_arguments(parser, per="evaluation")
    parser.add_argument("--coarse", type=int, default=DEFAULT_COARSE,
                        help=f"grid values per key of the coarse search (default {DEFAULT_COARSE})")
    parser.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS,
                        help=f"refinement rounds, each halving the step (default {DEFAULT_ROUNDS})")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from pipeline.calibrate import calibrate, parse_fit
    from pipeline.cli_common import progress_bar
    from pipeline.cli_sweep import quiet_dask
    from pipeline.errors import ConfigError
    from pipeline.sweep import EXIT_RUN_FAILED, canonical_key, format_value

    quiet_dask(args)
    fit: dict = {}
    for text in args.fit:
        name, rng = parse_fit(text)
        if any(canonical_key(n, "--fit") == canonical_key(name, "--fit") for n in fit):
            raise ConfigError(f"--fit: '{name}' is given twice; give it once with its range")
        fit[name] = rng
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    planned = args.coarse ** len(fit) + 2 * len(fit) * max(args.rounds, 0)
    with progress_bar("evaluations", total=planned, unit="runs", enabled=not args.quiet) as bar:
        def progress(done, total, values, result):
            bar.to(done)
            if not result["ok"]:
                params = " ".join(f"{k}={format_value(v)}" for k, v in values.items())
                print(f"rodshear calibrate: evaluation failed: {params}: {result['stage']}: {result['error']}",
                      file=sys.stderr)

        res = calibrate(Path(args.case), fit, Path(args.out), overrides=args.set, scheduler=args.scheduler,
                        workers=args.workers, coarse=args.coarse, rounds=args.rounds, progress=progress)
    best = ", ".join(f"{n} = {format_value(v)} (± {res['resolution'][n]:.3g})" for n, v in res["best"].items())
    print(f"best fit: {best}; misfit {res['misfit']:.4g} after {res['n_evaluations']} evaluations "
          f"in {res['wall_time_s']:.1f} s")
    if res["parabolic_estimate"] is not None:
        print(f"parabola through the best three: {res['parabolic_estimate']:.4g}")
    # a best value on the range's edge, or a flat misfit, is logged as a warning by calibrate()
    print(f"results: {res['json']}")
    return EXIT_RUN_FAILED if res["failed"] else 0
