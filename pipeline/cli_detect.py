"""Detect the rods of a specimen photo and write one CSV row per rod.

Writes PARTICLES.csv (id, x_px, y_px, r_px, x_m, y_m, r_m, size_class, marker_deg,
quality, ...), a summary beside it (PARTICLES.summary.txt and .json: count per class,
mass ratio, overlaps and gaps between fitted neighbours) and, with --overlay, a PNG of
the fitted circles on the photo.  Flags win over the case file given with --meta.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from imaging.errors import ImagingError
from pipeline.errors import ConfigError

log = logging.getLogger(__name__)


def _floats(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def _lens(text: str):
    """``--distortion``: k1[,k2], or the word auto (found from the box's straight edges)."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return _floats(text)
    except argparse.ArgumentTypeError:
        return text  # refused in one line by _settings


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("photo", help="specimen photo (PNG, JPEG or TIFF; read by content)")
    p.add_argument("-o", "--output", required=True, help="particles CSV to write")
    p.add_argument("--px-per-cm", type=float, default=None, help="image scale [px/cm]; default: from the box's inner width")
    p.add_argument("--meta", default=None, help="case file (TOML) with [imaging] and [apparatus] settings")
    sizes = p.add_mutually_exclusive_group()
    sizes.add_argument("--diameters-cm", type=_floats, default=None, help="nominal rod diameters [cm], e.g. 0.5,0.9")
    sizes.add_argument("--free-sizes", action="store_true", default=None, help="rods of any size (no nominal list)")
    p.add_argument("--distortion", type=_lens, default=None,
                   help="radial lens coefficients k1[,k2], or auto: k1 that straightens the box's floor and walls")
    p.add_argument("--roi", type=_floats, default=None, help="specimen region x0,y0,x1,y1 [px] (default: found)")
    p.add_argument("--box-width-cm", type=float, default=None, help="inner width of the box [cm] (default 20 or the case file)")
    p.add_argument("--overlay", default=None, help="PNG to draw the fitted circles on")
    p.add_argument("--mirror", action="store_true", default=None,
                   help="mirror the photo left-right, for a lower half that moves to the left (imaging.mirror)")


def _settings(args) -> dict:
    from pipeline.case import load_config

    cfg = load_config(args.meta)
    img, app = cfg["imaging"], cfg["apparatus"]
    s = {
        "px_per_cm": img["px_per_cm"],
        "diameters_cm": list(img["diameters_cm"]),
        "free_sizes": bool(img["free_sizes"]),
        "distortion": img["distortion"] if isinstance(img["distortion"], str) else list(img["distortion"]),
        "roi_px": img["roi_px"],
        "box_width_m": float(app["width_m"]),
        "mirror": bool(img["mirror"]),
    }
    if args.px_per_cm is not None:
        s["px_per_cm"] = args.px_per_cm
    if args.diameters_cm is not None:
        s["diameters_cm"], s["free_sizes"] = args.diameters_cm, False
    if args.free_sizes:
        s["free_sizes"] = True
    if args.distortion is not None:
        s["distortion"] = args.distortion
    if args.roi is not None:
        s["roi_px"] = args.roi
    if args.mirror:
        s["mirror"] = True
    if args.box_width_cm is not None:
        s["box_width_m"] = args.box_width_cm / 100.0
    if s["px_per_cm"] is not None and not s["px_per_cm"] > 0:
        raise ConfigError(f"--px-per-cm must be positive, got {s['px_per_cm']}")
    if isinstance(s["distortion"], str) and s["distortion"] != "auto":
        raise ConfigError(f"--distortion takes k1 or k1,k2 (numbers) or auto, got {s['distortion']!r}")
    if not isinstance(s["distortion"], str) and len(s["distortion"]) not in (1, 2):
        raise ConfigError(f"--distortion takes k1 or k1,k2, got {len(s['distortion'])} values")
    if s["roi_px"] is not None and len(s["roi_px"]) != 4:
        raise ConfigError(f"--roi takes x0,y0,x1,y1, got {len(s['roi_px'])} values")
    if not s["box_width_m"] > 0:
        raise ConfigError(f"--box-width-cm must be positive, got {s['box_width_m'] * 100}")
    return s


def run(args) -> int:
    from imaging.detect import detect, format_summary
    from imaging.io import read_image
    from pipeline.case import detect_options

    s = _settings(args)
    out = Path(args.output)
    if out.exists() and out.is_dir():
        raise ImagingError(f"output path is a folder: {out}; give a file name such as particles.csv")
    image = read_image(args.photo, mirror=s["mirror"])
    res = detect(image, **detect_options(s, s["box_width_m"], image.shape[1]))
    text = format_summary(res.summary)
    for line in text.splitlines():
        log.info("%s", line)
    # outputs: everything is computed first, then written atomically, CSV last
    res.write_outputs(out, image, args.overlay or None)
    print(f"{len(res)} rods -> {out}")
    return 0
