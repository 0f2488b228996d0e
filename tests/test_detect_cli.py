"""`rodshear detect` on good and bad input: CSV + summary + overlay, or one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from imaging.io import write_image_atomic
from imaging.packing import bidisperse_packing
from imaging.render import RenderOptions, render_specimen
from pipeline.cli import main

PX_PER_CM = 30.0


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    """A small rendered specimen (20 x 4 cm at 30 px/cm) written as JPEG, with truth."""
    rng = np.random.default_rng(2024)
    pk = bidisperse_packing(width_m=0.20, height_m=0.04, rng=rng)
    marker = rng.uniform(0, 360, len(pk.r_m))
    rr = render_specimen(pk.xy_m, pk.r_m, marker, options=RenderOptions(px_per_cm=PX_PER_CM), rng=5,
                         size_class=pk.size_class)
    folder = tmp_path_factory.mktemp("photo")
    path = folder / "specimen.jpg"
    rr.write(path)
    return path, rr


def _run(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _assert_one_line_error(rc, err, *words):
    assert rc == 2
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


def test_detect_writes_csv_summary_overlay(photo, tmp_path, capsys):
    path, rr = photo
    case = tmp_path / "case.toml"
    case.write_text(f"[imaging]\npx_per_cm = {PX_PER_CM}\ndistortion = [{rr.lens.k1}, 0.0]\n")
    out = tmp_path / "out" / "particles.csv"
    ov = tmp_path / "out" / "overlay.png"
    rc, stdout, err = _run(capsys, ["detect", str(path), "-o", str(out), "--meta", str(case), "--overlay", str(ov)])
    assert rc == 0, err
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for col in ("id", "x_px", "y_px", "r_px", "x_m", "y_m", "r_m", "size_class", "marker_deg", "quality"):
        assert col in rows[0]
    assert len(rows) == len(rr.truth["x_px"])
    xy = np.array([[float(r["x_px"]), float(r["y_px"])] for r in rows])
    t = np.column_stack([rr.truth["x_px"], rr.truth["y_px"]])
    d = np.min(np.hypot(*(xy[:, None, :] - t[None, :, :]).transpose(2, 0, 1)), axis=1)
    assert np.sqrt(np.mean(d**2)) < 0.2
    md = [float(r["marker_deg"]) for r in rows if r["marker_deg"]]
    assert len(md) >= 0.99 * len(rows) and all(0 <= v < 360 for v in md)
    assert (tmp_path / "out" / "particles.summary.txt").read_text().count("class") >= 2
    assert (tmp_path / "out" / "particles.summary.json").exists()
    from imaging.io import read_image

    assert read_image(ov).shape[:2] == rr.image.shape[:2]


@pytest.mark.parametrize("orientation", [3, 6, 8])
def test_a_photo_is_read_turned_as_its_exif_orientation_says(photo, tmp_path, capsys, orientation):
    """A camera stores the sensor's rows and records in EXIF how to turn them for viewing;
    read without it, the sample photo stored sideways gave a specimen 9.3 cm wide and 19.6 cm high."""
    import io

    from PIL import Image

    from imaging.io import read_image

    path, rr = photo
    upright = read_image(path)
    stored = {3: np.rot90(upright, 2), 6: np.rot90(upright, 1), 8: np.rot90(upright, -1)}[orientation]
    exif = Image.Exif()
    exif[0x0112] = orientation
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(stored)).save(buf, "PNG", exif=exif.tobytes())
    turned = tmp_path / "turned.png"
    turned.write_bytes(buf.getvalue())
    assert np.array_equal(read_image(turned), upright)
    out = tmp_path / "particles.csv"
    rc, _out, err = _run(capsys, ["detect", str(turned), "-o", str(out), "--px-per-cm", str(PX_PER_CM),
                                  f"--distortion={rr.lens.k1},0"])
    assert rc == 0, err
    with open(out, newline="") as fh:
        assert len(list(csv.DictReader(fh))) == len(rr.truth["x_px"])


def test_flags_override_case_file(photo, tmp_path, capsys):
    """--px-per-cm wins over the case file's (wrong) scale."""
    path, rr = photo
    case = tmp_path / "case.toml"
    case.write_text("[imaging]\npx_per_cm = 80.0\n")
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(path), "-o", str(out), "--meta", str(case),
                               "--px-per-cm", str(PX_PER_CM), "--distortion", str(rr.lens.k1)])
    assert rc == 0, err
    summary = json.loads(out.with_suffix(".summary.json").read_text())
    assert summary["px_per_cm"] == PX_PER_CM
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(rr.truth["x_px"])
    np.testing.assert_allclose(sorted(float(r["r_m"]) for r in rows), sorted(rr.truth["r_m"]), rtol=1e-9)


def test_missing_file(tmp_path, capsys):
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(tmp_path / "nope.png"), "-o", str(out)])
    _assert_one_line_error(rc, err, "not found")
    assert not out.exists()


def test_not_an_image(tmp_path, capsys):
    bad = tmp_path / "notes.png"
    bad.write_text("these are my lab notes, not a photo\n")
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(bad), "-o", str(out)])
    _assert_one_line_error(rc, err, "not an image")
    assert not out.exists()


def test_truncated_image(photo, tmp_path, capsys):
    path, _ = photo
    bad = tmp_path / "cut.jpg"
    bad.write_bytes(path.read_bytes()[:200])
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(bad), "-o", str(out)])
    _assert_one_line_error(rc, err, "cannot decode")
    assert not out.exists()


def test_folder_instead_of_file(tmp_path, capsys):
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(tmp_path), "-o", str(out)])
    _assert_one_line_error(rc, err, "folder")
    assert not out.exists()


@pytest.mark.parametrize("value,word", [(0, "all black"), (255, "all white")])
def test_blank_photo(tmp_path, capsys, value, word):
    img = tmp_path / "blank.png"
    write_image_atomic(img, np.full((300, 400, 3), value, np.uint8))
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(img), "-o", str(out), "--px-per-cm", "30"])
    _assert_one_line_error(rc, err, word)
    assert not out.exists()


def test_photo_without_rods(tmp_path, capsys):
    """An empty box: frame and background only (the renderer with no rods)."""
    rr = render_specimen(np.zeros((0, 2)), np.zeros(0), np.zeros(0), options=RenderOptions(px_per_cm=30.0,
                         plate_y_m=0.04), rng=1)
    img = tmp_path / "empty.png"
    rr.write(img)
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(img), "-o", str(out), "--px-per-cm", "30"])
    _assert_one_line_error(rc, err, "no rod")
    assert not out.exists()


def test_scale_matching_no_nominal_size(photo, tmp_path, capsys):
    path, rr = photo
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(path), "-o", str(out), "--px-per-cm", "80", "--distortion", str(rr.lens.k1)])
    _assert_one_line_error(rc, err, "no rod matches the nominal diameters", "--px-per-cm")
    assert not out.exists()


def test_scale_half_the_true_one(photo, tmp_path, capsys):
    """Half the scale: the small rods would be 7.5 px across, too few to detect them; refused,
    nothing written (test_detect.py checks the scale a wrong but resolvable scale is told)."""
    path, rr = photo
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(path), "-o", str(out), "--px-per-cm", str(PX_PER_CM / 2),
                               "--distortion", str(rr.lens.k1)])
    _assert_one_line_error(rc, err, "0.5 cm rods are only 7.5 px across", "higher resolution", "--px-per-cm")
    assert not out.exists()


def test_scale_two_thirds_of_the_true_one(photo, tmp_path, capsys):
    """Two thirds of the scale (the small rods 10 px across): refused with the scale the sizes give."""
    path, rr = photo
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(path), "-o", str(out), "--px-per-cm", str(PX_PER_CM * 2 / 3),
                               "--distortion", str(rr.lens.k1)])
    _assert_one_line_error(rc, err, "round faces match the nominal diameters", "--px-per-cm")
    assert not out.exists()


def test_scale_a_tenth_too_large(photo, tmp_path, capsys):
    """10 % too large: the nominal rods would overlap their neighbours; refused, nothing written."""
    path, rr = photo
    out = tmp_path / "p.csv"
    rc, _, err = _run(capsys, ["detect", str(path), "-o", str(out), "--px-per-cm", str(1.1 * PX_PER_CM),
                               "--distortion", str(rr.lens.k1)])
    _assert_one_line_error(rc, err, "overlap", "--px-per-cm")
    assert not out.exists()


def test_subprocess_exit_code_and_message(tmp_path):
    bad = tmp_path / "data.tif"
    bad.write_bytes(b"\x00\x01 not a tiff at all")
    out = tmp_path / "p.csv"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "detect", str(bad), "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "not an image" in proc.stderr
    assert not out.exists()
