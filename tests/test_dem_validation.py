"""The DEM engine against analytic physics: impact, rolling and sliding, corners, statics, delta0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem.engine import Simulation
from dem.errors import UnstableTimeStepError
from dem.model import Body, ContactLaw, ContactParams, Contacts, Discs, State

RHO = 2700.0
KN = 9.0e9
KS = 3.0e8
MU16 = math.tan(math.radians(16.0))


def _params(zeta, m_eff, mu=0.0, eta_s=1.4e4):
    return ContactParams(KN, KS, 2.0 * zeta * math.sqrt(KN * m_eff), eta_s, mu)


def _impact(kind, zeta, dt=5e-9):
    """Head-on impact: returns (restitution, contact time, omega, zeta)."""
    r = 0.0045
    m = RHO * math.pi * r * r
    v0 = 0.2
    if kind == "pair":
        m_eff = m / 2
        d = Discs.from_radii([[0.0, 0.0], [2 * r + 2e-7, 0.0]], [r, r], RHO, v=[[v0 / 2, 0.0], [-v0 / 2, 0.0]])
        bodies = []
    else:
        m_eff = m
        y0 = r + 1e-7
        d = Discs.from_radii([[0.0, y0]], [r], RHO, v=[[0.0, -v0]])
        if kind == "edge":
            bodies = [Body.from_world([[-0.05, 0.0], [0.05, 0.0]], closed=False, name="floor")]
        else:  # corner: apex of a wedge right under the disc
            bodies = [Body.from_world([[-0.02, -0.02], [0.0, 0.0], [0.02, -0.02]], closed=False, name="apex")]
    p = _params(zeta, m_eff)
    law = ContactLaw(p, p, p, limit_damping=False)
    sim = Simulation(State(d, bodies=bodies), law, gravity=(0.0, 0.0), dt=dt)
    t_in = t_out = None
    vrel_out = None
    for _ in range(20000):
        sim.run(n_steps=1)
        touching = sim.contact_forces().n > 0
        if touching and t_in is None:
            t_in = sim.time
        if t_in is not None and not touching:
            t_out = sim.time
            vel = sim.velocities()
            vrel_out = abs(vel[0, 0] - vel[1, 0]) if kind == "pair" else abs(vel[0, 1])
            break
    assert t_out is not None
    return vrel_out / v0, t_out - t_in, math.sqrt(KN / m_eff), zeta


@pytest.mark.parametrize("kind", ["pair", "edge", "corner"])
@pytest.mark.parametrize("zeta", [0.05, 0.3])
def test_normal_impact_restitution_and_contact_time(kind, zeta):
    e, tc, w, z = _impact(kind, zeta)
    e_ref = math.exp(-math.pi * z / math.sqrt(1 - z * z))
    tc_ref = math.pi / (w * math.sqrt(1 - z * z))
    assert e == pytest.approx(e_ref, rel=0.01)
    assert tc == pytest.approx(tc_ref, rel=0.01)


def _incline(theta_deg, mu, t_end=0.02):
    """Disc released on a fixed straight edge inclined by theta; returns (a along slope, slip ratio)."""
    th = math.radians(theta_deg)
    r = 0.0045
    m = RHO * math.pi * r * r
    g = 9.81
    down = np.array([math.cos(th), -math.sin(th)])  # unit vector down the slope
    nrm = np.array([math.sin(th), math.cos(th)])  # outward normal of the slope
    length = 0.2
    a0 = -0.5 * length * down
    a1 = 0.5 * length * down
    delta_eq = m * g * math.cos(th) / KN
    c = nrm * (r - delta_eq)
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, mu)
    law = ContactLaw(p, p, p)
    slope = Body.from_world([a0, a1], closed=False, name="slope")
    sim = Simulation(State(Discs.from_radii([c], [r], RHO), bodies=[slope]), law, gravity=(0.0, -g), dt=1e-7)
    t1 = 0.25 * t_end
    sim.run(until_time=t1)
    v1 = sim.velocities()[0] @ down
    w1 = sim.angular_velocities()[0]
    sim.run(until_time=t_end)
    v2 = sim.velocities()[0] @ down
    w2 = sim.angular_velocities()[0]
    a = (v2 - v1) / (sim.time - t1)
    # rolling down-slope (x increases): omega is negative (clockwise), v = -omega r
    slip = (v2 - v1 + (w2 - w1) * r) / (v2 - v1)
    return a, slip, g, th


@pytest.mark.parametrize("theta_deg", [10.0, 25.0, 38.0])
def test_disc_rolls_without_slipping_below_critical_angle(theta_deg):
    a, slip, g, th = _incline(theta_deg, MU16)
    assert math.tan(th) < 3 * MU16
    assert a == pytest.approx(2.0 / 3.0 * g * math.sin(th), rel=0.01)
    assert abs(slip) < 0.01


@pytest.mark.parametrize("theta_deg", [45.0, 60.0])
def test_disc_slides_above_critical_angle(theta_deg):
    a, slip, g, th = _incline(theta_deg, MU16)
    assert math.tan(th) > 3 * MU16
    assert a == pytest.approx(g * (math.sin(th) - MU16 * math.cos(th)), rel=0.01)
    assert slip > 0.05  # it really slides


def _roll_over(vertices, v0=0.05, t_end=0.03, mu=MU16):
    """A disc rolling along a polyline floor; returns time series of (x, y, total Fn, total Ft, n contacts)."""
    r = 0.0045
    m = RHO * math.pi * r * r
    g = 9.81
    delta_eq = m * g / KN
    x0 = vertices[0][0] + 0.01
    d = Discs.from_radii([[x0, vertices[0][1] + r - delta_eq]], [r], RHO, v=[[v0, 0.0]], omega=[-v0 / r])
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, mu)
    floor = Body.from_world(vertices, closed=False, name="floor")
    sim = Simulation(State(d, bodies=[floor]), ContactLaw(p, p, p), gravity=(0.0, -g), dt=1e-7)
    rows = []

    def rec(s):
        cf = s.contact_forces()
        rows.append((s.positions()[0, 0], s.positions()[0, 1], cf.fn.sum(), cf.ft.sum(), cf.n))

    sim.run(until_time=t_end, callbacks=[(20, rec)])
    return np.array(rows), m * g


def test_disc_crossing_collinear_joint_feels_no_jump():
    # two collinear edges meeting at x = 0.0105: the contact passes from one edge to the next
    rows, weight = _roll_over([[0.0, 0.0], [0.0105, 0.0], [0.1, 0.0]])
    assert rows[0, 0] < 0.0105 < rows[-1, 0]  # it crossed the joint
    assert np.all(rows[:, 4] == 1)  # one contact at a time, never zero, never two
    assert np.abs(rows[:, 2] / weight - 1.0).max() < 1e-3  # normal force = weight throughout
    assert np.abs(np.diff(rows[:, 3])).max() < 1e-3 * weight  # tangential force continuous
    assert np.abs(rows[:, 1] - rows[0, 1]).max() < 1e-9  # no dip at the joint


def test_disc_rolls_over_convex_corner_without_spike_or_tunnelling():
    # a flat floor, then a 5-degree descent: the disc rolls over the corner at x = 0.0105
    s = math.radians(5.0)
    xc = 0.0105
    verts = [[0.0, 0.0], [xc, 0.0], [xc + 0.1 * math.cos(s), -0.1 * math.sin(s)]]
    rows, weight = _roll_over(verts, v0=0.05)
    assert rows[-1, 0] > xc + 0.0005
    # on the corner the normal force can only drop below the weight (centripetal), never spike
    assert rows[:, 2].max() < weight * 1.01
    assert np.all(rows[:, 4] >= 1)  # it never loses the floor at this speed
    # the centre never comes closer to the polyline than r minus the static overlap (no tunnelling)
    r = 0.0045
    p = rows[:, :2]
    dist = np.full(len(p), np.inf)
    for a, b in zip(verts[:-1], verts[1:]):
        a, b = np.array(a), np.array(b)
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        dist = np.minimum(dist, np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1))
    assert dist.min() > r - 1e-8
    assert dist.max() < r + 1e-8  # and never leaves it


def test_disc_in_concave_corner_has_two_contacts():
    r = 0.0045
    m = RHO * math.pi * r * r
    g = 9.81
    box = Body.from_world([[0.0, 0.05], [0.0, 0.0], [0.05, 0.0]], closed=False, name="corner")
    d = Discs.from_radii([[r, r]], [r], RHO)
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, MU16)
    sim = Simulation(State(d, bodies=[box]), ContactLaw(p, p, p), gravity=(-g / math.sqrt(2), -g / math.sqrt(2)),
                     dt=1e-7)
    sim.run(n_steps=20000)
    cf = sim.contact_forces()
    assert cf.n == 2 and set(cf.kind) == {1}
    np.testing.assert_allclose(cf.force.sum(axis=0), [m * g / math.sqrt(2), m * g / math.sqrt(2)], rtol=1e-3)


def test_column_floor_carries_total_weight_with_free_loaded_plate():
    g = 9.81
    radii = np.array([0.0045, 0.0025] * 5)
    y = np.cumsum(2 * radii) - radii
    d = Discs.from_radii(np.stack([np.zeros_like(y), y], axis=1), radii, RHO)
    top = y[-1] + radii[-1]
    floor = Body.from_world([[-0.02, 0.0], [0.02, 0.0]], closed=False, name="floor")
    plate_mass = 0.3
    load = 50.0  # N/m
    plate = Body.from_world([[-0.01, top], [0.01, top], [0.01, top + 0.005], [-0.01, top + 0.005]], motion="free",
                            mass=plate_mass, force=(0.0, -load), contact_type=2, name="plate", dof=(False, True, False))
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, MU16)
    sim = Simulation(State(d, bodies=[floor, plate]), ContactLaw(p, p, p), gravity=(0.0, -g), dt=1e-7)
    sim.run(n_steps=100000)
    sim.body_forces(average=True, reset=True)
    sim.run(n_steps=5000)
    f_floor = sim.body_forces(average=True)[0]
    total = d.mass.sum() * g + plate_mass * g + load
    assert -f_floor[1] == pytest.approx(total, rel=1e-3)
    assert abs(f_floor[0]) < 1e-6 * total


def test_delta0_pair_stays_at_rest_then_delta0_tracks_opening():
    r = 0.005
    overlap = 1e-4
    xy = np.array([[0.0, 0.0], [2 * r - overlap, 0.0]])
    d0 = 2 * r - np.hypot(*(xy[1] - xy[0]))
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, MU16)
    law = ContactLaw(p, p, p)
    st = State(Discs.from_radii(xy, [r, r], RHO), contacts=Contacts.disc_pairs([0], [1], delta0=[d0]))
    sim = Simulation(st, law, gravity=(0.0, 0.0), dt=1e-7)
    sim.run(n_steps=2000)
    assert np.abs(sim.positions() - xy).max() < 1e-12  # without delta0 it would fly apart at ~m/s
    assert np.abs(sim.velocities()).max() < 1e-6
    # pull the pair apart slowly: no force (velocities stay), delta0 follows the overlap down
    st2 = sim.state
    st2.discs.v = np.array([[-1e-3, 0.0], [1e-3, 0.0]])
    sim2 = Simulation(st2, law, gravity=(0.0, 0.0), dt=1e-7)
    sim2.run(n_steps=10000)  # opens by 2e-3 m/s * 1e-3 s = 2e-6 m
    c = sim2.state.contacts
    delta_now = 2 * r - np.hypot(*(sim2.positions()[1] - sim2.positions()[0]))
    assert c.n == 1
    # delta0 is the overlap seen by the last force evaluation, one step (2e-3 m/s * dt) earlier
    assert c.delta0[0] == pytest.approx(delta_now + 2e-3 * 1e-7, rel=1e-9)
    assert c.delta0[0] == pytest.approx(overlap - 2e-6, rel=1e-3)
    np.testing.assert_allclose(sim2.velocities(), st2.discs.v, atol=1e-12)
    # pushed back together, the contact now resists from the reduced delta0 on
    st3 = sim2.state
    st3.discs.v = -st3.discs.v
    sim3 = Simulation(st3, law, gravity=(0.0, 0.0), dt=1e-7)
    sim3.run(n_steps=3000)
    assert np.abs(sim3.velocities()).max() < 1e-4  # stopped: the force acts as soon as delta > delta0


def test_free_body_under_applied_force_and_torque():
    # a free plate far from any disc: a = F / M, alpha = T / I, and the applied work is its kinetic energy
    d = Discs.from_radii([[1.0, 1.0]], [0.0045], RHO)
    plate = Body.from_world([[0.0, 0.0], [0.1, 0.0], [0.1, 0.01], [0.0, 0.01]], motion="free", density=2700.0,
                            force=(3.0, -2.0), torque=0.05, name="plate", gravity=False)
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, MU16)
    with pytest.raises(UnstableTimeStepError):  # 1 us is above this law's stable limit (~0.66 us)
        Simulation(State(d, bodies=[plate]), ContactLaw(p, p, p), gravity=(0.0, 0.0), dt=1e-6)
    sim = Simulation(State(d, bodies=[plate]), ContactLaw(p, p, p), gravity=(0.0, 0.0), dt=5e-7)
    t = 0.005
    sim.run(until_time=t)
    m, inertia = plate.mass, plate.inertia
    assert inertia == pytest.approx(m * (0.1**2 + 0.01**2) / 12, rel=1e-12)
    v, w = sim.body_velocity("plate")
    np.testing.assert_allclose(v, np.array([3.0, -2.0]) / m * t, rtol=1e-9)
    assert w == pytest.approx(0.05 / inertia * t, rel=1e-9)
    pos, ang = sim.body_pose("plate")
    np.testing.assert_allclose(pos - plate.position, 0.5 * np.array([3.0, -2.0]) / m * t * t, rtol=2e-3)
    assert ang == pytest.approx(0.5 * 0.05 / inertia * t * t, rel=2e-3)
    e = sim.energy()
    assert e["kinetic_bodies"] == pytest.approx(e["external_work"], rel=1e-3)


def test_body_torque_readout_matches_lever_arm():
    r = 0.0045
    m = RHO * math.pi * r * r
    g = 9.81
    floor = Body.from_world([[-0.05, 0.0], [0.05, 0.0]], closed=False, name="floor")  # origin at (0, 0)
    d = Discs.from_radii([[0.02, r - m * g / KN]], [r], RHO)
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, MU16)
    sim = Simulation(State(d, bodies=[floor]), ContactLaw(p, p, p), gravity=(0.0, -g), dt=1e-7)
    sim.run(n_steps=5000)
    fx, fy, tq = sim.body_forces()[0]
    assert fy == pytest.approx(-m * g, rel=1e-6)
    assert tq == pytest.approx(-0.02 * m * g, rel=1e-6)
    cf = sim.contact_forces()
    assert cf.n == 1 and cf.kind[0] == 1
    np.testing.assert_allclose(cf.point[0], [0.02, 0.0], atol=1e-12)
    np.testing.assert_allclose(cf.branch_i[0], [0.0, -(r - m * g / KN)], atol=1e-9)


def test_absurd_velocity_raises_blowup_and_keeps_the_state():
    from dem.errors import BlowUpError

    d = Discs.from_radii([[0.0, 0.0], [0.02, 0.0]], [0.0045, 0.0045], RHO, v=[[0.0, 0.0], [5e3, 0.0]])
    p = ContactParams(KN, KS, 7.9e4, 1.4e4, MU16)
    sim = Simulation(State(d), ContactLaw(p, p, p), gravity=(0.0, 0.0), dt=1e-7)
    with pytest.raises(BlowUpError):
        sim.run(n_steps=10)
    assert sim.step == 1  # stopped at the first bad step; the caller can save sim.state
    assert np.isfinite(sim.state.discs.xy).all()
