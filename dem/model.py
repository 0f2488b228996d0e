"""Data model of the 2D DEM: discs, rigid polygonal bodies, contact law, contacts, state.

Everything is SI and per metre of rod length (2D): a disc's ``mass`` is kg/m, a force is
N/m, a stiffness is (N/m)/m, an energy is J/m. The physical frame is x right, y up,
metres, angles counter-clockwise positive.

The engine (:mod:`dem.engine`) reads and writes these objects; other modules (settling,
shear, io) build them. Arrays are float64 / int64 NumPy arrays; the dataclasses validate
shapes on construction (``__post_init__``) and copy to contiguous arrays.

Contact geometry conventions (used by :class:`Contacts` and the force readout)
----------------------------------------------------------------------------
* Disc–disc contact (i, j): unit normal ``n = (x_i - x_j) / |x_i - x_j|`` (from j to i),
  overlap ``delta = r_i + r_j - |x_i - x_j|``.
* Disc–wall contact (disc i, body b, feature f): ``n`` points from the closest point of
  the feature (an edge or a corner of the body) to the disc centre; overlap
  ``delta = r_i - distance``. Edges are two-sided.
* Tangent ``t = (-n_y, n_x)`` (n turned 90 degrees CCW). The tangential spring
  displacement ("shear history") is a scalar ``s`` along ``t``; the tangential spring
  force on disc i is ``-ks * s * t``. In 2D this is exactly the LAMMPS 3-vector history
  after its rotate-and-rescale step (projection onto the new tangent keeping magnitude).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from dem.errors import DEMError

# Contact types: rows of the contact parameter table.
DISC_DISC = 0
DISC_BOX = 1
DISC_PLATE = 2
CONTACT_TYPE_NAMES = ("disc_disc", "disc_box", "disc_plate")

# Contact kinds stored in Contacts.kind.
KIND_DISC_DISC = 0
KIND_DISC_EDGE = 1
KIND_DISC_CORNER = 2

# Motion modes of a rigid body.
MOTION_FIXED = "fixed"
MOTION_PRESCRIBED = "prescribed"
MOTION_FREE = "free"
MOTION_CODES = {MOTION_FIXED: 0, MOTION_PRESCRIBED: 1, MOTION_FREE: 2}


def _arr(x, shape_tail, name, dtype=np.float64):
    a = np.ascontiguousarray(np.asarray(x, dtype=dtype))
    if a.ndim != 1 + len(shape_tail) or tuple(a.shape[1:]) != tuple(shape_tail):
        raise DEMError(f"{name} must have shape (N{''.join(', ' + str(s) for s in shape_tail)}), got {a.shape}")
    return a


# --------------------------------------------------------------------------------------
# Discs
# --------------------------------------------------------------------------------------
@dataclass
class Discs:
    """Rigid discs (rods seen end-on), structure of arrays, N discs.

    Attributes
    ----------
    xy : ndarray of shape (N, 2)
        Centre positions, m (physical frame).
    r : ndarray of shape (N,)
        Radii, m.
    v : ndarray of shape (N, 2)
        Translational velocities, m/s.
    theta : ndarray of shape (N,)
        Rotation angle, rad, CCW positive (0 at the start of a model unless read from
        the photo's end markers).
    omega : ndarray of shape (N,)
        Angular velocity, rad/s, CCW positive.
    mass : ndarray of shape (N,)
        Mass per unit rod length, kg/m (``rho * pi * r**2``).
    inertia : ndarray of shape (N,)
        Moment of inertia per unit length about the axis, kg·m²/m (``mass * r**2 / 2``).
    group : ndarray of shape (N,), int64
        Free tag (e.g. size class 0 = small, 1 = large); the physics ignores it.
    fixed : ndarray of shape (N,), bool
        Discs that never move (their velocity is kept at zero).
    ids : ndarray of shape (N,), int64
        Stable identifiers (e.g. the row in particles.csv); default ``arange(N)``.
    """

    xy: np.ndarray
    r: np.ndarray
    v: np.ndarray | None = None
    theta: np.ndarray | None = None
    omega: np.ndarray | None = None
    mass: np.ndarray | None = None
    inertia: np.ndarray | None = None
    group: np.ndarray | None = None
    fixed: np.ndarray | None = None
    ids: np.ndarray | None = None

    def __post_init__(self):
        self.xy = _arr(self.xy, (2,), "Discs.xy").copy()
        n = self.xy.shape[0]
        self.r = _arr(self.r, (), "Discs.r").copy()
        if self.r.shape[0] != n:
            raise DEMError(f"Discs.r has {self.r.shape[0]} entries for {n} discs; give one radius per disc")
        if n and (not np.all(np.isfinite(self.r)) or self.r.min() <= 0):
            raise DEMError("Discs.r must be finite and > 0 (radii in metres)")
        if not np.all(np.isfinite(self.xy)):
            raise DEMError("Discs.xy contains non-finite positions")

        def vec(val, tail, name, default=0.0, dtype=np.float64):
            if val is None:
                return np.full((n,) + tail, default, dtype=dtype)
            a = _arr(val, tail, name, dtype).copy()
            if a.shape[0] != n:
                raise DEMError(f"{name} has {a.shape[0]} rows for {n} discs")
            return a

        self.v = vec(self.v, (2,), "Discs.v")
        self.theta = vec(self.theta, (), "Discs.theta")
        self.omega = vec(self.omega, (), "Discs.omega")
        if self.mass is None:
            raise DEMError("Discs.mass is required (kg/m); use Discs.from_radii(xy, r, density) to derive it")
        self.mass = vec(self.mass, (), "Discs.mass")
        if n and self.mass.min() <= 0:
            raise DEMError("Discs.mass must be > 0 (kg per metre of rod)")
        if self.inertia is None:
            self.inertia = 0.5 * self.mass * self.r**2
        self.inertia = vec(self.inertia, (), "Discs.inertia")
        self.group = vec(self.group, (), "Discs.group", 0, np.int64)
        self.fixed = vec(self.fixed, (), "Discs.fixed", False, np.bool_)
        self.ids = vec(self.ids, (), "Discs.ids", 0, np.int64) if self.ids is not None else np.arange(n, dtype=np.int64)

    @classmethod
    def from_radii(cls, xy, r, density: float = 2700.0, **kw) -> "Discs":
        """Discs with mass ``density * pi * r**2`` (kg/m) and inertia ``mass r**2 / 2``.

        Parameters
        ----------
        xy : array_like of shape (N, 2)
            Centres, m.
        r : array_like of shape (N,)
            Radii, m.
        density : float
            Material density, kg/m³ (aluminium 2700).
        **kw
            Other :class:`Discs` fields (v, theta, omega, group, fixed, ids).
        """
        r = np.asarray(r, dtype=np.float64)
        if density <= 0:
            raise DEMError(f"density must be > 0 kg/m^3, got {density}")
        mass = density * np.pi * r**2
        return cls(xy=xy, r=r, mass=mass, inertia=0.5 * mass * r**2, **kw)

    @property
    def n(self) -> int:
        """Number of discs."""
        return int(self.xy.shape[0])

    def copy(self) -> "Discs":
        """Deep copy."""
        return Discs(self.xy, self.r, self.v, self.theta, self.omega, self.mass, self.inertia,
                     self.group, self.fixed, self.ids)


# --------------------------------------------------------------------------------------
# Rigid bodies
# --------------------------------------------------------------------------------------
@dataclass
class Body:
    """A rigid polygonal body (box half, loading plate, wall), made of edges and corners.

    The outline is given in the body frame; the world position of a body-frame point
    ``p`` is ``position + R(angle) @ p``. For a ``free`` body the body-frame origin must be
    its centre of mass (``Body.from_world`` puts it there for you).

    Attributes
    ----------
    vertices : ndarray of shape (M, 2)
        Outline vertices in the body frame, m. Consecutive vertices form the edges.
    closed : bool
        If True the last vertex connects back to the first (a closed polygon); if False
        the outline is an open polyline (e.g. a U-shaped box half).
    position : ndarray of shape (2,)
        World position of the body-frame origin, m.
    angle : float
        Rotation of the body frame, rad, CCW positive.
    velocity : ndarray of shape (2,)
        Velocity of the body-frame origin, m/s. For ``prescribed`` bodies this is the
        imposed velocity; change it between ``Simulation.run`` calls.
    omega : float
        Angular velocity, rad/s (imposed for ``prescribed``; free otherwise).
    motion : {"fixed", "prescribed", "free"}
        ``fixed``: never moves. ``prescribed``: moves at (velocity, omega) whatever the
        forces. ``free``: integrated with the discs under contact forces, ``force``,
        ``torque`` and (if ``gravity``) its weight.
    mass : float
        Mass per unit length, kg/m (free bodies only).
    inertia : float
        Moment of inertia per unit length about the body-frame origin, kg·m²/m.
    force : ndarray of shape (2,)
        Applied external force (e.g. the surcharge resultant), N/m.
    torque : float
        Applied external torque about the origin, N·m/m.
    contact_type : int
        Row of the contact parameter table used for disc contacts with this body:
        ``DISC_BOX`` (1) or ``DISC_PLATE`` (2).
    name : str
        Label (e.g. "lower_box").
    gravity : bool
        Whether a free body feels gravity (its weight, ``mass * g``).
    dof : tuple of 3 bool
        Free degrees of freedom (x, y, rotation) of a free body; a locked one keeps its
        current velocity component (normally zero).
    """

    vertices: np.ndarray
    closed: bool = True
    position: np.ndarray = field(default_factory=lambda: np.zeros(2))
    angle: float = 0.0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    omega: float = 0.0
    motion: str = MOTION_FIXED
    mass: float = 0.0
    inertia: float = 0.0
    force: np.ndarray = field(default_factory=lambda: np.zeros(2))
    torque: float = 0.0
    contact_type: int = DISC_BOX
    name: str = ""
    gravity: bool = True
    dof: tuple = (True, True, True)

    def __post_init__(self):
        self.vertices = _arr(self.vertices, (2,), f"Body({self.name}).vertices").copy()
        if self.vertices.shape[0] < 2:
            raise DEMError(f"Body {self.name!r} needs at least 2 vertices")
        if self.closed and self.vertices.shape[0] < 3:
            raise DEMError(f"closed Body {self.name!r} needs at least 3 vertices (or closed=False)")
        self.position = np.array(self.position, dtype=np.float64).reshape(2)
        self.velocity = np.array(self.velocity, dtype=np.float64).reshape(2)
        self.force = np.array(self.force, dtype=np.float64).reshape(2)
        self.angle = float(self.angle)
        self.omega = float(self.omega)
        self.torque = float(self.torque)
        self.mass = float(self.mass)
        self.inertia = float(self.inertia)
        self.dof = tuple(bool(d) for d in self.dof)
        if self.motion not in MOTION_CODES:
            raise DEMError(f"Body {self.name!r}: motion must be one of {sorted(MOTION_CODES)}, got {self.motion!r}")
        if self.motion == MOTION_FREE and (self.mass <= 0 or self.inertia <= 0):
            raise DEMError(f"free Body {self.name!r} needs mass > 0 (kg/m) and inertia > 0 (kg m^2/m)")
        if self.contact_type not in (DISC_BOX, DISC_PLATE, DISC_DISC):
            raise DEMError(f"Body {self.name!r}: contact_type must be DISC_BOX (1) or DISC_PLATE (2)")

    @classmethod
    def from_world(cls, vertices_world, *, motion: str = MOTION_FIXED, density: float | None = None,
                   mass: float | None = None, closed: bool = True, **kw) -> "Body":
        """Build a body from its outline in world coordinates.

        The body-frame origin is put at the area centroid of a closed outline (or the
        vertex mean of an open one). Mass and inertia come from ``density`` (kg/m³,
        uniform closed polygon) or from ``mass`` (kg/m, inertia of the uniform polygon
        with that mass).

        Parameters
        ----------
        vertices_world : array_like of shape (M, 2)
            Outline in the physical frame, m.
        motion : {"fixed", "prescribed", "free"}
        density, mass : float, optional
            For free bodies: density (kg/m³) or mass per length (kg/m).
        closed : bool
        **kw
            Other :class:`Body` fields (velocity, force, contact_type, name, ...).
        """
        vw = np.asarray(vertices_world, dtype=np.float64)
        area, centroid, j_unit = polygon_mass_properties(vw) if (closed and len(vw) >= 3) else (0.0, vw.mean(0), 0.0)
        if density is not None and mass is None:
            mass = density * abs(area)
        inertia = kw.pop("inertia", None)
        if mass is not None and inertia is None:
            inertia = mass * j_unit
        return cls(vertices=vw - centroid, closed=closed, position=centroid, motion=motion,
                   mass=0.0 if mass is None else float(mass), inertia=0.0 if inertia is None else float(inertia), **kw)

    @property
    def n_edges(self) -> int:
        """Number of edges."""
        m = self.vertices.shape[0]
        return m if self.closed else m - 1

    def world_vertices(self) -> np.ndarray:
        """Vertices in the physical frame, ndarray of shape (M, 2), m."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        rot = np.array([[c, -s], [s, c]])
        return self.position + self.vertices @ rot.T

    def edges(self) -> np.ndarray:
        """Edges in the physical frame, ndarray of shape (E, 2, 2): ``[e, 0]`` start, ``[e, 1]`` end, m."""
        w = self.world_vertices()
        m = w.shape[0]
        idx = np.arange(self.n_edges)
        return np.stack([w[idx], w[(idx + 1) % m]], axis=1)

    def copy(self) -> "Body":
        """Deep copy."""
        return Body(self.vertices, self.closed, self.position, self.angle, self.velocity, self.omega,
                    self.motion, self.mass, self.inertia, self.force, self.torque, self.contact_type,
                    self.name, self.gravity, self.dof)


def polygon_mass_properties(vertices: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Area, centroid and polar moment per unit mass of a simple polygon.

    Parameters
    ----------
    vertices : ndarray of shape (M, 2)
        Polygon vertices, m (either orientation).

    Returns
    -------
    area : float
        Area, m² (positive).
    centroid : ndarray of shape (2,)
        Area centroid, m.
    j_per_mass : float
        Polar moment of inertia about the centroid divided by the mass, m².
    """
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = 0.5 * cross.sum()
    if abs(a) < 1e-300:
        raise DEMError("polygon has zero area; give at least three non-collinear vertices")
    cx = ((x + x1) * cross).sum() / (6 * a)
    cy = ((y + y1) * cross).sum() / (6 * a)
    # second moments about the origin, then shift to the centroid
    ixx = ((y * y + y * y1 + y1 * y1) * cross).sum() / 12.0
    iyy = ((x * x + x * x1 + x1 * x1) * cross).sum() / 12.0
    jo = (ixx + iyy) / a
    return abs(a), np.array([cx, cy]), jo - (cx * cx + cy * cy)


# --------------------------------------------------------------------------------------
# Contact law
# --------------------------------------------------------------------------------------
@dataclass
class ContactParams:
    """Spring-dashpot-slider parameters of one contact type (per unit rod length).

    Attributes
    ----------
    kn : float
        Normal spring stiffness, (N/m)/m = Pa.
    ks : float
        Tangential spring stiffness, (N/m)/m.
    eta_n : float
        Normal dashpot coefficient, (N·s/m)/m.
    eta_s : float
        Tangential dashpot coefficient, (N·s/m)/m.
    mu : float
        Friction coefficient ``tan(phi)``, dimensionless.
    """

    kn: float
    ks: float
    eta_n: float = 0.0
    eta_s: float = 0.0
    mu: float = 0.0

    def __post_init__(self):
        for name in ("kn", "ks", "eta_n", "eta_s", "mu"):
            val = float(getattr(self, name))
            if not np.isfinite(val) or val < 0:
                raise DEMError(f"ContactParams.{name} must be finite and >= 0, got {val}")
            setattr(self, name, val)
        if self.kn <= 0:
            raise DEMError("ContactParams.kn must be > 0 (N/m per m)")

    @classmethod
    def from_angle(cls, kn, ks, eta_n, eta_s, phi_deg) -> "ContactParams":
        """Parameters with the friction given as an angle in degrees."""
        return cls(kn, ks, eta_n, eta_s, float(np.tan(np.radians(phi_deg))))


FRICTION_NORMAL_OPTIONS = ("total", "elastic")
SLIDING_DASHPOT_OPTIONS = ("lammps", "off")
WALL_TORQUE_ARM_OPTIONS = ("radius", "contact")


@dataclass
class ContactLaw:
    """The contact law: one :class:`ContactParams` per contact type, plus law options.

    The defaults reproduce LAMMPS ``pair granular`` / ``fix wall/gran`` with
    ``hooke kn eta_n tangential linear_history ks (eta_s/eta_n) mu damping velocity
    limit_damping``:

    * relative tangential velocity at the contact uses the full radii:
      ``vt = (v_i - v_j)_t - (r_i w_i + r_j w_j) t``;
    * the history is rotated with the contact (kept tangent, magnitude preserved) and
      incremented by ``vt * dt``;
    * trial force ``Ft = -ks s - eta_s vt``; if ``|Ft| > mu Fn`` it is scaled to ``mu Fn``
      and the history reset to ``s = -(Ft_capped + eta_s vt) / ks``;
    * ``Fn = kn (delta - delta0) - eta_n vn``, clipped at 0 (``limit_damping``: no tension);
    * torque on disc i is ``(r_i - delta/2) * Ft`` for disc–disc contacts and ``r_i * Ft``
      for disc–wall contacts (what current LAMMPS does for walls).

    Attributes
    ----------
    disc_disc, disc_box, disc_plate : ContactParams
        Parameters of disc–disc, disc–box-wall and disc–loading-plate contacts.
    friction_normal : {"total", "elastic"}
        Normal force that caps friction: ``"total"`` = spring + dashpot (clipped at 0),
        as LAMMPS; ``"elastic"`` = spring only, ``kn (delta - delta0)``.
    sliding_dashpot : {"lammps", "off"}
        Tangential dashpot while sliding: ``"lammps"`` = the whole trial force (spring +
        dashpot) is scaled to the Coulomb limit; ``"off"`` = while sliding the dashpot
        is switched off and the spring sits at the Coulomb limit (Cundall's slider).
    limit_damping : bool
        Clip the total normal force at zero (no tension), as LAMMPS ``limit_damping``.
        False lets the dashpot pull (not recommended).
    wall_torque_arm : {"radius", "contact"}
        Lever arm of a disc–wall tangential force: the radius (LAMMPS) or
        ``r - delta/2`` (as for disc–disc).
    """

    disc_disc: ContactParams
    disc_box: ContactParams | None = None
    disc_plate: ContactParams | None = None
    friction_normal: str = "total"
    sliding_dashpot: str = "lammps"
    limit_damping: bool = True
    wall_torque_arm: str = "radius"

    def __post_init__(self):
        if self.disc_box is None:
            self.disc_box = self.disc_disc
        if self.disc_plate is None:
            self.disc_plate = self.disc_box
        if self.friction_normal not in FRICTION_NORMAL_OPTIONS:
            raise DEMError(f"friction_normal must be one of {FRICTION_NORMAL_OPTIONS}, got {self.friction_normal!r}")
        if self.sliding_dashpot not in SLIDING_DASHPOT_OPTIONS:
            raise DEMError(f"sliding_dashpot must be one of {SLIDING_DASHPOT_OPTIONS}, got {self.sliding_dashpot!r}")
        if self.wall_torque_arm not in WALL_TORQUE_ARM_OPTIONS:
            raise DEMError(f"wall_torque_arm must be one of {WALL_TORQUE_ARM_OPTIONS}, got {self.wall_torque_arm!r}")

    def params(self, contact_type: int) -> ContactParams:
        """Parameters of a contact type (``DISC_DISC``, ``DISC_BOX``, ``DISC_PLATE``)."""
        return (self.disc_disc, self.disc_box, self.disc_plate)[contact_type]

    def table(self) -> np.ndarray:
        """Parameter table, ndarray of shape (3, 5): rows = contact type, columns = kn, ks, eta_n, eta_s, mu."""
        return np.array([[p.kn, p.ks, p.eta_n, p.eta_s, p.mu]
                         for p in (self.disc_disc, self.disc_box, self.disc_plate)], dtype=np.float64)

    def flags(self) -> np.ndarray:
        """Law options as int64 flags for the kernels: [friction_elastic, dashpot_off_sliding, limit_damping, wall_arm_contact]."""
        return np.array([self.friction_normal == "elastic", self.sliding_dashpot == "off",
                         bool(self.limit_damping), self.wall_torque_arm == "contact"], dtype=np.int64)


# --------------------------------------------------------------------------------------
# Contacts (persistent per-contact state)
# --------------------------------------------------------------------------------------
@dataclass
class Contacts:
    """Per-contact history carried between steps, list rebuilds and runs (C entries).

    Only entries that carry information are stored (non-zero shear history or
    ``delta0``). A settling stage may put digitisation overlaps here as ``delta0``.

    Attributes
    ----------
    kind : ndarray of shape (C,), int64
        ``KIND_DISC_DISC`` (0), ``KIND_DISC_EDGE`` (1) or ``KIND_DISC_CORNER`` (2).
    i : ndarray of shape (C,), int64
        Disc index (into ``State.discs``).
    j : ndarray of shape (C,), int64
        Other disc index (disc–disc, with ``j > i``) or body index (into ``State.bodies``).
    feature : ndarray of shape (C,), int64
        Edge index (disc–edge) or vertex index (disc–corner) within the body; -1 for
        disc–disc.
    shear : ndarray of shape (C,)
        Tangential spring displacement along ``t``, m (see the module docstring).
    delta0 : ndarray of shape (C,)
        Reference overlap, m: the contact exerts no force until the overlap exceeds it;
        it only decreases as the contact opens.
    """

    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    i: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    j: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    feature: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    shear: np.ndarray = field(default_factory=lambda: np.zeros(0))
    delta0: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        self.kind = _arr(self.kind, (), "Contacts.kind", np.int64).copy()
        c = self.kind.shape[0]
        for name in ("i", "j", "feature"):
            a = _arr(getattr(self, name), (), f"Contacts.{name}", np.int64).copy()
            if a.shape[0] != c:
                raise DEMError(f"Contacts.{name} has {a.shape[0]} entries, kind has {c}")
            setattr(self, name, a)
        for name in ("shear", "delta0"):
            a = _arr(getattr(self, name), (), f"Contacts.{name}").copy()
            if a.shape[0] != c:
                raise DEMError(f"Contacts.{name} has {a.shape[0]} entries, kind has {c}")
            setattr(self, name, a)
        dd = self.kind == KIND_DISC_DISC
        if np.any(self.i[dd] == self.j[dd]):
            raise DEMError("Contacts: a disc-disc contact joins a disc with itself")
        # canonical order i < j for disc-disc; the shear sign flips with the normal
        swap = dd & (self.i > self.j)
        if np.any(swap):
            self.i[swap], self.j[swap] = self.j[swap].copy(), self.i[swap].copy()
            # n -> -n, t -> -t: the same physical displacement has the opposite sign along t
            self.shear[swap] = -self.shear[swap]
        if np.any(self.delta0 < 0):
            raise DEMError("Contacts.delta0 must be >= 0 (m)")

    @property
    def n(self) -> int:
        """Number of stored contacts."""
        return int(self.kind.shape[0])

    @classmethod
    def disc_pairs(cls, i, j, delta0=None, shear=None) -> "Contacts":
        """Disc–disc entries, e.g. initial overlaps as ``delta0`` (m)."""
        i = np.asarray(i, np.int64)
        c = i.shape[0]
        return cls(kind=np.zeros(c, np.int64), i=i, j=np.asarray(j, np.int64), feature=np.full(c, -1, np.int64),
                   shear=np.zeros(c) if shear is None else shear, delta0=np.zeros(c) if delta0 is None else delta0)

    def concat(self, other: "Contacts") -> "Contacts":
        """Entries of both (no de-duplication)."""
        return Contacts(*(np.concatenate([getattr(self, k), getattr(other, k)])
                          for k in ("kind", "i", "j", "feature", "shear", "delta0")))


# --------------------------------------------------------------------------------------
# Energy ledger and state
# --------------------------------------------------------------------------------------
@dataclass
class EnergyLedger:
    """Cumulative energy flows since the ledger was started, J/m.

    The balance is ``E_mech(t) + dissipated_viscous + dissipated_friction - work_external
    = initial_mechanical`` with ``E_mech = kinetic + strain + potential``; gravity is
    accounted as potential energy (``-m g . x``), not as external work.

    Attributes
    ----------
    work_external : float
        Work done on the system by prescribed-motion bodies (through their contact
        forces) and by applied forces/torques on free bodies, J/m.
    dissipated_viscous : float
        Energy dissipated by the normal and tangential dashpots, J/m.
    dissipated_friction : float
        Energy dissipated by Coulomb slip, J/m: the energy delivered to the tangential
        springs + sliders minus what the springs store now (so it includes the spring
        energy lost when a contact opens). Updated when the balance is read.
    initial_mechanical : float or None
        ``E_mech`` when the ledger started, J/m (None: not started yet).
    gravity_work : float
        Work done by gravity, J/m (bookkeeping only: minus the change of potential
        energy since the ledger started).
    initial_potential : float or None
        Gravitational potential energy when the ledger started, J/m.
    initial_stored : float or None
        Kinetic plus spring energy when the ledger started, J/m.
    tangential_input : float
        Work done on the tangential springs + sliders by the discs and bodies, J/m.
    initial_tangential : float or None
        Tangential spring energy when the ledger started, J/m.
    slip_estimate : float
        Per-contact estimate of the slip dissipation (spring force at the slider times
        the slip, with the velocities of the force evaluation), J/m; a diagnostic that
        differs from ``dissipated_friction`` by the O(dt) error of that estimate.
    """

    work_external: float = 0.0
    dissipated_viscous: float = 0.0
    dissipated_friction: float = 0.0
    initial_mechanical: float | None = None
    gravity_work: float = 0.0
    initial_potential: float | None = None
    initial_stored: float | None = None
    tangential_input: float = 0.0
    initial_tangential: float | None = None
    slip_estimate: float = 0.0


@dataclass
class State:
    """Everything needed to continue a run.

    Attributes
    ----------
    discs : Discs
    bodies : list of Body
    contacts : Contacts
        Persistent contact history (shear, delta0).
    time : float
        Simulated time, s.
    step : int
        Steps taken.
    energy : EnergyLedger
    """

    discs: Discs
    bodies: list = field(default_factory=list)
    contacts: Contacts = field(default_factory=Contacts)
    time: float = 0.0
    step: int = 0
    energy: EnergyLedger = field(default_factory=EnergyLedger)

    def __post_init__(self):
        self.bodies = list(self.bodies)
        for b in self.bodies:
            if not isinstance(b, Body):
                raise DEMError("State.bodies must hold dem.model.Body objects")

    def body_index(self, name: str) -> int:
        """Index of the body called ``name``."""
        for k, b in enumerate(self.bodies):
            if b.name == name:
                return k
        raise DEMError(f"no body named {name!r}; bodies are {[b.name for b in self.bodies]}")

    def copy(self) -> "State":
        """Deep copy."""
        c = self.contacts
        return State(self.discs.copy(), [b.copy() for b in self.bodies],
                     Contacts(c.kind, c.i, c.j, c.feature, c.shear, c.delta0), self.time, self.step,
                     EnergyLedger(**vars(self.energy)))


def paper_law(phi_mu_deg: float = 16.0, phi_wall_deg: float | None = None) -> ContactLaw:
    """Yamamoto & Matsuoka's constants (SI per metre of rod), all contact types alike.

    A convenience for tests and benches; ``dem.materials`` holds the derivations.
    ``phi_wall_deg`` (rod–box/plate friction angle) defaults to ``phi_mu_deg``.
    """
    dd = ContactParams.from_angle(9.0e9, 3.0e8, 7.9e4, 1.4e4, phi_mu_deg)
    wall = dd if phi_wall_deg is None else ContactParams.from_angle(9.0e9, 3.0e8, 7.9e4, 1.4e4, phi_wall_deg)
    return ContactLaw(disc_disc=dd, disc_box=wall, disc_plate=wall)


__all__ = [
    "DISC_DISC", "DISC_BOX", "DISC_PLATE", "CONTACT_TYPE_NAMES",
    "KIND_DISC_DISC", "KIND_DISC_EDGE", "KIND_DISC_CORNER",
    "MOTION_FIXED", "MOTION_PRESCRIBED", "MOTION_FREE",
    "Discs", "Body", "ContactParams", "ContactLaw", "Contacts", "EnergyLedger", "State",
    "polygon_mass_properties", "paper_law",
]

