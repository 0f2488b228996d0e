"""Benchmark of :func:`imaging.track.track` on renderer photo pairs of a direct-shear step.

``python -m imaging.bench_track [--seeds 0 1] [--scales 30 60] [--shift-cm 0.4]
[--no-marker-frac 0]`` prints, per pair: rods in the first photo, rods detected (with
a truth partner within 3 px), links, tracking recall (correct links / detected rods),
wrong links (off by > 1 px), displacement RMSE [px, length of the error vector] and
rotation RMSE [deg] over the correct links, links whose marker reading disagrees with
the correlation by > 3 deg, and the seconds per pair (detection and tracking).

The synthetic step (:func:`shear_step_pair`) is also used by ``tests/test_track.py``:
the lower half's rods move rigidly by the shear displacement, the upper half's stay, the
rods of a band about the shear plane take an intermediate, jittered displacement, the
upper half rises by a tenth of the shear displacement (dilatancy), and the rods near the
plane are then pushed apart where they would overlap (residual overlaps <~0.1 mm); every rod turns by a random angle (uniform
within ``+-max_rot_deg``) and keeps its face texture (same ``texture_seed``).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from imaging.packing import bidisperse_packing
from imaging.render import RenderOptions, RenderResult, render_specimen


@dataclass
class Pair:
    """Two rendered photos and the truth of the step between them."""

    before: RenderResult
    after: RenderResult
    #: truth displacement in the photo (after - before), px, shape (N, 2)
    d_px: np.ndarray
    #: truth rotation, degrees CCW, shape (N,)
    dtheta_deg: np.ndarray
    #: shear displacement of the lower half, m
    shift_m: float


def _relax(xy, r, movable, n_iter=400):
    """Push overlapping discs apart (only `movable` ones move)."""
    xy = xy.copy()
    rmax = float(r.max())
    for _ in range(n_iter):
        tree = cKDTree(xy)
        pairs = tree.query_pairs(2 * rmax, output_type="ndarray")
        if len(pairs) == 0:
            break
        i, j = pairs[:, 0], pairs[:, 1]
        d = xy[j] - xy[i]
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
        ov = r[i] + r[j] - dist
        hit = ov > 1e-4 * rmax
        if not hit.any():
            break
        i, j, d, dist, ov = i[hit], j[hit], d[hit], dist[hit], ov[hit]
        u = d / dist[:, None]
        mi, mj = movable[i].astype(float), movable[j].astype(float)
        tot = np.maximum(mi + mj, 1e-12)
        push = np.zeros_like(xy)
        np.add.at(push, i, -(u * (ov * mi / tot)[:, None]) * 0.9)
        np.add.at(push, j, (u * (ov * mj / tot)[:, None]) * 0.9)
        xy += push
    return xy


def shear_step_pair(seed: int = 0, px_per_cm: float = 60.0, shift_m: float = 0.004, *, max_rot_deg: float = 15.0,
                    no_marker_frac: float = 0.0, width_m: float = 0.20, height_m: float = 0.10,
                    lower_depth_m: float = 0.05, zone_m: float = 0.012, options: dict | None = None) -> Pair:
    """Render a photo before and after a direct-shear step, with the truth of every rod.

    Parameters
    ----------
    seed : int
        Seed of the packing, the step, the textures and the camera noise.
    px_per_cm : float
        Scale of both photos [px/cm].
    shift_m : float
        Shear displacement of the lower half along +x [m].
    max_rot_deg : float
        Rotations are uniform in ``[-max_rot_deg, max_rot_deg]`` [deg].
    no_marker_frac : float
        Fraction of rods without a painted marker (rotation from texture only).
    width_m, height_m, lower_depth_m : float
        Box width, specimen height and height of the shear plane [m].
    zone_m : float
        Thickness of the band about the shear plane whose rods move partly [m].
    options : dict, optional
        Extra :class:`imaging.render.RenderOptions` fields for both photos.

    Returns
    -------
    Pair
    """
    rng = np.random.default_rng(seed)
    pk = bidisperse_packing(width_m=width_m, height_m=height_m, rng=rng)
    xy0, r = pk.xy_m, pk.r_m
    n = len(r)
    marker0 = rng.uniform(0.0, 360.0, n)
    marker0[rng.uniform(size=n) < no_marker_frac] = np.nan
    orient0 = rng.uniform(0.0, 360.0, n)
    tex_seed = rng.integers(0, 2**62, n)
    # the step: rigid lower half, upper half lifted by the dilatancy (a tenth of the
    # shear displacement), a graded and jittered band between them; overlaps are then
    # relaxed by moving the rods near the shear plane only
    t = np.clip(0.5 - (xy0[:, 1] - lower_depth_m) / zone_m, 0.0, 1.0)
    zone = (t > 0) & (t < 1)
    lift = 0.1 * abs(shift_m)
    d = np.zeros((n, 2))
    d[:, 0] = shift_m * t
    d[:, 1] = lift * (1.0 - t)
    d[zone] += rng.normal(0.0, 0.1 * abs(shift_m) + 1e-5, (int(zone.sum()), 2))
    movable = np.abs(xy0[:, 1] - lower_depth_m) < 2.5 * zone_m
    xy1 = _relax(xy0 + d, r, movable)
    dth = rng.uniform(-max_rot_deg, max_rot_deg, n)
    kw = dict(options or {})
    kw.setdefault("px_per_cm", px_per_cm)
    common = dict(box_width_m=width_m, lower_depth_m=lower_depth_m, texture_seed=tex_seed, size_class=pk.size_class)
    before = render_specimen(xy0, r, marker0, options=RenderOptions(**kw), rng=rng, orientation_deg=orient0, **common)
    kw_after = dict(kw, lower_shift_m=shift_m)
    # the plate and the upper half of the photo keep their size: the plate top is fixed
    kw_after.setdefault("plate_y_m", before.plate_y_m + lift)
    after = render_specimen(xy1, r, marker0 + dth, options=RenderOptions(**kw_after), rng=rng,
                            orientation_deg=orient0 + dth, **common)
    if after.image.shape != before.image.shape:
        # the canvas grows with the lower half's shift; crop to the first photo's frame
        h, w = before.image.shape[:2]
        after.image = np.ascontiguousarray(after.image[:h, :w])
        after.jpeg_bytes = None  # the stored JPEG is of the uncropped frame
    d_px = np.column_stack([after.truth["x_px"] - before.truth["x_px"], after.truth["y_px"] - before.truth["y_px"]])
    return Pair(before=before, after=after, d_px=d_px, dtheta_deg=dth, shift_m=shift_m)


def evaluate(pair: Pair, res, match_tol_px: float = 3.0, wrong_tol_px: float = 1.0) -> dict:
    """Compare a :class:`imaging.track.TrackResult` with the truth of `pair`.

    Rods of the result are matched to truth rods by their first-photo centre (within
    `match_tol_px`); a link is wrong if its displacement is off by more than
    `wrong_tol_px` (a jump onto another rod is >= one small diameter).

    Returns
    -------
    dict
        ``n_truth, n_rods, n_matched, n_linked, n_wrong, recall, rmse_px, rmse_deg``.
    """
    tr = np.column_stack([pair.before.truth["x_px"], pair.before.truth["y_px"]])
    dist, j = cKDTree(tr).query(res.xy0_px)
    matched = dist < match_tol_px
    ok = res.linked & matched
    err = res.d_px - pair.d_px[j]
    en = np.hypot(err[:, 0], err[:, 1])
    wrong = ok & ~(en <= wrong_tol_px)
    good = ok & ~wrong
    eth = res.dtheta_deg - pair.dtheta_deg[j]
    eth = 180.0 - np.mod(180.0 - eth, 360.0)
    return {
        "n_truth": int(len(tr)), "n_rods": int(len(res)), "n_matched": int(matched.sum()),
        "n_linked": int(res.linked.sum()), "n_wrong": int(wrong.sum()) + int(np.sum(res.linked & ~matched)),
        "recall": float(good.sum() / max(matched.sum(), 1)),
        "rmse_px": float(np.sqrt(np.mean(err[good] ** 2) * 2)) if good.any() else float("nan"),
        "rmse_deg": float(np.sqrt(np.mean(eth[good] ** 2))) if good.any() else float("nan"),
    }


def _main(argv=None) -> int:
    from imaging.track import detect_rods, track

    p = argparse.ArgumentParser(prog="python -m imaging.bench_track", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--scales", type=float, nargs="+", default=[30.0, 60.0])
    p.add_argument("--shift-cm", type=float, default=0.4)
    p.add_argument("--no-marker-frac", type=float, default=0.0)
    args = p.parse_args(argv)
    print(f"{'px/cm':>6} {'seed':>4} {'rods':>5} {'det':>5} {'linked':>6} {'recall':>7} {'wrong':>5} "
          f"{'rmse_px':>8} {'rmse_deg':>8} {'mk_dis':>6} {'det_s':>6} {'track_s':>7}")
    for s in args.scales:
        for seed in args.seeds:
            pair = shear_step_pair(seed, s, args.shift_cm / 100.0, no_marker_frac=args.no_marker_frac)
            t0 = time.perf_counter()
            rods, _det = detect_rods(pair.before.image, px_per_cm=s)
            t1 = time.perf_counter()
            res = track(pair.before.image, pair.after.image, rods, px_per_cm=s)
            t2 = time.perf_counter()
            m = evaluate(pair, res)
            print(f"{s:6.0f} {seed:4d} {m['n_truth']:5d} {m['n_matched']:5d} {m['n_linked']:6d} {m['recall']:7.4f} "
                  f"{m['n_wrong']:5d} {m['rmse_px']:8.4f} {m['rmse_deg']:8.3f} {res.summary['n_marker_disagrees']:6d} "
                  f"{t1 - t0:6.2f} {t2 - t1:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
