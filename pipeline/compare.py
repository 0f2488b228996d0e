"""Comparison of the tracked (experimental) and simulated rod motions, rod by rod.

For each photo taken during shearing, the experiment gives every linked rod's
displacement and rotation since the photo before shearing (``imaging.track``); the model
gives the same rod's (the model's discs carry the detection ids) displacement and rotation
between the start of shearing (snapshot A) and the snapshot at the photo's shear
displacement. Metrics, overall and per region (lower box, shear zone, upper box):

- ``rmse_m``: RMS of the difference vector ``d_exp - d_sim``, m;
- ``mean_angle_deg``: mean angle between the two vectors, over rods whose experimental
  displacement exceeds ``MIN_VECTOR_FRACTION`` of the median (direction is meaningless
  for a rod that did not move);
- ``correlation``: Pearson correlation of the stacked components (dx, dy) of the two fields;
- ``rotation_sign_agreement``: share of rods whose rotations have the same sign, over rods
  that turned by more than ``MIN_ROTATION_DEG`` in the experiment or the model;
- ``rotation_rmse_deg``: RMS of the rotation difference, degrees.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

#: Half-width of the shear zone around the shear plane, in large-rod diameters: the zone of
#: strong non-affine motion in 2D rod assemblies is a few diameters thick.
SHEAR_ZONE_HALF_WIDTH_D = 1.5
#: Vectors shorter than this share of the median experimental displacement are left out of
#: the mean angle.
MIN_VECTOR_FRACTION = 0.1
#: Rotations below this (degrees) in both fields are left out of the sign agreement; it is
#: some 3 times the tracking accuracy at 30 px/cm.
MIN_ROTATION_DEG = 1.0

REGIONS = ("lower", "shear", "upper")
TABLE_COLUMNS = ("id", "x_m", "y_m", "dx_exp_m", "dy_exp_m", "dtheta_exp_deg", "dx_sim_m", "dy_sim_m",
                 "dtheta_sim_deg", "region", "quality")
METRIC_COLUMNS = ("x_m", "region", "n", "rmse_m", "mean_angle_deg", "correlation", "rotation_sign_agreement",
                  "rotation_rmse_deg")


def regions_of(y_m: np.ndarray, plane_y: float, half_width: float) -> np.ndarray:
    """``"lower"``, ``"shear"`` or ``"upper"`` for each rod height (m)."""
    y = np.asarray(y_m, dtype=np.float64)
    out = np.full(y.shape, "shear", dtype=object)
    out[y < plane_y - half_width] = "lower"
    out[y > plane_y + half_width] = "upper"
    return out


def wrap_deg(a) -> np.ndarray:
    """Angles wrapped to (-180, 180]."""
    a = np.asarray(a, dtype=np.float64)
    return 180.0 - np.mod(180.0 - a, 360.0)


def model_motion(snap_a: dict, snap_x: dict) -> tuple[np.ndarray, np.ndarray]:
    """Displacements (N, 2) m and rotations (N,) deg of the model between two snapshots."""
    d = np.asarray(snap_x["xy_m"]) - np.asarray(snap_a["xy_m"])
    rot = np.degrees(np.asarray(snap_x["theta_rad"]) - np.asarray(snap_a["theta_rad"]))
    return d, rot


def compare_photo(track: dict, model_ids: np.ndarray, xy0_m: np.ndarray, d_sim: np.ndarray,
                  rot_sim_deg: np.ndarray, plane_y: float, half_width: float) -> dict:
    """Pair the tracked rods with the model's and tabulate both motions.

    Parameters
    ----------
    track : dict of ndarray
        Tracks of one photo: ``id``, ``dx_m``, ``dy_m``, ``dtheta_deg``, ``quality`` (rows
        without a justified link have NaN displacements and are left out).
    model_ids : ndarray of shape (N,)
        Rod ids of the model's discs (the detection ids).
    xy0_m : ndarray of shape (N, 2)
        Model rod positions at the start of shearing, m.
    d_sim, rot_sim_deg : ndarray
        Model displacements (N, 2), m, and rotations (N,), degrees.
    plane_y, half_width : float
        Shear-plane height and shear-zone half-width, m.

    Returns
    -------
    dict of ndarray
        The columns of :data:`TABLE_COLUMNS`, one row per rod found in both.
    """
    index = {int(k): n for n, k in enumerate(np.asarray(model_ids))}
    tid = np.asarray(track["id"]).astype(np.int64)
    ok = np.isfinite(np.asarray(track["dx_m"], dtype=float)) & np.isfinite(np.asarray(track["dy_m"], dtype=float))
    ok &= np.array([int(k) in index for k in tid], dtype=bool)
    rows = np.array([index[int(k)] for k in tid[ok]], dtype=np.int64)
    xy = xy0_m[rows]
    rot_exp = np.asarray(track["dtheta_deg"], dtype=float)[ok]
    return {
        "id": tid[ok], "x_m": xy[:, 0], "y_m": xy[:, 1],
        "dx_exp_m": np.asarray(track["dx_m"], dtype=float)[ok], "dy_exp_m": np.asarray(track["dy_m"], dtype=float)[ok],
        "dtheta_exp_deg": rot_exp, "dx_sim_m": d_sim[rows, 0], "dy_sim_m": d_sim[rows, 1],
        "dtheta_sim_deg": wrap_deg(rot_sim_deg[rows]), "region": regions_of(xy[:, 1], plane_y, half_width),
        "quality": np.asarray(track.get("quality", np.ones(tid.size)), dtype=float)[ok],
    }


def field_metrics(table: dict, mask: np.ndarray | None = None) -> dict:
    """The agreement metrics of one table (or the rows selected by ``mask``)."""
    m = np.ones(len(table["id"]), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    de = np.column_stack([table["dx_exp_m"][m], table["dy_exp_m"][m]])
    ds = np.column_stack([table["dx_sim_m"][m], table["dy_sim_m"][m]])
    re, rs = table["dtheta_exp_deg"][m], table["dtheta_sim_deg"][m]
    n = int(m.sum())
    if n == 0:
        return {"n": 0, "rmse_m": math.nan, "mean_angle_deg": math.nan, "correlation": math.nan,
                "rotation_sign_agreement": math.nan, "rotation_rmse_deg": math.nan}
    rmse = float(np.sqrt(np.mean(np.sum((de - ds) ** 2, axis=1))))
    mag_e = np.hypot(*de.T)
    mag_s = np.hypot(*ds.T)
    big = (mag_e > MIN_VECTOR_FRACTION * np.median(mag_e)) & (mag_s > 0)
    if big.any():
        cosang = np.sum(de[big] * ds[big], axis=1) / (mag_e[big] * mag_s[big])
        angle = float(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))).mean())
    else:
        angle = math.nan
    a, b = de.ravel(), ds.ravel()
    corr = float(np.corrcoef(a, b)[0, 1]) if n > 1 and a.std() > 0 and b.std() > 0 else math.nan
    turned = (np.abs(re) > MIN_ROTATION_DEG) | (np.abs(rs) > MIN_ROTATION_DEG)
    sign = float(np.mean(np.sign(re[turned]) == np.sign(rs[turned]))) if turned.any() else math.nan
    return {"n": n, "rmse_m": rmse, "mean_angle_deg": angle, "correlation": corr, "rotation_sign_agreement": sign,
            "rotation_rmse_deg": float(np.sqrt(np.mean(wrap_deg(re - rs) ** 2)))}


def metrics_rows(table: dict, x_m: float) -> list[dict]:
    """Metrics overall (``region = "all"``) and per region, one dict per row."""
    rows = [{"x_m": x_m, "region": "all", **field_metrics(table)}]
    for region in REGIONS:
        rows.append({"x_m": x_m, "region": region, **field_metrics(table, table["region"] == region)})
    return rows


def _write_csv(path: Path, columns, rows) -> None:
    from pipeline.stages import atomic_write

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(columns)
            for row in rows:
                w.writerow([f"{v:.9g}" if isinstance(v, (float, np.floating)) else v for v in row])

    atomic_write(path, write)


def write_table(path, table: dict) -> None:
    """Write a comparison table (:data:`TABLE_COLUMNS`) as CSV, atomically."""
    n = len(table["id"])
    _write_csv(Path(path), TABLE_COLUMNS, ([table[c][k] for c in TABLE_COLUMNS] for k in range(n)))


def write_metrics(path, rows: list[dict]) -> None:
    """Write metric rows (:data:`METRIC_COLUMNS`) as CSV, atomically."""
    _write_csv(Path(path), METRIC_COLUMNS, ([r[c] for c in METRIC_COLUMNS] for r in rows))


def read_table(path) -> dict:
    """Read a comparison table back (``region`` as strings)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for c in TABLE_COLUMNS:
        vals = [r[c] for r in rows]
        if c == "region":
            out[c] = np.array(vals, dtype=object)
        elif c == "id":
            out[c] = np.array(vals, dtype=np.int64)
        else:
            out[c] = np.array(vals, dtype=np.float64)
    return out
