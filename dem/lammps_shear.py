"""Export the direct shear test of a settled specimen as a LAMMPS deck, and read its output.

:func:`export_shear_deck` writes ``in.shear`` (the input deck, with a README-like comment
header), ``data.shear`` (the particles) and ``plate.rigid`` (the loading plate's mass,
centre of mass and inertia) for the whole test of :class:`dem.shear.ShearTest`; the deck
writes ``series.lammps`` (the record, in our column names), ``final_rods.dump`` and the
contact dumps of the shear plane; ``rodshear_deck.json`` keeps what reading them needs.
:func:`read_lammps_series` turns ``series.lammps`` into a dict of arrays;
:func:`lammps_time_series` adds the true ratio, the contacts across the plane, the dilatancy
rate and the corrected ratio, defined as in :mod:`dem.shear`; :func:`run_shear_deck` runs
``lmp`` on an exported folder and returns the latter. LAMMPS runs the deck in parallel
unchanged: ``mpirun -np 8 lmp -in in.shear``.

How the model maps onto LAMMPS (checked with LAMMPS 29 Sep 2021, Debian ``lammps`` 20220106)
-------------------------------------------------------------------------------------------
* ``units si``, ``dimension 2``, ``atom_style sphere``, ``fix enforce2d``; a model per metre
  of rod is a LAMMPS system of 1 m thick rods. The data file carries the density
  ``rho' = 3 m / (4 pi r^3)`` (LAMMPS makes a sphere's mass ``4/3 pi r^3 rho`` even in 2D),
  which gives back our ``m = rho pi r^2`` per metre; LAMMPS forces are then N per metre of rod
  (``kn delta`` with ``kn`` in (N/m)/m, ``m g`` with ``m`` in kg/m). The test checks this: the
  vertical force on the two box halves, averaged over the run, equals the weight of the
  rods and the plate plus the surcharge in N/m (to 0.1 %).
* Contact law: ``pair_style granular`` with ``hooke ... tangential linear_history ...
  damping velocity limit_damping`` (:mod:`dem.lammps`), one ``pair_coeff`` per pair of atom
  types: 1 rods (disc-disc law), 2 lower-box and 3 upper-box wall particles (disc-box law),
  4 plate particles (disc-plate law). Wall, box and plate particles do not interact with
  each other (``neigh_modify exclude type``), as in the engine, where bodies touch only discs.
* Box halves: rows of small discs along every face a rod can reach (see "Wall particles"),
  not integrated. The lower half's particles follow ``fix move variable`` with the
  engine's half-cosine ramp of the rate (:func:`dem.shear.box_displacement`) and, after the
  ramp, ``fix move linear`` (the same motion without evaluating formulas every step); the
  upper half's are never moved.
* Loading plate: a row of equal discs along its bottom face (the only face rods touch),
  made one rigid body by ``fix rigid single`` (one body: the single style sums its force
  over all processors once per step, which is what rigid/small would do for one body
  too). ``plate.rigid`` (the ``infile`` keyword) gives it the mass, centre of mass and
  moment of inertia of our rectangular plate exactly; the particle masses add up to the
  same mass, so ``fix gravity`` gives it its weight. The surcharge is ``fix addforce`` with
  force per particle = surcharge x width / count. Weight and load act on the row, ``t/2 - a``
  below the centre of mass where the engine applies them (``t`` the plate thickness): for a
  tilt ``theta`` that adds a restoring torque ``(load + weight) (t/2 - a) theta``, 30 theta N m/m
  for the paper's plate, some 1e-7 of the tilt stiffness of the rods under it (a second
  row on the top face would remove it at the cost of as many particles again).
* Rods: ``fix nve/sphere disc`` (``I = m r^2 / 2``), ``fix gravity``.
* Output (``fix print``, every ``record_every`` of shear displacement at the steady rate):
  ``t_s, x_m`` (lower-box displacement), ``y_m`` (plate centre rise), ``plate_dx_m``,
  ``plate_tilt_rad``, and the horizontal and vertical forces the rods exert on each half,
  each the average over the record interval (``fix ave/time``, sampled every few steps) as in
  :class:`dem.shear.ShearTest`: ``force_upper_N_per_m`` = x force on the upper half,
  ``force_lower_N_per_m`` = x force the drive exerts on the lower half (minus the rods' force
  on it), ``normal_load_N_per_m`` = surcharge x width + plate weight, ``ratio_apparent`` =
  force_upper / normal load (the engine's definition); ``force_lower_y_N_per_m`` and
  ``force_upper_y_N_per_m`` are the vertical forces of the rods on each half (negative =
  down). The first row is the start, with instantaneous forces.
* Contacts across the shear plane (``plane_contacts.dump``, ``plane_rods.dump``): the rods of
  a band of ``PLANE_BAND_RADII`` largest radii around the plane (a dynamic group) and the
  rod-rod pairs among them (``compute pair/local fx fy force p1 p2`` = normal force on the
  first atom, its size, tangential force on it; ``compute property/local patom1 patom2``),
  dumped ``SUBSTEPS_PER_RECORD`` times a record as :class:`dem.shear.ShearTest` samples them.
  :func:`plane_samples` passes each sample to :func:`dem.shear.network_stats` as a
  :class:`dem.engine.ContactForces` (touching rod-rod contacts only, force on the rod above
  the plane); :func:`lammps_time_series` sums the samples of a record interval into
  ``ratio_true`` = sum fx / sum fy and takes ``contacts_across_plane`` at the record, then
  applies :func:`dem.shear.dilatancy_rate` and :func:`dem.shear.corrected_ratio` (with the
  export's ``phi_uw_deg``, kept in ``rodshear_deck.json`` with the plane height). LAMMPS's
  ``single()`` evaluates a contact with its tangential spring as updated in that step,
  the engine's read-out with the spring before the update (a difference of one step's
  spring increment, ~0.1 % of the force on the upper box in a check). The band was checked
  against a dump of every rod pair (identical sums) and a 2-process run (identical to 1e-9).

Wall particles (bumpiness)
--------------------------
Our box faces are flat; wall particles of radius ``a`` at spacing ``s`` are bumpy. A rod of
radius ``R`` between two of them sits ``h = (R + a) - sqrt((R + a)^2 - (s/2)^2) ~ s^2 / (8 (R + a))``
closer to the face than on top of one, and a rod sliding along the face meets slopes up
to ``asin(s / (2 (R + a)))``. Convex corners of the polygons are rounded with radius ``a``, a
notch about ``a^2 / (2 (R + a))`` deep where the polygon has a sharp corner. The defaults,
``a = s = 0.04 r_min`` (0.1 mm for the paper's 0.5 cm rods), give ``h`` = 0.5 um and a 2 um
corner notch (vs. a dilatancy of tens of um over 0.1 cm of shear) and slopes up to 1.1 degree
(vs. the 16 degree friction). A rod in a pocket touches two particles, so the wall's
normal stiffness is up to twice ``kn`` (the specimen's
compliance is in its many rod contacts, so this hardly shows); a rod sliding along a face
passes its tangential spring from particle to particle, which costs nothing measurable
because the spring reaches the Coulomb limit within ``mu Fn / ks`` ~ 0.4 um of travel, far
less than ``s``. A rod–wall-particle contact is a disc pair for LAMMPS, so its friction
torque arm is ``R - delta/2`` rather than the engine's ``R`` for walls (a 1e-5 relative
difference at these overlaps). Smaller ``s`` is smoother and costs particles (~perimeter / s);
LAMMPS warns that gravity on a rigid body of overlapping particles may be wrong, which
does not apply here: the particle masses add up to the plate's mass exactly.

What LAMMPS cannot take from the settled state
----------------------------------------------
* The tangential spring history of the contacts: LAMMPS starts every contact with an
  empty spring, so the friction forces of the settled packing are gone at ``t = 0`` and the
  specimen re-equilibrates during the start of the ramp (the count is returned).
* Reference overlaps (``delta0``, digitisation overlaps that exert no force in the engine):
  pair granular has no such thing and would push them apart with ``kn delta0``. By default
  the export refuses them; ``reference_overlaps="shrink"`` exports each disc that carries one
  with its radius reduced so that none exerts force at the start (its mass kept), which
  loosens that disc's other contacts by as much.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from dem import io as dem_io
from dem.apparatus import GRAVITY, Apparatus
from dem.errors import DEMError
from dem.lammps import LAMMPS_SKIN_FRACTION, LAMMPS_TIMEOUT, _check_law, _f, _law_keywords, run_lmp
from dem.engine import ContactForces
from dem.model import KIND_DISC_DISC, ContactLaw, State
from dem.shear import SUBSTEPS_PER_RECORD, _time_at, corrected_ratio, dilatancy_rate, network_stats

log = logging.getLogger(__name__)

__all__ = [
    "DECK_NAME", "DATA_NAME", "RIGID_NAME", "SERIES_NAME", "FINAL_DUMP_NAME", "PLANE_CONTACTS_NAME",
    "PLANE_RODS_NAME", "DECK_META_NAME", "SERIES_COLUMNS", "DERIVED_COLUMNS", "TIMESERIES_COLUMNS",
    "export_shear_deck", "read_lammps_series", "lammps_time_series", "plane_samples", "read_final_rods",
    "run_shear_deck", "wall_bumpiness",
]

DECK_NAME = "in.shear"
DATA_NAME = "data.shear"
RIGID_NAME = "plate.rigid"
SERIES_NAME = "series.lammps"
FINAL_DUMP_NAME = "final_rods.dump"
PLANE_CONTACTS_NAME = "plane_contacts.dump"
PLANE_RODS_NAME = "plane_rods.dump"
DECK_META_NAME = "rodshear_deck.json"

# Constants of the export -------------------------------------------------------------
#: Wall-particle radius as a fraction of the smallest rod radius: the convex corners of the
#: box (the top corners of the lower half's walls at the shear plane, the plate's bottom
#: corners) are rounded with this radius, which leaves a notch ~ a^2 / (2 (R + a)) deep
#: there (2 um for a = 0.1 mm, 40 um for 0.5 mm); the bumps of a face hardly depend on it.
#: Equal to the spacing: neighbours overlap by half (they do not interact).
WALL_RADIUS_FRACTION = 0.04
#: Wall-particle spacing as a fraction of the smallest rod radius: 0.04 r_min gives a bump
#: height of 0.5 um and slopes up to 1.1 degree for the paper's rods (module docstring); 0.08
#: r_min halves the particles (and LAMMPS's time) and agreed as well with the engine on the
#: test specimen (RMS 0.028 vs 0.038 in (tau/sigma)_a: both within a chaotic run's scatter).
WALL_SPACING_FRACTION = 0.04
#: A wall particle is written only if it can come within this many of its radii of the
#: region the rods can occupy during the test (faces no rod can reach cost particles only).
WALL_REACH_RADII = 1.5
#: Force samples of a record's average are taken at most this many steps apart: each of the
#: four reductions loops over every atom, wall particles included; 10 steps (1.7 us at the
#: paper's step) still resolve the contact period (2 pi sqrt(m/kn) = 15 us for a 0.5 cm
#: rod), so the average over a record (thousands of steps) is the same.
FORCE_SAMPLE_STEPS = 10
#: Margin of the LAMMPS simulation box beyond everything, in largest rod diameters.
BOX_MARGIN_DIAMETERS = 4.0
#: Half-width of the band around the shear plane whose rods and rod-rod pairs are dumped,
#: in largest rod radii: both centres of a contact across the plane lie within
#: ``r_i + r_j <= 2 r_max`` of it; 2.05 leaves room for round-off and shrunk radii. The
#: band keeps the dumps to a few rows of rods (a whole-specimen dump at five samples a
#: record would take hundreds of MB for 2000 rods sheared 1 cm; the band, some 20 MB).
PLANE_BAND_RADII = 2.05

SERIES_COLUMNS = (
    "step", "t_s", "x_m", "y_m", "plate_dx_m", "plate_tilt_rad", "force_lower_N_per_m", "force_upper_N_per_m",
    "force_lower_y_N_per_m", "force_upper_y_N_per_m", "normal_load_N_per_m", "ratio_apparent",
)
#: Columns :func:`lammps_time_series` adds to the record, as defined in :mod:`dem.shear`.
DERIVED_COLUMNS = ("ratio_true", "ratio_corrected", "dilatancy_rate", "contacts_across_plane")
TIMESERIES_COLUMNS = SERIES_COLUMNS + DERIVED_COLUMNS

TYPE_ROD, TYPE_LOWER, TYPE_UPPER, TYPE_PLATE = 1, 2, 3, 4


def wall_bumpiness(rod_radius: float, wall_radius: float, wall_spacing: float) -> tuple[float, float]:
    """Bump height (m) and largest slope (rad) of a row of wall particles seen by a rod.

    Parameters
    ----------
    rod_radius, wall_radius, wall_spacing : float
        Rod radius ``R``, wall-particle radius ``a`` and spacing ``s``, m.

    Returns
    -------
    height : float
        ``(R + a) - sqrt((R + a)^2 - (s/2)^2)``, m: how much closer to the face a rod sits
        between two particles than on top of one.
    slope : float
        ``asin(s / (2 (R + a)))``, rad.
    """
    c = rod_radius + wall_radius
    half = 0.5 * wall_spacing
    if half >= c:
        raise DEMError("wall spacing is wider than a rod plus a wall particle; rods would fall between them")
    return c - math.sqrt(c * c - half * half), math.asin(half / c)


def _face_particles(vertices: np.ndarray, a: float, s: float, edges=None) -> np.ndarray:
    """Centres of particles of radius ``a`` lining the edges of a closed polygon, inside it.

    Each edge gets equally spaced centres (spacing <= ``s``) offset by ``a`` into the solid,
    from ``a`` after its start to ``a`` before its end, so that the particles' surface is
    the face and convex corners are rounded with radius ``a``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    m = v.shape[0]
    x, y = v[:, 0], v[:, 1]
    ccw = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
    out = []
    for e in range(m) if edges is None else edges:
        p, q = v[e], v[(e + 1) % m]
        d = q - p
        length = float(np.hypot(*d))
        if length <= 2 * a:
            continue
        u = d / length
        inward = np.array([-u[1], u[0]]) if ccw else np.array([u[1], -u[0]])
        count = max(2, int(math.ceil((length - 2 * a) / s - 1e-9)) + 1)
        t = np.linspace(a, length - a, count)
        out.append(p + t[:, None] * u + a * inward)
    return np.concatenate(out) if out else np.zeros((0, 2))


def _within(points: np.ndarray, lo, hi, dist: float) -> np.ndarray:
    """Points within ``dist`` of the rectangle ``[lo, hi]``."""
    gap = np.maximum(np.maximum(np.asarray(lo) - points, points - np.asarray(hi)), 0.0)
    return np.hypot(gap[:, 0], gap[:, 1]) <= dist


def _shrink_for_reference_overlaps(state: State) -> np.ndarray:
    """Radius reduction per disc (m) that removes every reference overlap's force."""
    d, c = state.discs, state.contacts
    cut = np.zeros(d.n)
    keep = c.delta0 > 0
    dd = keep & (c.kind == KIND_DISC_DISC)
    # half of each pair's reference overlap from each disc; all of a wall's from the disc
    np.maximum.at(cut, c.i[dd], 0.5 * c.delta0[dd])
    np.maximum.at(cut, c.j[dd], 0.5 * c.delta0[dd])
    wall = keep & (c.kind != KIND_DISC_DISC)
    np.maximum.at(cut, c.i[wall], c.delta0[wall])
    return cut


def _ramp_variables(rate: float, ramp: float, dt: float) -> list[str]:
    """LAMMPS variables ``dx`` and ``vx`` of the lower box: :func:`dem.shear.box_displacement`."""
    lines = [f"variable t equal step*{_f(dt)}"]
    if ramp <= 0:
        return lines
    t_r = 2.0 * ramp / rate
    lines += [
        f"variable tr equal {_f(t_r)}",
        f"variable dx equal (v_t<v_tr)*{_f(rate)}*(0.5*v_t-v_tr/(2*PI)*sin(PI*v_t/v_tr))"
        f"+(v_t>=v_tr)*({_f(ramp)}+{_f(rate)}*(v_t-v_tr))",
        f"variable vx equal (v_t<v_tr)*{_f(rate)}*0.5*(1-cos(PI*v_t/v_tr))+(v_t>=v_tr)*{_f(rate)}",
    ]
    return lines


def export_shear_deck(state: State, apparatus: Apparatus, law: ContactLaw, out_dir, *, rate: float = 0.01,
                      x_max: float = 0.01, surcharge_Pa: float = 49.0e3, dt: float | None = None,
                      record_every: float = 5e-5, ramp: float = 2e-4, gravity: float = GRAVITY,
                      wall_radius: float | None = None, wall_spacing: float | None = None,
                      reference_overlaps: str = "error", phi_uw_deg: float = 16.0) -> dict:
    """Write a LAMMPS deck of the direct shear test of a settled specimen.

    Parameters
    ----------
    state : dem.model.State
        Settled state with bodies ``lower_box``, ``upper_box`` and ``plate`` (from
        :func:`dem.settle.settle` / ``rodshear settle``).
    apparatus : dem.apparatus.Apparatus
        The box the state was settled in.
    law : dem.model.ContactLaw
        Contact law; it must be one LAMMPS has (:mod:`dem.lammps`).
    out_dir : str or Path
        Output folder (created).
    rate : float
        Shear rate of the lower half, m/s.
    x_max : float
        Final shear displacement, m.
    surcharge_Pa : float
        Surcharge, Pa (the plate carries ``surcharge_Pa * width`` N/m).
    dt : float, optional
        Time step, s; default the engine's safe step for these discs and law.
    record_every : float
        Record interval of shear displacement at the steady rate, m.
    ramp : float
        Displacement over which the rate is ramped up (half-cosine), m; 0 for none.
    gravity : float
        m/s^2 along -y.
    wall_radius, wall_spacing : float, optional
        Wall-particle radius and spacing, m (defaults :data:`WALL_RADIUS_FRACTION` and
        :data:`WALL_SPACING_FRACTION` of the smallest rod radius).
    reference_overlaps : {"error", "shrink"}
        What to do with reference overlaps (``delta0``) of the state (module docstring).
    phi_uw_deg : float
        Rod–box friction angle, degrees: not used by the deck (the wall laws carry their
        own friction), recorded in :data:`DECK_META_NAME` for the box-friction correction
        of :func:`lammps_time_series` (as ``ShearTest(phi_uw_deg=...)``).

    Returns
    -------
    dict
        ``deck``, ``data``, ``rigid`` (paths); ``n_rods``, ``n_lower``, ``n_upper``,
        ``n_plate`` (particle counts); ``n_steps``, ``record_steps``, ``dt_s``;
        ``normal_load_N_per_m``, ``plate_mass_kg_per_m``; ``wall_radius_m``,
        ``wall_spacing_m``, ``bump_height_m``, ``bump_slope_rad`` (for the smallest rod);
        ``history_dropped`` (contacts whose tangential spring was not exported),
        ``shrunk_rods`` and ``max_shrink_m``; ``plane_sample_steps`` (steps between the
        contact samples) and ``meta`` (path of :data:`DECK_META_NAME`).

    Raises
    ------
    dem.errors.DEMError
        A state without the apparatus bodies, a law LAMMPS cannot express, reference
        overlaps with ``reference_overlaps="error"``, or bad numbers.
    """
    _check_law(law)
    for name, value in (("rate", rate), ("x_max", x_max), ("record_every", record_every), ("gravity", gravity)):
        if not (np.isfinite(value) and value > 0):
            raise DEMError(f"export {name} must be > 0, got {value!r}")
    if not (np.isfinite(surcharge_Pa) and surcharge_Pa >= 0):
        raise DEMError(f"surcharge must be >= 0 Pa, got {surcharge_Pa!r}")
    if not (np.isfinite(ramp) and ramp >= 0):
        raise DEMError(f"ramp must be >= 0 m, got {ramp!r}")
    if not (np.isfinite(phi_uw_deg) and 0 <= phi_uw_deg < 90):
        raise DEMError(f"phi_uw_deg must be in [0, 90) degrees, got {phi_uw_deg!r}")
    if reference_overlaps not in ("error", "shrink"):
        raise DEMError(f"reference_overlaps must be 'error' or 'shrink', got {reference_overlaps!r}")
    ib = {n: state.body_index(n) for n in ("lower_box", "upper_box", "plate")}
    d = state.discs
    if d.n == 0:
        raise DEMError("the state has no rods")
    if np.any(d.fixed):
        raise DEMError("the state has fixed discs; the export knows only free rods and the apparatus bodies")
    if not np.allclose(d.inertia, 0.5 * d.mass * d.r**2, rtol=1e-12, atol=0):
        raise DEMError("fix nve/sphere disc assumes solid discs (I = m r^2 / 2); these discs have other inertias")
    from dem import materials

    if dt is None:
        dt = float(materials.stable_time_step(law, discs=d)[0])
    dt = float(dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise DEMError(f"time step must be > 0 s, got {dt!r}")
    materials.check_time_step(dt, law, discs=d)  # the engine's bound holds for LAMMPS's Verlet too

    c = state.contacts
    has_ref = c.delta0 > 0
    r = d.r.copy()
    shrink = np.zeros(d.n)
    if np.any(has_ref):
        if reference_overlaps == "error":
            raise DEMError(
                f"the settled state carries {int(has_ref.sum())} reference overlaps (up to "
                f"{c.delta0.max() * 1e6:.2g} um) that LAMMPS would push apart; export with "
                "reference_overlaps='shrink' (CLI: --reference-overlaps shrink) to shrink those rods")
        shrink = _shrink_for_reference_overlaps(state)
        r = r - shrink
        if np.any(r <= 0.5 * d.r):
            raise DEMError("a reference overlap is deeper than half a rod radius; this state cannot be exported")
    history = int(np.sum(c.shear != 0))
    if history:
        log.info("LAMMPS starts without the tangential spring history of %d contacts (module docstring)", history)

    r_min, r_max = float(r.min()), float(r.max())
    a = WALL_RADIUS_FRACTION * r_min if wall_radius is None else float(wall_radius)
    s = WALL_SPACING_FRACTION * r_min if wall_spacing is None else float(wall_spacing)
    if not (a > 0 and s > 0 and math.isfinite(a) and math.isfinite(s)):
        raise DEMError(f"wall_radius and wall_spacing must be > 0 m, got {a!r}, {s!r}")
    bump_h, bump_slope = wall_bumpiness(r_min, a, s)

    lower = state.bodies[ib["lower_box"]]
    upper = state.bodies[ib["upper_box"]]
    plate = state.bodies[ib["plate"]]
    if abs(lower.position[0] - apparatus.lower_box().position[0]) > 1e-12 or lower.angle != 0:
        raise DEMError("the lower box is not where the apparatus puts it (a sheared state, or another apparatus); "
                       "export the state `rodshear settle` wrote")
    w = apparatus.width
    plate_v = plate.world_vertices()
    reach_top = float(plate_v[:, 1].max()) + x_max + 2 * r_max
    # rods stay in [0, w + x_max] x [0, under the plate]; the lower box moves by up to x_max
    xy_lower = _face_particles(lower.world_vertices(), a, s)
    xy_lower = xy_lower[_within(xy_lower, (-x_max, 0.0), (w + x_max, reach_top), WALL_REACH_RADII * a)]
    xy_upper = _face_particles(upper.world_vertices(), a, s)
    xy_upper = xy_upper[_within(xy_upper, (0.0, 0.0), (w + x_max, reach_top), WALL_REACH_RADII * a)]
    # plate: a row along the bottom face (vertices 0-1) of Apparatus.plate
    if plate_v.shape[0] != 4:
        raise DEMError("the plate is not the apparatus's rectangle; export a state from `rodshear settle`")
    xy_plate = bottom = _face_particles(plate_v, a, s, edges=[0])
    if len(xy_lower) == 0 or len(xy_upper) == 0 or len(xy_plate) < 2:
        raise DEMError("the box halves or the plate got no wall particles; use a wall spacing well below the box size")

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_rod, n_lo, n_up, n_pl = d.n, len(xy_lower), len(xy_upper), len(xy_plate)
    load = surcharge_Pa * w
    g = float(gravity)
    normal_load = load + plate.mass * g
    m_pl = plate.mass / n_pl

    # ------------------------------------------------------------------ data file
    every = np.concatenate([d.xy, xy_lower, xy_upper, xy_plate])
    lo = every.min(axis=0) - BOX_MARGIN_DIAMETERS * 2 * r_max
    hi = every.max(axis=0) + BOX_MARGIN_DIAMETERS * 2 * r_max
    hi[0] += x_max
    rho_rod = 3.0 * d.mass / (4.0 * math.pi * r**3)
    rho_wall = 3.0 * (2700.0 * math.pi * a * a) / (4.0 * math.pi * a**3)  # never integrated
    rho_pl = 3.0 * m_pl / (4.0 * math.pi * a**3)
    n_all = n_rod + n_lo + n_up + n_pl
    lines = [f"LAMMPS data file written by rodshear dem.lammps_shear ({n_rod} rods)", "", f"{n_all} atoms",
             "4 atom types", "", f"{_f(lo[0])} {_f(hi[0])} xlo xhi", f"{_f(lo[1])} {_f(hi[1])} ylo yhi",
             f"{_f(-r_max)} {_f(r_max)} zlo zhi", "", "Atoms # sphere", ""]
    k = 0
    for i in range(n_rod):
        k += 1
        lines.append(f"{k} {TYPE_ROD} {_f(2 * r[i])} {_f(rho_rod[i])} {_f(d.xy[i, 0])} {_f(d.xy[i, 1])} 0.0")
    for typ, pts, rho in ((TYPE_LOWER, xy_lower, rho_wall), (TYPE_UPPER, xy_upper, rho_wall),
                          (TYPE_PLATE, xy_plate, rho_pl)):
        for p in pts:
            k += 1
            lines.append(f"{k} {typ} {_f(2 * a)} {_f(rho)} {_f(p[0])} {_f(p[1])} 0.0")
    lines += ["", "Velocities", ""]
    for i in range(n_rod):
        lines.append(f"{i + 1} {_f(d.v[i, 0])} {_f(d.v[i, 1])} 0.0 0.0 0.0 {_f(d.omega[i])}")
    for j in range(n_rod + 1, n_all + 1):
        lines.append(f"{j} 0.0 0.0 0.0 0.0 0.0 0.0")
    data_path = out / DATA_NAME
    _write(data_path, "\n".join(lines) + "\n")

    # ------------------------------------------------------------------ rigid plate
    ang = plate.angle
    lx, ly = apparatus.plate_width, apparatus.plate_thickness
    # rectangle's second moments in the world axes (2D: only izz enters the dynamics)
    ixx = plate.mass * (ly**2 * math.cos(ang) ** 2 + lx**2 * math.sin(ang) ** 2) / 12.0
    iyy = plate.mass * (lx**2 * math.cos(ang) ** 2 + ly**2 * math.sin(ang) ** 2) / 12.0
    ixy = -plate.mass * (lx**2 - ly**2) * math.sin(ang) * math.cos(ang) / 12.0
    rigid_path = out / RIGID_NAME
    _write(rigid_path, "# rodshear loading plate: id mass xcm ycm zcm ixx iyy izz ixy ixz iyz "
           "vxcm vycm vzcm lx ly lz ixcm iycm izcm (SI, per metre of rod)\n1\n"
           f"1 {_f(plate.mass)} {_f(plate.position[0])} {_f(plate.position[1])} 0.0 {_f(ixx)} {_f(iyy)} "
           f"{_f(plate.inertia)} {_f(ixy)} 0.0 0.0 {_f(plate.velocity[0])} {_f(plate.velocity[1])} 0.0 "
           f"0.0 0.0 {_f(plate.inertia * plate.omega)} 0 0 0\n")

    # ------------------------------------------------------------------ deck
    t_end = _time_at(x_max, rate, ramp)
    n_steps = int(math.ceil(t_end / dt - 1e-9))
    rec = max(1, int(round(record_every / rate / dt)))
    if rec >= 10 * FORCE_SAMPLE_STEPS:  # a whole number of samples per record (x off by < 5 steps)
        rec = int(round(rec / FORCE_SAMPLE_STEPS)) * FORCE_SAMPLE_STEPS
    elif rec >= SUBSTEPS_PER_RECORD:
        rec = int(round(rec / SUBSTEPS_PER_RECORD)) * SUBSTEPS_PER_RECORD
    # the contact network is sampled as often per record as ShearTest samples it
    plane_every = rec // SUBSTEPS_PER_RECORD if rec % SUBSTEPS_PER_RECORD == 0 else rec
    n_steps = max(1, int(round(n_steps / rec))) * rec  # a whole number of records: the last within rec/2 of x_max
    # the ramp's run ends on a record step, so no averaging window spans the two runs
    n_ramp = min(n_steps, int(math.ceil(2.0 * ramp / rate / dt / rec - 1e-9)) * rec) if ramp > 0 else 0
    first_lo = n_rod + 1
    y_plane = float(apparatus.shear_plane_y)
    band = PLANE_BAND_RADII * r_max
    sample = next(k for k in range(min(FORCE_SAMPLE_STEPS, rec), 0, -1) if rec % k == 0)
    first_pl = n_rod + n_lo + n_up + 1
    left_id, right_id = first_pl, first_pl + bottom.shape[0] - 1
    x_left, x_right = bottom[0], bottom[-1]
    tilt0 = math.atan2(x_right[1] - x_left[1], x_right[0] - x_left[0])
    types = {TYPE_ROD: "rods", TYPE_LOWER: "lower box", TYPE_UPPER: "upper box", TYPE_PLATE: "plate"}
    laws = {TYPE_ROD: law.disc_disc, TYPE_LOWER: law.disc_box, TYPE_UPPER: law.disc_box, TYPE_PLATE: law.disc_plate}
    header = _header(n_rod, n_lo, n_up, n_pl, a, s, bump_h, bump_slope, rate, x_max, ramp, dt, n_steps, rec,
                     surcharge_Pa, normal_load, history, int((shrink > 0).sum()), float(shrink.max()))
    deck = header + [
        "units si", "dimension 2", "boundary f f p", "atom_style sphere", "atom_modify map array",
        "comm_modify vel yes", "newton off",
        f"read_data {DATA_NAME}",
        f"group rods type {TYPE_ROD}", f"group lower type {TYPE_LOWER}", f"group upper type {TYPE_UPPER}",
        f"group plate type {TYPE_PLATE}", "group heavy union rods plate",
        "pair_style granular",
    ]
    for ti in range(1, 5):
        for tj in range(ti, 5):
            # wall-wall pairs are excluded from the neighbour lists; any law satisfies pair_coeff
            p = laws[tj] if ti == TYPE_ROD else law.disc_box
            deck.append(f"pair_coeff {ti} {tj} {_law_keywords(p, law)}  # {types[ti]} - {types[tj]}")
    deck += [
        f"neighbor {_f(LAMMPS_SKIN_FRACTION * r_min)} bin",
        "neigh_modify delay 0 every 1 check yes",
        "neigh_modify exclude type 2 2 exclude type 2 3 exclude type 2 4 exclude type 3 3 "
        "exclude type 3 4 exclude type 4 4",
        f"timestep {_f(dt)}",
        "fix integrate rods nve/sphere disc",
        f"fix plate plate rigid single infile {RIGID_NAME}",
        *_ramp_variables(rate, ramp, dt),
        # a NULL displacement-and-velocity pair would integrate that direction under the
        # rods' forces, so y is pinned by a zero variable (2D: z must be NULL)
        *(["variable zero equal 0.0", "fix drive lower move variable v_dx v_zero NULL v_vx v_zero NULL"]
          if n_ramp > 0 else [f"fix drive lower move linear {_f(rate)} 0.0 0.0"]),
        f"fix weight heavy gravity {_f(g)} vector 0.0 -1.0 0.0",
        f"fix load plate addforce 0.0 {_f(-load / n_pl)} 0.0",
        "fix plane heavy enforce2d",
        "compute fxl lower reduce sum fx", "compute fyl lower reduce sum fy",
        "compute fxu upper reduce sum fx", "compute fyu upper reduce sum fy",
        f"fix avg all ave/time {sample} {rec // sample} {rec} c_fxl c_fyl c_fxu c_fyu",
        f"variable xbox equal x[{first_lo}]-({_f(xy_lower[0, 0])})",
        f"variable yplate equal f_plate[1][2]-({_f(plate.position[1])})",
        f"variable dxplate equal f_plate[1][1]-({_f(plate.position[0])})",
        f"variable tilt equal atan2(y[{right_id}]-y[{left_id}],x[{right_id}]-x[{left_id}])-({_f(tilt0)})",
        f"variable nload equal {_f(normal_load)}",
        "variable fl equal -f_avg[1]", "variable flv equal f_avg[2]",
        "variable fu equal f_avg[3]", "variable fuv equal f_avg[4]",
        "variable ratio equal v_fu/v_nload",
        "variable fl0 equal -c_fxl", "variable flv0 equal c_fyl",
        "variable fu0 equal c_fxu", "variable fuv0 equal c_fyu",
        "thermo_style custom step time ke c_fxl c_fyl c_fxu c_fyu",
        "thermo_modify format float %.10g lost error norm no",
        f"thermo {max(rec, n_steps // 20)}",
        # rods near the shear plane and their rod-rod pairs, SUBSTEPS_PER_RECORD times a record
        f"region band block INF INF {_f(y_plane - band)} {_f(y_plane + band)} INF INF units box",
        f"group band dynamic rods region band every {plane_every}",
        "compute pairf band pair/local fx fy force p1 p2 cutoff radius",
        "compute pairid band property/local patom1 patom2 cutoff radius",
        f"dump plane band local {plane_every} {PLANE_CONTACTS_NAME} c_pairid[1] c_pairid[2] c_pairf[1] c_pairf[2] "
        "c_pairf[3] c_pairf[4] c_pairf[5]",
        "dump_modify plane format float %.10g",
        f"dump planerods band custom {plane_every} {PLANE_RODS_NAME} id x y radius",
        "dump_modify planerods sort id format float %.12g",
        "run 0 post no",
        f'print "# {" ".join(SERIES_COLUMNS)}" file {SERIES_NAME} screen no',
        'print "$(step) $(v_t:%.10g) $(v_xbox:%.10g) $(v_yplate:%.10g) $(v_dxplate:%.10g) $(v_tilt:%.10g) '
        '$(v_fl0:%.10g) $(v_fu0:%.10g) $(v_flv0:%.10g) $(v_fuv0:%.10g) $(v_nload:%.10g) '
        f'$(v_fu0/v_nload:%.10g)" append {SERIES_NAME} screen no',
        f'fix record all print {rec} "$(step) $(v_t:%.10g) $(v_xbox:%.10g) $(v_yplate:%.10g) '
        '$(v_dxplate:%.10g) $(v_tilt:%.10g) $(v_fl:%.10g) $(v_fu:%.10g) $(v_flv:%.10g) $(v_fuv:%.10g) '
        f'$(v_nload:%.10g) $(v_ratio:%.10g)" append {SERIES_NAME} screen no title "# record"',
        *([f"run {n_ramp}", "unfix drive", f"fix drive lower move linear {_f(rate)} 0.0 0.0"] if n_ramp else []),
        f"run {n_steps - n_ramp}",
        f"write_dump rods custom {FINAL_DUMP_NAME} id x y vx vy modify sort id format float %.17g",
    ]
    deck_path = out / DECK_NAME
    _write(deck_path, "\n".join(deck) + "\n")
    meta = {"shear_plane_y_m": y_plane, "mu_disc_disc": float(law.disc_disc.mu), "phi_uw_deg": float(phi_uw_deg),
            "n_rods": int(n_rod), "record_steps": int(rec), "plane_sample_steps": int(plane_every)}
    _write(out / DECK_META_NAME, json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return {
        "deck": deck_path, "data": data_path, "rigid": rigid_path, "n_rods": n_rod, "n_lower": n_lo,
        "n_upper": n_up, "n_plate": n_pl, "n_steps": n_steps, "record_steps": rec, "dt_s": dt,
        "normal_load_N_per_m": normal_load, "plate_mass_kg_per_m": plate.mass, "wall_radius_m": a,
        "wall_spacing_m": s, "bump_height_m": bump_h, "bump_slope_rad": bump_slope, "history_dropped": history,
        "shrunk_rods": int((shrink > 0).sum()), "max_shrink_m": float(shrink.max()),
        "plane_sample_steps": plane_every, "meta": out / DECK_META_NAME,
    }


def _write(path: Path, text: str) -> None:
    dem_io.atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _header(n_rod, n_lo, n_up, n_pl, a, s, bump_h, bump_slope, rate, x_max, ramp, dt, n_steps, rec, surcharge,
            normal_load, history, shrunk, max_shrink) -> list[str]:
    return [
        "# rodshear direct shear test of a settled specimen (dem.lammps_shear.export_shear_deck)",
        "#",
        f"# Files: {DECK_NAME} (this deck), {DATA_NAME} (particles), {RIGID_NAME} (plate mass, centre, inertia).",
        f"# Run:   lmp -in {DECK_NAME}        (in parallel: mpirun -np 8 lmp -in {DECK_NAME})",
        f"# Out:   {SERIES_NAME} (record; dem.lammps_shear.read_lammps_series reads it),",
        f"#        {FINAL_DUMP_NAME} (rod positions at the end), {PLANE_CONTACTS_NAME} and {PLANE_RODS_NAME}",
        "#        (rod pairs near the shear plane, for dem.lammps_shear.lammps_time_series), log.lammps.",
        "# Units: SI, 2D per metre of rod (1 m thick discs): forces N/m, masses kg/m.",
        "#",
        f"# Atom types: 1 rods ({n_rod}, fix nve/sphere disc), 2 lower box ({n_lo} wall particles, fix move),",
        f"#   3 upper box ({n_up}, fixed: not integrated), 4 loading plate ({n_pl}, fix rigid single + addforce).",
        f"# Wall particles: radius {a * 1e3:.4g} mm, spacing {s * 1e3:.4g} mm; for the smallest rod a bump of",
        f"#   {bump_h * 1e6:.3g} um and slopes up to {math.degrees(bump_slope):.3g} deg (our box faces are flat).",
        f"# Test: lower box at {rate:g} m/s (half-cosine ramp over {ramp * 1e3:g} mm) to x = {x_max * 1e3:g} mm;",
        f"#   surcharge {surcharge:g} Pa, normal load {normal_load:.6g} N/m; dt {dt:.6g} s, {n_steps} steps,",
        f"#   a record every {rec} steps (forces averaged over the interval).",
        f"# Not carried over: the tangential spring history of {history} contacts (LAMMPS starts without it);",
        f"#   {shrunk} rods shrunk by up to {max_shrink * 1e6:.3g} um for reference overlaps.",
        "#",
        "# Columns of the record: " + " ".join(SERIES_COLUMNS[1:]),
        "#   force_upper = x force of the rods on the upper half; force_lower = x force of the drive on the lower",
        "#   half; *_y = vertical force of the rods on each half (down < 0); ratio_apparent = force_upper /",
        "#   normal load.",
        "",
    ]


def read_lammps_series(path) -> dict:
    """Read the deck's record into arrays named as our time series.

    Parameters
    ----------
    path : str or Path
        ``series.lammps`` (or the folder that holds it).

    Returns
    -------
    dict of str to ndarray of shape (K,)
        ``step``, ``t_s``, ``x_m``, ``y_m``, ``plate_dx_m``, ``plate_tilt_rad``,
        ``force_lower_N_per_m``, ``force_upper_N_per_m``, ``force_lower_y_N_per_m``,
        ``force_upper_y_N_per_m``, ``normal_load_N_per_m``, ``ratio_apparent`` (SI,
        forces per metre of rod).
    """
    path = Path(path)
    if path.is_dir():
        path = path / SERIES_NAME
    if not path.is_file():
        raise DEMError(f"no LAMMPS record at {path}; run the deck first (lmp -in {DECK_NAME})")
    names, rows = None, []
    for line in path.read_text(errors="replace").splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "#":
            if len(words) > 1 and words[1] == "step":
                names = words[1:]
            continue
        try:
            rows.append([float(x) for x in words])
        except ValueError:
            raise DEMError(f"{path}: unreadable line {line[:60]!r}; is it a rodshear LAMMPS record?") from None
    if names is None or not rows:
        raise DEMError(f"{path} has no records; did the LAMMPS run fail (see log.lammps)?")
    widths = {len(r) for r in rows}
    if widths != {len(names)}:
        raise DEMError(f"{path}: rows of {sorted(widths)} values for {len(names)} columns; the file is damaged")
    arr = np.array(rows)
    # fix print also prints at the run's first step, which the deck already wrote with
    # instantaneous forces (its averages do not exist yet): keep the first row of a step
    _, first = np.unique(arr[:, names.index("step")], return_index=True)
    arr = arr[np.sort(first)]
    out = {name: arr[:, k].copy() for k, name in enumerate(names)}
    out["step"] = out["step"].astype(np.int64)
    return out


def _read_dump_frames(path: Path) -> dict:
    """Frames of a LAMMPS text dump (custom or local): step -> ndarray of shape (rows, columns).

    A step written twice (a dump also writes at the setup of each ``run``) keeps its first frame.
    """
    frames = {}
    for block in path.read_text(errors="replace").split("ITEM: TIMESTEP")[1:]:
        lines = block.split("\n", 9)
        try:
            step, count = int(lines[1]), int(lines[3])
            k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS") or ln.startswith("ITEM: ENTRIES"))
            ncol = len(lines[k].split()) - 2
            body = "\n".join(lines[k + 1:]) if k + 1 < len(lines) else ""
            values = np.array(body.split()[: count * ncol], dtype=np.float64)
            frame = values.reshape(count, ncol)
        except (ValueError, StopIteration, IndexError):
            raise DEMError(f"{path}: a damaged frame; rerun the deck") from None
        frames.setdefault(step, frame)
    return frames


def plane_samples(folder) -> dict:
    """The contact network across the shear plane at every sample step of a finished run.

    Each sample is :func:`dem.shear.network_stats` of the rod-rod pairs that LAMMPS dumped
    (``compute pair/local`` and ``property/local`` over the rods near the plane), turned into
    a :class:`dem.engine.ContactForces`: the same selection (touching rod-rod contacts,
    ``fn > 0``, centres on either side of the plane) and the same sign (the force on the rod
    above) as :class:`dem.shear.ShearTest`.

    Parameters
    ----------
    folder : str or Path
        Folder of an exported and run deck.

    Returns
    -------
    dict of int to dict
        Step -> ``network_stats`` dict (``sum_fx_plane``, ``sum_fy_plane`` in N/m,
        ``contacts_across_plane``, ...); only its plane entries are meaningful, as the dump
        holds the rods near the plane only.
    """
    folder = Path(folder)
    meta = _read_meta(folder)
    paths = [folder / PLANE_CONTACTS_NAME, folder / PLANE_RODS_NAME]
    for path in paths:
        if not path.is_file():
            raise DEMError(f"no {path.name} in {folder}; run a deck exported by this version (lmp -in {DECK_NAME})")
    contacts, rods = (_read_dump_frames(path) for path in paths)
    n, y_plane, mu = int(meta["n_rods"]), float(meta["shear_plane_y_m"]), float(meta["mu_disc_disc"])
    out = {}
    for step, pairs in contacts.items():
        if step not in rods:
            continue  # a run stopped between the two dumps
        xy = np.full((n, 2), np.nan)
        r = np.full(n, np.nan)
        frame = rods[step]
        ids = frame[:, 0].astype(np.int64) - 1
        xy[ids], r[ids] = frame[:, 1:3], frame[:, 3]
        out[step] = network_stats(_contact_forces(pairs, xy, r), y_plane, xy, mu, n)
    return out


def _contact_forces(pairs: np.ndarray, xy: np.ndarray, r: np.ndarray) -> ContactForces:
    """Rod-rod pairs of the dump (id1 id2 fx fy fn ftx fty: force on id1) as ContactForces."""
    i = pairs[:, 0].astype(np.int64) - 1
    j = pairs[:, 1].astype(np.int64) - 1
    fn = pairs[:, 4]
    force = pairs[:, 2:4] + pairs[:, 5:7]          # normal (fx, fy) plus tangential (p1, p2)
    d = xy[i] - xy[j]
    dist = np.hypot(d[:, 0], d[:, 1])
    normal = d / np.where(dist > 0, dist, 1.0)[:, None]  # towards rod i, as in the engine
    ft = pairs[:, 5] * -normal[:, 1] + pairs[:, 6] * normal[:, 0]
    delta = r[i] + r[j] - dist
    point = xy[i] - normal * (r[i] - 0.5 * delta)[:, None]
    c = i.size
    return ContactForces(kind=np.full(c, KIND_DISC_DISC, dtype=np.int64), i=i, j=j,
                         feature=np.full(c, -1, dtype=np.int64), point=point, normal=normal, fn=fn, ft=ft,
                         force=force, delta=delta, delta0=np.zeros(c), branch_i=point - xy[i],
                         branch_j=point - xy[j])


def _read_meta(folder: Path) -> dict:
    path = folder / DECK_META_NAME
    if not path.is_file():
        raise DEMError(f"no {DECK_META_NAME} in {folder}; export the deck with this version of rodshear")
    try:
        meta = json.loads(path.read_text())
        for key in ("shear_plane_y_m", "mu_disc_disc", "phi_uw_deg", "n_rods"):
            float(meta[key])
    except (ValueError, KeyError, TypeError):
        raise DEMError(f"{path} is damaged; export the deck again") from None
    return meta


def lammps_time_series(folder) -> dict:
    """The run's record with the quantities of our ``timeseries.csv`` that need contacts.

    Parameters
    ----------
    folder : str or Path
        Folder of an exported and run deck.

    Returns
    -------
    dict of str to ndarray of shape (K,)
        :func:`read_lammps_series` plus :data:`DERIVED_COLUMNS`, defined as in
        :class:`dem.shear.ShearTest`: ``ratio_true`` = sum of the x over sum of the y
        components of the forces across the plane (:func:`plane_samples`), summed over the
        samples of the record interval (``(step of the previous row, step of the row]``; the
        first row: its own step); ``contacts_across_plane`` at the row's step;
        ``dilatancy_rate`` (:func:`dem.shear.dilatancy_rate` of ``x_m``, ``y_m``) and
        ``ratio_corrected`` (:func:`dem.shear.corrected_ratio` with the ``phi_uw_deg`` of
        the export).
    """
    folder = Path(folder)
    series = read_lammps_series(folder / SERIES_NAME)
    meta = _read_meta(folder)
    samples = plane_samples(folder)
    steps = np.array(sorted(samples), dtype=np.int64)
    rec_steps = series["step"]
    ratio = np.full(rec_steps.size, np.nan)
    count = np.full(rec_steps.size, np.nan)
    for k, step in enumerate(rec_steps):
        lo = rec_steps[k - 1] if k > 0 else step - 1
        inside = steps[(steps > lo) & (steps <= step)]
        if inside.size == 0:
            continue
        sfx = sum(samples[s]["sum_fx_plane"] for s in inside)
        sfy = sum(samples[s]["sum_fy_plane"] for s in inside)
        ratio[k] = sfx / sfy if sfy > 0 else math.nan
        count[k] = samples[int(inside[-1])]["contacts_across_plane"]
    if np.isnan(count).any():
        log.warning("%d of %d records have no contact sample; their ratio_true is NaN",
                    int(np.isnan(count).sum()), count.size)
    series["ratio_true"] = ratio
    series["contacts_across_plane"] = count
    series["dilatancy_rate"] = dilatancy_rate(series["x_m"], series["y_m"])
    series["ratio_corrected"] = corrected_ratio(series["ratio_apparent"], series["dilatancy_rate"],
                                                float(meta["phi_uw_deg"]))
    return series


def read_final_rods(path) -> tuple[np.ndarray, np.ndarray]:
    """Ids (ndarray of shape (N,), int) and positions (ndarray of shape (N, 2), m) of the rods at the end."""
    path = Path(path)
    if path.is_dir():
        path = path / FINAL_DUMP_NAME
    if not path.is_file():
        raise DEMError(f"no final rod dump at {path}; the LAMMPS run did not finish")
    lines = path.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    cols = lines[k].split()[2:]
    data = np.array([[float(x) for x in ln.split()] for ln in lines[k + 1:] if ln.strip()]).reshape(-1, len(cols))
    col = {c: data[:, i] for i, c in enumerate(cols)}
    return col["id"].astype(np.int64), np.column_stack([col["x"], col["y"]])


def run_shear_deck(folder, *, timeout: float = LAMMPS_TIMEOUT, processes: int = 1) -> dict:
    """Run ``lmp`` on an exported folder and read its record.

    Parameters
    ----------
    folder : str or Path
        Folder written by :func:`export_shear_deck`.
    timeout : float
        Seconds before the run is stopped.
    processes : int
        MPI processes (``mpirun -np``; 1 runs ``lmp`` directly).

    Returns
    -------
    dict
        :func:`lammps_time_series` of the run, plus ``wall_time_s`` (float) and
        ``version`` (str, the LAMMPS version line).
    """
    folder = Path(folder)
    if not (folder / DECK_NAME).is_file():
        raise DEMError(f"no {DECK_NAME} in {folder}; export the deck first")
    log_text, wall = run_lmp(folder, DECK_NAME, processes=processes, timeout=timeout,
                             hint="shorten the test or raise the timeout")
    out = lammps_time_series(folder)
    out["wall_time_s"] = wall
    out["version"] = log_text.splitlines()[0].strip() if log_text else ""
    return out
