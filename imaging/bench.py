"""Accuracy and speed benchmark of :func:`imaging.detect.detect` on rendered photos.

    python -m imaging.bench [--scales 30,40,60,80] [--height-cm 17] [--seed 0] [--repeat 1]
                            [--real ../shared/real_images]

For each scale a settled bidisperse packing (~900 rods for a 20 x 17 cm specimen) is
rendered with the renderer's default camera (blur, barrel distortion, vignetting,
illumination gradient, noise, JPEG), detected with the scale and the distortion
given, and compared with the truth: recall, precision, size-class errors, centre RMSE
and bias, radius RMSE and bias, marker angle RMSE, seconds per photo.  Extra rows run
the hard cases (strong uneven lighting, low contrast) at 30 and 60 px/cm.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree


def match_truth(result, truth: dict, tol_px: float) -> dict:
    """Compare a :class:`~imaging.detect.DetectionResult` with renderer truth.

    Parameters
    ----------
    result : DetectionResult
    truth : dict
        ``RenderResult.truth`` (``x_px, y_px, r_px, marker_deg, size_class``).
    tol_px : float
        A detection within this distance of a true centre [px] is a match.

    Returns
    -------
    dict
        ``recall, precision, class_errors, centre_rmse_px`` (Euclidean),
        ``centre_bias_px`` (2,), ``radius_rmse_px, radius_bias_px, marker_rmse_deg,
        marker_found`` (fraction of matched rods with a true marker that got one),
        ``marker_max_deg``, ``n_true, n_found, n_matched``.
    """
    t_xy = np.column_stack([truth["x_px"], truth["y_px"]])
    n_t, n_f = len(t_xy), len(result)
    out = {"n_true": n_t, "n_found": n_f}
    if n_f == 0 or n_t == 0:
        out.update(recall=0.0 if n_t else 1.0, precision=0.0 if n_f else 1.0, n_matched=0)
        return out
    d, j = cKDTree(result.xy_px).query(t_xy, distance_upper_bound=tol_px)
    hit = np.isfinite(d)
    ti = np.nonzero(hit)[0]
    fj = j[hit]
    # one detection may match one true rod only
    _, first = np.unique(fj, return_index=True)
    ti, fj = ti[first], fj[first]
    dxy = result.xy_px[fj] - t_xy[ti]
    dr = result.r_px[fj] - np.asarray(truth["r_px"])[ti]
    tm = np.asarray(truth["marker_deg"], float)[ti]
    fm = result.marker_deg[fj]
    has_true = np.isfinite(tm)
    e = (fm - tm + 180.0) % 360.0 - 180.0
    got = has_true & np.isfinite(e)
    out.update(
        n_matched=int(len(ti)),
        recall=len(ti) / n_t,
        precision=len(fj) / n_f,
        class_errors=int(np.sum(result.size_class[fj] != np.asarray(truth["size_class"])[ti])),
        centre_rmse_px=float(np.sqrt(np.mean(np.sum(dxy**2, axis=1)))),
        centre_bias_px=dxy.mean(axis=0),
        radius_rmse_px=float(np.sqrt(np.mean(dr**2))),
        radius_bias_px=float(dr.mean()),
        marker_rmse_deg=float(np.sqrt(np.mean(e[got] ** 2))) if got.any() else float("nan"),
        marker_max_deg=float(np.max(np.abs(e[got]))) if got.any() else float("nan"),
        marker_found=float(got.sum() / max(has_true.sum(), 1)),
    )
    return out


def render_case(px_per_cm: float, height_cm: float = 17.0, seed: int = 0, **options):
    """Rendered photo (default camera, overridable) of a settled packing, with truth."""
    from imaging.packing import bidisperse_packing
    from imaging.render import RenderOptions, render_specimen

    rng = np.random.default_rng(seed)
    pk = bidisperse_packing(width_m=0.20, height_m=height_cm / 100.0, rng=rng)
    marker = rng.uniform(0.0, 360.0, len(pk.r_m))
    opt = RenderOptions(px_per_cm=px_per_cm, **options)
    return render_specimen(pk.xy_m, pk.r_m, marker, box_width_m=0.20, options=opt, rng=rng,
                           size_class=pk.size_class)


def run_case(rr, px_per_cm: float, repeat: int = 1) -> dict:
    from imaging.detect import detect

    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        res = detect(rr.image, px_per_cm=px_per_cm, distortion=rr.lens.k)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    m = match_truth(res, rr.truth, tol_px=0.5 * 0.25 * px_per_cm)
    m["seconds"] = min(times)
    m["cpu_seconds"] = min(cpu)  # all threads; less sensitive to other load on the machine
    m["result"] = res
    return m


def _fmt(name: str, m: dict) -> str:
    return (f"{name:<22s} rods {m['n_true']:4d}  recall {m['recall']:.4f}  precision {m['precision']:.4f}  "
            f"class err {m.get('class_errors', -1):2d}  centre rmse {m.get('centre_rmse_px', np.nan):.3f} px "
            f"(bias {m['centre_bias_px'][0]:+.3f},{m['centre_bias_px'][1]:+.3f})  "
            f"radius rmse {m.get('radius_rmse_px', np.nan):.3f} bias {m.get('radius_bias_px', np.nan):+.3f} px  "
            f"marker rmse {m.get('marker_rmse_deg', np.nan):.2f} deg (read {m.get('marker_found', 0):.3f})  "
            f"{m['seconds']:.2f} s wall ({m['cpu_seconds']:.2f} s cpu)")


def real_images(folder) -> list[str]:
    """Figures on the real photos of ``../shared/real_images`` (other tools' positions)."""
    from pathlib import Path

    from imaging.detect import detect
    from imaging.io import read_image

    folder = Path(folder)
    lines = []
    sch = folder / "ptracker_schneebeli_rods"
    if (sch / "TEST01.tiff").exists():
        t0 = time.perf_counter()
        res = detect(read_image(sch / "TEST01.tiff"), free_sizes=True)
        dt = time.perf_counter() - t0
        ref = np.loadtxt(sch / "recentered.data", skiprows=1)
        d, dr = [], []
        for x, y, _rot, r in ref:
            dist = np.hypot(res.xy_px[:, 0] - x, res.xy_px[:, 1] - y)
            i = int(np.argmin(dist))
            d.append(dist[i])
            dr.append(res.r_px[i] - r)
        lines.append(f"schneebeli TEST01: {len(ref)} listed rods, centre distance max {max(d):.2f} px "
                     f"(rms {np.sqrt(np.mean(np.square(d))):.2f}), radius diff {min(dr):+.2f} .. {max(dr):+.2f} px; "
                     f"{len(res)} rods found, {len(res.class_diameters_m)} size classes, {dt:.2f} s")
    pg = folder / "pegs2_photoelastic"
    for k in range(1, 5):
        f = pg / f"Step09-000{k}.jpg"
        if not f.exists():
            continue
        t0 = time.perf_counter()
        res = detect(read_image(f), free_sizes=True)
        dt = time.perf_counter() - t0
        ref = np.loadtxt(pg / f"Step09-000{k}_centers.txt", delimiter=",")
        d = np.array([np.min(np.hypot(res.xy_px[:, 0] - x + 1, res.xy_px[:, 1] - y + 1)) for x, y in ref[:, :2]])
        lines.append(f"pegs2 Step09-000{k}: {len(ref)} listed discs, found {len(res)}, distance rms {np.sqrt(np.mean(d**2)):.2f} px "
                     f"max {d.max():.2f} px, {dt:.2f} s")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m imaging.bench", description=__doc__.splitlines()[0])
    p.add_argument("--scales", default="30,40,60,80")
    p.add_argument("--height-cm", type=float, default=17.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=1, help="detections per photo (the fastest is reported)")
    p.add_argument("--no-hard", action="store_true", help="skip the uneven-lighting / low-contrast rows")
    p.add_argument("--real", default=None, help="also report on the real photos in this folder "
                   "(../shared/real_images)")
    args = p.parse_args(argv)
    if args.real:
        for line in real_images(args.real):
            print(line, flush=True)
    scales = [float(s) for s in args.scales.split(",")]
    cases = [(f"{s:g} px/cm", s, {}) for s in scales]
    if not args.no_hard:
        for s in (30.0, 60.0):
            cases.append((f"{s:g} uneven light", s, dict(illumination_gradient=(0.5, -0.35), vignetting=0.45)))
            cases.append((f"{s:g} low contrast", s, dict(contrast=0.45, noise_sigma=3.0)))
    for name, s, opts in cases:
        rr = render_case(s, args.height_cm, args.seed, **opts)
        m = run_case(rr, s, args.repeat)
        print(_fmt(name, m), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
