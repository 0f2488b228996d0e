"""`rodshear export-lammps`: the direct shear test of a settled specimen as a LAMMPS deck.

The specimen: ~200 rods of a bidisperse packing, dilated by 0.3 % so that no rod starts
overlapping another or a wall (LAMMPS has no reference overlaps), settled by the engine
under the surcharge. The shear runs to x = 0.1 cm at 0.05 m/s, five times the default
rate, to keep LAMMPS's share of the test to ~30 s (inertial number 2e-3: slightly above the
quasi-static 1e-3, the same for both codes).

Tolerance of the (tau/sigma)_a comparison, and why
---------------------------------------------------
The two runs differ by (i) LAMMPS's bumpy wall particles vs our flat box faces (rods sit
up to 0.4 um deeper between particles, so at t = 0 the wall contacts are not the same and
the specimen re-seats), (ii) the tangential spring history, which LAMMPS cannot start
from (the engine itself, restarted without it, moves by RMS 0.016 / max 0.036 in the
ratio over this test), and (iii) velocity Verlet vs symplectic Euler. A granular assembly
is chaotic, so these perturbations grow into different contact-network events (small
collapses) at different x, not into a smooth offset. Measured here (records every 0.05 mm,
LAMMPS interpolated to our x): RMS 0.038, max 0.127 (a collapse near x = 0.55 mm that the
two codes meet at different x), mean over the plateau x >= 0.2 mm 0.410 vs our 0.397, on a
ratio of 0.3-0.45 (with 0.2 mm wall spacing, half the particles: RMS 0.028, max 0.071,
plateau 0.401; earlier trial decks with 0.5 mm wall particles: RMS 0.036-0.041). We
assert RMS < 0.07 and a plateau mean within 0.04 (about twice and three times the measured
values), and max < 0.2 against local blow-ups. A real mistake fails them: the same specimen sheared by the engine at phi_mu = 8 degrees instead of 16
differs from the 16 degree run by RMS 0.13 and 0.12 in the plateau mean, which the test
checks too.

Tolerance of the (tau/sigma)_t comparison
-----------------------------------------
LAMMPS's true ratio comes from its own contacts (``compute pair/local``) through our
``network_stats``, so the two codes differ only by the chaotic divergence above. Measured
(same runs, LAMMPS interpolated to our x, x > 0): RMS 0.033, max 0.085, plateau mean 0.369
vs our 0.363 (difference 0.006). We assert RMS < 0.06, |plateau difference| < 0.03, max <
0.15 (1.8, 5 and 1.8 times the measured values); the 8 degree run differs from the 16
degree one by RMS 0.105 and -0.096 in the plateau mean, which the tolerances reject. The
contacts across the plane: plateau means 16.76 vs 16.82 (8 degrees: 19.8); we assert a
difference below 1.5 contacts.
"""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from dem import io as dem_io
from dem.apparatus import GRAVITY, Apparatus
from dem.errors import DEMError
from dem.lammps_shear import (
    DATA_NAME,
    DECK_META_NAME,
    DECK_NAME,
    PLANE_CONTACTS_NAME,
    PLANE_RODS_NAME,
    SERIES_COLUMNS,
    SERIES_NAME,
    TIMESERIES_COLUMNS,
    export_shear_deck,
    lammps_time_series,
    plane_samples,
    read_final_rods,
    read_lammps_series,
    run_shear_deck,
    wall_bumpiness,
)
from dem.model import KIND_DISC_DISC, ContactLaw, ContactParams, Contacts, paper_law
from dem.settle import settle
from dem.shear import ShearTest, corrected_ratio, dilatancy_rate, read_timeseries
from imaging.packing import bidisperse_packing
from pipeline.cli import main

WIDTH, HEIGHT = 0.12, 0.06
DILATE = 3e-3          # the packing's overlaps are <= 4.4 um; 0.3 % opens >= 7 um between rods
SHEAR = dict(rate=0.05, x_max=1e-3, record_every=5e-5, ramp=2e-4, surcharge_Pa=49e3)
RMS_TOL, PLATEAU_TOL, MAX_TOL = 0.07, 0.04, 0.2   # module docstring
PLATEAU_FROM_M = 2e-4           # after the velocity ramp
Y_RMS_TOL = 30e-6               # measured 8-9 um; a plate sinking through its rows fails it
TRUE_RMS_TOL, TRUE_PLATEAU_TOL, TRUE_MAX_TOL = 0.06, 0.03, 0.15   # module docstring
CONTACTS_PLATEAU_TOL = 1.5
PHI_UW_DEG = 12.0               # not the default 16, so that the export must pass it on


def _particles(folder):
    text = (folder / DATA_NAME).read_text()
    rows = text.split("Atoms # sphere")[1].split("Velocities")[0].split("\n")
    a = np.array([[float(x) for x in ln.split()] for ln in rows if ln.strip()])
    return {"type": a[:, 1].astype(int), "r": a[:, 2] / 2, "rho": a[:, 3], "xy": a[:, 4:6]}


@pytest.fixture(scope="module")
def specimen(tmp_path_factory):
    pk = bidisperse_packing(width_m=WIDTH, height_m=HEIGHT, rng=7)
    app = Apparatus(width=WIDTH * (1 + DILATE), lower_depth=HEIGHT / 2, upper_height=HEIGHT)
    law = paper_law(16.0)
    res = settle(pk.xy_m * (1 + DILATE), pk.r_m, app, law, max_time_s=0.5)
    assert res.report["initial_overlaps"]["count"] == 0
    folder = tmp_path_factory.mktemp("settled")
    meta = {"apparatus": {f: getattr(app, f) for f in app.__dataclass_fields__}}
    dem_io.save_state(folder / "state.npz", res.state, law=law, metadata=meta)
    return res.state, app, law, folder


def test_deck_carries_each_contact_law_and_the_masses(specimen, tmp_path):
    state, app, _, _ = specimen
    law = ContactLaw(ContactParams.from_angle(9e9, 3e8, 7.9e4, 1.4e4, 16.0),
                     ContactParams.from_angle(8e9, 2e8, 6e4, 1e4, 10.0),
                     ContactParams.from_angle(7e9, 1e8, 5e4, 1e4, 20.0))
    info = export_shear_deck(state, app, law, tmp_path, **SHEAR)
    deck = (tmp_path / DECK_NAME).read_text()
    coeff = {tuple(ln.split()[1:3]): ln.split() for ln in deck.splitlines() if ln.startswith("pair_coeff")}
    assert len(coeff) == 10                                   # every pair of the 4 types
    for pair, p in ((("1", "1"), law.disc_disc), (("1", "2"), law.disc_box), (("1", "3"), law.disc_box),
                    (("1", "4"), law.disc_plate)):
        w = coeff[pair]
        assert float(w[4]) == p.kn and float(w[5]) == p.eta_n and float(w[8]) == p.ks
        assert float(w[10]) == pytest.approx(p.mu, rel=1e-15)
    assert "exclude type 2 2" in deck and "exclude type 4 4" in deck and "exclude type 1" not in deck
    assert "fix plate plate rigid single" in deck and "fix integrate rods nve/sphere disc" in deck
    pts = _particles(tmp_path)
    rods, plate = pts["type"] == 1, pts["type"] == 4
    # LAMMPS's mass 4/3 pi r^3 rho' is our per-metre rho pi r^2
    mass = 4.0 / 3.0 * math.pi * pts["r"] ** 3 * pts["rho"]
    np.testing.assert_allclose(mass[rods], state.discs.mass, rtol=1e-13)
    body = state.bodies[state.body_index("plate")]
    assert mass[plate].sum() == pytest.approx(body.mass, rel=1e-12)
    # the plate's row lines its bottom face; plate.rigid has its centre of mass and inertia
    (x0, y0), (x1, y1) = body.world_vertices()[:2]
    u = np.array([x1 - x0, y1 - y0]) / math.hypot(x1 - x0, y1 - y0)
    rel = pts["xy"][plate] - [x0, y0]
    np.testing.assert_allclose(rel[:, 0] * u[1] - rel[:, 1] * u[0], -pts["r"][plate], rtol=0, atol=1e-12)
    along = rel @ u
    assert along.min() == pytest.approx(pts["r"][plate][0]) and along.max() == pytest.approx(
        math.hypot(x1 - x0, y1 - y0) - pts["r"][plate][0])
    rigid = [ln.split() for ln in (tmp_path / "plate.rigid").read_text().splitlines() if not ln.startswith("#")]
    assert rigid[0] == ["1"] and float(rigid[1][1]) == body.mass
    assert (float(rigid[1][2]), float(rigid[1][3])) == tuple(body.position) and float(rigid[1][7]) == body.inertia
    assert info["n_plate"] == plate.sum() and info["n_rods"] == state.discs.n


def test_wall_particles_line_the_faces_the_rods_touch(specimen, tmp_path):
    state, app, law, _ = specimen
    info = export_shear_deck(state, app, law, tmp_path, **SHEAR)
    pts = _particles(tmp_path)
    walls = pts["type"] > 1
    xy_w, a = pts["xy"][walls], info["wall_radius_m"]
    d = state.discs
    gap = np.hypot(*(d.xy[:, None, :] - xy_w[None, :, :]).transpose(2, 0, 1)) - d.r[:, None] - a
    # no rod starts deep inside a wall particle (elastic overlaps are ~0.1 um) ...
    assert gap.min() > -1e-6
    # ... and every rod that touches a box face or the plate in the engine is within a bump
    # height of a wall particle in LAMMPS
    from dem.engine import Simulation

    cf = Simulation(state, law).contact_forces()
    touching = np.unique(cf.i[(cf.kind != KIND_DISC_DISC) & (cf.fn > 0)])
    assert touching.size > 20
    # (a bump between particles, or the notch of a rounded convex corner of the polygons)
    notch = a * a / (d.r.min() + a)
    assert gap[touching].min(axis=1).max() <= info["bump_height_m"] + notch
    # the bump height: a small rod rolled along the exported floor rises and falls by it
    r = d.r.min()
    floor = xy_w[xy_w[:, 1] < 0]
    floor = floor[(floor[:, 0] > 0.04) & (floor[:, 0] < 0.06)]
    x = np.linspace(0.045, 0.055, 4001)
    height = np.sqrt(np.maximum((r + a) ** 2 - (x[:, None] - floor[None, :, 0]) ** 2, 0.0)).max(axis=1)
    assert height.max() - height.min() == pytest.approx(info["bump_height_m"], rel=0.01)
    assert info["bump_height_m"] == pytest.approx(wall_bumpiness(r, a, info["wall_spacing_m"])[0])
    assert info["bump_height_m"] < 1e-6 and math.degrees(info["bump_slope_rad"]) < 1.5


def test_reference_overlaps_are_refused_or_shrunk(specimen, tmp_path):
    state, app, law, _ = specimen
    st = state.copy()
    st.contacts = Contacts.disc_pairs([0], [1], delta0=[2e-6])
    with pytest.raises(DEMError, match="reference overlaps"):
        export_shear_deck(st, app, law, tmp_path, **SHEAR)
    info = export_shear_deck(st, app, law, tmp_path, **SHEAR, reference_overlaps="shrink")
    assert info["shrunk_rods"] == 2 and info["max_shrink_m"] == pytest.approx(1e-6)
    r = _particles(tmp_path)["r"]
    np.testing.assert_allclose(r[:2], state.discs.r[:2] - 1e-6, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r[2:state.discs.n], state.discs.r[2:])


def test_cli_run_without_lmp_is_one_line_exit_2(specimen, tmp_path, capsys, monkeypatch):
    _, _, _, folder = specimen
    monkeypatch.setenv("RODSHEAR_LMP", str(tmp_path / "no-such-lmp"))
    code = main(["export-lammps", str(folder), "-o", str(tmp_path / "out"), "--run", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "not found" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "out" / DECK_NAME).exists()      # the deck is written all the same


def test_cli_bad_settled_dir_is_one_line_exit_2(tmp_path, capsys):
    code = main(["export-lammps", str(tmp_path / "nowhere"), "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert "no settled state" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "state.npz").write_bytes(b"not a state file")
    code = main(["export-lammps", str(tmp_path / "bad"), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / DECK_NAME).exists()


@pytest.fixture(scope="module")
def both_runs(specimen, tmp_path_factory):
    state, app, law, _ = specimen
    deck = tmp_path_factory.mktemp("lammps")
    export_shear_deck(state, app, law, deck, **SHEAR, phi_uw_deg=PHI_UW_DEG)
    # LAMMPS runs in its own process while the engine runs here: two cores, half the wait
    with ThreadPoolExecutor(1) as pool:
        job = pool.submit(run_shear_deck, deck)
        ours = ShearTest(state, app, law, tmp_path_factory.mktemp("ours"), snapshots_at=[], phi_uw_deg=PHI_UW_DEG,
                         **SHEAR).run().record
        ours8 = ShearTest(state, app, paper_law(8.0), tmp_path_factory.mktemp("ours8"), snapshots_at=[],
                          phi_uw_deg=PHI_UW_DEG, **SHEAR).run().record
        lmp = job.result()
    return deck, lmp, ours, ours8


@pytest.mark.lammps
def test_deck_runs_and_keeps_every_rod_in_the_box(specimen, both_runs):
    state, app, _, _ = specimen
    deck, lmp, _, _ = both_runs
    assert lmp["x_m"][-1] == pytest.approx(SHEAR["x_max"], abs=0.5 * SHEAR["record_every"])
    # LAMMPS took the plate's centre of mass from plate.rigid, not from its particle row
    assert lmp["y_m"][0] == 0.0 and lmp["plate_dx_m"][0] == 0.0 and lmp["x_m"][0] == 0.0
    ids, xy = read_final_rods(deck)
    n = state.discs.n
    np.testing.assert_array_equal(ids, np.arange(1, n + 1))
    r = state.discs.r
    x_box = lmp["x_m"][-1]
    tol = 1e-5
    assert np.all(xy[:, 1] >= r - tol)
    assert np.all(xy[:, 0] >= r - tol) and np.all(xy[:, 0] <= app.width + x_box - r + tol)
    # under the plate: its bottom face, moved by its rise and tilt, is above every rod
    plate = state.bodies[state.body_index("plate")]
    (x0, y0), (x1, y1) = plate.world_vertices()[:2]
    slope = math.tan(math.atan2(y1 - y0, x1 - x0) + lmp["plate_tilt_rad"][-1])
    xc = plate.position[0] + lmp["plate_dx_m"][-1]
    bottom = y0 + (y1 - y0) * (xc - x0) / (x1 - x0) + lmp["y_m"][-1] + slope * (xy[:, 0] - xc)
    assert np.all(xy[:, 1] <= bottom - r * math.sqrt(1 + slope**2) + tol)


@pytest.mark.lammps
def test_forces_are_per_metre_of_rod(specimen, both_runs):
    """Over the run, the box carries the rods' and the plate's weight and the surcharge, in N/m."""
    state, _, _, _ = specimen
    _, lmp, _, _ = both_runs
    weight = float(state.discs.mass.sum() * GRAVITY) + lmp["normal_load_N_per_m"][0]
    carried = -(lmp["force_lower_y_N_per_m"][1:] + lmp["force_upper_y_N_per_m"][1:])
    # measured: 0.08 % over the run (single records +-1.6 %: the plate and rods accelerate);
    # the rods are 2.5 % of the load, so a wrong rod mass would fail too
    assert carried.mean() == pytest.approx(weight, rel=0.005)


@pytest.mark.lammps
def test_apparent_ratio_matches_ours_over_the_first_millimetre(both_runs):
    _, lmp, ours, ours8 = both_runs
    x = ours["x_m"]
    m = x > 0
    got = np.interp(x[m], lmp["x_m"], lmp["ratio_apparent"])
    diff = got - ours["ratio_apparent"][m]
    plateau = x[m] >= PLATEAU_FROM_M
    assert np.sqrt(np.mean(diff**2)) < RMS_TOL
    assert abs(diff[plateau].mean()) < PLATEAU_TOL
    assert np.abs(diff).max() < MAX_TOL
    # the curve is a real one (it rises to ~0.4) and the tolerances tell 8 from 16 degrees
    assert ours["ratio_apparent"][m].max() > 0.35 and got.max() > 0.35
    wrong = ours8["ratio_apparent"][m] - ours["ratio_apparent"][m]
    assert np.sqrt(np.mean(wrong**2)) > RMS_TOL and abs(wrong[plateau].mean()) > 2 * PLATEAU_TOL
    dy = np.interp(x[m], lmp["x_m"], lmp["y_m"]) - ours["y_m"][m]
    assert np.sqrt(np.mean(dy**2)) < Y_RMS_TOL


@pytest.mark.lammps
def test_true_ratio_and_plane_contacts_match_ours_over_the_first_millimetre(both_runs):
    _, lmp, ours, ours8 = both_runs
    x = ours["x_m"]
    m = x > 0
    plateau = x[m] >= PLATEAU_FROM_M
    got = np.interp(x[m], lmp["x_m"], lmp["ratio_true"])
    diff = got - ours["ratio_true"][m]
    assert np.sqrt(np.mean(diff**2)) < TRUE_RMS_TOL
    assert abs(diff[plateau].mean()) < TRUE_PLATEAU_TOL
    assert np.abs(diff).max() < TRUE_MAX_TOL
    assert got[plateau].min() > 0.25                 # a real curve: the plane carries shear
    wrong = ours8["ratio_true"][m] - ours["ratio_true"][m]
    assert np.sqrt(np.mean(wrong**2)) > TRUE_RMS_TOL and abs(wrong[plateau].mean()) > 2 * TRUE_PLATEAU_TOL
    # the true ratio is the plane's, not the box's: below the apparent ratio where the
    # specimen dilates (box friction on the rising plate adds to the load cell's force)
    assert lmp["ratio_true"][lmp["x_m"] >= PLATEAU_FROM_M].mean() < lmp["ratio_apparent"][
        lmp["x_m"] >= PLATEAU_FROM_M].mean()
    n = np.interp(x[m], lmp["x_m"], lmp["contacts_across_plane"])
    assert abs(n[plateau].mean() - ours["contacts_across_plane"][m][plateau].mean()) < CONTACTS_PLATEAU_TOL
    assert np.all(lmp["contacts_across_plane"] == np.round(lmp["contacts_across_plane"]))
    assert lmp["contacts_across_plane"].min() >= 5


@pytest.mark.lammps
def test_corrected_ratio_and_dilatancy_as_ours(both_runs):
    _, lmp, ours, _ = both_runs
    x, y = lmp["x_m"], lmp["y_m"]
    np.testing.assert_array_equal(lmp["dilatancy_rate"], dilatancy_rate(x, y))
    np.testing.assert_array_equal(lmp["ratio_corrected"],
                                  corrected_ratio(lmp["ratio_apparent"], lmp["dilatancy_rate"], PHI_UW_DEG))
    # the specimen dilates on the plateau, so eq. (1) applies: below the apparent ratio
    pl = x >= PLATEAU_FROM_M
    assert np.mean(lmp["dilatancy_rate"][pl]) > 0.05
    assert np.all(lmp["ratio_corrected"][pl & (lmp["dilatancy_rate"] > 0)]
                  < lmp["ratio_apparent"][pl & (lmp["dilatancy_rate"] > 0)])
    # the paper's claim, in LAMMPS as in ours: the correction brings the apparent ratio to
    # the true one (measured on the plateau: mean a - t 0.043, c - t 0.018; ours 0.034, 0.013)
    a, c, t = lmp["ratio_apparent"][pl], lmp["ratio_corrected"][pl], lmp["ratio_true"][pl]
    assert abs(np.mean(c - t)) < 0.6 * abs(np.mean(a - t))
    # and it is the same correction as ours: corrected ratios agree as the apparent ones do
    # (measured RMS 0.040, max 0.108)
    m = ours["x_m"] > 0
    diff = np.interp(ours["x_m"][m], x, lmp["ratio_corrected"]) - ours["ratio_corrected"][m]
    assert np.sqrt(np.mean(diff**2)) < RMS_TOL


def _write_dump(path, kind, frames):
    """A LAMMPS text dump: ``kind`` 'local' or 'atoms'; frames: step -> (columns, rows)."""
    out = []
    for step, (cols, rows) in frames.items():
        head = "ENTRIES" if kind == "local" else "ATOMS"
        out += ["ITEM: TIMESTEP", str(step), f"ITEM: NUMBER OF {head if kind == 'atoms' else 'ENTRIES'}",
                str(len(rows)), "ITEM: BOX BOUNDS ff ff pp", "0 1", "0 1", "-1 1", f"ITEM: {head} " + " ".join(cols)]
        out += [" ".join(repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(out) + "\n")


def test_plane_sums_take_the_force_on_the_rod_above_from_touching_rod_pairs(tmp_path):
    """Hand-made dumps: which pairs count, with which sign, summed over a record's samples."""
    y_plane = 0.03
    rods = [[1, 0.010, 0.034, 0.005], [2, 0.010, 0.025, 0.005], [3, 0.020, 0.026, 0.005], [4, 0.020, 0.035, 0.005]]
    cols = ["c_id[1]", "c_id[2]", "c_f[1]", "c_f[2]", "c_f[3]", "c_f[4]", "c_f[5]"]
    # columns: id1 id2, normal force on id1 (x, y), its size, tangential force on id1 (x, y)
    pairs = [
        [1, 2, 0.0, 100.0, 100.0, 30.0, 0.0],    # across; on the upper rod 1: (30, 100)
        [3, 4, 0.0, -50.0, 50.0, -10.0, 0.0],    # across, id1 below: on the upper rod 4: (10, 50)
        [2, 3, 20.0, 0.0, 20.0, 0.0, 5.0],       # both below the plane: no
        [2, 4, 0.0, 0.0, 0.0, 0.0, 0.0],         # across but not touching (in the cutoff): no
    ]
    doubled = [p[:2] + [2 * v for v in p[2:]] for p in pairs]
    rcols = ["id", "x", "y", "radius"]
    _write_dump(tmp_path / PLANE_CONTACTS_NAME, "local", {0: (cols, pairs), 5: (cols, doubled), 10: (cols, pairs[:1])})
    _write_dump(tmp_path / PLANE_RODS_NAME, "atoms", {s: (rcols, rods) for s in (0, 5, 10)})
    (tmp_path / DECK_META_NAME).write_text(json.dumps({"shear_plane_y_m": y_plane, "mu_disc_disc": 0.3,
                                                       "phi_uw_deg": 10.0, "n_rods": 4}))
    s = plane_samples(tmp_path)
    assert s[0]["sum_fx_plane"] == pytest.approx(40.0) and s[0]["sum_fy_plane"] == pytest.approx(150.0)
    assert s[0]["contacts_across_plane"] == 2
    # the record: a start row at step 0 and a row at step 10 over the samples at 5 and 10
    rows = []
    for step, x, y, ratio in ((0, 0.0, 0.0, 0.3), (10, 1e-4, 2e-5, 0.35)):
        row = dict.fromkeys(SERIES_COLUMNS, 0.0)
        row.update(step=step, x_m=x, y_m=y, ratio_apparent=ratio)
        rows.append(" ".join(str(row[c]) for c in SERIES_COLUMNS))
    (tmp_path / SERIES_NAME).write_text("# " + " ".join(SERIES_COLUMNS) + "\n" + "\n".join(rows) + "\n")
    rec = lammps_time_series(tmp_path)
    assert set(TIMESERIES_COLUMNS) <= set(rec)
    assert rec["ratio_true"][0] == pytest.approx(40.0 / 150.0)
    # a ratio of sums (80 + 30) / (300 + 100), not the mean of the two samples' ratios
    assert rec["ratio_true"][1] == pytest.approx(110.0 / 400.0)
    np.testing.assert_array_equal(rec["contacts_across_plane"], [2, 1])
    assert rec["dilatancy_rate"][1] == pytest.approx(0.2)
    tan = math.tan(math.radians(10.0))
    assert rec["ratio_corrected"][1] == pytest.approx(0.35 / (1 + 0.35 * tan))


def test_cli_rejects_a_bad_wall_spacing(specimen, tmp_path, capsys):
    _, _, _, folder = specimen
    code = main(["export-lammps", str(folder), "-o", str(tmp_path / "out"), "--wall-spacing-mm", "-1"])
    err = capsys.readouterr().err
    assert code == 2 and "--wall-spacing-mm" in err and len(err.strip().splitlines()) == 1


def test_cli_wall_spacing_sets_the_particle_rows(specimen, tmp_path):
    _, _, _, folder = specimen
    for spacing in (0.1, 0.2):
        out = tmp_path / f"s{spacing}"
        assert main(["export-lammps", str(folder), "-o", str(out), "--wall-spacing-mm", str(spacing), "--quiet"]) == 0
        pts = _particles(out)
        low = pts["type"] == 2
        row = low & (np.abs(pts["xy"][:, 1] + pts["r"]) < 1e-12) & (pts["xy"][:, 0] > 0.01) & (pts["xy"][:, 0] < 0.1)
        floor = np.sort(pts["xy"][row, 0])       # the floor's row, its centres a radius below y = 0
        assert floor.size > 100
        # centres along the floor sit at the requested spacing (or just below it)
        gaps = np.diff(floor)
        assert gaps.max() <= spacing * 1e-3 * (1 + 1e-9) and gaps.max() > 0.95 * spacing * 1e-3


@pytest.mark.lammps
def test_cli_export_and_run(specimen, tmp_path, capsys):
    _, _, _, folder = specimen
    out = tmp_path / "deck"
    code = main(["export-lammps", str(folder), "-o", str(out), "--run", "--quiet", "--set", "test.x_max_m=1e-4",
                 "--set", "test.rate_m_per_s=0.05", "--set", "test.ramp_m=0"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "LAMMPS ran" in text
    rec = read_timeseries(out / "timeseries_lammps.csv")
    series = read_lammps_series(out)
    assert rec["x_m"].size == series["x_m"].size == 3     # start and two records of 0.05 mm
    assert rec["x_m"][-1] == pytest.approx(1e-4, rel=1e-3)  # fix move linear (no ramp)
    assert np.isfinite(rec["ratio_true"]).all() and rec["contacts_across_plane"].min() > 0
    assert set(TIMESERIES_COLUMNS) - {"step"} <= set(rec)
    assert (out / "export.json").exists()
