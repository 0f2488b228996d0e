"""Benchmark of the model stages: settle and shear the default ~600-rod specimen.

``python -m pipeline.bench_model [--threads T] [--x-max-cm X] [--rate R] [--out DIR]``
prints the wall times of settling and shearing, the settling movement and the test's
peak/residual ratios as one JSON object (and a progress bar on a terminal).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


from pipeline.case import load_config, resolve_threads
from pipeline.cli_common import progress_bar
from pipeline.model_stages import run_settle, run_shear


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=0, help="numba threads (default 0: all the cores)")
    p.add_argument("--x-max-cm", type=float, default=1.0)
    p.add_argument("--rate", type=float, default=None, help="shear rate, m/s (default: the case default)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=None, help="keep the outputs here (default: a temporary folder)")
    args = p.parse_args(argv)
    from imaging.packing import bidisperse_packing
    from pipeline.stages import write_text

    sets = [f"run.threads={args.threads}", f"test.x_max_m={args.x_max_cm / 100}"]
    if args.rate:
        sets.append(f"test.rate_m_per_s={args.rate}")
    cfg = resolve_threads(load_config(None, sets))
    out = Path(args.out or tempfile.mkdtemp(prefix="rodshear_bench_"))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    pk = bidisperse_packing(width_m=cfg["apparatus"]["width_m"], height_m=0.10, rng=args.seed)
    csv = out / "particles.csv"
    lines = ["id,x_m,y_m,r_m,size_class,marker_deg"]
    for k in range(len(pk.r_m)):
        lines.append(f"{k},{float(pk.xy_m[k, 0])!r},{float(pk.xy_m[k, 1])!r},{float(pk.r_m[k])!r},"
                     f"{int(pk.size_class[k])},")
    write_text(csv, "\n".join(lines) + "\n")
    t_pack = time.perf_counter() - t0
    t1 = time.perf_counter()
    with progress_bar("settling", total=1.0, unit="of max time") as bar:
        rep = run_settle(csv, out / "settle", cfg, progress=bar.to)
    t_settle = time.perf_counter() - t1
    t2 = time.perf_counter()
    with progress_bar("shearing", total=args.x_max_cm, unit="cm") as bar:
        s = run_shear(out / "settle", out / "shear", cfg, progress=lambda x, xm: bar.to(x * 100))
    t_shear = time.perf_counter() - t2
    steps = s["n_records"]
    result = {
        "n_rods": rep["n_rods"], "threads": cfg["run"]["threads"], "x_max_m": cfg["test"]["x_max_m"],
        "rate_m_per_s": cfg["test"]["rate_m_per_s"], "dt_s": s["dt_s"],
        "packing_s": round(t_pack, 2), "settle_s": round(t_settle, 2), "shear_s": round(t_shear, 2),
        "settle_plus_shear_s": round(t_settle + t_shear, 2),
        "settle_simulated_s": rep["time_s"], "settle_movement": rep["movement"],
        "packing_fraction": rep["packing_fraction"], "coordination": rep["coordination_mechanical"],
        "peak_ratio_apparent": s["peak_ratio_apparent"], "x_peak_m": s["x_peak_m"],
        "residual_ratio_apparent": s["residual_ratio_apparent"], "peak_ratio_true": s["peak_ratio_true"],
        "ratio_true_at_peak": s["ratio_true_at_peak"], "residual_ratio_true": s["residual_ratio_true"],
        "max_dilatancy_rate": s["max_dilatancy_rate"], "rms_corrected_minus_true": s["rms_corrected_minus_true"],
        "rms_apparent_minus_true": s["rms_apparent_minus_true"], "max_energy_error": s["max_energy_error"],
        "inertial_number": s["inertial_number"], "records": steps, "out": str(out),
    }
    print(json.dumps(result, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
