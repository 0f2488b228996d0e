"""`rodshear sweep` on Dask (issue 7): a two-worker LocalCluster on a tiny generated case.

The case (63 rods, 6 x 4 cm box, a photo at x = 0.2 cm) is a "laboratory" test made by
pipeline.make_samples; the model is sheared to 0.2 cm. Two friction angles x two settling
time limits: the 1 ms limit cannot reach equilibrium, so those two runs fail in settling
while the other two must finish.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.make_samples import make_case
from pipeline.sweep import TIMING_COLUMNS, run_sweep

VARY = {"material.phi_mu_deg": [8.0, 20.0], "settle.max_time_s": [2.0, 0.001]}
VARY_ARGS = ["--vary", "material.phi_mu_deg=8,20", "--vary", "settle.max_time_s=2,0.001"]
SET = ["test.rate_m_per_s=0.02"]
OK_IDS = ("material.phi_mu_deg=8,settle.max_time_s=2", "material.phi_mu_deg=20,settle.max_time_s=2")
KILL_SEED = 20261213


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("case") / "tiny"
    make_case(folder, seed=3, px_per_cm=40.0, x_max=0.002, height_m=0.04, width_m=0.06, lower_depth_m=0.02,
              photo_x=(0.002,), phis=(16,))
    return folder


@pytest.fixture(scope="module")
def swept(case, dask_cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    seen = []
    res = run_sweep([case], VARY, out, scheduler=dask_cluster.scheduler_address, overrides=SET,
                    progress=lambda done, total, spec, result: seen.append((done, total, spec.id, result["ok"])))
    return out, res, seen


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_rows_columns_and_physics(case, swept):
    out, res, seen = swept
    rows = _rows(out / "sweep.csv")
    with open(out / "sweep.csv", newline="") as fh:
        head = next(csv.reader(fh))
    metrics = [f"{m}_x020" for m in ("rmse_m", "mean_angle_deg", "correlation", "rotation_sign_agreement",
                                     "rotation_rmse_deg")]
    assert head == ["material.phi_mu_deg", "settle.max_time_s", "case", "peak_ratio_apparent",
                    "residual_ratio_apparent", "peak_ratio_true", "max_dilatancy_rate", *metrics,
                    "runtime_s", "status", "error"]
    assert [(r["material.phi_mu_deg"], r["settle.max_time_s"]) for r in rows] == [
        ("8", "2"), ("8", "0.001"), ("20", "2"), ("20", "0.001")]
    assert {r["case"] for r in rows} == {"tiny"}
    ok = {r["material.phi_mu_deg"]: r for r in rows if r["status"] == "ok"}
    assert set(ok) == {"8", "20"} and all(r["settle.max_time_s"] == "2" for r in ok.values())
    lo, hi = ok["8"], ok["20"]
    # less interparticle friction, less shear strength (the paper's Fig. 10), on both ratios
    assert float(lo["peak_ratio_apparent"]) < float(hi["peak_ratio_apparent"])
    assert float(lo["peak_ratio_true"]) < float(hi["peak_ratio_true"])
    for r in ok.values():
        assert 0.1 < float(r["peak_ratio_true"]) <= float(r["peak_ratio_apparent"]) < 2.0
        assert float(r["max_dilatancy_rate"]) > 0          # a dense specimen dilates
        assert float(r["correlation_x020"]) > 0.5          # the lower half follows the box in both fields
        assert float(r["runtime_s"]) > 0 and r["error"] == ""
    # the comparison is the one rodshear run does: rods compared = rods tracked (of 63 detected)
    metrics_csv = _rows(out / "runs" / "tiny" / OK_IDS[0] / "compare" / "metrics.csv")
    tracks = list(out.rglob("tracks_x020.csv"))
    assert len(tracks) == 1  # tracked once, shared by every run
    linked = [r for r in _rows(tracks[0]) if math.isfinite(float(r["dx_m"] or "nan"))]
    assert len(linked) >= 60
    assert int(float(metrics_csv[0]["n"])) == len(linked)
    assert [s[:2] for s in seen] == [(1, 4), (2, 4), (3, 4), (4, 4)]


def test_failed_runs_are_reported_and_the_others_kept(swept):
    out, res, _ = swept
    rows = _rows(out / "sweep.csv")
    bad = [r for r in rows if r["status"] == "failed"]
    assert len(bad) == 2 and res["failed"] == 2
    for r in bad:
        assert r["settle.max_time_s"] == "0.001"
        assert r["error"].startswith("settle: SettleError") and "\n" not in r["error"]
        assert r["peak_ratio_apparent"] == ""
    assert (out / "sweep_peak.png").stat().st_size > 10_000 and (out / "sweep_peak.pdf").is_file()


def test_shared_stages_run_once(swept):
    out, res, _ = swept
    shared = out / "shared" / "tiny"
    assert [p.name for p in (shared / "detect").iterdir()] == ["common"]
    assert [p.name for p in (shared / "track").iterdir()] == ["common"]
    # the friction angle and the time limit both act in settling: one settled state per pair
    assert len(list((shared / "settle").iterdir())) == 4
    info = json.loads((out / "sweep.json").read_text())
    assert info["failed"] == 2 and len(info["runs"]) == 4


def _stage_records(out: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in out.rglob("stage.json")}


def test_rerun_reuses_every_finished_stage(case, swept, dask_cluster):
    out, res, _ = swept
    before = (out / "sweep.csv").read_bytes()
    stamps = {p: t for p, t in _stage_records(out).items() if json.loads(p.read_text()).get("completed")}
    assert len(stamps) >= 6                    # two finished runs: settle, shear, compare each
    again = run_sweep([case], VARY, out, scheduler=dask_cluster.scheduler_address, overrides=SET)
    ok = [run for run in again["runs"] if run["ok"]]
    assert len(ok) == 2                        # settle.max_time_s = 0.001 fails for both angles
    for run in ok:
        assert [s["status"] for s in run["stages"]] == ["skipped"] * 3   # settle, shear, compare
    now = _stage_records(out)
    assert all(now[p] == t for p, t in stamps.items())                    # no finished stage redone
    assert (out / "sweep.csv").read_bytes() == before                     # runtimes are the stored ones


def _wait_for(predicate, timeout, proc=None):
    """Poll ``predicate`` until it holds (True), ``timeout`` s pass or ``proc`` ends (False)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigkill_then_rerun_gives_the_uninterrupted_results(case, swept, tmp_path):
    ref_out, _, _ = swept
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "pipeline.cli", "sweep", str(case), *VARY_ARGS, "-o", str(out), "--workers", "2",
           "--quiet"] + [a for s in SET for a in ("--set", s)]
    rng = np.random.default_rng(KILL_SEED)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        # a shear test has written its first checkpoint: kill at a seeded moment after it
        started = _wait_for(lambda: any(out.glob("runs/*/*/shear/checkpoint*.npz")), 120, proc)
        assert started, f"no checkpoint before the sweep ended: {proc.stderr.read().decode()[-500:]}"
        time.sleep(rng.uniform(0.0, 0.25))
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert proc.returncode == -signal.SIGKILL
        # the workers die with the sweep (they must not go on writing into the run folders)
        assert _wait_for(lambda: not _group_alive(proc.pid), 20)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr.close()
    assert not (out / "sweep.csv").exists()
    unfinished = [p for p in out.glob("runs/*/*/shear/stage.json") if not json.loads(p.read_text())["completed"]]
    assert unfinished, "the kill came after every shear test had finished"

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr                      # 1: some runs failed (by design)
    failures = [ln for ln in done.stderr.splitlines() if "run failed" in ln]
    assert len(failures) == 2
    assert all("material.phi_mu_deg=" in ln and "settle.max_time_s=0.001" in ln and "SettleError" in ln
               for ln in failures)
    # identical results: every column but the timing ones; the time series byte for byte
    timing = set(TIMING_COLUMNS)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]  # noqa: E731
    assert strip(_rows(out / "sweep.csv")) == strip(_rows(ref_out / "sweep.csv"))
    for run in OK_IDS:
        for rel in ("shear/timeseries.csv", "compare/metrics.csv"):
            assert (out / "runs" / "tiny" / run / rel).read_bytes() == (ref_out / "runs" / "tiny" / run / rel).read_bytes()


@pytest.mark.parametrize("vary, fragment", [
    ("material.phi_mu_deg", "expects section.key=v1,v2"),
    ("material.phi_mu=8,12", "did you mean 'material.phi_mu_deg'"),
    ("material.phi_mu_deg=", "gives no values"),
    ("material.phi_mu_deg=8,,12", "empty value"),
    ("material.phi_mu_deg=95", "out of range"),
    ("run.threads=1,2", "cannot be varied"),
])
def test_bad_vary_exits_2_with_one_line(case, tmp_path, capsys, vary, fragment):
    code = main(["sweep", str(case), "--vary", vary, "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_without_dask_exit_2(case, tmp_path):
    # a fresh interpreter in which `import distributed` fails, as where the extra is not installed
    code = ("import sys; sys.modules['distributed'] = None; from pipeline.cli import main; "
            f"sys.exit(main(['sweep', {str(case)!r}, '--vary', 'material.phi_mu_deg=8', '-o', "
            f"{str(tmp_path / 'out')!r}, '--quiet']))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "install rodshear[cluster]" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_sharing_rule_follows_the_keys_each_stage_reads(case, tmp_path):
    from pipeline.sweep import parse_vary, plan_sweep

    runs = plan_sweep([case], {"test.rate_m_per_s": [0.01, 0.02], "seed": [1, 2]}, tmp_path)
    assert len(runs) == 4 and len({r.run_dir for r in runs}) == 4
    assert {r.detect_dir.name for r in runs} == {"common"}
    assert {r.settle_dir.name for r in runs} == {"seed=1", "seed=2"}     # the rate acts in shearing only
    assert all(r.cfg["run"]["threads"] == 1 for r in runs)
    runs = plan_sweep([case], {"apparatus.width_m": [0.06, 0.061]}, tmp_path)
    # detection reads the box width, so tracking and settling follow it
    for attr in ("detect_dir", "track_dir", "settle_dir"):
        assert {getattr(r, attr).name for r in runs} == {"apparatus.width_m=0.06", "apparatus.width_m=0.061"}
    # tracking checks the lower half's shift against its depth: it does not share across depths;
    # the camera-motion correction acts in tracking only
    runs = plan_sweep([case], {"apparatus.lower_depth_m": [0.025, 0.026],
                               "imaging.correct_camera_motion": [False, True]}, tmp_path)
    assert len({r.track_dir for r in runs}) == 4
    assert {r.detect_dir.name for r in runs} == {"common"}
    assert {r.settle_dir.name for r in runs} == {"apparatus.lower_depth_m=0.025", "apparatus.lower_depth_m=0.026"}
    assert parse_vary("material.phi_mu_deg=8, 12.5,8") == ("material.phi_mu_deg", [8, 12.5])
    assert parse_vary("test.dt_s=none,1e-7") == ("test.dt_s", [None, 1e-7])
