"""The direct shear test on a settled specimen.

The lower half moves in +x at the shear rate (ramped up smoothly), the upper half is fixed,
the loading plate is free under its weight and the surcharge. The run is a loop of record
intervals (:class:`ShearTest`) with hooks for recording, frames, checkpoints and progress.

Record (``timeseries.csv``, SI units, forces per metre of rod):

- ``t_s``, ``x_m`` (lower-box displacement), ``y_m`` (plate-centre rise since the start),
  ``plate_tilt_rad``, ``plate_dx_m`` (plate drift along x);
- ``force_upper_N_per_m``: horizontal force the rods exert on the fixed upper half (what a
  load cell restraining it measures), averaged over the interval; ``force_lower_N_per_m``:
  horizontal force the drive exerts on the lower half against the rods, averaged;
- ``normal_load_N_per_m`` (surcharge x width + plate weight);
- ``ratio_apparent`` = force_upper / normal load; ``ratio_true`` = sum of horizontal over
  sum of vertical components of the forces that the rods below the shear plane exert on
  the rods above it (interparticle contacts whose line of centres crosses the plane),
  averaged over the interval; ``ratio_corrected`` = the apparent ratio corrected for box
  friction with eq. (1) of the paper where the dilatancy rate is >= 0, eq. (2) where it is
  negative; ``dilatancy_rate`` = dy/dx (central difference over ``DILATANCY_WINDOW_M``);
- ``contacts_across_plane``; ``coordination``, ``sliding_fraction``, ``mobilised_friction``
  (mean |Ft| / (mu Fn) of interparticle contacts) overall and ``*_plane`` for the contacts
  across the plane;
- energy terms (J/m) and ``energy_error`` (balance residual / external work);
- ``ratio_true_instant`` and ``force_upper_instant_N_per_m``: the same at the record's
  instant, which is the instant of the frame and snapshot written with the row.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import platform
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem import io as dem_io
from dem.apparatus import GRAVITY, Apparatus
from dem.engine import Simulation
from dem.errors import BlowUpError, DEMError
from dem.model import KIND_DISC_DISC, ContactLaw, EnergyLedger, State

log = logging.getLogger(__name__)

#: Samples of the contact network per record interval for the true ratio (and the
#: velocity updates of the ramp): enough to average out the contact-scale fluctuations.
SUBSTEPS_PER_RECORD = 5
#: Window of the central difference dy/dx, m (0.02 cm: 4 records at the default interval).
DILATANCY_WINDOW_M = 2.0e-4
#: Checkpoint every this many records (0.1 cm at the default interval).
CHECKPOINT_EVERY_RECORDS = 20
#: The latest checkpoint and the one before it (kept in case the latest is damaged).
CHECKPOINT_FILE = "checkpoint.npz"
CHECKPOINT_PREV_FILE = dem_io.previous_checkpoint(Path(CHECKPOINT_FILE)).name
#: Shear-zone thickness used for the inertial number, in mean rod diameters: shear bands in
#: 2D granular assemblies are some 5-10 diameters thick, and the thinner band gives the
#: larger strain rate, so 5 gives the conservative (larger) inertial number.
SHEAR_ZONE_DIAMETERS = 5.0
#: Inertial number above which the test is not quasi-static (GDR MiDi 2004).
QUASI_STATIC_I = 1e-3
#: Share of the Coulomb limit above which a contact counts as sliding.
SLIDING_SHARE = 1.0 - 1e-6

RECORD_COLUMNS = (
    "t_s", "x_m", "y_m", "plate_tilt_rad", "plate_dx_m", "force_upper_N_per_m", "force_lower_N_per_m",
    "normal_load_N_per_m", "ratio_apparent", "ratio_true", "ratio_corrected", "dilatancy_rate",
    "contacts_across_plane", "coordination", "sliding_fraction", "mobilised_friction", "coordination_plane",
    "sliding_fraction_plane", "mobilised_friction_plane", "e_kinetic", "e_strain", "e_potential",
    "w_external", "d_viscous", "d_friction", "energy_error", "ratio_true_instant", "force_upper_instant_N_per_m",
)
STATE_FORMAT_TAG = "rodshear-shear-checkpoint-1"
#: The state after the last record of a finished test, kept so that a longer test of the
#: same settings goes on from it (EXTENSION in :class:`ShearTest`).
EXTEND_FILE = "extend.npz"
EXTEND_TAG = "rodshear-shear-extend-1"


def reaches(x_m: float, x_max_m: float) -> bool:
    """Whether a test that ends at the shear displacement ``x_max_m`` reaches ``x_m`` (to
    round-off): the one rule for its snapshots and for the photos they are compared with."""
    return 0.0 <= x_m <= x_max_m + 1e-12


def corrected_ratio(ratio_apparent, dilatancy_rate, phi_uw_deg: float):
    """Box-friction correction of the apparent ratio, eq. (1) / (2) of the paper.

    ``(t/s)_t = (t/s)_a / (1 + (t/s)_a tan phi_uw)`` where the specimen dilates
    (``dilatancy_rate >= 0``) and ``(t/s)_a / (1 - (t/s)_a tan phi_uw)`` where it contracts.
    """
    a = np.asarray(ratio_apparent, dtype=np.float64)
    s = np.where(np.asarray(dilatancy_rate) >= 0, 1.0, -1.0)
    return a / (1.0 + s * a * math.tan(math.radians(phi_uw_deg)))


def dilatancy_rate(x, y, window: float = DILATANCY_WINDOW_M) -> np.ndarray:
    """dy/dx by a central difference over ``window`` (one-sided at the ends)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    out = np.zeros_like(x)
    if x.size < 2:
        return out
    lo = np.searchsorted(x, x - 0.5 * window, side="left")
    hi = np.searchsorted(x, x + 0.5 * window, side="right") - 1
    lo = np.clip(lo, 0, x.size - 1)
    hi = np.clip(hi, 0, x.size - 1)
    dx = x[hi] - x[lo]
    ok = dx > 0
    out[ok] = (y[hi][ok] - y[lo][ok]) / dx[ok]
    return out


def box_displacement(t: np.ndarray | float, rate: float, ramp: float) -> np.ndarray | float:
    """Lower-box displacement at time t, m: a half-cosine velocity ramp over ``ramp`` metres."""
    if ramp <= 0:
        return rate * np.asarray(t)
    t_r = 2.0 * ramp / rate
    t = np.asarray(t, dtype=np.float64)
    inside = rate * (0.5 * t - t_r / (2 * np.pi) * np.sin(np.pi * np.minimum(t, t_r) / t_r))
    return np.where(t < t_r, inside, ramp + rate * (t - t_r))


def _time_at(x: float, rate: float, ramp: float) -> float:
    """Inverse of :func:`box_displacement` (bisection inside the ramp)."""
    if ramp <= 0 or x >= ramp:
        return x / rate + (ramp / rate if ramp > 0 else 0.0)
    lo, hi = 0.0, 2.0 * ramp / rate
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if box_displacement(mid, rate, ramp) < x:
            lo = mid
        else:
            hi = mid
    return hi


def network_stats(cf, y_plane: float, positions: np.ndarray, mu: float, n_discs: int) -> dict:
    """Sums across the shear plane and micro-scale statistics of one contact network."""
    dd = (cf.kind == KIND_DISC_DISC) & (cf.fn > 0)
    i, j = cf.i[dd], cf.j[dd]
    yi = positions[i, 1] - y_plane
    yj = positions[j, 1] - y_plane
    across = yi * yj < 0
    # force on the rod above the plane: cf.force acts on i
    f = cf.force[dd]
    sign = np.where(yi > 0, 1.0, -1.0)
    fa = f[across] * sign[across, None]
    fn, ft = cf.fn[dd], np.abs(cf.ft[dd])
    mob = ft / np.maximum(mu * fn, 1e-300) if mu > 0 else np.zeros_like(fn)
    sliding = mob >= SLIDING_SHARE
    n_all = int(dd.sum())
    n_across = int(across.sum())
    walls = int(((cf.kind != KIND_DISC_DISC) & (cf.fn > 0)).sum())
    touching_discs = np.unique(np.concatenate([i[across], j[across]])).size if n_across else 0
    return {
        "sum_fx_plane": float(fa[:, 0].sum()) if n_across else 0.0,
        "sum_fy_plane": float(fa[:, 1].sum()) if n_across else 0.0,
        "contacts_across_plane": n_across,
        "coordination": (2.0 * n_all + walls) / max(1, n_discs),
        "sliding_fraction": float(sliding.mean()) if n_all else 0.0,
        "mobilised_friction": float(mob.mean()) if n_all else 0.0,
        "coordination_plane": 2.0 * n_across / max(1, touching_discs),
        "sliding_fraction_plane": float(sliding[across].mean()) if n_across else 0.0,
        "mobilised_friction_plane": float(mob[across].mean()) if n_across else 0.0,
    }


def frame_arrays(sim: Simulation, cf=None) -> dict:
    """Particles and all touching contacts of the current state (for snapshots)."""
    cf = sim.contact_forces() if cf is None else cf
    touching = cf.fn > 0
    out = {
        "t_s": np.array(sim.time), "xy_m": sim.positions(), "v_m_per_s": sim.velocities(), "theta_rad": sim.angles(),
        "omega_rad_per_s": sim.angular_velocities(),
    }
    for name in ("kind", "i", "j", "feature", "point", "normal", "fn", "ft", "force", "delta", "branch_i", "branch_j"):
        out[f"contact_{name}"] = getattr(cf, name)[touching]
    for k in range(sim.n_bodies):
        pos, ang = sim.body_pose(k)
        out[f"body{k}_pose"] = np.array([pos[0], pos[1], ang])
        vel, omega = sim.body_velocity(k)
        out[f"body{k}_velocity"] = np.array([vel[0], vel[1], omega])
    return out


#: Folder of a shear test's ParaView files (:func:`write_vtk`).
VTK_FOLDER = "vtk"


def write_vtk(shear_dir, name: str = "shear") -> Path:
    """ParaView files of a finished shear test's snapshots: ``<shear_dir>/vtk/``.

    Every snapshot in ``snapshots/`` (A, B, C and those at ``snapshots_at``; one entry per
    record where two coincide) becomes ``<name>_particles_NNNNNN.vtu`` (centres with
    radius, velocity, rotation, angular velocity), ``<name>_contacts_NNNNNN.vtu`` (the
    touching contacts as lines with their normal and tangential force) and
    ``<name>_bodies_NNNNNN.vtu`` (box halves and plate), in time order, with a ``.pvd`` time
    series of each kind and ``index.csv`` (number, t_s, x_m, snapshot names). The radii,
    masses and body shapes come from ``final_state.npz``. The folder is written whole under
    another name and then put in place of the old one, so it is never half of one series
    and half of another. Returns the particles' ``.pvd``.
    """
    shear_dir = Path(shear_dir)
    final = shear_dir / "final_state.npz"
    if not final.is_file():
        raise DEMError(f"no finished shear test in {shear_dir} (final_state.npz is missing); "
                       "run `rodshear shear` first")
    base = dem_io.read_state_file(final).state
    by_record: dict[int, list[tuple[str, dict]]] = {}
    for path in sorted((shear_dir / "snapshots").glob("*.npz")):
        arrays = _load_npz(path)
        by_record.setdefault(int(arrays["record_index"]), []).append((path.stem, arrays))
    if not by_record:
        raise DEMError(f"no snapshots in {shear_dir / 'snapshots'}; run the shear test again")
    final_dir = shear_dir / VTK_FOLDER
    work = shear_dir / (VTK_FOLDER + ".partial")
    shutil.rmtree(work, ignore_errors=True)
    series = dem_io.VTKSeries(work, name=name)
    rows = ["index,t_s,x_m,snapshots"]
    for n, k in enumerate(sorted(by_record)):
        names = sorted(label for label, _ in by_record[k])
        arrays = by_record[k][0][1]
        series.write(_snapshot_state(base, arrays), forces={
            key: arrays[f"contact_{key}"] for key in ("kind", "i", "j", "point", "normal", "fn", "ft")})
        rows.append(f"{n},{float(arrays['t_s'])!r},{float(arrays['x_m'])!r},{' '.join(names)}")
    dem_io.write_text(work / "index.csv", "\n".join(rows) + "\n")
    old = shear_dir / (VTK_FOLDER + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if final_dir.exists():
        final_dir.rename(old)
    work.rename(final_dir)
    shutil.rmtree(old, ignore_errors=True)
    return final_dir / f"{name}_particles.pvd"


def _snapshot_state(base: State, arrays: dict) -> State:
    """``base`` (radii, masses, bodies) moved to a snapshot's positions and velocities."""
    st = copy.deepcopy(base)
    d = st.discs
    if arrays["xy_m"].shape != d.xy.shape:
        raise DEMError(f"a snapshot holds {len(arrays['xy_m'])} rods but final_state.npz {d.n}: "
                       "they are of different tests; run the shear test again")
    d.xy = arrays["xy_m"].astype(np.float64)
    d.v = arrays["v_m_per_s"].astype(np.float64)
    d.theta = arrays["theta_rad"].astype(np.float64)
    d.omega = arrays["omega_rad_per_s"].astype(np.float64)
    for k, b in enumerate(st.bodies):
        pose = arrays[f"body{k}_pose"]
        b.position = pose[:2].astype(np.float64)
        b.angle = float(pose[2])
        # snapshots of runs before Dec 2026 hold no body velocities: unknown, not zero
        vel = arrays.get(f"body{k}_velocity", np.full(3, np.nan))
        b.velocity = vel[:2].astype(np.float64)
        b.omega = float(vel[2])
    st.time = float(arrays["t_s"])
    return st


def _savez_to(tmp: Path, arrays: dict) -> None:
    with open(tmp, "wb") as fh:  # a file handle: np.savez would append ".npz" to the name
        np.savez_compressed(fh, **arrays)


def _atomic_savez(path: Path, arrays: dict) -> None:
    dem_io.atomic_write(path, lambda tmp: _savez_to(tmp, arrays))


def _load_npz(path: Path) -> dict:
    """The arrays of a frame or snapshot file (:func:`_atomic_savez`), read whole."""
    with np.load(path, allow_pickle=False) as data:
        return dict(data)


#: the source the results depend on, for the "+modified" mark of :func:`git_revision`
SOURCE_PATHS = ("dem", "imaging", "pipeline", "pyproject.toml")


def git_revision(root: Path | None = None) -> str | None:
    """The git revision of the installed source tree, if it is a checkout, with "+modified"
    where its source (:data:`SOURCE_PATHS`) differs from that revision: a run of changed code
    must not be recorded as the revision's."""
    root = Path(__file__).resolve().parents[1] if root is None else Path(root)
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        rev = out.stdout.strip() if out.returncode == 0 else ""
        if not rev:
            return None
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *SOURCE_PATHS], cwd=root,
                            capture_output=True, text=True, timeout=5)
        return rev + "+modified" if st.returncode == 0 and st.stdout.strip() else rev
    except (OSError, subprocess.SubprocessError):
        return None


def cpu_model() -> str:
    """The processor's model name (``/proc/cpuinfo`` on Linux), so that timings name their machine."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def versions() -> dict:
    """Versions of Python and the numerical libraries, the platform and the processor."""
    import numba
    import scipy

    out = {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
           "scipy": scipy.__version__}
    # the imaging libraries, from their package records (importing OpenCV here would cost ~0.2 s)
    for key, dist in (("opencv", "opencv-python-headless"), ("scikit-image", "scikit-image"),
                      ("matplotlib", "matplotlib")):
        out[key] = _dist_version(dist)
    out.update({"rodshear": _dist_version("rodshear"), "platform": platform.platform(), "cpu": cpu_model(), "cpus": os.cpu_count()})
    return out


def _dist_version(name: str) -> str | None:
    """Installed version of the distribution ``name``, or None."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


@dataclass
class ShearResult:
    """Outcome of a shear test.

    Attributes
    ----------
    record : dict of ndarray
        The time series (keys :data:`RECORD_COLUMNS`).
    summary : dict
        Peak and residual ratios, maximum dilatancy rate, RMS(corrected - true), inertial
        number, energy balance, timings.
    snapshots : dict
        Name -> path of the snapshot files written (A, B, C and the requested x).
    state : State
        Final state.
    """

    record: dict
    summary: dict
    snapshots: dict = field(default_factory=dict)
    state: State | None = None


class ShearTest:
    """A direct shear test as a loop of record intervals.

    Parameters
    ----------
    state : State
        A settled state with bodies ``lower_box``, ``upper_box`` and ``plate`` (from
        :func:`dem.settle.settle`). Its energy ledger is restarted for the test.
    app : Apparatus
    law : ContactLaw
    out_dir : str or Path
        Folder of ``timeseries.csv``, ``snapshots/``, ``checkpoint.npz`` (and the one before
        it, ``checkpoint.prev.npz``), ``run.json``.
    rate : float
        Shear rate of the lower half, m/s.
    x_max : float
        Final shear displacement, m.
    record_every : float
        Recording interval of shear displacement, m.
    snapshots_at : sequence of float
        Shear displacements of the extra snapshots, m.
    ramp : float
        Displacement over which the rate is ramped up (half-cosine), m.
    phi_uw_deg : float
        Rod–box friction angle for the box-friction correction, degrees.
    surcharge_Pa : float
        Surcharge, Pa (the plate load is surcharge x width).
    gravity : float
        m/s^2 along -y.
    dt : float, optional
        Time step, s (default: the engine's safe step).
    threads : int
        Numba threads.
    config : dict, optional
        The configuration to record in ``run.json``.
    checkpoint_every : int
        Records between checkpoints.

    Notes
    -----
    EXTENSION. A finished test whose last record falls on a checkpoint boundary (1 cm at the
    defaults) keeps its state there in ``extend.npz``. A longer test of otherwise the same
    settings run into the same folder with ``resume`` goes on from it instead of starting
    again, and gives the record, snapshots and final state of the longer test run from the
    start, bit for bit: that test checkpoints at the same record and restarts from the same
    state. A snapshot the longer test wants at or before the shorter one's end must be among
    the shorter one's snapshots (A, B, C and its ``snapshots_at``), or the test starts from
    the beginning (said in the log).
    """

    def __init__(self, state: State, app: Apparatus, law: ContactLaw, out_dir, *, rate: float = 0.01,
                 x_max: float = 0.01, record_every: float = 5e-5, snapshots_at=(0.002, 0.004, 0.006),
                 ramp: float = 2e-4, phi_uw_deg: float = 16.0, surcharge_Pa: float = 49.0e3,
                 gravity: float = GRAVITY, dt: float | None = None, threads: int = 1, config: dict | None = None,
                 checkpoint_every: int = CHECKPOINT_EVERY_RECORDS):
        for name, value in (("rate", rate), ("x_max", x_max), ("record_every", record_every)):
            if not (np.isfinite(value) and value > 0):
                raise DEMError(f"shear {name} must be > 0, got {value!r}")
        if record_every > x_max:
            raise DEMError("the recording interval is longer than the test; use a smaller test.record_every_m")
        for name in ("lower_box", "upper_box", "plate"):
            state.body_index(name)
        self.state0 = state
        self.app, self.law = app, law
        self.out = Path(out_dir)
        self.rate, self.x_max, self.record_every, self.ramp = float(rate), float(x_max), float(record_every), float(ramp)
        self.snapshots_at = [float(x) for x in snapshots_at if reaches(x, x_max)]
        self.phi_uw_deg = float(phi_uw_deg)
        self.surcharge_Pa = float(surcharge_Pa)
        self.g = float(gravity)
        self.dt_user, self.threads = dt, int(threads)
        self.config = dict(config or {})
        self.checkpoint_every = max(1, int(checkpoint_every))
        self.n_records = int(math.floor(self.x_max / self.record_every + 1e-9))
        plate = state.bodies[state.body_index("plate")]
        self.load = self.surcharge_Pa * app.width
        self.normal_load = self.load + plate.mass * self.g
        self.mu = law.disc_disc.mu

    # ------------------------------------------------------------------ lifecycle
    def _prepare(self, resume: bool):
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "frames").mkdir(exist_ok=True)
        dem_io.remove_temporaries(self.out)  # left by a killed run's atomic writes
        self.rows: list[list[float]] = []
        self.k = 0
        if not resume:
            dem_io.remove_checkpoints(self.out / CHECKPOINT_FILE)
        self.extended = None
        loaded = self._usable_checkpoint() if resume else None
        if loaded is not None:
            self.extended = loaded.metadata.get("extended")
        elif resume:
            loaded = self._extension()
        if loaded is not None:
            meta = loaded.metadata
            self.rows = [list(r) for r in meta["rows"]]
            self.k = int(meta["k"])
            self.ref = meta["ref"]
            self.wall_before = float(meta.get("wall_s", 0.0))
            state = loaded.state
            log.info("resuming at record %d (x = %.4g m)", self.k, self.k * self.record_every)
        else:
            state = self.state0.copy()
            state.energy = EnergyLedger()
            state.time = 0.0
            state.step = 0
            self.wall_before = 0.0
            pl = state.bodies[state.body_index("plate")]
            pl.force = np.array([0.0, -self.load])
            self.ref = None
        self.sim = Simulation(state, self.law, gravity=(0.0, -self.g), dt=self.dt_user, threads=self.threads)
        self.ib = {n: self.sim.body_index(n) for n in ("lower_box", "upper_box", "plate")}
        if self.ref is None:
            pos, ang = self.sim.body_pose(self.ib["plate"])
            self.ref = {"plate_x": float(pos[0]), "plate_y": float(pos[1]), "plate_angle": float(ang),
                        "lower_x": float(self.sim.body_pose(self.ib["lower_box"])[0][0])}
            cf = self.sim.contact_forces()
            self._write_frame(0, cf)
            self.rows.append(self._row(None, [self._stats(cf)]))
        self._write_run_json(completed=False)

    def _usable_checkpoint(self):
        """The newest checkpoint that passes its checksums and has its frames, or None.

        A damaged (truncated, corrupted, other-version) checkpoint is refused with a logged
        one-line message and deleted; the run falls back to the previous checkpoint, then to
        the start (:func:`dem.io.load_checkpoint`). A sound checkpoint of other settings is
        an error: the user asked to resume a different run.
        """
        def accept(loaded):
            meta = loaded.metadata
            if meta.get("tag") != STATE_FORMAT_TAG or meta.get("config") != self._config_key():
                raise DEMError(f"{self.out / CHECKPOINT_FILE} belongs to a run with other settings; delete it or "
                               "run without --resume")
            k = int(meta["k"])
            ext = meta.get("extended")  # a longer test gone on from a finished one: its seeded frames
            need = [j for j in range(k + 1) if ext is None or j > ext["k"] or j in ext["seeded"]]
            missing = [j for j in need if not (self.out / "frames" / f"frame{j:05d}.npz").is_file()]
            return f"the frames it needs are gone (frame {missing[0]})" if missing else None

        return dem_io.load_checkpoint(self.out / CHECKPOINT_FILE, accept, what="the test")

    def _extend_key(self) -> dict:
        """The settings a finished test must share to be gone on from: all but ``x_max``."""
        key = self._config_key()
        del key["x_max"]
        return key

    def _extension(self):
        """The finished test this one goes on from (EXTENSION), as a loaded checkpoint with
        its frames seeded, or None (then the test starts from the beginning).

        A test of the same settings that ended at record k <= this one's last, on a
        checkpoint boundary, saved its state there (:data:`EXTEND_FILE`): the uninterrupted
        longer test restarts from a checkpoint of that very state, so the records agree bit
        for bit. The frames of records up to k that the snapshots may need are the finished
        test's snapshots: A, its peak B (the peak of the longer test lies there or after k),
        its end, and the record nearest each requested x up to k.
        """
        path = self.out / EXTEND_FILE
        if not path.is_file():
            return None
        try:
            loaded = dem_io.read_state_file(path)
        except DEMError as exc:
            log.warning("refused %s: %s; the test starts from the beginning", path, exc)
            return None
        meta = loaded.metadata
        if meta.get("tag") != EXTEND_TAG or meta.get("extend") != self._extend_key():
            log.info("%s is of a test with other settings; the test starts from the beginning", path)
            return None
        k = int(meta["k"])
        if k > self.n_records:
            log.info("the finished test in %s is longer than this one; the test starts from the beginning", self.out)
            return None
        x = np.array([r[1] for r in meta["rows"]])
        need = {0, k} | {int(np.argmin(np.abs(x - xs))) for xs in self.snapshots_at}
        need = {j for j in need if j <= k}
        frames = {}
        for name, digest in sorted(meta.get("snapshots", {}).items()):
            snap = self.out / "snapshots" / name
            if not snap.is_file() or dem_io.file_sha256(snap) != digest:
                continue
            try:
                arrays = _load_npz(snap)
            except (OSError, ValueError):
                continue
            j = int(arrays.pop("record_index", -1))
            arrays.pop("x_m", None)
            if 0 <= j <= k and (j in need or snap.stem == "B"):
                frames[j] = arrays
        missing = sorted(need - set(frames))
        if missing:
            log.info("the finished test in %s lacks the snapshot of record %d; the test starts from the beginning",
                     self.out, missing[0])
            return None
        for j, arrays in frames.items():
            _atomic_savez(self.out / "frames" / f"frame{j:05d}.npz", arrays)
        meta["extended"] = {"k": k, "seeded": sorted(frames)}
        meta["wall_s"] = 0.0  # this run's time from here: the finished test's is its own
        self.extended = meta["extended"]
        log.info("going on from the finished test at record %d (x = %.4g m)", k, x[-1])
        return loaded

    def _save_extension_point(self) -> None:
        """Keep the state after the last record for a longer test (:meth:`_extension`), where
        the test ends on a checkpoint boundary; elsewhere a longer test starts afresh."""
        path = self.out / EXTEND_FILE
        if self.n_records % self.checkpoint_every != 0:
            path.unlink(missing_ok=True)
            return
        # no wall time: the same test gives the same bytes; the snapshots' digests, so that only
        # the very files this test wrote are taken for its frames
        snaps = {p.name: dem_io.file_sha256(p) for p in sorted((self.out / "snapshots").glob("*.npz"))}
        meta = {"tag": EXTEND_TAG, "extend": self._extend_key(), "rows": self.rows, "k": self.k, "ref": self.ref,
                "snapshots": snaps}
        dem_io.save_state(path, self.sim.state, law=self.law, metadata=meta)

    def _config_key(self) -> dict:
        return {"rate": self.rate, "x_max": self.x_max, "record_every": self.record_every, "ramp": self.ramp,
                "phi_uw_deg": self.phi_uw_deg, "surcharge_Pa": self.surcharge_Pa, "dt": self.dt_user,
                "threads": self.threads, "law": self.law.table().tolist(), "n": int(self.state0.discs.n),
                "checkpoint_every": self.checkpoint_every, "state_sha256": self._state_digest()}

    def _state_digest(self) -> str:
        """:func:`dem.io.state_digest` of the initial state (computed once)."""
        if getattr(self, "_digest", None) is None:
            self._digest = dem_io.state_digest(self.state0)
        return self._digest

    def _stats(self, cf) -> dict:
        out = network_stats(cf, self.app.shear_plane_y, self.sim.positions(), self.mu, self.sim.n_discs)
        on_upper = (cf.kind != KIND_DISC_DISC) & (cf.j == self.ib["upper_box"])
        out["force_upper_x"] = float(-cf.force[on_upper, 0].sum())
        return out

    def _row(self, forces_avg, samples) -> list[float]:
        sim = self.sim
        pos, ang = sim.body_pose(self.ib["plate"])
        x = float(sim.body_pose(self.ib["lower_box"])[0][0] - self.ref["lower_x"])
        if forces_avg is None:
            forces_avg = sim.body_forces()
        f_up = float(forces_avg[self.ib["upper_box"], 0])
        f_low = float(-forces_avg[self.ib["lower_box"], 0])
        sfx = sum(s["sum_fx_plane"] for s in samples)
        sfy = sum(s["sum_fy_plane"] for s in samples)
        last = samples[-1]
        e = sim.energy()
        ext = e["external_work"]
        err = abs(e["residual"]) / abs(ext) if abs(ext) > 0 else 0.0
        return [
            sim.time, x, float(pos[1] - self.ref["plate_y"]), float(ang - self.ref["plate_angle"]),
            float(pos[0] - self.ref["plate_x"]), f_up, f_low, self.normal_load, f_up / self.normal_load,
            sfx / sfy if sfy > 0 else math.nan, math.nan, math.nan, float(last["contacts_across_plane"]),
            last["coordination"], last["sliding_fraction"], last["mobilised_friction"], last["coordination_plane"],
            last["sliding_fraction_plane"], last["mobilised_friction_plane"], e["kinetic"], e["strain"],
            e["potential"], ext, e["viscous"], e["friction"], err,
            last["sum_fx_plane"] / last["sum_fy_plane"] if last["sum_fy_plane"] > 0 else math.nan,
            last["force_upper_x"],
        ]

    def _write_frame(self, k: int, cf) -> None:
        _atomic_savez(self.out / "frames" / f"frame{k:05d}.npz", frame_arrays(self.sim, cf))

    def _checkpoint(self, wall: float) -> None:
        """Save the state and the record; continue from the saved state (see notes)."""
        state = self.sim.state
        meta = {"tag": STATE_FORMAT_TAG, "config": self._config_key(), "rows": self.rows, "k": self.k,
                "ref": self.ref, "wall_s": wall, "extended": self.extended}
        ck = dem_io.save_checkpoint(self.out / CHECKPOINT_FILE, state, law=self.law, metadata=meta)
        # The uninterrupted run restarts from the checkpointed state exactly as a resumed one
        # does, so both rebuild their neighbour lists at the same step and sum forces in the
        # same order: the records agree bit for bit.
        self.sim = Simulation(dem_io.read_state_file(ck).state, self.law,
                              gravity=(0.0, -self.g), dt=self.dt_user, threads=self.threads)

    def run(self, resume: bool = False, progress=None) -> ShearResult:
        """Run (or resume) the test and write its outputs.

        Parameters
        ----------
        resume : bool
            Continue from ``out_dir/checkpoint.npz`` when it exists; a damaged one is
            refused (logged) and the previous checkpoint, or else the start, is used.
            Without a checkpoint, a finished test of the same settings but a shorter (or
            the same) ``x_max`` in ``out_dir`` is gone on from (EXTENSION, class docstring).
        progress : callable, optional
            ``progress(x_m, x_max)`` where the run starts (0, or the resumed record), then after
            every record.

        Raises
        ------
        DEMError
            Another process is writing into ``out_dir`` (:func:`dem.io.hold_folder`).
        """
        with dem_io.hold_folder(self.out):
            return self._run(resume, progress)

    def _run(self, resume: bool, progress) -> ShearResult:
        t0 = time.perf_counter()
        self._prepare(resume)
        if progress is not None:  # where this run starts: 0, or a resumed test's checkpoint
            progress(self.rows[-1][1] if self.rows else 0.0, self.x_max)
        dt = self.sim.dt
        try:
            while self.k < self.n_records:
                k1 = self.k + 1
                step_end = int(math.ceil(_time_at(k1 * self.record_every, self.rate, self.ramp) / dt - 1e-9))
                n_total = max(1, step_end - self.sim.step)
                self.sim.body_forces(average=True, reset=True)
                samples = []
                done = 0
                for s in range(SUBSTEPS_PER_RECORD):
                    n = (n_total * (s + 1)) // SUBSTEPS_PER_RECORD - done
                    if n <= 0:
                        continue
                    ta = self.sim.time
                    tb = ta + n * dt
                    vx = (box_displacement(tb, self.rate, self.ramp) - box_displacement(ta, self.rate, self.ramp)) / (n * dt)
                    self.sim.set_body_velocity(self.ib["lower_box"], (float(vx), 0.0))
                    self.sim.run(n_steps=n)
                    done += n
                    cf = self.sim.contact_forces()
                    samples.append(self._stats(cf))
                forces = self.sim.body_forces(average=True, reset=True)
                self.k = k1
                self.rows.append(self._row(forces, samples))
                self._write_frame(self.k, cf)
                if progress is not None:
                    progress(self.rows[-1][1], self.x_max)
                if self.k % self.checkpoint_every == 0 and self.k < self.n_records:
                    self._checkpoint(self.wall_before + time.perf_counter() - t0)
        except BlowUpError as exc:
            path = dem_io.save_state(self.out / "blowup_state.npz", self.sim.state, law=self.law)
            raise BlowUpError(f"{exc} (state saved to {path})") from None
        return self._conclude(self.wall_before + time.perf_counter() - t0)

    # ------------------------------------------------------------------ outputs
    def _conclude(self, wall: float) -> ShearResult:
        rec = {name: np.array([r[c] for r in self.rows], dtype=np.float64) for c, name in enumerate(RECORD_COLUMNS)}
        rec["dilatancy_rate"] = dilatancy_rate(rec["x_m"], rec["y_m"])
        rec["ratio_corrected"] = corrected_ratio(rec["ratio_apparent"], rec["dilatancy_rate"], self.phi_uw_deg)
        write_timeseries(self.out / "timeseries.csv", rec)
        snaps = self._snapshots(rec)
        summary = summarise(rec, self)
        summary["wall_time_s"] = wall
        summary["snapshots"] = {k: str(v.name) for k, v in snaps.items()}
        final = self.sim.state
        dem_io.save_state(self.out / "final_state.npz", final, law=self.law)
        dem_io.write_text(self.out / "summary.json", json.dumps(summary, indent=2, sort_keys=True))
        self._write_run_json(completed=True, wall=wall, summary=summary)
        self._save_extension_point()
        # checkpoints first: a run killed here restarts from the start, not from a
        # checkpoint whose frames are gone
        dem_io.remove_checkpoints(self.out / CHECKPOINT_FILE)
        shutil.rmtree(self.out / "frames", ignore_errors=True)
        shutil.rmtree(self.out / VTK_FOLDER, ignore_errors=True)  # of an earlier test's snapshots (write_vtk)
        return ShearResult(rec, summary, snaps, final)

    def _snapshots(self, rec: dict) -> dict:
        x = rec["x_m"]
        k_peak = int(np.nanargmax(rec["ratio_apparent"][1:]) + 1) if x.size > 1 else 0
        wanted = {"A": 0, "B": k_peak, "C": x.size - 1}
        for xs in self.snapshots_at:
            wanted[f"x{round(xs * 1e4):03d}"] = int(np.argmin(np.abs(x - xs)))
        folder = self.out / "snapshots"
        folder.mkdir(exist_ok=True)
        for stale in folder.glob("*.npz"):  # of an earlier test in this folder, with other snapshots_at
            if stale.stem not in wanted:
                stale.unlink()
        paths = {}
        for name, k in wanted.items():
            src = self.out / "frames" / f"frame{k:05d}.npz"
            dst = folder / f"{name}.npz"
            arrays = _load_npz(src)
            arrays["record_index"] = np.array(k)
            arrays["x_m"] = np.array(x[k])
            _atomic_savez(dst, arrays)
            paths[name] = dst
        return paths

    def _write_run_json(self, completed: bool, wall: float | None = None, summary: dict | None = None) -> None:
        from dem import materials

        try:
            dt_report = materials.stable_time_step(self.law, discs=self.state0.discs)[1].summary()
        except Exception as exc:  # the report is informative only
            dt_report = f"unavailable: {exc}"
        info = {
            "stage": "shear", "completed": completed, "config": self.config, "settings": self._config_key(),
            "dt_s": self.sim.dt, "dt_choice": "user" if self.dt_user else f"engine safe step: {dt_report}",
            "versions": versions(), "git_revision": git_revision(), "wall_time_s": wall,
            "n_rods": int(self.state0.discs.n), "records": len(self.rows),
        }
        if summary is not None:
            info["summary"] = summary
        dem_io.write_text(self.out / "run.json", json.dumps(info, indent=2, sort_keys=True, default=str))


def write_timeseries(path: Path, rec: dict) -> None:
    """Write the record as CSV with a header of named columns (atomically)."""
    cols = [c for c in RECORD_COLUMNS]
    data = np.column_stack([rec[c] for c in cols])
    dem_io.atomic_write(path, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(cols), comments="",
                                                      fmt="%.10g"))


def read_timeseries(path) -> dict:
    """Read ``timeseries.csv`` back into a dict of arrays."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=np.float64) for name in data.dtype.names}


def summarise(rec: dict, test: ShearTest) -> dict:
    """Peak/residual ratios, dilatancy, corrected-vs-true agreement, inertial number."""
    x = rec["x_m"]
    a, t = rec["ratio_apparent"], rec["ratio_true"]
    kb = int(np.nanargmax(a[1:]) + 1) if x.size > 1 else 0
    tail = x >= x[-1] - 0.2 * x[-1]
    up_to_peak = slice(1, kb + 1)
    ok = np.isfinite(t) & (x > test.ramp)
    d = test.state0.discs
    d_mean = float(2 * d.r.mean())
    gamma_dot = test.rate / (SHEAR_ZONE_DIAMETERS * d_mean)
    inertial = gamma_dot * d_mean * math.sqrt(float(d.mass.sum() / (np.pi * (d.r**2).sum())) / test.surcharge_Pa)
    if inertial > QUASI_STATIC_I:
        log.warning("inertial number %.2g > %.0e: the shear rate %.3g m/s is not quasi-static; lower test.rate_m_per_s",
                    inertial, QUASI_STATIC_I, test.rate)
    return {
        "peak_ratio_apparent": float(a[kb]), "x_peak_m": float(x[kb]),
        "peak_ratio_true": float(np.nanmax(t[1:])) if x.size > 1 else math.nan,
        "ratio_true_at_peak": float(t[kb]),
        "residual_ratio_apparent": float(np.nanmean(a[tail])), "residual_ratio_true": float(np.nanmean(t[tail])),
        "max_dilatancy_rate": float(np.nanmax(rec["dilatancy_rate"])),
        "max_dilatancy_rate_to_peak": float(np.nanmax(rec["dilatancy_rate"][up_to_peak])) if kb > 0 else math.nan,
        "min_y_m": float(rec["y_m"].min()), "final_y_m": float(rec["y_m"][-1]),
        "rms_corrected_minus_true": float(np.sqrt(np.nanmean((rec["ratio_corrected"][ok] - t[ok]) ** 2))) if ok.any() else math.nan,
        "rms_apparent_minus_true": float(np.sqrt(np.nanmean((a[ok] - t[ok]) ** 2))) if ok.any() else math.nan,
        "max_energy_error": float(np.nanmax(rec["energy_error"][x > test.ramp])) if np.any(x > test.ramp) else math.nan,
        "final_energy_error": float(rec["energy_error"][-1]),
        "inertial_number": inertial, "quasi_static": inertial <= QUASI_STATIC_I,
        "n_records": int(x.size), "rate_m_per_s": test.rate, "dt_s": test.sim.dt,
    }
