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
    parser.add_argument("--vector", action="store_true",
                        help="also write the figures as SVG and PDF (fonts embedded as TrueType)")
    parser.add_argument("--vtk", action="store_true",
                        help="also write each shear test's snapshots for ParaView (OUT/shear_phiNN/vtk/)")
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
        why = f" ({st['reason']})" if st.get("reason") else ""
        print(f"  {st['name']:<14} {st['status']:<8} {st['wall_time_s']:7.1f} s  -> {st['folder']}{why}")
    for line in results_lines(summary):
        print(line)
    if args.vtk:
        from dem.shear import write_vtk

        for st in summary["stages"]:
            if st["name"].startswith("shear_"):
                print(f"  ParaView: {write_vtk(st['folder'])}")
    for w in summary["warnings"]:
        print(f"warning: {w}")
    print(f"done in {summary['wall_time_s']:.1f} s; report: {out / 'report.html'}")
    return 0


def results_lines(summary: dict) -> list[str]:
    """The run's main figures, one line per shear test and per compared photo (the report
    has them all): peak and residual stress ratio, dilatancy, energy balance; the camera's
    motion where it was measured and removed; correlation of the displacement fields and
    share of rotation signs that agree."""
    import json
    import math

    from pipeline.figures import read_csv_columns

    lines = []
    for st in summary["stages"]:
        folder = Path(st["folder"])
        if st["name"].startswith("shear_") and (folder / "summary.json").is_file():
            s = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
            lines.append(f"  {st['name'].replace('_', ' ')}: peak (t/s)a {s['peak_ratio_apparent']:.3f} at x = "
                         f"{s['x_peak_m'] * 1e3:.2f} mm, residual {s['residual_ratio_apparent']:.3f}, max dy/dx "
                         f"{s['max_dilatancy_rate']:.3f}, energy balance error {s['max_energy_error']:.1e} of the external work")
        elif st["name"] == "track" and (folder / "stage.json").is_file():
            from pipeline.track_checks import camera_note

            value = json.loads((folder / "stage.json").read_text(encoding="utf-8")).get("value") or {}
            lines += [f"  photo {item['file']}: {camera_note(item['camera'])}" for item in value.get("photos", [])
                      if item.get("camera", {}).get("measured")]
        elif st["name"] == "compare" and (folder / "metrics.csv").is_file():
            m = read_csv_columns(folder / "metrics.csv")
            for x in sorted(set(m["x_m"].tolist())):
                at = {str(r): k for k, r in enumerate(m["region"]) if m["x_m"][k] == x}
                if "all" not in at:
                    continue
                k = at["all"]
                if x == 0:  # a second photo before shearing: what it shows moving is the noise
                    lines.append(f"  photo at x = 0 (before shearing): the measurement's noise is "
                                 f"{m['rmse_m'][k] * 1e6:.3g} um and {m['rotation_rmse_deg'][k]:.3g} deg RMS over "
                                 f"{int(m['n'][k])} rods")
                    continue
                low = f" (lower half {m['correlation'][at['lower']]:.3f})" if "lower" in at else ""
                signs = m["rotation_sign_agreement"][k]
                lines.append(f"  photo at x = {x * 1e3:.1f} mm: displacements correlate at {m['correlation'][k]:.3f}"
                             f"{low} over {int(m['n'][k])} rods"
                             + (f", rotation signs agree for {100 * signs:.0f}%" if math.isfinite(signs) else ""))
    return (["results (all of them in the report):"] + lines) if lines else []
