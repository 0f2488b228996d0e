"""Every compiled kernel of the DEM engine: neighbour lists, contact forces, integration, energy.

Kernels take plain contiguous arrays and scalars; :mod:`dem.engine` validates, allocates
and documents. Internal particle order is the cell order of the last list rebuild.

Array layouts (internal, N discs, P candidate pairs, W disc-feature candidates)
-----------------------------------------------------------------------------
* ``PS (N, 8)``: x, y, vx, vy, omega, r, theta, 1/m   (1/m = 0 for fixed discs)
* ``FA (N, 8)``: wall force x, y, torque of the step, written by the wall pass into the rows
  of the discs that have wall candidates (``wd``) and read by the disc pass from those rows
  only; the other rows stay 0 (the engine clears FA at each list build). The other five
  columns pad a row to one 64-byte cache line: with rows of 4 columns a step took 3-10%
  longer
* ``invI (N,)``: 1 / moment of inertia (0 for fixed discs)
* pair list, CSR by row i, only j > i: ``nstart (N+1)``, ``nj (P)`` int32, and by column
  (:func:`pair_index`): the row of each pair ``ni (P)`` int32, ``cstart (N+1)``, ``cp (P)``;
  history ``HT (5, P)``, one row per quantity (the engine's ``H`` is its transpose, a view):
  tangential displacement s (m, along t = perp(n)), reference overlap delta0 (m), then the
  energy terms of the last step still pending (PENDING, below): its normal and tangential
  dashpot forces and tangential spring force (N/m). Rows, not columns: the vectorized pair
  pass loads and stores four consecutive pairs of each row at once (with (P, 5) it took
  16% longer: 28.4 against 24.5 ns per disc-step at N = 2,500, one process)
* per-pair forces ``F (4, P + 1)`` (PAIR PASS, below; the last column, the zero pair, stays 0)
* wall candidates, CSR by disc: ``ws (N+1)``, ``WI (W, 12)`` int64 = kind (1 edge,
  2 corner), body, feature, four adjacent-feature slots of the same disc (-1 if none), then
  the feature's vertex indices i0, i1, i2 and has_prev, has_next (:func:`feature_vertices`,
  fixed at the list build: vertices move, their indices do not);
  ``WH (W, 12)`` = s, delta0, force-active in the previous step (0/1), then this step's
  scratch of discs with more than one candidate: touching now (0/1), delta, nx, ny, cx, cy
  (stale for the others), then the pending energy terms as in H
* bodies (nb): ``BP (nb, 3)`` pose x, y, angle; ``BV (nb, 3)`` vx, vy, omega;
  ``BI (nb, 8)`` int64 = motion (0 fixed, 1 prescribed, 2 free), contact type, closed,
  vertex start, vertex count, dof x, dof y, dof rot; ``BM (nb, 7)`` = 1/m, 1/I, m, applied
  fx, fy, torque, gravity flag; ``VL (V, 2)`` body-frame vertices, ``VW (V, NVW = 5)`` world
  vertices x, y and the frame of the edge that starts at each: unit direction ux, uy and
  length (zeros where no edge starts; :func:`update_world_vertices`), ``VR`` the world
  vertices at the last rebuild (same layout)
* body force buffers ``BF (T, nb [+ pad], 3)``: contact force x, y, torque about the body
  origin, per thread
* law ``LAW (3, 5)`` = kn, ks, eta_n, eta_s, mu per contact type; ``FLG (4,)`` int64 =
  friction on elastic normal force, dashpot off while sliding, limit damping, wall arm
  r - delta/2
* accumulators ``ACC (T, >= 8)`` (rows padded to 128 bytes): 0 external work, 1 viscous dissipation, 2 per-contact slip
  dissipation estimate, 3 disc-disc contacts (last step), 4 disc-wall contacts (last step),
  5 max displacement^2 since rebuild, 6 max speed^2 (last step), 7 energy delivered to the
  tangential springs + sliders (step-mean velocities)

Energy of the dashpots and tangential springs (PENDING)
-------------------------------------------------------
Symplectic Euler changes a disc's kinetic energy by exactly ``dt F . (v + v')/2``, with v
and v' its velocity before and after the step, so the dashpot and tangential-spring
work is booked with the same step-mean velocity. Per contact, that is half of the
force's power at the relative velocity of the step's start and half at the relative
velocity of the next step's start. The kernels book the first half at once and keep the
forces in HT[2:5] / WH[:, 9:12] to book the second half at the next step, with that step's
contact normal and lever arms: exact up to the rotation of the contact in one step.
:func:`close_pending` books what is left when a run returns. Per-disc sums of the
dashpot and spring forces (five more accumulator columns, the scheme until Dec 2026)
were exact but cost 15-20% of a step; on the settle-and-push run of
``tests/test_dem_energy.py`` the two schemes' viscous totals differ by 1e-5 of
themselves and the balance errors are 6.85e-4 (sums) and 7.02e-4 (pending) of the energy
that entered.

A step in two passes (PAIR PASS, DISC PASS)
-------------------------------------------
The PAIR PASS (:func:`_pairs`) runs over the pair list as one flat loop, with no branch
in its body: it writes each pair's force on i (F[0], F[1]), its torque on i (F[2]) and on
j (F[3]) and updates the pair's history. LLVM vectorizes it (AVX2: four pairs at a time,
the discs loaded lane by lane). The DISC PASS (:func:`_discs`) then sums, per disc, its
wall forces, its row of F and minus its column of F, and integrates it. Each sum has a
fixed order, so one and several threads give the same numbers to the last bit: threads
own ranges of discs, and each does the pair pass of its discs' rows before a barrier and
the disc pass of its discs after it.

Until Dec 2026 a scalar loop did both in one pass: per row, forces on i accumulated in
registers and forces on j were added into FA[j], and disc i was integrated right after
its row (later chunks' forces went to per-thread ghost buffers). On the AMD EPYC (Zen 3)
machine the two passes are faster although they store and reload every pair force: the
old loop spent about a third of its instructions moving values between registers and
the stack (~19 live values in 16 registers), and the flat loop has no per-row exit.
"""

from __future__ import annotations

import os

import numba
import numpy as np
from numba import njit, prange

from dem import _sync, config

if "NUMBA_THREADING_LAYER" not in os.environ:
    # OpenMP is steady on this kind of short fork/join loop; TBB degraded in our measurements.
    numba.config.THREADING_LAYER = "omp"
# read by libgomp when numba first starts its threads (after this import)
os.environ.setdefault("GOMP_SPINCOUNT", str(config.OMP_SPIN_COUNT))

NACC = 8
#: columns of the disc force accumulator FA; 3 used
NFA = 8
#: columns of the body force buffers BF
NBF = 3
#: columns of the pair history H (s, delta0, three pending energy terms)
NH = 5
#: columns of the disc-wall candidate array WI and of the history/scratch array WH
NWI = 12
NWH = 12
#: columns of the world vertices VW: x, y, then the frame of the edge starting there (ux, uy, length)
NVW = 5
#: LLVM fast-math flags of the pair kernel: fused multiply-add ("contract", ~1.25x; results
#: change at round-off, ~1e-16 relative per operation) and signed-zero freedom ("nsz").
#: Never "nnan"/"ninf": blow-up detection relies on NaN comparing false.
FASTMATH = {"nsz", "contract"}
#: flags of the pair pass: also "reassoc", which lets LLVM split its energy and contact-count
#: sums into four partial sums, one per vector lane (the loop is not vectorized without it).
#: The order of those sums is fixed by the code: runs stay deterministic.
FASTMATH_PAIRS = FASTMATH | {"reassoc"}
#: rows of the per-pair force buffer F (PAIR PASS): force on i along x and y, torque on
#: i, torque on j; F has one column more than there are pairs, the zero pair
NF = 4
#: the disc pass reads rows masked from this many discs per thread, and ROW_SLOTS pairs of
#: each row so (:func:`_discs`); here, not in :mod:`dem.config`: numba's cache would keep
#: an old value
MASKED_ROWS_FROM = 15_000
ROW_SLOTS = 4


def _borrowed():
    """numba options of the kernels a step calls: no reference counts on their arrays.

    By default a call of a compiled kernel increments and decrements the count of each of
    its array arguments, one atomic operation each: 32 for the pair pass, whose empty call
    took 159 ns against 15 without them (wall pass 328 against 156 ns; Zen 5 machine),
    ~0.4 µs of a 600-disc step of 11 µs. The callers hold the arrays for the whole call,
    and a kernel that allocated would not compile without the runtime (numba's private
    ``_nrt`` option, used by numba itself). Where a numba version lacks the option, the
    kernels keep their counts: the same results, a little slower.
    """
    try:
        from numba.core import cpu

        return {"_nrt": False} if hasattr(cpu.CPUTargetOptions, "_nrt") else {}
    except ImportError:  # pragma: no cover - other numba versions
        return {}


BORROWED = _borrowed()


# --------------------------------------------------------------------------------------
# Contact law (one contact, scalars)
# --------------------------------------------------------------------------------------
@njit(cache=True, inline="always", fastmath=FASTMATH)
def contact_law(delta_el, vn, vt, s_old, kn, ks, eta_n, eta_s, mu, fric_elastic, dash_off, limit, dt):
    """Normal and tangential force of one touching contact (LAMMPS hooke + linear_history).

    Returns (Fn, Fn_dashpot, Ft, Ft_dashpot, s_new, friction_dissipation); forces act on
    the first body along n and t.
    """
    fne = kn * delta_el
    fnt = fne - eta_n * vn
    if limit != 0 and fnt < 0.0:
        fnt = 0.0
    fdn = fnt - fne
    if fric_elastic != 0:
        fcrit = fne
    else:
        fcrit = abs(fnt)
    fsc = mu * fcrit
    s = s_old + vt * dt
    fdt = -eta_s * vt
    fsp = -ks * s
    ft = fsp + fdt
    dfric = 0.0
    if dash_off != 0:
        # Cundall's slider: the spring alone decides sliding and then sits at the limit;
        # the dashpot is off while sliding and clipped so that |Ft| <= mu Fn when stuck
        if abs(fsp) > fsc:
            s_new = fsc / ks if s > 0.0 else -fsc / ks
            dfric = ks * (s_new * vt * dt - 0.5 * (s_new * s_new - s_old * s_old))
            s = s_new
            ft = -ks * s
            fdt = 0.0
        elif abs(ft) > fsc:
            ft = fsc if ft > 0.0 else -fsc
            fdt = ft - fsp
    elif abs(ft) > fsc:
        # LAMMPS: scale spring + dashpot to the limit, reset the spring to match
        fc = fsc if ft > 0.0 else -fsc
        if ks > 0.0 and s != 0.0:
            s_new = -(fc - fdt) / ks
            ft = fc
        else:
            s_new = 0.0
            ft = fc if ks <= 0.0 else 0.0
            fdt = ft
        # what the spring + slider received this step minus what the spring stores
        dfric = ks * (s_new * vt * dt - 0.5 * (s_new * s_new - s_old * s_old))
        s = s_new
    return fnt, fdn, ft, fdt, s, dfric


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _pair_lag_velocities(dx, dy, vrx, vry, r, w, rj, wj):
    """Normal relative velocity and tangential relative velocity at the torque arms of a
    disc pair (centre offset dx, dy = x_i - x_j), the velocities the energy terms of a
    contact's previous forces are taken with (module docstring, PENDING)."""
    d = np.sqrt(_dist2(dx, dy))
    delta = r + rj - d
    if d > 0.0:
        inv = 1.0 / d
        nx = dx * inv
        ny = dy * inv
    else:
        nx = 0.0
        ny = 1.0
    vn = vrx * nx + vry * ny
    vta = -vrx * ny + vry * nx - ((r - 0.5 * delta) * w + (rj - 0.5 * delta) * wj)
    return vn, vta


@njit(cache=True, inline="always", fastmath=FASTMATH)
def _book_pending(pv, pt, h0, h1, h2, dx, dy, vrx, vry, r, w, rj, wj):
    """Add a pair's pending energy terms (h0, h1, h2 = HT[2:5, p]) to the power sums (pv, pt);
    the caller clears them (:func:`close_pending`; the pair pass books them in its own
    branch-free arithmetic). Scalars only: an array argument of an inlined function leaves
    reference-count calls in the loop."""
    vn, vta = _pair_lag_velocities(dx, dy, vrx, vry, r, w, rj, wj)
    return pv + (h0 * vn + h1 * vta), pt + h2 * vta


@njit(cache=True, inline="always")
def _wall_velocities(vx, vy, w, arm, nx, ny, cx, cy, bx, by, bvx, bvy, bw):
    """Relative velocities of a disc against a body feature touched at (cx, cy), with
    the tangential force's lever arm ``arm``: returns (vn, vt of the contact point's linear
    motion, vta = vt at the lever arm)."""
    vrx = vx - (bvx - bw * (cy - by))
    vry = vy - (bvy + bw * (cx - bx))
    vn = vrx * nx + vry * ny
    vtl = -vrx * ny + vry * nx
    return vn, vtl, vtl - arm * w


@njit(cache=True, inline="always")
def _book_wall_pending(pv, pt, h9, h10, h11, vx, vy, w, arm, nx, ny, cx, cy, bx, by, bvx, bvy, bw):
    """Like :func:`_book_pending` for a disc-wall candidate (h9, h10, h11 = WH[q, 9:12]), and
    for the same reason scalars only: with WH passed in, the wall loop took 23.4 ns per
    candidate against 21.2 (the settled 563-rod specimen of ``pipeline.bench_model``)."""
    vn, vtl, vta = _wall_velocities(vx, vy, w, arm, nx, ny, cx, cy, bx, by, bvx, bvy, bw)
    return pv + (h9 * vn + h10 * vta), pt + h11 * vta


# --------------------------------------------------------------------------------------
# Wall geometry (scalar helpers: passing arrays to inner functions costs reference counts)
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _proj(px, py, ax, ay, bx, by):
    ex = bx - ax
    ey = by - ay
    l2 = ex * ex + ey * ey
    if l2 <= 0.0:
        return 0.0
    return ((px - ax) * ex + (py - ay) * ey) / l2


@njit(cache=True)
def feature_vertices(kind, f, v0, m, closed):
    """Vertex indices a feature needs: (i0, i1, i2, has_prev, has_next).

    Edge f: i0 = start, i1 = end. Corner f: i0 = previous vertex, i1 = the corner,
    i2 = next vertex; has_prev/has_next say whether those edges exist (open outlines).
    """
    if kind == 1:
        return v0 + f, v0 + (f + 1) % m, v0 + f, 0, 0
    hp = 1 if (closed != 0 or f > 0) else 0
    hn = 1 if (closed != 0 or f < m - 1) else 0
    i0 = v0 + (f - 1) % m if hp else v0 + f
    i2 = v0 + (f + 1) % m if hn else v0 + f
    return i0, v0 + f, i2, hp, hn


@njit(cache=True, inline="always")
def wall_geometry(kind, px, py, r, x0, y0, u0x, u0y, l0, x1, y1, u1x, u1y, hp, hn):
    """Geometry of a disc (centre px, py, radius r) against one body feature.

    Edge (kind 1): from (x0, y0) along the unit direction (u0x, u0y), length l0. Corner
    (kind 2): at (x1, y1), between the edge that ends there (from (x0, y0), frame u0, l0;
    if ``hp``) and the edge that starts there (direction u1; if ``hn``). The frames are
    the columns 2:5 of VW (:func:`update_world_vertices`).

    Returns (touching, delta, nx, ny, cx, cy): the feature owns a contact when the disc
    projects strictly inside the edge, or beyond both edges adjacent to the corner, and
    overlaps it; delta is r minus the distance to the closest point (cx, cy); n points
    from that point to the centre. An edge and its end corners decide ownership with the
    same projection, so exactly one of them owns a contact at the joint.

    Inside an edge the distance is the centre's offset across it: no square root and no
    division, ~35% of the wall loop's time (34 against 22 ns per candidate, 2,500 discs).
    """
    if kind == 1:
        rx = px - x0
        ry = py - y0
        t = rx * u0x + ry * u0y
        if t > 0.0 and t < l0:
            off = ry * u0x - rx * u0y
            d = abs(off)
            sg = 1.0 if off >= 0.0 else -1.0
            delta = r - d
            return delta > 0.0 and d > 0.0, delta, -u0y * sg, u0x * sg, x0 + t * u0x, y0 + t * u0y
        tc = min(max(t, 0.0), l0)
        cx = x0 + tc * u0x
        cy = y0 + tc * u0y
        inside = False
    else:
        cx = x1
        cy = y1
        inside = True
        if hp != 0 and not (l0 > 0.0 and (px - x0) * u0x + (py - y0) * u0y >= l0):
            inside = False
        if hn != 0 and (px - x1) * u1x + (py - y1) * u1y > 0.0:
            inside = False
    dx = px - cx
    dy = py - cy
    d = np.sqrt(dx * dx + dy * dy)
    delta = r - d
    if d > 0.0:
        nx = dx / d
        ny = dy / d
    else:
        nx = 0.0
        ny = 1.0
    touching = inside and delta > 0.0 and d > 0.0
    return touching, delta, nx, ny, cx, cy


@njit(cache=True, inline="always")
def candidate_geometry(WI, VW, q, px, py, r):
    """:func:`wall_geometry` of disc-wall candidate q (vertex indices and ownership flags
    from WI, vertices and edge frames from VW) for a disc at (px, py) of radius r."""
    i0 = WI[q, 7]
    i1 = WI[q, 8]
    return wall_geometry(WI[q, 0], px, py, r, VW[i0, 0], VW[i0, 1], VW[i0, 2], VW[i0, 3], VW[i0, 4], VW[i1, 0],
                         VW[i1, 1], VW[i1, 2], VW[i1, 3], WI[q, 10], WI[q, 11])


# --------------------------------------------------------------------------------------
# Rows: wall contacts of disc i, its pairs (i, j > i), optionally its integration
# --------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _default_friction(FLG):
    """The law's contact options are LAMMPS's (friction capped by the total normal force,
    dashpot on while sliding, limit damping): the loops have a copy compiled with these
    options as constants."""
    return FLG[0] == 0 and FLG[1] == 0 and FLG[2] != 0


@njit(cache=True, error_model="numpy", **BORROWED)
def _walls(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC):
    """Disc-wall contact forces of discs lo:hi, written into FA (the rows of the discs in
    ``wd``) and added to the body buffers BF[tid].

    ``wd``: the discs that have wall candidates, ascending (most discs have none).

    A loop of its own: inside the scalar pair loop of 2026 the extra stores and branches cost
    that kernel half of its speed. Compiled for the default law (constant options, as in
    :func:`_pairs`) and for any other.
    """
    if _default_friction(FLG) and FLG[3] == 0:
        _walls_impl(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, ACC, 0, 0, 1, 0)
    else:
        _walls_impl(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, ACC, FLG[0], FLG[1], FLG[2],
                    FLG[3])


@njit(inline="always", error_model="numpy")
def _walls_impl(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, ACC, fric_el, dash_off, limit,
                arm_c):
    """The body of :func:`_walls`."""
    dfr = 0.0
    pv = 0.0
    pt = 0.0
    nwall = 0
    for k in range(np.searchsorted(wd, lo), np.searchsorted(wd, hi)):
        i = wd[k]
        q0 = ws[i]
        q1 = ws[i + 1]
        px = PS[i, 0]
        py = PS[i, 1]
        vx = PS[i, 2]
        vy = PS[i, 3]
        w = PS[i, 4]
        r = PS[i, 5]
        fxi = 0.0
        fyi = 0.0
        ti = 0.0
        # most discs near a wall have one candidate, and nothing to hand over: its geometry
        # is computed in pass 3 without the round trip through WH (14.1 against 11.8 ns per
        # candidate, 600 discs)
        single = q1 - q0 == 1
        # pass 1: which features own a contact now; the geometry is kept for pass 3
        for q in range(q0, q0 if single else q1):
            touching, delta, nx, ny, cx, cy = candidate_geometry(WI, VW, q, px, py, r)
            WH[q, 3] = 1.0 if touching else 0.0
            WH[q, 4] = delta
            WH[q, 5] = nx
            WH[q, 6] = ny
            WH[q, 7] = cx
            WH[q, 8] = cy
        # pass 2: a contact that just passed onto an adjacent feature (edge <-> corner)
        # keeps its tangential spring and reference overlap: crossing a joint is smooth
        for q in range(q0, q0 if single else q1):
            if WH[q, 3] == 1.0 and WH[q, 2] == 0.0:
                for k in range(3, 7):
                    a = WI[q, k]
                    if a >= 0 and WH[a, 2] == 1.0 and WH[a, 3] == 0.0:
                        WH[q, 0] = WH[a, 0]
                        WH[q, 1] = max(WH[q, 1], WH[a, 1])
                        WH[a, 0] = 0.0
                        WH[a, 1] = 0.0
                        WH[a, 2] = 0.0
                        break
        # pass 3: forces
        for q in range(q0, q1):
            b = WI[q, 1]
            ct = BI[b, 1]
            if single:
                touching, delta, nx, ny, cx, cy = candidate_geometry(WI, VW, q, px, py, r)
            else:
                touching = WH[q, 3] == 1.0
                delta = WH[q, 4]
                nx = WH[q, 5]
                ny = WH[q, 6]
                cx = WH[q, 7]
                cy = WH[q, 8]
            s = WH[q, 0]
            d0 = WH[q, 1]
            bx = BP[b, 0]
            by = BP[b, 1]
            arm = r - 0.5 * delta if arm_c != 0 else r
            if not touching or delta <= d0:
                if s != 0.0:
                    dfr += 0.5 * LAW[ct, 1] * s * s
                    WH[q, 0] = 0.0
                dpos = delta if delta > 0.0 else 0.0
                if dpos < d0:
                    WH[q, 1] = dpos
                WH[q, 2] = 0.0
                h9 = WH[q, 9]
                h10 = WH[q, 10]
                h11 = WH[q, 11]
                if h9 != 0.0 or h10 != 0.0 or h11 != 0.0:
                    pv, pt = _book_wall_pending(pv, pt, h9, h10, h11, vx, vy, w, arm, nx, ny, cx, cy, bx, by,
                                                BV[b, 0], BV[b, 1], BV[b, 2])
                    WH[q, 9] = 0.0
                    WH[q, 10] = 0.0
                    WH[q, 11] = 0.0
                continue
            WH[q, 2] = 1.0
            vn, vtl, vta = _wall_velocities(vx, vy, w, arm, nx, ny, cx, cy, bx, by, BV[b, 0], BV[b, 1], BV[b, 2])
            vt = vtl - r * w
            fn, fdn, ft, fdt, s_new, dfric = contact_law(delta - d0, vn, vt, s, LAW[ct, 0], LAW[ct, 1], LAW[ct, 2],
                                                         LAW[ct, 3], LAW[ct, 4], fric_el, dash_off, limit, dt)
            WH[q, 0] = s_new
            # energy (PENDING in the module docstring): this step's dashpot and tangential-spring
            # forces at the velocities of the step's start, and the previous step's forces at
            # the same velocities
            fsp = ft - fdt
            pv += (fdn + WH[q, 9]) * vn + (fdt + WH[q, 10]) * vta
            pt += (fsp + WH[q, 11]) * vta
            WH[q, 9] = fdn
            WH[q, 10] = fdt
            WH[q, 11] = fsp
            fx = fn * nx - ft * ny
            fy = fn * ny + ft * nx
            fxi += fx
            fyi += fy
            ti -= arm * ft
            rx = cx - bx
            ry = cy - by
            BF[tid, b, 0] -= fx
            BF[tid, b, 1] -= fy
            BF[tid, b, 2] -= rx * fy - ry * fx
            dfr += dfric
            nwall += 1
        FA[i, 0] = fxi
        FA[i, 1] = fyi
        FA[i, 2] = ti
    ACC[tid, 1] -= 0.5 * dt * pv
    ACC[tid, 7] -= 0.5 * dt * pt
    ACC[tid, 2] += dfr
    ACC[tid, 4] += nwall


@njit("float64(float64, float64)", cache=True)
def _dist2(dx, dy):
    """dx^2 + dy^2 without fused multiply-add, even inside a fast-math kernel.

    Compiled eagerly with its own (default) flags: a lazily compiled helper would take
    the fast-math flags of the kernel that first calls it.

    Overlaps must round exactly as in :func:`contact_list` and in plain NumPy: a
    reference overlap delta0 taken from them must cancel the overlap to the last bit,
    or a "force-free" contact pushes.
    """
    return dx * dx + dy * dy


@njit("float64(float64, float64, float64)", cache=True)
def _overlap(r, rj, d):
    """(r + rj) - d, rounded as written, even inside the pair pass.

    Compiled eagerly with its own (default) flags, like :func:`_dist2`: with the pair
    pass's "reassoc" LLVM may compute r + (rj - d), which differs in the last bit, and a
    reference overlap delta0 taken from an overlap rounded as written then no longer
    cancels it (a "force-free" contact pushed at 1e-14 m/s in
    ``tests/test_settle_shear.py::test_reference_overlaps_exert_no_force``).
    """
    return (r + rj) - d


_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U3 = np.uint64(3)
_U4 = np.uint64(4)
_U5 = np.uint64(5)
_U6 = np.uint64(6)
_U7 = np.uint64(7)
_U8 = np.uint64(8)
_UFA = np.uint64(NFA)


def _njit_noalias(**options):
    """``njit`` that also marks the kernel's array arguments as not overlapping (LLVM noalias).

    The pair loop reads discs through the index arrays ``ni``, ``nj``; without this mark
    LLVM cannot rule out that a store into H or F changes a disc it reads later, and it
    leaves the loop scalar. Numba has the flag (``Flags.noalias``) but no decorator option
    for it; this adds the option. Where a numba version lacks either, the kernel is
    compiled without the mark: the same results, unvectorized and slower. Only for
    kernels whose array arguments never overlap in memory (the rows of HT and of F are
    slices of one array each, but distinct bytes, which is all the mark promises).
    """
    try:
        from numba.core import cpu, options as nb_options

        if not hasattr(cpu.CPUTargetOptions, "noalias"):
            cpu.CPUTargetOptions.noalias = nb_options.TargetOptions.Mapping("noalias")
        return njit(noalias=True, **options)
    except (ImportError, AttributeError):  # pragma: no cover - other numba versions
        return njit(**options)


@_njit_noalias(cache=True, error_model="numpy", fastmath=FASTMATH_PAIRS, **BORROWED)
def _pairs(p0, p1, tid, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, FLG, ACC):
    """Forces of the disc pairs p0:p1 into F (PAIR PASS in the module docstring).

    Compiled twice (:func:`_pairs_impl` inlined with constant or run-time law options, as
    in :func:`_walls`); both copies are vectorized, four pairs at a time.
    """
    if _default_friction(FLG):
        _pairs_impl(p0, p1, tid, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, ACC, 0, 0, 1)
    else:
        _pairs_impl(p0, p1, tid, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, ACC, FLG[0], FLG[1],
                    FLG[2])


@njit(inline="always", error_model="numpy", fastmath=FASTMATH_PAIRS)
def _pairs_impl(p0, p1, tid, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, ACC, fric_el, dash_off,
                limit):
    """The body of :func:`_pairs`.

    Branch-free, so that LLVM vectorizes it: a pair that is apart or inside its reference
    overlap runs the same arithmetic with ``act = 0``, which zeroes its overlap, its
    velocities in the law and its old spring, so every force it returns is exactly 0; it
    then books what an opening contact books (its lost spring energy and its pending
    energy terms) and clears its history. Indices are unsigned: a signed index carries a
    negative-index fix-up that hides the address pattern from the vectorizer.
    """
    kn = LAW[0, 0]
    ks = LAW[0, 1]
    eta_n = LAW[0, 2]
    eta_s = LAW[0, 3]
    mu = LAW[0, 4]
    hks = 0.5 * ks
    dfr = 0.0
    pv = 0.0
    pt = 0.0
    ncont = 0
    for p in range(p0, p1):
        pu = np.uint64(p)
        i8 = np.uint64(ni[pu]) * _U8
        j8 = np.uint64(nj[pu]) * _U8
        dx = PSf[i8] - PSf[j8]
        dy = PSf[i8 + _U1] - PSf[j8 + _U1]
        r = PSf[i8 + _U5]
        rj = PSf[j8 + _U5]
        rsq = _dist2(dx, dy)
        d = np.sqrt(rsq)
        delta = _overlap(r, rj, d)
        # the reference overlap: gone once apart, following the overlap down while inside it
        d0 = max(0.0, min(Hd[pu], delta))
        Hd[pu] = d0
        on = delta > d0
        act = 1.0 if on else 0.0
        # coincident centres (d = 0) push along +y. 1/d as d * (1/d^2): the division runs
        # beside the square root instead of after it (in the scalar loop of 23 Dec 2026 6-9%
        # faster at N = 2,500 on the AMD EPYC machine, no different on the Intel one)
        inv = d * (1.0 / max(rsq, 1e-300))
        nx = dx * inv
        ny = dy * inv + (1.0 if d == 0.0 else 0.0)
        vrx = PSf[i8 + _U2] - PSf[j8 + _U2]
        vry = PSf[i8 + _U3] - PSf[j8 + _U3]
        w = PSf[i8 + _U4]
        wj = PSf[j8 + _U4]
        vn = vrx * nx + vry * ny
        vtl = -vrx * ny + vry * nx
        vt = vtl - (r * w + rj * wj)
        s_old = Hs[pu]
        fn, fdn, ft, fdt, s_new, dfric = contact_law((delta - d0) * act, vn * act, vt * act, s_old * act, kn, ks,
                                                     eta_n, eta_s, mu, fric_el, dash_off, limit, dt)
        Hs[pu] = s_new
        # slip, and the spring energy a contact loses when it opens
        dfr += dfric + hks * s_old * s_old * (1.0 - act)
        ncont += on
        armi = r - 0.5 * delta
        armj = rj - 0.5 * delta
        # energy (PENDING in the module docstring): this step's dashpot and tangential-spring
        # forces at the velocities of the step's start, and the previous step's forces at
        # the same velocities
        vta = vtl - (armi * w + armj * wj)
        fsp = ft - fdt
        pv += (fdn + H0[pu]) * vn + (fdt + H1[pu]) * vta
        pt += (fsp + H2[pu]) * vta
        H0[pu] = fdn
        H1[pu] = fdt
        H2[pu] = fsp
        F0[pu] = fn * nx - ft * ny
        F1[pu] = fn * ny + ft * nx
        F2[pu] = -armi * ft
        F3[pu] = -armj * ft
    ACC[tid, 1] -= 0.5 * dt * pv
    ACC[tid, 7] -= 0.5 * dt * pt
    ACC[tid, 2] += dfr
    ACC[tid, 3] += ncont


@njit(cache=True, inline="always", error_model="numpy", fastmath=FASTMATH)
def _disc_force(i, fx, fy, t, nstart, cstart, cp, F0, F1, F2, F3, masked):
    """Force x, y and torque on disc i (np.uint64): its wall forces (fx, fy, t), plus its row
    of F, minus its column (DISC PASS in the module docstring), in that order. Inlined:
    called, the disc pass took 27.1 ns per disc against 10.4 (N = 2,500, one process).

    ``masked`` (a compile-time constant): the row is read as four pairs, those past its end
    replaced by the zero pair at index P (the last column of F), then any beyond four in a
    loop; the same sums to the bit (adding +0.0 changes nothing). See :func:`_discs`.
    """
    a = np.uint64(nstart[i])
    e = np.uint64(nstart[i + _U1])
    if masked:
        z = np.uint64(F0.shape[0] - 1)
        for k in range(ROW_SLOTS):
            pk = a + np.uint64(k)
            p = pk if pk < e else z
            fx += F0[p]
            fy += F1[p]
            t += F2[p]
        a = a + np.uint64(ROW_SLOTS)
    for pp in range(a, e):
        p = np.uint64(pp)
        fx += F0[p]
        fy += F1[p]
        t += F2[p]
    for q in range(cstart[i], cstart[i + _U1]):
        p = np.uint64(cp[np.uint64(q)])
        fx -= F0[p]
        fy -= F1[p]
        t += F3[p]
    return fx, fy, t


@njit(cache=True, error_model="numpy", fastmath=FASTMATH, **BORROWED)
def _discs(lo, hi, tid, dt, gx, gy, PSf, FAf, invI, XRf, nstart, cstart, cp, F0, F1, F2, F3, wd, ACC):
    """Symplectic Euler of discs lo:hi (DISC PASS in the module docstring).

    A disc's force is its wall forces (FA, read for the discs in ``wd`` only: the others
    have none, and their rows of FA are neither read nor cleared, 0.4 ns per disc less), the
    pair forces of its row of the pair list (pairs p with ni[p] = i) and minus those of its
    column (pairs with nj[p] = i, listed in ``cp[cstart[i]:cstart[i + 1]]``), always summed
    in that order.

    PS, FA and XR come flat and F as its four rows (:func:`_disc_views`), and every index is
    unsigned, as in the pair pass: with 2-D arrays and signed indices each access carried a
    negative-index fix-up and a multiply by the row length, and the pass took 6.6 against
    4.8 ns per disc at 600 discs and 14.3 against 11.7 at 40,000 (Zen 5 machine, the pass
    alone), the same numbers to the bit.

    From MASKED_ROWS_FROM discs in lo:hi the rows are read masked (:func:`_disc_force`):
    once the pass's data outgrow the L2 cache, the mispredicted exit of each short row
    loop (2-3 pairs) throws away the loads in flight. On 40,000 discs a pass with every row
    and column of length 2 took 4.2 ns per disc against 11.7 for the real ones; with the
    rows masked, 8.9 (columns masked too: 9.3; rows of 3 or 5 slots: 9.7, 9.4), but 5.6
    against 4.4 on 600 discs and 6.2 against 5.3 on 10,000, 5.9 against 9.6 on 20,000.
    """
    if hi - lo >= MASKED_ROWS_FROM:
        _discs_impl(lo, hi, tid, dt, gx, gy, PSf, FAf, invI, XRf, nstart, cstart, cp, F0, F1, F2, F3, wd, ACC, True)
    else:
        _discs_impl(lo, hi, tid, dt, gx, gy, PSf, FAf, invI, XRf, nstart, cstart, cp, F0, F1, F2, F3, wd, ACC,
                    False)


@njit(inline="always", error_model="numpy", fastmath=FASTMATH)
def _discs_impl(lo, hi, tid, dt, gx, gy, PSf, FAf, invI, XRf, nstart, cstart, cp, F0, F1, F2, F3, wd, ACC,
                masked):
    """The body of :func:`_discs`."""
    md2 = ACC[tid, 5]
    sp2 = ACC[tid, 6]
    kw = np.searchsorted(wd, lo)
    nw = wd.shape[0]
    for ii in range(lo, hi):
        i = np.uint64(ii)
        fx = 0.0
        fy = 0.0
        t = 0.0
        if kw < nw and wd[kw] == ii:
            f = i * _UFA
            fx = FAf[f]
            fy = FAf[f + _U1]
            t = FAf[f + _U2]
            kw += 1
        fx, fy, t = _disc_force(i, fx, fy, t, nstart, cstart, cp, F0, F1, F2, F3, masked)
        k = i * _U8
        im = PSf[k + _U7]
        if im > 0.0:
            vx1 = PSf[k + _U2] + dt * (fx * im + gx)
            vy1 = PSf[k + _U3] + dt * (fy * im + gy)
            w1 = PSf[k + _U4] + dt * t * invI[i]
        else:
            vx1 = 0.0
            vy1 = 0.0
            w1 = 0.0
        PSf[k + _U2] = vx1
        PSf[k + _U3] = vy1
        PSf[k + _U4] = w1
        x = PSf[k] + dt * vx1
        y = PSf[k + _U1] + dt * vy1
        PSf[k] = x
        PSf[k + _U1] = y
        PSf[k + _U6] += dt * w1
        ddx = x - XRf[i * _U2]
        ddy = y - XRf[i * _U2 + _U1]
        dd = ddx * ddx + ddy * ddy
        if dd > md2:
            md2 = dd
        sp = vx1 * vx1 + vy1 * vy1
        if not (sp <= sp2):
            sp2 = sp
    ACC[tid, 5] = md2
    ACC[tid, 6] = sp2


@njit(cache=True)
def pair_index(nstart, nj):
    """The row of every pair (``ni``, int32) and the pair list by column: ``cstart (N+1)``,
    ``cp`` (the pairs of column j, ascending, are ``cp[cstart[j]:cstart[j + 1]]``)."""
    N = nstart.shape[0] - 1
    ni = np.empty(nj.shape[0], np.int32)
    for i in range(N):
        for p in range(nstart[i], nstart[i + 1]):
            ni[p] = i
    cp, cstart = _counting_sort(nj, N)
    return ni, cstart, cp


@njit(cache=True, inline="always")
def _pair_views(PS, HT, F):
    """The 1-D views :func:`_pairs` takes: PS flat, the five rows of HT, the four of F.

    The step loops make them once per call, not per step: with the views made and a wrapper
    of the two force passes called in every step, a step took ~0.3 µs longer (50 discs: 1.93
    against 1.63 µs; 600: 11.42 against 11.13 µs, Zen 5 machine), the same forces to the bit.
    """
    return PS.reshape(PS.size), HT[0], HT[1], HT[2], HT[3], HT[4], F[0], F[1], F[2], F[3]


@njit(cache=True, inline="always")
def _disc_views(FA, XR):
    """FA and XR flat, for :func:`_discs` (with PS flat and the rows of F from
    :func:`_pair_views`); made once per call of the step loops, like those."""
    return FA.reshape(FA.size), XR.reshape(XR.size)


@njit(cache=True, error_model="numpy")
def _disc_pass(lo, hi, tid, dt, gx, gy, PS, FA, invI, XR, nstart, cstart, cp, F, wd, ACC):
    """:func:`_discs` of discs lo:hi from the arrays themselves (the benchmark's pass timing)."""
    FAf, XRf = _disc_views(FA, XR)
    _discs(lo, hi, tid, dt, gx, gy, PS.reshape(PS.size), FAf, invI, XRf, nstart, cstart, cp, F[0], F[1], F[2], F[3],
           wd, ACC)


@njit(cache=True, error_model="numpy")
def _force_passes(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC, nstart, nj, HT, ni,
                  F):
    """Wall forces of discs lo:hi and pair forces of their rows (the work before the barrier),
    for one evaluation (:func:`force_pass`, the benchmark's pass timing); the step loops call
    the two passes themselves, with their views made once (:func:`_pair_views`)."""
    PSf, Hs, Hd, H0, H1, H2, F0, F1, F2, F3 = _pair_views(PS, HT, F)
    _walls(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC)
    _pairs(nstart[lo], nstart[hi], tid, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, FLG, ACC)


@njit(cache=True, **BORROWED)
def update_world_vertices(BP, BI, VL, VW):
    """World vertices of every body from its pose, and the frame of each edge (VW[:, 2:5])."""
    for b in range(BP.shape[0]):
        c = np.cos(BP[b, 2])
        s = np.sin(BP[b, 2])
        v0 = BI[b, 3]
        m = BI[b, 4]
        for k in range(v0, v0 + m):
            VW[k, 0] = BP[b, 0] + c * VL[k, 0] - s * VL[k, 1]
            VW[k, 1] = BP[b, 1] + s * VL[k, 0] + c * VL[k, 1]
        for f in range(m):
            k = v0 + f
            VW[k, 2] = 0.0
            VW[k, 3] = 0.0
            VW[k, 4] = 0.0
            if f < m - 1 or BI[b, 2] != 0:
                e = v0 + (f + 1) % m
                ex = VW[e, 0] - VW[k, 0]
                ey = VW[e, 1] - VW[k, 1]
                L = np.sqrt(ex * ex + ey * ey)
                if L > 0.0:
                    VW[k, 2] = ex / L
                    VW[k, 3] = ey / L
                    VW[k, 4] = L


@njit(cache=True, error_model="numpy", **BORROWED)
def _bodies_step(dt, gx, gy, BP, BV, BI, BM, VL, VW, VR, BF, BFS, ACC):
    """Move prescribed bodies, integrate free ones; returns the max vertex displacement since rebuild."""
    nb = BP.shape[0]
    T = BF.shape[0]
    moved = False
    for b in range(nb):
        fx = 0.0
        fy = 0.0
        tq = 0.0
        for t in range(T):
            fx += BF[t, b, 0]
            fy += BF[t, b, 1]
            tq += BF[t, b, 2]
        BFS[b, 0] += dt * fx
        BFS[b, 1] += dt * fy
        BFS[b, 2] += dt * tq
        BFS[b, 3] += dt
        mode = BI[b, 0]
        if mode == 1:
            vx = BV[b, 0]
            vy = BV[b, 1]
            w = BV[b, 2]
            # the actuator supplies minus the contact force the discs exert on the body
            ACC[0, 0] -= dt * (fx * vx + fy * vy + tq * w)
            BP[b, 0] += dt * vx
            BP[b, 1] += dt * vy
            BP[b, 2] += dt * w
            moved = True
        elif mode == 2:
            im = BM[b, 0]
            iI = BM[b, 1]
            g = BM[b, 6]
            vx0 = BV[b, 0]
            vy0 = BV[b, 1]
            w0 = BV[b, 2]
            vx1 = vx0 + dt * ((fx + BM[b, 3]) * im + g * gx) if BI[b, 5] != 0 else vx0
            vy1 = vy0 + dt * ((fy + BM[b, 4]) * im + g * gy) if BI[b, 6] != 0 else vy0
            w1 = w0 + dt * (tq + BM[b, 5]) * iI if BI[b, 7] != 0 else w0
            mvx = 0.5 * (vx0 + vx1)
            mvy = 0.5 * (vy0 + vy1)
            mw = 0.5 * (w0 + w1)
            ACC[0, 0] += dt * (BM[b, 3] * mvx + BM[b, 4] * mvy + BM[b, 5] * mw)
            BV[b, 0] = vx1
            BV[b, 1] = vy1
            BV[b, 2] = w1
            BP[b, 0] += dt * vx1
            BP[b, 1] += dt * vy1
            BP[b, 2] += dt * w1
            moved = True
    bd = 0.0
    if moved:
        update_world_vertices(BP, BI, VL, VW)
        for k in range(VW.shape[0]):
            dx = VW[k, 0] - VR[k, 0]
            dy = VW[k, 1] - VR[k, 1]
            dd = dx * dx + dy * dy
            if dd > bd:
                bd = dd
    return np.sqrt(bd)


# --------------------------------------------------------------------------------------
# Step loops
# --------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def needs_rebuild(md, bd, skin):
    """Whether the lists must be rebuilt: discs moved up to ``md`` and body vertices up to
    ``bd`` since the last build, and two discs, or a disc and a body, may have closed the
    skin between them."""
    return 2.0 * md >= skin or md + bd >= skin


@njit(error_model="numpy")
def run_serial(nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart, nj, HT, ni, cstart, cp, F, ws, wd, WI, WH,
               BP, BV, BI, BM, VL, VW, VR, BF, BFS, LAW, FLG, ACC):
    """Run up to nsteps steps on one thread.

    Returns (steps_done, status): 0 finished, 1 lists need a rebuild, 2 blow-up.

    Not cached on disk, unlike the kernels it calls: compiled in each process (~0.2 s),
    ``python -m dem.bench --n 2500`` ran 31.8-32.4 M particle-steps/s; loaded from
    numba's cache, the same object code ran 28.1-28.2 M (numba 0.68, Intel machine).
    """
    N = PS.shape[0]
    # a typed zero, not the literal 0: numba compiles a kernel called with a literal as a
    # copy of its own, ~17 s more on a cold cache for the same object code
    zero = np.int64(0)
    PSf, Hs, Hd, H0, H1, H2, F0, F1, F2, F3 = _pair_views(PS, HT, F)
    FAf, XRf = _disc_views(FA, XR)
    p1 = nstart[N]
    for step in range(nsteps):
        BF[:] = 0.0
        for k in range(3, 7):
            ACC[0, k] = 0.0
        _walls(zero, N, zero, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC)
        _pairs(zero, p1, zero, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, FLG, ACC)
        _discs(zero, N, zero, dt, gx, gy, PSf, FAf, invI, XRf, nstart, cstart, cp, F0, F1, F2, F3, wd, ACC)
        bd = _bodies_step(dt, gx, gy, BP, BV, BI, BM, VL, VW, VR, BF, BFS, ACC)
        if not (ACC[0, 6] <= vmax2):
            return step + 1, 2
        md = np.sqrt(ACC[0, 5])
        if needs_rebuild(md, bd, skin):
            return step + 1, 1
    return nsteps, 0


@njit(cache=True, error_model="numpy")
def _thread_steps(t, nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart, nj, HT, ni, cstart, cp, F, ws, wd,
                  WI, WH, BP, BV, BI, BM, VL, VW, VR, BF, BFS, LAW, FLG, ACC, chunks, SYNC, MS, BD):
    """The steps of thread t in :func:`run_parallel`; returns (steps_done, status) like run_serial.

    Per step: wall forces of its discs and pair forces of its rows | barrier | its discs
    (their columns hold pairs of other threads' rows, complete now); thread 0 also moves
    the bodies | barrier | every thread takes the same decision to go on, rebuild or stop
    from the per-thread maxima. MS and BD alternate between two slots by step parity, so
    a thread writing step n+1's values never overwrites what a slower one is still
    reading for step n.
    """
    T = chunks.shape[0] - 1
    lo = chunks[t]
    hi = chunks[t + 1]
    nb = BF.shape[1]
    PSf, Hs, Hd, H0, H1, H2, F0, F1, F2, F3 = _pair_views(PS, HT, F)
    FAf, XRf = _disc_views(FA, XR)
    p0 = nstart[lo]
    p1 = nstart[hi]
    for step in range(nsteps):
        for b in range(nb):
            for k in range(NBF):
                BF[t, b, k] = 0.0
        for k in range(3, 7):
            ACC[t, k] = 0.0
        _walls(lo, hi, t, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC)
        _pairs(p0, p1, t, dt, PSf, ni, nj, Hs, Hd, H0, H1, H2, F0, F1, F2, F3, LAW, FLG, ACC)
        _sync.barrier(SYNC, T)
        _discs(lo, hi, t, dt, gx, gy, PSf, FAf, invI, XRf, nstart, cstart, cp, F0, F1, F2, F3, wd, ACC)
        par = step & 1
        MS[par, t, 0] = ACC[t, 5]
        MS[par, t, 1] = ACC[t, 6]
        if t == 0:
            BD[par] = _bodies_step(dt, gx, gy, BP, BV, BI, BM, VL, VW, VR, BF, BFS, ACC)
        _sync.barrier(SYNC, T)
        md2 = 0.0
        sp2 = 0.0
        for u in range(T):
            md2 = max(md2, MS[par, u, 0])
            if not (MS[par, u, 1] <= sp2):
                sp2 = MS[par, u, 1]
        if not (sp2 <= vmax2):
            return step + 1, 2
        md = np.sqrt(md2)
        if needs_rebuild(md, BD[par], skin):
            return step + 1, 1
    return nsteps, 0


@njit(cache=True, parallel=True, error_model="numpy")
def run_parallel(nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart, nj, HT, ni, cstart, cp, F, ws, wd, WI,
                 WH, BP, BV, BI, BM, VL, VW, VR, BF, BFS, LAW, FLG, ACC, chunks, max_spins):
    """Like :func:`run_serial` on T = len(chunks) - 1 threads, in one parallel region.

    Thread t owns discs chunks[t]:chunks[t+1]: their wall contacts, the pairs of their
    rows and their integration. The threads stay in the region for all the steps and
    meet at two barriers per step (:func:`_thread_steps`). Status 3: the threads did not
    all start within ``max_spins`` spins (nothing was changed; run the steps on one
    thread instead).
    """
    T = chunks.shape[0] - 1
    SYNC = np.zeros(_sync.NSYNC, np.int64)
    MS = np.zeros((2, T, 16))  # 2 used: each thread's slot on its own cache line
    BD = np.zeros(2)
    OUT = np.zeros((T, 2), np.int64)
    for t in prange(T):
        if _sync.rendezvous(SYNC, T, max_spins):
            # np.int64: the loop index is typed int64 in one pass and uint64 in another, and
            # each type compiled its own copy of every kernel below (~40 s on a cold cache)
            done, status = _thread_steps(np.int64(t), nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart,
                                         nj, HT, ni, cstart, cp, F, ws, wd, WI, WH, BP, BV, BI, BM, VL, VW, VR, BF,
                                         BFS, LAW, FLG, ACC, chunks, SYNC, MS, BD)
            OUT[t, 0] = done
            OUT[t, 1] = status
        else:
            OUT[t, 0] = 0
            OUT[t, 1] = 3
    return OUT[0, 0], OUT[0, 1]


@njit(cache=True)
def force_pass(dt, PS, FA, nstart, nj, H, ws, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC):
    """One force evaluation without integration (for tests): fills FA (walls and pairs), BF,
    updates H (P, NH) and WH."""
    N = PS.shape[0]
    HT = np.ascontiguousarray(H.T)
    ni, cstart, cp = pair_index(nstart, nj)
    F = np.zeros((NF, nj.shape[0] + 1))
    _force_passes(0, N, 0, dt, PS, FA, ws, wall_discs(ws), WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC, nstart, nj,
                  HT, ni, F)
    for i in range(N):
        FA[i, 0], FA[i, 1], FA[i, 2] = _disc_force(np.uint64(i), FA[i, 0], FA[i, 1], FA[i, 2], nstart, cstart, cp,
                                                   F[0], F[1], F[2], F[3], False)
    H[:] = HT.T


@njit(cache=True, error_model="numpy", fastmath=FASTMATH)
def close_pending(dt, PS, nstart, nj, HT, ws, WI, WH, BP, BV, BI, VW, FLG, ACC):
    """Book the energy terms still pending (PENDING in the module docstring) with the current
    velocities and clear them.

    Exactly what the next step would add first, so runs split into kernel calls book the
    same energy as one call; the lists and the saved state then carry nothing pending.
    """
    pv = 0.0
    pt = 0.0
    arm_c = FLG[3]
    for i in range(PS.shape[0]):
        for p in range(nstart[i], nstart[i + 1]):
            j = nj[p]
            h0 = HT[2, p]
            h1 = HT[3, p]
            h2 = HT[4, p]
            if h0 != 0.0 or h1 != 0.0 or h2 != 0.0:
                pv, pt = _book_pending(pv, pt, h0, h1, h2, PS[i, 0] - PS[j, 0], PS[i, 1] - PS[j, 1],
                                       PS[i, 2] - PS[j, 2], PS[i, 3] - PS[j, 3], PS[i, 5], PS[i, 4], PS[j, 5], PS[j, 4])
                HT[2, p] = 0.0
                HT[3, p] = 0.0
                HT[4, p] = 0.0
        for q in range(ws[i], ws[i + 1]):
            b = WI[q, 1]
            touching, delta, nx, ny, cx, cy = candidate_geometry(WI, VW, q, PS[i, 0], PS[i, 1], PS[i, 5])
            arm = PS[i, 5] - 0.5 * delta if arm_c != 0 else PS[i, 5]
            h9 = WH[q, 9]
            h10 = WH[q, 10]
            h11 = WH[q, 11]
            if h9 != 0.0 or h10 != 0.0 or h11 != 0.0:
                pv, pt = _book_wall_pending(pv, pt, h9, h10, h11, PS[i, 2], PS[i, 3], PS[i, 4], arm, nx, ny, cx, cy,
                                            BP[b, 0], BP[b, 1], BV[b, 0], BV[b, 1], BV[b, 2])
                WH[q, 9] = 0.0
                WH[q, 10] = 0.0
                WH[q, 11] = 0.0
    ACC[0, 1] -= 0.5 * dt * pv
    ACC[0, 7] -= 0.5 * dt * pt


# --------------------------------------------------------------------------------------
# Neighbour lists
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _find_pair(nstart, nj, a, b):
    for p in range(nstart[a], nstart[a + 1]):
        if nj[p] == b:
            return p
    return -1


@njit(cache=True)
def _find_wall(ws, WI, a, kind, b, feat):
    for q in range(ws[a], ws[a + 1]):
        if WI[q, 0] == kind and WI[q, 1] == b and WI[q, 2] == feat:
            return q
    return -1


@njit(cache=True)
def _seg_dist2(px, py, ax, ay, bx, by):
    t = _proj(px, py, ax, ay, bx, by)
    t = min(max(t, 0.0), 1.0)
    dx = px - (ax + t * (bx - ax))
    dy = py - (ay + t * (by - ay))
    return dx * dx + dy * dy


@njit(cache=True)
def _cell_index(cx, cy, ncx, ncy):
    """Cell number in the order of the lists: along the shorter side first.

    Threads take contiguous ranges of this order, so the boundary between two threads'
    discs runs across the specimen's shorter side and the pairs whose forces cross it
    (a disc's column holding pairs of the other thread's rows) are as few as they can be:
    on the 20 cm x 10 cm default specimen about 30 discs instead of 60.
    """
    if ncx > ncy:
        return cx * ncy + cy
    return cy * ncx + cx


@njit(cache=True)
def cell_order(PS, cell):
    """Counting sort of the discs by cell (:func:`_cell_index`); returns (order, cstart, ncx, ncy, x0, y0)."""
    N = PS.shape[0]
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for i in range(N):
        x0 = min(x0, PS[i, 0])
        y0 = min(y0, PS[i, 1])
        x1 = max(x1, PS[i, 0])
        y1 = max(y1, PS[i, 1])
    ncx = int((x1 - x0) / cell) + 1
    ncy = int((y1 - y0) / cell) + 1
    cid = np.empty(N, np.int64)
    for i in range(N):
        cx = min(int((PS[i, 0] - x0) / cell), ncx - 1)
        cy = min(int((PS[i, 1] - y0) / cell), ncy - 1)
        cid[i] = _cell_index(cx, cy, ncx, ncy)
    order, count = _counting_sort(cid, ncx * ncy)
    return order, count, ncx, ncy, x0, y0


@njit(cache=True)
def _counting_sort(keys, nbins):
    """Stable counting sort of integer keys in [0, nbins): (order, start), the items of bin b,
    ascending, being ``order[start[b]:start[b + 1]]``."""
    start = np.zeros(nbins + 1, np.int64)
    for k in range(keys.shape[0]):
        start[keys[k] + 1] += 1
    for b in range(nbins):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(keys.shape[0], np.int64)
    for k in range(keys.shape[0]):
        b = keys[k]
        order[fill[b]] = k
        fill[b] += 1
    return order, start


@njit(cache=True)
def build_pairs(PS, order, cstart, ncx, ncy, x0, y0, cell, skin, old_nstart, old_nj, old_HT):
    """Half pair list (j > i) in the new order, with history carried over from the old list.

    ``PS`` is already in the new order; ``order[k]`` is the old index of new disc k.
    Returns (nstart, nj, HT) with the history by rows, ``HT (NH, P)``.
    """
    N = PS.shape[0]
    nstart = np.zeros(N + 1, np.int64)
    for sweep in range(2):
        if sweep == 1:
            for a in range(N):
                nstart[a + 1] += nstart[a]
            P = nstart[N]
            nj = np.empty(P, np.int32)
            HT = np.zeros((NH, P))
            fill = nstart[:-1].copy()
        for a in range(N):
            xa = PS[a, 0]
            ya = PS[a, 1]
            ra = PS[a, 5]
            cx = min(int((xa - x0) / cell), ncx - 1)
            cy = min(int((ya - y0) / cell), ncy - 1)
            for yy in range(max(cy - 1, 0), min(cy + 2, ncy)):
                for xx in range(max(cx - 1, 0), min(cx + 2, ncx)):
                    c = _cell_index(xx, yy, ncx, ncy)
                    for b in range(cstart[c], cstart[c + 1]):
                        if b <= a:
                            continue
                        dx = xa - PS[b, 0]
                        dy = ya - PS[b, 1]
                        cut = ra + PS[b, 5] + skin
                        if dx * dx + dy * dy < cut * cut:
                            if sweep == 0:
                                nstart[a + 1] += 1
                            else:
                                p = fill[a]
                                fill[a] += 1
                                nj[p] = b
                                oa = order[a]
                                ob = order[b]
                                if oa < ob:
                                    op = _find_pair(old_nstart, old_nj, oa, ob)
                                    sign = 1.0
                                else:
                                    op = _find_pair(old_nstart, old_nj, ob, oa)
                                    sign = -1.0
                                if op >= 0:
                                    HT[0, p] = sign * old_HT[0, op]
                                    HT[1, p] = old_HT[1, op]
    return nstart, nj, HT


@njit(cache=True)
def wall_discs(ws):
    """The discs that have disc-wall candidates (CSR starts ``ws``), ascending."""
    return np.nonzero(ws[1:] > ws[:-1])[0]


@njit(cache=True)
def build_walls(PS, order, skin, BI, VW, old_ws, old_WI, old_WH):
    """Disc-feature candidate list (CSR by disc, new order), history carried over."""
    N = PS.shape[0]
    nb = BI.shape[0]
    bbox = np.empty((nb, 4))
    for b in range(nb):
        v0 = BI[b, 3]
        bbox[b, 0] = np.inf
        bbox[b, 1] = np.inf
        bbox[b, 2] = -np.inf
        bbox[b, 3] = -np.inf
        for k in range(v0, v0 + BI[b, 4]):
            bbox[b, 0] = min(bbox[b, 0], VW[k, 0])
            bbox[b, 1] = min(bbox[b, 1], VW[k, 1])
            bbox[b, 2] = max(bbox[b, 2], VW[k, 0])
            bbox[b, 3] = max(bbox[b, 3], VW[k, 1])
    ws = np.zeros(N + 1, np.int64)
    WI = np.empty((0, NWI), np.int64)
    WH = np.zeros((0, NWH))
    for sweep in range(2):
        if sweep == 1:
            for a in range(N):
                ws[a + 1] += ws[a]
            W = ws[N]
            WI = np.full((W, NWI), -1, np.int64)
            WH = np.zeros((W, NWH))
        for a in range(N):
            px = PS[a, 0]
            py = PS[a, 1]
            cut = PS[a, 5] + skin
            cut2 = cut * cut
            q = ws[a]
            for b in range(nb):
                if px < bbox[b, 0] - cut or px > bbox[b, 2] + cut or py < bbox[b, 1] - cut or py > bbox[b, 3] + cut:
                    continue
                v0 = BI[b, 3]
                m = BI[b, 4]
                ne = m if BI[b, 2] != 0 else m - 1
                for e in range(ne):
                    ia = v0 + e
                    ib = v0 + (e + 1) % m
                    if _seg_dist2(px, py, VW[ia, 0], VW[ia, 1], VW[ib, 0], VW[ib, 1]) < cut2:
                        if sweep == 0:
                            ws[a + 1] += 1
                        else:
                            WI[q, 0] = 1
                            WI[q, 1] = b
                            WI[q, 2] = e
                            q += 1
                for k in range(m):
                    dx = px - VW[v0 + k, 0]
                    dy = py - VW[v0 + k, 1]
                    if dx * dx + dy * dy < cut2:
                        if sweep == 0:
                            ws[a + 1] += 1
                        else:
                            WI[q, 0] = 2
                            WI[q, 1] = b
                            WI[q, 2] = k
                            q += 1
            if sweep == 1:
                oa = order[a]
                for q in range(ws[a], ws[a + 1]):
                    kind = WI[q, 0]
                    b = WI[q, 1]
                    f = WI[q, 2]
                    m = BI[b, 4]
                    closed = BI[b, 2] != 0
                    i0, i1, i2, hp, hn = feature_vertices(kind, f, BI[b, 3], m, BI[b, 2])
                    WI[q, 7] = i0
                    WI[q, 8] = i1
                    WI[q, 9] = i2
                    WI[q, 10] = hp
                    WI[q, 11] = hn
                    if kind == 1:
                        WI[q, 3] = _find_wall(ws, WI, a, 2, b, f)
                        WI[q, 4] = _find_wall(ws, WI, a, 2, b, (f + 1) % m)
                        # neighbouring edges too: across a flat joint the contact goes edge -> edge
                        ne = m if closed else m - 1
                        if closed or f > 0:
                            WI[q, 5] = _find_wall(ws, WI, a, 1, b, (f - 1) % ne)
                        if closed or f < ne - 1:
                            WI[q, 6] = _find_wall(ws, WI, a, 1, b, (f + 1) % ne)
                    else:
                        if closed or f > 0:
                            WI[q, 3] = _find_wall(ws, WI, a, 1, b, (f - 1) % m)
                        if closed or f < m - 1:
                            WI[q, 4] = _find_wall(ws, WI, a, 1, b, f)
                    if oa >= 0 and oa + 1 < old_ws.shape[0]:
                        oq = _find_wall(old_ws, old_WI, oa, kind, b, f)
                        if oq >= 0:
                            WH[q, 0] = old_WH[oq, 0]
                            WH[q, 1] = old_WH[oq, 1]
                            WH[q, 2] = old_WH[oq, 2]
    return ws, WI, WH


# --------------------------------------------------------------------------------------
# Read-outs: energy, contact list, history export/import
# --------------------------------------------------------------------------------------
@njit(cache=True)
def energy_terms(gx, gy, PS, invI, nstart, nj, H, ws, WI, WH, BP, BV, BI, BM, VW, LAW):
    """Energy terms of the current state, J/m.

    Returns ndarray (7,): disc translational KE, disc rotational KE, normal spring,
    tangential spring, disc potential (-m g.x), body KE, body potential.
    """
    out = np.zeros(7)
    N = PS.shape[0]
    for i in range(N):
        im = PS[i, 7]
        if im > 0.0:
            m = 1.0 / im
            out[0] += 0.5 * m * (PS[i, 2] ** 2 + PS[i, 3] ** 2)
            out[1] += 0.5 * PS[i, 4] ** 2 / invI[i]
            out[4] -= m * (gx * PS[i, 0] + gy * PS[i, 1])
        for p in range(nstart[i], nstart[i + 1]):
            j = nj[p]
            dx = PS[i, 0] - PS[j, 0]
            dy = PS[i, 1] - PS[j, 1]
            d = np.sqrt(dx * dx + dy * dy)
            el = PS[i, 5] + PS[j, 5] - d - H[p, 1]
            if el > 0.0:
                out[2] += 0.5 * LAW[0, 0] * el * el
            out[3] += 0.5 * LAW[0, 1] * H[p, 0] ** 2
        for q in range(ws[i], ws[i + 1]):
            b = WI[q, 1]
            ct = BI[b, 1]
            touching, delta, nx, ny, cx, cy = candidate_geometry(WI, VW, q, PS[i, 0], PS[i, 1], PS[i, 5])
            el = delta - WH[q, 1]
            if touching and el > 0.0:
                out[2] += 0.5 * LAW[ct, 0] * el * el
            out[3] += 0.5 * LAW[ct, 1] * WH[q, 0] ** 2
    for b in range(BP.shape[0]):
        if BI[b, 0] == 2:
            m = BM[b, 2]
            out[5] += 0.5 * m * (BV[b, 0] ** 2 + BV[b, 1] ** 2) + 0.5 * BV[b, 2] ** 2 / BM[b, 1]
            out[6] -= BM[b, 6] * m * (gx * BP[b, 0] + gy * BP[b, 1])
    return out


@njit(cache=True)
def contact_list(PS, nstart, nj, H, ws, WI, WH, BP, BV, BI, VW, LAW, FLG):
    """Touching contacts of the current state with their forces (history not advanced).

    Returns (II (C, 4) int64: kind, disc, other disc or body, feature;
    RR (C, 8): contact point x, y, normal x, y, Fn, Ft, overlap delta, delta0).
    Forces act on the disc (column 1) along n and t = (-n_y, n_x).
    """
    N = PS.shape[0]
    C = 0
    for sweep in range(2):
        if sweep == 1:
            II = np.empty((C, 4), np.int64)
            RR = np.empty((C, 8))
            C = 0
        for i in range(N):
            px = PS[i, 0]
            py = PS[i, 1]
            r = PS[i, 5]
            for p in range(nstart[i], nstart[i + 1]):
                j = nj[p]
                dx = px - PS[j, 0]
                dy = py - PS[j, 1]
                d = np.sqrt(dx * dx + dy * dy)
                delta = r + PS[j, 5] - d
                if delta <= H[p, 1] or d <= 0.0:
                    continue
                if sweep == 1:
                    nx = dx / d
                    ny = dy / d
                    vrx = PS[i, 2] - PS[j, 2]
                    vry = PS[i, 3] - PS[j, 3]
                    vn = vrx * nx + vry * ny
                    vt = -vrx * ny + vry * nx - (r * PS[i, 4] + PS[j, 5] * PS[j, 4])
                    fn, fdn, ft, fdt, s, dfr = contact_law(delta - H[p, 1], vn, vt, H[p, 0], LAW[0, 0], LAW[0, 1],
                                                           LAW[0, 2], LAW[0, 3], LAW[0, 4], FLG[0], FLG[1], FLG[2], 0.0)
                    arm = r - 0.5 * delta
                    II[C, 0] = 0
                    II[C, 1] = i
                    II[C, 2] = j
                    II[C, 3] = -1
                    RR[C, 0] = px - arm * nx
                    RR[C, 1] = py - arm * ny
                    RR[C, 2] = nx
                    RR[C, 3] = ny
                    RR[C, 4] = fn
                    RR[C, 5] = ft
                    RR[C, 6] = delta
                    RR[C, 7] = H[p, 1]
                C += 1
            for q in range(ws[i], ws[i + 1]):
                b = WI[q, 1]
                touching, delta, nx, ny, cx, cy = candidate_geometry(WI, VW, q, px, py, r)
                if not touching or delta <= WH[q, 1]:
                    continue
                if sweep == 1:
                    ct = BI[b, 1]
                    bw = BV[b, 2]
                    vrx = PS[i, 2] - (BV[b, 0] - bw * (cy - BP[b, 1]))
                    vry = PS[i, 3] - (BV[b, 1] + bw * (cx - BP[b, 0]))
                    vn = vrx * nx + vry * ny
                    vt = -vrx * ny + vry * nx - r * PS[i, 4]
                    fn, fdn, ft, fdt, s, dfr = contact_law(delta - WH[q, 1], vn, vt, WH[q, 0], LAW[ct, 0], LAW[ct, 1],
                                                           LAW[ct, 2], LAW[ct, 3], LAW[ct, 4], FLG[0], FLG[1], FLG[2],
                                                           0.0)
                    II[C, 0] = WI[q, 0]
                    II[C, 1] = i
                    II[C, 2] = b
                    II[C, 3] = WI[q, 2]
                    RR[C, 0] = cx
                    RR[C, 1] = cy
                    RR[C, 2] = nx
                    RR[C, 3] = ny
                    RR[C, 4] = fn
                    RR[C, 5] = ft
                    RR[C, 6] = delta
                    RR[C, 7] = WH[q, 1]
                C += 1
    return II, RR


@njit(cache=True)
def export_history(nstart, nj, H, ws, WI, WH):
    """Entries carrying history (s != 0 or delta0 > 0): (II (C, 4) kind, disc, other, feature; RR (C, 2) s, delta0)."""
    N = nstart.shape[0] - 1
    C = 0
    for sweep in range(2):
        if sweep == 1:
            II = np.empty((C, 4), np.int64)
            RR = np.empty((C, 2))
            C = 0
        for i in range(N):
            for p in range(nstart[i], nstart[i + 1]):
                if H[p, 0] != 0.0 or H[p, 1] != 0.0:
                    if sweep == 1:
                        II[C, 0] = 0
                        II[C, 1] = i
                        II[C, 2] = nj[p]
                        II[C, 3] = -1
                        RR[C, 0] = H[p, 0]
                        RR[C, 1] = H[p, 1]
                    C += 1
            for q in range(ws[i], ws[i + 1]):
                if WH[q, 0] != 0.0 or WH[q, 1] != 0.0:
                    if sweep == 1:
                        II[C, 0] = WI[q, 0]
                        II[C, 1] = i
                        II[C, 2] = WI[q, 1]
                        II[C, 3] = WI[q, 2]
                        RR[C, 0] = WH[q, 0]
                        RR[C, 1] = WH[q, 1]
                    C += 1
    return II, RR


@njit(cache=True)
def import_history(nstart, nj, H, ws, WI, WH, II, RR):
    """Write stored history entries (internal indices, disc-disc with II[:,1] < II[:,2] or
    sign already adjusted) into the lists; returns how many were not found."""
    missing = 0
    for c in range(II.shape[0]):
        kind = II[c, 0]
        a = II[c, 1]
        if kind == 0:
            p = _find_pair(nstart, nj, a, II[c, 2])
            if p < 0:
                missing += 1
                continue
            H[p, 0] = RR[c, 0]
            H[p, 1] = RR[c, 1]
        else:
            q = _find_wall(ws, WI, a, kind, II[c, 2], II[c, 3])
            if q < 0:
                missing += 1
                continue
            WH[q, 0] = RR[c, 0]
            WH[q, 1] = RR[c, 1]
            WH[q, 2] = 1.0 if RR[c, 0] != 0.0 else 0.0
    return missing
