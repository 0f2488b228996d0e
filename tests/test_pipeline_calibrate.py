"""`rodshear calibrate` (issue 7): recover a known interparticle friction angle.

The "laboratory" of the generated case is our own model with phi_mu = 12 deg and otherwise
the model's constants (stiffness factor 1, rod-plate angle 16 deg = the model default, rod-box
angle 12 deg written into case.toml), so the apparatus record differs from the model's
curves only by the digitisation of the photo, the re-settling and the record's noise. The
search runs on a two-worker LocalCluster over 6..20 deg.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.calibrate import W_RATIO, W_Y, misfit
from pipeline.cli import main
from pipeline.make_samples import make_case

LAB_PHI_MU_DEG = 12.0
SET = ["--set", "test.rate_m_per_s=0.02"]


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("calcase") / "lab12"
    make_case(folder, seed=5, px_per_cm=40.0, x_max=0.001, height_m=0.04, width_m=0.06, lower_depth_m=0.02,
              photo_x=(), phis=(16,), lab_phi_mu_deg=LAB_PHI_MU_DEG, lab_phi_uw_deg=12.0,
              lab_stiffness_factor=1.0, lab_phi_plate_deg=16.0)
    return folder


@pytest.fixture(scope="module")
def calibrated(case, dask_cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("calout")
    code = main(["calibrate", str(case), "--fit", "material.phi_mu_deg=6:20", "-o", str(out), "--rounds", "2",
                 "--scheduler", dask_cluster.scheduler_address, "--quiet", *SET])
    assert code == 0
    return out, json.loads((out / "calibration.json").read_text())


def test_recovers_the_laboratory_friction_angle(calibrated):
    out, res = calibrated
    best = res["best"]["material.phi_mu_deg"]
    assert abs(best - LAB_PHI_MU_DEG) <= 1.0
    # the search: 6 grid values, then 2 rounds of 2 trials around the best (all distinct here)
    assert res["n_evaluations"] == 10 and res["failed"] == 0
    assert res["resolution"]["material.phi_mu_deg"] == pytest.approx(14.0 / 5 / 4)
    evals = {e["material.phi_mu_deg"]: e["misfit"] for e in res["evaluations"]}
    assert res["misfit"] == min(evals.values())
    # far from the laboratory's angle the curves clearly disagree: the ends of the range fit
    # at least 10 times worse than the best, and the misfit falls towards 12 from both sides
    assert evals[6.0] > 10 * res["misfit"] and evals[20.0] > 10 * res["misfit"]
    assert evals[6.0] > evals[8.8] and evals[20.0] > evals[17.2]
    assert not res["poorly_constrained"] and not res["on_edge"]
    rows = (out / "calibration.csv").read_text().splitlines()
    assert rows[0].startswith("material.phi_mu_deg,round,misfit") and len(rows) == 11
    assert (out / "calibration.png").stat().st_size > 10_000 and (out / "calibration.pdf").is_file()


def test_rerun_reuses_every_evaluation(case, dask_cluster, calibrated, tmp_path):
    out, res = calibrated
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("stage.json")}
    assert len(stamps) >= res["n_evaluations"] == 10   # each evaluation has its cached stages
    code = main(["calibrate", str(case), "--fit", "material.phi_mu_deg=6:20", "-o", str(out), "--rounds", "2",
                 "--scheduler", dask_cluster.scheduler_address, "--quiet", *SET])
    assert code == 0
    again = json.loads((out / "calibration.json").read_text())
    assert again["best"] == res["best"] and again["misfit"] == res["misfit"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("stage.json")} == stamps


def test_misfit_is_the_documented_sum():
    """J = W_RATIO * mean((dr/S_r)^2) + W_Y * mean((dy/S_y)^2) on the record's x (0, x_end]."""
    x = np.linspace(0.0, 0.002, 21)
    load = 3000.0
    ratio = 0.6 * np.sin(np.pi * x / 0.004)
    y = 2e-4 * x / 0.002
    record = {"x_m": x, "y_m": y, "shear_force_N_per_m": ratio * load}
    xs = np.linspace(0.0, 0.0015, 31)       # the model stops earlier: x_end = 1.5 mm
    sim = {"x_m": xs, "y_m": np.interp(xs, x, y), "ratio_apparent": np.interp(xs, x, ratio),
           "normal_load_N_per_m": np.full(xs.size, load)}
    m = misfit(record, sim)
    assert m["misfit"] == pytest.approx(0.0, abs=1e-12) and m["n"] == 15 and m["x_end_m"] == pytest.approx(0.0015)
    use = (x > 0) & (x <= 0.0015 + 1e-12)
    s_r, s_y = np.abs(ratio[use]).max(), np.abs(y[use]).max()
    shifted = dict(sim, ratio_apparent=sim["ratio_apparent"] + 0.05, y_m=sim["y_m"] - 1e-5)
    m = misfit(record, shifted)
    assert m["misfit"] == pytest.approx(W_RATIO * (0.05 / s_r) ** 2 + W_Y * (1e-5 / s_y) ** 2, rel=1e-9)


@pytest.mark.parametrize("fit, fragment", [
    ("material.phi_mu_deg=6-20", "range lo:hi"),
    ("material.phi_mu_deg=20:6", "lo < hi"),
    ("material.phi_mu=6:20", "did you mean 'material.phi_mu_deg'"),
    ("test.surcharge_Pa", "no default range"),
    ("material.preset=1:2", "only real-valued keys"),
    ("material.phi_mu_deg=-5:20", "admissible range"),
])
def test_bad_fit_exits_2_with_one_line(case, tmp_path, capsys, fit, fragment):
    code = main(["calibrate", str(case), "--fit", fit, "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1


def test_no_apparatus_record_exits_2(case, tmp_path, capsys):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(case, bare)
    (bare / "apparatus.csv").unlink()
    code = main(["calibrate", str(bare), "--fit", "material.phi_mu_deg=6:20", "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "apparatus.csv" in err and len(err.strip().splitlines()) == 1


def test_an_apparatus_record_in_millimetres_exits_2(case, tmp_path, capsys):
    """x_m and y_m of the record written in mm: the calibration would have fitted the model's
    curves to a test 1000 times longer."""
    import shutil

    mm = tmp_path / "mm"
    shutil.copytree(case, mm)
    rec = np.genfromtxt(case / "apparatus.csv", delimiter=",", names=True)
    lines = ["x_m,y_m,shear_force_N_per_m"] + [f"{x * 1e3},{y * 1e3},{f}" for x, y, f in
                                                zip(rec["x_m"], rec["y_m"], rec["shear_force_N_per_m"])]
    (mm / "apparatus.csv").write_text("\n".join(lines) + "\n")
    code = main(["calibrate", str(mm), "--fit", "material.phi_mu_deg=6:20", "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert ("apparatus.csv: column x_m reaches 1 m, half the box's 6 cm width or more: give displacements in "
            "metres") in err


def test_blank_rows_a_spreadsheet_leaves_in_the_record_are_skipped(case, tmp_path):
    """apparatus.csv saved by a spreadsheet: byte-order mark, CRLF, an empty row of commas and
    blank lines at the end. Read as rows of NaN, the blank rows made calibration refuse the
    record ("need at least 3 rows of finite x_m")."""
    from pipeline.calibrate import load_record

    src = (case / "apparatus.csv").read_text()
    n = len(src.strip().splitlines()) - 1
    folder = tmp_path / "sheet"
    folder.mkdir()
    with open(folder / "apparatus.csv", "w", encoding="utf-8-sig", newline="\r\n") as fh:
        fh.write(src.strip() + "\n,,\n\n\n")
    rec = load_record(folder, width_m=0.06)
    assert rec["x_m"].size == n and np.all(np.isfinite(rec["x_m"]))
    np.testing.assert_array_equal(rec["x_m"], load_record(case, width_m=0.06)["x_m"])
