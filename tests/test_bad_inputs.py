"""Bad input through the command line (issue 7): one line on stderr, exit code 2, nothing
half-written.

Each case builds its input in a fresh folder and returns the command line and the output
paths that must not exist afterwards; the test runs ``pipeline.cli.main`` in-process. The
README's table of bad inputs lists these cases and the older ones of test_detect_cli.py,
test_settle_shear.py, test_pipeline_e2e.py, test_case.py and test_dem_io.py.
"""

from __future__ import annotations

import errno
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from dem import io as dem_io
from dem.apparatus import Apparatus
from dem.settle import build_specimen
from imaging.io import MAX_PHOTO_PIXELS, image_size, write_image_atomic
from pipeline.cli import main

SIDE = 20_000  # a 20000 x 20000 px photo: 400 megapixels, over the 250 MP limit


# ---------------------------------------------------------------------------- inputs
def _png_header(w: int, h: int) -> bytes:
    """A PNG whose header claims w x h px (its data is a single row: a decompression bomb's
    promise, refused before any decoding)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * (3 * 64 + 1))) + chunk(b"IEND", b""))


def _jpeg_header(w: int, h: int) -> bytes:
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    sof0 = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, h, w, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + app0 + sof0 + b"\xff\xd9"


def _tiff_header(w: int, h: int) -> bytes:
    entries = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 1)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + b"\0\0\0\0"
    return b"II*\x00" + struct.pack("<I", 8) + ifd


def _bmp_header(w: int, h: int) -> bytes:
    info = struct.pack("<IiiHHIIiiII", 40, w, -h, 1, 24, 0, 0, 2835, 2835, 0, 0)
    return b"BM" + struct.pack("<IHHI", 14 + len(info), 0, 0, 14 + len(info)) + info


def _photo(path: Path, w: int = 64, h: int = 48) -> Path:
    write_image_atomic(path, np.full((h, w, 3), 90, np.uint8))
    return path


def _case(tmp: Path, toml: str, photos=("before.png",)) -> Path:
    case = tmp / "case"
    case.mkdir()
    for name in photos:
        _photo(case / name)
    (case / "case.toml").write_text(toml, encoding="utf-8")
    return case


def _state(path: Path, apparatus_record: bool = True) -> Path:
    app = Apparatus(width=0.05, lower_depth=0.02, upper_height=0.03)
    state, _ = build_specimen(np.array([[0.01, 0.003], [0.03, 0.003]]), np.array([0.0025, 0.0025]), app,
                              surcharge_Pa=49e3)
    meta = {"apparatus": {"width": 0.05, "lower_depth": 0.02, "upper_height": 0.03}} if apparatus_record else {}
    dem_io.save_state(path, state, metadata=meta)
    return path


# ---------------------------------------------------------------------------- cases
def _big_photo(header):
    def build(tmp):
        photo = tmp / "huge.img"
        photo.write_bytes(header(SIDE, SIDE))
        out = tmp / "p.csv"
        return ["detect", str(photo), "-o", str(out)], [out]
    return build


def _big_photo_in_case(tmp):
    case = _case(tmp, '[photos]\nbefore = "before.png"\n', photos=())
    (case / "before.png").write_bytes(_png_header(SIDE, SIDE))
    out = tmp / "out"
    return ["run", str(case), "-o", str(out), "--quiet"], [out]


def _toml_in_run(snippet):
    def build(tmp):
        case = _case(tmp, snippet + '\n[photos]\nbefore = "before.png"\n')
        out = tmp / "out"
        return ["run", str(case), "-o", str(out), "--quiet"], [out]
    return build


def _toml_in_settle(snippet):
    def build(tmp):
        meta = tmp / "case.toml"
        meta.write_text(snippet, encoding="utf-8")
        table = tmp / "particles.csv"
        table.write_text("id,x_m,y_m,r_m,size_class\n0,0.05,0.01,0.0025,0\n")
        out = tmp / "settled"
        return ["settle", str(table), "-o", str(out), "--meta", str(meta), "--quiet"], [out]
    return build


def _outside(kind):
    def build(tmp):
        elsewhere = tmp / "elsewhere"
        elsewhere.mkdir()
        _photo(elsewhere / "x.png")
        case = tmp / "case"
        case.mkdir()
        _photo(case / "before.png")
        extra = []
        if kind == "dotdot":
            toml = '[photos]\nbefore = "../elsewhere/x.png"\n'
        elif kind == "absolute":
            toml = f'[photos]\nbefore = "{(elsewhere / "x.png").as_posix()}"\n'
        elif kind == "symlink":
            os.symlink(elsewhere / "x.png", case / "link.png")
            toml = '[photos]\nbefore = "link.png"\n'
        elif kind == "during":
            toml = '[photos]\nbefore = "before.png"\n[[photos.during]]\nfile = "../elsewhere/x.png"\nx_m = 0.004\n'
        else:  # --set
            toml = '[photos]\nbefore = "before.png"\n'
            extra = ["--set", "photos.before=../elsewhere/x.png"]
        (case / "case.toml").write_text(toml, encoding="utf-8")
        out = tmp / "out"
        return ["run", str(case), "-o", str(out), "--quiet", *extra], [out]
    return build


def _outside_track(tmp):
    _photo(tmp / "x.png")
    case = tmp / "case"
    case.mkdir()
    _photo(case / "before.png")
    (case / "case.toml").write_text('[[photos.during]]\nfile = "../x.png"\nx_m = 0.004\n', encoding="utf-8")
    out = tmp / "tracks.csv"
    return ["track", str(case / "before.png"), "-o", str(out), "--meta", str(case / "case.toml"), "--quiet"], [out]


def _state_case(kind):
    def build(tmp):
        path = tmp / "state.npz"
        if kind == "version":
            saved = dem_io.STATE_FORMAT_VERSION
            dem_io.STATE_FORMAT_VERSION = saved + 1
            try:
                _state(path)
            finally:
                dem_io.STATE_FORMAT_VERSION = saved
        elif kind == "plain_npz":
            np.savez(path, xy=np.zeros((3, 2)))
        elif kind == "pickle_npz":
            np.save(tmp / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
            path = tmp / "obj.npy"
        elif kind == "text":
            path.write_text("x,y\n0,0\n")
        elif kind == "no_apparatus":
            _state(path, apparatus_record=False)
        else:
            _state(path)
            raw = bytearray(path.read_bytes())
            if kind == "flipped":
                raw[len(raw) // 2] ^= 0x10
            else:  # truncated
                raw = raw[: len(raw) // 3]
            path.write_bytes(bytes(raw))
        out = tmp / "sheared"
        return ["shear", str(path), "-o", str(out), "--quiet"], [out]
    return build


def _no_settled_state(tmp):
    folder = tmp / "settled"
    folder.mkdir()
    out = tmp / "sheared"
    return ["shear", str(folder), "-o", str(out), "--quiet"], [out]


def _out_is_a_file(cmd):
    def build(tmp):
        target = tmp / "out"
        target.write_text("not a folder")
        if cmd == "run":
            case = _case(tmp, '[photos]\nbefore = "before.png"\n')
            return ["run", str(case), "-o", str(target), "--quiet"], []
        if cmd == "settle":
            table = tmp / "particles.csv"
            table.write_text("id,x_m,y_m,r_m,size_class\n0,0.05,0.01,0.0025,0\n")
            return ["settle", str(table), "-o", str(target), "--quiet"], []
        return ["shear", str(_state(tmp / "state.npz")), "-o", str(target), "--quiet"], []
    return build


def _detect_option(option, value):
    def build(tmp):
        photo = _photo(tmp / "p.png")
        out = tmp / "p.csv"
        return ["detect", str(photo), "-o", str(out), option, value], [out]
    return build


def _detect_auto_lens_without_floor(tmp):
    """A photo of the specimen's upper rows only: no floor to straighten."""
    from imaging.packing import bidisperse_packing
    from imaging.render import RenderOptions, render_specimen

    pk = bidisperse_packing(width_m=0.10, height_m=0.06, rng=np.random.default_rng(3))
    rr = render_specimen(pk.xy_m, pk.r_m, np.zeros(len(pk.r_m)), box_width_m=0.10, rng=1,
                         options=RenderOptions(px_per_cm=30.0))
    photo = tmp / "top.png"
    write_image_atomic(photo, rr.image[: int(rr.truth["y_px"].min()) + 75])
    out = tmp / "p.csv"
    return ["detect", str(photo), "-o", str(out), "--px-per-cm", "30", "--box-width-cm", "10", "--distortion",
            "auto"], [out]


def _detect_misspelt(given):
    def build(tmp):
        _photo(tmp / "IMG_0001.JPG")
        out = tmp / "p.csv"
        return ["detect", str(tmp / given), "-o", str(out)], [out]
    return build


def _detect_file(name, content=None):
    """`rodshear detect` of a file holding ``content`` (default: a small TIFF photo, as the
    preview a TIFF-based raw file carries first)."""
    def build(tmp):
        path = tmp / name
        if content is None:
            cv2.imwrite(str(tmp / "preview.tif"), np.full((120, 160, 3), 90, np.uint8))
            (tmp / "preview.tif").rename(path)
        else:
            path.write_bytes(content)
        out = tmp / "p.csv"
        return ["detect", str(path), "-o", str(out)], [out]
    return build


def _track_input(kind):
    def build(tmp):
        before = _photo(tmp / "before.png")
        out = tmp / "tracks.csv"
        if kind == "not_particles":
            table = tmp / "particles.csv"
            table.write_text("a,b\n1,2\n")
            return ["track", str(before), str(_photo(tmp / "after.png")), "--particles", str(table), "-o", str(out),
                    "--quiet"], [out]
        if kind == "sizes":
            table = tmp / "particles.csv"
            table.write_text("id,x_px,y_px,r_px\n0,30,20,6\n")
            return ["track", str(before), str(_photo(tmp / "after.png", w=80)), "--particles", str(table), "-o", str(out),
                    "--quiet"], [out]
        return ["track", str(before), "-o", str(out), "--quiet"], [out]
    return build


def _table_in_mm(tmp):
    """Two rods 5 mm across, positions and radii written in mm instead of m (the run record
    run.json, completed: false, is written before the table is read)."""
    table = tmp / "particles.csv"
    table.write_text("id,x_m,y_m,r_m,size_class\n0,50,10,2.5,0\n1,60,10,2.5,0\n")
    out = tmp / "settled"
    return ["settle", str(table), "-o", str(out), "--quiet"], [out / "state.npz", out / "settle_report.json"]


def _missing_table(tmp):
    out = tmp / "settled"
    return ["settle", str(tmp / "particles.csv"), "-o", str(out), "--quiet"], [out]


def _run_case(toml, photos=("before.png",)):
    def build(tmp):
        case = _case(tmp, toml, photos)
        out = tmp / "out"
        return ["run", str(case), "-o", str(out), "--quiet"], [out]
    return build


def _run_case_record(record: bytes):
    """A case whose apparatus record (read by the figures, at the end of the run) is bad."""
    def build(tmp):
        case = _case(tmp, '[photos]\nbefore = "before.png"\n')
        (case / "apparatus.csv").write_bytes(record)
        out = tmp / "out"
        return ["run", str(case), "-o", str(out), "--quiet"], [out]
    return build


def _out_not_creatable(cmd):
    def build(tmp):
        blocker = tmp / "blocker"
        blocker.write_text("a file, so nothing can be created below it")
        if cmd == "run":
            case = _case(tmp, '[photos]\nbefore = "before.png"\n')
            return ["run", str(case), "-o", str(blocker / "out"), "--quiet"], []
        table = tmp / "particles.csv"
        table.write_text("id,x_m,y_m,r_m,size_class\n0,0.05,0.01,0.0025,0\n")
        return ["settle", str(table), "-o", str(blocker / "settled"), "--quiet"], []
    return build


#: id -> (build(tmp) -> (argv, paths that must not exist), fragment of the message)
CASES = {
    # photos over the pixel limit, refused from the header before decoding
    "photo_over_limit_png": (_big_photo(_png_header), "over the limit of 250 megapixels"),
    "photo_over_limit_jpeg": (_big_photo(_jpeg_header), "over the limit of 250 megapixels"),
    "photo_over_limit_tiff": (_big_photo(_tiff_header), "over the limit of 250 megapixels"),
    "photo_over_limit_bmp": (_big_photo(_bmp_header), "over the limit of 250 megapixels"),
    "photo_over_limit_in_case": (_big_photo_in_case, "20000x20000 px (400 megapixels)"),
    # case files with values of the wrong type
    "toml_string_for_number": (_toml_in_run('[apparatus]\nwidth_m = "0.2"\n'),
                               'apparatus.width_m must be a number, got the string \'0.2\' (write it without quotes)'),
    "toml_list_for_number": (_toml_in_run("[test]\nx_max_m = [0.01, 0.02]\n"),
                             "test.x_max_m must be a number, got the list [0.01, 0.02]"),
    "toml_bool_for_int": (_toml_in_run("[run]\nthreads = true\n"), "run.threads must be a number, got true (a boolean)"),
    "toml_int_for_bool": (_toml_in_run("[imaging]\nfree_sizes = 1\n"), "imaging.free_sizes must be true or false, got 1"),
    "toml_float_for_int": (_toml_in_run("[run]\nseed = 2.5\n"), "run.seed must be a whole number"),
    "toml_table_for_number": (_toml_in_run("[test]\ndt_s = {value = 1e-7}\n"), "test.dt_s must be a number, got the table"),
    "toml_string_for_list": (_toml_in_run('[imaging]\ndiameters_cm = "0.5,0.9"\n'),
                             "imaging.diameters_cm must be a list of numbers in brackets, e.g. [0.5, 0.9], got the "
                             "string '0.5,0.9' (write [0.5,0.9])"),
    "toml_string_in_list": (_toml_in_run('[imaging]\ndiameters_cm = [0.5, "0.9"]\n'),
                            "imaging.diameters_cm[1] must be a number"),
    "toml_list_length": (_toml_in_run("[imaging]\nroi_px = [0, 0, 100]\n"), "imaging.roi_px takes 4 numbers"),
    "toml_number_for_string": (_toml_in_run("[material]\npreset = 3\n"), "material.preset must be a string"),
    "toml_date_for_number": (_toml_in_run("[test]\nx_max_m = 2024-01-01\n"), "test.x_max_m must be a number, got 2024-01-01"),
    "toml_section_not_table": (_toml_in_run("imaging = 3\n"), "must be a [section] table"),
    "toml_photo_not_string": (_toml_in_run("[[photos.during]]\nfile = 3\nx_m = 0.004\n"), 'needs `file = "photo.jpg"`'),
    "toml_wrong_type_settle": (_toml_in_settle("[test]\nsurcharge_Pa = false\n"),
                               "test.surcharge_Pa must be a number, got false (a boolean)"),
    "toml_syntax": (_run_case('[photos\nbefore = "before.png"\n'), "is not valid TOML"),
    "toml_unknown_section": (_toml_in_run("[materal]\nphi_mu_deg = 8\n"), "did you mean 'material'?"),
    "toml_same_x_twice": (_run_case('[photos]\nbefore = "before.png"\n[[photos.during]]\nfile = "a.png"\nx_m = 0.004\n'
                                    '[[photos.during]]\nfile = "b.png"\nx_m = 0.004\n', ("before.png", "a.png", "b.png")),
                          "two [[photos.during]] entries have the same x_m"),
    "toml_x_in_cm": (_run_case('[photos]\nbefore = "before.png"\n[[photos.during]]\nfile = "a.png"\nx_m = 0.4\n',
                               ("before.png", "a.png")),
                     "photos.during[0].x_m = 0.4 m is half the box's width (20 cm) or more"),
    "photo_name_case": (_run_case('[photos]\nbefore = "img_0001.jpg"\n', ("IMG_0001.JPG",)),
                        "case/img_0001.jpg (there is IMG_0001.JPG: file names are case-sensitive"),
    "photo_name_typo": (_run_case('[photos]\nbefore = "IMG_001.JPG"\n', ("IMG_0001.JPG",)),
                        "(did you mean IMG_0001.JPG?)"),
    "detect_name_case": (_detect_misspelt("img_0001.jpg"), "(there is IMG_0001.JPG: file names are case-sensitive"),
    "detect_name_missing": (_detect_misspelt("photo.png"), "photo.png (check the path)"),
    # formats that are not read but are named, with what to do
    "photo_raw_nef": (_detect_file("DSC_0001.NEF"), "DSC_0001.NEF is a camera raw file, which is not read"),
    "photo_raw_cr2_renamed": (_detect_file("IMG_0001.tif", b"II*\x00\x10\x00\x00\x00CR\x02\x00" + bytes(64)),
                              "is a camera raw file, which is not read (its embedded preview is not the photo): export "
                              "it from the raw converter as a 16-bit TIFF, PNG or JPEG"),
    "photo_heic": (_detect_file("IMG_1234.jpg", b"\x00\x00\x00\x18ftypheic\x00\x00\x00\x00mif1heic" + bytes(64)),
                   "IMG_1234.jpg is a HEIF/HEIC file (a phone's default format), which is not read: export it as JPEG"),
    "detect_name_suffix": (_detect_misspelt("IMG_0001.png"), "IMG_0001.png (there is IMG_0001.JPG)"),
    # the apparatus record, refused before the model runs (it was read only for the figures)
    "record_semicolons": (_run_case_record(b"x_m;y_m;shear_force_N_per_m\n0,001;0;12,5\n"),
                          "apparatus.csv is separated by semicolons"),
    "record_text": (_run_case_record(b"x_m,y_m,shear_force_N_per_m\n0.001,0,12.5 N\n"),
                    "apparatus.csv: column shear_force_N_per_m has entries that are not numbers"),
    "record_columns": (_run_case_record(b"x,y,F\n0.001,0,12.5\n"), "apparatus.csv lacks column(s) x_m, y_m"),
    "record_in_cm": (_run_case_record(b"x_m,y_m,shear_force_N_per_m\n0.01,0,12.5\n0.5,0.02,13\n"),
                     "apparatus.csv: column x_m reaches 0.5 m, half the box's 20 cm width or more: give displacements "
                     "in metres (is the column in cm or mm?)"),
    # command-line options and tables
    "detect_roi_length": (_detect_option("--roi", "1,2,3"), "--roi takes x0,y0,x1,y1, got 3 values"),
    "detect_distortion_length": (_detect_option("--distortion", "0.1,0.2,0.3"), "--distortion takes k1 or k1,k2"),
    "detect_distortion_word": (_detect_option("--distortion", "automatic"),
                               "--distortion takes k1 or k1,k2 (numbers) or auto, got 'automatic'"),
    "detect_auto_lens_no_floor": (_detect_auto_lens_without_floor,
                                  "the lens distortion cannot be found from this photo: fewer than 8 rods line up on "
                                  "the box's floor (across 60% of the specimen's width); give the lens as numbers"),
    "run_distortion_word": (_run_case('[photos]\nbefore = "before.png"\n[imaging]\ndistortion = "automatic"\n'),
                            'imaging.distortion must be a list of numbers in brackets, e.g. [-0.02, 0] or "auto"'),
    "detect_negative_scale": (_detect_option("--px-per-cm", "-3"), "--px-per-cm must be positive"),
    "track_not_particles": (_track_input("not_particles"), "is not a particles CSV"),
    "track_no_later_photo": (_track_input("no_after"), "no later photo"),
    "track_sizes_differ": (_track_input("sizes"), "the photos differ in size (64x48 vs 80x48 px)"),
    "settle_missing_table": (_missing_table, "particle table not found"),
    "settle_table_in_mm": (_table_in_mm, "2 of 2 rod centres lie more than 1 cm outside the box (0-0.2 m wide"),
    # paths that lead outside the case folder
    "photo_dotdot": (_outside("dotdot"), "lies outside the case folder"),
    "photo_absolute": (_outside("absolute"), "lies outside the case folder"),
    "photo_symlink_out": (_outside("symlink"), "lies outside the case folder"),
    "photo_during_outside": (_outside("during"), "lies outside the case folder"),
    "photo_set_outside": (_outside("set"), "lies outside the case folder"),
    "track_meta_outside": (_outside_track, "lies outside the case folder"),
    # state files
    "state_other_version": (_state_case("version"), "is a state file of format version 2; this rodshear reads version 1"),
    "state_plain_npz": (_state_case("plain_npz"), "is not a rodshear state file (no rodshear checksum"),
    "state_pickled_npy": (_state_case("pickle_npz"), "is not a rodshear state file (not an .npz archive)"),
    "state_text": (_state_case("text"), "is not a rodshear state file (not an .npz archive)"),
    "state_flipped_byte": (_state_case("flipped"), "is corrupted (file checksum mismatch)"),
    "state_truncated": (_state_case("truncated"), "is not a rodshear state file (no rodshear checksum"),
    "state_no_apparatus": (_state_case("no_apparatus"), "has no apparatus record"),
    "state_missing": (_no_settled_state, "no settled state at"),
    # an output path that is a file
    "out_is_file_run": (_out_is_a_file("run"), "is a file; give a folder for -o"),
    "out_is_file_settle": (_out_is_a_file("settle"), "is a file; give a folder for -o"),
    "out_is_file_shear": (_out_is_a_file("shear"), "is a file; give a folder for -o"),
    "out_below_a_file_run": (_out_not_creatable("run"), "Not a directory; check the path and its permissions"),
    "out_below_a_file_settle": (_out_not_creatable("settle"), "Not a directory; check the path and its permissions"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_gives_one_line_and_exit_code_2(name, tmp_path, capsys):
    build, fragment = CASES[name]
    argv, must_not_exist = build(tmp_path)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"rodshear {argv[0]}: error: ")
    assert fragment in lines[0], lines[0]
    for p in must_not_exist:
        assert not p.exists(), f"{p} was written"
    # nothing lost: every file that was there is as it was (an -o that is a file included)
    assert {p: p.read_bytes() for p in before} == before
    # and nothing was written outside the output folder (an -o that is a file: nowhere)
    out = Path(argv[argv.index("-o") + 1]) if "-o" in argv else None
    new = [p for p in tmp_path.rglob("*") if p.is_file() and p not in before]
    assert all(out is not None and out.is_dir() and out in p.parents for p in new), new


def test_the_header_size_is_read_without_decoding():
    for header in (_png_header, _jpeg_header, _tiff_header, _bmp_header):
        assert image_size(header(SIDE, SIDE + 1)) == (SIDE, SIDE + 1)
    assert SIDE * SIDE > MAX_PHOTO_PIXELS


def test_no_pickle_eval_or_exec_on_user_input():
    """Nothing in the toolkit unpickles, evaluates or executes what a user hands in."""
    import re

    root = Path(__file__).resolve().parents[1]
    bad = re.compile(r"\b(pickle\.loads?|eval|exec|yaml\.load|yaml\.unsafe_load|marshal\.loads?)\s*\(|"
                     r"allow_pickle\s*=\s*True")
    hits = []
    for pkg in ("imaging", "dem", "pipeline"):
        for path in (root / pkg).glob("*.py"):
            for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                code = line.split("#", 1)[0]
                if bad.search(code):
                    hits.append(f"{path.name}:{k}: {line.strip()}")
                if "np.load(" in code and "allow_pickle=False" not in code:
                    hits.append(f"{path.name}:{k}: np.load without allow_pickle=False")
    assert not hits, hits


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("writer", ["imaging", "dem"])
def test_a_full_disk_names_the_file_it_was_writing(tmp_path, monkeypatch, writer):
    """A write into an open file that fails names no file: both atomic writers name it, and
    leave neither the file nor a temporary."""
    from imaging.io import write_bytes_atomic

    path = tmp_path / "x.bin"
    monkeypatch.setattr(os, "fsync", _full_disk)
    with pytest.raises(OSError) as info:
        if writer == "imaging":
            write_bytes_atomic(path, b"data")
        else:
            dem_io.atomic_write(path, lambda tmp: tmp.write_bytes(b"data"))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_at_the_command_line_says_so_with_the_fix(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(os, "fsync", _full_disk)
    photo = Path(__file__).resolve().parents[1] / "sample_images" / "case1" / "before.jpg"
    code = main(["detect", str(photo), "-o", str(tmp_path / "p.csv"), "--px-per-cm", "40"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"rodshear detect: error: cannot use {tmp_path}")
    assert lines[0].endswith("No space left on device; the disk is full: free some space, or write elsewhere "
                             "(-o); run the same command again to go on")


def test_an_apparatus_force_in_newtons_is_warned_about(tmp_path, caplog):
    """shear_force_N_per_m given in N for rods 5 cm long: 0.05 of its value, a peak stress
    ratio of ~0.03 against the surcharge's normal load. The run says so before it starts
    (and goes on: here it then stops at the blank photo)."""
    from pipeline.figures import record_ratio_note

    sample = Path(__file__).resolve().parents[1] / "sample_images" / "case1" / "apparatus.csv"
    rec = np.genfromtxt(sample, delimiter=",", names=True)
    table = {k: rec[k] for k in rec.dtype.names}
    assert record_ratio_note(table, 49e3, 0.2) is None  # the sample: peak 0.58
    in_newtons = dict(table, shear_force_N_per_m=table["shear_force_N_per_m"] * 0.05)
    note = record_ratio_note(in_newtons, 49e3, 0.2)
    peak = np.max(np.abs(table["shear_force_N_per_m"])) * 0.05 / (49e3 * 0.2)
    assert 0.02 < peak < 0.04
    assert note.startswith(f"apparatus.csv: the peak shear force is {peak:.3g} times the normal load (9800 N/m")
    assert record_ratio_note(in_newtons, 0.0, 0.2) is None  # no surcharge: no judging
    case = _case(tmp_path, '[photos]\nbefore = "before.png"\n')
    lines = ["x_m,y_m,shear_force_N_per_m"] + [f"{x},{y},{f}" for x, y, f in zip(
        in_newtons["x_m"], in_newtons["y_m"], in_newtons["shear_force_N_per_m"])]
    (case / "apparatus.csv").write_text("\n".join(lines) + "\n")
    with caplog.at_level("WARNING", logger="pipeline.run_case"):
        assert main(["run", str(case), "-o", str(tmp_path / "out"), "--quiet"]) == 2
    assert [r.getMessage() for r in caplog.records if r.name == "pipeline.run_case"] == [note]


def test_close_names_are_compared_without_their_extension(tmp_path):
    """"nothere.csv" is not close to "tr.csv" (the shared ".csv" made it so before), a
    shortened name still is, and a name with another extension is named."""
    from imaging.io import near_names

    for name in ("tr.csv", "trs.csv", "trc.csv", "x040.jpg", "before.jpg"):
        (tmp_path / name).write_bytes(b"")
    assert near_names(tmp_path / "nothere.csv") == ""
    assert near_names(tmp_path / "x04.jpg") == " (did you mean x040.jpg?)"
    assert near_names(tmp_path / "before.png") == " (there is before.jpg)"
    assert near_names(tmp_path / "trs2.csv").startswith(" (did you mean trs.csv")


def test_a_particle_table_saved_by_a_spreadsheet_reads_as_the_original(tmp_path):
    """particles.csv edited and saved by a spreadsheet: byte-order mark, CRLF, a row of empty
    cells and blank lines at the end. The settling reader refused it ("cannot convert float
    NaN to integer") and tracking read a rod at NaN."""
    from imaging.track import rods_from_table
    from pipeline.model_stages import read_particle_table

    rng = np.random.default_rng(3)
    n = 12
    cols = {"id": np.arange(n), "x_px": rng.uniform(0, 500, n), "y_px": rng.uniform(0, 300, n),
            "r_px": rng.uniform(8, 20, n), "x_m": rng.uniform(0, 0.2, n), "y_m": rng.uniform(0, 0.1, n),
            "r_m": rng.uniform(0.002, 0.005, n), "size_class": rng.integers(0, 2, n)}
    lines = [",".join(cols)] + [",".join(str(cols[c][k]) for c in cols) for k in range(n)]
    plain, sheet = tmp_path / "plain.csv", tmp_path / "sheet.csv"
    plain.write_text("\n".join(lines) + "\n")
    with open(sheet, "w", encoding="utf-8-sig", newline="\r\n") as fh:
        fh.write("\n".join(lines) + "\n" + "," * (len(cols) - 1) + "\n\n\n")
    a, b = read_particle_table(plain), read_particle_table(sheet)
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a) and len(b["x_m"]) == n
    ra, rb = rods_from_table(plain), rods_from_table(sheet)
    np.testing.assert_array_equal(rb.xy_px, ra.xy_px)
    assert len(rb.r_px) == n and np.all(np.isfinite(rb.xy_px))
