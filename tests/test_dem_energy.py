"""Energy accounting: the balance closes over a settling + pushing run and over oblique impacts
booked in one call or many; bad balances warn."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from dem.energy import EnergyRecorder
from dem.engine import Simulation
from dem.model import Body, ContactLaw, ContactParams, Discs, State

RHO = 2700.0


def _pile(n=500, seed=7):
    """n bidisperse discs on a loose lattice in a box 0.2 m wide, with a pusher wall at the left."""
    rng = np.random.default_rng(seed)
    r = rng.choice([0.0025, 0.0045], n, p=[0.8, 0.2])
    pitch = 0.0095
    ncol = 20
    k = np.arange(n)
    xy = np.stack([0.012 + pitch * (k % ncol) + rng.uniform(-5e-4, 5e-4, n),
                   0.006 + pitch * (k // ncol) + rng.uniform(-5e-4, 5e-4, n)], axis=1)
    v = rng.normal(0, 0.05, (n, 2))
    box = Body.from_world([[0.0, 0.4], [0.0, 0.0], [0.21, 0.0], [0.21, 0.4]], closed=False, name="box",
                          contact_type=1)
    pusher = Body.from_world([[0.004, 0.0005], [0.004, 0.4]], closed=False, motion="prescribed", name="pusher",
                             contact_type=2)
    return State(Discs.from_radii(xy, r, RHO, v=v), bodies=[box, pusher])


def _soft_law(mu=0.3):
    # a soft, moderately damped law: same physics, 30x larger stable step than the paper's
    m_small = RHO * math.pi * 0.0025**2
    kn = 1.0e7
    eta_n = 0.4 * 2 * math.sqrt(kn * m_small / 2)
    p = ContactParams(kn, kn / 3, eta_n, eta_n / 3, mu)
    w = ContactParams(kn, kn / 3, eta_n, eta_n / 3, 0.2)
    return ContactLaw(p, w, w)


@pytest.mark.parametrize("sliding_dashpot", ["lammps", "off"])
def test_energy_balance_settle_then_push(sliding_dashpot):
    st = _pile()
    law = _soft_law()
    law = ContactLaw(law.disc_disc, law.disc_box, law.disc_plate, sliding_dashpot=sliding_dashpot)
    # a quarter of the safe step (omega dt ~ 0.1): the balance error is first order in dt,
    # 1.1% at the safe step for this violent settling (free fall onto the pile), 0.1% here
    dt = Simulation(st, law).dt / 4
    sim = Simulation(st, law, gravity=(0.0, -9.81), dt=dt)
    rec = EnergyRecorder(threshold=0.005)
    sim.run(until_time=0.25, callbacks=[(500, rec)])  # settle under gravity
    e_settled = sim.energy()
    assert e_settled["kinetic"] < 0.01 * e_settled["gravity_work"]  # it has settled
    sim.set_body_velocity("pusher", (0.1, 0.0))
    sim.run(until_time=0.45, callbacks=[(500, rec)])  # push 2 cm into the pile
    e = sim.energy()
    w_push = e["external_work"] - e_settled["external_work"]
    assert w_push > 0.05 * e_settled["gravity_work"]  # the push did real work
    assert e["viscous"] > 0 and e["strain"] > 0
    if sliding_dashpot == "off":
        # Cundall's slider is passive; LAMMPS's spring reset can feed energy back when the
        # tangential dashpot alone exceeds the Coulomb limit (negative "friction")
        assert e["friction"] > 0
    # relative to everything that entered the system (gravity + pusher + initial kinetic)
    assert rec.max_error() < 0.005, rec.max_error()
    # and the push phase alone closes relative to the pusher's work
    d_resid = e["residual"] - e_settled["residual"]
    assert abs(d_resid) < 0.005 * w_push
    series = rec.series()
    assert series["time"].shape[0] > 100 and np.all(np.diff(series["viscous"]) >= 0)


def test_bad_balance_warns(caplog):
    # an impact run whose recorder demands an impossible balance must warn loudly
    r = 0.0045
    d = Discs.from_radii([[0.0, r + 1e-6]], [r], RHO, v=[[0.3, -0.5]], omega=[10.0])
    floor = Body.from_world([[-0.1, 0.0], [0.1, 0.0]], closed=False, name="floor")
    sim = Simulation(State(d, bodies=[floor]), _soft_law(), gravity=(0.0, -9.81))
    rec = EnergyRecorder(threshold=1e-15)
    with caplog.at_level(logging.WARNING, logger="dem.energy"):
        sim.run(n_steps=3000, callbacks=[(100, rec)])
    assert any("ENERGY BALANCE" in m for m in caplog.messages)
    # while the same run's real error is small
    assert sim.energy()["error_rel"] < 0.01


def _oblique_impacts():
    """A spinning disc hits a floor obliquely while two discs collide off-centre: both
    contacts slide, stick and open again, so every dashpot and spring term is exercised."""
    r = 0.0045
    d = Discs.from_radii([[0.0, r + 2e-5], [0.05, 0.01], [0.05 + 2 * r + 2e-5, 0.01 + 0.4 * r]], [r, r, 0.0025],
                         RHO, v=[[0.4, -0.5], [0.3, 0.0], [-0.3, 0.0]], omega=[40.0, 0.0, -25.0])
    floor = Body.from_world([[-0.1, 0.0], [0.2, 0.0]], closed=False, name="floor")
    m = RHO * math.pi * r * r
    kn = 1.0e7
    p = ContactParams(kn, kn / 3, 0.3 * 2 * math.sqrt(kn * m / 2), 0.1 * 2 * math.sqrt(kn * m / 2), 0.3)
    return State(d, bodies=[floor]), ContactLaw(p, p, p)


def test_dissipation_of_opening_contacts_is_booked_whether_or_not_the_run_is_split():
    # the second half of each step's dashpot/spring energy is booked at the next step --
    # inside the kernel, also on the step a contact opens -- or, when the run returns,
    # by close_pending: a run of one call and the same run in one-step calls must agree.
    # Gravity changes the velocities after a contact opens, so a term booked late differs
    st, law = _oblique_impacts()
    # a quarter of the safe step: the integrator's own error on this impact is then 1.4e-4
    # of the kinetic energy (2.2e-3 at the safe step, falling as dt^2)
    dt = Simulation(st, law).dt / 4
    n = 16000
    whole = Simulation(st, law, gravity=(0.0, -9.81), dt=dt)
    whole.run(n_steps=n)
    split = Simulation(st, law, gravity=(0.0, -9.81), dt=dt)
    for _ in range(n):
        split.run(n_steps=1)
    assert np.array_equal(whole.positions(), split.positions())
    assert whole.state.contacts.n == 0  # every contact has opened again
    ew, es = whole.energy(), split.energy()
    ke0 = Simulation(st, law).energy()["kinetic"]
    assert ew["viscous"] > 0.05 * ke0 and ew["friction"] > 0.01 * ke0  # both really dissipated
    for key in ("viscous", "friction", "kinetic"):
        assert ew[key] == pytest.approx(es[key], rel=1e-12, abs=1e-15 * ke0)
    # and what was dissipated is what the discs lost
    assert abs(ew["residual"]) < 5e-4 * ke0, ew["residual"] / ke0
