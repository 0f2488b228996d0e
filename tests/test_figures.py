"""Figures of a case (pipeline.figures) on a small synthetic case written in the stage formats.

The case is SYNTHETIC: a settled-looking packing, a shear record with a known
stress-dilatancy line up to the peak, snapshots with contact networks built from the
packing's geometry, and a FAKE comparison table (model displacements plus noise). No DEM
run is needed, so the figures' own logic is what is tested.
"""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread
from scipy.spatial import cKDTree

from dem import io as dem_io
from dem.apparatus import Apparatus
from dem.model import paper_law
from dem.settle import build_specimen
from dem.shear import RECORD_COLUMNS, corrected_ratio, dilatancy_rate, write_timeseries
from imaging.packing import bidisperse_packing
from pipeline import figures as F

WIDTH, DEPTH = 0.06, 0.02
#: Stress-dilatancy line of the synthetic record up to the peak: ratio = A0 + A1 * dy/dx.
A0, A1 = 0.45, 0.9
X_PEAK = 0.0018
PHI_UW = 16.0
#: PNG resolution in the tests (the default 300 dpi only costs encoding time here).
TEST_DPI = 80


def _record(n: int = 81, x_max: float = 0.004, phi: float = 16.0, rng=0) -> dict:
    """A shear record whose apparent ratio follows A0 + A1 dy/dx exactly up to the peak."""
    g = np.random.default_rng(rng)
    x = np.linspace(0.0, x_max, n)
    # dilatancy rate rising from -0.2 to 0.5 at the peak, then falling to 0.1
    rate = np.where(x <= X_PEAK, -0.2 + 0.7 * x / X_PEAK, 0.5 - 0.4 * (x - X_PEAK) / (x_max - X_PEAK))
    y = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(x))])
    d = dilatancy_rate(x, y)
    scale = math.tan(math.radians(phi)) / math.tan(math.radians(16.0))
    a = np.where(x <= X_PEAK, A0 + A1 * d, np.nan)
    # after the peak the ratio falls off a different line (so a fit past the peak is wrong)
    k = int(np.searchsorted(x, X_PEAK, side="right")) - 1
    after = a[k] - 0.8 * (x - x[k]) / (x_max - x[k])
    a = np.where(x <= X_PEAK, a, np.minimum(after, a[k] - 1e-3)) * scale
    a[0] = 0.0
    rec = {c: np.zeros(n) for c in RECORD_COLUMNS}
    load = 49e3 * WIDTH + 10.0
    rec.update(t_s=x / 0.02, x_m=x, y_m=y, normal_load_N_per_m=np.full(n, load), ratio_apparent=a,
               force_upper_N_per_m=a * load, force_lower_N_per_m=a * load * 1.01, dilatancy_rate=d,
               ratio_corrected=corrected_ratio(a, d, PHI_UW))
    rec["ratio_true"] = rec["ratio_corrected"] + g.normal(0, 0.01, n)
    rec["ratio_true_instant"] = rec["ratio_true"]
    rec["coordination"] = 3.2 + 0.1 * np.sin(x * 2e3)
    rec["coordination_plane"] = 1.4 - 20 * x
    rec["sliding_fraction"] = 0.1 + 0.02 * g.random(n)
    rec["sliding_fraction_plane"] = 0.2 + 0.05 * g.random(n)
    rec["mobilised_friction"] = 0.5 + 0.05 * g.random(n)
    rec["mobilised_friction_plane"] = 0.6 + 0.05 * g.random(n)
    rec["contacts_across_plane"] = np.full(n, 12.0)
    rec["w_external"] = x * 100
    rec["energy_error"] = np.full(n, 1e-5)
    return rec


def _contacts(xy, r, g, n_wall: int = 5) -> dict:
    """Touching pairs of the packing as a snapshot's contact arrays (plus a few wall contacts)."""
    pairs = np.array(sorted(cKDTree(xy).query_pairs(2 * r.max() * 1.02)))
    gap = np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T) - r[pairs].sum(1)
    pairs = pairs[gap < 0.02 * r.min()]
    i, j = pairs[:, 0], pairs[:, 1]
    nrm = xy[i] - xy[j]
    nrm /= np.hypot(*nrm.T)[:, None]
    fn = g.gamma(1.5, 300.0, len(i))
    ft = g.uniform(-0.2, 0.2, len(i)) * fn
    tang = np.column_stack([-nrm[:, 1], nrm[:, 0]])
    point = xy[i] - nrm * r[i][:, None]
    kinds = np.zeros(len(i), int)
    # wall contacts (kind 1): rods touching the floor; they must not enter the roses
    w = np.argsort(xy[:, 1])[:n_wall]
    i = np.concatenate([i, w])
    j = np.concatenate([j, np.zeros(n_wall, int)])
    nrm = np.vstack([nrm, np.tile([0.0, 1.0], (n_wall, 1))])
    fn = np.concatenate([fn, np.full(n_wall, 500.0)])
    ft = np.concatenate([ft, np.zeros(n_wall)])
    tang = np.vstack([tang, np.tile([-1.0, 0.0], (n_wall, 1))])
    point = np.vstack([point, np.column_stack([xy[w, 0], np.zeros(n_wall)])])
    kinds = np.concatenate([kinds, np.ones(n_wall, int)])
    force = fn[:, None] * nrm + ft[:, None] * tang
    return {"contact_kind": kinds, "contact_i": i, "contact_j": j, "contact_feature": np.zeros(len(i), int),
            "contact_point": point, "contact_normal": nrm, "contact_fn": fn, "contact_ft": ft,
            "contact_force": force, "contact_delta": np.full(len(i), 1e-6),
            "contact_branch_i": -nrm * r[i][:, None], "contact_branch_j": np.zeros((len(i), 2))}


def _field(xy, x_box: float, y_plane: float, g) -> tuple[np.ndarray, np.ndarray]:
    """Displacement of a direct shear test: the lower box carries its rods, the upper rods rise."""
    d = np.zeros_like(xy)
    low = xy[:, 1] < y_plane
    d[low, 0] = x_box
    d[~low, 0] = 0.3 * x_box
    d[~low, 1] = 0.2 * x_box
    d += g.normal(0, 0.02 * max(x_box, 1e-6), d.shape)
    return d, g.normal(0, 1.0 + 3e3 * x_box, len(xy))


def make_case(root: Path, phis=(16.0, 8.0), compare: bool = True, apparatus: bool = True) -> dict:
    """Write a SYNTHETIC case: settle/, shear_phiNN/, detect/particles.csv, photo, compare/, apparatus.csv."""
    root = Path(root)
    g = np.random.default_rng(11)
    pk = bidisperse_packing(width_m=WIDTH, height_m=0.04, rng=3)
    xy, r = pk.xy_m, pk.r_m
    app = Apparatus(width=WIDTH, lower_depth=DEPTH, upper_height=0.03)
    law = paper_law(16.0)
    state, _ = build_specimen(xy, r, app, surcharge_Pa=49e3, ids=np.arange(len(r)), group=pk.size_class)
    meta = {"apparatus": {f.name: getattr(app, f.name) for f in fields(app)}, "photo_xy_m": (xy + 1e-5).tolist()}
    (root / "settle").mkdir(parents=True)
    dem_io.save_state(root / "settle" / "state.npz", state, law=law, metadata=meta)
    report = {"converged": True, "movement": {"mean_mm": 0.05, "p95_mm": 0.12, "max_mm": 0.3, "mean_radii": 0.02,
                                              "p95_radii": 0.05, "max_radii": 0.12},
              "packing_fraction": 0.82, "coordination_mechanical": 3.3, "rattlers": 1,
              "remaining_overlaps": {"count": 3, "max_m": 2e-5, "mean_m": 1e-5}, "wall_time_s": 1.5,
              "apparatus": meta["apparatus"]}
    (root / "settle" / "settle_report.json").write_text(json.dumps(report))
    (root / "settle" / "run.json").write_text(json.dumps({"stage": "settle", "seed": 3, "git_revision": "abc123",
                                                          "versions": {"numpy": np.__version__},
                                                          "config": {"run": {"seed": 3}}}))
    y_plane = app.shear_plane_y
    out = {"root": root, "xy": xy, "r": r, "app": app, "shear": []}
    for phi in phis:
        folder = root / f"shear_phi{int(phi):02d}"
        (folder / "snapshots").mkdir(parents=True)
        rec = _record(phi=phi, rng=int(phi))
        write_timeseries(folder / "timeseries.csv", rec)
        k_peak = int(np.nanargmax(rec["ratio_apparent"][1:]) + 1)
        names = {"A": 0, "B": k_peak, "C": len(rec["x_m"]) - 1, "x020": 40, "x040": 80}
        for name, k in names.items():
            d, th = _field(xy, rec["x_m"][k], y_plane, np.random.default_rng(k + int(phi)))
            snap = {"t_s": np.array(rec["t_s"][k]), "xy_m": xy + d, "theta_rad": np.radians(th),
                    "v_m_per_s": np.zeros_like(xy), "omega_rad_per_s": np.zeros(len(r)),
                    "record_index": np.array(k), "x_m": np.array(rec["x_m"][k])}
            snap.update(_contacts(xy + d, r, np.random.default_rng(100 + k)))
            for b, body in enumerate(state.bodies):
                shift = rec["x_m"][k] if body.name == "lower_box" else 0.0
                snap[f"body{b}_pose"] = np.array([body.position[0] + shift, body.position[1], body.angle])
            np.savez_compressed(folder / "snapshots" / f"{name}.npz", **snap)
        dem_io.save_state(folder / "final_state.npz", state, law=paper_law(phi))
        summ = {"peak_ratio_apparent": float(rec["ratio_apparent"][k_peak]), "x_peak_m": float(rec["x_m"][k_peak]),
                "peak_ratio_true": float(np.nanmax(rec["ratio_true"])), "residual_ratio_apparent": 0.4,
                "residual_ratio_true": 0.35, "max_dilatancy_rate": 0.5, "rms_corrected_minus_true": 0.01,
                "max_energy_error": 1e-5, "inertial_number": 5e-4, "quasi_static": True, "wall_time_s": 10.0}
        (folder / "summary.json").write_text(json.dumps(summ))
        (folder / "run.json").write_text(json.dumps({"stage": "shear", "config": {"run": {"seed": 3}},
                                                     "versions": {"numpy": np.__version__}}))
        out["shear"].append(folder)
    # detection: the photo's pixel frame is an exact scale + offset of the physical frame
    (root / "detect").mkdir()
    px_per_m, x0, y0 = 4000.0, 40.0, 230.0
    with open(root / "detect" / "particles.csv", "w") as fh:
        fh.write("id,x_px,y_px,r_px,x_m,y_m,r_m,size_class,marker_deg,quality\n")
        for k in range(len(r)):
            fh.write(f"{k},{x0 + xy[k, 0] * px_per_m},{y0 - xy[k, 1] * px_per_m},{r[k] * px_per_m},{xy[k, 0]},"
                     f"{xy[k, 1]},{r[k]},{pk.size_class[k]},{g.uniform(0, 360):.2f},{g.uniform(0.6, 1.0):.3f}\n")
    (root / "detect" / "particles.summary.json").write_text(json.dumps(
        {"n_rods": len(r), "count_per_class": np.bincount(pk.size_class).tolist(), "class_diameters_cm": [0.5, 0.9],
         "mass_ratio": [0.6, 0.4], "px_per_cm": 40.0, "n_markers": len(r) - 2, "seconds": {"total": 0.7}}))
    yy, xx = np.mgrid[0:300, 0:320]
    photo = np.zeros((300, 320, 3), np.uint8)
    for k in range(len(r)):
        inside = (xx - (x0 + xy[k, 0] * px_per_m)) ** 2 + (yy - (y0 - xy[k, 1] * px_per_m)) ** 2 < (r[k] * px_per_m) ** 2
        photo[inside] = 200
    out["photo"] = photo
    out["px"] = (px_per_m, x0, y0)
    np.save(root / "photo.npy", photo)
    if compare:
        (root / "compare").mkdir()
        a = np.load(root / "shear_phi16" / "snapshots" / "A.npz") if 16.0 in phis else None
        for tag in ("x020", "x040"):
            s = np.load(out["shear"][0] / "snapshots" / f"{tag}.npz")
            s0 = a if a is not None else np.load(out["shear"][0] / "snapshots" / "A.npz")
            dsim = s["xy_m"] - s0["xy_m"]
            tsim = np.degrees(s["theta_rad"] - s0["theta_rad"])
            dexp = dsim + g.normal(0, 5e-5, dsim.shape)  # FAKE experiment: model + noise
            texp = tsim + g.normal(0, 1.0, tsim.shape)
            dexp[:3] = np.nan
            texp[:3] = np.nan
            region = np.where(xy[:, 1] < y_plane - 0.005, "lower", np.where(xy[:, 1] > y_plane + 0.005, "upper",
                                                                              "shear"))
            with open(root / "compare" / f"compare_{tag}.csv", "w") as fh:
                fh.write("id,x_m,y_m,dx_exp_m,dy_exp_m,dtheta_exp_deg,dx_sim_m,dy_sim_m,dtheta_sim_deg,region,quality\n")
                for k in range(len(r)):
                    e = ["" if not np.isfinite(v) else f"{v:.8g}" for v in (dexp[k, 0], dexp[k, 1], texp[k])]
                    fh.write(f"{k},{xy[k, 0]},{xy[k, 1]},{e[0]},{e[1]},{e[2]},{dsim[k, 0]},{dsim[k, 1]},{tsim[k]},"
                             f"{region[k]},0.9\n")
        with open(root / "compare" / "metrics.csv", "w") as fh:
            fh.write("x_m,region,n,rmse_m,mean_angle_deg,correlation,rotation_sign_agreement,rotation_rmse_deg\n")
            for x, n in ((0.002, 25), (0.004, 5)):
                for reg in ("lower", "shear", "upper"):
                    fh.write(f"{x},{reg},{n},7e-5,2.0,0.95,0.8,1.1\n")
    if apparatus:
        rec = _record(n=41)
        np.savetxt(root / "apparatus.csv", np.column_stack([rec["x_m"], rec["y_m"], rec["force_upper_N_per_m"]]),
                   delimiter=",", header="x_m,y_m,shear_force_N_per_m", comments="")
    return out


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    return make_case(tmp_path_factory.mktemp("case"))


@pytest.fixture(scope="module")
def loaded(case):
    model = F.load_model(case["root"] / "settle")
    runs = [F.load_shear_run(d, model) for d in case["shear"]]
    particles = F.read_csv_columns(case["root"] / "detect" / "particles.csv")
    return model, runs, particles


def _png_ok(path: Path) -> np.ndarray:
    assert path.is_file() and path.stat().st_size > 1000
    img = imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) > 100
    assert float(img[..., :3].std()) > 0.05  # not blank
    return img


def _labels_have_units(fig: Figure) -> list[str]:
    """Every labelled Cartesian axis label names its unit in parentheses."""
    labels = []
    for ax in fig.axes:
        if ax.name == "polar" or not ax.axison:
            continue
        for lab in (ax.get_xlabel(), ax.get_ylabel()):
            if lab:
                assert "(" in lab and lab.rstrip().endswith(")"), f"label without a unit: {lab!r}"
                labels.append(lab)
    return labels


def _no_text_clipped(fig: Figure, stem: str) -> None:
    """Every drawn label, title, legend entry and tick label lies inside the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    w, h = fig.bbox.width, fig.bbox.height
    hidden = set()
    for ax in fig.axes:  # tick labels outside the view limits exist but are not drawn
        if ax.name == "polar":
            continue
        for axis, lim in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            lo, hi = sorted(lim)
            tol = 1e-9 * (hi - lo)
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                if not lo - tol <= tick.get_loc() <= hi + tol:
                    hidden.update({id(tick.label1), id(tick.label2)})
    for text in fig.findobj(Text):
        if not (text.get_visible() and text.get_text().strip()) or id(text) in hidden:
            continue
        bb = text.get_window_extent(renderer)
        assert bb.x0 >= -1 and bb.y0 >= -1 and bb.x1 <= w + 1 and bb.y1 <= h + 1, (stem, text.get_text(), bb)


# ------------------------------------------------------------------ numerical helpers
def test_fit_line_recovers_slope_and_intercept():
    g = np.random.default_rng(0)
    x = np.linspace(-0.3, 0.6, 40)
    y = 0.52 + 1.25 * x + g.normal(0, 1e-3, x.size)
    y[5] = np.nan
    slope, icpt = F.fit_line(x, y)
    assert slope == pytest.approx(1.25, abs=0.01)
    assert icpt == pytest.approx(0.52, abs=0.005)
    assert all(math.isnan(v) for v in F.fit_line([1.0], [2.0]))
    assert all(math.isnan(v) for v in F.fit_line([1.0, 1.0], [2.0, 3.0]))


def test_rose_histogram_folds_directions_and_counts_every_contact():
    ang = np.radians([10.0, 190.0, 100.0, -80.0, 179.9, 0.0])
    normals = np.column_stack([np.cos(ang), np.sin(ang)])
    edges, counts = F.rose_histogram(normals, bins=12)
    assert counts.sum() == len(ang)
    assert edges[0] == 0.0 and edges[-1] == pytest.approx(np.pi)
    assert counts[0] == 3      # 10, 190 (= 10) and 0 degrees
    assert counts[6] == 2      # 100 and -80 (= 100) degrees
    assert counts[11] == 1     # 179.9 degrees
    rng = np.random.default_rng(1)
    n = rng.normal(size=(500, 2))
    assert F.rose_histogram(n, bins=7)[1].sum() == 500


def test_photo_extent_maps_pixels_to_the_physical_frame(case):
    particles = F.read_csv_columns(case["root"] / "detect" / "particles.csv")
    ppm, x0, y0 = case["px"]
    left, right, bottom, top = F.photo_extent_m(particles, (300, 320))
    assert left == pytest.approx((-0.5 - x0) / ppm, abs=1e-9)
    assert right == pytest.approx((319.5 - x0) / ppm, abs=1e-9)
    assert top == pytest.approx((y0 + 0.5) / ppm, abs=1e-9)
    assert bottom == pytest.approx((y0 - 299.5) / ppm, abs=1e-9)


# ------------------------------------------------------------------ every figure builds
def test_every_figure_builds_and_is_written(case, loaded, tmp_path):
    model, runs, particles = loaded
    app_rec = F.load_apparatus_record(case["root"] / "apparatus.csv")
    table = F.load_compare_table(case["root"] / "compare" / "compare_x040.csv")
    r = F.radii_for_ids(table["id"], model.ids, model.r_m)
    assert np.allclose(r, case["r"])
    built = {
        "fig03_initial": F.fig03_initial(case["photo"], model, particles=particles),
        "fig04_displacement_x040": F.fig04_displacement(table, r_m=r, x_m=0.004, apparatus=model.apparatus),
        "fig05_rotation_x040": F.fig05_rotation(table, r_m=r, x_m=0.004, apparatus=model.apparatus),
        "fig06_ratio_dilatancy": F.fig06_ratio_dilatancy(runs, app_rec),
        "fig07_true_ratio": F.fig07_true_ratio(runs),
        "fig08_ratio_vs_dydx": F.fig08_ratio_vs_dydx(runs, app_rec),
        "fig09_true_ratio_vs_dydx": F.fig09_true_ratio_vs_dydx(runs),
        "fig10_friction_effect": F.fig10_friction_effect(runs),
        "fig11_corrected_vs_true": F.fig11_corrected_vs_true(runs),
        "fig12_fabric": F.fig12_fabric(runs[0]),
        "fig13_micro": F.fig13_micro(runs[0]),
    }
    for stem, fig in built.items():
        assert isinstance(fig, Figure)
        assert F.figure_notes(fig) == [], (stem, F.figure_notes(fig))
        labels = _labels_have_units(fig)
        assert labels, stem
        paths = F.save_figure(fig, tmp_path / "figures" / stem, dpi=TEST_DPI)
        assert paths == [tmp_path / "figures" / f"{stem}.png"]
        img = _png_ok(paths[0])
        # legible at print size: no figure wider than a double column at 300 dpi
        assert img.shape[1] <= round(F.DOUBLE_WIDTH_IN * TEST_DPI) + 2
        for text in fig.findobj(lambda a: hasattr(a, "get_fontsize") and hasattr(a, "get_text")):
            if text.get_text() and text.get_visible():
                assert text.get_fontsize() >= F.FONT_PT - 1e-9, (stem, text.get_text())
        _no_text_clipped(fig, stem)
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == sorted(f"{s}.png" for s in built)
    # the labels that the paper's figures carry
    ax_a, ax_y = built["fig06_ratio_dilatancy"].axes[:2]
    assert ax_a.get_ylabel() == F.LABELS["ratio_a"] and ax_y.get_ylabel() == "vertical displacement y (mm)"
    assert ax_y.get_xlabel() == "shear displacement x (mm)"
    assert built["fig08_ratio_vs_dydx"].axes[0].get_xlabel() == F.LABELS["dydx"]
    assert built["fig07_true_ratio"].axes[0].get_ylabel() == F.LABELS["ratio_t"]


def test_svg_and_pdf_with_vector_and_no_temporary_files(loaded, tmp_path):
    _, runs, _ = loaded
    paths = F.save_figure(F.fig07_true_ratio(runs), tmp_path / "f07", vector=True, dpi=TEST_DPI)
    assert [p.suffix for p in paths] == [".png", ".svg", ".pdf"]
    assert paths[1].read_text(encoding="utf-8").lstrip().startswith("<?xml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f07.pdf", "f07.png", "f07.svg"]
    # a journal's PDF check refuses Type 3 fonts (matplotlib's default): TrueType, embedded
    pdf = paths[2].read_bytes()
    assert pdf.startswith(b"%PDF") and b"/Type3" not in pdf and b"/FontFile2" in pdf
    again = F.save_figure(F.fig07_true_ratio(runs), tmp_path / "again", vector=True, dpi=TEST_DPI)
    assert again[2].read_bytes() == pdf  # no date, same bytes


def test_fits_up_to_the_peak_recover_the_stress_dilatancy_line(loaded):
    _, runs, _ = loaded
    fig = F.fig08_ratio_vs_dydx(runs[:1])
    (label, slope, icpt), = F.figure_fits(fig)
    # the synthetic record follows A0 + A1 dy/dx up to the peak and another line after it
    assert slope == pytest.approx(A1, rel=1e-6)
    assert icpt == pytest.approx(A0, rel=1e-6)
    legend = " ".join(t.get_text() for t in fig.legends[0].get_texts())
    assert f"slope {A1:.3f}" in legend and f"intercept {A0:.3f}" in legend
    sel = F.up_to_peak(runs[0].record)
    assert runs[0].record["x_m"][sel[-1]] <= X_PEAK + 1e-12 and sel[0] == 1


def test_displacement_and_rotation_panels_share_their_scales(case, loaded):
    model, _, _ = loaded
    table = F.load_compare_table(case["root"] / "compare" / "compare_x040.csv")
    fig = F.fig04_displacement(table, r_m=model.r_m, scale=3.0)
    quivers = [c for ax in fig.axes[:2] for c in ax.collections if c.__class__.__name__ == "Quiver"]
    assert len(quivers) == 2 and all(q.scale == pytest.approx(1 / 3.0) for q in quivers)
    assert all(q.scale_units == "xy" and q.angles == "xy" for q in quivers)
    # untracked rods get no arrow
    assert len(quivers[0].U) == int(np.isfinite(table["dx_exp_m"]).sum()) and len(quivers[1].U) == len(table["id"])
    fig5 = F.fig05_rotation(table, r_m=model.r_m)
    norms = [c.norm for ax in fig5.axes[:2] for c in ax.collections if c.get_array() is not None]
    assert len(norms) == 2
    assert norms[0].vmin == -norms[0].vmax and (norms[0].vmin, norms[0].vmax) == (norms[1].vmin, norms[1].vmax)
    both = np.abs(np.concatenate([table["dtheta_exp_deg"], table["dtheta_sim_deg"]]))
    assert norms[0].vmax == pytest.approx(np.nanpercentile(both, F.ROTATION_PERCENTILE))
    assert fig5.axes[-1].get_ylabel() == F.LABELS["rotation"]  # the colour bar


def test_fabric_roses_count_the_zone_contacts(loaded):
    _, runs, _ = loaded
    run = runs[0]
    fig = F.fig12_fabric(run)
    roses = F.figure_roses(fig)
    assert set(roses) == {"A", "B", "C"}
    band = F.BAND_DIAMETERS * 2 * run.r_m.mean()
    strong = F.STRONG_SHARE * run.record["normal_load_N_per_m"][0]
    for name, counts in roses.items():
        s = run.snapshots[name]
        pt = s["contact_point"]
        zone = (s["contact_kind"] == 0) & (np.abs(pt[:, 1] - run.y_plane_m) <= band)
        fmag = np.hypot(*s["contact_force"].T)
        assert counts["all"].sum() == zone.sum() > 0
        assert counts["strong"].sum() == (zone & (fmag > strong)).sum() > 0
        assert counts["all"].sum() < len(s["contact_kind"])  # wall contacts are left out
    titles = [ax.get_title() for ax in fig.axes if ax.name == "polar"]
    assert titles[0] == f"A: all contacts, n = {roses['A']['all'].sum()}"
    chains = [c for ax in fig.axes if ax.name != "polar" for c in ax.collections
              if c.__class__.__name__ == "LineCollection"]
    widths = np.concatenate([c.get_linewidths() for c in chains])
    assert widths.max() <= F.CHAIN_LW_MAX + 1e-9


# ------------------------------------------------------------------ missing inputs
def test_missing_optional_inputs_give_a_figure_with_a_note(loaded):
    model, runs, _ = loaded
    fig = F.fig06_ratio_dilatancy(runs, None)
    assert any("no apparatus record" in n for n in F.figure_notes(fig))
    assert "no apparatus record" in " ".join(t.get_text() for t in fig.axes[0].texts)
    fig = F.fig10_friction_effect(runs[:1])
    assert any("one friction angle" in n for n in F.figure_notes(fig))
    fig = F.fig08_ratio_vs_dydx(runs[:1], None)
    assert any("no apparatus record" in n for n in F.figure_notes(fig))
    fig = F.fig03_initial(None, model)
    assert any("no photo" in n for n in F.figure_notes(fig))
    for f in (F.fig07_true_ratio([]), F.fig11_corrected_vs_true([]), F.fig09_true_ratio_vs_dydx([])):
        assert F.figure_notes(f)
    cols = ("id", "x_m", "y_m", "dx_exp_m", "dy_exp_m", "dtheta_exp_deg", "dx_sim_m", "dy_sim_m", "dtheta_sim_deg")
    empty = {c: np.zeros(0) for c in cols}
    assert F.figure_notes(F.fig04_displacement(empty)) == ["the comparison table has no rods"]
    assert F.figure_notes(F.fig05_rotation(empty)) == ["the comparison table has no rods"]
    # a photo where nothing was tracked, with rods the model does not know (no radius)
    n = len(model.r_m)
    lost = {c: np.full(n, np.nan) for c in cols}
    lost.update(id=np.arange(n), x_m=model.xy_m[:, 0], y_m=model.xy_m[:, 1], dx_sim_m=np.full(n, 1e-3),
                dy_sim_m=np.zeros(n), dtheta_sim_deg=np.ones(n))
    r = model.r_m.copy()
    r[:4] = np.nan
    assert any("no rod tracked" in m for m in F.figure_notes(F.fig04_displacement(lost, r_m=r)))
    assert any("no rotation read" in m for m in F.figure_notes(F.fig05_rotation(lost, r_m=r)))


def test_write_figures_with_one_friction_angle_and_no_optional_inputs(tmp_path):
    c = make_case(tmp_path / "case", phis=(16.0,), compare=False, apparatus=False)
    fs = F.write_figures(tmp_path / "out", settle_dir=c["root"] / "settle", shear_dirs=c["shear"], photo=None,
                         compare_dir=None, apparatus_csv=None, dpi=TEST_DPI)
    assert "fig03_initial" in fs.files and "fig12_fabric" in fs.files and "fig10_friction_effect" in fs.files
    assert not any(k.startswith("fig04") for k in fs.files)
    joined = " | ".join(fs.notes)
    assert "fig04/fig05 skipped" in joined and "one friction angle" in joined and "no apparatus record" in joined
    for paths in fs.files.values():
        _png_ok(paths[0])
