"""Run the model stages (settle, shear, compare) of case folders for every combination of
varied parameters, as Dask tasks.

Example: rodshear sweep sample_images/case1 --vary material.phi_mu_deg=8,12,16,20 -o out/sweep

Each --vary names a case-file key (section.key, or `seed` for run.seed) and its values,
separated by commas; every combination runs on every case. Results: OUT/sweep.csv (one row
per run), OUT/sweep_peak.png/.pdf, and each run's folder under OUT/runs/. Shared stages
(detection, and settling when no varied key affects it) run once. A re-run reuses finished
runs and resumes a killed one. Without --scheduler the tasks run on a local cluster of one
single-threaded process per core (--workers to change). Exit code 0 when every run
succeeded, 1 when any run failed (each failure is listed on stderr with its parameters), 2
on bad input or when Dask is not installed (install rodshear[cluster]).
"""

from __future__ import annotations

import sys
from pathlib import Path


def add_arguments(parser):
    from pipeline.cli_common import add_cluster_arguments

    parser.add_argument("cases", nargs="+", metavar="CASE_DIR", help="case folder(s) with case.toml and photos")
    parser.add_argument("--vary", action="append", default=[], metavar="SECTION.KEY=V1,V2,...", required=True,
                        help="a varied key and its values (repeatable), e.g. material.phi_mu_deg=8,12,16 or seed=1,2")
    parser.add_argument("-o", "--out", required=True, help="output folder")
    add_cluster_arguments(parser, per="run")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def parse_vary_options(texts) -> dict:
    """``--vary`` options -> {name: values}; ConfigError on bad syntax or a repeated key."""
    from pipeline.errors import ConfigError
    from pipeline.sweep import canonical_key, parse_vary

    vary: dict = {}
    seen: dict = {}
    for text in texts:
        name, values = parse_vary(text)
        key = canonical_key(name)
        if key in seen:
            raise ConfigError(f"--vary: '{key}' is given twice; give all its values in one --vary")
        seen[key] = name
        vary[name] = values
    return vary


def quiet_dask(args) -> None:
    """Dask's own INFO chatter (scheduler and worker start/stop) only with -vv."""
    import logging

    if getattr(args, "verbose", 0) < 2:
        try:
            import distributed  # noqa: F401  (its import sets its loggers' levels: set ours after)
        except ImportError:
            return
        for name in ("distributed", "tornado"):
            logging.getLogger(name).setLevel(logging.ERROR)


def run(args) -> int:
    from pipeline.cli_common import progress_bar
    from pipeline.errors import ConfigError
    from pipeline.sweep import EXIT_RUN_FAILED, format_value, run_sweep

    quiet_dask(args)
    vary = parse_vary_options(args.vary)
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    total = len(args.cases)
    for values in vary.values():
        total *= len(values)
    with progress_bar("runs", total=total, unit="runs", enabled=not args.quiet) as bar:
        def progress(done, n, spec, result):
            bar.to(done)
            if not result["ok"]:
                params = " ".join(f"{k}={format_value(v)}" for k, v in spec.values.items())
                print(f"rodshear sweep: run failed: {spec.case} {params}: {result['stage']}: {result['error']}",
                      file=sys.stderr)

        res = run_sweep(args.cases, vary, Path(args.out), scheduler=args.scheduler, workers=args.workers,
                        progress=progress, overrides=args.set)
    n = len(res["rows"])
    print(f"{n - res['failed']} of {n} runs ok in {res['wall_time_s']:.1f} s; table: {res['csv']}")
    for path in res["figure"]:
        print(f"figure: {path}")
    return EXIT_RUN_FAILED if res["failed"] else 0
