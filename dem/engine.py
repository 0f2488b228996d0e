"""The DEM step loop: :class:`Simulation` runs a :class:`dem.model.State` under a contact law.

A simulation owns compiled-kernel arrays in its own (cell-sorted) particle order and
keeps the user's order at its interface: everything it returns (``state``,
``contact_forces()``, ...) is indexed like ``State.discs`` and ``State.bodies``.

Typical use::

    sim = Simulation(state, law, gravity=(0.0, -9.81))
    sim.run(n_steps=10_000, callbacks=[(1000, recorder)])
    sim.set_body_velocity("lower_box", (1e-3, 0.0))
    sim.run(until_time=1.0)
    fx, fy, torque = sim.body_forces()[sim.body_index("lower_box")]
    state = sim.state            # a synchronised snapshot to save

Physics: symplectic Euler (velocity, then position) for discs and free bodies; contacts
as documented in :class:`dem.model.ContactLaw`; neighbour lists with a Verlet skin,
rebuilt when the largest displacement since the last build exceeds half the skin (for
disc pairs) or the skin minus the largest body displacement (for disc-wall candidates).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, Iterable

import numba
import numpy as np

from dem import _kernels as K
from dem import config
from dem.errors import BlowUpError, DEMError, UnstableTimeStepError
from dem.model import (
    KIND_DISC_DISC,
    MOTION_CODES,
    MOTION_FREE,
    ContactLaw,
    Contacts,
    State,
)

log = logging.getLogger(__name__)

Callback = Callable[["Simulation"], None]


# --------------------------------------------------------------------------------------
# Time step
# --------------------------------------------------------------------------------------
def _dt_crit_1dof(k: float, c: float, m: float) -> float:
    """Critical step of m x'' + c x' + k x = 0 under symplectic Euler, s."""
    if k <= 0.0:
        return math.inf if c <= 0.0 else 2.0 * m / c
    w = math.sqrt(k / m)
    z = c / (2.0 * math.sqrt(k * m))
    return (2.0 / w) * (math.sqrt(1.0 + z * z) - z)


def contact_time_step_limit(state: State, law: ContactLaw) -> tuple[float, str]:
    """Single-contact critical step over the contact types present, and which one sets it.

    Uses the lightest mobile disc: reduced mass ``m/2`` for disc pairs and ``m`` against a
    wall (rigid), and in the tangential direction the contact-point mass of a solid disc,
    ``m/3`` (``1/m + r^2/I = 3/m``), halved for a pair.

    Returns
    -------
    dt : float
        Critical step, s.
    why : str
        The contact type and direction that set it.
    """
    d = state.discs
    mob = ~d.fixed
    if not np.any(mob):
        return math.inf, "no mobile discs"
    k = int(np.argmin(np.where(mob, d.mass, np.inf)))
    m = float(d.mass[k])
    mt = 1.0 / (1.0 / m + d.r[k] ** 2 / d.inertia[k])
    cands = [(0, m / 2.0, mt / 2.0)]
    for ct in sorted({b.contact_type for b in state.bodies}):
        cands.append((ct, m, mt))
    best, why = math.inf, ""
    names = ("disc-disc", "disc-box", "disc-plate")
    for ct, mn, mtt in cands:
        p = law.params(ct)
        for dirn, kk, cc, mm in (("normal", p.kn, p.eta_n, mn), ("tangential", p.ks, p.eta_s, mtt)):
            dtc = _dt_crit_1dof(kk, cc, mm)
            if dtc < best:
                best, why = dtc, f"{dirn} spring+dashpot of {names[ct]} contacts"
    return best, why


def _choose_dt(state: State, law: ContactLaw, dt: float | None) -> float:
    try:
        from dem import materials
    except ImportError:  # pragma: no cover - materials is part of the package
        materials = None
    if materials is not None and hasattr(materials, "stable_time_step"):
        try:
            if dt is None:
                dt_safe, report = materials.stable_time_step(law, discs=state.discs)
                log.info("time step %.3g s (%s)", dt_safe, report.summary())
                return float(dt_safe)
            materials.check_time_step(dt, law, discs=state.discs)
            return float(dt)
        except ArithmeticError:
            # e.g. a law without tangential spring; the local single-contact bound still applies
            log.debug("dem.materials could not estimate the step; using the single-contact bound")
    lim, why = contact_time_step_limit(state, law)
    if dt is None:
        return config.DT_SAFETY * lim
    if not (dt > 0 and math.isfinite(dt)):
        raise DEMError(f"time step dt must be positive and finite (s), got {dt!r}; omit it to get a safe step")
    if dt > lim:
        raise UnstableTimeStepError(
            f"time step dt={dt:.3g} s is above the stable limit {lim:.3g} s set by the {why}; "
            f"use dt <= {config.DT_SAFETY * lim:.3g} s or omit dt")
    return float(dt)


# --------------------------------------------------------------------------------------
# Read-out containers
# --------------------------------------------------------------------------------------
@dataclass
class ContactForces:
    """Touching contacts of the current state (C contacts).

    Forces are those the contact law gives at the current state (positions, velocities,
    stored tangential springs), i.e. what the next step sees before it advances the
    springs. All arrays are indexed in the user's order.

    Attributes
    ----------
    kind : ndarray of shape (C,), int64
        0 disc–disc, 1 disc–edge, 2 disc–corner.
    i : ndarray of shape (C,), int64
        Disc index.
    j : ndarray of shape (C,), int64
        Other disc (kind 0) or body index (kinds 1, 2).
    feature : ndarray of shape (C,), int64
        Edge or vertex index within the body, -1 for disc–disc.
    point : ndarray of shape (C, 2)
        Contact point, m (disc–disc: on the line of centres at ``r_i - delta/2`` from
        disc i; disc–wall: the closest point of the wall).
    normal : ndarray of shape (C, 2)
        Unit normal pointing towards disc i.
    fn : ndarray of shape (C,)
        Normal force on disc i along ``normal``, N/m (>= 0 with limit_damping).
    ft : ndarray of shape (C,)
        Tangential force on disc i along ``t = (-n_y, n_x)``, N/m.
    force : ndarray of shape (C, 2)
        Total contact force on disc i, N/m (minus that on j / the body).
    delta : ndarray of shape (C,)
        Overlap, m.
    delta0 : ndarray of shape (C,)
        Reference overlap, m.
    branch_i : ndarray of shape (C, 2)
        Vector from the centre of disc i to the contact point, m.
    branch_j : ndarray of shape (C, 2)
        Vector from the centre of disc j (disc–disc) or the body origin to the contact
        point, m.
    """

    kind: np.ndarray
    i: np.ndarray
    j: np.ndarray
    feature: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    fn: np.ndarray
    ft: np.ndarray
    force: np.ndarray
    delta: np.ndarray
    delta0: np.ndarray
    branch_i: np.ndarray
    branch_j: np.ndarray

    @property
    def n(self) -> int:
        """Number of contacts."""
        return int(self.kind.shape[0])


# --------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------
class Simulation:
    """Run a DEM state forward in time.

    Parameters
    ----------
    state : State
        Discs, bodies, stored contact history and energy ledger. Copied: the simulation
        never changes the object passed in; read ``sim.state`` for the current one.
    law : ContactLaw
        Contact parameters per contact type and law options.
    gravity : tuple of 2 float
        Gravitational acceleration, m/s² (physical frame, y up).
    dt : float, optional
        Time step, s. Default: the safe step of :func:`dem.materials.stable_time_step`.
        A step above the stable limit raises :class:`dem.errors.UnstableTimeStepError`.
    skin : float, optional
        Verlet skin of the neighbour lists, m. Default ``config.SKIN_FRACTION * r_min``.
    threads : int
        Threads for the step kernel (numba OpenMP layer). 1 runs the serial kernel.
    energy_warn : float
        Relative energy-balance error above which :meth:`check_energy` warns.
    """

    def __init__(self, state: State, law: ContactLaw, gravity=(0.0, -9.81), dt: float | None = None,
                 skin: float | None = None, threads: int = 1, energy_warn: float = config.ENERGY_WARN_REL):
        if not isinstance(state, State):
            raise DEMError("Simulation needs a dem.model.State")
        if not isinstance(law, ContactLaw):
            raise DEMError("Simulation needs a dem.model.ContactLaw as law")
        if state.discs.n == 0:
            raise DEMError("the state has no discs; add discs before simulating")
        self._state = state.copy()
        self.law = law
        self.gravity = np.array(gravity, dtype=np.float64).reshape(2)
        self.dt = _choose_dt(self._state, law, dt)
        rmin = float(self._state.discs.r.min())
        self.skin = float(config.SKIN_FRACTION * rmin if skin is None else skin)
        if not self.skin > 0:
            raise DEMError(f"skin must be > 0 m, got {self.skin}")
        self.energy_warn = float(energy_warn)
        self._warned_error = 0.0
        #: spins a thread waits for the others at the start of a run (config.RENDEZVOUS_SPINS)
        self.rendezvous_spins = int(config.RENDEZVOUS_SPINS)
        self._vmax2 = (config.BLOWUP_STEP_FRACTION * rmin / self.dt) ** 2
        req = max(1, int(threads))
        self.threads = max(1, min(req, numba.config.NUMBA_NUM_THREADS,
                                  self._state.discs.n // config.MIN_DISCS_PER_THREAD))
        if self.threads != req:
            log.info("using %d thread(s) instead of %d (cores available / discs per thread)", self.threads, req)
        self.n_rebuilds = 0
        self._setup_arrays()
        self._rebuild(first=True)
        led = self._state.energy
        if led.initial_mechanical is None:
            t = self.energy_terms()
            led.initial_mechanical = t["kinetic"] + t["strain"] + t["potential"]
            led.initial_potential = t["potential"]
            led.initial_stored = t["kinetic"] + t["strain"]
            led.initial_tangential = t["strain_tangential"]

    # ---------------------------------------------------------------- set-up
    def _setup_arrays(self):
        st = self._state
        d = st.discs
        n = d.n
        PS = np.zeros((n, 8))
        PS[:, 0:2] = d.xy
        PS[:, 2:4] = d.v
        PS[:, 4] = d.omega
        PS[:, 5] = d.r
        PS[:, 6] = d.theta
        mob = ~d.fixed
        PS[mob, 7] = 1.0 / d.mass[mob]
        self.PS = PS
        self.invI = np.where(mob, 1.0 / d.inertia, 0.0)
        self.perm = np.arange(n, dtype=np.int64)
        self.FA = np.zeros((n, K.NFA))
        nb = len(st.bodies)
        self.BP = np.zeros((nb, 3))
        self.BV = np.zeros((nb, 3))
        self.BI = np.zeros((nb, 8), np.int64)
        self.BM = np.zeros((nb, 7))
        nv = sum(b.vertices.shape[0] for b in st.bodies)
        self.VL = np.zeros((nv, 2))
        v0 = 0
        for k, b in enumerate(st.bodies):
            m = b.vertices.shape[0]
            self.VL[v0:v0 + m] = b.vertices
            self.BP[k] = (b.position[0], b.position[1], b.angle)
            self.BV[k] = (b.velocity[0], b.velocity[1], b.omega)
            self.BI[k] = (MOTION_CODES[b.motion], b.contact_type, int(b.closed), v0, m,
                          int(b.dof[0]), int(b.dof[1]), int(b.dof[2]))
            if b.motion == MOTION_FREE:
                self.BM[k] = (1.0 / b.mass, 1.0 / b.inertia, b.mass, b.force[0], b.force[1], b.torque,
                              1.0 if b.gravity else 0.0)
            else:
                self.BM[k] = (0.0, 0.0, b.mass, b.force[0], b.force[1], b.torque, 0.0)
            v0 += m
        self.VW = np.zeros((nv, K.NVW))
        K.update_world_vertices(self.BP, self.BI, self.VL, self.VW)
        self.VR = self.VW.copy()
        # padded per thread: threads writing their own body forces must not share cache lines
        self.BF = np.zeros((self.threads, nb + (config.BODY_FORCE_PAD if self.threads > 1 else 0), K.NBF))
        self.BFS = np.zeros((nb, 4))
        # per-thread rows of accumulators 128 bytes apart (NACC used of 2 NACC): two
        # threads must never write into one cache line (see config.BODY_FORCE_PAD)
        self.ACC = np.zeros((self.threads, 2 * K.NACC))
        self.LAW = law_table = self.law.table()
        self.FLG = self.law.flags()
        self._law_table = law_table
        # empty "old" lists for the first build
        self.nstart = np.zeros(n + 1, np.int64)
        self.nj = np.zeros(0, np.int32)
        self.HT = np.zeros((K.NH, 0))
        self.ws = np.zeros(n + 1, np.int64)
        self.wd = np.zeros(0, np.int64)
        self.WI = np.zeros((0, K.NWI), np.int64)
        self.WH = np.zeros((0, K.NWH))
        self.chunks = np.array([0, n], np.int64)

    @property
    def H(self) -> np.ndarray:
        """The pair history as (P, NH) rows: a view of ``HT``, so writes into it reach the kernels."""
        return self.HT.T

    def _rebuild(self, first: bool = False):
        rmax = float(self.PS[:, 5].max())
        cell = 2.0 * rmax + self.skin
        order, cstart, ncx, ncy, x0, y0 = K.cell_order(self.PS, cell)
        self.PS = np.ascontiguousarray(self.PS[order])
        self.invI = np.ascontiguousarray(self.invI[order])
        self.perm = np.ascontiguousarray(self.perm[order])
        # the first build has no old lists: old index -1 marks "no carry-over"
        ordr = order if not first else np.full_like(order, -1)
        if first:
            self.nstart = np.zeros(order.shape[0] + 1, np.int64)
            self.ws = np.zeros(order.shape[0] + 1, np.int64)
        self.nstart, self.nj, self.HT = K.build_pairs(self.PS, np.where(ordr < 0, 0, ordr), cstart, ncx, ncy, x0,
                                                      y0, cell, self.skin, self.nstart, self.nj, self.HT)
        self.ni, self.cstart, self.cp = K.pair_index(self.nstart, self.nj)
        # one column more: the zero pair the disc pass reads past the end of a row
        self.F = np.zeros((K.NF, self.nj.shape[0] + 1))
        self.ws, self.WI, self.WH = K.build_walls(self.PS, ordr, self.skin, self.BI, self.VW, self.ws, self.WI,
                                                  self.WH)
        self.wd = K.wall_discs(self.ws)
        if first:
            self._import_contacts(self._state.contacts)
        self.XR = np.ascontiguousarray(self.PS[:, 0:2])
        self.VR = self.VW.copy()
        self.FA[:] = 0.0
        self._set_chunks()
        self.n_rebuilds += 1

    def _set_chunks(self):
        n = self.PS.shape[0]
        T = self.threads
        if T == 1:
            self.chunks = np.array([0, n], np.int64)
            return
        # balance rows by their work: one unit per disc and per candidate pair, and
        # config.WALL_CANDIDATE_COST units per disc-wall candidate
        cost = np.cumsum(1.0 + np.diff(self.nstart) + config.WALL_CANDIDATE_COST * np.diff(self.ws))
        targets = cost[-1] * np.arange(1, T) / T
        cuts = np.searchsorted(cost, targets) + 1
        self.chunks = np.concatenate([[0], cuts, [n]]).astype(np.int64)

    def _import_contacts(self, c: Contacts):
        if c.n == 0:
            return
        inv = np.empty_like(self.perm)
        inv[self.perm] = np.arange(self.perm.shape[0])
        n = self.perm.shape[0]
        if np.any(c.i >= n) or np.any((c.kind == KIND_DISC_DISC) & (c.j >= n)):
            raise DEMError("State.contacts refers to discs that do not exist; rebuild the contacts for these discs")
        a = inv[c.i]
        other = np.where(c.kind == KIND_DISC_DISC, inv[np.where(c.kind == KIND_DISC_DISC, c.j, 0)], c.j)
        s = c.shear.copy()
        dd = c.kind == KIND_DISC_DISC
        swap = dd & (a > other)
        a2 = np.where(swap, other, a)
        o2 = np.where(swap, a, other)
        s[swap] = -s[swap]
        II = np.ascontiguousarray(np.stack([c.kind, a2, o2, c.feature], axis=1).astype(np.int64))
        RR = np.ascontiguousarray(np.stack([s, c.delta0], axis=1))
        missing = K.import_history(self.nstart, self.nj, self.H, self.ws, self.WI, self.WH, II, RR)
        if missing:
            log.debug("%d stored contacts are out of range and were dropped", missing)

    # ---------------------------------------------------------------- running
    def run(self, n_steps: int | None = None, until_time: float | None = None,
            callbacks: Iterable[tuple[int, Callback]] = (), progress=None) -> "Simulation":
        """Advance the simulation.

        Parameters
        ----------
        n_steps : int, optional
            Number of steps.
        until_time : float, optional
            Run until this simulated time, s (instead of ``n_steps``).
        callbacks : iterable of (int, callable)
            ``(every, fn)``: ``fn(sim)`` is called after every ``every`` steps (counted
            on the global step number), e.g. recorders and checkpoints.
        progress : callable, optional
            ``progress(steps_done_in_this_run)`` after each compiled chunk (for a CLI bar).

        Returns
        -------
        Simulation
            self.

        Raises
        ------
        BlowUpError
            Velocities became non-finite or absurd; ``sim.state`` holds the last state.
        """
        if (n_steps is None) == (until_time is None):
            raise DEMError("give exactly one of n_steps or until_time")
        if until_time is not None:
            n_steps = max(0, int(math.ceil((until_time - self._state.time) / self.dt - 1e-9)))
        n_steps = int(n_steps)
        if n_steps < 0:
            raise DEMError(f"n_steps must be >= 0, got {n_steps}")
        cbs = [(int(e), f) for e, f in callbacks]
        for e, _ in cbs:
            if e < 1:
                raise DEMError("callback interval must be >= 1 step")
        if self.threads > 1:
            numba.set_num_threads(self.threads)
        done = 0
        gx, gy = float(self.gravity[0]), float(self.gravity[1])
        while done < n_steps:
            chunk = n_steps - done
            for e, _ in cbs:
                chunk = min(chunk, e - self._state.step % e)
            nd, status = self._kernel(chunk, gx, gy)
            done += nd
            self._state.step += nd
            self._state.time += nd * self.dt
            self._collect()
            if status == 2 or not np.all(np.isfinite(self.BV)):
                raise BlowUpError(
                    f"DEM blew up at t={self._state.time:.6g} s (step {self._state.step}): a disc moved more than "
                    f"{config.BLOWUP_STEP_FRACTION} r_min in one step; reduce dt (now {self.dt:.3g} s) or check overlaps")
            free = self.BI[:, 0] == MOTION_CODES[MOTION_FREE]
            speed2 = self.BV[:, 0] ** 2 + self.BV[:, 1] ** 2
            if np.any(free & (speed2 > self._vmax2)):
                # a free body this fast has been thrown off the discs or is falling through
                # them: as much a blow-up as a disc this fast
                b = int(np.argmax(np.where(free, speed2, -1.0)))
                raise BlowUpError(
                    f"DEM blew up at t={self._state.time:.6g} s (step {self._state.step}): the {self.body_names[b]} "
                    f"moves at {math.sqrt(speed2[b]):.3g} m/s, more than {config.BLOWUP_STEP_FRACTION} r_min per step; "
                    "it has been thrown off the rods or fell through them: check the initial overlaps and positions")
            if status == 1:
                self._rebuild()
            for e, f in cbs:
                if self._state.step % e == 0:
                    f(self)
            if progress is not None:
                progress(done)
        if n_steps > 0:
            e = self.energy()
            # warn when the error first passes the threshold, then only when it doubles
            if e["error_rel"] > self.energy_warn and e["error_rel"] > 2.0 * self._warned_error:
                from dem.energy import warn_if_unbalanced

                warn_if_unbalanced(e, self.energy_warn)
                self._warned_error = e["error_rel"]
        return self

    def _kernel(self, nsteps, gx, gy):
        args = (nsteps, self.dt, gx, gy, self.skin, self._vmax2, self.PS, self.FA, self.invI, self.XR, self.nstart,
                self.nj, self.HT, self.ni, self.cstart, self.cp, self.F, self.ws, self.wd, self.WI, self.WH, self.BP,
                self.BV, self.BI, self.BM, self.VL, self.VW, self.VR, self.BF, self.BFS, self.LAW, self.FLG, self.ACC)
        ran = False
        if self.threads > 1:
            nd, status = K.run_parallel(*args, self.chunks, self.rendezvous_spins)
            ran = status != 3
            if not ran:
                # the threads did not all start (nothing was changed): these steps on one thread
                log.warning("the %d numba threads did not start together; running these steps on one thread",
                            self.threads)
                self.ACC[0, 5] = self.ACC[:, 5].max()
                self.ACC[1:, 3:7] = 0.0
        if not ran:
            nd, status = K.run_serial(*args)
        # the energy terms the next step would book first (see dem._kernels, PENDING)
        K.close_pending(self.dt, self.PS, self.nstart, self.nj, self.HT, self.ws, self.WI, self.WH, self.BP, self.BV,
                        self.BI, self.VW, self.FLG, self.ACC)
        return nd, status

    def _collect(self):
        led = self._state.energy
        led.work_external += float(self.ACC[:, 0].sum())
        led.dissipated_viscous += float(self.ACC[:, 1].sum())
        led.slip_estimate += float(self.ACC[:, 2].sum())
        led.tangential_input += float(self.ACC[:, 7].sum())
        self.ACC[:, 0:3] = 0.0
        self.ACC[:, 7] = 0.0

    # ---------------------------------------------------------------- control
    def body_index(self, body) -> int:
        """Index of a body given its index or name."""
        if isinstance(body, str):
            return self._state.body_index(body)
        k = int(body)
        if not 0 <= k < len(self._state.bodies):
            raise DEMError(f"no body {k}; there are {len(self._state.bodies)}")
        return k

    def set_body_velocity(self, body, velocity, omega: float | None = None):
        """Change the imposed velocity (m/s) and angular velocity (rad/s) of a body.

        For a prescribed body this is its motion from now on; for a free body it sets its
        current velocity.
        """
        k = self.body_index(body)
        self.BV[k, 0:2] = np.asarray(velocity, dtype=np.float64).reshape(2)
        if omega is not None:
            self.BV[k, 2] = float(omega)

    def set_body_load(self, body, force=None, torque: float | None = None):
        """Change the applied force (N/m) and torque (N·m/m) on a free body."""
        k = self.body_index(body)
        if force is not None:
            self.BM[k, 3:5] = np.asarray(force, dtype=np.float64).reshape(2)
        if torque is not None:
            self.BM[k, 5] = float(torque)

    def set_law(self, law: ContactLaw):
        """Replace the contact law (parameters and options) from the next step on."""
        if not isinstance(law, ContactLaw):
            raise DEMError("set_law needs a dem.model.ContactLaw")
        self.law = law
        self.LAW[:] = law.table()
        self.FLG[:] = law.flags()

    # ---------------------------------------------------------------- read-outs
    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._state.time

    @property
    def step(self) -> int:
        """Steps taken."""
        return self._state.step

    @property
    def n_discs(self) -> int:
        """Number of discs."""
        return self.PS.shape[0]

    @property
    def n_bodies(self) -> int:
        """Number of rigid bodies."""
        return len(self._state.bodies)

    @property
    def body_names(self) -> list:
        """Names of the bodies, in index order."""
        return [b.name for b in self._state.bodies]

    def positions(self) -> np.ndarray:
        """Disc centres, ndarray of shape (N, 2), m (user order)."""
        out = np.empty((self.PS.shape[0], 2))
        out[self.perm] = self.PS[:, 0:2]
        return out

    def velocities(self) -> np.ndarray:
        """Disc velocities, ndarray of shape (N, 2), m/s (user order)."""
        out = np.empty((self.PS.shape[0], 2))
        out[self.perm] = self.PS[:, 2:4]
        return out

    def angles(self) -> np.ndarray:
        """Disc rotation angles, ndarray of shape (N,), rad (user order)."""
        out = np.empty(self.PS.shape[0])
        out[self.perm] = self.PS[:, 6]
        return out

    def angular_velocities(self) -> np.ndarray:
        """Disc angular velocities, ndarray of shape (N,), rad/s (user order)."""
        out = np.empty(self.PS.shape[0])
        out[self.perm] = self.PS[:, 4]
        return out

    def body_pose(self, body) -> tuple[np.ndarray, float]:
        """World position (m) of a body's origin and its angle (rad)."""
        k = self.body_index(body)
        return self.BP[k, 0:2].copy(), float(self.BP[k, 2])

    def body_edges(self, body) -> np.ndarray:
        """Edges of a body at its current pose, ndarray of shape (E, 2, 2): start and end points, m."""
        k = self.body_index(body)
        v0, m = int(self.BI[k, 3]), int(self.BI[k, 4])
        w = self.VW[v0:v0 + m, 0:2]
        ne = m if self.BI[k, 2] else m - 1
        idx = np.arange(ne)
        return np.stack([w[idx], w[(idx + 1) % m]], axis=1)

    def body_velocity(self, body) -> tuple[np.ndarray, float]:
        """Velocity (m/s) and angular velocity (rad/s) of a body."""
        k = self.body_index(body)
        return self.BV[k, 0:2].copy(), float(self.BV[k, 2])

    def body_forces(self, average: bool = False, reset: bool = True) -> np.ndarray:
        """Net contact force and torque the discs exert on each body.

        Parameters
        ----------
        average : bool
            False: the last step's values. True: time average since the last reset.
        reset : bool
            With ``average``: start a new averaging window.

        Returns
        -------
        ndarray of shape (n_bodies, 3)
            Force x, y (N/m) and torque about the body origin (N·m/m).
        """
        if average:
            tsum = self.BFS[:, 3:4]
            out = np.where(tsum > 0, self.BFS[:, 0:3] / np.where(tsum > 0, tsum, 1.0), 0.0)
            if reset:
                self.BFS[:] = 0.0
            return out
        return self.BF[:, :self.BP.shape[0], 0:3].sum(axis=0)

    def contact_forces(self) -> ContactForces:
        """All touching contacts with their forces, normals, points and branch vectors."""
        II, RR = K.contact_list(self.PS, self.nstart, self.nj, self.H, self.ws, self.WI, self.WH, self.BP, self.BV,
                                self.BI, self.VW, self.LAW, self.FLG)
        kind = II[:, 0].copy()
        ii = II[:, 1]
        jj = II[:, 2]
        dd = kind == KIND_DISC_DISC
        point = RR[:, 0:2].copy()
        normal = RR[:, 2:4].copy()
        fn = RR[:, 4].copy()
        ft = RR[:, 5].copy()
        tvec = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
        force = fn[:, None] * normal + ft[:, None] * tvec
        bi = point - self.PS[ii, 0:2]
        bj = np.where(dd[:, None], point - self.PS[np.where(dd, jj, 0), 0:2],
                      point - self.BP[np.where(dd, 0, jj), 0:2] if self.BP.shape[0] else point)
        i_user = self.perm[ii]
        j_user = np.where(dd, self.perm[np.where(dd, jj, 0)], jj)
        return ContactForces(kind=kind, i=i_user, j=j_user, feature=II[:, 3].copy(), point=point, normal=normal,
                             fn=fn, ft=ft, force=force, delta=RR[:, 6].copy(), delta0=RR[:, 7].copy(),
                             branch_i=bi, branch_j=bj)

    def energy_terms(self) -> dict:
        """Current energy terms, J/m.

        Returns
        -------
        dict
            ``kinetic_translation``, ``kinetic_rotation`` (discs), ``kinetic_bodies``,
            ``kinetic`` (all), ``strain_normal``, ``strain_tangential``, ``strain``,
            ``potential`` (gravity, discs and free bodies, zero at y = 0 for g along -y).
        """
        e = K.energy_terms(float(self.gravity[0]), float(self.gravity[1]), self.PS, self.invI, self.nstart, self.nj,
                           self.H, self.ws, self.WI, self.WH, self.BP, self.BV, self.BI, self.BM, self.VW, self.LAW)
        return {
            "kinetic_translation": float(e[0]), "kinetic_rotation": float(e[1]), "kinetic_bodies": float(e[5]),
            "kinetic": float(e[0] + e[1] + e[5]), "strain_normal": float(e[2]), "strain_tangential": float(e[3]),
            "strain": float(e[2] + e[3]), "potential": float(e[4] + e[6]),
        }

    def energy(self) -> dict:
        """Energy terms and cumulative flows since the ledger started, J/m, with the balance.

        Returns
        -------
        dict
            :meth:`energy_terms` plus ``viscous`` and ``friction`` (dissipated),
            ``external_work`` (boundaries and applied loads), ``gravity_work`` (minus the
            change of potential energy), ``residual`` = E_mech + dissipated - external -
            E_mech(0), ``scale`` (energy throughput: |external| + |gravity work| +
            |E_kin + E_strain at the start|) and ``error_rel`` = |residual| / scale.
        """
        from dem.energy import balance

        return balance(self.energy_terms(), self._state.energy)

    def check_energy(self, threshold: float | None = None) -> dict:
        """Energy balance; logs a warning when the relative error exceeds the threshold."""
        from dem.energy import warn_if_unbalanced

        e = self.energy()
        warn_if_unbalanced(e, self.energy_warn if threshold is None else threshold)
        return e

    def contacts_per_particle(self) -> float:
        """Mean number of touching contacts per disc in the last step (disc–disc counted twice)."""
        return float(2.0 * self.ACC[:, 3].sum() + self.ACC[:, 4].sum()) / max(1, self.PS.shape[0])

    @property
    def state(self) -> State:
        """A synchronised copy of the current state (user order), e.g. to save."""
        st = self._state
        d = st.discs
        d.xy = self.positions()
        d.v = self.velocities()
        d.theta = self.angles()
        d.omega = self.angular_velocities()
        for k, b in enumerate(st.bodies):
            b.position = self.BP[k, 0:2].copy()
            b.angle = float(self.BP[k, 2])
            b.velocity = self.BV[k, 0:2].copy()
            b.omega = float(self.BV[k, 2])
            b.force = self.BM[k, 3:5].copy()
            b.torque = float(self.BM[k, 5])
        II, RR = K.export_history(self.nstart, self.nj, self.H, self.ws, self.WI, self.WH)
        kind = II[:, 0]
        dd = kind == KIND_DISC_DISC
        i_user = self.perm[II[:, 1]]
        j_user = np.where(dd, self.perm[np.where(dd, II[:, 2], 0)], II[:, 2])
        st.contacts = Contacts(kind=kind, i=i_user, j=j_user, feature=II[:, 3], shear=RR[:, 0], delta0=RR[:, 1])
        self.energy()  # brings the ledger's derived terms up to date
        return st.copy()


__all__ = ["Simulation", "ContactForces", "contact_time_step_limit"]
