"""Settling without spurious repulsion, and the direct shear test (issue 4).

The "known arrangement" is a packing brought to equilibrium by the DEM itself under the
surcharge; digitisation-like errors are added to it as a photo would carry them.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from dem.apparatus import Apparatus
from dem.engine import Simulation
from dem.errors import BlowUpError
from dem.model import paper_law
from dem.settle import build_specimen, reference_overlaps, settle
from dem.shear import (
    ShearTest,
    _time_at,
    box_displacement,
    corrected_ratio,
    dilatancy_rate,
    read_timeseries,
    write_vtk,
)
from imaging.packing import bidisperse_packing
from pipeline.cli import main

WIDTH, HEIGHT = 0.10, 0.05
#: Speed bound of a settling rod, m/s. A rod released from a 5 % overlap with no reference
#: overlap would leave at about delta * omega = 1.25e-4 m * 5.8e5 1/s ~ 70 m/s; a rod falling
#: freely through a pore as tall as a small rod (5 mm) reaches sqrt(2 g d) = 0.31 m/s.
SPEED_BOUND = 0.5


@pytest.fixture(scope="module")
def app():
    return Apparatus(width=WIDTH, lower_depth=HEIGHT / 2, upper_height=HEIGHT)


@pytest.fixture(scope="module")
def truth(app):
    """An equilibrium arrangement of ~130 rods (the 'laboratory' specimen)."""
    pk = bidisperse_packing(width_m=WIDTH, height_m=HEIGHT, rng=7)
    res = settle(pk.xy_m, pk.r_m, app, paper_law(16.0), max_time_s=0.5)
    return res.state.discs.xy.copy(), pk.r_m.copy()


def digitised(xy, r, rng):
    """Photo-like errors: 0.1 % scale error, +-0.5 % r centre noise, ten pairs pushed to 5 % overlap."""
    rng = np.random.default_rng(rng)
    out = xy * 1.001 + rng.uniform(-0.005, 0.005, xy.shape) * r[:, None]
    from scipy.spatial import cKDTree

    pairs = np.array(sorted(cKDTree(out).query_pairs(2 * r.max())))
    gap = np.hypot(*(out[pairs[:, 0]] - out[pairs[:, 1]]).T) - r[pairs].sum(1)
    close = pairs[np.abs(gap) < 0.02 * r[pairs].min(1)]
    for i, j in close[rng.choice(len(close), size=min(10, len(close)), replace=False)]:
        d = out[j] - out[i]
        dist = np.hypot(*d)
        target = r[i] + r[j] - 0.05 * min(r[i], r[j])
        out[j] = out[i] + d / dist * target
    return out


def test_reference_overlaps_exert_no_force(app, truth):
    xy, r = truth
    photo = digitised(xy, r, 1)
    law = paper_law(16.0)
    state, _ = build_specimen(photo, r, app, surcharge_Pa=49e3)
    state = reference_overlaps(state, law)
    assert state.contacts.n > 0
    assert (state.contacts.delta0 / r[state.contacts.i]).max() > 0.04  # the 5 % overlaps are there
    sim = Simulation(state, law, gravity=(0.0, 0.0))
    sim.run(n_steps=2000)
    assert np.all(sim.velocities() == 0.0) and np.all(sim.angular_velocities() == 0.0)
    assert np.array_equal(sim.positions(), state.discs.xy)
    assert np.all(sim.body_forces() == 0.0)
    assert np.all(sim.contact_forces().fn == 0.0)
    # the overlaps are still there, carried as reference overlaps, not relaxed away
    after = sim.state.contacts
    assert after.n == state.contacts.n
    assert np.array_equal(np.sort(after.delta0), np.sort(state.contacts.delta0))


def test_settling_a_digitised_photo_does_not_explode(app, truth):
    xy, r = truth
    photo = digitised(xy, r, 2)
    res = settle(photo, r, app, paper_law(16.0), max_time_s=0.5)
    rep = res.report
    assert rep["converged"]
    assert rep["initial_overlaps"]["max_radii"] > 0.04
    assert rep["max_speed_m_per_s"] < SPEED_BOUND
    # the rods move slightly. How much is chaotic: over the digitisation seeds 1-6 the mean
    # movement was 0.034-0.049 radii with the pair loop of 22 Dec 2026 and 0.034-0.054 with the
    # same forces rounded another way (1/d computed beside the square root); without reference
    # overlaps settling fails outright (the plate is thrown off at 1.1 m/s)
    assert rep["movement"]["mean_radii"] < 0.08
    # every reference overlap left is no deeper than the digitisation made it
    assert rep["remaining_overlaps"]["max_m"] <= rep["initial_overlaps"]["max_m"] + 1e-12
    assert 0.78 < rep["packing_fraction"] < 0.9
    assert 3.0 < rep["coordination_mechanical"] < 4.5


def test_rods_outside_the_box_are_brought_inside(app, truth):
    xy, r = truth
    photo = xy.copy()
    k = int(np.argmin(photo[:, 0]))
    photo[k, 0] = 0.4 * r[k]  # overlaps the left wall by 60 % of its radius
    state, info = build_specimen(photo, r, app, surcharge_Pa=49e3)
    assert list(info["moved_inside"]) == [k]
    assert state.discs.xy[k, 0] == pytest.approx(r[k])


def test_resting_plate_line_touches_the_supporting_rods():
    app = Apparatus(width=0.1, lower_depth=0.02, upper_height=0.05)
    xy = np.array([[0.02, 0.030], [0.08, 0.028], [0.05, 0.010]])
    r = np.array([0.0045, 0.0045, 0.0025])
    a, b = app.resting_plate_line(xy, r)
    x = xy[:, 0] - 0.05
    clearance = (a + b * x - xy[:, 1]) / math.sqrt(1 + b * b) - r
    # the plate rests on the two rods that span its centre, clear of the third
    assert clearance[0] == pytest.approx(0.0, abs=1e-10)
    assert clearance[1] == pytest.approx(0.0, abs=1e-10)
    assert clearance[2] > 0.005
    assert b == pytest.approx(-0.002 / 0.06, rel=1e-3)


def test_corrected_ratio_and_dilatancy_rate():
    tan = math.tan(math.radians(16.0))
    a = np.array([0.5, 0.5])
    got = corrected_ratio(a, np.array([0.1, -0.1]), 16.0)
    assert got[0] == pytest.approx(0.5 / (1 + 0.5 * tan))
    assert got[1] == pytest.approx(0.5 / (1 - 0.5 * tan))
    x = np.linspace(0, 0.01, 201)
    assert np.allclose(dilatancy_rate(x, 0.2 * x - 3e-4), 0.2)
    y = np.where(x < 0.005, -0.1 * x, -5e-4 + 0.3 * (x - 0.005))
    rate = dilatancy_rate(x, y)
    assert rate[20] == pytest.approx(-0.1) and rate[-20] == pytest.approx(0.3)


def test_box_ramp_is_smooth_and_invertible():
    rate, ramp = 0.01, 2e-4
    t_r = 2 * ramp / rate
    assert box_displacement(t_r, rate, ramp) == pytest.approx(ramp)
    ts = np.linspace(0, 2 * t_r, 2001)
    v = np.gradient(box_displacement(ts, rate, ramp), ts)
    assert v[0] == pytest.approx(0.0, abs=rate * 1e-2) and v[-1] == pytest.approx(rate)
    assert np.all(np.diff(v) > -1e-9)  # never decelerates
    for x in (1e-5, 1e-4, ramp, 3e-3):
        assert box_displacement(_time_at(x, rate, ramp), rate, ramp) == pytest.approx(x, rel=1e-9)


@pytest.fixture(scope="module")
def sheared(app, truth, tmp_path_factory):
    """The same photo arrangement settled and sheared at 16 and 8 degrees."""
    xy, r = truth
    out = {}
    for phi in (16.0, 8.0):
        law = paper_law(phi)
        state = settle(xy, r, app, law, max_time_s=0.5).state
        folder = tmp_path_factory.mktemp(f"shear{phi:g}")
        test = ShearTest(state, app, law, folder, rate=0.02, x_max=0.004, record_every=5e-5,
                         snapshots_at=[0.002], phi_uw_deg=16.0, checkpoint_every=20)
        out[phi] = (test.run(), folder)
    return out


def test_shear_peak_dilatancy_and_energy(sheared):
    res, _ = sheared[16.0]
    rec, s = res.record, res.summary
    x, a, y = rec["x_m"], rec["ratio_apparent"], rec["y_m"]
    k = int(np.argmax(a))
    assert 0 < x[k] < x[-1]                        # a peak inside the test
    assert a[k] > 1.3 * a[x > 2e-4][0]             # it rises to it
    assert a[-1] < a[k]                            # and falls after it
    kmin = int(np.argmin(y))
    assert y[kmin] < 0 and x[kmin] < x[-1]         # contraction first
    assert y[-1] - y[kmin] > 1e-5                  # then dilation (> 10 um)
    assert s["max_energy_error"] <= 0.01
    assert res.summary["quasi_static"]
    lower = sheared[8.0][0].summary
    assert lower["peak_ratio_apparent"] < s["peak_ratio_apparent"]


def test_snapshots_reproduce_the_record(sheared):
    res, folder = sheared[16.0]
    rec = read_timeseries(folder / "timeseries.csv")
    state = res.state
    upper = state.body_index("upper_box")
    for name in ("B", "C", "x020"):
        with np.load(folder / "snapshots" / f"{name}.npz", allow_pickle=False) as snap:
            k = int(snap["record_index"])
            kind, i, j, force = snap["contact_kind"], snap["contact_i"], snap["contact_j"], snap["contact_force"]
            xy = snap["xy_m"]
            dd = kind == 0
            yi, yj = xy[i, 1] - 0.025, xy[j, 1] - 0.025
            across = dd & (yi * yj < 0)
            f_up = force[across] * np.where(yi[across] > 0, 1.0, -1.0)[:, None]
            assert f_up[:, 0].sum() / f_up[:, 1].sum() == pytest.approx(rec["ratio_true_instant"][k], rel=1e-6)
            on_upper = (kind != 0) & (j == upper)
            assert -force[on_upper, 0].sum() == pytest.approx(rec["force_upper_instant_N_per_m"][k], rel=1e-6)
            assert float(snap["x_m"]) == pytest.approx(rec["x_m"][k], rel=1e-9)


def test_the_shear_test_in_paraview_files(sheared, tmp_path):
    """`write_vtk` turns the snapshots into a ParaView time series; what it holds is checked
    against the record (forces on the upper half, displacement and speed of the lower one)."""
    import shutil
    import xml.etree.ElementTree as ET

    import meshio

    res, src = sheared[16.0]
    folder = tmp_path / "shear"
    shutil.copytree(src, folder)
    (folder / "vtk").mkdir()
    (folder / "vtk" / "stale_particles_000009.vtu").write_text("")  # of an earlier series: replaced
    pvd = write_vtk(folder)
    rec = read_timeseries(folder / "timeseries.csv")
    index = np.genfromtxt(folder / "vtk" / "index.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    labels = [str(x) for x in index["snapshots"]]
    assert labels[0] == "A" and labels[-1] == "C" and "x020" in " ".join(labels) and "B" in " ".join(labels)
    sets = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    times = [float(d.get("timestep")) for d in sets]
    assert times == sorted(times) and len(set(times)) == len(times) == len(labels)
    np.testing.assert_allclose(times, index["t_s"])
    assert sorted(p.name for p in (folder / "vtk").glob("*_000009.vtu")) == []
    assert not (folder / "vtk.partial").exists() and not (folder / "vtk.old").exists()

    state = res.state
    upper, lower = state.body_index("upper_box"), state.body_index("lower_box")
    x0_lower = None
    for n, (t, x) in enumerate(zip(index["t_s"], index["x_m"])):
        k = int(np.argmin(np.abs(rec["t_s"] - t)))
        assert rec["t_s"][k] == pytest.approx(t, rel=1e-7, abs=1e-15)   # the record keeps 8 digits
        part = meshio.read(folder / "vtk" / f"shear_particles_{n:06d}.vtu")
        assert len(part.points) == state.discs.n
        np.testing.assert_array_equal(part.point_data["radius"], state.discs.r)
        con = meshio.read(folder / "vtk" / f"shear_contacts_{n:06d}.vtu")
        kind, fx = con.cell_data["kind"][0], con.cell_data["force"][0][:, 0]
        ends = con.points[con.cells[0].data]   # (C, 2 ends, 3)
        bodies = meshio.read(folder / "vtk" / f"shear_bodies_{n:06d}.vtu")
        # the force the rods exert on the upper half: minus the force on the rods at its contacts
        on_upper = (kind != 0) & (con.cell_data["j"][0] == upper)
        np.testing.assert_allclose(ends[:, 0, :2], part.points[con.cell_data["i"][0], :2])
        assert -fx[on_upper].sum() == pytest.approx(rec["force_upper_instant_N_per_m"][k], rel=1e-6)
        # meshio merges the blocks of bodies with as many vertices: find the lower half by its cell data
        lower_pts = np.concatenate([bodies.points[blk.data[ids == lower].ravel(), :2]
                                    for blk, ids in zip(bodies.cells, bodies.cell_data["body"])])
        if x0_lower is None:
            x0_lower = lower_pts[:, 0].min()
        assert lower_pts[:, 0].min() - x0_lower == pytest.approx(rec["x_m"][k], rel=1e-6, abs=1e-12)
        v_lower = np.concatenate([v[ids == lower] for v, ids in zip(bodies.cell_data["velocity"],
                                                                     bodies.cell_data["body"])])[0]
        if x > 1e-3:  # past the ramp: the drive's speed
            assert v_lower[0] == pytest.approx(0.02, rel=1e-6)


def test_interrupted_run_resumes_bit_for_bit(app, truth, tmp_path):
    xy, r = truth
    law = paper_law(16.0)
    state = settle(xy, r, app, law, max_time_s=0.5).state
    kw = dict(rate=0.02, x_max=0.001, record_every=5e-5, snapshots_at=[], checkpoint_every=4)
    ShearTest(state, app, law, tmp_path / "a", **kw).run()

    seen = []

    def interrupt(x, x_max):
        seen.append(x)
        if x > 0.0005:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ShearTest(state, app, law, tmp_path / "b", **kw).run(progress=interrupt)
    assert (tmp_path / "b" / "checkpoint.npz").exists()
    assert not (tmp_path / "b" / "timeseries.csv").exists()
    resumed = []
    ShearTest(state, app, law, tmp_path / "b", **kw).run(resume=True, progress=lambda x, xm: resumed.append(x))
    # progress starts where each run starts (the bars' rates count from there): at 0, and at
    # the last checkpoint (record 8 of every 4; the interruption came at record 11)
    assert seen[0] == 0.0 and resumed[0] == pytest.approx(8 * 5e-5, rel=0.02) and resumed[0] == seen[8]
    a = (tmp_path / "a" / "timeseries.csv").read_bytes()
    b = (tmp_path / "b" / "timeseries.csv").read_bytes()
    assert a == b
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run["completed"] is True
    for key in ("versions", "git_revision", "dt_s", "dt_choice", "config", "wall_time_s"):
        assert key in run


def test_a_longer_test_goes_on_from_a_finished_one_bit_for_bit(app, truth, tmp_path, caplog):
    """A test to 0.8 mm, then the same test to 1.2 mm in its folder: it goes on from record 16
    and gives the files of the 1.2 mm test run from the start, byte for byte, with a snapshot
    requested inside the first test (0.4 mm, one of its snapshots) and one after it."""
    xy, r = truth
    law = paper_law(16.0)
    state = settle(xy, r, app, law, max_time_s=0.5).state
    kw = dict(rate=0.02, record_every=5e-5, checkpoint_every=4)
    fresh = ShearTest(state, app, law, tmp_path / "fresh", x_max=0.0012, snapshots_at=[0.0004, 0.001], **kw).run()
    ShearTest(state, app, law, tmp_path / "ext", x_max=0.0008, snapshots_at=[0.0004], **kw).run()
    assert (tmp_path / "ext" / "extend.npz").is_file()
    write_vtk(tmp_path / "ext")  # of the 0.8 mm test: gone with it
    seen = []
    with caplog.at_level(logging.INFO, logger="dem.shear"):
        ShearTest(state, app, law, tmp_path / "ext", x_max=0.0012, snapshots_at=[0.0004, 0.001], **kw).run(
            resume=True, progress=lambda x, xm: seen.append(x))
    assert "going on from the finished test at record 16" in caplog.text
    assert seen[0] == pytest.approx(0.0008, rel=0.02) and len(seen) == 1 + 8   # records 17..24 only
    for name in ["timeseries.csv", "final_state.npz"] + [f"snapshots/{n}.npz" for n in fresh.snapshots]:
        assert (tmp_path / "ext" / name).read_bytes() == (tmp_path / "fresh" / name).read_bytes(), name
    assert not (tmp_path / "ext" / "frames").exists() and not (tmp_path / "ext" / "vtk").exists()

    # settings other than x_max, or a snapshot the first test did not take: from the start
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="dem.shear"):
        ShearTest(state, app, law, tmp_path / "ext", x_max=0.0016, snapshots_at=[0.0002], **kw).run(resume=True)
    assert "lacks the snapshot of record 4; the test starts from the beginning" in caplog.text
    # that fresh test leaves no snapshot of the one before (x004): write_vtk would show it
    assert sorted(p.stem for p in (tmp_path / "ext" / "snapshots").glob("*.npz")) == ["A", "B", "C", "x002"]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="dem.shear"):
        ShearTest(state, app, paper_law(8.0), tmp_path / "ext", x_max=0.002, snapshots_at=[], **kw).run(resume=True)
    assert "is of a test with other settings; the test starts from the beginning" in caplog.text
    # a test that does not end on a checkpoint keeps no state to go on from
    ShearTest(state, app, law, tmp_path / "odd", x_max=0.0007, snapshots_at=[], **kw).run()
    assert not (tmp_path / "odd" / "extend.npz").exists()
    # only the very snapshot files the finished test wrote are taken for its frames
    ShearTest(state, app, law, tmp_path / "swap", x_max=0.0008, snapshots_at=[0.0004], **kw).run()
    snaps = tmp_path / "swap" / "snapshots"
    (snaps / "x004.npz").write_bytes((snaps / "A.npz").read_bytes())
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="dem.shear"):
        ShearTest(state, app, law, tmp_path / "swap", x_max=0.0012, snapshots_at=[0.0004], **kw).run(resume=True)
    assert "lacks the snapshot of record 8; the test starts from the beginning" in caplog.text
    assert (snaps / "x004.npz").read_bytes() == (tmp_path / "fresh" / "snapshots" / "x004.npz").read_bytes()


def test_interrupted_settling_resumes_bit_for_bit(app, truth, tmp_path, caplog):
    """Checkpoints every ~12 checks; an interrupted run resumed from its checkpoint ends in the
    very state of an uninterrupted one (which also restarts from each checkpoint)."""
    xy, r = truth
    photo = digitised(xy, r, 3)
    law = paper_law(16.0)
    every = 12 * len(r) * 3000.0  # particle-steps: ~12 equilibrium checks of ~3000 steps
    ck = tmp_path / "a" / "checkpoint.npz"
    ck.parent.mkdir()
    ref = settle(photo, r, app, law, max_time_s=0.5, checkpoint=ck, checkpoint_particle_steps=every)
    assert not ck.exists()  # removed at the end
    calls = []

    def interrupt(fraction):
        calls.append(fraction)
        if len(calls) == 30:
            raise KeyboardInterrupt

    ck_b = tmp_path / "b" / "checkpoint.npz"
    ck_b.parent.mkdir()
    with pytest.raises(KeyboardInterrupt):
        settle(photo, r, app, law, max_time_s=0.5, checkpoint=ck_b, checkpoint_particle_steps=every,
               progress=interrupt)
    assert ck_b.exists()
    ck_c = tmp_path / "c" / "checkpoint.npz"  # the same checkpoint, for other inputs below
    ck_c.parent.mkdir()
    shutil.copyfile(ck_b, ck_c)
    resumed = []
    with caplog.at_level("INFO", logger="dem.settle"):
        res = settle(photo, r, app, law, max_time_s=0.5, checkpoint=ck_b, checkpoint_particle_steps=every,
                     resume=True, progress=resumed.append)
    assert any("settling resumes" in m for m in caplog.messages)  # it did not start afresh
    # progress starts where each run starts: 0, then the checkpoint's time, which the first
    # run had passed (one of its reports)
    assert calls[0] == 0.0 and 0.0 < resumed[0] < calls[-1] and resumed[0] in calls
    assert res.report["steps"] == ref.report["steps"] and ref.report["converged"]
    for name in ("xy", "v", "omega", "theta"):
        np.testing.assert_array_equal(getattr(res.state.discs, name), getattr(ref.state.discs, name))
    np.testing.assert_array_equal(res.state.contacts.delta0, ref.state.contacts.delta0)
    assert res.report["history"] == ref.report["history"]
    # a sound checkpoint of other inputs is passed over: that run starts from t = 0
    caplog.clear()
    started = []
    with caplog.at_level("INFO", logger="dem"):
        settle(photo * 1.0001, r, app, law, max_time_s=0.5, checkpoint=ck_c, checkpoint_particle_steps=every,
               resume=True, progress=started.append)
    assert "it belongs to other inputs" in caplog.text
    assert not any("settling resumes" in m for m in caplog.messages)
    assert started[0] == 0.0 and not ck_c.exists()


def test_blow_up_stops_and_saves_the_state(app, truth, tmp_path):
    xy, r = truth
    law = paper_law(16.0)
    state = settle(xy, r, app, law, max_time_s=0.5).state
    state.discs.v[3] = (2.0e3, 0.0)  # a rod shot sideways at 0.13 r_min per step
    with pytest.raises(BlowUpError, match="state saved"):
        ShearTest(state, app, law, tmp_path, rate=0.02, x_max=0.001, record_every=5e-5).run()
    assert (tmp_path / "blowup_state.npz").exists()


def test_a_plate_thrown_off_is_a_blow_up(app, truth, tmp_path):
    """A free body as fast as a blown-up disc (here the plate, shot upwards at 0.07 r_min per
    step) stops the run like one; it had flown off and the test had gone on without it."""
    xy, r = truth
    law = paper_law(16.0)
    state = settle(xy, r, app, law, max_time_s=0.5).state
    state.bodies[state.body_index("plate")].velocity = np.array([0.0, 1.0e3])
    with pytest.raises(BlowUpError, match="the plate moves at 1e\\+03 m/s") as err:
        ShearTest(state, app, law, tmp_path, rate=0.02, x_max=0.001, record_every=5e-5).run()
    assert "thrown off the rods or fell through them" in str(err.value)
    assert (tmp_path / "blowup_state.npz").exists()


def test_settling_stops_when_the_plate_leaves_the_specimen(app, truth, monkeypatch):
    """A plate thrown off the rods at the start (as rods pushed through each other threw it,
    from the table of a photo turned by 1.5 deg, which ran 19 minutes to its time limit):
    settling stops within a few checks and says so."""
    import dem.settle as ds
    from dem.settle import SettleError

    xy, r = truth
    built = ds.build_specimen

    def thrown(*args, **kw):
        state, info = built(*args, **kw)
        state.bodies[state.body_index("plate")].velocity = np.array([0.0, 20.0])
        return state, info

    monkeypatch.setattr(ds, "build_specimen", thrown)
    with pytest.raises(SettleError, match="the plate left the specimen at t = ") as err:
        settle(xy, r, app, paper_law(16.0), max_time_s=0.05)
    assert "rose by" in str(err.value) and "\n" not in str(err.value)
    assert err.value.report["time_s"] < 0.005 and err.value.state is not None


def test_a_portrait_photo_is_warned_about_and_its_collapse_stopped(tmp_path, capsys, caplog):
    """The sample photo turned to portrait gives a specimen 9 cm wide and 19.6 cm high: settling
    warns that it does not fill the 20 cm box, and stops when the column collapses (the plate
    falls by a quarter of its height) instead of running to its time limit."""
    import cv2

    from pipeline.model_stages import span_warning

    case = Path(__file__).resolve().parents[1] / "sample_images" / "case1"
    photo = tmp_path / "portrait.png"
    cv2.imwrite(str(photo), cv2.rotate(cv2.imread(str(case / "before.jpg")), cv2.ROTATE_90_CLOCKWISE))
    particles = tmp_path / "particles.csv"
    assert main(["detect", str(photo), "-o", str(particles), "--meta", str(case / "case.toml")]) == 0
    capsys.readouterr()
    with caplog.at_level(logging.WARNING, logger="pipeline.model_stages"):
        code = main(["settle", str(particles), "-o", str(tmp_path / "settle"), "--meta", str(case / "case.toml"),
                     "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert any("the rods span only 9.34 cm of the box's 20 cm width (47%)" in r.getMessage() for r in caplog.records)
    assert "rodshear settle: error: the plate left the specimen at t = " in err and "fell by" in err
    assert "do not fill the box's width" in err
    assert span_warning({"x_m": np.array([0.01, 0.19]), "r_m": np.array([0.005, 0.005])}, 0.2) is None


# ------------------------------------------------------------------ command line
def _table(path, xy, r, cls=None):
    cls = np.zeros(len(r), int) if cls is None else cls
    with open(path, "w") as fh:
        fh.write("id,x_m,y_m,r_m,size_class,marker_deg\n")
        for k, ((x, y), rr, c) in enumerate(zip(xy, r, cls)):
            fh.write(f"{k},{x},{y},{rr},{c},\n")


@pytest.mark.parametrize(
    "setup, args, fragment",
    [
        ("empty", [], "empty"),
        ("text", [], "non-numeric"),
        # a spreadsheet in a locale with decimal commas; a row with extra cells (genfromtxt
        # alone printed a line for each of the 560 rows)
        ("semicolons", [], "is separated by semicolons"),
        ("ragged", [], "Line #3 (got 8 columns instead of 6); expected the output of `rodshear detect`"),
        ("huge", [], "cannot fit"),
        ("ok", ["--set", "material.phi_mu=8"], "did you mean 'material.phi_mu_deg'"),
        ("ok", ["--set", "test.surcharge_Pa=-5"], "out of range"),
        ("ok", ["--set", "test.dt_s=1e-6"], "stable"),
        ("ok", ["--set", "material.preset=derived", "--set", "test.surcharge_Pa=0"],
         'material.preset = "derived": the derived preset takes its representative line load from the surcharge'),
    ],
)
def test_settle_bad_input(tmp_path, capsys, setup, args, fragment):
    csv = tmp_path / "particles.csv"
    if setup == "empty":
        csv.write_text("id,x_m,y_m,r_m,size_class,marker_deg\n")
    elif setup == "text":
        csv.write_text("id,x_m,y_m,r_m,size_class,marker_deg\n0,abc,0.01,0.0025,0,\n1,0.02,0.01,0.0025,0,\n")
    elif setup == "semicolons":
        csv.write_text("id;x_m;y_m;r_m;size_class;marker_deg\n" + "".join(f"{k};0,0{k + 1};0,01;0,0025;0;\n"
                                                                         for k in range(600)))
    elif setup == "ragged":
        rows = "".join(f"{k},0.0{k + 1},0.01,0.0025,0,{',1,2' if k else ''}\n" for k in range(600))
        csv.write_text("id,x_m,y_m,r_m,size_class,marker_deg\n" + rows)
    elif setup == "huge":
        rng = np.random.default_rng(0)
        _table(csv, rng.uniform(0.01, 0.19, (3000, 2)), np.full(3000, 0.0025))
    else:
        _table(csv, [[0.05, 0.01], [0.1, 0.01]], [0.0025, 0.0025])
    out = tmp_path / "settled"
    code = main(["settle", str(csv), "-o", str(out), "--quiet", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert fragment in err
    assert len(err.strip().splitlines()) == 1
    assert not (out / "state.npz").exists()


def test_the_recorded_revision_says_when_the_source_was_modified(tmp_path):
    """Run records carry the git revision; a run of changed code says so."""
    import subprocess

    from dem.shear import git_revision

    def git(*a):
        subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "dem").mkdir()
    (tmp_path / "dem" / "x.py").write_text("a = 1\n")
    (tmp_path / "notes.txt").write_text("n\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-q", "-m", "c")
    rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    assert git_revision(tmp_path) == rev
    (tmp_path / "notes.txt").write_text("m\n")  # not source
    (tmp_path / "dem" / "new.py").write_text("b = 2\n")  # untracked
    assert git_revision(tmp_path) == rev
    (tmp_path / "dem" / "x.py").write_text("a = 2\n")
    assert git_revision(tmp_path) == rev + "+modified"
    assert git_revision(tmp_path / "nowhere") is None
