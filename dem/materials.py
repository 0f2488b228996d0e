"""Contact constants of the rod model and the stable time step, as derivations.

Everything here is in SI units; 2D quantities are per metre of rod length
(stiffness N/m per m = Pa, dashpot N·s/m per m = Pa·s, mass kg/m). The paper
(Yamamoto & Matsuoka, GRADIA2D) quotes CGS per centimetre of rod; the
conversions are in :data:`CGS_STIFFNESS_TO_SI` and friends.

The module offers each derivation the paper used, not only its numbers:

* :func:`kn_two_cylinders` and :func:`kn_cylinder_plate` -- normal stiffness of
  a line contact (Roark), the paper's eq. (4);
* :func:`ks_ratio` -- tangential stiffness as a documented fraction of ``k_n``
  (the rough-cylinder theory the paper cites is not at hand, see there);
* :func:`critical_damping` -- ``2 sqrt(m k)`` of a one-degree-of-freedom system;
* :func:`cundall_dt` -- Cundall's guide ``dt < 2 sqrt(m / k)``;
* :func:`stable_time_step` / :func:`check_time_step` -- the stable step of the
  symplectic-Euler scheme with the dashpots included, for every contact type.

Stability of symplectic Euler with a dashpot
--------------------------------------------
For one contact, with ``w^2 = k / m_eff`` and ``2 z w = eta / m_eff``, the scheme
``v' = v + h (-w^2 x - 2 z w v)``, ``x' = x + h v'`` has the amplification matrix
(acting on ``(x, v)``)::

    A = [[1 - w^2 h^2, h (1 - 2 z w h)],
         [    -w^2 h ,     1 - 2 z w h]]

with ``det A = 1 - 2 z w h`` and ``tr A = 2 - w^2 h^2 - 2 z w h``. Both
eigenvalues lie in the closed unit disc iff ``|det A| <= 1`` and
``|tr A| <= 1 + det A`` (Jury/Schur-Cohn). The first gives ``w h <= 1/z``; the
second ``w^2 h^2 + 4 z w h <= 4``, i.e.::

    h_crit = 2 (sqrt(1 + z^2) - z) / w = 2 / (w (sqrt(1 + z^2) + z)),

which is always the tighter of the two. Without damping this is the familiar
``2 / w`` (Cundall's bound with ``m_eff``); a dashpot *lowers* it. In terms of
``p = eta / m_eff`` the same bound reads ``h_crit = (sqrt(p^2 + 4 w^2) - p) / w^2``.
The spring alone would allow ``2 / w``, the dashpot alone ``2 / p`` (the decay
``v' = (1 - p h) v`` must not overshoot); the report says which of the two is the
smaller, i.e. which element limits the step. With the paper's constants two
0.5 cm rods have ``z = 2.56`` (the table's dashpots are critical for a *single*
0.9 cm disc on a spring, not for a pair of light discs), so the dashpot limits.

Tangential direction: a tangential force ``F`` at the contact point changes the
contact-point velocity of a solid disc (``I = m r^2 / 2``) by ``F/m`` through
translation and ``F r^2 / I = 2 F / m`` through rotation, so a disc's tangential
inverse mass is ``3 / m`` and a pair's tangential effective mass is
``m_eff / 3`` (a disc on a wall: ``m / 3``).

From one contact to a packing
-----------------------------
A disc with several contacts has a stiffer highest mode than an isolated pair.
Because all contacts of one law share ``eta / k``, the normal part of the
damping matrix is proportional to the stiffness matrix, so the packing's worst
mode is a 1-DOF oscillator whose ``w^2`` and ``eta / m`` are both scaled by the
ratio of the network's largest eigenvalue to the pair's. For the densest
arrangement of equal discs (hexagonal, six contacts) the normal-spring
dynamical matrix peaks at the zone-boundary M point at ``6 k / m`` against
``2 k / m`` for a pair: a factor :data:`NETWORK_FACTOR_NORMAL` = 3, to which
the tangential elements of the same contacts add ``k_s / k_n`` and
``eta_s / eta_n`` (they act on the same translations). For the tangential
direction the worst mode is the "gear" mode in which every disc turns the same
way: ``2 z k_s`` per disc against ``I``, i.e. a factor ``2 z / 3`` =
:data:`NETWORK_FACTOR_TANGENTIAL` = 4 over the pair. The resulting estimate of
the packing's critical step equals (to 1e-6, paper constants) the one computed
from the eigenvalues of the full (translation + rotation) amplification matrix of
a periodic hexagonal packing of the light discs (tests); finite hexagonal patches
and looser random bidisperse packings (coordination ~3) are more stable (their
exact critical steps were 0.22-0.28 us against the estimate's 0.209 us). The safe
step is :data:`STEP_SAFETY_FACTOR` times that estimate.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from dem.errors import DEMError, UnstableTimeStepError
from dem.model import ContactLaw, ContactParams

__all__ = [
    "ALUMINIUM_DENSITY",
    "ALUMINIUM_NU",
    "ALUMINIUM_YOUNG",
    "CGS_DAMPING_TO_SI",
    "CGS_DENSITY_TO_SI",
    "CGS_STIFFNESS_TO_SI",
    "DERIVED_PRESET_NAME",
    "MaterialPreset",
    "NETWORK_FACTOR_NORMAL",
    "NETWORK_FACTOR_TANGENTIAL",
    "PAPER_KS_KN_RATIO",
    "PAPER_PHI_MU_DEG",
    "PAPER_PHI_UW_DEG",
    "PAPER_PRESET",
    "PAPER_SURCHARGE",
    "STEP_SAFETY_FACTOR",
    "StepLimit",
    "StepReport",
    "check_time_step",
    "contact_width_two_cylinders",
    "critical_damping",
    "critical_step_1dof",
    "cundall_dt",
    "damping_ratio",
    "derived_preset",
    "disc_inertia",
    "disc_mass",
    "effective_mass",
    "kn_cylinder_plate",
    "kn_two_cylinders",
    "ks_ratio",
    "preset",
    "stable_time_step",
    "tangential_effective_mass",
]

# --------------------------------------------------------------------------------------
# Constants (single place for the numbers of this module; each says where it comes from)
# --------------------------------------------------------------------------------------

#: Young's modulus of aluminium (Pa). Handbook value for pure and common wrought alloys
#: (68-72 GPa); the paper does not quote the E it used.
ALUMINIUM_YOUNG = 70.0e9
#: Poisson's ratio of aluminium (-). Handbook value (0.33-0.35).
ALUMINIUM_NU = 0.33
#: Density of aluminium (kg/m^3): the paper's Table 1, 2.7 g/cm^3.
ALUMINIUM_DENSITY = 2700.0

#: dyn/cm per cm of rod -> N/m per m of rod: 1 dyn = 1e-5 N, two lengths of 1 cm = 1e-2 m.
CGS_STIFFNESS_TO_SI = 1e-5 / 1e-2 / 1e-2
#: dyn·s/cm per cm -> N·s/m per m (same factor as the stiffness).
CGS_DAMPING_TO_SI = 1e-5 / 1e-2 / 1e-2
#: g/cm^3 -> kg/m^3.
CGS_DENSITY_TO_SI = 1e-3 / 1e-6

#: k_s / k_n of the paper's Table 1 (3.0e9 / 9.0e10 dyn/cm/cm = 1/30). Used where the
#: rough-cylinder theory of Funahashi & Naito (1975) is not at hand.
PAPER_KS_KN_RATIO = 1.0 / 30.0

#: Surcharge of the paper's test (Pa): 0.49e6 dyn/cm^2 (0.5 kgf/cm^2).
PAPER_SURCHARGE = 0.49e6 * 0.1

#: Largest eigenvalue of the normal-spring dynamical matrix of a hexagonal packing of equal
#: discs (6 k/m at the M point) over that of an isolated pair (2 k/m). Derived in the module
#: docstring; verified numerically in tests/test_dem_materials.py.
NETWORK_FACTOR_NORMAL = 3.0
#: Same ratio for the tangential "gear" mode (all discs turning one way): 2 z / 3 with z = 6.
NETWORK_FACTOR_TANGENTIAL = 4.0
#: Safe step / estimated critical step of a dense packing. The estimate is exact for a
#: periodic hexagonal packing (test) and conservative for looser ones; 0.8 leaves room for
#: denser local arrangements, stiffer contact types and geometry changing during a step.
#: With the paper's constants it gives 0.17 us, below the 0.2 us measured to converge.
STEP_SAFETY_FACTOR = 0.8

#: Roark's coefficient for the full width of a line contact, b = 1.60 sqrt(p K_D C_E)
#: (Hertz: 2 sqrt(2/pi) = 1.596).
_ROARK_WIDTH_COEFF = 1.6


# --------------------------------------------------------------------------------------
# Roark line contact
# --------------------------------------------------------------------------------------


def _check_positive(name: str, value: float, unit: str) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise DEMError(f"{name} must be a positive finite number in {unit}, got {value!r}")
    return value


def _check_elastic(E: float, nu: float) -> tuple[float, float]:
    E = _check_positive("Young's modulus E", E, "Pa")
    nu = float(nu)
    if not (-1.0 < nu < 0.5):
        raise DEMError(f"Poisson's ratio nu must lie in (-1, 0.5), got {nu!r}")
    return E, nu


def contact_width_two_cylinders(E: float, nu: float, D: float, q: float) -> float:
    """Full width of the contact band between two equal elastic cylinders (Roark).

    ``b = 1.6 sqrt(q D (1 - nu^2) / E)``, Roark's ``b = 1.60 sqrt(p K_D C_E)`` with
    ``K_D = D/2`` and ``C_E = 2 (1 - nu^2) / E`` for two equal cylinders of one material.
    It equals Hertz's ``2a`` to 0.3 %.

    Parameters
    ----------
    E : float
        Young's modulus (Pa).
    nu : float
        Poisson's ratio (-).
    D : float
        Cylinder diameter (m).
    q : float
        Line load, force per unit cylinder length (N/m).

    Returns
    -------
    float
        Contact width ``b`` (m).
    """
    E, nu = _check_elastic(E, nu)
    D = _check_positive("diameter D", D, "m")
    q = _check_positive("line load q", q, "N/m")
    return _ROARK_WIDTH_COEFF * math.sqrt(q * D * (1.0 - nu * nu) / E)


def kn_two_cylinders(E: float, nu: float, D: float, q: float) -> float:
    """Normal stiffness of two equal elastic cylinders in line contact (paper eq. 4).

    Reference form: Roark, *Formulas for Stress and Strain*, 4th ed. (1965),
    pp. 319-321, "two cylinders with parallel axes", same material. The approach of
    the two axes under a line load ``q`` is
    ``delta = 2 q (1 - nu^2) / (pi E) * (2/3 + ln(2 D1 / b) + ln(2 D2 / b))``,
    which for ``D1 = D2 = D`` gives the secant stiffness per unit length ::

        k_n = q / delta = pi E / (2 (1 - nu^2) (2/3 + 2 ln(2 D / b))),
        b   = 1.6 sqrt(q D (1 - nu^2) / E).

    Assumptions: linear elastic, isotropic, equal materials, frictionless contact,
    plane strain (long rods), contact width ``b << D``. ``k_n`` depends on ``q`` and
    ``D`` only through ``q / D`` and only logarithmically, which is why the paper
    could pick one representative load (its Fig. 2).

    Parameters
    ----------
    E : float
        Young's modulus (Pa).
    nu : float
        Poisson's ratio (-).
    D : float
        Cylinder diameter (m).
    q : float
        Line load, force per unit length (N/m).

    Returns
    -------
    float
        Normal stiffness per unit rod length (N/m per m, i.e. Pa).
    """
    b = contact_width_two_cylinders(E, nu, D, q)
    E, nu = float(E), float(nu)
    log_term = 2.0 / 3.0 + 2.0 * math.log(2.0 * float(D) / b)
    if log_term <= 0.0:
        raise DEMError(
            f"line load q={q!r} N/m is too large for diameter D={D!r} m (contact width {b:.3g} m "
            "is not small against D); Roark's line-contact formula does not apply"
        )
    return math.pi * E / (2.0 * (1.0 - nu * nu) * log_term)


def kn_cylinder_plate(E: float, nu: float, D: float, q: float) -> float:
    """Normal stiffness of an elastic cylinder on a flat plate of the same material.

    Equivalent-diameter form: Roark writes the contact of two cylinders through
    ``K_D = D1 D2 / (D1 + D2)`` (``b = 1.60 sqrt(p K_D C_E)``). For two equal cylinders
    ``K_D = D / 2``, so eq. (4) is the two-cylinder formula written with the diameter
    ``2 K_D``. A cylinder on a plate has ``K_D = D`` (``D2 -> inf``), i.e. an equivalent
    diameter ``2 D``; we evaluate eq. (4) with ``D -> 2 D``::

        k_n = pi E / (2 (1 - nu^2) (2/3 + 2 ln(4 D / b))),
        b   = 1.6 sqrt(2 q D (1 - nu^2) / E)   (Roark's cylinder-on-plate width).

    Why a form is needed at all: in plane strain the approach of a cylinder to a point
    deep inside a half-plane grows logarithmically with that point's depth, so a plate
    has no stiffness of its own without a reference depth. The equivalent-diameter form
    takes the plate's reference depth from the mirror cylinder of diameter ``2 D``; the
    result is 4-5 % below ``kn_two_cylinders`` at the same load, well inside the
    ``q/D`` scatter of the paper's Fig. 2. The paper uses the table's single value for
    particle-plate contacts. Assumptions as in :func:`kn_two_cylinders`, and a plate
    thick compared with the contact width.

    Parameters
    ----------
    E : float
        Young's modulus of cylinder and plate (Pa).
    nu : float
        Poisson's ratio (-).
    D : float
        Cylinder diameter (m).
    q : float
        Line load (N/m).

    Returns
    -------
    float
        Normal stiffness per unit rod length (N/m per m).
    """
    D = _check_positive("diameter D", D, "m")
    return kn_two_cylinders(E, nu, 2.0 * D, q)


def ks_ratio(kn: float, ratio: float = PAPER_KS_KN_RATIO) -> float:
    """Tangential stiffness as a documented fraction of the normal stiffness.

    The paper derived ``k_s`` from the tangential stiffness of two cylinders with rough
    surfaces, Funahashi & Naito (1975), "On the stiffness of solid contact surfaces
    under tangential force", *Junkatsu* (J. Japan Soc. Lubrication Eng.) 20(11). That
    paper and its formula were **not available** to us (not in any source we could
    read), so we do not implement it. Instead ``k_s = ratio * k_n`` with the ratio of the
    paper's Table 1, ``3.0e9 / 9.0e10 = 1/30``. (For smooth elastic spheres Mindlin's
    theory gives ``k_s/k_n = 2(1-nu)/(2-nu)``, about 0.8; the table's 1/30 is far softer,
    which is what a rough-surface theory would account for.)

    Parameters
    ----------
    kn : float
        Normal stiffness (N/m per m).
    ratio : float, optional
        ``k_s / k_n`` (-), default 1/30.

    Returns
    -------
    float
        Tangential stiffness (N/m per m).
    """
    kn = _check_positive("normal stiffness kn", kn, "N/m per m")
    ratio = _check_positive("ratio ks/kn", ratio, "(-)")
    return ratio * kn


# --------------------------------------------------------------------------------------
# Masses, damping, Cundall
# --------------------------------------------------------------------------------------


def disc_mass(r, rho: float = ALUMINIUM_DENSITY):
    """Mass per unit rod length of a solid disc, ``rho pi r^2``.

    Parameters
    ----------
    r : float or array_like
        Disc radius (m).
    rho : float, optional
        Density (kg/m^3), default aluminium.

    Returns
    -------
    float or ndarray
        Mass per unit length (kg/m).
    """
    r_arr = np.asarray(r, dtype=float)
    if not np.all(np.isfinite(r_arr)) or np.any(r_arr <= 0):
        raise DEMError("disc radius r must be positive and finite (m)")
    rho = _check_positive("density rho", rho, "kg/m^3")
    m = rho * np.pi * r_arr * r_arr
    return float(m) if m.ndim == 0 else m


def disc_inertia(r, rho: float = ALUMINIUM_DENSITY):
    """Moment of inertia per unit rod length of a solid disc, ``m r^2 / 2`` (kg·m^2/m)."""
    r_arr = np.asarray(r, dtype=float)
    inertia = 0.5 * np.asarray(disc_mass(r_arr, rho)) * r_arr * r_arr
    return float(inertia) if inertia.ndim == 0 else inertia


def effective_mass(m1: float, m2: float | None = None) -> float:
    """Reduced mass of a contact, ``m1 m2 / (m1 + m2)``; ``m1`` for a rigid wall (``m2=None``).

    Parameters
    ----------
    m1, m2 : float
        Masses per unit length (kg/m); ``m2=None`` (or ``inf``) for a fixed wall.

    Returns
    -------
    float
        Effective mass (kg/m).
    """
    m1 = _check_positive("mass m1", m1, "kg/m")
    if m2 is None or math.isinf(m2):
        return m1
    m2 = _check_positive("mass m2", m2, "kg/m")
    return m1 * m2 / (m1 + m2)


def tangential_effective_mass(
    m1: float, r1: float, m2: float | None = None, r2: float | None = None,
    inertia1: float | None = None, inertia2: float | None = None,
) -> float:
    """Effective mass of the relative tangential motion of a contact point.

    ``1 / m_t = 1/m1 + r1^2/I1 + 1/m2 + r2^2/I2``; for solid discs (``I = m r^2 / 2``,
    the default) ``m_t = effective_mass(m1, m2) / 3``.

    Parameters
    ----------
    m1, r1 : float
        Mass (kg/m) and radius (m) of the first disc.
    m2, r2 : float or None
        Same for the second disc; ``None`` for a fixed wall.
    inertia1, inertia2 : float or None
        Moments of inertia (kg·m^2/m); default solid discs.

    Returns
    -------
    float
        Tangential effective mass (kg/m).
    """
    m1 = _check_positive("mass m1", m1, "kg/m")
    r1 = _check_positive("radius r1", r1, "m")
    i1 = 0.5 * m1 * r1 * r1 if inertia1 is None else _check_positive("inertia1", inertia1, "kg m^2/m")
    inv = 1.0 / m1 + r1 * r1 / i1
    if m2 is not None and not math.isinf(m2):
        m2 = _check_positive("mass m2", m2, "kg/m")
        r2 = _check_positive("radius r2", r2, "m")
        i2 = 0.5 * m2 * r2 * r2 if inertia2 is None else _check_positive("inertia2", inertia2, "kg m^2/m")
        inv += 1.0 / m2 + r2 * r2 / i2
    return 1.0 / inv


def critical_damping(m: float, k: float) -> float:
    """Critical dashpot of a one-degree-of-freedom system, ``2 sqrt(m k)``.

    Parameters
    ----------
    m : float
        Mass (kg/m).
    k : float
        Stiffness (N/m per m).

    Returns
    -------
    float
        Dashpot constant (N·s/m per m).
    """
    return 2.0 * math.sqrt(_check_positive("mass m", m, "kg/m") * _check_positive("stiffness k", k, "N/m per m"))


def damping_ratio(m: float, k: float, eta: float) -> float:
    """Damping ratio ``zeta = eta / (2 sqrt(m k))`` of a 1-DOF system (-)."""
    eta = float(eta)
    if not math.isfinite(eta) or eta < 0:
        raise DEMError(f"dashpot eta must be >= 0 (N s/m per m), got {eta!r}")
    return eta / critical_damping(m, k)


def cundall_dt(m: float, k: float) -> float:
    """Cundall's guide for the explicit step, ``2 sqrt(m / k)`` (s), dashpots ignored.

    Parameters
    ----------
    m : float
        Mass (kg/m).
    k : float
        Stiffness (N/m per m).

    Returns
    -------
    float
        Time step bound (s).
    """
    return 2.0 * math.sqrt(_check_positive("mass m", m, "kg/m") / _check_positive("stiffness k", k, "N/m per m"))


def critical_step_1dof(omega: float, zeta: float) -> float:
    """Critical step of symplectic Euler on a damped 1-DOF oscillator.

    ``h_crit = 2 (sqrt(1 + zeta^2) - zeta) / omega``; see the module docstring for the
    derivation. Steps strictly below it are stable.

    Parameters
    ----------
    omega : float
        Undamped angular frequency ``sqrt(k / m)`` (rad/s).
    zeta : float
        Damping ratio ``eta / (2 sqrt(m k))`` (-), >= 0.

    Returns
    -------
    float
        Critical time step (s).
    """
    omega = _check_positive("angular frequency omega", omega, "rad/s")
    zeta = float(zeta)
    if not math.isfinite(zeta) or zeta < 0:
        raise DEMError(f"damping ratio zeta must be >= 0, got {zeta!r}")
    # 2/(sqrt(1+z^2)+z) avoids the cancellation of sqrt(1+z^2)-z at large zeta.
    return 2.0 / (omega * (math.sqrt(1.0 + zeta * zeta) + zeta))


def _critical_step_kp(omega2: float, p: float) -> float:
    """Same bound written with ``omega^2 = k/m`` and ``p = eta/m``: (sqrt(p^2+4w^2)-p)/w^2."""
    return 4.0 / (math.sqrt(p * p + 4.0 * omega2) + p)


# --------------------------------------------------------------------------------------
# Parameter sets
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MaterialPreset:
    """A named set of contact parameters and particle properties.

    Attributes
    ----------
    name : str
        Preset name.
    density : float
        Particle density (kg/m^3).
    diameters : tuple of float
        Rod diameters of the specimen (m), smallest first.
    reference_diameter : float
        Diameter the dashpots were made critical for (m).
    disc_disc, disc_box, disc_plate : dem.model.ContactParams
        Spring, dashpot and friction parameters of disc-disc, disc-shear-box and
        disc-loading-plate contacts (SI per metre of rod; friction as ``mu = tan(phi)``).
    young, poisson : float
        Elastic constants of the rods (Pa, -) used by the derivations.
    notes : str
        Where the numbers come from.
    """

    name: str
    density: float
    diameters: tuple[float, ...]
    reference_diameter: float
    disc_disc: ContactParams
    disc_box: ContactParams
    disc_plate: ContactParams
    young: float = ALUMINIUM_YOUNG
    poisson: float = ALUMINIUM_NU
    notes: str = field(default="", compare=False)

    @property
    def phi_mu_deg(self) -> float:
        """Interparticle friction angle (degrees)."""
        return math.degrees(math.atan(self.disc_disc.mu))

    @property
    def phi_uw_deg(self) -> float:
        """Rod-box friction angle (degrees)."""
        return math.degrees(math.atan(self.disc_box.mu))

    def laws(self) -> dict[str, ContactParams]:
        """The contact parameters keyed ``"disc_disc"``, ``"disc_box"``, ``"disc_plate"``."""
        return {"disc_disc": self.disc_disc, "disc_box": self.disc_box, "disc_plate": self.disc_plate}

    def contact_law(self, **options) -> ContactLaw:
        """The engine's :class:`dem.model.ContactLaw` with these parameters.

        Parameters
        ----------
        **options
            Law options of :class:`dem.model.ContactLaw` (``friction_normal``,
            ``sliding_dashpot``, ``limit_damping``, ``wall_torque_arm``).
        """
        return ContactLaw(disc_disc=replace(self.disc_disc), disc_box=replace(self.disc_box),
                          disc_plate=replace(self.disc_plate), **options)


def _paper_params(phi_deg: float) -> ContactParams:
    return ContactParams.from_angle(
        9.0e10 * CGS_STIFFNESS_TO_SI,   # k_n, dyn/cm/cm
        3.0e9 * CGS_STIFFNESS_TO_SI,    # k_s
        7.9e5 * CGS_DAMPING_TO_SI,      # eta_n, dyn s/cm/cm
        1.4e5 * CGS_DAMPING_TO_SI,      # eta_s
        phi_deg,
    )


#: Friction angle of the paper (degrees): 16 from friction tests on the rods.
PAPER_PHI_MU_DEG = 16.0
#: Default rod-box friction angle phi_uw (degrees). The paper gives no number; the box is
#: lined with aluminium plate against aluminium rods, so we take the interparticle 16 deg.
PAPER_PHI_UW_DEG = 16.0

#: The paper's Table 1 in SI. Table 1 has one set of values for "interparticle" and
#: "particle-loading plate"; the shear box lining (aluminium plate) uses the same spring
#: and dashpot values, with its own friction angle phi_uw (:data:`PAPER_PHI_UW_DEG`).
PAPER_PRESET = MaterialPreset(
    name="yamamoto_matsuoka",
    density=2.7 * CGS_DENSITY_TO_SI,
    diameters=(0.005, 0.009),
    reference_diameter=0.009,
    disc_disc=_paper_params(PAPER_PHI_MU_DEG),
    disc_box=_paper_params(PAPER_PHI_UW_DEG),
    disc_plate=_paper_params(PAPER_PHI_MU_DEG),
    notes=(
        "Yamamoto & Matsuoka, Table 1 (CGS per cm of rod, converted to SI per m): "
        "k_n 9.0e10 dyn/cm/cm, k_s 3.0e9, eta_n 7.9e5 dyn s/cm/cm, eta_s 1.4e5, phi_mu 16 deg, "
        "rho 2.7 g/cm^3, D 0.9 cm. Same springs and dashpots for disc-box and disc-plate; "
        "phi_uw not given in the paper, default 16 deg (aluminium lining on aluminium rods)."
    ),
)

_PRESETS = {PAPER_PRESET.name: PAPER_PRESET}

#: Name of the preset derived for the rods at hand (:func:`derived_preset`).
DERIVED_PRESET_NAME = "derived"


def derived_preset(diameters, *, surcharge_Pa: float = PAPER_SURCHARGE, density: float = ALUMINIUM_DENSITY,
                   young: float = ALUMINIUM_YOUNG, poisson: float = ALUMINIUM_NU,
                   ks_kn_ratio: float = PAPER_KS_KN_RATIO, phi_mu_deg: float = PAPER_PHI_MU_DEG,
                   phi_uw_deg: float = PAPER_PHI_UW_DEG) -> MaterialPreset:
    """The paper's derivations applied to other rods: a preset for rods that are not the
    paper's 0.5 / 0.9 cm aluminium ones.

    As the paper did for its rods: the reference diameter D is the largest; ``k_n`` is
    Roark's line contact of two such cylinders (:func:`kn_two_cylinders`; disc-box and
    disc-plate contacts: :func:`kn_cylinder_plate`) under the representative line load
    ``q = surcharge x D`` (``k_n`` depends on q only logarithmically); ``k_s`` is
    ``ks_kn_ratio`` of it (:func:`ks_ratio`); both dashpots are critical,
    ``2 sqrt(m k)``, for one disc of diameter D (:func:`critical_damping`). For the paper's
    rods and surcharge this gives k_n 8.0e9 Pa and eta_n 7.4e4 Pa s against Table 1's 9.0e9
    and 7.9e4 (the paper's q is not printed).

    Parameters
    ----------
    diameters : sequence of float
        Rod diameters (m).
    surcharge_Pa : float
        Surcharge (Pa), > 0: sets the representative line load.
    density, young, poisson : float
        Rod density (kg/m^3), Young's modulus (Pa), Poisson's ratio.
    ks_kn_ratio : float
        k_s / k_n (the paper's Table 1: 1/30).
    phi_mu_deg, phi_uw_deg : float
        Interparticle (also rod-plate) and rod-box friction angles (degrees).
    """
    d = tuple(sorted(_check_positive("rod diameter", x, "m") for x in diameters))
    if not d:
        raise DEMError("the derived preset needs the rods' diameters")
    surcharge_Pa = float(surcharge_Pa)
    if not (math.isfinite(surcharge_Pa) and surcharge_Pa > 0.0):
        raise DEMError(f"the derived preset takes its representative line load from the surcharge, got "
                       f"{surcharge_Pa!r} Pa; give a surcharge > 0 or use the paper's preset")
    ref = d[-1]
    q = surcharge_Pa * ref
    m = float(disc_mass(0.5 * ref, density))

    def params(kn: float, phi: float) -> ContactParams:
        ks = ks_ratio(kn, ks_kn_ratio)
        return ContactParams.from_angle(kn, ks, critical_damping(m, kn), critical_damping(m, ks), phi)

    kn_pair = kn_two_cylinders(young, poisson, ref, q)
    kn_wall = kn_cylinder_plate(young, poisson, ref, q)
    return MaterialPreset(
        name=DERIVED_PRESET_NAME, density=float(density), diameters=d, reference_diameter=ref,
        disc_disc=params(kn_pair, phi_mu_deg), disc_box=params(kn_wall, phi_uw_deg),
        disc_plate=params(kn_wall, phi_mu_deg), young=float(young), poisson=float(poisson),
        notes=(f"derived (dem.materials.derived_preset): D {ref * 100:.3g} cm, q = surcharge x D = {q:.4g} N/m, "
               f"E {young:.4g} Pa, nu {poisson:.3g}, k_s/k_n {ks_kn_ratio:.4g}, dashpots critical for one "
               f"{ref * 100:.3g} cm disc of {density:.4g} kg/m^3"),
    )


def _with_mu(params: ContactParams, phi_deg: float) -> ContactParams:
    phi_deg = float(phi_deg)
    if not (0.0 <= phi_deg < 90.0):
        raise DEMError(f"friction angle must lie in [0, 90) degrees, got {phi_deg!r}")
    return replace(params, mu=math.tan(math.radians(phi_deg)))


def preset(name: str = "yamamoto_matsuoka", *, phi_mu_deg: float | None = None,
           phi_uw_deg: float | None = None) -> MaterialPreset:
    """A named material preset, optionally with other friction angles.

    Parameters
    ----------
    name : str
        Preset name; ``"yamamoto_matsuoka"`` is the paper's Table 1.
    phi_mu_deg : float, optional
        Interparticle friction angle (degrees), e.g. 8 for the paper's Fig. 10. Applies to
        disc-disc and disc-plate contacts (Table 1 has one friction angle for both).
    phi_uw_deg : float, optional
        Rod-box friction angle (degrees); default the preset's (16 for the paper).

    Returns
    -------
    MaterialPreset
        A copy: changing its parameters does not change the preset.
    """
    if name not in _PRESETS:
        close = difflib.get_close_matches(str(name), list(_PRESETS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise DEMError(f"unknown material preset {name!r}{hint}; known: {', '.join(sorted(_PRESETS))}")
    base = _PRESETS[name]
    # fresh parameter objects: dem.model.ContactParams is mutable, the presets must not be
    out = replace(base, disc_disc=replace(base.disc_disc), disc_box=replace(base.disc_box),
                  disc_plate=replace(base.disc_plate))
    if phi_mu_deg is not None:
        out = replace(out, disc_disc=_with_mu(out.disc_disc, phi_mu_deg),
                      disc_plate=_with_mu(out.disc_plate, phi_mu_deg))
    if phi_uw_deg is not None:
        out = replace(out, disc_box=_with_mu(out.disc_box, phi_uw_deg))
    return out


# --------------------------------------------------------------------------------------
# Stable time step
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepLimit:
    """Stability limit of one contact type in one direction.

    Attributes
    ----------
    contact : str
        Contact type, e.g. ``"disc_disc r=0.0025-0.0025 m"`` or ``"disc_box r=0.0025 m"``.
    direction : str
        ``"normal"`` or ``"tangential"``.
    m_eff : float
        Effective mass of the isolated contact (kg/m).
    k, eta : float
        Spring (N/m per m) and dashpot (N·s/m per m).
    zeta : float
        Damping ratio of the isolated contact (-).
    dt_contact : float
        Critical step of the isolated contact (s).
    dt_network : float
        Estimated critical step of a dense packing of such contacts (s).
    limited_by : str
        ``"dashpot"`` or ``"spring"``: the element whose bound alone is smaller.
    """

    contact: str
    direction: str
    m_eff: float
    k: float
    eta: float
    zeta: float
    dt_contact: float
    dt_network: float
    limited_by: str


@dataclass(frozen=True)
class StepReport:
    """Result of :func:`stable_time_step`.

    Attributes
    ----------
    dt_safe : float
        Recommended step (s): ``safety * dt_critical``.
    dt_critical : float
        Estimated critical step of a dense packing (s); steps above it are refused.
    safety : float
        Safety factor used (-).
    limiting : StepLimit
        The contact type and direction that set ``dt_critical``.
    limits : tuple of StepLimit
        Every contact type and direction considered.
    """

    dt_safe: float
    dt_critical: float
    safety: float
    limiting: StepLimit
    limits: tuple[StepLimit, ...]

    def summary(self) -> str:
        """One line naming the limit and why."""
        lim = self.limiting
        return (
            f"stable limit {self.dt_critical:.3g} s set by the {lim.direction} {lim.limited_by} of "
            f"{lim.contact} contacts (zeta={lim.zeta:.2f}, isolated-contact limit {lim.dt_contact:.3g} s); "
            f"safe step {self.dt_safe:.3g} s"
        )


def _law_value(law, name: str) -> float:
    try:
        return float(getattr(law, name))
    except AttributeError:
        raise DEMError(f"contact law {law!r} has no attribute {name!r} (need kn, ks, eta_n, eta_s)") from None


def _limits_for(contact: str, law, m_n: float, m_t: float, kappa_n: float, kappa_t: float) -> list[StepLimit]:
    kn, ks = _law_value(law, "kn"), _law_value(law, "ks")
    en, es = _law_value(law, "eta_n"), _law_value(law, "eta_s")
    out = []
    # Normal direction: the tangential elements of the same contacts act on the same
    # translations of a packing, hence the + ks/kn and + eta_s/eta_n (module docstring).
    for direction, m, k, eta, w2_net, p_net in (
        ("normal", m_n, kn, en, (kappa_n + ks / kn) * kn / m_n,
         (kappa_n + (es / en if en > 0 else 0.0)) * en / m_n),
        ("tangential", m_t, ks, es, kappa_t * ks / m_t, kappa_t * es / m_t),
    ):
        omega = math.sqrt(k / m)
        zeta = eta / (2.0 * math.sqrt(m * k))
        dt_contact = critical_step_1dof(omega, zeta)
        dt_net = _critical_step_kp(w2_net, p_net)
        spring_only = 2.0 / math.sqrt(w2_net)
        dashpot_only = 2.0 / p_net if p_net > 0 else math.inf
        out.append(StepLimit(contact, direction, m, k, eta, zeta, dt_contact, dt_net,
                             "dashpot" if dashpot_only < spring_only else "spring"))
    return out


def _size_classes(radii, density, discs) -> list[tuple[float, float, float]]:
    """Distinct (radius, mass, inertia) of the discs; the lightest and heaviest if many."""
    if discs is not None:
        r = np.asarray(discs.r, dtype=float).ravel()
        m = np.asarray(discs.mass, dtype=float).ravel()
        inertia = np.asarray(discs.inertia, dtype=float).ravel()
        movable = ~np.asarray(getattr(discs, "fixed", np.zeros(r.size, bool)), dtype=bool).ravel()
        r, m, inertia = r[movable], m[movable], inertia[movable]
    else:
        if radii is None:
            raise DEMError("stable_time_step needs the disc radii (m) or discs= when no MaterialPreset is given")
        r = np.asarray(radii, dtype=float).ravel()
        if r.size and (not np.all(np.isfinite(r)) or np.any(r <= 0)):
            raise DEMError("disc radii must be positive and finite (m)")
        m = density * np.pi * r * r
        inertia = 0.5 * m * r * r
    if r.size == 0:
        raise DEMError("no movable discs: the stable time step needs at least one disc size")
    if not (np.all(np.isfinite(m)) and np.all(m > 0) and np.all(np.isfinite(inertia)) and np.all(inertia > 0)):
        raise DEMError("disc masses (kg/m) and inertias (kg m^2/m) must be positive and finite")
    rows = np.unique(np.round(np.stack([r, m, inertia], axis=1), 15), axis=0)
    if rows.shape[0] > 4:
        # Polydisperse: the lightest contacts limit the step; keep the mass extremes only.
        rows = rows[[int(np.argmin(rows[:, 1])), int(np.argmax(rows[:, 1]))]]
    return [tuple(float(v) for v in row) for row in rows]


_LAW_NAMES = ("disc_disc", "disc_box", "disc_plate")


def _as_laws(material) -> dict:
    if isinstance(material, MaterialPreset):
        return material.laws()
    if isinstance(material, Mapping):
        laws = dict(material)
    elif all(hasattr(material, name) for name in _LAW_NAMES):
        # dem.model.ContactLaw, or anything with the three parameter sets
        laws = {name: getattr(material, name) for name in _LAW_NAMES if getattr(material, name) is not None}
    else:
        laws = {"disc_disc": material}
    if "disc_disc" not in laws:
        raise DEMError(f"contact laws must include 'disc_disc', got keys {sorted(laws)}")
    return laws


def stable_time_step(
    material=PAPER_PRESET,
    radii: Iterable[float] | None = None,
    density: float | None = None,
    *,
    discs=None,
    safety: float = STEP_SAFETY_FACTOR,
) -> tuple[float, StepReport]:
    """Safe explicit time step for the contact laws and disc sizes of a model.

    For every contact type -- disc-disc for each pair of disc sizes (small-small,
    small-large, large-large) and disc-wall for each size and each wall law -- and for the
    normal and the tangential direction, computes the critical step of the damped 1-DOF
    oscillator under symplectic Euler (module docstring), then the packing estimate with
    the network factors, and returns ``safety`` times the smallest. Walls are taken as
    rigid (infinite mass), which is exact for the box and slightly conservative for the
    loading plate.

    Parameters
    ----------
    material : MaterialPreset, dem.model.ContactLaw, mapping, or dem.model.ContactParams
        Contact parameters. A mapping needs the key ``"disc_disc"`` and may have any wall
        laws (``"disc_box"``, ``"disc_plate"``, ...); a single parameter set is used for
        disc-disc only. Anything with ``kn, ks, eta_n, eta_s`` attributes works as a set.
    radii : array_like of float, optional
        Disc radii (m); only the distinct values matter. Default the preset's diameters / 2.
    density : float, optional
        Disc density (kg/m^3) used with ``radii``; default the preset's, else aluminium.
    discs : dem.model.Discs, optional
        Take radii, masses and inertias from these discs instead (fixed discs ignored).
    safety : float, optional
        Safe step / estimated critical step (-), in (0, 1].

    Returns
    -------
    dt_safe : float
        Recommended step (s).
    report : StepReport
        All limits, the limiting contact type and direction, and whether the spring or
        the dashpot limits.
    """
    if radii is None and discs is None and isinstance(material, MaterialPreset):
        radii = [d / 2.0 for d in material.diameters]
    if density is None:
        density = material.density if isinstance(material, MaterialPreset) else ALUMINIUM_DENSITY
    density = _check_positive("density", density, "kg/m^3")
    safety = float(safety)
    if not (0.0 < safety <= 1.0):
        raise DEMError(f"safety factor must lie in (0, 1], got {safety!r}")
    laws = _as_laws(material)
    sizes = _size_classes(radii, density, discs)

    limits: list[StepLimit] = []
    for a, (ri, mi, ii) in enumerate(sizes):
        for rj, mj, ij in sizes[a:]:
            limits += _limits_for(
                f"disc_disc r={ri:.4g}-{rj:.4g} m", laws["disc_disc"],
                effective_mass(mi, mj), tangential_effective_mass(mi, ri, mj, rj, ii, ij),
                NETWORK_FACTOR_NORMAL, NETWORK_FACTOR_TANGENTIAL,
            )
    for name, law in laws.items():
        if name == "disc_disc":
            continue
        for ri, mi, ii in sizes:
            limits += _limits_for(
                f"{name} r={ri:.4g} m", law, mi, tangential_effective_mass(mi, ri, inertia1=ii),
                NETWORK_FACTOR_NORMAL, NETWORK_FACTOR_TANGENTIAL,
            )
    limiting = min(limits, key=lambda s: s.dt_network)
    report = StepReport(
        dt_safe=safety * limiting.dt_network,
        dt_critical=limiting.dt_network,
        safety=safety,
        limiting=limiting,
        limits=tuple(limits),
    )
    return report.dt_safe, report


def check_time_step(
    dt: float,
    material=PAPER_PRESET,
    radii: Iterable[float] | None = None,
    density: float | None = None,
    *,
    discs=None,
) -> StepReport:
    """Refuse a user's time step above the stable limit.

    Parameters
    ----------
    dt : float
        Requested step (s).
    material, radii, density, discs
        As for :func:`stable_time_step`.

    Returns
    -------
    StepReport
        The report, when ``dt`` is accepted (``0 < dt <= report.dt_critical``).

    Raises
    ------
    UnstableTimeStepError
        One line: the limit, the limiting contact and direction, and the fix.
    DEMError
        ``dt`` not a positive finite number.
    """
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise DEMError(f"time step dt must be a number of seconds, got {dt!r}") from None
    if not math.isfinite(dt) or dt <= 0:
        raise DEMError(f"time step dt must be positive and finite (s), got {dt!r}; omit it to get a safe step")
    _, report = stable_time_step(material, radii, density, discs=discs)
    if dt > report.dt_critical:
        lim = report.limiting
        raise UnstableTimeStepError(
            f"time step dt={dt:.3g} s is unstable: the limit is {report.dt_critical:.3g} s, set by the "
            f"{lim.direction} {lim.limited_by} of {lim.contact} contacts (zeta={lim.zeta:.2f}); "
            f"use dt <= {report.dt_safe:.3g} s or omit it to get a safe step"
        )
    return report
