"""Run a dem State in LAMMPS, for cross-checking the engine against an independent code.

:func:`run_lammps` writes a LAMMPS data file and input deck for a
:class:`dem.model.State` and a :class:`dem.model.ContactLaw`, runs the ``lmp``
binary in a temporary folder and parses its thermo and dump output back into arrays
in the state's disc order.

What the deck uses (checked against LAMMPS 29 Sep 2021, the Debian bookworm package
``lammps`` 20220106)
----------------------------------------------------------------------------------
* ``units si``, ``dimension 2``, ``atom_style sphere``, ``fix enforce2d``; a 2D model
  per metre of rod is a LAMMPS system of 1 m thick rods: masses kg, forces N.
* ``pair_style granular`` with ``pair_coeff * * hooke kn eta_n tangential
  linear_history ks (eta_s/eta_n) mu damping velocity limit_damping``: the same law
  as :class:`dem.model.ContactLaw`'s defaults (``damping velocity`` makes ``eta_n`` a
  plain dashpot, the tangential dashpot is ``xgammat * eta_n``).
* ``fix wall/gran granular`` with the same keywords for planar walls
  (``xplane``/``yplane``). Note that ``fix wall/gran granular`` defaults to
  ``damping viscoelastic``: ``damping velocity`` must be given explicitly.
* ``fix nve/sphere disc``: moment of inertia ``m r^2 / 2``. LAMMPS computes a
  sphere's mass from the data file's density as ``4/3 pi r^3 rho`` even in 2D, so the
  data file carries ``rho' = 3 m / (4 pi r^3)`` per disc, which gives back ``m``.
* ``compute contact/atom`` summed over atoms / 2 = the number of touching disc pairs.

Time integration: LAMMPS integrates with velocity Verlet; the engine with symplectic
Euler. The two produce the same positions when the engine's velocities are read as
LAMMPS's half-step velocities ``v(t - dt/2)``: with ``u`` the engine's velocity at
``t = 0`` and ``a0`` the initial acceleration, LAMMPS must start from
``v0 = u + a0 dt / 2``. :func:`run_lammps` does this shift (``velocity_shift=True``)
with ``a0`` = gravity, which is exact when no contact touches at ``t = 0``, and each
:class:`LammpsFrame` gives the half-step velocities back (``v_half``) from the
dumped full-step velocities and forces.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem.errors import DEMError
from dem.io import write_text
from dem.model import ContactLaw, ContactParams, State

log = logging.getLogger(__name__)

__all__ = [
    "LammpsFrame",
    "LammpsResult",
    "Wall",
    "lammps_available",
    "lammps_executable",
    "require_lammps",
    "run_lammps",
    "run_lmp",
    "write_deck",
]

#: Seconds a LAMMPS run may take before it is stopped.
LAMMPS_TIMEOUT = 600.0
#: Neighbour skin as a fraction of the smallest radius (LAMMPS ``neighbor`` command).
LAMMPS_SKIN_FRACTION = 0.3
#: Margin of the simulation box beyond the discs and walls, in largest diameters
#: (discs leaving a non-periodic LAMMPS box are lost, which is an error here).
LAMMPS_BOX_MARGIN = 20.0


def lammps_executable() -> str | None:
    """Path of the ``lmp`` binary (env ``RODSHEAR_LMP`` overrides), or None."""
    exe = os.environ.get("RODSHEAR_LMP") or "lmp"
    return shutil.which(exe)


def require_lammps() -> str:
    """Path of the ``lmp`` binary; DEMError naming the install if there is none."""
    exe = lammps_executable()
    if exe is None:
        raise DEMError("LAMMPS binary `lmp` not found on PATH; install it (Debian: apt-get install lammps) "
                       "or set RODSHEAR_LMP")
    return exe


def lammps_available() -> bool:
    """Whether a LAMMPS binary is on the PATH."""
    return lammps_executable() is not None


@dataclass(frozen=True)
class Wall:
    """A planar wall for ``fix wall/gran``.

    Attributes
    ----------
    axis : {"x", "y"}
        Normal direction of the wall.
    lo, hi : float or None
        Wall positions, m: ``lo`` bounds the discs from below (they sit at larger
        coordinates), ``hi`` from above; ``None`` for no wall on that side.
    contact_type : {"disc_box", "disc_plate"}
        Which parameter set of the law the wall uses.
    """

    axis: str
    lo: float | None = None
    hi: float | None = None
    contact_type: str = "disc_box"

    def __post_init__(self):
        if self.axis not in ("x", "y"):
            raise DEMError(f"Wall.axis must be 'x' or 'y' in 2D, got {self.axis!r}")
        if self.lo is None and self.hi is None:
            raise DEMError("a Wall needs lo, hi or both (m)")
        if self.contact_type not in ("disc_box", "disc_plate"):
            raise DEMError(f"Wall.contact_type must be 'disc_box' or 'disc_plate', got {self.contact_type!r}")


@dataclass
class LammpsFrame:
    """One dump of the LAMMPS run, in the state's disc order (N discs).

    Attributes
    ----------
    step : int
    time : float
        s.
    xy : ndarray of shape (N, 2)
        m.
    v : ndarray of shape (N, 2)
        Full-step (velocity-Verlet) velocities, m/s.
    omega : ndarray of shape (N,)
        rad/s.
    force : ndarray of shape (N, 2)
        Total force at this step (contacts, walls, gravity), N (per m of rod).
    torque : ndarray of shape (N,)
        N·m (per m).
    mass, inertia : ndarray of shape (N,)
        kg/m and kg·m²/m used for the half-step shift.
    dt : float
        Time step, s.
    """

    step: int
    time: float
    xy: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    dt: float

    @property
    def v_half(self) -> np.ndarray:
        """Half-step velocities ``v(t - dt/2)`` = the engine's velocities at ``t``, m/s."""
        return self.v - 0.5 * self.dt * self.force / self.mass[:, None]

    @property
    def omega_half(self) -> np.ndarray:
        """Half-step angular velocities ``omega(t - dt/2)``, rad/s."""
        return self.omega - 0.5 * self.dt * self.torque / self.inertia

    def kinetic_energy(self, half_step: bool = True) -> float:
        """Translational + rotational kinetic energy, J/m (half-step velocities by default)."""
        v = self.v_half if half_step else self.v
        w = self.omega_half if half_step else self.omega
        return float(0.5 * np.sum(self.mass * np.sum(v * v, axis=1)) + 0.5 * np.sum(self.inertia * w * w))


@dataclass
class LammpsResult:
    """Output of :func:`run_lammps`.

    Attributes
    ----------
    thermo : dict of str to ndarray
        ``step``, ``time`` (s), ``ke`` (LAMMPS translational kinetic energy of
        full-step velocities, J/m), ``pair_contacts`` (touching disc pairs).
    frames : list of LammpsFrame
        The dumps, every ``dump_every`` steps.
    deck : str
        The input deck that was run.
    log : str
        LAMMPS's log file.
    version : str
        LAMMPS version line.
    """

    thermo: dict
    frames: list = field(default_factory=list)
    deck: str = ""
    log: str = ""
    version: str = ""


def _f(x) -> str:
    """Shortest exact text of a float (round-trips bit for bit)."""
    return repr(float(x))


def _law_keywords(p: ContactParams, law: ContactLaw) -> str:
    if p.eta_n <= 0.0 and p.eta_s > 0.0:
        raise DEMError("LAMMPS expresses the tangential dashpot as a multiple of the normal one; "
                       "eta_s > 0 needs eta_n > 0 for a LAMMPS run")
    xgammat = p.eta_s / p.eta_n if p.eta_n > 0 else 0.0
    words = (f"hooke {_f(p.kn)} {_f(p.eta_n)} tangential linear_history {_f(p.ks)} {_f(xgammat)} {_f(p.mu)} "
             "damping velocity")
    if law.limit_damping:
        words += " limit_damping"
    return words


def _check_law(law: ContactLaw) -> None:
    if law.friction_normal != "total":
        raise DEMError("LAMMPS caps friction with the total normal force; use ContactLaw(friction_normal='total')")
    if law.sliding_dashpot != "lammps":
        raise DEMError("LAMMPS scales spring and dashpot together while sliding; use sliding_dashpot='lammps'")
    if law.wall_torque_arm != "radius":
        raise DEMError("LAMMPS fix wall/gran applies wall friction at the full radius; use wall_torque_arm='radius'")


def write_deck(folder, state: State, law: ContactLaw, *, dt: float, n_steps: int,
               walls: tuple[Wall, ...] | list[Wall] = (), gravity=(0.0, -9.81), dump_every: int | None = None,
               thermo_every: int | None = None, velocity_shift: bool = True) -> Path:
    """Write ``data.discs`` and ``in.dem`` for a LAMMPS run of ``state``.

    Parameters
    ----------
    folder : str or Path
        Existing folder for the files.
    state : dem.model.State
        Discs to run; bodies are ignored (give planar ``walls`` instead); the contact
        history must be empty (LAMMPS starts without it).
    law : dem.model.ContactLaw
    dt : float
        Time step, s.
    n_steps : int
        Steps to run.
    walls : sequence of Wall
        Planar walls.
    gravity : tuple of 2 float
        m/s².
    dump_every, thermo_every : int, optional
        Output intervals in steps (default: only the last step / every 1 % of the run).
    velocity_shift : bool
        Start LAMMPS from ``v + g dt/2`` so that its trajectory is the symplectic-Euler one
        (module docstring).

    Returns
    -------
    Path
        The input deck.
    """
    folder = Path(folder)
    _check_law(law)
    d = state.discs
    if d.n == 0:
        raise DEMError("the state has no discs")
    c = state.contacts
    if c.n and (np.any(c.shear != 0) or np.any(c.delta0 != 0)):
        raise DEMError("LAMMPS cannot start from stored contact history (shear or delta0); run from a state without it")
    if not np.allclose(d.inertia, 0.5 * d.mass * d.r**2, rtol=1e-12, atol=0):
        raise DEMError("fix nve/sphere disc assumes solid discs (I = m r^2 / 2); these discs have other inertias")
    dt = float(dt)
    n_steps = int(n_steps)
    if not (dt > 0 and math.isfinite(dt)) or n_steps < 0:
        raise DEMError(f"need dt > 0 (s) and n_steps >= 0, got dt={dt!r}, n_steps={n_steps!r}")
    g = np.asarray(gravity, dtype=float).reshape(2)
    dump_every = max(1, n_steps) if dump_every is None else int(dump_every)
    thermo_every = max(1, n_steps // 100) if thermo_every is None else int(thermo_every)

    v0 = d.v + (0.5 * dt * g if velocity_shift else 0.0)
    v0 = np.where(d.fixed[:, None], 0.0, v0)
    rho3 = 3.0 * d.mass / (4.0 * math.pi * d.r**3)
    rmax, rmin = float(d.r.max()), float(d.r.min())
    lo = d.xy.min(axis=0) - LAMMPS_BOX_MARGIN * 2 * rmax
    hi = d.xy.max(axis=0) + LAMMPS_BOX_MARGIN * 2 * rmax
    for w in walls:
        k = 0 if w.axis == "x" else 1
        for pos in (w.lo, w.hi):
            if pos is not None:
                lo[k] = min(lo[k], pos - 2 * rmax)
                hi[k] = max(hi[k], pos + 2 * rmax)

    lines = ["LAMMPS data file written by rodshear dem.lammps", "", f"{d.n} atoms", "2 atom types", "",
             f"{_f(lo[0])} {_f(hi[0])} xlo xhi", f"{_f(lo[1])} {_f(hi[1])} ylo yhi", f"{_f(-rmax)} {_f(rmax)} zlo zhi", "",
             "Atoms # sphere", ""]
    for k in range(d.n):
        lines.append(f"{k + 1} {2 if d.fixed[k] else 1} {_f(2.0 * d.r[k])} {_f(rho3[k])} {_f(d.xy[k, 0])} {_f(d.xy[k, 1])} 0.0")
    lines += ["", "Velocities", ""]
    for k in range(d.n):
        w = 0.0 if d.fixed[k] else d.omega[k]
        lines.append(f"{k + 1} {_f(v0[k, 0])} {_f(v0[k, 1])} 0.0 0.0 0.0 {_f(w)}")
    write_text(folder / "data.discs", "\n".join(lines) + "\n")

    deck = [
        "# rodshear dem.lammps cross-check deck",
        "units si", "dimension 2", "boundary f f p", "atom_style sphere", "atom_modify map array",
        "comm_modify vel yes", "newton off",
        "read_data data.discs",
        "group mobile type 1",
        "pair_style granular",
        f"pair_coeff * * {_law_keywords(law.disc_disc, law)}",
        "fix integrate mobile nve/sphere disc",
        "fix plane all enforce2d",
    ]
    if g[0] != 0 or g[1] != 0:
        gmag = float(np.hypot(*g))
        deck.append(f"fix grav mobile gravity {_f(gmag)} vector {_f(g[0] / gmag)} {_f(g[1] / gmag)} 0.0")
    for k, w in enumerate(walls):
        p = law.disc_box if w.contact_type == "disc_box" else law.disc_plate
        lo_s = "NULL" if w.lo is None else repr(float(w.lo))
        hi_s = "NULL" if w.hi is None else repr(float(w.hi))
        deck.append(f"fix wall{k} mobile wall/gran granular {_law_keywords(p, law)} {w.axis}plane {lo_s} {hi_s}")
    deck += [
        f"neighbor {_f(LAMMPS_SKIN_FRACTION * rmin)} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"timestep {_f(dt)}",
        "compute ncon all contact/atom",
        "compute nsum all reduce sum c_ncon",
        "variable pairs equal c_nsum/2",
        "thermo_style custom step time ke v_pairs",
        "thermo_modify format float %.17g lost error norm no",
        f"thermo {thermo_every}",
        f"dump frames all custom {dump_every} dump.discs id x y vx vy omegaz fx fy tqz",
        "dump_modify frames sort id format float %.17g",
        f"run {n_steps}",
    ]
    text = "\n".join(deck) + "\n"
    path = folder / "in.dem"
    write_text(path, text)
    return path


def _parse_thermo(log_text: str) -> dict:
    rows, inside = [], False
    for line in log_text.splitlines():
        words = line.split()
        if words[:4] == ["Step", "Time", "KinEng", "v_pairs"]:
            inside = True
            continue
        if inside:
            if line.startswith("Loop time"):
                inside = False
                continue
            try:
                rows.append([float(x) for x in words])
            except ValueError:
                continue
    if not rows:
        raise DEMError("LAMMPS wrote no thermo output; see its log")
    a = np.array(rows)
    return {"step": a[:, 0].astype(np.int64), "time": a[:, 1], "ke": a[:, 2], "pair_contacts": a[:, 3]}


def _parse_dump(text: str, n: int, mass, inertia, dt: float) -> list[LammpsFrame]:
    frames = []
    lines = text.splitlines()
    k = 0
    while k < len(lines):
        if not lines[k].startswith("ITEM: TIMESTEP"):
            k += 1
            continue
        step = int(lines[k + 1])
        count = int(lines[k + 3])
        header = lines[k + 8].split()[2:]
        data = np.array([[float(x) for x in lines[k + 9 + m].split()] for m in range(count)])
        k += 9 + count
        col = {name: data[:, c] for c, name in enumerate(header)}
        order = np.argsort(col["id"])
        ids = col["id"][order].astype(np.int64)
        if count != n or np.any(ids != np.arange(1, n + 1)):
            raise DEMError(f"LAMMPS dump at step {step} has {count} atoms for {n} discs (lost atoms?)")
        pick = lambda name: col[name][order]  # noqa: E731
        frames.append(LammpsFrame(
            step=step, time=step * dt, xy=np.column_stack([pick("x"), pick("y")]),
            v=np.column_stack([pick("vx"), pick("vy")]), omega=pick("omegaz"),
            force=np.column_stack([pick("fx"), pick("fy")]), torque=pick("tqz"),
            mass=np.asarray(mass, float), inertia=np.asarray(inertia, float), dt=dt))
    return frames


def run_lmp(folder, deck: str, *, processes: int = 1, timeout: float = LAMMPS_TIMEOUT,
            hint: str = "shorten the run or raise the timeout") -> tuple[str, float]:
    """Run ``lmp -in deck`` in ``folder`` (``mpirun -np processes`` for more than one).

    Returns
    -------
    tuple of (str, float)
        The text of ``log.lammps`` and the wall time of the run, s.

    Raises
    ------
    DEMError
        No ``lmp`` binary, a LAMMPS error (its ERROR line is quoted), or a timeout
        (``hint`` says what to do about it).
    """
    exe = require_lammps()
    folder = Path(folder)
    cmd = [exe, "-in", deck, "-log", "log.lammps", "-screen", "none", "-nocite"]
    if processes > 1:
        cmd = ["mpirun", "-np", str(int(processes))] + cmd
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if processes > 1 and hasattr(os, "geteuid") and os.geteuid() == 0:
        # Open MPI refuses to start as root unless told; containers and CI often run as root
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        raise DEMError(f"LAMMPS did not finish within {timeout:.0f} s; {hint}") from None
    wall = time.perf_counter() - t0
    log_path = folder / "log.lammps"
    log_text = log_path.read_text(errors="replace") if log_path.exists() else ""
    if proc.returncode != 0 or "ERROR" in log_text:
        err = [ln for ln in (log_text + proc.stdout + proc.stderr).splitlines() if "ERROR" in ln]
        why = err[0].strip() if err else " ".join(proc.stderr.split())[:200]
        raise DEMError(f"LAMMPS failed (exit {proc.returncode}) in {folder}: {why}")
    return log_text, wall


def run_lammps(state: State, law: ContactLaw, *, dt: float, n_steps: int, walls=(), gravity=(0.0, -9.81),
               dump_every: int | None = None, thermo_every: int | None = None, velocity_shift: bool = True,
               keep_dir=None, timeout: float = LAMMPS_TIMEOUT) -> LammpsResult:
    """Run ``state`` in LAMMPS and read the result back.

    Parameters
    ----------
    state, law, dt, n_steps, walls, gravity, dump_every, thermo_every, velocity_shift
        As for :func:`write_deck`.
    keep_dir : str or Path, optional
        Run in this (existing) folder and keep the files; default a temporary folder.
    timeout : float
        Seconds before the run is stopped.

    Returns
    -------
    LammpsResult

    Raises
    ------
    DEMError
        No ``lmp`` binary, a LAMMPS error (its ERROR line is quoted), or a timeout.
    """
    def run_in(folder: Path) -> LammpsResult:
        deck_path = write_deck(folder, state, law, dt=dt, n_steps=n_steps, walls=walls, gravity=gravity,
                               dump_every=dump_every, thermo_every=thermo_every, velocity_shift=velocity_shift)
        log_text, _ = run_lmp(folder, deck_path.name, timeout=timeout, hint="shorten the run")
        version = log_text.splitlines()[0].strip() if log_text else ""
        thermo = _parse_thermo(log_text)
        frames = _parse_dump((folder / "dump.discs").read_text(), state.discs.n, state.discs.mass,
                             state.discs.inertia, float(dt))
        return LammpsResult(thermo=thermo, frames=frames, deck=deck_path.read_text(), log=log_text, version=version)

    if keep_dir is not None:
        folder = Path(keep_dir)
        folder.mkdir(parents=True, exist_ok=True)
        return run_in(folder)
    with tempfile.TemporaryDirectory(prefix="rodshear-lammps-") as tmp:
        return run_in(Path(tmp))
