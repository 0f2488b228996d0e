"""Checks of a tracked photo shared by ``rodshear run`` and ``rodshear track``: did the
lower half move by the photo's ``x_m``, and how did the camera itself move.

* :func:`lower_half_shift` and :func:`shift_note`: the median horizontal displacement of
  the rods well inside the lower half against ``x_m``, and the warning where they differ
  (swapped photos, a mistyped ``x_m``, a photo upside down or mirrored, a camera bump).
* :func:`camera_mask` and :func:`camera_note`: the region the camera's own motion is
  measured on (``imaging.correct_camera_motion``) and one line on what was found.
"""

from __future__ import annotations

import numpy as np

#: the lower half's displacement tracked in a photo may differ from its x_m by this share
#: (renderer laboratory: its rods lag the box by 2-3 %) before the run warns
SHIFT_MISMATCH_FRAC = 0.25


def lower_half_shift(res, table: dict, lower_depth_m: float) -> float:
    """Median horizontal displacement [m] of the linked rods well inside the lower half
    (centres a largest diameter below the shear plane) in a tracked photo; NaN if none.

    ``res`` is the photo's :class:`imaging.track.TrackResult`, ``table`` the particle
    table of the photo before (:func:`pipeline.model_stages.read_particle_table`)."""
    ids = table["id"] if "id" in table else np.arange(len(table["y_m"]))  # as rods_from_table numbers them
    y_of = dict(zip(np.asarray(ids).astype(int).tolist(), np.asarray(table["y_m"], float).tolist()))
    margin = 2.0 * float(np.max(table["r_m"]))
    y = np.array([y_of.get(int(i), np.nan) for i in res.ids])
    deep = res.linked & (y < lower_depth_m - margin) & np.isfinite(res.d_m[:, 0])
    return float(np.median(res.d_m[deep, 0])) if deep.any() else float("nan")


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
