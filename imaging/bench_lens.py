"""Benchmark of the lens found from the box (``distortion = "auto"``) on rendered photos.

    python -m imaging.bench_lens [--scales 30,40,60] [--k1=-0.05,-0.02,0,0.015] [--seed 0]

For each scale and lens coefficient a settled bidisperse packing of a 20 x 10 cm specimen
(563 rods) is rendered with the renderer's default camera (blur, vignetting, illumination
gradient, noise, JPEG) through that lens and detected three ways, given only the scale:
with the true lens, with ``distortion="auto"`` and with no lens correction. Printed per
photo: the k1 found (and its standard deviation), the rods it rests on, and for each way
the median and largest distance of the rods' physical centres from the truth [px] and the
detection's seconds.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
from scipy.spatial import cKDTree


def _positions(res, truth_xy_m, px_per_m):
    d, _ = cKDTree(truth_xy_m).query(res.xy_m)
    return float(np.median(d) * px_per_m), float(d.max() * px_per_m)


def run(px_per_cm: float, k1: float, seed: int = 0) -> dict:
    from imaging.detect import detect
    from imaging.errors import ImagingError
    from imaging.packing import bidisperse_packing
    from imaging.render import RenderOptions, render_specimen

    rng = np.random.default_rng(12345 + seed)
    pk = bidisperse_packing(width_m=0.20, height_m=0.10, rng=rng)
    marker = rng.uniform(0.0, 360.0, len(pk.r_m))
    rr = render_specimen(pk.xy_m, pk.r_m, marker, box_width_m=0.20, size_class=pk.size_class, rng=7 + seed,
                         options=RenderOptions(px_per_cm=px_per_cm, distortion=(k1, 0.0)))
    truth = np.column_stack([rr.truth["x_m"], rr.truth["y_m"]])
    out = {"px_per_cm": px_per_cm, "k1": k1, "rods": len(truth)}
    for name, lens in (("given", (k1, 0.0)), ("auto", "auto"), ("none", (0.0, 0.0))):
        t0 = time.perf_counter()
        try:
            res = detect(rr.image, px_per_cm=px_per_cm, distortion=lens)
        except ImagingError as exc:  # a strong lens left uncorrected presses the rods together
            out[name] = {"error": str(exc)}
            continue
        out[name] = {"s": time.perf_counter() - t0, "found": len(res),
                     "median_px": 0.0, "max_px": 0.0, "lens": res.summary["lens"]}
        out[name]["median_px"], out[name]["max_px"] = _positions(res, truth, rr.px_per_m)
    return out


def _fmt(r: dict) -> str:
    if "error" in r["auto"]:
        return f"{r['px_per_cm']:4g} px/cm  k1 {r['k1']:+.3f}: auto refused: {r['auto']['error']}"
    lens = r["auto"]["lens"]
    rods = "/".join(str(v) for v in lens["rods"].values())
    cols = "  ".join(f"{w} refused ({r[w]['error'][:40]}...)" if "error" in r[w] else
                     f"{w} {r[w]['median_px']:.3f}/{r[w]['max_px']:.2f} px {r[w]['s']:.1f} s"
                     for w in ("given", "auto", "none"))
    return (f"{r['px_per_cm']:4g} px/cm  k1 {r['k1']:+.3f}: found {lens['k1']:+.5f} +- {lens['k1_sd']:.5f} "
            f"(error {lens['k1'] - r['k1']:+.5f}; rods floor/left/right {rods})  centres median/max: {cols}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m imaging.bench_lens", description=__doc__.splitlines()[0])
    p.add_argument("--scales", default="30,40,60")
    p.add_argument("--k1", default="-0.05,-0.02,0,0.015")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    # the detection without lens correction warns that the box is bent: the table says it
    logging.getLogger("imaging.detect").setLevel(logging.ERROR)
    for s in (float(v) for v in args.scales.split(",")):
        for k1 in (float(v) for v in args.k1.split(",")):
            print(_fmt(run(s, k1, args.seed)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
