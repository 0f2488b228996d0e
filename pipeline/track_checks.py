"""Checks of a tracked photo shared by ``rodshear run`` and ``rodshear track``: did the
lower half move by the photo's ``x_m``, and how did the camera itself move.

* :func:`lower_half`: two measures of a photo's lower half. The median horizontal
  displacement of the rods well inside it, which :func:`shift_note` holds against ``x_m``
  (swapped photos, a mistyped ``x_m``, a photo upside down or mirrored, a camera bump); and
  the change of the distances between them, which :func:`scale_note` warns about: the
  lower half moves as one body, so they keep their length unless the photo's scale changed
  (a zoom or a refocus between the photos). :func:`tracking_notes` gives both warnings.
* :func:`detection_table`: the particle-table columns these read, from a detection.
* :func:`camera_mask` and :func:`camera_note`: the region the camera's own motion is
  measured on (``imaging.correct_camera_motion``) and one line on what was found.
"""

from __future__ import annotations

import numpy as np

#: the lower half's displacement tracked in a photo may differ from its x_m by this share
#: (renderer laboratory: its rods lag the box by 2-3 %) before the run warns
SHIFT_MISMATCH_FRAC = 0.25
#: the distances between the lower half's rods may change by this share before the run warns
#: of a changed scale. The lower half is not quite rigid: the nine sample photos read -0.12 to
#: +0.01 %, the test case's photos (a 10 cm box) down to -0.15 %; a photo scaled by 1.003
#: reads 0.28 %, by 1.01 0.99 %
SCALE_CHANGE_WARN = 5e-3
#: rods of the lower half used for the scale (evenly chosen where there are more)
SCALE_MAX_RODS = 600


def _deep_lower(res, table: dict, lower_depth_m: float):
    """Linked rods well inside the lower half (centres a largest diameter below the shear
    plane): their positions in the photo before [m] and their displacements."""
    ids = table["id"] if "id" in table else np.arange(len(table["y_m"]))  # as rods_from_table numbers them
    pos = {int(i): (float(x), float(y)) for i, x, y in zip(np.asarray(ids), table["x_m"], table["y_m"])}
    margin = 2.0 * float(np.max(table["r_m"]))
    xy0 = np.array([pos.get(int(i), (np.nan, np.nan)) for i in res.ids]).reshape(-1, 2)
    deep = res.linked & (xy0[:, 1] < lower_depth_m - margin) & np.isfinite(res.d_m).all(axis=1)
    return xy0[deep], res.d_m[deep], margin


def detection_table(rods, det) -> dict:
    """The particle-table columns :func:`lower_half` reads (``id``, ``x_m``, ``y_m``,
    ``r_m``), from :func:`imaging.track.detect_rods`'s rods and detection."""
    return {"id": rods.ids, "x_m": det.xy_m[:, 0], "y_m": det.xy_m[:, 1], "r_m": det.r_m}


def _median_dx(d: np.ndarray) -> float:
    return float(np.median(d[:, 0])) if len(d) else float("nan")


def _scale(xy0: np.ndarray, d: np.ndarray, margin: float) -> float:
    if len(xy0) > SCALE_MAX_RODS:
        keep = np.linspace(0, len(xy0) - 1, SCALE_MAX_RODS).round().astype(int)
        xy0, d = xy0[keep], d[keep]
    i, j = np.triu_indices(len(xy0), 1)
    before = np.hypot(*(xy0[i] - xy0[j]).T)
    after = np.hypot(*((xy0[i] + d[i]) - (xy0[j] + d[j])).T)
    far = before > 5.0 * margin
    return float(np.median(after[far] / before[far]) - 1.0) if np.count_nonzero(far) >= 10 else float("nan")


def lower_half(res, table: dict, lower_depth_m: float) -> dict:
    """Both measures of a tracked photo's lower half, as its ``photos`` item keeps them:
    ``lower_half_dx_m``, the median horizontal displacement [m] of the linked rods well
    inside the lower half (centres a largest diameter below the shear plane), and
    ``lower_half_scale``, the median relative change of the distances between them from the
    photo before (pairs farther apart than ten largest radii; 0.003 = 0.3 %); NaN where too
    few. ``res`` is the photo's :class:`imaging.track.TrackResult`, ``table`` the particle
    table of the photo before (:func:`pipeline.model_stages.read_particle_table`)."""
    xy0, d, margin = _deep_lower(res, table, lower_depth_m)
    return {"lower_half_dx_m": _median_dx(d), "lower_half_scale": _scale(xy0, d, margin)}


def scale_note(item: dict) -> str | None:
    """A warning where the distances between the lower half's rods changed: the camera's
    zoom or distance changed between the photos; None where they kept their length."""
    s = item.get("lower_half_scale", float("nan"))
    if not np.isfinite(s) or abs(s) <= SCALE_CHANGE_WARN:
        return None
    return (f"photo {item['file']}: the distances between the lower half's rods are {100 * abs(s):.2f} % "
            f"{'larger' if s > 0 else 'smaller'} than in the photo before, though it moves as one body: the "
            "camera's zoom or distance changed between the photos (autofocus? a refocus?), which moves every track "
            "by that share of its distance from the photo's centre; fix the focus and zoom")


def tracking_notes(item: dict) -> list[str]:
    """The warnings of a tracked photo's ``photos`` item: its lower half's shift and scale."""
    return [n for n in (shift_note(item), scale_note(item)) if n]


def shift_note(item: dict) -> str | None:
    """A warning where a photo's tracked lower half did not move by its ``x_m`` (photos
    swapped, x_m mistyped, or the box sheared the other way); None where it did."""
    x, dx = item["x_m"], item.get("lower_half_dx_m", float("nan"))
    if not (x > 0 and np.isfinite(dx)) or abs(dx - x) <= SHIFT_MISMATCH_FRAC * x:
        return None
    if abs(dx + x) <= SHIFT_MISMATCH_FRAC * x:
        return (f"photo {item['file']}: the lower half moved {dx * 1e3:.2f} mm in it, to the left, but the model's "
                "moves to the right: set imaging.mirror = true to mirror the photos (a camera behind the box, or a "
                "box that shears leftwards)")
    return (f"photo {item['file']}: the lower half moved {dx * 1e3:.2f} mm in it, but its x_m is {x * 1e3:.2f} mm: "
            "check the photos' x_m (swapped photos? a photo upside down? the box sheared the other way?) and whether "
            "the camera moved (imaging.correct_camera_motion)")


def camera_mask(cfg: dict, shape, rods):
    """The fixed region the camera's motion is measured on (:func:`imaging.track.upper_box_mask`),
    or None where ``imaging.correct_camera_motion`` is off."""
    if not cfg["imaging"]["correct_camera_motion"]:
        return None
    from imaging.track import upper_box_mask

    return upper_box_mask(shape[:2], rods, cfg["apparatus"]["lower_depth_m"])


def camera_note(camera: dict) -> str:
    """One line on the camera's motion of a tracked photo (``TrackResult.summary["camera"]``)."""
    if not camera["measured"]:
        return f"the camera's motion could not be measured ({camera['note']}); the tracks are not corrected for it"
    return (f"the camera moved by ({camera['dx_px']:.2f}, {camera['dy_px']:.2f}) px and turned by "
            f"{camera['rot_deg']:.3f} deg since the photo before shearing; removed from the tracks")
