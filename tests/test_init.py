"""`rodshear init`: a case file from a folder of photos, with the lower half's shift measured."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.case import load_config
from pipeline.cli import main
from pipeline.errors import ConfigError
from pipeline.init_case import photo_order

SAMPLE = Path(__file__).resolve().parents[1] / "sample_images" / "case1"
#: the shipped sample's photos and the shear displacements its case.toml gives them
SAMPLE_X = {"x020.jpg": 0.002, "x040.jpg": 0.004, "x060.jpg": 0.006}


@pytest.fixture()
def photos(tmp_path):
    folder = tmp_path / "my test"
    folder.mkdir()
    for p in SAMPLE.glob("*.jpg"):
        shutil.copy(p, folder / p.name)
    return folder


def test_init_writes_a_case_file_that_waits_for_the_shear_displacements(photos, capsys):
    assert main(["init", str(photos)]) == 0
    out = capsys.readouterr().out
    text = (photos / "case.toml").read_text(encoding="utf-8")
    # the lower half's rods moved a little less than the box did (the sample's x_m)
    moved = {name: float(mm) / 1e3 for name, mm in re.findall(r"(x0\d0\.jpg): 5\d\d of 563 rods tracked, the lower "
                                                                r"half's rods moved ([\d.]+) mm", out)}
    assert set(moved) == set(SAMPLE_X)
    for name, x in SAMPLE_X.items():
        assert 0.95 * x < moved[name] <= 1.001 * x, (name, moved[name])
    assert "measured from the box width 20.00 cm" in text and "px_per_cm =" not in text
    # the sample's lens (the renderer's k1 = -0.02) bends the box's edges: found by each run
    m = re.search(r"# distortion: the box's floor and walls in before.jpg are straight at k1 = (-0\.\d+) \+- "
                  r"(0\.\d+) \(k2 = 0\), bent without a lens correction;.*\ndistortion = \"auto\"\n", text)
    assert m and abs(float(m[1]) + 0.02) <= 3 * float(m[2]) + 2e-4, text
    # x_m is not guessed: the run refuses the file until it is filled in
    with pytest.raises(ConfigError, match=r"photos.during\[0\] \(x020.jpg\) has x_m = nan: fill in"):
        load_config(photos / "case.toml")
    for name, x in SAMPLE_X.items():
        text = text.replace(f'file = "{name}"\n', f'file = "{name}"\nX_M_{name}\n')
    text = text.replace("x_m = nan\n", "")
    for name, x in SAMPLE_X.items():
        text = text.replace(f"X_M_{name}", f"x_m = {x}")
    (photos / "case.toml").write_text(text, encoding="utf-8")
    cfg = load_config(photos / "case.toml")
    assert cfg["photos"]["before"] == "before.jpg"
    assert [(d["file"], d["x_m"]) for d in cfg["photos"]["during"]] == list(SAMPLE_X.items())
    assert cfg["imaging"]["px_per_cm"] is None          # measured again by each run, as here
    assert cfg["imaging"]["distortion"] == "auto"

    # an existing case file stays unless --force; a given key is written and used
    assert main(["init", str(photos)]) == 2
    err = capsys.readouterr().err
    assert "case.toml exists; edit it, or add --force" in err and len(err.strip().splitlines()) == 1
    assert main(["init", str(photos), "--force", "--no-measure", "--set", "imaging.px_per_cm=40",
                 "--set", "material.phi_mu_deg=[16, 8]"]) == 0
    text = (photos / "case.toml").read_text(encoding="utf-8")
    assert "[imaging]\npx_per_cm = 40.0\n" in text and "[material]\nphi_mu_deg = [16.0, 8.0]\n" in text
    assert "rods moved" not in text


def test_photos_are_ordered_by_the_time_they_were_taken_where_every_one_has_it(tmp_path):
    from PIL import Image

    times = {"c.jpg": "2026:01:01 10:00:00", "a.jpg": "2026:01:01 10:05:00", "b.jpg": "2026:01:01 10:02:00"}
    for name, when in times.items():
        exif = Image.Exif()
        exif.get_ifd(0x8769)[0x9003] = when  # DateTimeOriginal
        Image.fromarray(np.full((20, 30, 3), 100, np.uint8)).save(tmp_path / name, exif=exif)
    order, how = photo_order(tmp_path)
    assert [p.name for p in order] == ["c.jpg", "b.jpg", "a.jpg"] and "EXIF" in how
    Image.fromarray(np.full((20, 30, 3), 100, np.uint8)).save(tmp_path / "d.jpg")  # no time: by name
    order, how = photo_order(tmp_path)
    assert [p.name for p in order] == ["a.jpg", "b.jpg", "c.jpg", "d.jpg"] and how == "their names"


def test_init_of_a_folder_without_photos_exits_2(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("no photos here")
    assert main(["init", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds no photo" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "case.toml").exists()
    assert main(["init", str(tmp_path / "missing")]) == 2
    assert "case folder not found" in capsys.readouterr().err
