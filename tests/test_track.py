"""Tracking rods from the first photo into later ones, against the renderer's truth."""

from __future__ import annotations

import argparse
import csv
import logging

import numpy as np
import pytest

from imaging.bench_track import evaluate, shear_step_pair
from imaging.errors import ImagingError
from imaging.track import Rods, detect_rods, track, track_series


@pytest.fixture(scope="module")
def pair60():
    pair = shear_step_pair(0, 60.0, 0.004)
    rods, _ = detect_rods(pair.before.image, px_per_cm=60.0)
    return pair, rods, track(pair.before.image, pair.after.image, rods, px_per_cm=60.0)


@pytest.fixture(scope="module")
def pair30():
    pair = shear_step_pair(2, 30.0, 0.004)
    rods, _ = detect_rods(pair.before.image, px_per_cm=30.0)
    return pair, rods, track(pair.before.image, pair.after.image, rods, px_per_cm=30.0)


def test_cli_case_file_series(pair30, tmp_path):
    import pipeline.cli_track as cli

    pair, _rods, _ = pair30
    pair.before.write(tmp_path / "before.png")
    pair.after.write(tmp_path / "after.png")
    (tmp_path / "case.toml").write_text(
        '[imaging]\npx_per_cm = 30.0\n'
        '[[photos.during]]\nfile = "after.png"\nx_m = 0.004\n'
        '[[photos.during]]\nfile = "after.png"\nx_m = 0.004\n')
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    out = tmp_path / "tracks.csv"
    args = parser.parse_args([str(tmp_path / "before.png"), "-o", str(out), "--meta", str(tmp_path / "case.toml"),
                              "--quiet"])
    assert cli.run(args) == 0
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    second = [r for r in rows if r["frame"] == "2" and r["status"] == "ok"]
    assert len(second) >= 0.99 * len(rows) / 2
    # the same photo twice: no motion between frames 1 and 2
    inc = np.array([[float(r["inc_dx_px"]), float(r["inc_dy_px"])] for r in second])
    assert np.abs(inc).max() < 1e-3


def _truth_rods(pair):
    t = pair.before.truth
    return Rods(xy_px=np.column_stack([t["x_px"], t["y_px"]]), r_px=t["r_px"], marker_deg=t["marker_deg"],
                size_class=t["size_class"], px_per_m=pair.before.px_per_m)


def test_targets_60_px_per_cm(pair60):
    pair, rods, res = pair60
    m = evaluate(pair, res)
    assert m["n_matched"] == m["n_truth"], "detection missed rods; tracking cannot find them"
    assert m["n_wrong"] == 0
    assert m["recall"] >= 0.999
    assert m["rmse_px"] <= 0.05
    assert m["rmse_deg"] <= 0.3


def test_targets_30_px_per_cm(pair30):
    pair, rods, res = pair30
    m = evaluate(pair, res)
    assert m["n_wrong"] == 0
    assert m["recall"] >= 0.999
    assert m["rmse_px"] <= 0.10
    assert m["rmse_deg"] <= 1.0


def test_rigid_motions_found(pair60):
    pair, _rods, res = pair60
    shift_px = pair.shift_m * pair.before.px_per_m
    modes = np.asarray(res.modes_px)
    # the two halves' motions (the upper half rises, and the frame with it) are peaks
    upper = pair.d_px[pair.d_px[:, 0] < 0.05 * shift_px]
    lower = pair.d_px[pair.d_px[:, 0] > 0.95 * shift_px]
    for part in (upper, lower):
        assert len(part) > 100
        m = np.median(part, axis=0)
        assert np.min(np.hypot(modes[:, 0] - m[0], modes[:, 1] - m[1])) < 1.0


def test_physical_displacement(pair60):
    pair, _rods, res = pair60
    ppm = pair.before.px_per_m
    ok = res.linked
    # no lens model given: metres are pixels / scale, y up
    assert np.allclose(res.d_m[ok, 0], res.d_px[ok, 0] / ppm, atol=1e-9)
    assert np.allclose(res.d_m[ok, 1], -res.d_px[ok, 1] / ppm, atol=1e-9)
    # the lower half moved by the shear displacement along +x
    lower = ok & (res.d_px[:, 0] > 0.9 * pair.shift_m * ppm)
    assert np.median(res.d_m[lower, 0]) == pytest.approx(pair.shift_m, rel=0.02)


def test_different_sizes_is_an_error(pair30):
    pair, rods, _ = pair30
    with pytest.raises(ImagingError, match="differ in size"):
        track(pair.before.image, pair.after.image[:-10], rods)


def test_another_scale_is_an_error(pair30):
    import cv2

    pair, rods, _ = pair30
    h, w = pair.after.image.shape[:2]
    zoomed = cv2.resize(pair.after.image, None, fx=1.15, fy=1.15, interpolation=cv2.INTER_LINEAR)[:h, :w]
    with pytest.raises(ImagingError, match=r"another scale: its rods appear 1\.1[4-6]x"):
        track(pair.before.image, np.ascontiguousarray(zoomed), rods)


def test_another_specimen_links_nothing_wrong(pair30):
    pair, rods, _ = pair30
    # a mirrored photo shows other arrangements and mirrored faces: nothing may link
    other = np.ascontiguousarray(pair.after.image[:, ::-1])
    res = track(pair.before.image, other, rods)
    assert res.linked.sum() == 0
    assert res.summary["n_not_linked"] >= 0.98 * len(res)
    assert "another specimen" in res.summary.get("warning", "")


def test_rods_leaving_the_view(pair30):
    pair, rods, _ = pair30
    k = 40  # the camera's view moves right by k px: rods near the left edge leave it
    after = np.zeros_like(pair.after.image)
    after[:, : -k] = pair.after.image[:, k:]
    res = track(pair.before.image, after, rods)
    truth = _truth_rods(pair)
    x1 = truth.xy_px[:, 0] + pair.d_px[:, 0] - k
    gone = x1 - truth.r_px < 0
    from scipy.spatial import cKDTree

    _, j = cKDTree(truth.xy_px).query(res.xy0_px)
    err = np.hypot(res.d_px[:, 0] - (pair.d_px[j, 0] - k), res.d_px[:, 1] - pair.d_px[j, 1])
    assert np.all(err[res.linked] < 1.0), "a wrong link"
    assert not np.any(res.linked & gone[j])
    assert res.summary["status_counts"]["left_view"] >= 0.8 * gone.sum()
    assert res.linked.sum() >= 0.99 * np.sum(~gone[j] & (x1[j] - truth.r_px[j] > 2))


def test_series_cumulative_and_incremental(pair30):
    pair, rods, _ = pair30
    k = 5  # a second later photo: the same scene seen 5 px further right
    later = np.zeros_like(pair.after.image)
    later[:, : -k] = pair.after.image[:, k:]
    res1, res2 = track_series(pair.before.image, [pair.after.image, later], rods)
    both = res1.linked & res2.linked
    assert both.sum() >= 0.95 * len(res1)
    assert np.allclose(res2.inc_d_px[both, 0], -k, atol=0.05)
    assert np.allclose(res2.inc_d_px[both, 1], 0.0, atol=0.05)
    assert np.allclose(res2.inc_dtheta_deg[both], 0.0, atol=0.3)
    assert np.allclose(res1.inc_d_px[res1.linked], res1.d_px[res1.linked])


def test_cli_writes_tracks(pair30, tmp_path):
    import pipeline.cli_track as cli

    pair, _rods, _ = pair30
    b, a = tmp_path / "before.png", tmp_path / "after.png"
    pair.before.write(b)
    pair.after.write(a)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    out = tmp_path / "tracks.csv"
    args = parser.parse_args([str(b), str(a), "-o", str(out), "--px-per-cm", "30", "--shift-cm", "0.4", "--quiet"])
    assert cli.run(args) == 0
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    need = {"id", "x_px", "y_px", "x1_px", "y1_px", "dx_px", "dy_px", "dtheta_deg", "dx_m", "dy_m", "quality"}
    assert need <= set(rows[0])
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) >= 0.99 * len(rows)
    th = np.array([float(r["dtheta_deg"]) for r in ok])
    assert np.all((th > -180) & (th <= 180))
    # the lower half moved by 0.4 cm = 12 px at 30 px/cm
    dx = np.array([float(r["dx_px"]) for r in ok])
    assert np.sum(np.abs(dx - 12.0) < 1.0) > 100


# --- the compiled pieces against plain NumPy and known warps --------------------------------
def _keys_ref(t):
    t = np.abs(t)
    return np.where(t < 1, (1.5 * t - 2.5) * t * t + 1, np.where(t < 2, ((-0.5 * t + 2.5) * t - 4) * t + 2, 0.0))


def test_bicubic_matches_numpy_reference():
    from imaging.track import _sample_many

    rng = np.random.default_rng(5)
    img = rng.normal(size=(20, 24))
    x = rng.uniform(1, 21, 200)
    y = rng.uniform(1, 17, 200)
    ref = np.empty(200)
    for k in range(200):
        ix, iy = int(np.floor(x[k])), int(np.floor(y[k]))
        wx = _keys_ref(x[k] - np.arange(ix - 1, ix + 3))
        wy = _keys_ref(y[k] - np.arange(iy - 1, iy + 3))
        ref[k] = wy @ img[iy - 1 : iy + 3, ix - 1 : ix + 3] @ wx
    assert np.allclose(_sample_many(img, x, y), ref, atol=1e-12)
    # cubic convolution reproduces a linear ramp exactly
    ramp = np.add.outer(0.3 * np.arange(20), 0.7 * np.arange(24))
    assert np.allclose(_sample_many(ramp, x, y), 0.3 * y + 0.7 * x, atol=1e-12)


def test_refine_recovers_a_known_rigid_warp():
    import cv2

    from imaging.track import MASK_R, _refine, _smooth, _templates

    rng = np.random.default_rng(11)
    h, w = 160, 200
    img0 = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), 1.5)
    centres = np.array([[60.3, 70.6], [130.7, 85.2]])
    t_true = np.array([[2.37, -1.61], [-3.2, 0.45]])
    th_true = np.array([4.0, -7.5])  # deg, CCW on screen
    img1 = np.zeros_like(img0)
    # each disc of the later image is the first image turned about the rod centre and moved
    yy, xx = np.mgrid[0:h, 0:w]
    for c, t, th in zip(centres, t_true, th_true):
        m = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), float(th), 1.0)
        m[:, 2] += t
        warped = cv2.warpAffine(img0, m, (w, h), flags=cv2.INTER_CUBIC)
        disc = (xx - c[0] - t[0]) ** 2 + (yy - c[1] - t[1]) ** 2 < 30 ** 2
        img1[disc] = warped[disc]
    rods = Rods(xy_px=centres, r_px=[25.0, 25.0])
    rad = MASK_R * rods.r_px
    p0 = np.column_stack([t_true + 0.8, np.radians(th_true - 2.0)])
    sel = np.arange(2)
    p1, *_ = _refine(_smooth(img1, 1.5), _templates(_smooth(img0, 1.5), rods, rad, False), rods, p0, sel)
    p2, z, zt, _it = _refine(img1, _templates(img0, rods, rad, False), rods, p1, sel)
    assert np.allclose(p2[:, :2], t_true, atol=0.02)
    assert np.allclose(np.degrees(p2[:, 2]), th_true, atol=0.1)
    assert np.all(z > 0.99)


@pytest.fixture(scope="module")
def small_no_marker():
    pair = shear_step_pair(4, 60.0, 0.004, no_marker_frac=1.0, width_m=0.10, height_m=0.08, lower_depth_m=0.04)
    rods = _truth_rods(pair)
    return pair, track(pair.before.image, pair.after.image, rods)


def test_rotation_from_texture_without_markers(small_no_marker):
    pair, res = small_no_marker
    m = evaluate(pair, res)
    assert m["n_wrong"] == 0
    assert m["recall"] >= 0.95  # small rods with faint texture are refused, not guessed
    assert m["rmse_deg"] <= 0.6  # texture only; with markers 0.19 deg at this scale
    assert m["rmse_px"] <= 0.05


def test_one_centimetre_shift_makes_no_wrong_link():
    pair = shear_step_pair(5, 30.0, 0.010, width_m=0.10, height_m=0.08, lower_depth_m=0.04)
    res = track(pair.before.image, pair.after.image, _truth_rods(pair))
    m = evaluate(pair, res)
    assert m["n_wrong"] == 0
    assert m["recall"] >= 0.97


# --- a DEM direct shear test: non-affine motion, rolling rods, rods dropping at the ends --
def _read_table(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture(scope="module")
def dem_case(tmp_path_factory):
    from imaging.io import read_image
    from pipeline.make_samples import make_case

    d = tmp_path_factory.mktemp("dem_case")
    make_case(d, seed=11, px_per_cm=40.0, x_max=0.004, height_m=0.05, width_m=0.10, lower_depth_m=0.025,
              photo_x=(0.002, 0.004), phis=(16,))
    t0 = _read_table(d / "truth" / "before.csv")
    rods = Rods(xy_px=np.column_stack([t0["x_px"], t0["y_px"]]), r_px=t0["r_px"], marker_deg=t0["marker_deg"],
                size_class=t0["size_class"].astype(int), px_per_m=4000.0)
    names = ("x020", "x040")
    res = track_series(read_image(d / "before.jpg"), [read_image(d / f"{k}.jpg") for k in names], rods,
                       shift_priors_px=[(8.0, 0.0), (16.0, 0.0)])
    truth = []
    for k in names:
        t1 = _read_table(d / "truth" / f"{k}.csv")
        mo = _read_table(d / "truth" / f"{k}_motion.csv")
        truth.append((np.column_stack([t1["x_px"] - t0["x_px"], t1["y_px"] - t0["y_px"]]), mo["dtheta_deg"]))
    return rods, res, truth


def test_dem_shear_links_rods_moving_unlike_their_neighbours(dem_case):
    from scipy.spatial import cKDTree

    rods, results, truth = dem_case
    pairs = cKDTree(rods.xy_px).query_pairs(1.3 * 2 * rods.r_px.max(), output_type="ndarray")
    for res, (d_true, th_true) in zip(results, truth):
        ok = res.linked
        err = np.hypot(*(res.d_px - d_true).T)
        err_deg = np.abs(180.0 - np.mod(180.0 - (res.dtheta_deg - th_true), 360.0))
        # a wrong link (a look-alike, a jump onto a neighbour) is worse than a missing one
        assert not np.any(ok & ((err > 1.0) | (err_deg > 5.0))), "a wrong link"
        assert ok.mean() >= 0.98
        assert np.sqrt(np.mean(err[ok] ** 2)) <= 0.10
        assert np.sqrt(np.mean(err_deg[ok] ** 2)) <= 1.0
        # rods whose true motion differs by more than half a small radius from that of a
        # touching neighbour (the shear zone, a small rod among large ones, rods dropping
        # at the ends of the shear plane) are linked like the rest
        i, j = pairs.T
        touch = np.hypot(*(rods.xy_px[i] - rods.xy_px[j]).T) <= 1.3 * (rods.r_px[i] + rods.r_px[j])
        unlike = touch & (np.hypot(*(d_true[i] - d_true[j]).T) > 0.5 * rods.r_px.min())
        odd = np.unique(np.concatenate([i[unlike], j[unlike]]))
        assert len(odd) >= 10
        assert ok[odd].mean() >= 0.95


def test_a_tilted_camera_gives_displacements_in_the_box_frame(tmp_path):
    """Both photos taken by a camera turned by 2 deg: the detection levels the frame and the
    tracks come out in the box's axes (not levelled, the lower half's 4 mm along +x would
    have 0.14 mm across it); rods read back from the particles table (markers turned back onto the screen) track the same."""
    import cv2

    from imaging.track import rods_from_table

    pair = shear_step_pair(2, 30.0, 0.004, options={"distortion": (0.0, 0.0)})

    def turned(image):
        h, w = image.shape[:2]
        m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), 2.0, 1.0)
        return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    b, a = turned(pair.before.image), turned(pair.after.image)
    rods, det = detect_rods(b, px_per_cm=30.0)
    assert det.tilt_deg == pytest.approx(2.0, abs=0.05) and rods.tilt_deg == det.tilt_deg
    res = track(b, a, rods)
    ok = res.linked
    assert ok.mean() > 0.97
    ppm = pair.before.px_per_m
    lower = ok & (det.xy_m[:, 1] < 0.03)           # rods of the lower half, well below the plane
    assert lower.sum() > 50
    assert np.median(res.d_m[lower, 0]) == pytest.approx(pair.shift_m, rel=0.02)
    # every rod against the truth (matched by position in the box frame): displacements in
    # the box's axes, rotations unchanged by the camera's turn
    from scipy.spatial import cKDTree

    truth_xy = np.column_stack([pair.before.truth["x_m"], pair.before.truth["y_m"]])
    dist, j = cKDTree(truth_xy).query(det.xy_m)
    assert dist.max() < 2e-4
    d_true = np.column_stack([pair.d_px[j, 0], -pair.d_px[j, 1]]) / ppm
    err = np.hypot(*(res.d_m[ok] - d_true[ok]).T)
    assert np.median(err) < 30e-6 and np.percentile(err, 95) < 100e-6, (np.median(err), np.percentile(err, 95))
    assert np.median(np.abs(res.dtheta_deg[ok] - pair.dtheta_deg[j[ok]])) < 0.5
    det.write_outputs(tmp_path / "particles.csv")
    from_table = rods_from_table(tmp_path / "particles.csv")
    assert from_table.tilt_deg == pytest.approx(det.tilt_deg) and from_table.px_per_m == pytest.approx(det.px_per_m)
    assert np.allclose(from_table.marker_deg, rods.marker_deg, atol=1e-3, equal_nan=True)
    res_t = track(b, a, from_table)
    assert np.array_equal(res_t.linked, res.linked)
    assert np.allclose(res_t.d_m[ok], res.d_m[ok], atol=1e-7)
    assert np.allclose(res_t.dtheta_deg[ok], res.dtheta_deg[ok], atol=0.05)


# ------------------------------------------------------------------ a camera that moved
#: a view of the box that does not change between the photos (the renderer's default frame
#: grows with the lower half's shift and the upper half's walls with the plate)
_STILL_VIEW = {"distortion": (0.0, 0.0), "view_m": (-0.02, 0.22, -0.02, 0.14), "upper_depth_m": 0.07}


@pytest.fixture(scope="module")
def moved_camera():
    """A shear step photographed by a camera that was then moved by (5.3, -3.7) px and turned
    by 0.4 deg about the photo's centre."""
    import cv2

    pair = shear_step_pair(2, 30.0, 0.004, options=_STILL_VIEW)
    h, w = pair.before.image.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), 0.4, 1.0)
    m[:, 2] += (5.3, -3.7)
    moved = cv2.warpAffine(pair.after.image, m, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    rods, _det = detect_rods(pair.before.image, px_per_cm=30.0)
    from scipy.spatial import cKDTree

    dist, j = cKDTree(np.column_stack([pair.before.truth["x_px"], pair.before.truth["y_px"]])).query(rods.xy_px)
    assert dist.max() < 0.5
    d_true = np.column_stack([pair.d_px[j, 0], -pair.d_px[j, 1]]) / pair.before.px_per_m
    return pair, moved, rods, d_true, pair.dtheta_deg[j]


def _errors(res, d_true, dth_true):
    ok = res.linked
    err = np.hypot(*(res.d_m[ok] - d_true[ok]).T)
    return ok.mean(), np.median(err), np.median(np.abs(res.dtheta_deg[ok] - dth_true[ok]))


def test_a_camera_moved_between_photos_is_taken_out(moved_camera):
    """Measured on the parts beside the upper half, the camera's motion is found to 0.05 px
    and 0.01 deg and removed: the tracks agree with the truth as well as a still camera's,
    where without the correction every rod is 2.2 mm off."""
    from imaging.track import upper_box_mask

    pair, moved, rods, d_true, dth_true = moved_camera
    mask = upper_box_mask(moved.shape[:2], rods, 0.05)
    assert 0.02 < mask.mean() < 0.2
    raw = track(pair.before.image, moved, rods)
    share, err, dth = _errors(raw, d_true, dth_true)
    assert err > 1.5e-3 and raw.summary["camera"] == {"measured": False, "note": "not measured (no fixed region given)"}
    res = track(pair.before.image, moved, rods, fixed_mask=mask)
    cam = res.summary["camera"]
    assert cam["measured"] and cam["cc"] > 0.95
    assert cam["dx_px"] == pytest.approx(5.3, abs=0.05) and cam["dy_px"] == pytest.approx(-3.7, abs=0.05)
    assert cam["rot_deg"] == pytest.approx(0.4, abs=0.01)
    share, err, dth = _errors(res, d_true, dth_true)
    assert share > 0.97 and err < 30e-6 and dth < 0.5, (share, err, dth)
    # the rod is still reported where it is seen in the later photo
    ok = res.linked
    assert np.allclose(res.xy1_px[ok], rods.xy_px[ok] + res.cand_d_px[ok])
    # a still camera: nothing (measurable) to remove
    still = track(pair.before.image, pair.after.image, rods, fixed_mask=mask)
    assert np.hypot(still.summary["camera"]["dx_px"], still.summary["camera"]["dy_px"]) < 0.1
    assert abs(still.summary["camera"]["rot_deg"]) < 0.01
    # a photo that shows nothing beside the box: said so, and nothing is corrected
    none = track(pair.before.image, moved, rods, fixed_mask=np.zeros_like(mask))
    assert not none.summary["camera"]["measured"] and "too little beside the upper box" in none.summary["camera"]["note"]
    assert np.allclose(none.d_m[none.linked], raw.d_m[none.linked], equal_nan=True)


def test_a_camera_motion_is_removed_through_a_distorting_lens():
    """A camera's motion is rigid in the undistorted view: with the renderer's barrel lens
    (k1 = -0.02) the later photo is made by moving the undistorted view by (8, 5) px and
    0.3 deg; the motion is found in that view and the tracks match the truth."""
    import math

    import cv2

    from imaging.lens import LensModel
    from imaging.track import upper_box_mask

    pair = shear_step_pair(2, 30.0, 0.004, options={k: v for k, v in _STILL_VIEW.items() if k != "distortion"})
    lens = LensModel(*pair.before.lens.k)
    assert lens.k1 == -0.02
    h, w = pair.after.image.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    u = lens.undistort(np.column_stack([xs.ravel(), ys.ravel()]), (h, w))
    c, phi = np.array([(w - 1) / 2.0, (h - 1) / 2.0]), -math.radians(0.3)  # 0.3 deg counter-clockwise on screen
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    src = lens.distort((u - c - (8.0, 5.0)) @ rot + c, (h, w)).astype(np.float32)
    moved = cv2.remap(pair.after.image, src[:, 0].reshape(h, w), src[:, 1].reshape(h, w), cv2.INTER_CUBIC,
                      borderMode=cv2.BORDER_REPLICATE)
    rods, det = detect_rods(pair.before.image, px_per_cm=30.0, distortion=lens.k)
    res = track(pair.before.image, moved, rods, fixed_mask=upper_box_mask((h, w), rods, 0.05))
    cam = res.summary["camera"]
    # the renderer draws the frame's and the background's texture anew in each photo, which
    # limits the fit to ~0.1 px and 0.01 deg (measured (7.91, 5.04) px, 0.290 deg; a still camera
    # measures 0.07-0.09 px)
    assert cam["dx_px"] == pytest.approx(8.0, abs=0.15) and cam["dy_px"] == pytest.approx(5.0, abs=0.15)
    assert cam["rot_deg"] == pytest.approx(0.3, abs=0.02)
    from scipy.spatial import cKDTree

    _dist, j = cKDTree(np.column_stack([pair.before.truth["x_m"], pair.before.truth["y_m"]])).query(det.xy_m)
    t0, t1 = pair.before.truth, pair.after.truth  # physical: the lens's distortion is not in them
    d_true = np.column_stack([t1["x_m"] - t0["x_m"], t1["y_m"] - t0["y_m"]])[j]
    ok = res.linked
    assert ok.mean() > 0.97 and np.median(np.hypot(*(res.d_m[ok] - d_true[ok]).T)) < 45e-6  # measured 37 um


def test_the_command_line_and_the_case_run_remove_a_camera_motion(moved_camera, tmp_path, capsys):
    """``--set imaging.correct_camera_motion=true``: rodshear track says how the camera moved and
    writes corrected tracks; the tracking stage of rodshear run does the same and records it."""
    import cv2

    from imaging.track import rods_from_detection
    from pipeline.case import load_config
    from pipeline.cli import main
    from pipeline.run_case import _track

    pair, moved, rods, d_true, _dth = moved_camera
    cv2.imwrite(str(tmp_path / "before.png"), pair.before.image[..., ::-1])
    cv2.imwrite(str(tmp_path / "after.png"), moved[..., ::-1])
    out = tmp_path / "tracks.csv"
    assert main(["track", str(tmp_path / "before.png"), str(tmp_path / "after.png"), "-o", str(out),
                 "--px-per-cm", "30", "--quiet", "--set", "imaging.correct_camera_motion=true"]) == 0
    text = capsys.readouterr().out
    assert "the camera moved by (5.3" in text and "-3.7" in text and "turned by 0.4" in text
    def table(path):
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        return (np.array([r["status"] == "ok" for r in rows]),
                np.array([[float(r["dx_m"] or "nan"), float(r["dy_m"] or "nan")] for r in rows]))

    ok, d = table(out)
    assert ok.mean() > 0.97 and np.median(np.hypot(*(d[ok] - d_true[ok]).T)) < 30e-6
    # the run's tracking stage, from the particle table
    _rods, det = detect_rods(pair.before.image, px_per_cm=30.0)
    det.write_outputs(tmp_path / "particles.csv")
    assert np.allclose(rods_from_detection(det).xy_px, rods.xy_px)
    cfg = load_config(None, ["imaging.correct_camera_motion=true", "imaging.px_per_cm=30"])
    (tmp_path / "track").mkdir()
    value = _track(tmp_path / "before.png", [tmp_path / "after.png"], [{"file": "after.png", "x_m": 0.004}],
                   tmp_path / "particles.csv", cfg, tmp_path / "track")
    cam = value["photos"][0]["camera"]
    assert cam["measured"] and cam["dx_px"] == pytest.approx(5.3, abs=0.05)
    ok_run, d_run = table(tmp_path / "track" / "tracks_x040.csv")
    assert np.array_equal(ok_run, ok) and np.allclose(d_run[ok], d[ok], atol=2e-6)  # the table keeps 1e-4 px
    # and the run's closing lines say so
    import json

    from pipeline.cli_run import results_lines

    (tmp_path / "track" / "stage.json").write_text(json.dumps({"value": value}))
    lines = results_lines({"stages": [{"name": "track", "folder": str(tmp_path / "track")}]})
    assert len(lines) == 2 and lines[1].startswith("  photo after.png: the camera moved by (5.3")


def test_a_particle_table_saved_by_a_spreadsheet_keeps_its_ids(tmp_path):
    """Excel saves CSV with a UTF-8 byte-order mark: the first column was then read as
    "\\ufeffid", so the ids of a sorted table fell back to the row numbers."""
    from imaging.track import rods_from_table

    path = tmp_path / "particles.csv"
    path.write_bytes(b"\xef\xbb\xbfid,x_px,y_px,r_px,x_m,y_m,r_m,size_class\r\n"
                     b"7,10.0,20.0,5.0,0.01,0.02,0.0025,0\r\n3,40.0,20.0,5.0,0.03,0.02,0.0025,0\r\n")
    rods = rods_from_table(path)
    assert rods.ids.tolist() == [7, 3] and rods.xy_px[1].tolist() == [40.0, 20.0]
    from pipeline.model_stages import read_particle_table  # the settling stage's reader

    assert read_particle_table(path)["id"].tolist() == [7, 3]
    # a spreadsheet in a locale with decimal commas separates by semicolons
    path.write_text("id;x_px;y_px;r_px\n7;10,0;20,0;5,0\n")
    with pytest.raises(ImagingError, match="is separated by semicolons"):
        rods_from_table(path)


def test_tracks_use_the_lens_the_detection_found(pair30, tmp_path, capsys, caplog):
    """`rodshear detect --distortion auto`, then `rodshear track --particles` with
    imaging.distortion = "auto": the rods are read with the lens the detection found (its
    summary), and the displacements in metres agree with those of the renderer's lens given."""
    import json

    from imaging.track import rods_from_table
    from pipeline.cli import main

    pair, _rods, _ = pair30
    k = pair.before.lens.k
    assert k[0] != 0.0
    b, a = tmp_path / "before.png", tmp_path / "after.png"
    pair.before.write(b)
    pair.after.write(a)
    runs = {}
    for name, lens in (("auto", "auto"), ("given", f"[{k[0]!r}, {k[1]!r}]")):
        table = tmp_path / f"p_{name}.csv"
        flag = "auto" if name == "auto" else f"{k[0]!r},{k[1]!r}"
        assert main(["detect", str(b), "-o", str(table), "--px-per-cm", "30", f"--distortion={flag}"]) == 0
        out = tmp_path / f"t_{name}.csv"
        assert main(["track", str(b), str(a), "--particles", str(table), "--px-per-cm", "30", "--set",
                     f"imaging.distortion={lens}", "-o", str(out), "--quiet"]) == 0
        with open(out, newline="") as fh:
            runs[name] = {int(r["id"]): (float(r["dx_m"]), float(r["dy_m"])) for r in csv.DictReader(fh)
                          if r["status"] == "ok"}
    found = json.loads((tmp_path / "p_auto.summary.json").read_text())["lens"]
    assert found["source"] == "box" and rods_from_table(tmp_path / "p_auto.csv", lens_k=None).lens_k == (
        found["k1"], 0.0)
    # read with another lens than its detection's, the table is warned about
    with caplog.at_level(logging.WARNING, logger="imaging.track"):
        rods_from_table(tmp_path / "p_auto.csv", lens_k=(0.0, 0.0))
    assert "p_auto.csv was detected with the lens k1 = " in caplog.text and "but is read with k1 = 0" in caplog.text
    both = sorted(set(runs["auto"]) & set(runs["given"]))
    assert len(both) >= 0.99 * len(runs["given"])
    diff = np.array([np.subtract(runs["auto"][i], runs["given"][i]) for i in both])
    ppm = pair.before.px_per_m
    assert np.median(np.abs(diff)) < 0.01 / ppm and np.abs(diff).max() < 0.1 / ppm
    # a table with no record of its lens is refused in one line
    (tmp_path / "p_auto.summary.json").unlink()
    capsys.readouterr()
    assert main(["track", str(b), str(a), "--particles", str(tmp_path / "p_auto.csv"), "--px-per-cm", "30", "--set",
                 "imaging.distortion=auto", "-o", str(tmp_path / "t.csv"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "has no record of the lens its detection used" in err
