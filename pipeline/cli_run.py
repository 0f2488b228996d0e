"""Run the whole chain on a case folder: detect, settle, shear, track, compare, figures, report.

With no case folder it runs the shipped sample case (sample_images/case1). A re-run skips
stages whose inputs and settings are unchanged (--force redoes them); an interrupted run
resumes.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.cli_common import progress_bar

SAMPLE_CASE = Path(__file__).resolve().parents[1] / "sample_images" / "case1"


def add_arguments(parser):
    parser.add_argument("case", nargs="?", help="case folder with case.toml and photos (default: the sample case)")
    parser.add_argument("-o", "--out", default=None, help="output folder (default: out/<case name>)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a case-file key (repeatable)")
    parser.add_argument("--force", action="store_true", help="redo every stage")
    parser.add_argument("--vector", action="store_true", help="also write SVG figures")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from pipeline.run_case import run_case

    case = Path(args.case) if args.case else SAMPLE_CASE
    # the resolved name: "rodshear run .." must not write into out/.. (the current folder)
    out = Path(args.out) if args.out else Path("out") / (case.resolve().name or "case")

    def bars(name, total, unit):
        return progress_bar(name, total=total, unit=unit, enabled=not args.quiet)

    summary = run_case(case, out, overrides=args.set, force=args.force, vector=args.vector, progress_factory=bars)
    for st in summary["stages"]:
        print(f"  {st['name']:<14} {st['status']:<8} {st['wall_time_s']:7.1f} s  -> {st['folder']}")
    for w in summary["warnings"]:
        print(f"warning: {w}")
    print(f"done in {summary['wall_time_s']:.1f} s; report: {out / 'report.html'}")
    return 0
