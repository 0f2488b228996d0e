"""Settling: from the photo's arrangement to equilibrium under gravity and the surcharge.

The rods are put in the model box where the photo shows them. Overlaps left by the
digitisation (between rods, and between a rod and a wall) become each contact's reference
overlap ``delta0`` so that they exert **no** force; ``delta0`` only relaxes as the contact
opens (see :class:`dem.model.ContactLaw`). The loading plate is put where a plate lowered
onto the top rods comes to rest. The rods first settle under gravity and the plate's weight
alone, so that the slack left by the digitisation closes under gentle forces (the full
surcharge would hurl the plate through it); then the surcharge is ramped on, and the run
ends when the assembly is in equilibrium:

    mean |unbalanced force on a disc| / mean |contact force| <= ``unbalanced_ratio``
    and the plate's net force / its load <= ``PLATE_FORCE_RATIO``, its speed < ``PLATE_SPEED``
    and no rod faster than ``MAX_DISC_SPEED``

(a criterion of the kind PFC2D's "mean unbalanced force ratio" uses), or fails with
:class:`SettleError` carrying the diagnostics and the last state.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem import io as dem_io
from dem.apparatus import GRAVITY, Apparatus
from dem.engine import Simulation
from dem.errors import DEMError
from dem.model import KIND_DISC_DISC, Contacts, ContactLaw, Discs, State

log = logging.getLogger(__name__)

#: A rod whose centre lies outside the box interior, or that overlaps a wall by more than
#: this fraction of its radius, is moved inside to touch the wall (reported); smaller wall
#: overlaps are kept as reference overlaps. Digitisation errors are a few % of r.
MOVE_INSIDE_FRACTION = 0.25
#: ... but a table whose rod centres lie more than max(one rod diameter, this fraction of
#: the box width) outside the box is refused: a table in mm or cm puts them
#: 100-1000x too far, digitisation only a fraction of a radius
OUTSIDE_MARGIN_WIDTH = 0.05
#: Plate equilibrium: net force on the plate / its load, and its speed (m/s). 1e-3 of the
#: load: the plate sums ~100 rod contacts whose individual forces fluctuate. The speed bound
#: is 1 um per 10 ms, far below the test's shear rate.
PLATE_FORCE_RATIO = 1e-3
PLATE_SPEED = 1e-4
#: Largest disc speed at equilibrium, m/s: without it a single rattler falling through a
#: pore hides in the mean unbalanced force (a rod falls at g * 0.5 ms = 5 mm/s within one
#: check interval, so 1 mm/s means nothing is falling).
MAX_DISC_SPEED = 1e-3
#: The plate has left the specimen (thrown off it, or fallen through rods pushed through
#: each other or out of the box) when it is this fraction of the specimen's height below
#: where it started (settling compacts a specimen by a few %), or this many large-rod
#: diameters above: settling stops there instead of running to its time limit.
PLATE_MAX_DROP_FRAC = 0.25
PLATE_MAX_RISE_D = 2.0
#: Longest gravity-only phase, s: long enough for rods to fall through digitisation gaps
#: (a 0.1 mm gap takes 4.5 ms at g) but not waiting for a rod rolling on a gentle slope,
#: which the model (no rolling resistance) lets roll until the surcharge jams it.
GRAVITY_PHASE_MAX_S = 0.02
#: Simulated time between equilibrium checks, s (a few hundred contact periods).
CHECK_INTERVAL_S = 5e-4
#: Work between checkpoints of a settling run, particle-steps: ~100 s of one core at the
#: engine's 20-26 M particle-steps/s. Counted in steps, not seconds, so that the
#: checkpoints (from which even an uninterrupted run restarts) fall on the same steps in
#: every run. The default specimen (563 rods, ~1.3 M steps) settles before the first one.
CHECKPOINT_PARTICLE_STEPS = 2.0e9
#: Tag of a settling checkpoint's metadata.
CHECKPOINT_TAG = "rodshear-settle-checkpoint-1"


class SettleError(DEMError):
    """Settling did not reach equilibrium; ``.state`` and ``.report`` say where it stopped."""

    def __init__(self, message: str, state: State | None = None, report: dict | None = None):
        # defaults let the error cross a process boundary (pickle rebuilds it from the message)
        super().__init__(message)
        self.state = state
        self.report = report or {}


@dataclass
class SettleResult:
    """Outcome of :func:`settle`.

    Attributes
    ----------
    state : State
        The settled state (discs, box halves, plate, contacts with their ``delta0``).
    report : dict
        Movement from the photo positions, remaining reference overlaps, packing
        fraction, coordination number, criterion values, time and steps.
    """

    state: State
    report: dict = field(default_factory=dict)


def _inside(xy: np.ndarray, r: np.ndarray, app: Apparatus) -> tuple[np.ndarray, np.ndarray]:
    """Move rods whose centre is outside the box, or that overlap a wall deeply, to touch it."""
    xy = xy.copy()
    lim = MOVE_INSIDE_FRACTION * r
    lo_x = np.where(r - xy[:, 0] > lim, r, xy[:, 0])
    hi_x = np.where(xy[:, 0] + r - app.width > lim, app.width - r, lo_x)
    y = np.where(r - xy[:, 1] > lim, r, xy[:, 1])
    moved = (hi_x != xy[:, 0]) | (y != xy[:, 1])
    xy[:, 0], xy[:, 1] = hi_x, y
    return xy, moved


def build_specimen(xy_m, r_m, app: Apparatus, *, surcharge_Pa: float, density: float = 2700.0,
                   ids=None, group=None, theta=None) -> tuple[State, dict]:
    """Discs where the photo shows them, the box halves, and the plate on the top rods.

    Parameters
    ----------
    xy_m : array_like of shape (N, 2)
        Rod centres in the physical frame, m.
    r_m : array_like of shape (N,)
        Model radii, m.
    app : Apparatus
    surcharge_Pa : float
        Surcharge, Pa; the plate carries ``surcharge_Pa * width`` N/m (not yet applied:
        :func:`settle` ramps it on).
    density : float
        Rod density, kg/m^3.
    ids, group, theta : array_like of shape (N,), optional
        Rod identifiers, size classes, initial angles (rad).

    Returns
    -------
    state : State
        Without reference overlaps yet (see :func:`reference_overlaps`).
    info : dict
        ``moved_inside`` (indices of rods brought inside), ``load_N_per_m``.
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    r = np.asarray(r_m, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] == 0:
        raise DEMError("the particle table is empty: no rods to settle; check the detection output")
    if r.shape != (xy.shape[0],) or not np.all(np.isfinite(r)) or r.min() <= 0:
        raise DEMError("rod radii must be finite and > 0 (m), one per rod")
    if not np.all(np.isfinite(xy)):
        raise DEMError("rod positions contain non-finite values; check the particle table")
    if 2 * r.max() >= app.width:
        raise DEMError(f"a rod of diameter {2 * r.max():.4g} m cannot fit a box {app.width:.4g} m wide; check the scale")
    fill = np.pi * np.sum(r**2) / (app.width * (app.top - app.plate_thickness))
    if fill > 0.9:
        raise DEMError(
            f"the rods cannot fit the box: their area is {fill:.0%} of the box below the plate's highest "
            "position; check the scale (px per cm) or raise apparatus.upper_height_m")
    # digitisation puts a rod at most a fraction of its radius beyond a wall; a centre far
    # outside is a table in other units or another frame
    margin = max(2.0 * float(r.max()), OUTSIDE_MARGIN_WIDTH * app.width)
    # (the box's height may be set from the rods, so only its width and floor bound them)
    far = (xy[:, 0] < -margin) | (xy[:, 0] > app.width + margin) | (xy[:, 1] < -margin)
    if np.any(far):
        raise DEMError(
            f"{int(far.sum())} of {len(r)} rod centres lie more than {margin * 100:.3g} cm outside the box "
            f"(0-{app.width:.4g} m wide, floor at 0): x spans {xy[:, 0].min():.4g}-{xy[:, 0].max():.4g} m, "
            f"y {xy[:, 1].min():.4g}-{xy[:, 1].max():.4g} m; positions must be in metres from the box's inner "
            "lower-left corner: check the table's units, the scale and apparatus.width_m")
    xy, moved = _inside(xy, r, app)
    if np.any(moved):
        log.warning("%d rods were partly outside the box and were moved inside", int(moved.sum()))
    load = surcharge_Pa * app.width
    bodies = app.bodies(xy, r, load=0.0)
    discs = Discs.from_radii(xy, r, density, ids=ids, group=group, theta=theta)
    return State(discs=discs, bodies=bodies), {"moved_inside": np.flatnonzero(moved), "load_N_per_m": load}


def reference_overlaps(state: State, law: ContactLaw) -> State:
    """The same state with every current overlap stored as the contact's ``delta0``.

    The contact geometry is the engine's own (:meth:`Simulation.contact_forces`), so disc–
    disc, disc–edge and disc–corner overlaps are found exactly as the kernels see them.
    """
    probe = Simulation(state, law, gravity=(0.0, 0.0))
    cf = probe.contact_forces()
    keep = cf.delta > 0
    contacts = Contacts(kind=cf.kind[keep], i=cf.i[keep], j=cf.j[keep], feature=cf.feature[keep],
                        shear=np.zeros(int(keep.sum())), delta0=cf.delta[keep])
    out = state.copy()
    out.contacts = contacts
    return out


def unbalanced_ratio(sim: Simulation, mass: np.ndarray, gravity=(0.0, -GRAVITY)) -> tuple[float, float]:
    """Mean unbalanced disc force / mean contact force, and the mean contact force (N/m).

    ``mass`` (kg/m) is indexed like the state's discs (fixed discs are not in the model).
    """
    cf = sim.contact_forces()
    n = sim.n_discs
    net = np.zeros((n, 2))
    np.add.at(net, cf.i, cf.force)
    dd = cf.kind == KIND_DISC_DISC
    np.add.at(net, cf.j[dd], -cf.force[dd])
    net += np.asarray(mass)[:, None] * np.asarray(gravity)[None, :]
    fmag = np.hypot(cf.force[:, 0], cf.force[:, 1])
    if cf.n == 0 or fmag.mean() == 0:
        return math.inf, 0.0
    return float(np.hypot(net[:, 0], net[:, 1]).mean() / fmag.mean()), float(fmag.mean())


def _movement_report(xy0: np.ndarray, xy1: np.ndarray, r: np.ndarray) -> dict:
    d = np.hypot(*(xy1 - xy0).T)
    dr = d / r
    return {
        "mean_mm": float(d.mean() * 1e3), "p95_mm": float(np.percentile(d, 95) * 1e3), "max_mm": float(d.max() * 1e3),
        "mean_radii": float(dr.mean()), "p95_radii": float(np.percentile(dr, 95)), "max_radii": float(dr.max()),
    }


def packing_report(state: State, sim: Simulation, app: Apparatus) -> dict:
    """Packing fraction below the plate and coordination numbers of a state."""
    d = state.discs
    plate = state.bodies[state.body_index("plate")]
    bottom = float(plate.world_vertices()[:, 1].min())
    fraction = float(np.pi * np.sum(d.r**2) / (app.width * bottom))
    cf = sim.contact_forces()
    touching = cf.fn > 0
    dd = (cf.kind == KIND_DISC_DISC) & touching
    count = np.bincount(cf.i[dd], minlength=d.n) + np.bincount(cf.j[dd], minlength=d.n)
    z_all = float(count.mean())
    walls = np.bincount(cf.i[(cf.kind != KIND_DISC_DISC) & touching], minlength=d.n)
    z_total = count + walls
    # mechanical coordination: rattlers (fewer than 2 force-carrying contacts) left out
    carrying = z_total >= 2
    z_mech = float(z_total[carrying].mean()) if np.any(carrying) else 0.0
    return {"packing_fraction": fraction, "coordination_disc_disc": z_all, "coordination_mechanical": z_mech,
            "rattlers": int((~carrying).sum()), "specimen_height_m": bottom}


def _settle_key(state: State, law: ContactLaw, dt: float, threads: int, *numbers) -> str:
    """Digest of what a settling run starts from (a checkpoint of other inputs is not resumed)."""
    h = hashlib.sha256(dem_io.state_digest(state).encode())
    h.update(np.ascontiguousarray(law.table()).tobytes())
    h.update(json.dumps([dt, threads, *numbers]).encode())
    return h.hexdigest()


def settle(xy_m, r_m, app: Apparatus, law: ContactLaw, *, surcharge_Pa: float = 49.0e3, density: float = 2700.0,
           ids=None, group=None, theta=None, gravity: float = GRAVITY, dt: float | None = None,
           unbalanced_tol: float = 1e-4, max_time_s: float = 2.0, ramp_time_s: float = 0.02, threads: int = 1,
           progress=None, checkpoint=None, resume: bool = False,
           checkpoint_particle_steps: float = CHECKPOINT_PARTICLE_STEPS) -> SettleResult:
    """Bring the photo's arrangement to equilibrium without spurious repulsion.

    Parameters
    ----------
    xy_m : array_like of shape (N, 2)
        Rod centres from the photo, physical frame, m.
    r_m : array_like of shape (N,)
        Model radii, m.
    app : Apparatus
        Box and plate dimensions.
    law : ContactLaw
        Contact law (disc–disc, disc–box, disc–plate parameters).
    surcharge_Pa : float
        Surcharge on the specimen, Pa (the plate load is ``surcharge_Pa * width`` N/m).
    density : float
        Rod density, kg/m^3.
    ids, group, theta : array_like, optional
        Rod identifiers, size classes, initial angles (rad).
    gravity : float
        Gravitational acceleration, m/s^2 (acts along -y).
    dt : float, optional
        Time step, s (default: the engine's safe step).
    unbalanced_tol : float
        Equilibrium threshold of the mean unbalanced force ratio.
    max_time_s : float
        Simulated time allowed, s.
    ramp_time_s : float
        Time over which the surcharge is ramped on linearly, s.
    threads : int
        Numba threads.
    progress : callable, optional
        ``progress(fraction_of_max_time)`` where the run starts, then after every check.
    checkpoint : str or Path, optional
        Checkpoint file (``.npz``). Every ``checkpoint_particle_steps`` of work the state is
        saved there (the one before kept as ``*.prev.npz``) and the run continues from the
        saved state, so that a resumed run and an uninterrupted one agree bit for bit. Both
        are removed when settling ends.
    resume : bool
        Continue from ``checkpoint`` when it holds a sound checkpoint of these same inputs
        (a damaged one is refused and the previous one used; one of other inputs is ignored).
    checkpoint_particle_steps : float
        Particle-steps (discs x steps) between checkpoints.

    Returns
    -------
    SettleResult

    Raises
    ------
    SettleError
        Equilibrium not reached in ``max_time_s`` (with the last state and diagnostics).
    dem.errors.BlowUpError
        The run blew up (which would mean the reference overlaps failed).
    """
    t_wall = time.perf_counter()
    state, info = build_specimen(xy_m, r_m, app, surcharge_Pa=surcharge_Pa, density=density, ids=ids,
                                 group=group, theta=theta)
    xy_photo = np.asarray(xy_m, dtype=np.float64)
    state = reference_overlaps(state, law)
    d0 = state.contacts.delta0
    r = state.discs.r
    initial_overlaps = {"count": int(d0.size), "max_m": float(d0.max()) if d0.size else 0.0,
                        "max_radii": float((d0 / r[state.contacts.i]).max()) if d0.size else 0.0}
    g = (0.0, -float(gravity))
    sim = Simulation(state, law, gravity=g, dt=dt, threads=threads)
    plate = sim.body_index("plate")
    load = info["load_N_per_m"]
    plate_mass = state.bodies[plate].mass
    n_check = max(1, int(round(CHECK_INTERVAL_S / sim.dt)))
    ratio = plate_ratio = plate_speed = math.inf
    history = []
    vmax = 0.0
    converged = False
    ramp_start = None  # phase 1: gravity and the plate's weight only, until at rest
    key = _settle_key(state, law, sim.dt, threads, surcharge_Pa, unbalanced_tol, max_time_s, ramp_time_s, gravity)
    checks_per_checkpoint = max(1, int(math.ceil(checkpoint_particle_steps / (state.discs.n * n_check))))
    n_checks = 0
    plate_y0 = float(sim.body_pose(plate)[0][1])
    height0 = float(np.max(state.discs.xy[:, 1] + r))
    escaped = None
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        loaded = None
        if resume:
            loaded = dem_io.load_checkpoint(checkpoint, lambda ld: None if ld.metadata.get("tag") == CHECKPOINT_TAG
                                            and ld.metadata.get("key") == key else "it belongs to other inputs",
                                            what="settling")
        if loaded is None:
            dem_io.remove_checkpoints(checkpoint)
        else:
            meta = loaded.metadata
            ramp_start, vmax, n_checks = meta["ramp_start"], meta["vmax"], meta["n_checks"]
            plate_y0, height0 = meta.get("plate_y0", plate_y0), meta.get("height0", height0)
            history = [tuple(h) for h in meta["history"]]
            sim = Simulation(loaded.state, law, gravity=g, dt=dt, threads=threads)
            log.info("settling resumes from %s at t = %.4g s", checkpoint, sim.time)
    if progress is not None:  # where this run starts: 0, or a resumed settling's checkpoint
        progress(min(1.0, sim.time / max_time_s))
    while sim.time < max_time_s:
        if ramp_start is None:
            f = 0.0
        elif ramp_time_s > 0:
            f = min(1.0, (sim.time + n_check * sim.dt - ramp_start) / ramp_time_s)
        else:
            f = 1.0
        sim.set_body_load(plate, force=(0.0, -f * load))
        sim.body_forces(average=True, reset=True)
        sim.run(n_steps=n_check)
        speed = float(np.hypot(*sim.velocities().T).max())
        vmax = max(vmax, speed)
        ratio, _ = unbalanced_ratio(sim, state.discs.mass, g)
        fb = sim.body_forces(average=True)[plate]
        weight_and_load = f * load + plate_mass * gravity
        plate_ratio = abs(fb[1] - weight_and_load) / weight_and_load
        plate_speed = float(np.hypot(*sim.body_velocity(plate)[0]))
        history.append((sim.time, f, ratio, plate_ratio, plate_speed, speed))
        if progress is not None:
            progress(min(1.0, sim.time / max_time_s))
        y_plate = float(sim.body_pose(plate)[0][1])
        if plate_y0 - y_plate > PLATE_MAX_DROP_FRAC * height0 or y_plate - plate_y0 > PLATE_MAX_RISE_D * 2 * r.max():
            way = f"fell by {(plate_y0 - y_plate) * 1e3:.3g}" if y_plate < plate_y0 else f"rose by {(y_plate - plate_y0) * 1e3:.3g}"
            escaped = (f"the plate left the specimen at t = {sim.time:.3g} s: it {way} mm (the specimen is "
                       f"{height0 * 1e3:.3g} mm high) and moves at {plate_speed:.3g} m/s; the specimen collapsed, or rods "
                       "were pushed through each other or out of the box: check the particle table (rods that do "
                       "not fill the box's width, overlaps, rods outside the box, a tilted photo)")
            break
        at_rest = (ratio <= unbalanced_tol and plate_ratio <= PLATE_FORCE_RATIO and plate_speed < PLATE_SPEED
                   and speed < MAX_DISC_SPEED)
        if ramp_start is None and (at_rest or sim.time >= GRAVITY_PHASE_MAX_S):
            ramp_start = sim.time
        elif f >= 1.0 and at_rest:
            converged = True
            break
        n_checks += 1
        if checkpoint is not None and n_checks % checks_per_checkpoint == 0:
            meta = {"tag": CHECKPOINT_TAG, "key": key, "ramp_start": ramp_start, "vmax": vmax, "n_checks": n_checks,
                    "plate_y0": plate_y0, "height0": height0, "history": [list(h) for h in history]}
            dem_io.save_checkpoint(checkpoint, sim.state, law=law, metadata=meta)
            # continue from the saved state, exactly as a resumed run does (same lists, same sums)
            sim = Simulation(dem_io.read_state_file(checkpoint).state, law, gravity=g, dt=dt, threads=threads)
    if checkpoint is not None:
        dem_io.remove_checkpoints(checkpoint)
    final = sim.state
    remaining = final.contacts.delta0 > 0
    report = {
        "converged": converged,
        "criterion": {"unbalanced_ratio": ratio, "unbalanced_tol": unbalanced_tol, "plate_force_ratio": plate_ratio,
                      "plate_force_tol": PLATE_FORCE_RATIO, "plate_speed_m_per_s": plate_speed,
                      "plate_speed_tol": PLATE_SPEED, "max_disc_speed_m_per_s": speed,
                      "max_disc_speed_tol": MAX_DISC_SPEED},
        "n_rods": int(final.discs.n),
        "moved_inside": [int(k) for k in info["moved_inside"]],
        "movement": _movement_report(xy_photo, final.discs.xy, r),
        "initial_overlaps": initial_overlaps,
        "remaining_overlaps": {
            "count": int(remaining.sum()),
            "max_m": float(final.contacts.delta0[remaining].max()) if remaining.any() else 0.0,
            "mean_m": float(final.contacts.delta0[remaining].mean()) if remaining.any() else 0.0,
        },
        "max_speed_m_per_s": vmax,
        "load_N_per_m": load,
        "time_s": sim.time, "steps": sim.step, "dt_s": sim.dt,
        "wall_time_s": time.perf_counter() - t_wall,
        "history": history,
    }
    report.update(packing_report(final, sim, app))
    if escaped is not None:
        report["escaped"] = escaped
        raise SettleError(escaped, final, report)
    if not converged:
        raise SettleError(
            f"settling did not reach equilibrium in {max_time_s:g} s of simulated time (unbalanced ratio {ratio:.2e} "
            f"> {unbalanced_tol:g}, plate force ratio {plate_ratio:.2e}, plate speed {plate_speed:.2e} m/s, fastest rod {speed:.2e} m/s); "
            "raise settle.max_time_s or relax settle.unbalanced_ratio",
            final, report)
    return SettleResult(final, report)
