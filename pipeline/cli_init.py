"""Start a case folder from its photos: write CASE_DIR/case.toml for `rodshear run`.

The photos are put in the order they were taken (the EXIF time, else their names); the
first is the photo before shearing. Its rods are detected (the scale given with --set
imaging.px_per_cm=..., or measured from the box's inner width, apparatus.width_m) and tracked
into each later photo; how far the lower half's rods moved is written beside it as a check.
Each later photo's x_m, the shear displacement from the apparatus, is left as nan for you to
fill in: `rodshear run` refuses the case until then. Keys given with --set are written too.
"""

from __future__ import annotations


def add_arguments(parser):
    parser.add_argument("case", help="case folder holding the photos of the test")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="a case key to write and to measure with (repeatable), e.g. --set imaging.px_per_cm=40")
    parser.add_argument("--no-measure", action="store_true", help="write the file without detecting and tracking")
    parser.add_argument("--force", action="store_true", help="replace an existing case.toml")


def run(args) -> int:
    from pipeline.init_case import init_case, tracked_text

    res = init_case(args.case, args.set, measure=not args.no_measure, force=args.force)
    print(f"{res['path']}: photo before shearing {res['before']}, {len(res['during'])} during shearing "
          f"(ordered by {res['order']})")
    if res["scale"]:
        print(f"  {res['before']}: {res['scale']['n_rods']} rods at {res['scale']['px_per_cm']:.3f} px/cm")
    for name, item in zip(res["during"], res["photos"]):
        if item:
            print(f"  {name}: {tracked_text(item)}")
    if res["during"]:
        print(f"fill in each photo's x_m (metres, from the apparatus), then: rodshear run {args.case}")
    else:
        print(f"no photo during shearing: the run models the test and compares none; rodshear run {args.case}")
    return 0
