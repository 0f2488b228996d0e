"""Start a case folder from its photos: the ``case.toml`` that ``rodshear run`` reads.

The photos in the folder are put in the order they were taken (the EXIF time where every
photo has one, else their names); the first is the photo before shearing. Its rods are
detected (with the scale given, or measured from the box's inner width) and tracked into
each later photo, and how far the lower half's rods moved is written beside that photo as
a check. The shear displacement ``x_m`` of each later photo is not guessed: it comes from
the apparatus (the lower half's rods lag the box by a few per cent), so it is written as
``nan`` and ``rodshear run`` refuses the case until it is filled in.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from pipeline.case import SCHEMA, load_config, parse_override
from pipeline.errors import ConfigError

log = logging.getLogger(__name__)

#: File suffixes taken for photos (case-insensitive).
PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")
CASE_FILE = "case.toml"


def _taken_at(path: Path) -> str | None:
    """EXIF DateTimeOriginal (else DateTime) of a photo, "YYYY:MM:DD HH:MM:SS", or None."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            exif = im.getexif()
            when = exif.get_ifd(0x8769).get(0x9003) or exif.get(0x0132)
    except Exception:  # not readable by Pillow, or no EXIF: ordered by name
        return None
    return str(when).strip() if when else None


def photo_order(folder) -> tuple[list[Path], str]:
    """The photos of a case folder in the order they were taken, and how it was told
    ("the time each was taken (EXIF)" or "their names")."""
    folder = Path(folder)
    photos = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES),
                    key=lambda p: p.name)
    times = [_taken_at(p) for p in photos]
    if photos and all(times) and len(set(times)) == len(times):
        return [p for _, p in sorted(zip(times, photos))], "the time each was taken (EXIF)"
    return photos, "their names"


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if isinstance(value, (int,)):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    raise ConfigError(f"cannot write {value!r} to a case file")


def measure_photos(before: Path, later: list[Path], cfg: dict) -> tuple[dict, list[dict]]:
    """Detect the rods of ``before`` and track them into each of ``later``.

    Returns the detection's scale (``px_per_cm``, ``scale_source``, ``n_rods``) and, per
    later photo, ``linked``, ``rods`` and the lower half's median shift ``lower_half_dx_m``
    (or ``error``, a one-line reason it could not be tracked).
    """
    from imaging.errors import ImagingError
    from imaging.io import read_image
    from imaging.track import detect_rods, track_series
    from pipeline.case import detect_options
    from pipeline.track_checks import detection_table, lower_half

    img_cfg = cfg["imaging"]
    first = read_image(before, mirror=img_cfg["mirror"])
    rods, det = detect_rods(first, **detect_options(img_cfg, cfg["apparatus"]["width_m"], first.shape[1]))
    scale = {"px_per_cm": float(det.px_per_m) / 100.0, "scale_source": det.scale_source, "n_rods": len(det),
             "lens": det.summary["lens"]}
    table = detection_table(rods, det)
    items = []
    for path in later:
        try:
            img = read_image(path, mirror=img_cfg["mirror"])
            if img.shape[:2] != first.shape[:2]:
                raise ImagingError(f"it is {img.shape[1]}x{img.shape[0]} px, the first photo "
                                   f"{first.shape[1]}x{first.shape[0]} px")
            res = track_series(first, [img], rods)[0]
        except ImagingError as exc:
            items.append({"error": str(exc)})
            continue
        linked = int(res.linked.sum())
        items.append({"linked": linked, "rods": len(res),
                      **lower_half(res, table, cfg["apparatus"]["lower_depth_m"])})
    return scale, items


def tracked_text(item: dict) -> str:
    """What :func:`measure_photos` found in a later photo, in words ("" without measuring)."""
    if "error" in item:
        return f"could not be tracked: {item['error']}"
    if not item:
        return ""
    dx = item.get("lower_half_dx_m", float("nan"))
    moved = f"{dx * 1e3:.2f} mm" if math.isfinite(dx) else "an unknown distance"
    return f"{item['linked']} of {item['rods']} rods tracked, the lower half's rods moved {moved}"


def init_case(folder, overrides=(), measure: bool = True, force: bool = False) -> dict:
    """Write ``folder/case.toml`` for the photos in ``folder`` (module docstring).

    Parameters
    ----------
    folder : path
        The case folder, holding the photos.
    overrides : sequence of str
        ``section.key=value`` settings of the case (``--set``), written into the file and
        used for the measurement (scale, diameters, box).
    measure : bool
        Detect and track to measure the scale and the lower half's shift in each photo.
    force : bool
        Replace an existing case.toml.

    Returns
    -------
    dict
        ``path``, ``before``, ``during`` (file names), ``order`` (how the photos were
        ordered), ``scale`` and ``photos`` (:func:`measure_photos`; empty without measuring).
    """
    from pipeline.stages import write_text

    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"case folder not found: {folder}; make it and put the photos in it")
    path = folder / CASE_FILE
    if path.exists() and not force:
        raise ConfigError(f"{path} exists; edit it, or add --force to write it anew")
    photos, order = photo_order(folder)
    if not photos:
        raise ConfigError(f"{folder} holds no photo ({', '.join(PHOTO_SUFFIXES)}); put the photos of the test in it")
    cfg = load_config(None, list(overrides))
    given: dict[str, dict] = {}
    for text in overrides:
        section, key, _ = parse_override(text)
        given.setdefault(section, {})[key] = cfg[section][key]
    scale, items = measure_photos(photos[0], photos[1:], cfg) if measure else ({}, [{}] * (len(photos) - 1))

    lines = [f"# The case of the photos in this folder, written by `rodshear init` (ordered by {order}).",
             "# Every key not given here has its default: python -c \"import pipeline.case as c; print(c.describe())\"",
             "", "[photos]", f"before = {_toml(photos[0].name)}"]
    if scale:
        lines.append(f"# {scale['n_rods']} rods detected in it")
    for p, item in zip(photos[1:], items):
        lines += ["", "[[photos.during]]", f"file = {_toml(p.name)}",
                  "# x_m: the lower half's shear displacement when this photo was taken [m], from the apparatus"]
        if "error" in item:
            lines.append(f"# ({tracked_text(item)})")
        elif item:
            lines.append(f"# ({tracked_text(item)}, a few per cent less than the box)")
        lines.append("x_m = nan")
    note = None
    if scale and "px_per_cm" not in given.get("imaging", {}):
        # left out, so that every run measures it from the box as this did; a scale known
        # better (a ruler in the photo) belongs here, as does a calibrated lens distortion
        note = (f"# px_per_cm: measured from the {scale['scale_source']} in {photos[0].name}: "
                f"{scale['px_per_cm']:.3f} px/cm; give it here if known better, and the lens's `distortion`")
        given.setdefault("imaging", {})
    lens = scale.get("lens") or {}
    if lens.get("box_disagrees") and "distortion" not in given.get("imaging", {}):
        # the photo's lens bends the box: found again from the box by every run
        given.setdefault("imaging", {})["distortion"] = "auto"
        note = ((note + "\n") if note else "") + (
            f"# distortion: the box's floor and walls in {photos[0].name} are straight at k1 = {lens['box_k1']:.4f} "
            f"+- {lens['box_k1_sd']:.4f} (k2 = 0), bent without a lens correction; \"auto\" finds k1 so in every "
            "run (a checkerboard calibration of the lens is better: give its [k1, k2] here)")
    for section in SCHEMA:
        if section == "photos" or section not in given:
            continue
        lines += ["", f"[{section}]"]
        if section == "imaging" and note:
            lines.append(note)
        lines += [f"{key} = {_toml(value)}" for key, value in given[section].items()]
    write_text(path, "\n".join(lines) + "\n")
    return {"path": str(path), "before": photos[0].name, "during": [p.name for p in photos[1:]], "order": order,
            "scale": scale, "photos": items}
