"""Detection accuracy on freshly rendered photos, against the renderer's ground truth.

The photos use the renderer's default camera (blur 0.8 px, barrel distortion k1 = -0.02,
vignetting, illumination gradient, noise, JPEG 92), the detector gets only the scale
and the distortion coefficients; the thresholds are those of the issue.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from imaging.bench import match_truth
from imaging.detect import detect
from imaging.errors import ImagingError
from imaging.packing import bidisperse_packing
from imaging.render import RenderOptions, render_specimen

BOX_W = 0.20


@pytest.fixture(scope="module")
def packing():
    """A settled bidisperse specimen 20 cm x 6 cm (~330 rods), markers at random angles."""
    rng = np.random.default_rng(12345)
    pk = bidisperse_packing(width_m=BOX_W, height_m=0.06, rng=rng)
    marker = rng.uniform(0.0, 360.0, len(pk.r_m))
    return pk, marker


def _render(packing, px_per_cm, seed=7, **opts):
    pk, marker = packing
    return render_specimen(pk.xy_m, pk.r_m, marker, box_width_m=BOX_W,
                           options=RenderOptions(px_per_cm=px_per_cm, **opts), rng=seed, size_class=pk.size_class)


@pytest.fixture(scope="module")
def photo30(packing):
    return _render(packing, 30.0)


@pytest.fixture(scope="module")
def photo60(packing):
    return _render(packing, 60.0)


def _check(m, *, recall, centre, marker, radius=0.15, radius_bias=0.10):
    assert m["recall"] >= recall, m
    assert m["precision"] >= recall, m
    assert m["class_errors"] == 0, m
    assert m["centre_rmse_px"] <= centre, m
    assert m["radius_rmse_px"] <= radius, m
    assert abs(m["radius_bias_px"]) <= radius_bias, m
    assert m["marker_found"] >= 0.99, m
    assert m["marker_rmse_deg"] <= marker, m


def test_accuracy_30px_per_cm(photo30):
    res = detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k)
    m = match_truth(res, photo30.truth, tol_px=0.125 * 30)
    _check(m, recall=0.995, centre=0.20, marker=1.5)


def test_accuracy_60px_per_cm(photo60):
    res = detect(photo60.image, px_per_cm=60.0, distortion=photo60.lens.k)
    m = match_truth(res, photo60.truth, tol_px=0.125 * 60)
    _check(m, recall=0.999, centre=0.10, marker=0.5)


def test_the_distance_transform_is_exact_and_the_same_on_every_call():
    """OpenCV's precise transform wobbles by one ulp between calls with one thread; ours
    equals SciPy's exact Euclidean transform on every call."""
    import cv2
    from scipy import ndimage

    from imaging.detect import exact_distance

    rng = np.random.default_rng(3)
    mask = cv2.morphologyEx((rng.random((240, 360)) > 0.02).astype(np.uint8), cv2.MORPH_OPEN, np.ones((9, 9), np.uint8))
    truth = ndimage.distance_transform_edt(mask).astype(np.float32)
    n = cv2.getNumThreads()
    try:
        for threads in (1, 1, 1, n, n):
            cv2.setNumThreads(threads)
            assert np.array_equal(exact_distance(mask), truth)
    finally:
        cv2.setNumThreads(n)


def test_the_same_photo_gives_the_same_rods_on_every_call(photo30):
    """Deterministic: the same photo gives the same numbers to the last bit, whatever
    OpenCV's thread count (a one-ulp wobble had moved one rod by 0.009 px between calls)."""
    import cv2

    n = cv2.getNumThreads()
    try:
        runs = []
        for threads in (1, 1, 1, n):
            cv2.setNumThreads(threads)
            runs.append(detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k))
    finally:
        cv2.setNumThreads(n)
    for res in runs[1:]:
        assert np.array_equal(res.xy_px, runs[0].xy_px) and np.array_equal(res.r_px, runs[0].r_px)


def test_physical_frame_matches_truth(photo60):
    """x_m, y_m (undistorted, origin at the inner bottom-left corner) agree with the input."""
    res = detect(photo60.image, px_per_cm=60.0, distortion=photo60.lens.k)
    t_xy = np.column_stack([photo60.truth["x_px"], photo60.truth["y_px"]])
    d, j = cKDTree(t_xy).query(res.xy_px)
    assert np.all(d < 1.0)
    err_m = res.xy_m - np.column_stack([photo60.truth["x_m"], photo60.truth["y_m"]])[j]
    px = 1.0 / photo60.px_per_m
    # the origin comes from the rods against the walls and the floor: a fraction of a px
    assert np.sqrt(np.mean(np.sum(err_m**2, axis=1))) < 0.35 * px
    np.testing.assert_allclose(res.r_m, photo60.truth["r_m"][j], rtol=1e-9)
    # the measured radius (kept beside the nominal one) within ~0.1 px
    assert np.sqrt(np.mean((res.r_m_measured - photo60.truth["r_m"][j]) ** 2)) < 0.1 * px
    np.testing.assert_allclose(res.origin_px, photo60.origin_px, atol=0.35)


def test_scale_from_box_width(photo30):
    """Without a scale, the box's inner width (20 cm) gives it to better than 0.2 %."""
    res = detect(photo30.image, px_per_cm=None, distortion=photo30.lens.k, box_width_m=BOX_W)
    assert res.px_per_m == pytest.approx(photo30.px_per_m, rel=2e-3)
    m = match_truth(res, photo30.truth, tol_px=0.125 * 30)
    assert m["recall"] >= 0.995 and m["class_errors"] == 0


def test_hard_lighting_and_low_contrast(packing):
    """Strong uneven lighting plus low contrast and more noise, at 40 px/cm."""
    rr = _render(packing, 40.0, seed=11, illumination_gradient=(0.5, -0.35), vignetting=0.45,
                 contrast=0.5, noise_sigma=3.0)
    res = detect(rr.image, px_per_cm=40.0, distortion=rr.lens.k)
    m = match_truth(res, rr.truth, tol_px=0.125 * 40)
    assert m["recall"] >= 0.999 and m["precision"] >= 0.999, m
    assert m["class_errors"] == 0
    assert m["centre_rmse_px"] <= 0.15, m
    assert m["marker_rmse_deg"] <= 1.5, m  # the 30 px/cm bound (40 px/cm, hard light)
    assert m["marker_found"] >= 0.98, m


def test_no_markers_gives_empty_angles(packing):
    rr = _render(packing, 40.0, seed=3, marker=False)
    res = detect(rr.image, px_per_cm=40.0, distortion=rr.lens.k)
    m = match_truth(res, rr.truth, tol_px=5.0)
    assert m["recall"] >= 0.999
    assert np.mean(np.isfinite(res.marker_deg)) < 0.01  # texture is not taken for a marker


def test_free_sizes_finds_the_two_classes(photo60):
    res = detect(photo60.image, px_per_cm=60.0, distortion=photo60.lens.k, free_sizes=True)
    m = match_truth(res, photo60.truth, tol_px=7.5)
    assert m["recall"] >= 0.999 and m["class_errors"] == 0
    np.testing.assert_allclose(np.sort(res.class_diameters_m), [0.005, 0.009], rtol=0.06)


def test_roi_excludes_outside_and_sets_the_origin(photo30):
    """An explicit ROI keeps only the rods whose centres lie in it, and its lower left corner
    is the origin of x_m, y_m (the box's inner wall is not looked for)."""
    x0, y0 = photo30.roi_px[:, 0].min(), photo30.roi_px[:, 1].min()
    x1, y1 = photo30.roi_px[:, 0].max(), photo30.roi_px[:, 1].max()
    x0 += 90.0  # 3 cm inside the box's left wall
    xm = 0.5 * (x0 + x1)
    res = detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k, roi_px=(x0, y0, xm, y1))
    assert np.all((res.xy_px[:, 0] >= x0 - 1e-9) & (res.xy_px[:, 0] <= xm + 1e-9))
    t = photo30.truth
    inside = (t["x_px"] > x0 + 0.45 * 30) & (t["x_px"] < xm - 0.45 * 30)
    assert len(res) >= inside.sum() > 50
    # the expected origin: the ROI's corners in the renderer's ideal frame (its own lens)
    cu = photo30.lens.undistort(np.array([[x0, y0], [x0, y1], [xm, y1]]), photo30.image.shape[:2])
    left, bottom = cu[:, 0].min(), cu[:, 1].max()
    d, k = cKDTree(np.column_stack([t["x_px"], t["y_px"]])).query(res.xy_px, distance_upper_bound=3.0)
    assert np.isfinite(d).all()
    want_x = (t["x_px_ideal"][k] - left) / photo30.px_per_m
    want_y = (bottom - t["y_px_ideal"][k]) / photo30.px_per_m
    tol = 0.3 / photo30.px_per_m  # 0.3 px: three times the centre RMSE at 30 px/cm
    assert np.abs(res.xy_m[:, 0] - want_x).max() < tol and np.abs(res.xy_m[:, 1] - want_y).max() < tol
    # and that origin is not the wall's: the rods' x_m are 3 cm short of their true ones
    assert abs(np.median(t["x_m"][k] - res.xy_m[:, 0]) - 0.03) < 0.002


def test_summary_reports_classes_and_gaps(photo30):
    res = detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k)
    s = res.summary
    counts = np.bincount(photo30.truth["size_class"])
    assert s["count_per_class"] == [int(c) for c in counts]
    # mass ratio of the renderer's packing is 3 : 2 by construction (within a rod or two)
    assert s["mass_ratio"][0] == pytest.approx(0.6, abs=0.03)
    g = s["neighbour_gaps"]
    assert g["n_pairs"] > len(res)  # a dense packing has > 2 contacts per rod
    assert g["max_overlap_px"] < 0.5  # digitisation leaves no large overlaps
    text = res.summary_text()
    assert "class 0" in text and "overlapping" in text


def test_blank_and_rodless_images_raise():
    with pytest.raises(ImagingError, match="blank"):
        detect(np.zeros((200, 300, 3), np.uint8), px_per_cm=30.0)
    with pytest.raises(ImagingError, match="blank"):
        detect(np.full((200, 300), 255, np.uint8), px_per_cm=30.0)
    # a smooth ramp: contrast but no faces
    ramp = np.tile(np.linspace(0, 255, 300).astype(np.uint8), (200, 1))
    with pytest.raises(ImagingError, match="no rod"):
        detect(ramp, px_per_cm=30.0)


def test_wrong_scale_raises(photo30):
    with pytest.raises(ImagingError, match="no rod matches the nominal diameters"):
        detect(photo30.image, px_per_cm=80.0, distortion=photo30.lens.k)


@pytest.mark.parametrize("true, wrong", [(60.0, 30.0), (30.0, 22.5), (30.0, 45.0), (30.0, 60.0)])
def test_scale_off_by_a_factor_raises_and_names_the_true_one(request, true, wrong):
    """At half the true scale the small rods pass for large ones (only the large are lost),
    at twice it the large pass for small ones: refused, with the scale the sizes give."""
    photo = request.getfixturevalue(f"photo{true:.0f}")
    with pytest.raises(ImagingError, match="round faces match the nominal diameters") as err:
        detect(photo.image, px_per_cm=wrong, distortion=photo.lens.k)
    suggested = float(re.search(r"at ~([0-9.]+) px/cm", str(err.value)).group(1))
    assert suggested == pytest.approx(true, rel=0.05)


def test_rods_fewer_than_10_px_across_are_refused(packing, photo30):
    """Below 10 px across rods are lost with no other sign (on this packing all 327 are found
    at 20 px/cm, 319 at 18, 261 at 16): such a photo, or a scale that makes the rods so
    small, is refused whether the scale is given, measured from the box or not used."""
    pk, _ = packing
    rr = _render(packing, 20.0)
    assert len(detect(rr.image, px_per_cm=20.0, distortion=rr.lens.k)) == len(pk.r_m)
    assert len(detect(rr.image, free_sizes=True, distortion=rr.lens.k)) == len(pk.r_m)
    rr = _render(packing, 18.0)
    for kw in ({"px_per_cm": 18.0}, {}):          # given; measured from the box width
        with pytest.raises(ImagingError, match="0.5 cm rods are only 9.0 px across") as err:
            detect(rr.image, distortion=rr.lens.k, **kw)
        assert "higher resolution" in str(err.value) and "20 px/cm" in str(err.value)
    with pytest.raises(ImagingError, match=r"the smallest rods measure only [0-9.]+ px across"):
        detect(rr.image, free_sizes=True, distortion=rr.lens.k)
    with pytest.raises(ImagingError, match="0.5 cm rods are only 7.5 px across"):  # half the scale of a good photo
        detect(photo30.image, px_per_cm=15.0, distortion=photo30.lens.k)


def test_scale_slightly_too_large_raises(photo30):
    """10 % too large: the nominal rods overlap their neighbours by ~0.5 mm, which rigid rods
    cannot; the contacts give the true scale."""
    with pytest.raises(ImagingError, match="overlap") as err:
        detect(photo30.image, px_per_cm=33.0, distortion=photo30.lens.k)
    implied = float(re.search(r"give ~([0-9.]+) px/cm", str(err.value)).group(1))
    assert implied == pytest.approx(30.0, rel=0.02)


def test_scale_slightly_too_small_warns(photo30, caplog):
    """10 % too small: the rods stand apart, which a loose specimen may; a warning, not an error."""
    with caplog.at_level(logging.WARNING, logger="imaging.detect"):
        res = detect(photo30.image, px_per_cm=27.0, distortion=photo30.lens.k)
    assert len(res) == len(photo30.truth["x_px"])
    msgs = [r.getMessage() for r in caplog.records if "stand apart" in r.getMessage()]
    assert len(msgs) == 1
    implied = float(re.search(r"give ~([0-9.]+) px/cm", msgs[0]).group(1))
    assert implied == pytest.approx(30.0, rel=0.02)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="imaging.detect"):
        detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k)
    assert not [r for r in caplog.records if "stand apart" in r.getMessage()]


def test_read_image_by_content(tmp_path):
    """Format from the bytes, not the suffix; 16-bit and RGBA kept / converted to RGB."""
    import cv2

    from imaging.io import read_image, to_float

    rgb = np.zeros((20, 30, 3), np.uint8)
    rgb[..., 0] = 200  # red in RGB
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    (tmp_path / "red.jpg").write_bytes(png.tobytes())  # PNG data behind a .jpg name
    im = read_image(tmp_path / "red.jpg")
    assert im.shape == (20, 30, 3) and im[0, 0, 0] == 200 and im[0, 0, 2] == 0
    g16 = np.full((20, 30), 40000, np.uint16)
    cv2.imwrite(str(tmp_path / "g16.tif"), g16)
    im16 = read_image(tmp_path / "g16.tif")
    assert im16.dtype == np.uint16 and to_float(im16)[0, 0] == pytest.approx(40000 / 65535)
    rgba = np.dstack([rgb, np.full((20, 30), 255, np.uint8)])
    cv2.imwrite(str(tmp_path / "a.png"), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    assert read_image(tmp_path / "a.png").shape == (20, 30, 3)


def test_a_photo_lit_in_one_colour_is_read_in_that_colour():
    """Red light: the green and blue channels hold a few grey levels of noise. Those split
    cleanly, so Otsu's measure chose green, and the photo was refused as blank."""
    import cv2

    from imaging.detect import face_image
    from imaging.io import read_image

    sample = Path(__file__).resolve().parents[1] / "sample_images" / "case1" / "before.jpg"
    grey = cv2.cvtColor(read_image(sample), cv2.COLOR_RGB2GRAY)
    rng = np.random.default_rng(0)
    red = np.dstack([grey, rng.integers(0, 4, grey.shape), rng.integers(0, 3, grey.shape)]).astype(np.uint8)
    assert face_image(red)[1] in ("lum", "R", "max")
    assert len(detect(red, px_per_cm=40.0, distortion=(-0.02, 0.0))) == 563


@pytest.mark.parametrize("bits", [8, 10, 12, 16])
def test_a_photo_of_fewer_bits_in_a_16_bit_file_is_read_at_its_depth(tmp_path, bits):
    """Machine-vision cameras write 10- or 12-bit values into 16-bit PNG or TIFF files. Divided
    by 65535 a 10-bit photo spanned 0-0.016 and was refused as blank; read at the depth its
    values use, it gives the rods of the 8-bit photo."""
    import cv2

    from imaging.io import read_image

    sample = Path(__file__).resolve().parents[1] / "sample_images" / "case1" / "before.jpg"
    grey = cv2.cvtColor(read_image(sample), cv2.COLOR_RGB2GRAY)
    ref = detect(grey, px_per_cm=40.0, distortion=(-0.02, 0.0))
    deep = np.round(grey.astype(np.float64) * (2**bits - 1) / 255.0).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "deep.png"), deep)
    img = read_image(tmp_path / "deep.png")
    assert img.dtype == np.uint16 and int(img.max()).bit_length() <= bits
    res = detect(img, px_per_cm=40.0, distortion=(-0.02, 0.0))
    assert len(res) == len(ref) == 563
    assert np.max(np.hypot(*(res.xy_px - ref.xy_px).T)) < 0.05  # rounding to the depth only


def _turned(image: np.ndarray, deg: float) -> np.ndarray:
    """The photo of a camera turned by -deg about its axis: the box turns by deg, CCW on screen."""
    import cv2

    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), deg, 1.0)
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@pytest.mark.parametrize("deg", [1.5, -2.5])
def test_a_tilted_photo_is_levelled_on_the_floor(packing, deg):
    """A camera turned by a degree or two turns the box in the photo; the frame is levelled
    on the floor the lowest rods rest on, so positions and markers stay as accurate as in
    an upright photo (untilted: median 38 um, max 91 um; the old frame, at 1 deg, was off
    by up to 2.2 mm and lost rods)."""
    pk, marker = packing
    rr = _render(packing, 30.0, distortion=(0.0, 0.0))
    img = _turned(rr.image, deg)
    truth = np.column_stack([rr.truth["x_m"], rr.truth["y_m"]])
    for kw in ({"px_per_cm": 30.0}, {}):        # given scale; scale from the box width
        res = detect(img, **kw)
        assert res.tilt_deg == pytest.approx(deg, abs=0.05)
        assert res.summary["tilt_deg"] == res.tilt_deg
        assert len(res) == len(pk.r_m)
        d, j = cKDTree(res.xy_m).query(truth)
        assert np.median(d) < 60e-6 and d.max() < 150e-6, (np.median(d), d.max())
        dm = np.abs((res.marker_deg[j] - rr.truth["marker_deg"] + 180.0) % 360.0 - 180.0)
        assert np.nanmedian(dm) < 1.0
        assert res.px_per_m / 100.0 == pytest.approx(30.0, rel=2e-3)
    upright = detect(rr.image, px_per_cm=30.0)
    assert upright.tilt_deg == 0.0 and "tilted" not in upright.summary_text()
    assert f"{deg:+.3f}"[:3] in res.summary_text()


def test_an_unsharp_photo_is_warned_about(photo30, caplog):
    """Blur loses rods with no other sign (this photo blurred by 2 px: ~280 of 327 found): the
    median agreement of the edge rays with the fitted circles says so; a sharp photo passes."""
    import cv2

    sharp = detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k)
    assert sharp.summary["warnings"] == [] and sharp.summary["edge_agreement_median"] > 0.85
    with caplog.at_level(logging.WARNING, logger="imaging.detect"):
        res = detect(cv2.GaussianBlur(photo30.image, (0, 0), 2.0), px_per_cm=30.0, distortion=photo30.lens.k)
    assert len(res) < 0.95 * len(photo30.truth["x_px"])           # rods are lost ...
    assert res.summary["edge_agreement_median"] < 0.8
    assert [w for w in res.summary["warnings"] if w.startswith("the rod outlines are unsharp")]   # ... and said so
    assert any("unsharp" in r.getMessage() for r in caplog.records)
    assert "warning: the rod outlines are unsharp" in res.summary_text()


def test_the_places_of_rods_blur_lost_are_named(photo30):
    """Where detection lost a rod, its face is still bright and no circle covers it: those
    places are named (and marked on the overlay). Checked against the renderer's truth: each
    named place lies on a rod that was not found, or where such rods meet; a sharp photo
    names none."""
    import cv2

    t = photo30.truth
    xy_t, r_t = np.column_stack([t["x_px"], t["y_px"]]), np.asarray(t["r_px"])
    sharp = detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k)
    assert sharp.summary["unfitted_faces_px"] == []
    res = detect(cv2.GaussianBlur(photo30.image, (0, 0), 2.0), px_per_cm=30.0, distortion=photo30.lens.k)
    found = cKDTree(res.xy_px).query(xy_t)[0] < 0.5 * r_t
    lost = np.nonzero(~found)[0]
    places = np.asarray(res.summary["unfitted_faces_px"])
    assert len(lost) >= 10 and len(places) >= len(lost) / 3   # 17 of 45 (blur hides some faces)
    # on a lost rod, or where lost rods meet (three touching equal discs: 2r/sqrt(3) from each)
    d, k = cKDTree(xy_t[lost]).query(places)
    assert np.all(d <= 1.2 * r_t[lost][k]), (d, r_t[lost][k])
    assert len(set(k.tolist())) == len(places)  # one place per rod or cluster
    warning = [w for w in res.summary["warnings"] if "look like rod faces but hold no fitted rod" in w]
    assert warning and warning[0].startswith(f"{len(places)} place(s) among the rods")
    x, y = places[0]
    assert f"({x:.0f}, {y:.0f})" in warning[0]
    over = res.overlay(photo30.image)
    assert tuple(over[int(round(y)), int(round(x))]) == (255, 0, 0)  # the red X's centre


def test_a_photo_that_cuts_through_the_specimen_is_warned_about(photo30):
    """Cropped into the rods, a photo loses those its edges cut, with no other sign (the
    renderer photo cut 15 px into its rods on every side: the rods that lie across the edges
    are not found); a crop that keeps every rod whole passes."""
    t = photo30.truth
    x, y, r = np.asarray(t["x_px"]), np.asarray(t["y_px"]), np.asarray(t["r_px"])
    x0, x1, y0, y1 = int((x - r).min()), int((x + r).max()), int((y - r).min()), int((y + r).max())
    whole = detect(photo30.image[y0 - 3:y1 + 3, x0 - 3:x1 + 3], px_per_cm=30.0)
    assert len(whole) == len(x) and not [w for w in whole.summary["warnings"] if "cuts through" in w]
    m = 15
    cut = detect(photo30.image[y0 + m:y1 - m, x0 + m:x1 - m], px_per_cm=30.0)
    # rods with more than a quarter radius beyond an edge are left out (config.EDGE_CUT_R)
    beyond = np.max([x0 + m - (x - r), x + r - (x1 - m), y0 + m - (y - r), y + r - (y1 - m)], axis=0)
    across = beyond > 0.25 * r
    assert len(cut) <= len(x) - 0.8 * across.sum()
    said = [w for w in cut.summary["warnings"] if w.startswith("the photo cuts through the specimen: about ")]
    assert len(said) == 1, cut.summary["warnings"]
    # a rod mostly outside leaves nothing to count: measured 29 of the 76 lost
    n_said = int(said[0].split("about ")[1].split(" rods")[0])
    assert 10 <= n_said <= len(x) - len(cut), (n_said, len(x) - len(cut))


def test_auto_lens_places_the_rods_as_the_true_lens_does(photo30, packing):
    """distortion="auto" on a photo of the renderer's barrel lens (k1 = -0.02), given only
    the scale: the lens is found from the box (summary), and the rods' physical positions
    are as close to the truth as with the true lens given (0.2 px median, 0.5 px at most)."""
    truth = np.column_stack([photo30.truth["x_m"], photo30.truth["y_m"]])
    res = detect(photo30.image, px_per_cm=30.0, distortion="auto")
    lens = res.summary["lens"]
    assert lens["source"] == "box" and res.lens_k == (lens["k1"], 0.0)
    assert abs(lens["k1"] - photo30.lens.k1) <= max(3.0 * lens["k1_sd"], 2e-4)
    assert not any("lens" in w for w in res.summary["warnings"])
    d, _ = cKDTree(truth).query(res.xy_m)
    px = 1.0 / photo30.px_per_m
    assert len(res) == len(truth) and np.median(d) < 0.2 * px and d.max() < 0.5 * px
    with pytest.raises(ImagingError, match='distortion must be k1\\[, k2\\] or "auto", got \'automatic\''):
        detect(photo30.image, px_per_cm=30.0, distortion="automatic")
    # the scale is judged with the lens found: 5 % too large presses the rods together
    with pytest.raises(ImagingError, match="neighbouring rods overlap"):
        detect(photo30.image, px_per_cm=31.5, distortion="auto")


def test_auto_lens_of_a_strong_barrel_lens(packing):
    """k1 = -0.10: "auto" finds it (its first pass, without lens correction, does not judge
    the scale: on a 20 x 10 cm specimen such a lens left uncorrected presses the rods
    together and is refused as a wrong scale, `python -m imaging.bench_lens`)."""
    rr = _render(packing, 30.0, distortion=(-0.10, 0.0))
    lens = detect(rr.image, px_per_cm=30.0, distortion="auto").summary["lens"]
    assert abs(lens["k1"] + 0.10) <= max(3.0 * lens["k1_sd"], 2e-4), lens


def test_a_lens_the_box_contradicts_is_warned_about(photo30, caplog):
    """Without lens correction the floor and walls of the photo above are bent: the warning
    gives the k1 that straightens them and how to use it; the true lens draws no warning."""
    with caplog.at_level(logging.WARNING, logger="imaging.detect"):
        res = detect(photo30.image, px_per_cm=30.0, distortion=(0.0, 0.0))
    lens_warnings = [w for w in res.summary["warnings"] if "floor and walls" in w]
    assert len(lens_warnings) == 1 and lens_warnings[0] in caplog.text
    m = re.search(r"with no lens correction: they are straight at k1 = (-?[0-9.]+) \+- ([0-9.]+) \(\d+ rods on the "
                  r"floor, .*\), which puts rods up to ([0-9.]+) px elsewhere; set imaging.distortion = \"auto\"",
                  lens_warnings[0])
    assert m, lens_warnings[0]
    assert abs(float(m[1]) + 0.02) < 3 * float(m[2]) + 1e-4 and float(m[3]) > 2.0
    good = detect(photo30.image, px_per_cm=30.0, distortion=photo30.lens.k)
    assert not any("floor and walls" in w for w in good.summary["warnings"])
    assert good.summary["lens"]["source"] == "given" and "box_k1" in good.summary["lens"]
