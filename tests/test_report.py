"""The self-contained HTML report (pipeline.report), on the synthetic case of test_figures."""

from __future__ import annotations

import base64
import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from pipeline import figures as F
from pipeline import report as R
from test_figures import TEST_DPI, make_case


class _Page(HTMLParser):
    """Collects tags, images, links and text; checks that every opened element is closed."""

    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.errors, self.images, self.refs, self.tags = [], [], [], [], []
        self.text = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if tag == "img":
            self.images.append(a)
        for key in ("src", "href"):
            if key in a:
                self.refs.append(a[key])
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unbalanced </{tag}> (open: {self.stack[-3:]})")
        else:
            self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    assert page.errors == [] and page.stack == []
    return page


def _self_contained(page: _Page) -> None:
    assert "script" not in page.tags and "link" not in page.tags
    for ref in page.refs:
        assert ref.startswith("#") or ref.startswith("data:image/png;base64,"), ref[:40]


@pytest.fixture(scope="module")
def pngs(tmp_path_factory):
    """Two small figures written with save_figure."""
    folder = tmp_path_factory.mktemp("out")
    out = []
    for k, stem in enumerate(("fig06_ratio_dilatancy", "fig04_displacement_x040")):
        fig = Figure(figsize=(2, 1.5))
        ax = fig.add_subplot()
        ax.plot([0, 1], [0, k + 1])
        out += F.save_figure(fig, folder / "figures" / stem, dpi=TEST_DPI)
    return folder, out


def test_report_embeds_every_figure_and_parses(pngs):
    folder, paths = pngs
    metrics = [{"x_m": 0.004, "region": "shear", "n": 7, "rmse_m": 1.2e-4, "mean_angle_deg": 3.0, "correlation": 0.9,
                "rotation_sign_agreement": 0.8, "rotation_rmse_deg": 2.5}]
    summary = [{"section": "Detection"}, ("rods detected", "812")]
    path = R.write_report(folder, title="case <No. 1>", summary=summary, metrics=metrics,
                          provenance={"git_revision": "abc", "seed": 5, "versions": {"numpy": "2.4"},
                                      "config": {"test": {"rate": 0.01}}},
                          timings={"settle": 2.0, "shear": 30.5},
                          warnings=R.collect_warnings(metrics=metrics))
    assert path == folder / "report.html"
    page = _parse(path)
    _self_contained(page)
    text = " ".join(page.text)
    assert len(page.images) == len(paths)
    for img, png in zip(page.images, sorted(paths)):
        data = base64.b64decode(img["src"].split(",", 1)[1])
        assert data == png.read_bytes()  # the file itself, byte for byte
        assert png.name in text  # the caption names its file
    assert "case <No. 1>" in text  # escaped in the source, restored by the parser
    assert "<No. 1>" not in path.read_text(encoding="utf-8")
    assert "few links in photo x040 (n = 7)" in text
    assert "abc" in text and "sum of the stages' times 32.5" in text  # provenance and the stages' total
    assert not list(folder.glob(".*tmp*"))


def test_report_without_inputs_still_parses(tmp_path):
    path = R.write_report(tmp_path)
    page = _parse(path)
    _self_contained(page)
    assert page.images == []
    assert "No figures." in " ".join(page.text)


def test_warnings_name_the_problem():
    w = R.collect_warnings(
        detection={"n_rods": 100, "n_markers": 90},
        particles={"quality": np.array([0.9, 0.2, 0.3])},
        settle={"converged": False, "movement": {"max_radii": 0.8, "max_mm": 2.0}},
        runs=[("phi 16", {"max_energy_error": 0.05, "quasi_static": False, "inertial_number": 0.01})],
        metrics=[{"x_m": 0.006, "region": r, "n": 3} for r in ("lower", "shear", "upper")]
        + [{"x_m": 0.004, "region": "lower", "n": 40}],
    )
    text = "\n".join(w)
    for fragment in ("markers read on 90 of 100", "2 rods detected with quality", "did not reach equilibrium",
                     "0.80 radii", "5.00% of the external work", "not quasi-static", "few links in photo x060 (n = 9)"):
        assert fragment in text
    assert "x040" not in text
    assert R.collect_warnings() == []


def test_case_report_from_stage_folders(tmp_path):
    c = make_case(tmp_path / "case", phis=(16.0,), compare=True, apparatus=False)
    root = c["root"]
    fs = F.write_figures(tmp_path / "out", settle_dir=root / "settle", shear_dirs=c["shear"],
                         photo=None, particles_csv=root / "detect" / "particles.csv", compare_dir=root / "compare",
                         dpi=TEST_DPI)
    path = R.write_case_report(tmp_path / "out", particles_csv=root / "detect" / "particles.csv",
                               settle_dir=root / "settle", shear_dirs=c["shear"], compare_dir=root / "compare",
                               figure_set=fs)
    page = _parse(path)
    _self_contained(page)
    text = " ".join(page.text)
    assert len(page.images) == len(fs.files) >= 10
    for stem, files in fs.files.items():
        assert files[0].name in text
    counts = json.loads((root / "detect" / "particles.summary.json").read_text())["count_per_class"]
    for k, n in enumerate(counts):
        assert f"{n} rods" in text
    for fragment in ("settling movement", "peak (τ/σ)a", "energy balance", "x040", "markers read on",
                     "no apparatus record", "few links in photo x040 (n = 15)"):
        assert fragment in text, fragment
    assert "abc123" in text and "seed" in text  # provenance from run.json
    # the summary pools the regions of a photo: 3 x 25 links with RMSE 0.07 mm each
    assert "75 / 0.07 mm / 0.80 / 1.10°" in text


def test_pooled_metrics_take_the_row_of_all_rods_where_there_is_one():
    """metrics.csv has a row of all rods before the regions' rows: the report's summary gave
    a photo of 563 rods 1126 links (the regions added to the whole)."""
    rows = [{"x_m": 0.004, "region": "all", "n": 75, "rmse_m": 2e-4, "rotation_rmse_deg": 2.0,
             "rotation_sign_agreement": 0.8}]
    rows += [{"x_m": 0.004, "region": r, "n": 25, "rmse_m": v, "rotation_rmse_deg": 2.0, "rotation_sign_agreement": 0.8}
             for r, v in (("lower", 1e-4), ("shear", 2e-4), ("upper", np.sqrt(12e-8 - 5e-8)))]
    p = R.pooled_metrics(rows)["x040"]
    assert p["n"] == 75 and p["rmse_m"] == pytest.approx(2e-4) and p["rotation_sign_agreement"] == pytest.approx(0.8)


def test_pooled_metrics_weight_regions_by_links():
    rows = [{"x_m": 0.004, "region": "lower", "n": 30, "rmse_m": 1e-4, "rotation_rmse_deg": 1.0,
             "rotation_sign_agreement": 1.0},
            {"x_m": 0.004, "region": "shear", "n": 10, "rmse_m": 3e-4, "rotation_rmse_deg": 3.0,
             "rotation_sign_agreement": 0.6},
            {"x_m": 0.004, "region": "upper", "n": 0, "rmse_m": float("nan")}]
    p = R.pooled_metrics(rows)["x040"]
    assert p["n"] == 40
    assert p["rmse_m"] == pytest.approx(np.sqrt((30 * 1e-8 + 10 * 9e-8) / 40))
    assert p["rotation_rmse_deg"] == pytest.approx(np.sqrt((30 + 90) / 40))
    assert p["rotation_sign_agreement"] == pytest.approx((30 + 6) / 40)
