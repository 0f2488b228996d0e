"""End to end: a small generated case through `rodshear run` (issue 6).

The case is a "laboratory" test made by pipeline.make_samples with constants that are not
the model's; the tracked motions are checked against the renderer's ground truth.
"""

from __future__ import annotations

import csv
import html.parser
import json
import re

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.cli import main
from pipeline.make_samples import make_case

PHOTO_X = (0.002, 0.004)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("case")
    make_case(folder, seed=11, px_per_cm=40.0, x_max=0.004, height_m=0.05, width_m=0.10, lower_depth_m=0.025,
              photo_x=PHOTO_X, phis=(16,))
    return folder


@pytest.fixture(scope="module")
def ran(case, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    code = main(["run", str(case), "-o", str(out), "--quiet", "--set", "test.rate_m_per_s=0.02"])
    assert code == 0
    return out


def _run_again(case, ran, tmp_path, *args):
    """`rodshear run` of ``case`` into a copy of the module's output folder, with the module
    run's options and ``args``: the copy, its run record and each stage's status."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(ran, out)
    code = main(["run", str(case), "-o", str(out), "--quiet", "--set", "test.rate_m_per_s=0.02", *args])
    assert code == 0
    run = json.loads((out / "run.json").read_text())
    return out, run, {st["name"]: st["status"] for st in run["stages"]}


def _csv(path):
    return np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8",
                                       missing_values="", filling_values=np.nan))


def test_tracks_match_the_renderer_truth(case, ran):
    det = _csv(ran / "detect" / "particles.csv")
    truth0 = _csv(case / "truth" / "before.csv")
    dist, idx = cKDTree(np.column_stack([truth0["x_px"], truth0["y_px"]])).query(
        np.column_stack([det["x_px"], det["y_px"]]))
    assert len(det) == len(truth0) and dist.max() < 1.0            # every rod detected, once
    truth_of = dict(zip(det["id"].astype(int), idx))
    for x in PHOTO_X:
        tag = f"x{round(x * 1e4):03d}"
        tr = _csv(ran / "track" / f"tracks_{tag}.csv")
        truth1 = _csv(case / "truth" / f"{tag}.csv")
        motion = _csv(case / "truth" / f"{tag}_motion.csv")
        linked = np.isfinite(tr["dx_px"])
        assert linked.mean() >= 0.98   # DEM shear photos: 0.978-1.000 measured (README, tracking)
        rows = np.array([truth_of[int(i)] for i in tr["id"][linked]])
        ddx = tr["dx_px"][linked] - (truth1["x_px"][rows] - truth0["x_px"][rows])
        ddy = tr["dy_px"][linked] - (truth1["y_px"][rows] - truth0["y_px"][rows])
        err = np.hypot(ddx, ddy)
        assert err.max() < 1.0                                      # no wrong link
        assert np.sqrt(np.mean(err**2)) <= 0.10                     # the tracking target at 30 px/cm
        drot = tr["dtheta_deg"][linked] - motion["dtheta_deg"][rows]
        drot = (drot + 180.0) % 360.0 - 180.0
        assert np.abs(drot).max() < 5.0
        assert np.sqrt(np.mean(drot**2)) <= 1.0


class _Names(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.text = []
        self.imgs = 0

    def handle_data(self, data):
        self.text.append(data)

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.imgs += 1


def test_figures_report_and_comparison(ran):
    figs = sorted((ran / "figures").glob("*.png"))
    names = {p.name for p in figs}
    expected = {"fig03_initial.png", "fig06_ratio_dilatancy.png", "fig07_true_ratio.png", "fig08_ratio_vs_dydx.png",
                "fig09_true_ratio_vs_dydx.png", "fig10_friction_effect.png", "fig11_corrected_vs_true.png",
                "fig12_fabric.png", "fig13_micro.png"}
    expected |= {f"fig04_displacement_x{round(x * 1e4):03d}.png" for x in PHOTO_X}
    expected |= {f"fig05_rotation_x{round(x * 1e4):03d}.png" for x in PHOTO_X}
    assert expected <= names
    for p in figs:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        assert img is not None and img.std() > 5.0, f"{p.name} looks blank"
    page = (ran / "report.html").read_text(encoding="utf-8")
    parser = _Names()
    parser.feed(page)
    text = " ".join(parser.text)
    for name in expected:
        assert name in text, f"report does not name {name}"
    assert parser.imgs >= len(expected)
    # the model's constants, as a methods section lists them: the paper's Table 1 (9.0e10 dyn/cm
    # per cm = 9.0e9 Pa; 7.9e5 dyn s/cm per cm = 7.9e4 Pa s), the case's rod-box angle of 12 deg
    assert "rod–rod: k_n / k_s / η_n / η_s / φ 9.00 × 10⁹ Pa / 3.00 × 10⁸ Pa / 7.90 × 10⁴ Pa·s / 1.40 × 10⁴ Pa·s / 16.0°" \
        in " ".join(text.split())
    assert "rod–box: k_n / k_s / η_n / η_s / φ 9.00 × 10⁹ Pa / 3.00 × 10⁸ Pa / 7.90 × 10⁴ Pa·s / 1.40 × 10⁴ Pa·s / 12.0°" \
        in " ".join(text.split())
    # the lens the case gives (the renderer's k1 = -0.02), and where the box's edges put it
    assert re.search(r"lens distortion k1 = -0\.02, k2 = 0 given \(the box's edges are straightest at k1 = "
                     r"-0\.0[12]\d+ \+- 0\.00\d+\)", " ".join(text.split()))
    metrics = _csv(ran / "compare" / "metrics.csv")
    assert set(metrics["region"]) == {"all", "lower", "shear", "upper"}
    allrows = metrics[metrics["region"] == "all"]
    n_rods = len(_csv(ran / "detect" / "particles.csv"))
    assert np.all(allrows["n"] >= 0.99 * n_rods)        # every linked rod is compared
    # both fields are dominated by the lower half following the box: they correlate
    assert np.all(allrows["correlation"] > 0.5)


def test_second_run_skips_every_stage(case, ran, capsys):
    code = main(["run", str(case), "-o", str(ran), "--quiet", "--set", "test.rate_m_per_s=0.02"])
    assert code == 0
    run = json.loads((ran / "run.json").read_text())
    assert run["stages"] and all(s["status"] == "skipped" for s in run["stages"])


@pytest.mark.parametrize("problem, fragment", [
    ("no_folder", "case folder not found"),
    ("no_toml", "has no case.toml"),
    ("no_photo", "names no photo"),
    ("missing_photo", "not found"),
    ("outside", "outside the case folder"),
    ("sizes", "same camera set-up"),
])
def test_bad_case_folders(tmp_path, capsys, problem, fragment):
    folder = tmp_path / "case"
    if problem != "no_folder":
        folder.mkdir()
    if problem == "no_photo":
        (folder / "case.toml").write_text("[imaging]\npx_per_cm = 40\n")
    elif problem == "missing_photo":
        (folder / "case.toml").write_text('[photos]\nbefore = "before.jpg"\n')
    elif problem == "outside":
        (tmp_path / "elsewhere.png").write_bytes(b"")
        (folder / "case.toml").write_text('[photos]\nbefore = "../elsewhere.png"\n')
    elif problem == "sizes":
        cv2.imwrite(str(folder / "before.png"), np.full((60, 80, 3), 128, np.uint8))
        cv2.imwrite(str(folder / "x040.png"), np.full((60, 90, 3), 128, np.uint8))
        (folder / "case.toml").write_text('[photos]\nbefore = "before.png"\n[[photos.during]]\n'
                                          'file = "x040.png"\nx_m = 0.004\n')
    code = main(["run", str(folder), "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1


def test_a_later_photo_of_another_specimen_is_reported(case, ran, tmp_path):
    import shutil

    other = tmp_path / "case"
    shutil.copytree(case, other)
    img = cv2.imread(str(other / "x040.jpg"))
    cv2.imwrite(str(other / "x040.jpg"), np.ascontiguousarray(img[:, ::-1]))  # mirrored: another arrangement
    out, run, status = _run_again(other, ran, tmp_path)
    assert status["shear_phi16"] == "skipped" and status["track"] == "ran"   # only what changed is redone
    assert any("x040.jpg" in w and "another specimen" in w for w in run["warnings"])
    assert "another specimen" in (out / "report.html").read_text(encoding="utf-8")


def test_photos_beyond_the_test_are_tracked_not_compared(ran, case, tmp_path):
    """A shorter test than the photos (x_max 0.3 cm, photos at 0.2 and 0.4 cm): the run
    compares the photo it reaches and says which it leaves out (it failed at the comparison
    before, on a missing snapshot)."""
    out, run, status = _run_again(case, ran, tmp_path, "--set", "test.x_max_m=0.003")
    # settling reads no key of the test but its surcharge and time step: it stands
    assert status["detect"] == status["settle_phi16"] == status["track"] == "skipped"
    assert status["shear_phi16"] == "ran"
    reason = {s["name"]: s["reason"] for s in run["stages"]}["shear_phi16"]
    assert reason == "settings changed: test.snapshots_m [0.002, 0.004] -> [0.002], test.x_max_m 0.004 -> 0.003"
    assert any("x040.jpg (0.4 cm)" in w and "not compared" in w for w in run["warnings"])
    metrics = _csv(out / "compare" / "metrics.csv")
    assert set(np.round(metrics["x_m"], 6)) == {0.002}
    assert (out / "track" / "tracks_x040.csv").is_file()  # the photo is still tracked
    assert "not compared" in (out / "report.html").read_text(encoding="utf-8")


def test_the_camera_motion_correction_redoes_the_tracking_only(case, ran, tmp_path):
    out, run, status = _run_again(case, ran, tmp_path, "--set", "imaging.correct_camera_motion=true")
    assert status["track"] == "ran"
    assert status["detect"] == status["settle_phi16"] == status["shear_phi16"] == "skipped"
    assert "camera" in json.loads((out / "track" / "stage.json").read_text())["value"]["photos"][0]


def test_vtk_writes_each_shear_test_for_paraview_without_running_it_again(case, ran, tmp_path, capsys):
    import xml.etree.ElementTree as ET

    capsys.readouterr()
    out, run, status = _run_again(case, ran, tmp_path, "--vtk")
    assert all(st == "skipped" for st in status.values())
    pvd = out / "shear_phi16" / "vtk" / "shear_particles.pvd"
    assert f"ParaView: {pvd}" in capsys.readouterr().out
    files = [d.get("file") for d in ET.parse(pvd).getroot().iter("DataSet")]
    # A, the two photos' snapshots, B and C, less any two that fall on one record
    assert 3 <= len(files) <= 5 and all((pvd.parent / f).is_file() for f in files)


def test_the_run_prints_its_main_figures(ran):
    """rodshear run ends with one line per shear test and per compared photo, read from the
    shear test's summary and the comparison's metrics."""
    import json

    from pipeline.cli_run import results_lines

    stages = [{"name": "shear_phi16", "folder": str(ran / "shear_phi16")}, {"name": "compare", "folder": str(ran / "compare")}]
    lines = results_lines({"stages": stages})
    s = json.loads((ran / "shear_phi16" / "summary.json").read_text())
    assert lines[0].startswith("results")
    assert lines[1] == (f"  shear phi16: peak (t/s)a {s['peak_ratio_apparent']:.3f} at x = {s['x_peak_m'] * 1e3:.2f} mm, "
                        f"residual {s['residual_ratio_apparent']:.3f}, max dy/dx {s['max_dilatancy_rate']:.3f}, "
                        f"energy balance error {s['max_energy_error']:.1e} of the external work")
    metrics = _csv(ran / "compare" / "metrics.csv")
    for line, x in zip(lines[2:], PHOTO_X):
        row = metrics[(metrics["region"] == "all") & np.isclose(metrics["x_m"], x)][0]
        low = metrics[(metrics["region"] == "lower") & np.isclose(metrics["x_m"], x)][0]
        assert line.startswith(f"  photo at x = {x * 1e3:.1f} mm: displacements correlate at {row['correlation']:.3f} "
                               f"(lower half {low['correlation']:.3f}) over {int(row['n'])} rods")
    assert len(lines) == 2 + len(PHOTO_X)
    assert results_lines({"stages": []}) == []


def test_a_second_photo_before_shearing_is_reported_as_the_noise(tmp_path):
    """A photo at x_m = 0 (taken again before shearing) has no displacement field to
    correlate (the correlation is NaN): the run reports what it measures, the noise."""
    from pipeline.cli_run import results_lines

    (tmp_path / "metrics.csv").write_text(
        "x_m,region,n,rmse_m,mean_angle_deg,correlation,rotation_sign_agreement,rotation_rmse_deg\n"
        "0,all,563,1.234e-05,nan,nan,nan,0.456\n0,lower,223,1.1e-05,nan,nan,nan,0.4\n"
        "0.002,all,562,0.000186,4.0,0.988,0.823,4.78\n0.002,lower,223,6.5e-05,0.89,0.999,0.843,1.62\n")
    lines = results_lines({"stages": [{"name": "compare", "folder": str(tmp_path)}]})
    assert lines[1:] == [
        "  photo at x = 0 (before shearing): the measurement's noise is 12.3 um and 0.456 deg RMS over 563 rods",
        "  photo at x = 2.0 mm: displacements correlate at 0.988 (lower half 0.999) over 562 rods, rotation signs "
        "agree for 82%"]


def test_photos_whose_lower_half_did_not_move_by_their_x_m_are_warned_about(case, ran, tmp_path, capsys):
    """The tracked lower half moves with the box (this laboratory's rods lag it by 2-3 %): two
    photos with their x_m swapped are each said to have moved by the other's, by the run's
    tracking stage and by rodshear track."""
    from pipeline.run_case import _track, load_case
    from pipeline.track_checks import shift_note

    cfg, _ = load_case(case, [])
    photos = [case / f"x{round(x * 1e4):03d}.jpg" for x in PHOTO_X]
    kept = _track(case / "before.jpg", photos, [{"x_m": x} for x in PHOTO_X], ran / "detect" / "particles.csv", cfg,
                  tmp_path)
    for item, x in zip(kept["photos"], PHOTO_X):
        assert abs(item["lower_half_dx_m"] - x) < 0.05 * x and shift_note(item) is None
    swapped = _track(case / "before.jpg", photos, [{"x_m": x} for x in PHOTO_X[::-1]], ran / "detect" / "particles.csv",
                     cfg, tmp_path)
    notes = [shift_note(item) for item in swapped["photos"]]
    assert notes[0].startswith(f"photo x020.jpg: the lower half moved {kept['photos'][0]['lower_half_dx_m'] * 1e3:.2f} "
                               "mm in it, but its x_m is 4.00 mm: check the photos' x_m (swapped photos?")
    assert notes[1] is not None and "its x_m is 2.00 mm" in notes[1]
    capsys.readouterr()
    assert main(["track", str(case / "before.jpg"), str(photos[0]), "-o", str(tmp_path / "t.csv"), "--meta",
                 str(case / "case.toml"), "--shift-cm", "0.4", "--quiet"]) == 0
    assert f"warning: {notes[0]}" in capsys.readouterr().out.splitlines()
    # both photos upside down: the rods at the photo's bottom are the fixed upper half's
    turned = []
    for p in (case / "before.jpg", photos[1]):
        turned.append(tmp_path / f"turned_{p.stem}.png")
        cv2.imwrite(str(turned[-1]), cv2.rotate(cv2.imread(str(p)), cv2.ROTATE_180))
    assert main(["track", *map(str, turned), "-o", str(tmp_path / "t2.csv"), "--meta", str(case / "case.toml"),
                 "--shift-cm", "0.4", "--quiet"]) == 0
    said = [ln for ln in capsys.readouterr().out.splitlines() if "the lower half moved" in ln]
    assert len(said) == 1 and "a photo upside down?" in said[0]


def test_a_specimen_narrower_than_the_box_is_warned_about_once(case, tmp_path):
    """The span warning comes from the run, not once more from each friction angle's
    settling in its worker process (with two angles it came twice until Dec 2026).
    A subprocess: the command's own logging, as a user sees it."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", str(case), "-o", str(tmp_path / "out"),
                           "--quiet", "--set", "apparatus.width_m=0.2", "--set", "material.phi_mu_deg=[16, 8]",
                           "--set", "run.processes=2", "--set", "settle.max_time_s=0.002"],
                          capture_output=True, text=True, timeout=600)
    err = proc.stderr
    assert proc.returncode == 2, err  # settling cannot end in 2 ms
    assert err.count("the rods span only") == 1, err
    assert "the rods span only 10 cm of the box's 20 cm width (50%)" in err


def test_photos_mirrored_left_right_are_read_back_with_imaging_mirror(case, ran, tmp_path, capsys):
    """A camera behind the box sees the lower half move to the left. The case's photos
    mirrored (stored as lossless PNG under the same names: photos are read by content) give,
    with imaging.mirror = true, the very particle table and tracks of the case itself; without
    it, the lower half is said to move the wrong way, with the fix."""
    import shutil

    from imaging.io import read_image
    from pipeline.run_case import _track, load_case
    from pipeline.track_checks import shift_note

    mirrored = tmp_path / "mirrored"
    shutil.copytree(case, mirrored)
    names = ["before.jpg"] + [f"x{round(x * 1e4):03d}.jpg" for x in PHOTO_X]
    for name in names:
        ok, png = cv2.imencode(".png", cv2.cvtColor(read_image(case / name)[:, ::-1], cv2.COLOR_RGB2BGR))
        (mirrored / name).write_bytes(png.tobytes())
    # detection: the command line, with the region given on the photo as stored
    capsys.readouterr()
    table = tmp_path / "particles.csv"
    assert main(["detect", str(mirrored / "before.jpg"), "--mirror", "-o", str(table), "--meta",
                 str(mirrored / "case.toml")]) == 0
    assert table.read_bytes() == (ran / "detect" / "particles.csv").read_bytes()
    # a region is given on the photo as stored: mirrored with it
    h, w = read_image(case / "before.jpg").shape[:2]
    roi = [12.0, 5.0, w - 40.0, h - 8.0]
    with_roi = [tmp_path / "roi.csv", tmp_path / "roi_mirrored.csv"]
    assert main(["detect", str(case / "before.jpg"), "--roi", ",".join(map(str, roi)), "-o", str(with_roi[0]),
                 "--meta", str(case / "case.toml")]) == 0
    assert main(["detect", str(mirrored / "before.jpg"), "--mirror", "--roi",
                 ",".join(map(str, [w - 1 - roi[2], roi[1], w - 1 - roi[0], roi[3]])), "-o", str(with_roi[1]),
                 "--meta", str(mirrored / "case.toml")]) == 0
    assert with_roi[0].read_bytes() == with_roi[1].read_bytes()
    # tracking, as the run does it
    photos = [mirrored / n for n in names[1:]]
    during = [{"x_m": x} for x in PHOTO_X]
    cfg, _ = load_case(mirrored, ["imaging.mirror=true"])
    kept = _track(mirrored / "before.jpg", photos, during, table, cfg, tmp_path)
    for x in PHOTO_X:
        name = f"tracks_x{round(x * 1e4):03d}.csv"
        assert (tmp_path / name).read_bytes() == (ran / "track" / name).read_bytes()
    assert all(shift_note(item) is None for item in kept["photos"])
    # not mirrored: the lower half moves to the left, and the note says what to set
    cfg, _ = load_case(mirrored, [])
    plain = tmp_path / "plain.csv"
    assert main(["detect", str(mirrored / "before.jpg"), "-o", str(plain), "--meta", str(mirrored / "case.toml")]) == 0
    (tmp_path / "w").mkdir()
    wrong = _track(mirrored / "before.jpg", photos, during, plain, cfg, tmp_path / "w")
    notes = [shift_note(item) for item in wrong["photos"]]
    assert all(n is not None and "to the left, but the model's moves to the right: set imaging.mirror = true" in n
               for n in notes), notes


def test_a_photo_whose_scale_changed_is_warned_about(case, ran, tmp_path, capsys):
    """A refocus or zoom between the photos scales the later photo: the lower half still
    seems to move by about x_m, but the distances between its rods, which move as one body,
    change by the scale. Measured on the case's photos and on them scaled by 1.01."""
    from imaging.io import read_image
    from pipeline.run_case import _track, load_case
    from pipeline.track_checks import SCALE_CHANGE_WARN, tracking_notes

    cfg, _ = load_case(case, [])
    photos = [case / f"x{round(x * 1e4):03d}.jpg" for x in PHOTO_X]
    during = [{"x_m": x} for x in PHOTO_X]
    (tmp_path / "kept").mkdir()
    kept = _track(case / "before.jpg", photos, during, ran / "detect" / "particles.csv", cfg, tmp_path / "kept")
    for item in kept["photos"]:
        assert abs(item["lower_half_scale"]) < SCALE_CHANGE_WARN / 2 and tracking_notes(item) == []
    zoomed = []
    for p in photos:
        img = read_image(p)
        h, w = img.shape[:2]
        m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), 0.0, 1.01)
        zoomed.append(tmp_path / f"zoomed_{p.stem}.png")
        ok, png = cv2.imencode(".png", cv2.cvtColor(cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_CUBIC,
                                                                   borderMode=cv2.BORDER_REFLECT), cv2.COLOR_RGB2BGR))
        zoomed[-1].write_bytes(png.tobytes())
    (tmp_path / "zoomed").mkdir()
    got = _track(case / "before.jpg", zoomed, during, ran / "detect" / "particles.csv", cfg, tmp_path / "zoomed")
    for item, plain in zip(got["photos"], kept["photos"]):
        assert item["lower_half_scale"] - plain["lower_half_scale"] == pytest.approx(0.01, abs=0.001)
        notes = tracking_notes(item)
        assert len(notes) == 1 and notes[0].startswith(f"photo {item['file']}: the distances between the lower "
                                                       f"half's rods are {100 * item['lower_half_scale']:.2f} % larger")
    capsys.readouterr()
    assert main(["track", str(case / "before.jpg"), str(zoomed[1]), "-o", str(tmp_path / "t.csv"), "--meta",
                 str(case / "case.toml"), "--particles", str(ran / "detect" / "particles.csv"), "--quiet"]) == 0
    said = [ln for ln in capsys.readouterr().out.splitlines() if "distances between the lower half's rods" in ln]
    assert len(said) == 1 and said[0].startswith("warning: photo zoomed_x040.png:")


def test_a_case_with_the_lens_found_from_the_box_tracks_with_it(case, tmp_path):
    """imaging.distortion = "auto": the run's detection finds the lens from the box and its
    tracking reads the rods with that lens; the tracked displacements [m] agree with those
    of the case's own (renderer's) lens to a hundredth of a pixel."""
    from imaging.io import read_image
    from pipeline.case import load_config
    from pipeline.run_case import _detect, _track

    tracks = {}
    for name, overrides in (("given", []), ("auto", ["imaging.distortion=auto"])):
        cfg = load_config(case / "case.toml", overrides)
        folder = tmp_path / name
        folder.mkdir()
        summary = _detect(read_image(case / cfg["photos"]["before"]), cfg, folder)
        assert summary["lens"]["source"] == ("box" if name == "auto" else "given")
        during = cfg["photos"]["during"][-1:]
        _track(case / cfg["photos"]["before"], [case / d["file"] for d in during], during, folder / "particles.csv",
               cfg, folder)
        with open(folder / "tracks_x040.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        tracks[name] = {int(r["id"]): (float(r["dx_m"]), float(r["dy_m"])) for r in rows if r["status"] == "ok"}
        if name == "auto":
            given_k = load_config(case / "case.toml")["imaging"]["distortion"][0]
            assert abs(summary["lens"]["k1"] - given_k) <= max(3 * summary["lens"]["k1_sd"], 2e-4)
    both = sorted(set(tracks["given"]) & set(tracks["auto"]))
    assert len(both) >= 0.99 * len(tracks["given"]) > 50
    diff = np.array([np.subtract(tracks["auto"][i], tracks["given"][i]) for i in both])
    px = 1.0 / (40.0 * 100.0)
    assert np.median(np.abs(diff)) < 0.01 * px and np.abs(diff).max() < 0.1 * px
