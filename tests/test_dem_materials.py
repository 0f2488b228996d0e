"""Tests of dem.materials: the paper's derivations, its Table 1, and the stable step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem import materials as mat
from dem.errors import DEMError, UnstableTimeStepError
from dem.model import Discs, paper_law

E_AL, NU_AL = mat.ALUMINIUM_YOUNG, mat.ALUMINIUM_NU
R_SMALL, R_LARGE = 0.0025, 0.0045
KN, KS, ETA_N, ETA_S = 9.0e9, 3.0e8, 7.9e4, 1.4e4


# --------------------------------------------------------------------------------------
# The paper's Table 1 and its self-consistency (MISSION.md)
# --------------------------------------------------------------------------------------
def test_preset_is_table_1_in_si():
    p = mat.preset("yamamoto_matsuoka")
    assert p == mat.PAPER_PRESET
    p.disc_disc.kn = 1.0                                        # a copy: the preset is unchanged
    assert mat.preset().disc_disc.kn == KN and mat.PAPER_PRESET.disc_disc.kn == KN
    p = mat.preset()
    for law in (p.disc_disc, p.disc_box, p.disc_plate):
        assert law.kn == pytest.approx(KN, rel=1e-12)
        assert law.ks == pytest.approx(KS, rel=1e-12)
        assert law.eta_n == pytest.approx(ETA_N, rel=1e-12)
        assert law.eta_s == pytest.approx(ETA_S, rel=1e-12)
    assert p.phi_mu_deg == pytest.approx(16.0)
    assert p.phi_uw_deg == pytest.approx(16.0)
    assert p.density == pytest.approx(2700.0)
    assert p.reference_diameter == pytest.approx(0.009)
    assert p.diameters == (0.005, 0.009)


def test_disc_mass_of_the_reference_rod():
    # 1.718 g/cm = 0.1718 kg/m
    assert mat.disc_mass(0.0045, 2700.0) == pytest.approx(0.1718, rel=1e-3)
    assert mat.disc_inertia(0.0045, 2700.0) == pytest.approx(0.1718 * 0.0045**2 / 2, rel=1e-3)


def test_table_dashpots_are_critical_for_the_09cm_disc():
    m = mat.disc_mass(0.0045, mat.PAPER_PRESET.density)
    cn = mat.critical_damping(m, mat.PAPER_PRESET.disc_disc.kn)
    cs = mat.critical_damping(m, mat.PAPER_PRESET.disc_disc.ks)
    # MISSION.md: 7.86e5 and 1.44e5 dyn s/cm/cm
    assert cn == pytest.approx(7.86e4, rel=2e-3)
    assert cs == pytest.approx(1.44e4, rel=3e-3)
    # the table's values follow from the mass: eta_n to 0.5 %, eta_s to its two
    # significant figures (1.44 -> 1.4, 2.5 %)
    assert mat.PAPER_PRESET.disc_disc.eta_n == pytest.approx(cn, rel=0.01)
    assert mat.PAPER_PRESET.disc_disc.eta_s == pytest.approx(cs, abs=0.05e4)
    assert mat.damping_ratio(m, KN, cn) == pytest.approx(1.0)


def test_cundall_steps_of_the_two_rods():
    m9 = mat.disc_mass(0.0045)
    m5 = mat.disc_mass(0.0025)
    assert mat.cundall_dt(m9, KN) == pytest.approx(8.7e-6, rel=0.01)
    assert mat.cundall_dt(m5, KN) == pytest.approx(4.9e-6, rel=0.02)


def test_ks_ratio_gives_table_value():
    assert mat.ks_ratio(KN) == pytest.approx(KS, rel=1e-12)
    assert mat.ks_ratio(KN, ratio=0.5) == pytest.approx(0.5 * KN)
    with pytest.raises(DEMError):
        mat.ks_ratio(-1.0)


# --------------------------------------------------------------------------------------
# Roark
# --------------------------------------------------------------------------------------
def test_roark_width_is_hertz_full_width():
    # Hertz line contact: half-width a = sqrt(4 q R / (pi E*)), 1/R = 1/R1 + 1/R2,
    # 1/E* = (1-nu1^2)/E1 + (1-nu2^2)/E2. Roark's b is the full width 2a (1.60 vs 1.596).
    D, q = 0.009, 441.0
    e_star = E_AL / (2 * (1 - NU_AL**2))
    a_cyl = math.sqrt(4 * q * (D / 4) / (math.pi * e_star))       # R = D/4 for two cylinders
    assert mat.contact_width_two_cylinders(E_AL, NU_AL, D, q) == pytest.approx(2 * a_cyl, rel=3e-3)


def test_roark_two_cylinders_from_the_general_unequal_form():
    # Roark's approach of two cylinders of one material, D1 != D2 in general:
    # delta = 2 q (1-nu^2)/(pi E) (2/3 + ln(2 D1/b) + ln(2 D2/b)), b = 1.6 sqrt(q K_D C_E)
    D, q = 0.005, 300.0
    k_d = D * D / (D + D)
    c_e = 2 * (1 - NU_AL**2) / E_AL
    b = 1.6 * math.sqrt(q * k_d * c_e)
    delta = 2 * q * (1 - NU_AL**2) / (math.pi * E_AL) * (2 / 3 + 2 * math.log(2 * D / b))
    assert mat.kn_two_cylinders(E_AL, NU_AL, D, q) == pytest.approx(q / delta, rel=1e-12)


def test_roark_kn_of_aluminium_rods_is_of_the_papers_order_and_insensitive_to_q():
    D = 0.009
    q_rep = mat.PAPER_SURCHARGE * D          # surcharge over one rod diameter: 441 N/m
    k_rep = mat.kn_two_cylinders(E_AL, NU_AL, D, q_rep)
    # We get 8.0e9 N/m/m here; the paper's table has 9.0e9 (reached near q/D = 2.5e5 Pa).
    assert 0.75 * KN < k_rep < 1.1 * KN
    # depends on q and D only through q/D
    assert mat.kn_two_cylinders(E_AL, NU_AL, 0.005, q_rep * 0.005 / D) == pytest.approx(k_rep, rel=1e-12)
    # insensitive: a decade of q changes k_n by < 20 %, two decades by < 40 % (Fig. 2)
    q_over_d = np.logspace(4, 6, 9)
    k = np.array([mat.kn_two_cylinders(E_AL, NU_AL, D, x * D) for x in q_over_d])
    assert np.all(np.diff(k) > 0)
    assert k[4] / k[0] < 1.2 and k[-1] / k[0] < 1.4
    assert np.all((k > 0.7 * KN) & (k < 1.2 * KN))


def test_cylinder_plate_width_is_hertz_and_stiffness_close_to_two_cylinders():
    D, q = 0.009, 441.0
    e_star = E_AL / (2 * (1 - NU_AL**2))
    a_plate = math.sqrt(4 * q * (D / 2) / (math.pi * e_star))     # R = D/2 against a half-plane
    # the equivalent-diameter form uses the two-cylinder width at 2 D
    assert mat.contact_width_two_cylinders(E_AL, NU_AL, 2 * D, q) == pytest.approx(2 * a_plate, rel=3e-3)
    k_cc = mat.kn_two_cylinders(E_AL, NU_AL, D, q)
    k_cp = mat.kn_cylinder_plate(E_AL, NU_AL, D, q)
    assert 0.9 * k_cc < k_cp < k_cc


def test_roark_refuses_bad_input():
    with pytest.raises(DEMError):
        mat.kn_two_cylinders(E_AL, 0.6, 0.009, 100.0)
    with pytest.raises(DEMError):
        mat.kn_two_cylinders(E_AL, NU_AL, -0.009, 100.0)
    with pytest.raises(DEMError):
        mat.kn_cylinder_plate(E_AL, NU_AL, 0.009, 0.0)


# --------------------------------------------------------------------------------------
# Stability of symplectic Euler with a dashpot
# --------------------------------------------------------------------------------------
def _step_1dof(x, v, h, w, z):
    v = v + h * (-w * w * x - 2 * z * w * v)
    x = x + h * v
    return x, v


def _spectral_radius_1dof(h, w, z):
    cols = [np.array(_step_1dof(*e, h, w, z)) for e in ((1.0, 0.0), (0.0, 1.0))]
    return np.max(np.abs(np.linalg.eigvals(np.stack(cols, axis=1))))


@pytest.mark.parametrize("zeta", [0.0, 0.1, 0.5, 1.0, 2.56, 10.0])
def test_closed_form_critical_step_matches_eigenvalues(zeta):
    w = 3.0e5
    hc = mat.critical_step_1dof(w, zeta)
    assert _spectral_radius_1dof(0.999 * hc, w, zeta) <= 1 + 1e-12
    assert _spectral_radius_1dof(1.001 * hc, w, zeta) > 1 + 1e-5
    if zeta == 0.0:
        assert hc == pytest.approx(2 / w)          # Cundall's bound with m_eff


def test_tangential_effective_mass_includes_rotation():
    rng = np.random.default_rng(3)
    m1, m2 = mat.disc_mass(R_SMALL), mat.disc_mass(R_LARGE)
    i1, i2 = m1 * R_SMALL**2 / 2, m2 * R_LARGE**2 / 2
    ang = rng.uniform(0, 2 * np.pi)
    n = np.array([np.cos(ang), np.sin(ang)])
    t = np.array([-n[1], n[0]])
    # contact-point relative tangential velocity of disc 2 w.r.t. disc 1 (normal 1 -> 2):
    # (v2 - v1).t - r1 w1 - r2 w2, generalized coordinates (x1, y1, th1, x2, y2, th2)
    b = np.array([-t[0], -t[1], -R_SMALL, t[0], t[1], -R_LARGE])
    inv_m = np.array([1 / m1, 1 / m1, 1 / i1, 1 / m2, 1 / m2, 1 / i2])
    m_t = 1.0 / np.sum(b * b * inv_m)
    assert mat.tangential_effective_mass(m1, R_SMALL, m2, R_LARGE) == pytest.approx(m_t, rel=1e-12)
    assert m_t == pytest.approx(mat.effective_mass(m1, m2) / 3, rel=1e-12)
    assert mat.tangential_effective_mass(m1, R_SMALL) == pytest.approx(m1 / 3, rel=1e-12)


# ---- a linearised packing: exact critical step from the full amplification matrix ----
def _hex_periodic(n_side, r):
    """n_side x n_side periodic triangular lattice of touching discs: positions, pairs, cell."""
    a1, a2 = np.array([2 * r, 0.0]), np.array([r, r * math.sqrt(3)])
    idx = lambda u, v: (u % n_side) * n_side + (v % n_side)  # noqa: E731
    pairs = []
    for u in range(n_side):
        for v in range(n_side):
            for du, dv in ((1, 0), (0, 1), (-1, 1)):
                d = du * a1 + dv * a2
                pairs.append((idx(u, v), idx(u + du, v + dv), d / np.linalg.norm(d)))
    return n_side * n_side, pairs


def _matrices(n_disc, r, m, pairs, law):
    """M (diagonal), K, C of the linearised contact network, 3 dof per disc (x, y, theta)."""
    kn, ks, en, es = law
    dof = 3 * n_disc
    mdiag = np.tile([m, m, m * r * r / 2], n_disc)
    K, C = np.zeros((dof, dof)), np.zeros((dof, dof))
    for i, j, n in pairs:
        t = np.array([-n[1], n[0]])
        bn = np.zeros(dof)
        bt = np.zeros(dof)
        bn[3 * i:3 * i + 2] -= n
        bn[3 * j:3 * j + 2] += n
        bt[3 * i:3 * i + 2] -= t
        bt[3 * j:3 * j + 2] += t
        bt[3 * i + 2] -= r
        bt[3 * j + 2] -= r
        K += kn * np.outer(bn, bn) + ks * np.outer(bt, bt)
        C += en * np.outer(bn, bn) + es * np.outer(bt, bt)
    return mdiag, K, C


def _network_critical_step(mdiag, K, C, lo, hi, iters=28):
    inv_m = (1.0 / mdiag)[:, None]
    eye = np.eye(len(mdiag))

    def radius(h):
        mk, mc = h * inv_m * K, h * inv_m * C
        A = np.block([[eye - h * mk, h * (eye - mc)], [-mk, eye - mc]])
        return np.max(np.abs(np.linalg.eigvals(A)))

    # rigid-body modes sit at |lambda| = 1 (defective), hence the small tolerance
    assert radius(lo) <= 1 + 1e-6 < radius(hi)
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if radius(mid) <= 1 + 1e-6 else (lo, mid)
    return lo


def test_network_estimate_is_the_exact_critical_step_of_a_hexagonal_packing():
    n_disc, pairs = _hex_periodic(6, R_SMALL)      # 6 x 6 cell holds the M and K points
    m = mat.disc_mass(R_SMALL)
    mdiag, K, C = _matrices(n_disc, R_SMALL, m, pairs, (KN, KS, ETA_N, ETA_S))
    exact = _network_critical_step(mdiag, K, C, 0.05e-6, 0.6e-6)
    dt_safe, report = mat.stable_time_step(mat.PAPER_PRESET)
    # the M-point analysis of the module docstring is exact for this lattice (measured
    # 5e-7; the tolerance is the bisection's)
    assert report.dt_critical == pytest.approx(exact, rel=2e-3)
    assert dt_safe < 0.85 * exact
    # an isolated pair would have allowed three times more
    assert report.limiting.dt_contact > 2.5 * exact
    # normal springs and dashpots alone: the factor 3 by itself
    mdiag, K, C = _matrices(n_disc, R_SMALL, m, pairs, (KN, KN * 1e-12, ETA_N, ETA_N * 1e-12))
    exact_normal = _network_critical_step(mdiag, K, C, 0.05e-6, 0.6e-6)
    m_eff = m / 2
    kappa = mat.NETWORK_FACTOR_NORMAL
    w2, p = kappa * KN / m_eff, kappa * ETA_N / m_eff
    assert (math.sqrt(p * p + 4 * w2) - p) / w2 == pytest.approx(exact_normal, rel=2e-3)


def test_paper_constants_step_is_dashpot_limited_small_small_normal():
    dt_safe, report = mat.stable_time_step(mat.PAPER_PRESET)
    lim = report.limiting
    assert lim.direction == "normal" and lim.limited_by == "dashpot"
    assert "disc_disc" in lim.contact and "0.0025-0.0025" in lim.contact
    assert lim.zeta == pytest.approx(2.56, abs=0.01)           # "about 2.5 times overdamped"
    assert lim.dt_contact == pytest.approx(6.47e-7, rel=0.01)
    assert 0.1e-6 < dt_safe <= 0.2e-6
    assert dt_safe == pytest.approx(mat.STEP_SAFETY_FACTOR * report.dt_critical)
    # every contact type and both directions are reported
    contacts = {(s.contact.split()[0], s.direction) for s in report.limits}
    assert contacts == {(c, d) for c in ("disc_disc", "disc_box", "disc_plate") for d in ("normal", "tangential")}
    assert len(report.limits) == 2 * (3 + 2 + 2)


def test_without_dashpots_the_spring_limits_and_cundall_is_recovered():
    law = paper_law()
    law.disc_disc.eta_n = law.disc_disc.eta_s = 0.0   # paper_law builds fresh objects
    dt_safe, report = mat.stable_time_step({"disc_disc": law.disc_disc}, [R_SMALL])
    lim = report.limiting
    assert lim.limited_by == "spring"
    # Cundall's step of a pair is 2 sqrt(m_eff / k): normal 2 sqrt(m_eff / k_n), tangential
    # 2 sqrt(m_eff / (3 k_s)) = sqrt(10) times longer with k_s = k_n / 30, so the normal limits
    m_eff = mat.disc_mass(R_SMALL) / 2
    assert KS == pytest.approx(KN / 30) and lim.direction == "normal"
    assert lim.dt_contact == pytest.approx(mat.cundall_dt(m_eff, KN), rel=1e-12)


def test_engine_objects_are_accepted():
    discs = Discs.from_radii(np.zeros((3, 2)), [R_SMALL, R_LARGE, R_SMALL])
    dt_a, _ = mat.stable_time_step(paper_law(), discs=discs)
    dt_b, _ = mat.stable_time_step(mat.PAPER_PRESET)
    assert dt_a == pytest.approx(dt_b, rel=1e-12)
    law = mat.PAPER_PRESET.contact_law()
    assert law.disc_disc.kn == KN and law.limit_damping


# ---- a tiny two-disc simulation, plain NumPy ----
def _squeeze_two_discs(dt, t_end=2e-3):
    """Two 0.5 cm discs pressed together by +-F along x; unilateral spring-dashpot contact.

    Returns (final overlap, final relative speed, max kinetic energy) -- SI per metre.
    """
    r = R_SMALL
    m = mat.disc_mass(r)
    force = mat.PAPER_SURCHARGE * 2 * r                # surcharge on one rod: 245 N/m
    x = np.array([-r, r])                               # touching, at rest
    v = np.zeros(2)
    ke_max = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(int(round(t_end / dt))):
            delta = 2 * r - (x[1] - x[0])
            fn = 0.0
            if delta > 0:
                fn = max(KN * delta - ETA_N * (v[1] - v[0]), 0.0)   # no tension (limit_damping)
            a = np.array([force - fn, -force + fn]) / m
            v = v + dt * a
            x = x + dt * v
            ke_max = max(ke_max, 0.5 * m * float(v @ v))
            if not np.isfinite(ke_max) or ke_max > 1e6:
                break
    return 2 * r - (x[1] - x[0]), abs(v[1] - v[0]), ke_max


def test_two_disc_simulation_explodes_at_1us_and_converges_at_02us():
    force = mat.PAPER_SURCHARGE * 2 * R_SMALL
    # all the energy the external forces put in while squeezing to the static overlap
    work_scale = force * force / KN
    delta_bad, dv_bad, ke_bad = _squeeze_two_discs(1.0e-6)
    assert not np.isfinite(ke_bad) or (ke_bad > 1e4 * work_scale and dv_bad > 1.0)
    delta_ok, dv_ok, ke_ok = _squeeze_two_discs(0.2e-6)
    assert delta_ok == pytest.approx(force / KN, rel=1e-3)
    assert dv_ok < 1e-6
    assert ke_ok < work_scale
    # the isolated pair's closed-form limit (0.647 us) separates settling from not
    pair_limit = mat.critical_step_1dof(math.sqrt(KN / (mat.disc_mass(R_SMALL) / 2)), 2.557)
    assert 0.62e-6 < pair_limit < 0.68e-6
    assert _squeeze_two_discs(0.62e-6)[1] < 1e-6
    assert _squeeze_two_discs(0.68e-6)[1] > 1e-4
    # and the refusal agrees with the simulation
    with pytest.raises(UnstableTimeStepError):
        mat.check_time_step(1.0e-6)
    mat.check_time_step(0.2e-6)


def test_check_time_step_message_is_one_line_with_the_fix():
    with pytest.raises(UnstableTimeStepError) as err:
        mat.check_time_step(1.0e-6, mat.PAPER_PRESET)
    msg = str(err.value)
    assert "\n" not in msg
    for word in ("normal", "dashpot", "disc_disc", "omit it", "dt <="):
        assert word in msg
    for bad in (0.0, -1e-7, float("nan"), "abc"):
        with pytest.raises(DEMError):
            mat.check_time_step(bad)


def test_preset_names_and_friction_overrides():
    p8 = mat.preset(phi_mu_deg=8.0, phi_uw_deg=12.0)
    assert p8.phi_mu_deg == pytest.approx(8.0)
    assert p8.disc_plate.mu == pytest.approx(math.tan(math.radians(8.0)))
    assert p8.phi_uw_deg == pytest.approx(12.0)
    assert mat.PAPER_PRESET.phi_mu_deg == pytest.approx(16.0)  # the preset itself unchanged
    with pytest.raises(DEMError, match="did you mean 'yamamoto_matsuoka'"):
        mat.preset("yamamoto_matsuka")


def test_the_derived_preset_applies_the_papers_derivations_to_other_rods():
    """For rods other than the paper's: Roark's k_n under q = surcharge x D, the paper's
    k_s / k_n, and dashpots critical for one disc of the largest diameter, as the paper's
    table is for its 0.9 cm disc."""
    paper = mat.derived_preset([0.005, 0.009], surcharge_Pa=mat.PAPER_SURCHARGE)
    small = mat.derived_preset([0.003, 0.005], surcharge_Pa=mat.PAPER_SURCHARGE)
    # the paper's rods: within the range of Table 1 the Roark test above accepts, dashpots within 7 %
    assert 0.75 * KN < paper.disc_disc.kn < 1.1 * KN
    assert paper.disc_disc.eta_n == pytest.approx(7.9e4, rel=0.07)
    assert paper.disc_disc.ks / paper.disc_disc.kn == pytest.approx(1 / 30, rel=1e-12)
    for pre, d in ((paper, 0.009), (small, 0.005)):
        m = math.pi * 2700.0 * d * d / 4          # one disc of the largest diameter, per metre
        for law in (pre.disc_disc, pre.disc_box, pre.disc_plate):
            assert law.eta_n == pytest.approx(2 * math.sqrt(m * law.kn), rel=1e-12)   # critical
            assert law.eta_s == pytest.approx(2 * math.sqrt(m * law.ks), rel=1e-12)
        assert pre.disc_box.kn < pre.disc_disc.kn      # a cylinder on a plate is softer than on a cylinder
    # k_n depends on q / D only, and q = surcharge x D: the same springs for every size
    assert small.disc_disc.kn == pytest.approx(paper.disc_disc.kn, rel=1e-12)
    assert small.reference_diameter == 0.005 and small.diameters == (0.003, 0.005)
    # the paper's dashpots on 0.5 cm rods are 1.8 times critical; the derived ones, critical: the
    # step is no longer limited by an overdamped dashpot (3 / 5 mm rods: 1.9 times longer)
    dt_paper, _ = mat.stable_time_step(mat.PAPER_PRESET, [0.0015, 0.0025])
    dt_small, _ = mat.stable_time_step(small, [0.0015, 0.0025])
    assert dt_small > 1.5 * dt_paper
    with pytest.raises(DEMError, match="representative line load from the surcharge"):
        mat.derived_preset([0.005], surcharge_Pa=0.0)
