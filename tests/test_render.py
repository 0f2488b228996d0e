"""Synthetic photo renderer: truth is where the rods appear, markers point the right way,
the highlight stays with the light while texture turns with the rod, outputs are valid."""

import csv
import json

import cv2
import numpy as np
import pytest

from imaging.errors import ImagingError
from imaging.render import RenderOptions, _main, render_specimen

BOX = dict(box_width_m=0.04, lower_depth_m=0.02)


def plain(**kw):
    """Ideal optics and a uniform disc: no texture, highlight, shading, rim, marker, frame."""
    base = dict(highlight=0.0, texture=0.0, shading=0.0, rim_px=0.0, marker=False, reflectance_spread=0.0,
                draw_frame=False, draw_plate=False, colour=False, plate_y_m=0.04)
    base.update(kw)
    return RenderOptions.ideal(**base)


def coverage_moments(img, x0, y0, r, pad=6):
    """Centroid and equivalent radius of a bright disc from its coverage (fg/bg calibrated)."""
    img = img.astype(float)
    fg = img[int(round(y0)), int(round(x0))]
    i0, i1 = int(y0 - r - pad), int(y0 + r + pad + 1)
    j0, j1 = int(x0 - r - pad), int(x0 + r + pad + 1)
    sub = img[i0:i1, j0:j1]
    bg = np.r_[sub[0], sub[-1], sub[:, 0], sub[:, -1]].mean()
    a = (sub - bg) / (fg - bg)
    yy, xx = np.mgrid[i0:i1, j0:j1]
    area = a.sum()
    return (a * xx).sum() / area, (a * yy).sum() / area, np.sqrt(area / np.pi)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_truth_centre_and_radius_of_isolated_disc(seed):
    rng = np.random.default_rng(seed)
    xy = np.array([[rng.uniform(0.01, 0.03), rng.uniform(0.01, 0.03)]])
    r = np.array([rng.choice([0.0025, 0.0045])])
    res = render_specimen(xy, r, [np.nan], options=plain(), rng=seed, **BOX)
    t = res.truth
    cx, cy, rr = coverage_moments(res.image, t["x_px"][0], t["y_px"][0], t["r_px"][0])
    assert abs(cx - t["x_px"][0]) < 0.02
    assert abs(cy - t["y_px"][0]) < 0.02
    assert abs(rr - t["r_px"][0]) < 0.05
    # and truth follows the documented physical -> pixel mapping
    assert t["x_px"][0] == pytest.approx(res.origin_px[0] + xy[0, 0] * res.px_per_m, abs=1e-9)
    assert t["y_px"][0] == pytest.approx(res.origin_px[1] - xy[0, 1] * res.px_per_m, abs=1e-9)
    assert t["r_px"][0] == pytest.approx(r[0] * 6000.0, rel=1e-12)


@pytest.mark.parametrize("k", [(-0.03, 0.0), (-0.08, 0.01)])
def test_truth_with_distortion_is_where_the_disc_appears(k):
    # a large rod near the right end of a full-size box, where distortion moves it most
    xy = np.array([[0.19, 0.095]])
    r = np.array([0.0045])
    res = render_specimen(xy, r, [np.nan], options=plain(distortion=k, plate_y_m=0.1), rng=0,
                          box_width_m=0.20, lower_depth_m=0.05)
    t = res.truth
    shift = np.hypot(t["x_px"][0] - t["x_px_ideal"][0], t["y_px"][0] - t["y_px_ideal"][0])
    assert shift > 8.0
    cx, cy, rr = coverage_moments(res.image, t["x_px"][0], t["y_px"][0], t["r_px"][0])
    # the image of a disc under a curved mapping has its area centroid off distort(centre)
    # by second order (r^2 * distortion curvature, ~0.05 px at k1=-0.03 for this rod);
    # the truth's centroid column accounts for it exactly
    assert np.hypot(cx - t["x_px_centroid"][0], cy - t["y_px_centroid"][0]) < 0.02
    assert np.hypot(cx - t["x_px"][0], cy - t["y_px"][0]) < (0.08 if k[0] > -0.05 else 0.25)
    assert abs(rr - t["r_px"][0]) < 0.05
    assert abs(rr - t["r_px_ideal"][0]) > 0.4  # r_px accounts for the magnification
    # undistorting the photo puts the disc back at the ideal position (within the error
    # of two bilinear resamplings, render + undistort)
    und = res.lens.undistort_image(res.image.astype(np.float32))
    ux, uy, ur = coverage_moments(und, t["x_px_ideal"][0], t["y_px_ideal"][0], t["r_px_ideal"][0])
    assert np.hypot(ux - t["x_px_ideal"][0], uy - t["y_px_ideal"][0]) < 0.03
    assert abs(ur - t["r_px_ideal"][0]) < 0.05


def _single_rod(marker_deg, seed=7, **kw):
    opt = dict(px_per_cm=100.0, colour=False)
    opt.update(kw)
    return render_specimen(np.array([[0.02, 0.02]]), np.array([0.0045]), [marker_deg],
                           options=RenderOptions.ideal(draw_plate=False, **opt), rng=0,
                           texture_seed=[seed], **BOX)


def marker_direction(res):
    t = res.truth
    x0, y0, r = t["x_px"][0], t["y_px"][0], t["r_px"][0]
    img = res.image.astype(float)
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    dx, dy = xx - x0, yy - y0
    inside = np.hypot(dx, dy) < r - 4.0  # off the dark chamfer
    face = np.median(img[inside])
    paint = img[inside].min()
    thr = 0.45 * face
    w = np.where(inside, np.clip((thr - img) / (thr - paint), 0, 1), 0)
    return np.rad2deg(np.arctan2(-(w * dy).sum(), (w * dx).sum())) % 360  # y down -> CCW


@pytest.mark.parametrize("angle", [0.0, 37.0, 90.0, 181.5, 270.0, 333.0])
def test_marker_points_in_marker_direction(angle):
    res = _single_rod(angle)
    got = marker_direction(res)
    assert abs((got - angle + 180) % 360 - 180) < 1.0


def test_marker_at_90_points_up():
    res = _single_rod(90.0)
    t = res.truth
    x0, y0, r = t["x_px"][0], t["y_px"][0], t["r_px"][0]
    col = res.image[:, int(round(x0))].astype(float)
    above = col[int(y0 - 0.7 * r)]
    below = col[int(y0 + 0.7 * r)]
    assert above < 0.4 * below  # the paint is above the centre (smaller row index)


def test_marker_dot_option_is_off_centre_in_marker_direction():
    res = _single_rod(200.0, marker=False, marker_dot=True)
    assert abs((marker_direction(res) - 200.0 + 180) % 360 - 180) < 1.0


def _highpass_disc(res, frac=0.75):
    t = res.truth
    x0, y0, r = t["x_px"][0], t["y_px"][0], t["r_px"][0]
    img = res.image.astype(np.float32)
    hp = img - cv2.GaussianBlur(img, (0, 0), 2.0)
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    mask = np.hypot(xx - x0, yy - y0) < frac * r
    return hp, mask, (x0, y0)


def _corr(a, b, mask):
    a = a[mask] - a[mask].mean()
    b = b[mask] - b[mask].mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_highlight_stays_with_light_texture_turns_with_rod():
    a = _single_rod(30.0, marker=False)
    b = _single_rod(120.0, marker=False)
    t = a.truth
    x0, y0, r = t["x_px"][0], t["y_px"][0], t["r_px"][0]
    # highlight: the peak of the smoothed face is at the same place in both photos,
    # towards the light (upper left, 135 deg CCW)
    peaks = []
    for res in (a, b):
        sm = cv2.GaussianBlur(res.image.astype(np.float32), (0, 0), 0.15 * r)
        yy, xx = np.mgrid[0:sm.shape[0], 0:sm.shape[1]]
        sm[np.hypot(xx - x0, yy - y0) > 0.8 * r] = 0
        iy, ix = np.unravel_index(np.argmax(sm), sm.shape)
        peaks.append((ix, iy))
    assert np.hypot(peaks[0][0] - peaks[1][0], peaks[0][1] - peaks[1][1]) <= 1.5
    ang = np.rad2deg(np.arctan2(-(peaks[0][1] - y0), peaks[0][0] - x0))
    assert abs(ang - 135.0) < 15.0
    assert np.hypot(peaks[0][0] - x0, peaks[0][1] - y0) > 0.15 * r
    # texture: b turned back by 90 deg about the rod centre matches a; unturned does not
    ha, mask, c = _highpass_disc(a)
    hb, _, _ = _highpass_disc(b)
    rot = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), -90.0, 1.0)  # OpenCV: +angle = CCW on screen
    hb_back = cv2.warpAffine(hb, rot, (hb.shape[1], hb.shape[0]), flags=cv2.INTER_LINEAR)
    assert _corr(ha, hb_back, mask) > 0.7
    assert abs(_corr(ha, hb, mask)) < 0.3


def test_same_texture_seed_same_rod_different_seed_different_rod():
    a = _single_rod(10.0, seed=3, marker=False)
    b = _single_rod(10.0, seed=3, marker=False)
    c = _single_rod(10.0, seed=4, marker=False)
    ha, mask, _ = _highpass_disc(a)
    hc, _, _ = _highpass_disc(c)
    assert np.array_equal(a.image, b.image)
    assert abs(_corr(ha, hc, mask)) < 0.3


def _scene(n=12, seed=0):
    rng = np.random.default_rng(seed)
    xs = 0.0045 + 0.009 * np.arange(4)
    xy = np.array([[x, 0.0045 + 0.009 * j] for j in range(3) for x in xs])[:n]
    r = np.where(rng.uniform(size=len(xy)) < 0.5, 0.0045, 0.0025)
    xy[:, 1] = np.where(r < 0.004, xy[:, 1] - 0.002, xy[:, 1])
    return xy, r, rng.uniform(0, 360, len(xy))


def test_deterministic_for_a_seed():
    xy, r, mk = _scene()
    a = render_specimen(xy, r, mk, rng=5, **BOX)
    b = render_specimen(xy, r, mk, rng=5, **BOX)
    c = render_specimen(xy, r, mk, rng=6, **BOX)
    assert np.array_equal(a.image, b.image)
    for key in a.truth:
        assert np.array_equal(a.truth[key], b.truth[key], equal_nan=True)
    assert not np.array_equal(a.image, c.image)


@pytest.mark.parametrize("colour,jpeg", [(True, 90), (True, None), (False, 90), (False, None)])
def test_output_dtype_and_shape(colour, jpeg):
    xy, r, mk = _scene()
    res = render_specimen(xy, r, mk, options=RenderOptions(colour=colour, jpeg_quality=jpeg), rng=1, **BOX)
    img = res.image
    assert img.dtype == np.uint8
    assert img.ndim == (3 if colour else 2)
    if colour:
        assert img.shape[2] == 3
    assert img.shape[0] > 0.06 * 6000 and img.shape[1] > 0.04 * 6000 + 2 * 0.015 * 6000
    for key in ("id", "x_px", "y_px", "r_px", "marker_deg", "size_class", "x_px_ideal", "y_px_ideal"):
        assert res.truth[key].shape == (len(r),)
    assert (res.jpeg_bytes is not None) == (jpeg is not None)
    if jpeg is not None:
        dec = cv2.imdecode(np.frombuffer(res.jpeg_bytes, np.uint8), cv2.IMREAD_UNCHANGED)
        assert dec.shape[:2] == img.shape[:2]


def test_jpeg_is_close_to_the_8bit_photo():
    xy, r, mk = _scene()
    raw = render_specimen(xy, r, mk, options=RenderOptions(jpeg_quality=None), rng=1, **BOX).image
    jpg = render_specimen(xy, r, mk, options=RenderOptions(jpeg_quality=90), rng=1, **BOX).image
    diff = np.abs(raw.astype(float) - jpg.astype(float))
    assert 0.2 < diff.mean() < 4.0


def test_rods_bright_gaps_dark_frame_and_roi_in_place():
    xy, r, mk = _scene()
    res = render_specimen(xy, r, mk, options=RenderOptions.ideal(colour=False, marker=False), rng=2, **BOX)
    img = res.image.astype(float)
    t = res.truth
    faces = img[np.rint(t["y_px"] + 0.3 * t["r_px"]).astype(int), np.rint(t["x_px"] - 0.3 * t["r_px"]).astype(int)]
    assert np.all(faces > 150)
    # the ROI corners are the inner box corners: just inside is dark gap or rod, just
    # outside (in the wall) is frame metal, neither as bright as a face nor as dark as a gap
    (blx, bly), (brx, _) = res.roi_px[0], res.roi_px[1]
    wall_left = img[int(bly - 20), int(blx - 15)]
    floor = img[int(bly + 15), int(0.5 * (blx + brx))]
    assert 60 < wall_left < 170 and 60 < floor < 170
    gap = img[int(bly - 3), int(blx + 3)]  # corner pocket between the first rod and the walls
    assert gap < 40
    # plate rests on the highest rod
    assert res.plate_y_m == pytest.approx(np.max(xy[:, 1] + r))


def test_touching_rods_show_a_dark_line():
    r = 0.0045
    xy = np.array([[0.02 - r, 0.02], [0.02 + r, 0.02]])
    res = render_specimen(xy, np.array([r, r]), [np.nan, np.nan],
                          options=RenderOptions.ideal(colour=False, marker=False, texture=0.0), rng=0, **BOX)
    t = res.truth
    yc = int(round(t["y_px"][0]))
    xc = 0.5 * (t["x_px"][0] + t["x_px"][1])
    row = res.image[yc].astype(float)
    contact = row[int(np.floor(xc)):int(np.ceil(xc)) + 1].min()
    face = np.median(row[int(t["x_px"][0] - 10):int(t["x_px"][0] + 10)])
    assert contact < 0.35 * face
    # but narrow: 3 px away from the contact the face is bright again
    assert row[int(round(xc)) - 4] > 0.7 * face and row[int(round(xc)) + 4] > 0.7 * face


def test_lower_shift_moves_lower_frame_only():
    empty = (np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    def inner_edges(shift):
        res = render_specimen(*empty, options=RenderOptions.ideal(colour=False, lower_shift_m=shift,
                                                                  plate_y_m=0.03), rng=2, **BOX)
        out = []
        for y_m in (0.01, 0.035):  # a row through the lower half, one through the upper
            row = res.image[int(round(res.origin_px[1] - y_m * res.px_per_m))].astype(float)
            out.append(int(np.argmax(row < 40)))  # first dark pixel: inner edge of the left wall
        return res, out

    a, (low_a, up_a) = inner_edges(0.0)
    b, (low_b, up_b) = inner_edges(0.004)
    x_wall = a.origin_px[0]
    assert abs(low_a - x_wall) <= 1.0 and abs(up_a - x_wall) <= 1.0
    assert low_b - low_a == pytest.approx(0.004 * a.px_per_m, abs=1.0)  # 24 px
    assert up_b == up_a


def test_bad_input_raises_imaging_error():
    with pytest.raises(ImagingError):
        render_specimen(np.zeros((3, 2)), np.ones(2) * 0.003, [0, 0, 0], **BOX)
    with pytest.raises(ImagingError):
        render_specimen(np.zeros((1, 2)), [-0.003], [0], **BOX)


def test_write_photo_and_truth(tmp_path):
    xy, r, mk = _scene()
    res = render_specimen(xy, r, mk, rng=1, **BOX)
    res.write(tmp_path / "p.jpg")
    res.write(tmp_path / "p.png")
    res.write_truth(tmp_path / "t.csv")
    back = cv2.imread(str(tmp_path / "p.jpg"))
    assert np.array_equal(cv2.cvtColor(back, cv2.COLOR_BGR2RGB), res.image)  # stored JPEG bytes
    with open(tmp_path / "t.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(r)
    assert float(rows[3]["x_px"]) == pytest.approx(res.truth["x_px"][3], abs=1e-5)
    with pytest.raises(ImagingError):
        res.write(tmp_path / "p.bmpx")
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_script_writes_photo_truth_and_meta(tmp_path):
    assert _main(["--out", str(tmp_path), "--seed", "2", "--px-per-cm", "40", "--width-cm", "6",
                  "--height-cm", "4", "--lower-depth-cm", "2"]) == 0
    meta = json.loads((tmp_path / "meta.json").read_text())
    img = cv2.imread(str(tmp_path / "photo.jpg"))
    assert list(img.shape) == meta["image_shape"]
    assert meta["px_per_m"] == pytest.approx(4000.0)
    with open(tmp_path / "truth.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 20
    # every rod's centre lies inside the specimen region of the photo
    roi = np.array(meta["roi_px"])
    x = np.array([float(r["x_px"]) for r in rows])
    y = np.array([float(r["y_px"]) for r in rows])
    assert np.all((x > roi[:, 0].min()) & (x < roi[:, 0].max()) & (y > roi[:, 1].min()) & (y < roi[:, 1].max()))


def test_parallax_shows_rod_sides_towards_image_centre_only():
    # one rod left of the image centre: its side sleeve appears on its right (towards the
    # centre), its left edge and its face stay as in the orthographic view
    xy = np.array([[0.006, 0.02]])
    r = np.array([0.0045])
    kw = dict(colour=False, marker=False, draw_plate=False)
    a = render_specimen(xy, r, [0.0], options=RenderOptions.ideal(**kw), rng=0, **BOX)
    b = render_specimen(xy, r, [0.0], options=RenderOptions.ideal(camera_distance_m=0.3, **kw), rng=0, **BOX)
    t = a.truth
    x0, y0, rp = t["x_px"][0], int(round(t["y_px"][0])), t["r_px"][0]
    assert x0 < (a.image.shape[1] - 1) / 2 - 50
    right = int(round(x0 + rp + 3))
    left = int(round(x0 - rp - 3))
    assert int(b.image[y0, right]) > int(a.image[y0, right]) + 30
    assert abs(int(b.image[y0, left]) - int(a.image[y0, left])) <= 2
    face = (slice(y0 - 5, y0 + 5), slice(int(x0) - 5, int(x0) + 5))
    assert np.array_equal(a.image[face], b.image[face])
    assert np.array_equal(a.truth["x_px"], b.truth["x_px"])


def test_px_to_m_inverts_m_to_px():
    xy, r, mk = _scene()
    res = render_specimen(xy, r, mk, options=RenderOptions(distortion=(-0.05, 0.01)), rng=0, **BOX)
    px = res.m_to_px(xy)
    assert np.allclose(px, np.c_[res.truth["x_px"], res.truth["y_px"]], atol=1e-9)
    assert np.allclose(res.px_to_m(px), xy, atol=1e-10)


def test_fixed_view_gives_one_photo_size_whatever_the_shift():
    xy = np.array([[0.05, 0.02], [0.10, 0.03]])
    r = np.array([0.0025, 0.0045])
    sizes = set()
    for shift in (0.0, 0.004, 0.01):
        opt = RenderOptions.ideal(px_per_cm=20, lower_shift_m=shift, view_m=(-0.03, 0.24, -0.03, 0.08))
        res = render_specimen(xy, r, [0.0, 90.0], box_width_m=0.2, lower_depth_m=0.03, options=opt, rng=1)
        sizes.add(res.image.shape)
        # the origin is where the view puts it: x_min = -3 cm at 20 px/cm -> 60 px from the left edge
        assert res.origin_px[0] == pytest.approx(-0.5 + 0.03 * 2000)
    assert sizes == {(int(np.ceil(0.11 * 2000)), int(np.ceil(0.27 * 2000)), 3)}
