"""Speed benchmark of the DEM step: ``python -m dem.bench --n N --steps K --threads T --json``.

Builds a dense bidisperse packing of the paper's rods (diameters 5 and 9 mm, 3:2 by
weight) in a rigid square box: discs in rows of even density are grown, frictionless
and with a soft damped law, until they keep about 3.5 contacts each after a pause, then
the configuration is scaled to the real diameters with reference overlaps (delta0) that
leave 2% of each overlap elastic, so it starts calm. The timed run uses the paper's
contact constants and gravity. Prints one line (JSON with ``--json``) with ``n, steps,
threads, contacts_per_particle, particle_steps_per_s`` and ``compile_s`` (first-call
compile and set-up, not counted in the rate).

``--passes`` (one thread) adds ``ns_per_disc_step``: the whole step and, timed pass by pass
from Python, its walls and pair pass and its disc pass (:func:`pass_times`).

``--vs-lammps`` times LAMMPS (``lmp``, ``pair granular`` with the same law, ``fix
wall/gran`` walls on the box's sides, ``--lammps-np`` MPI processes) and the engine on one
state: the packing without its reference overlaps (LAMMPS has none; :func:`lammps_twin`).
Both run the same warm-up and then the same timed steps; the JSON line adds ``lammps``
(its rate, contacts and kinetic energy) and ``speedup_vs_lammps``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dem.engine import Simulation
from dem.errors import DEMError
from dem.io import write_text
from dem.lammps import Wall, _parse_dump, _parse_thermo, require_lammps, run_lmp, write_deck
from dem.model import KIND_DISC_DISC, Body, ContactLaw, ContactParams, Contacts, Discs, State, paper_law
from dem.shear import cpu_model

R_SMALL = 0.0025
R_LARGE = 0.0045
DENSITY = 2700.0


def _number_fraction_small(weight_ratio_small=3.0, weight_ratio_large=2.0):
    # mass per rod ~ r^2: n_s / n_l = (w_s / r_s^2) / (w_l / r_l^2)
    ns = weight_ratio_small / R_SMALL**2
    nl = weight_ratio_large / R_LARGE**2
    return ns / (ns + nl)


def dense_packing(n: int, rng=0, target_cpp: float = 3.5, residual: float = 0.02, max_stages: int = 600,
                  hold_steps: int = 1000):
    """A jammed bidisperse packing of ``n`` discs in a square box, nearly force-free.

    The discs start in rows of equal spacing (``round(sqrt(n))`` rows of ``n // rows`` or
    one more discs, so any ``n`` fills the box evenly) and grow (frictionless, soft damped
    law) until they have ``target_cpp`` contacts each on average. A growing packing is a
    dense fluid: it may reach that count in a crowded moment and lose it once it settles,
    so the count must hold after ``hold_steps`` more steps, or growth goes on. The
    configuration is then scaled to the real radii and every contact gets a reference
    overlap ``delta0 = (1 - residual) * delta``, so under the real law each keeps a small
    force (``residual`` of its overlap, in the proportions of the grown packing) and the
    packing starts calm.

    Until Dec 2026 the discs started on a square grid of ``ceil(sqrt(n))**2`` sites with
    the last row part-empty, and growth stopped at the first count of ``target_cpp``. At
    n = 5,000 the packing then flowed toward the empty corner (its mean velocity grew along
    (1, 1)) and lost its contacts within the timed run (3.4 -> 1.5 per disc in 6,000
    steps); at 20,000 it fell to 3.1. Held at fixed radii, a packing grown the same way to
    3.6 contacts (700 discs, from a grid with scattered empty sites) fell to 2.7: growth
    can count the collisions of a dense fluid.

    Parameters
    ----------
    n : int
        Number of discs.
    rng : numpy Generator or int
        Randomness (radii classes and jitter).
    target_cpp : float
        Contacts per disc at which the growth stops.
    residual : float
        Fraction of each overlap left elastic, dimensionless.
    max_stages : int
        Growth stages at most.
    hold_steps : int
        Steps the contact count must hold (soft-law steps, no growth).

    Returns
    -------
    State
        Discs (radii 2.5 / 4.5 mm, aluminium) at rest inside a fixed square box, with
        the contacts' reference overlaps.
    """
    rng = np.random.default_rng(rng)
    small = rng.random(n) < _number_fraction_small()
    r_final = np.where(small, R_SMALL, R_LARGE)
    rows = max(1, int(round(math.sqrt(n))))
    L = math.sqrt(n)  # unit spacing on average
    per_row = np.full(rows, n // rows)
    if n % rows:
        per_row[np.round(np.linspace(0, rows - 1, n % rows)).astype(int)] += 1
    xy = np.concatenate([np.stack([(np.arange(m) + 0.5) * L / m, np.full(m, (k + 0.5) * L / rows)], axis=1)
                         for k, m in enumerate(per_row)])
    pitch = min(L / rows, L / per_row.max())
    xy += rng.uniform(-0.02, 0.02, (n, 2)) * pitch
    scale0 = 0.95 * pitch / (2 * R_LARGE)  # the largest disc just fits its place in a row
    r = r_final * scale0
    box = Body.from_world([[0.0, 0.0], [L, 0.0], [L, L], [0.0, L]], name="box")
    m_small = DENSITY * math.pi * (R_SMALL * scale0) ** 2
    kn = 1.0e5
    eta = 2.0 * 0.7 * math.sqrt(kn * m_small / 2)
    soft = ContactParams(kn, kn / 10, eta, eta / 10, 0.0)  # mu = 0: no tangential force
    law = ContactLaw(soft, soft, soft)
    omega = math.sqrt(kn / (m_small / 2))
    st = State(Discs.from_radii(xy, r, DENSITY), bodies=[box])
    sim = Simulation(st, law, gravity=(0.0, 0.0), dt=0.1 / omega, skin=0.3 * R_SMALL * scale0)
    grow = 1.0
    for _ in range(max_stages):
        cpp = sim.contacts_per_particle()
        if cpp >= target_cpp:
            sim.run(n_steps=hold_steps)
            cpp = sim.contacts_per_particle()
            if cpp >= target_cpp:
                break
        g = 1.01 if cpp < 1.0 else 1.002
        sim.PS[:, 5] *= g
        grow *= g
        sim._rebuild()
        sim.run(n_steps=100)
    factor = 1.0 / (scale0 * grow)
    cf = sim.contact_forces()
    xy_real = sim.positions() * factor
    Lr = L * factor
    box = Body.from_world([[0.0, 0.0], [Lr, 0.0], [Lr, Lr], [0.0, Lr]], name="box")
    contacts = Contacts(kind=cf.kind, i=cf.i, j=cf.j, feature=cf.feature, shear=np.zeros(cf.n),
                        delta0=(1.0 - residual) * cf.delta * factor)
    return State(Discs.from_radii(xy_real, r_final, DENSITY), bodies=[box], contacts=contacts)


def _time_engine(st: State, threads: int, steps: int, warmup: int, repeats: int) -> tuple[dict, Simulation]:
    """Run ``warmup`` steps, then time ``repeats`` runs of ``steps`` (wall and CPU time).
    Returns the figures and the simulation, as the last run left it."""
    t0 = time.perf_counter()
    sim = Simulation(st, paper_law(), gravity=(0.0, -9.81), threads=threads)
    sim.run(n_steps=warmup)
    compile_s = time.perf_counter() - t0
    ke = sim.energy_terms()["kinetic"]
    pairs = int(np.sum(sim.contact_forces().kind == KIND_DISC_DISC))
    walls = []
    cpus = []
    rebuilds0 = sim.n_rebuilds
    load0 = os.getloadavg()[0]
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        c0 = time.process_time()
        sim.run(n_steps=steps)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    n = st.discs.n
    best = min(walls)
    best_cpu = min(cpus)
    return {
        "n": n,
        "steps": steps,
        "threads": threads,
        "contacts_per_particle": round(sim.contacts_per_particle(), 3),
        "candidates_per_particle": round(sim.nj.shape[0] / n, 3),
        "particle_steps_per_s": n * steps / best,
        # CPU time of this process: on a machine shared with other jobs this is the
        # undisturbed one-thread rate (for T threads it sums over threads)
        "particle_steps_per_cpu_s": n * steps / best_cpu,
        "particle_steps_per_s_median": n * steps / float(np.median(walls)),
        # CPU / wall time of the best repeat: ~threads when the threads really ran in
        # parallel, less when other jobs took the cores
        "cpu_per_wall": round(cpus[int(np.argmin(walls))] / best, 3),
        "loadavg_1min": round(max(load0, os.getloadavg()[0]), 2),
        "compile_s": round(compile_s, 3),
        "rebuilds": sim.n_rebuilds - rebuilds0,
        "dt": sim.dt,
        "cpu": cpu_model(),
        # the motion after the warm-up, to compare with another code's run (--vs-lammps)
        "pair_contacts_per_particle_after_warmup": round(2.0 * pairs / n, 3),
        "kinetic_after_warmup": ke,
    }, sim


def pass_times(sim: Simulation, steps: int) -> dict:
    """Nanoseconds per disc-step of each pass of a one-thread step (``--passes``).

    Runs ``steps`` steps of ``sim`` pass by pass from Python (walls and pair pass, disc pass,
    bodies: what :func:`dem._kernels.run_serial` does in one call) and times the two passes
    over the discs with ``perf_counter``; the cost of calling each on an empty range of discs
    is measured the same way and taken off. The median step is reported; the rest of a step
    (bodies, the checks) is what the whole step's time leaves. The energy terms of these steps
    are not closed: use ``sim`` for nothing else afterwards.
    """
    from dem import _kernels as K

    s = sim
    n = s.PS.shape[0]
    gx, gy = float(s.gravity[0]), float(s.gravity[1])
    zero = np.int64(0)

    def forces(lo, hi):
        K._force_passes(lo, hi, zero, s.dt, s.PS, s.FA, s.ws, s.wd, s.WI, s.WH, s.BP, s.BV, s.BI, s.VW, s.BF, s.LAW,
                        s.FLG, s.ACC, s.nstart, s.nj, s.HT, s.ni, s.F)

    def discs(lo, hi):
        K._disc_pass(lo, hi, zero, s.dt, gx, gy, s.PS, s.FA, s.invI, s.XR, s.nstart, s.cstart, s.cp, s.F, s.wd,
                     s.ACC)

    def clock(f, lo, hi):
        t0 = time.perf_counter()
        f(lo, hi)
        return time.perf_counter() - t0

    # an empty range: the calls' own cost (argument checks, dispatch)
    idle_f = float(np.median([clock(forces, zero, zero) for _ in range(200)]))
    idle_d = float(np.median([clock(discs, zero, zero) for _ in range(200)]))
    tf, td = [], []
    N = np.int64(n)
    for _ in range(max(1, steps)):
        s.BF[:] = 0.0
        s.ACC[0, 3:7] = 0.0
        tf.append(clock(forces, zero, N) - idle_f)
        td.append(clock(discs, zero, N) - idle_d)
        bd = K._bodies_step(s.dt, gx, gy, s.BP, s.BV, s.BI, s.BM, s.VL, s.VW, s.VR, s.BF, s.BFS, s.ACC)
        md = math.sqrt(s.ACC[0, 5])
        if K.needs_rebuild(md, bd, s.skin):
            s._rebuild()
    per = 1e9 / n
    return {"walls_and_pairs": round(float(np.median(tf)) * per, 2), "discs": round(float(np.median(td)) * per, 2),
            "call_overhead_us": round((idle_f + idle_d) * 1e6, 2)}


def bench(n: int, steps: int, threads: int = 1, seed: int = 0, warmup: int = 2000, repeats: int = 5,
          passes: bool = False) -> dict:
    """Time ``steps`` steps of the paper's law on a dense packing of ``n`` discs (best of ``repeats``).

    With ``passes`` (one thread only) the result also has ``ns_per_disc_step``: the whole
    step (from the best repeat) and each of its passes (:func:`pass_times`, ``steps`` more
    steps).
    """
    if passes and threads != 1:
        raise DEMError(f"--passes times the passes of one thread; run it with --threads 1 (not {threads})")
    t0 = time.perf_counter()
    st = dense_packing(n, rng=seed)
    t_pack = time.perf_counter() - t0
    res, sim = _time_engine(st, threads, steps, warmup, repeats)
    res["packing_s"] = round(t_pack, 3)
    if passes:
        res["ns_per_disc_step"] = {"step": round(1e9 / res["particle_steps_per_s"], 2), **pass_times(sim, steps)}
    return res


def lammps_twin(st: State) -> State:
    """The benchmark packing as a code without reference overlaps (LAMMPS) can run it.

    The same discs at the same places, every overlap elastic: the grown packing's own
    overlaps (0.2% of a pair's radii in the median, at most ~1.4%) at the paper's
    stiffness, so it is jammed under a pressure of tens of MPa rather than calm. It keeps
    its contacts (3.6-3.7 per disc over a timed run at N = 2,500). Scaling the overlaps
    down instead (shrinking each disc by its largest reference overlap, or all discs by
    98% of the mean overlap) unjams it: 0.05 and 2.2 contacts per disc.
    """
    d = st.discs
    return State(Discs.from_radii(d.xy.copy(), d.r.copy(), DENSITY), bodies=[b.copy() for b in st.bodies])


def _box_walls(st: State) -> list[Wall]:
    v = st.bodies[0].world_vertices()
    (x0, y0), (x1, y1) = v.min(axis=0), v.max(axis=0)
    return [Wall("x", lo=float(x0), hi=float(x1)), Wall("y", lo=float(y0), hi=float(y1))]


_LOOP = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def bench_lammps(st: State, dt: float, steps: int, warmup: int, repeats: int, processes: int = 1) -> dict:
    """Time LAMMPS on ``st`` like :func:`_time_engine`: a warm-up run, then ``repeats`` runs
    of ``steps``; the rate is of LAMMPS's own loop time (set-up and read-in not counted)."""
    law = paper_law()
    with tempfile.TemporaryDirectory(prefix="rodshear-bench-lammps-") as tmp:
        folder = Path(tmp)
        deck = write_deck(folder, st, law, dt=dt, n_steps=warmup, walls=_box_walls(st), dump_every=max(1, warmup),
                          thermo_every=max(1, warmup))
        text = deck.read_text() + "undump frames\n" + f"thermo {steps}\n" + f"run {steps}\n" * max(1, repeats)
        write_text(deck, text)
        log_text, _ = run_lmp(folder, deck.name, processes=processes, hint="use fewer discs or steps")
        frame = _parse_dump((folder / "dump.discs").read_text(), st.discs.n, st.discs.mass, st.discs.inertia, dt)[-1]
    loops = [(float(m[1]), int(m[2]), int(m[3]), int(m[4])) for m in _LOOP.finditer(log_text)]
    timed = loops[1:]
    if len(timed) != max(1, repeats) or any(k != steps or n != st.discs.n for _, _, k, n in timed):
        raise DEMError(f"LAMMPS's log does not show {max(1, repeats)} timed runs of {steps} steps with "
                       f"{st.discs.n} atoms after the warm-up (its loop lines: {loops}); see log.lammps")
    best = min(t for t, _, _, _ in timed)
    thermo = _parse_thermo(log_text)
    # the end of the warm-up run (the next run repeats that step in its first line)
    pairs = thermo["pair_contacts"][np.flatnonzero(thermo["step"] == warmup)[0]]
    return {
        "particle_steps_per_s": st.discs.n * steps / best,
        "particle_steps_per_s_median": st.discs.n * steps / float(np.median([t for t, _, _, _ in timed])),
        "processes": timed[0][1],
        "pair_contacts_per_particle_after_warmup": round(2.0 * float(pairs) / st.discs.n, 3),
        "kinetic_after_warmup": frame.kinetic_energy(),
        "version": log_text.splitlines()[0].strip(),
    }


def bench_vs_lammps(n: int, steps: int, threads: int = 1, seed: int = 0, warmup: int = 2000, repeats: int = 5,
                    processes: int = 1) -> dict:
    """:func:`bench` and :func:`bench_lammps` on :func:`lammps_twin` of the packing."""
    require_lammps()
    st = lammps_twin(dense_packing(n, rng=seed))
    res, _ = _time_engine(st, threads, steps, warmup, repeats)
    lmp = bench_lammps(st, res["dt"], steps, warmup, repeats, processes)
    res["lammps"] = lmp
    res["speedup_vs_lammps"] = round(res["particle_steps_per_s"] / lmp["particle_steps_per_s"], 3)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dem.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2500, help="number of discs")
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per repeat")
    ap.add_argument("--repeats", type=int, default=5, help="repeats; the best is reported")
    ap.add_argument("--warmup", type=int, default=2000, help="untimed steps before the timed ones")
    ap.add_argument("--threads", type=int, default=1, help="threads (numba OpenMP layer)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    ap.add_argument("--vs-lammps", action="store_true",
                    help="time LAMMPS (lmp) on the same state too (the packing without reference overlaps)")
    ap.add_argument("--lammps-np", type=int, default=1, help="MPI processes of the LAMMPS run (mpirun -np)")
    ap.add_argument("--passes", action="store_true",
                    help="also time the passes of a step (one thread): ns per disc-step of the walls and pair "
                         "pass and of the disc pass")
    args = ap.parse_args(argv)
    try:
        if args.vs_lammps:
            if args.passes:
                raise DEMError("--passes and --vs-lammps time different states; run them separately")
            res = bench_vs_lammps(args.n, args.steps, args.threads, args.seed, warmup=args.warmup,
                                  repeats=args.repeats, processes=args.lammps_np)
        else:
            res = bench(args.n, args.steps, args.threads, args.seed, warmup=args.warmup, repeats=args.repeats,
                        passes=args.passes)
    except DEMError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(res))
    else:
        print(f"N={res['n']} threads={res['threads']}: {res['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s, "
              f"{res['contacts_per_particle']:.2f} contacts/disc, compile+warm-up {res['compile_s']:.1f} s")
        if "ns_per_disc_step" in res:
            t = res["ns_per_disc_step"]
            print(f"ns per disc-step: step {t['step']:.1f} = walls and pairs {t['walls_and_pairs']:.1f} + discs "
                  f"{t['discs']:.1f} + the rest (bodies, checks)")
        if "lammps" in res:
            lmp = res["lammps"]
            print(f"LAMMPS on {lmp['processes']} process(es), same state: {lmp['particle_steps_per_s'] / 1e6:.1f} M "
                  f"particle-steps/s; rodshear is {res['speedup_vs_lammps']:.2f}x faster")
    return 0


if __name__ == "__main__":
    sys.exit(main())
