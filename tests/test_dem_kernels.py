"""The compiled force kernel against the plain NumPy reference (tests/naive.py)."""

from __future__ import annotations

import numpy as np
import pytest

import dem._kernels as K
from dem.engine import Simulation
from dem.model import Body, ContactLaw, ContactParams, Contacts, Discs, State

from naive import forces as naive_forces

LAW = ContactLaw(
    disc_disc=ContactParams(9.0e9, 3.0e8, 7.9e4, 1.4e4, 0.29),
    disc_box=ContactParams(5.0e9, 2.0e8, 5.0e4, 1.0e4, 0.18),
    disc_plate=ContactParams(7.0e9, 1.0e8, 3.0e4, 2.0e4, 0.40),
)


def _config(seed, n=120):
    """Random overlapping discs around a rotating closed quad (box law) and an open U (plate law)."""
    rng = np.random.default_rng(seed)
    r = rng.choice([0.0025, 0.0045], n)
    xy = rng.uniform(0.0, 0.06, (n, 2))
    # pull some pairs into overlap: put every third disc next to the previous one
    for k in range(1, n, 3):
        ang = rng.uniform(0, 2 * np.pi)
        dist = (r[k] + r[k - 1]) * (1 - rng.uniform(0, 2e-3))
        xy[k] = xy[k - 1] + dist * np.array([np.cos(ang), np.sin(ang)])
    v = rng.normal(0, 0.05, (n, 2))
    v[::7] *= 20.0  # some fast separations: damping larger than the spring, limit_damping clips
    om = rng.normal(0, 20.0, n)
    discs = Discs.from_radii(xy, r, 2700.0, v=v, omega=om)
    quad = Body.from_world([[0.02, 0.02], [0.04, 0.021], [0.041, 0.04], [0.019, 0.039]], closed=True,
                           motion="prescribed", velocity=(0.03, -0.02), omega=1.5, contact_type=1, name="quad")
    u = Body.from_world([[0.0, 0.06], [0.0, 0.0], [0.06, 0.0], [0.06, 0.06]], closed=False, motion="fixed",
                        contact_type=2, name="u")
    # discs touching the U's walls and the quad's corners
    return State(discs, bodies=[quad, u])


def _setup(seed, law=LAW):
    st = _config(seed)
    sim = Simulation(st, law, gravity=(0.0, 0.0), dt=1e-8, skin=0.002)
    rng = np.random.default_rng(seed + 100)
    P = sim.nj.shape[0]
    W = sim.WI.shape[0]
    # random stored history: tangential springs from stuck to well beyond the Coulomb limit
    sim.H[:, 0] = rng.normal(0, 1e-6, P) * rng.choice([0.0, 1.0, 100.0], P)
    sim.H[:, 1] = rng.choice([0.0, 0.0, 1.0], P) * rng.uniform(0, 2e-5, P)
    sim.WH[:, 0] = rng.normal(0, 1e-6, W) * rng.choice([0.0, 1.0, 100.0], W)
    sim.WH[:, 1] = rng.choice([0.0, 0.0, 1.0], W) * rng.uniform(0, 2e-5, W)
    sim.WH[:, 2] = 1.0
    return sim


def _run_both(sim, law, rotate_history=0.0, seed=0):
    dt = 1e-7
    PS = sim.PS.copy()
    FA = np.zeros_like(sim.FA)
    H = sim.H.copy()
    WH = sim.WH.copy()
    BF = np.zeros((1, len(sim.BP), K.NBF))
    ACC = np.zeros((1, K.NACC))
    flags = law.flags()
    K.force_pass(dt, PS, FA, sim.nstart, sim.nj, H, sim.ws, sim.WI, WH, sim.BP, sim.BV, sim.BI, sim.VW, BF,
                 law.table(), flags, ACC)
    # reference on the same candidates
    n = PS.shape[0]
    rows = np.repeat(np.arange(n), np.diff(sim.nstart))
    pairs = np.stack([rows, sim.nj.astype(np.int64)], axis=1)
    t_old = None
    if rotate_history:
        rng = np.random.default_rng(seed)
        d = sim.PS[pairs[:, 0], :2] - sim.PS[pairs[:, 1], :2]
        ang = np.arctan2(d[:, 1], d[:, 0]) + rng.uniform(-rotate_history, rotate_history, len(pairs))
        t_old = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
    bodies = []
    for b in range(len(sim.BP)):
        v0, m = sim.BI[b, 3], sim.BI[b, 4]
        bodies.append(dict(verts=sim.VW[v0:v0 + m, 0:2], closed=bool(sim.BI[b, 2]), pos=sim.BP[b, :2],
                           vel=sim.BV[b, :2], omega=sim.BV[b, 2], ctype=int(sim.BI[b, 1])))
    wall_hist = {}
    for i in range(n):
        for q in range(sim.ws[i], sim.ws[i + 1]):
            wall_hist[(i, int(sim.WI[q, 1]), int(sim.WI[q, 0]), int(sim.WI[q, 2]))] = (sim.WH[q, 0], sim.WH[q, 1])
    F, BFn, s_new, d0_new, wall_new = naive_forces(
        sim.PS[:, :2], sim.PS[:, 2:4], sim.PS[:, 4], sim.PS[:, 5], pairs, sim.H[:, 0], sim.H[:, 1], bodies,
        wall_hist, law.table(), flags, dt, t_old_pairs=t_old)
    return dict(FA=FA, H=H, WH=WH, BF=BF, F=F, BFn=BFn, s_new=s_new, d0_new=d0_new, wall_new=wall_new, sim=sim)


def _compare(res):
    sim = res["sim"]
    scale = np.abs(res["F"][:, :2]).max()
    assert scale > 1e3  # the configuration really has contacts
    np.testing.assert_allclose(res["FA"][:, :2], res["F"][:, :2], rtol=0, atol=1e-9 * scale)
    tscale = np.abs(res["F"][:, 2]).max()
    np.testing.assert_allclose(res["FA"][:, 2], res["F"][:, 2], rtol=0, atol=1e-9 * tscale)
    np.testing.assert_allclose(res["BF"][0, :, :3], res["BFn"], rtol=0, atol=1e-9 * scale)
    touching = res["s_new"] != 0
    np.testing.assert_allclose(res["H"][touching, 0], res["s_new"][touching], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(res["H"][:, 1], res["d0_new"], rtol=0, atol=1e-18)
    n_wall = 0
    for i in range(sim.PS.shape[0]):
        for q in range(sim.ws[i], sim.ws[i + 1]):
            key = (i, int(sim.WI[q, 1]), int(sim.WI[q, 0]), int(sim.WI[q, 2]))
            if key in res["wall_new"]:
                s_ref, d0_ref = res["wall_new"][key]
                assert res["WH"][q, 0] == pytest.approx(s_ref, rel=1e-9, abs=1e-18)
                assert res["WH"][q, 1] == pytest.approx(d0_ref, rel=1e-12, abs=1e-18)
                n_wall += 1
            else:
                assert res["WH"][q, 0] == 0.0
    assert n_wall > 0  # wall contacts were exercised


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_kernel_matches_naive_default_law(seed):
    res = _run_both(_setup(seed), LAW)
    _compare(res)
    # the cases of interest occurred: sliding contacts (a stored spring beyond the Coulomb
    # limit cut back to it; in one step of 1e-7 s a spring of ~1e-4 m changes by ~1e-7 m
    # otherwise) and contacts that carry force beyond a reference overlap delta0
    s_old = res["sim"].H[:, 0]
    s_new = res["H"][:, 0]
    touching = s_new != 0.0
    assert np.sum(np.abs(res["H"][:, 0]) > 0) > 10
    assert np.sum(touching & (np.abs(s_new) < 0.5 * np.abs(s_old))) >= 3
    assert np.sum(touching & (res["H"][:, 1] > 0.0)) >= 3


def test_kernel_matches_naive_options():
    law = ContactLaw(LAW.disc_disc, LAW.disc_box, LAW.disc_plate, friction_normal="elastic",
                     sliding_dashpot="off", wall_torque_arm="contact")
    _compare(_run_both(_setup(4, law), law))


def test_scalar_history_equals_lammps_vector_rotation():
    # the reference projects a history vector given along a rotated tangent and rescales it;
    # the kernel's scalar along the current tangent must give the same forces
    res = _run_both(_setup(5), LAW, rotate_history=0.3, seed=5)
    _compare(res)


def test_the_disc_pass_reads_rows_masked_from_its_threshold_on():
    # from MASKED_ROWS_FROM discs on the disc pass reads rows as ROW_SLOTS pairs padded with
    # the zero pair (dem._kernels._discs). 20 copies side by side of one packing's lists (pair
    # indices shifted by copy): the pass over all of them (masked) and over each copy alone
    # (not) must give the same discs to the bit
    from dem.bench import dense_packing

    sim = Simulation(dense_packing(800, rng=4), LAW, gravity=(0.0, -9.81))
    sim.run(n_steps=5)
    rows = np.diff(sim.nstart)
    assert rows.min() == 0 and rows.max() > K.ROW_SLOTS  # empty rows and rows past the slots
    assert sim.F.shape[1] == sim.nj.shape[0] + 1 and not sim.F[:, -1].any()
    K._force_passes(0, sim.PS.shape[0], 0, sim.dt, sim.PS, sim.FA, sim.ws, sim.wd, sim.WI, sim.WH, sim.BP, sim.BV,
                    sim.BI, sim.VW, sim.BF, sim.LAW, sim.FLG, sim.ACC, sim.nstart, sim.nj, sim.HT, sim.ni, sim.F)
    assert np.abs(sim.F[:2]).max() > 0.0 and np.abs(sim.FA[sim.wd, :2]).max() > 0.0  # pair and wall forces
    n, P, c = sim.PS.shape[0], sim.nj.shape[0], 20
    assert c * n >= K.MASKED_ROWS_FROM > n
    PS = np.tile(sim.PS, (c, 1))
    FA = np.tile(sim.FA, (c, 1))
    F = np.zeros((K.NF, c * P + 1))
    F[:, :-1] = np.tile(sim.F[:, :P], c)
    nstart = np.concatenate([sim.nstart[:-1] + k * P for k in range(c)] + [[c * P]])
    cstart = np.concatenate([sim.cstart[:-1] + k * P for k in range(c)] + [[c * P]])
    cp = np.concatenate([sim.cp + k * P for k in range(c)])
    wd = np.concatenate([sim.wd + k * n for k in range(c)])
    invI, XR = np.tile(sim.invI, c), np.tile(sim.XR, (c, 1))
    whole, ACC = PS.copy(), np.zeros((1, K.NACC))
    K._disc_pass(0, c * n, 0, sim.dt, 0.0, -9.81, whole, FA, invI, XR, nstart, cstart, cp, F, wd, ACC)
    parts = PS.copy()
    for k in range(c):
        K._disc_pass(k * n, (k + 1) * n, 0, sim.dt, 0.0, -9.81, parts, FA, invI, XR, nstart, cstart, cp, F, wd,
                     np.zeros((1, K.NACC)))
    assert not np.array_equal(whole, PS)
    assert np.array_equal(whole, parts)


def test_the_step_kernels_keep_no_reference_counts():
    # every call of a kernel with counts pays two atomic operations per array argument
    # (dem._kernels.BORROWED); the loops that allocate (run_serial: its views) keep them
    if not K.BORROWED:
        pytest.skip("this numba version has no _nrt option")
    for f in (K._walls, K._pairs, K._discs, K._bodies_step, K.update_world_vertices):
        assert f.targetoptions.get("_nrt") is False, f.__name__
    assert "_nrt" not in K.run_serial.targetoptions


def test_zero_overlap_and_delta0_exerts_no_force():
    d = Discs.from_radii([[0.0, 0.0], [0.01, 0.0], [0.0, 0.0098]], [0.005, 0.005, 0.005], 2700.0,
                         v=[[0.0, 0.0], [-0.1, 0.0], [0.0, 0.0]])
    c = Contacts.disc_pairs([0], [2], delta0=[0.01 - np.hypot(0.0, 0.0098)])
    sim = Simulation(State(d, contacts=c), LAW, gravity=(0.0, 0.0), dt=1e-8)
    FA = np.zeros_like(sim.FA)
    BF = np.zeros((1, 0, K.NBF))
    K.force_pass(1e-8, sim.PS.copy(), FA, sim.nstart, sim.nj, sim.H.copy(), sim.ws, sim.WI, sim.WH.copy(), sim.BP,
                 sim.BV, sim.BI, sim.VW, BF, LAW.table(), LAW.flags(), np.zeros((1, K.NACC)))
    # exactly touching pair (0, 1) and the delta0 pair (0, 2) are force-free: without delta0
    # the 0.2 mm overlap would push with kn * delta = 1.8e6 N/m; rounding leaves < 1e-6 N/m
    assert np.abs(FA).max() < 1e-6


def test_history_survives_rebuild():
    sim = _setup(6)
    sim.run(n_steps=3)
    before = sim.state.contacts
    sim._rebuild()
    after = sim.state.contacts
    key = lambda c: sorted(zip(c.kind, c.i, c.j, c.feature, np.round(c.shear, 20), c.delta0))
    assert before.n > 20
    assert key(before) == key(after)


@pytest.mark.both_cores
@pytest.mark.skipif(__import__("numba").config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_two_threads_reproduce_the_serial_run():
    from dem.bench import dense_packing

    st = dense_packing(600, rng=3)
    out = []
    for threads in (1, 2):
        sim = Simulation(st, LAW, gravity=(0.0, -9.81), threads=threads)
        assert sim.threads == threads
        sim.run(n_steps=300)
        out.append((sim.positions(), sim.angular_velocities(), sim.body_forces(), sim.energy()))
    (p1, w1, b1, e1), (p2, w2, b2, e2) = out
    # every disc's force is summed in one fixed order whatever the threads (dem._kernels,
    # PAIR PASS): the discs move the same to the last bit; the body forces and energy sums
    # are added per thread, so they agree to round-off
    assert np.array_equal(p2, p1)
    assert np.array_equal(w2, w1)
    np.testing.assert_allclose(b2, b1, rtol=1e-9, atol=1e-9 * np.abs(b1).max())
    assert e2["viscous"] == pytest.approx(e1["viscous"], rel=1e-9)


@pytest.mark.both_cores
@pytest.mark.skipif(__import__("numba").config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_two_thread_runs_are_deterministic():
    # the ghost-force reduction has a fixed order: the same input and thread count must
    # give the same numbers to the last bit, however the threads were scheduled
    from dem.bench import dense_packing

    st = dense_packing(600, rng=4)
    out = []
    for _ in range(2):
        sim = Simulation(st, LAW, gravity=(0.0, -9.81), threads=2)
        assert sim.threads == 2
        sim.run(n_steps=200)
        e = sim.energy()
        out.append((sim.positions(), sim.velocities(), sim.angular_velocities(), sim.body_forces(),
                    e["viscous"], e["friction"]))
    for a, b in zip(*out):
        assert np.array_equal(a, b)
    assert out[0][4] > 0.0  # the dashpots worked: the run was not trivially at rest


@pytest.mark.both_cores
@pytest.mark.skipif(__import__("numba").config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_threads_that_cannot_meet_fall_back_to_one_thread(monkeypatch, caplog):
    # a pool that runs the two threads' iterations one after the other would deadlock the
    # per-step barrier: the rendezvous gives up, nothing is changed, the steps run serially
    import numba

    from dem import engine as E
    from dem.bench import dense_packing

    st = dense_packing(600, rng=5)
    serial = Simulation(st, LAW, gravity=(0.0, -9.81), threads=1).run(n_steps=150)
    sim = Simulation(st, LAW, gravity=(0.0, -9.81), threads=2)
    sim.rendezvous_spins = 1000
    set_threads = numba.set_num_threads
    monkeypatch.setattr(E.numba, "set_num_threads", lambda n: set_threads(1))
    try:
        with caplog.at_level("WARNING", logger="dem.engine"):
            sim.run(n_steps=150)
    finally:
        set_threads(numba.config.NUMBA_NUM_THREADS)
    assert "did not start together" in caplog.text
    # the same steps as the one-thread run (the cell order and lists are the same)
    np.testing.assert_array_equal(sim.positions(), serial.positions())
    assert sim.energy()["viscous"] == pytest.approx(serial.energy()["viscous"], rel=1e-12)


def test_each_point_outside_a_polygon_is_owned_by_one_feature_at_its_true_distance():
    """Wall geometry against brute force: outside a convex outline, exactly one edge or corner
    owns a touching disc, with delta = r - (distance to the outline) and n pointing from the
    closest point to the centre."""
    verts = np.array([[0.0, 0.0], [0.05, 0.004], [0.06, 0.04], [0.02, 0.055], [-0.01, 0.03]])  # CCW
    m = len(verts)
    BP = np.array([[0.003, -0.002, 0.4]])  # the pose moves and turns the outline
    BI = np.array([[0, 0, 1, 0, m, 0, 0, 0]], np.int64)
    VW = np.zeros((m, K.NVW))
    K.update_world_vertices(BP, BI, verts.copy(), VW)
    w = VW[:, :2]
    rng = np.random.default_rng(3)
    r = 0.0045
    pts = rng.uniform(w.min(0) - r, w.max(0) + r, (20000, 2))
    a, b = w, np.roll(w, -1, axis=0)
    e = b - a
    t = np.clip(np.einsum("pkd,kd->pk", pts[:, None, :] - a, e) / np.einsum("kd,kd->k", e, e), 0.0, 1.0)
    closest = a + t[..., None] * e
    dist = np.linalg.norm(pts[:, None, :] - closest, axis=2)
    k = dist.argmin(1)
    rel = pts[:, None, :] - a
    outside = (e[:, 0] * rel[..., 1] - e[:, 1] * rel[..., 0] < 0).any(1)
    near = outside & (dist.min(1) < r) & (dist.min(1) > 1e-6)
    assert near.sum() > 2000
    for p, kk in zip(pts[near], k[near]):
        owners = []
        for kind in (1, 2):
            for f in range(m):
                i0, i1, _, hp, hn = K.feature_vertices(kind, f, 0, m, 1)
                touching, delta, nx, ny, cx, cy = K.wall_geometry(kind, p[0], p[1], r, *VW[i0, :5], *VW[i1, :4], hp,
                                                                  hn)
                if touching:
                    owners.append((delta, nx, ny, cx, cy))
        assert len(owners) == 1
        delta, nx, ny, cx, cy = owners[0]
        c = a[kk] + np.clip(np.dot(p - a[kk], e[kk]) / np.dot(e[kk], e[kk]), 0.0, 1.0) * e[kk]
        d = np.linalg.norm(p - c)
        assert delta == pytest.approx(r - d, abs=1e-15)
        assert (cx, cy) == pytest.approx(tuple(c), abs=1e-15)
        assert (nx, ny) == pytest.approx(tuple((p - c) / d), abs=1e-9)
