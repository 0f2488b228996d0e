"""Cross-checks of the DEM engine against LAMMPS (pair granular, fix wall/gran, nve/sphere disc).

The engine (symplectic Euler) and LAMMPS (velocity Verlet) give the same trajectory when
LAMMPS starts from the engine's velocity shifted by half a step (see dem.lammps), so the
comparisons below are far tighter than the 1e-3 (kinetic energy) / 1 % (contacts) the
acceptance asks for; the tight ones are asserted too, at values measured here with margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dem.engine import Simulation
from dem.errors import DEMError
from dem.lammps import Wall, run_lammps, write_deck
from dem.materials import stable_time_step
from dem.model import KIND_DISC_DISC, Body, ContactLaw, Contacts, Discs, State, paper_law

R_SMALL, R_LARGE = 0.0025, 0.0045


def _kinetic(sim: Simulation) -> float:
    return sim.energy_terms()["kinetic"]


# --------------------------------------------------------------------------------------
# The deck itself (no LAMMPS needed)
# --------------------------------------------------------------------------------------
def test_deck_masses_keywords_and_velocity_shift(tmp_path):
    discs = Discs.from_radii([[0.0, 0.01], [0.02, 0.01]], [R_SMALL, R_LARGE], v=[[1.0, 0.0], [0.0, 0.0]],
                             omega=[5.0, 0.0])
    law = paper_law()
    dt = 1e-7
    deck = write_deck(tmp_path, State(discs), law, dt=dt, n_steps=10,
                      walls=[Wall("y", lo=0.0)]).read_text()
    assert "pair_style granular" in deck and "fix integrate mobile nve/sphere disc" in deck
    pair = next(line for line in deck.splitlines() if line.startswith("pair_coeff"))
    words = pair.split()
    assert words[3:6] == ["hooke", "9000000000.0", "79000.0"]
    assert float(words[9]) == pytest.approx(1.4e4 / 7.9e4, rel=1e-15)    # xgammat = eta_s / eta_n
    assert float(words[10]) == pytest.approx(math.tan(math.radians(16.0)), rel=1e-15)
    assert "damping velocity limit_damping" in pair
    wall = next(line for line in deck.splitlines() if "wall/gran" in line)
    assert "damping velocity" in wall and wall.endswith("yplane 0.0 NULL")
    data = (tmp_path / "data.discs").read_text().splitlines()
    atoms = [line.split() for line in data[data.index("Atoms # sphere") + 2:][:2]]
    for k, row in enumerate(atoms):
        r, rho = float(row[2]) / 2, float(row[3])
        # LAMMPS: mass = 4/3 pi r^3 rho even in 2D
        assert 4.0 / 3.0 * math.pi * r**3 * rho == pytest.approx(discs.mass[k], rel=1e-14)
    vel = [line.split() for line in data[data.index("Velocities") + 2:][:2]]
    assert float(vel[0][2]) == pytest.approx(-9.81 * dt / 2, rel=1e-12)   # v0 = u + g dt/2
    assert float(vel[0][6]) == 5.0


def test_deck_refuses_what_lammps_cannot_do(tmp_path):
    state = State(Discs.from_radii([[0.0, 0.0]], [R_SMALL]))
    for law in (ContactLaw(paper_law().disc_disc, friction_normal="elastic"),
                ContactLaw(paper_law().disc_disc, sliding_dashpot="off"),
                ContactLaw(paper_law().disc_disc, wall_torque_arm="contact")):
        with pytest.raises(DEMError):
            write_deck(tmp_path, state, law, dt=1e-7, n_steps=1)
    two = State(Discs.from_radii([[0.0, 0.0], [0.005, 0.0]], [R_SMALL, R_SMALL]),
                contacts=Contacts.disc_pairs([0], [1], delta0=[1e-7]))
    with pytest.raises(DEMError, match="history"):
        write_deck(tmp_path, two, paper_law(), dt=1e-7, n_steps=1)


# --------------------------------------------------------------------------------------
# Collisions
# --------------------------------------------------------------------------------------
@pytest.mark.lammps
def test_disc_disc_oblique_collision_with_spin():
    law = paper_law()
    xy = np.array([[0.0, 0.0], [R_SMALL + R_LARGE + 1e-5, 0.003]])
    state = State(Discs.from_radii(xy, [R_SMALL, R_LARGE], v=[[1.0, 0.2], [-0.5, 0.0]], omega=[300.0, -100.0]))
    dt, n = 1e-7, 6000
    sim = Simulation(state, law, gravity=(0.0, 0.0), dt=dt)
    sim.run(n_steps=n)
    lmp = run_lammps(state, law, dt=dt, n_steps=n, gravity=(0.0, 0.0)).frames[-1]
    # it did collide: both spins and the first disc's velocity changed
    assert abs(sim.angular_velocities()[0] - 300.0) > 10.0
    assert np.linalg.norm(sim.velocities()[0] - [1.0, 0.2]) > 0.5
    ke, ke_lmp = _kinetic(sim), lmp.kinetic_energy()
    assert abs(ke - ke_lmp) < 1e-3 * ke_lmp
    # measured here: 1e-15 relative, positions equal to the last bit
    assert abs(ke - ke_lmp) < 1e-10 * ke_lmp
    np.testing.assert_allclose(sim.positions(), lmp.xy, rtol=0, atol=1e-13)
    np.testing.assert_allclose(sim.velocities(), lmp.v_half, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sim.angular_velocities(), lmp.omega_half, rtol=1e-10, atol=0)


@pytest.mark.lammps
@pytest.mark.parametrize("vx, omega0", [(0.5, 400.0), (0.05, 2000.0)])
def test_disc_wall_oblique_impact_with_spin(vx, omega0):
    law = paper_law()
    r = R_LARGE
    floor = Body(np.array([[-1.0, 0.0], [1.0, 0.0]]), closed=False, name="floor")
    state = State(Discs.from_radii([[0.0, r + 2e-5]], [r], v=[[vx, -1.0]], omega=[omega0]), bodies=[floor])
    dt, n = 1e-7, 3000
    sim = Simulation(state, law, gravity=(0.0, -9.81), dt=dt)
    sim.run(n_steps=n)
    lmp = run_lammps(state, law, dt=dt, n_steps=n, walls=[Wall("y", lo=0.0)]).frames[-1]
    v, w = sim.velocities()[0], sim.angular_velocities()[0]
    # it bounced (dashpot-dominated, so slowly) and friction slowed the slipping spin
    assert 0.0 < v[1] < 0.5
    assert abs(w) < abs(omega0) - 50.0
    ke, ke_lmp = _kinetic(sim), lmp.kinetic_energy()
    assert abs(ke - ke_lmp) < 1e-3 * ke_lmp
    assert abs(ke - ke_lmp) < 1e-10 * ke_lmp
    np.testing.assert_allclose(sim.positions(), lmp.xy, rtol=0, atol=1e-13)
    np.testing.assert_allclose(v, lmp.v_half[0], rtol=0, atol=1e-10)
    assert w == pytest.approx(lmp.omega_half[0], rel=1e-10)


# --------------------------------------------------------------------------------------
# A 600-disc settling transient
# --------------------------------------------------------------------------------------
def _loose_packing(n, width, phi, rng, gap=2e-6):
    """Bidisperse discs (3:2 by weight, 0.5 / 0.9 cm) in a box of this width, none touching."""
    n_large = int(round(n / (1 + 1.5 * (R_LARGE / R_SMALL) ** 2)))
    r = np.r_[np.full(n - n_large, R_SMALL), np.full(n_large, R_LARGE)]
    rng.shuffle(r)
    height = np.sum(np.pi * r**2) / phi / width
    xy = np.column_stack([rng.uniform(r, width - r), rng.uniform(r, height - r)])
    for _ in range(3000):
        pairs = cKDTree(xy).query_pairs(2 * R_LARGE + gap, output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        d = xy[j] - xy[i]
        dist = np.linalg.norm(d, axis=1)
        short = r[i] + r[j] + gap - dist
        if short.max() < 0.5 * gap:
            return xy, r
        m = short > 0
        push = d[m] / dist[m, None] * (0.525 * short[m])[:, None]
        np.add.at(xy, i[m], -push)
        np.add.at(xy, j[m], push)
        xy[:, 0] = np.clip(xy[:, 0], r + gap, width - r - gap)
        xy[:, 1] = np.maximum(xy[:, 1], r + gap)
    raise AssertionError("packing did not relax")


@pytest.mark.lammps
def test_settling_transient_of_600_discs():
    rng = np.random.default_rng(6)
    width, n_disc = 0.2, 600
    xy, r = _loose_packing(n_disc, width, 0.75, rng)
    discs = Discs.from_radii(xy, r, v=rng.normal(0.0, 0.1, (n_disc, 2)), omega=rng.normal(0.0, 20.0, n_disc))
    box = Body(np.array([[0.0, 1.0], [0.0, 0.0], [width, 0.0], [width, 1.0]]), closed=False, name="box")
    state = State(discs, bodies=[box])
    law = paper_law()
    dt, _ = stable_time_step(law, discs=discs)
    n = 3000                      # 0.5 ms: ~130 contacts, a third of the kinetic energy left
    sim = Simulation(state, law, gravity=(0.0, -9.81))
    assert sim.dt == dt
    sim.run(n_steps=n)
    res = run_lammps(state, law, dt=dt, n_steps=n, walls=[Wall("y", lo=0.0), Wall("x", lo=0.0, hi=width)])
    lmp = res.frames[-1]
    cf = sim.contact_forces()
    n_pairs = int(np.sum(cf.kind == KIND_DISC_DISC))
    n_pairs_lmp = int(res.thermo["pair_contacts"][-1])
    ke, ke_lmp = _kinetic(sim), lmp.kinetic_energy()
    ke0 = 0.5 * np.sum(discs.mass * np.sum(discs.v**2, axis=1)) + 0.5 * np.sum(discs.inertia * discs.omega**2)
    assert n_pairs > 100 and ke < 0.5 * ke0                       # a real transient
    assert abs(ke - ke_lmp) < 1e-3 * ke_lmp
    assert abs(n_pairs - n_pairs_lmp) <= 0.01 * n_pairs_lmp
    # measured here: kinetic energy to 2e-11, the same contacts, positions to 1e-13 m.
    # Later the runs drift apart as round-off grows through the collisions (chaos):
    # after 6000 steps some seeds differ by 2 % in the count of nanometre overlaps.
    assert abs(ke - ke_lmp) < 1e-8 * ke_lmp
    np.testing.assert_allclose(sim.positions(), lmp.xy, rtol=0, atol=1e-10)
