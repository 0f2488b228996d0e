"""Every compiled kernel of the DEM engine: neighbour lists, contact forces, integration, energy.

Kernels take plain contiguous arrays and scalars; :mod:`dem.engine` validates, allocates
and documents. Internal particle order is the cell order of the last list rebuild.

Array layouts (internal, N discs, P candidate pairs, W disc-feature candidates)
-----------------------------------------------------------------------------
* ``PS (N, 8)``: x, y, vx, vy, omega, r, theta, 1/m   (1/m = 0 for fixed discs)
* ``FA (N, 8)``: force x, y, torque (accumulators; the other five columns pad a row to one
  64-byte cache line: with rows of 4 columns a step took 3-10% longer)
* ghost buffers ``G (T, N, 8)``: FA-like forces a thread leaves for discs of later chunks,
  ``GR (T, >= 2)`` the disc range each one holds (rows padded: one cache line per thread)
* ``invI (N,)``: 1 / moment of inertia (0 for fixed discs)
* pair list, CSR by row i, only j > i: ``nstart (N+1)``, ``nj (P)`` int32, ``H (P, 5)``
  = tangential displacement s (m, along t = perp(n)), reference overlap delta0 (m), then
  the energy terms of the last step still pending (PENDING, below): its normal and
  tangential dashpot forces and tangential spring force (N/m). One array, not two: one
  stream less through memory, ~6% faster at N = 40,000
* wall candidates, CSR by disc: ``ws (N+1)``, ``WI (W, 12)`` int64 = kind (1 edge,
  2 corner), body, feature, four adjacent-feature slots of the same disc (-1 if none), then
  the feature's vertex indices i0, i1, i2 and has_prev, has_next (:func:`feature_vertices`,
  fixed at the list build: vertices move, their indices do not);
  ``WH (W, 12)`` = s, delta0, force-active in the previous step (0/1), then this step's
  scratch: touching now (0/1), delta, nx, ny, cx, cy, then the pending energy terms as in H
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
* accumulators ``ACC (T, >= 8)`` (rows padded like GR): 0 external work, 1 viscous dissipation, 2 per-contact slip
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
forces in H[:, 2:5] / WH[:, 9:12] to book the second half at the next step, with that step's
contact normal and lever arms: exact up to the rotation of the contact in one step.
:func:`close_pending` books what is left when a run returns. Per-disc sums of the
dashpot and spring forces (five more accumulator columns, the scheme until Dec 2026)
were exact but cost 15-20% of a step; on the settle-and-push run of
``tests/test_dem_energy.py`` the two schemes' viscous totals differ by 1e-5 of
themselves and the balance errors are 6.85e-4 (sums) and 7.02e-4 (pending) of the energy
that entered.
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
#: columns of the disc force accumulator FA (and of the ghost buffers G); 3 used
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
    """Add a pair's pending energy terms (h0, h1, h2 = H[p, 2:5]) to the power sums (pv, pt);
    the caller clears them. Scalars only: an array argument of an inlined function leaves
    reference-count calls in the loop, and a call, even on a path seldom taken, makes the
    loop keep its values on the stack instead of in registers. Callers test first that
    there are any: with H passed in and the test inside, the pair loop ran ~12% slower
    (``python -m dem.bench``, N = 2,500: 28.5 against 32.5 M); with scalars and the test
    inside, returning a flag for the caller to clear, 0.05-0.4 ns per disc-step slower in
    each of 6 alternating runs. The two no-force branches of :func:`_rows_impl` therefore
    each keep their own load-test-book-clear block: one merged branch took 31.3 against
    29.4-29.8 ns."""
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


@njit(cache=True, error_model="numpy")
def _walls(lo, hi, tid, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC):
    """Disc-wall contact forces of discs lo:hi, added to FA and the body buffers BF[tid].

    ``wd``: the discs that have wall candidates, ascending (most discs have none).

    A loop of its own: inside the pair loop, the extra stores and branches cost the pair
    kernel half of its speed. Compiled for the default law (constant options, as in
    :func:`_rows`) and for any other.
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
        # pass 1: which features own a contact now; the geometry is kept for pass 3
        for q in range(q0, q1):
            touching, delta, nx, ny, cx, cy = candidate_geometry(WI, VW, q, px, py, r)
            WH[q, 3] = 1.0 if touching else 0.0
            WH[q, 4] = delta
            WH[q, 5] = nx
            WH[q, 6] = ny
            WH[q, 7] = cx
            WH[q, 8] = cy
        # pass 2: a contact that just passed onto an adjacent feature (edge <-> corner)
        # keeps its tangential spring and reference overlap: crossing a joint is smooth
        for q in range(q0, q1):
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
        FA[i, 0] += fxi
        FA[i, 1] += fyi
        FA[i, 2] += ti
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


_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U3 = np.uint64(3)
_U4 = np.uint64(4)
_U5 = np.uint64(5)
_U6 = np.uint64(6)
_U7 = np.uint64(7)
_U8 = np.uint64(8)
_UF = np.uint64(NFA)


@njit(cache=True, error_model="numpy", fastmath=FASTMATH)
def _rows(lo, hi, tid, fuse_from, dt, gx, gy, PS2, FA2, invI, XR, G, nstart, nj, H2, LAW, FLG, ACC):
    """Pair forces of rows lo:hi; discs i >= fuse_from are integrated right after their row.

    Fusing is exact: row i holds only pairs j > i, so once row i is done all forces on
    disc i are known -- unless a row of an earlier chunk (another thread) reaches disc
    i; those "halo" discs (lo <= i < fuse_from) are integrated after the barrier by
    :func:`_integrate_rows`. Forces on discs j >= hi go to the ghost buffer G[tid].
    Returns the largest ghost index (-1 if none).

    The loop is compiled three times (:func:`_rows_impl` inlined with constant
    arguments): the default law (LAMMPS's choices) with and without
    ghost forces (the last chunk has none), and any other law. Constant options remove
    their branches and the code they keep alive from the hot loop: ~15% of its time.
    """
    if _default_friction(FLG):
        if hi == PS2.shape[0]:
            return _rows_impl(lo, hi, tid, fuse_from, dt, gx, gy, PS2, FA2, invI, XR, G, nstart, nj, H2, LAW,
                              ACC, 0, 0, 1, False)
        return _rows_impl(lo, hi, tid, fuse_from, dt, gx, gy, PS2, FA2, invI, XR, G, nstart, nj, H2, LAW, ACC,
                          0, 0, 1, True)
    return _rows_impl(lo, hi, tid, fuse_from, dt, gx, gy, PS2, FA2, invI, XR, G, nstart, nj, H2, LAW, ACC,
                      FLG[0], FLG[1], FLG[2], True)


@njit(inline="always", error_model="numpy", fastmath=FASTMATH)
def _rows_impl(lo, hi, tid, fuse_from, dt, gx, gy, PS2, FA2, invI, XR, G, nstart, nj, H2, LAW, ACC, fric_el,
               dash_off, limit, ghosts):
    """The body of :func:`_rows`; ``ghosts`` False: no row reaches beyond ``hi``.

    The hot loop indexes flat views with unsigned integers: a signed index costs a
    negative-index fix-up and a run-time row stride costs a multiply on every access.
    """
    PS = PS2.reshape(PS2.size)
    FA = FA2.reshape(FA2.size)
    H = H2.reshape(H2.size)
    kn = LAW[0, 0]
    ks = LAW[0, 1]
    eta_n = LAW[0, 2]
    eta_s = LAW[0, 3]
    mu = LAW[0, 4]
    hks = 0.5 * ks
    gmax = -1
    ncont = 0
    dfr = 0.0
    pv = 0.0
    pt = 0.0
    md2 = ACC[tid, 5]
    sp2 = ACC[tid, 6]
    uhi = np.uint64(hi)
    for i in range(lo, hi):
        iu = np.uint64(i)
        i8 = iu * _U8
        i4 = iu * _UF
        px = PS[i8]
        py = PS[i8 + _U1]
        vx = PS[i8 + _U2]
        vy = PS[i8 + _U3]
        w = PS[i8 + _U4]
        r = PS[i8 + _U5]
        fxi = 0.0
        fyi = 0.0
        ti = 0.0
        p0 = np.uint64(nstart[iu])
        p1 = np.uint64(nstart[iu + _U1])
        p = p0
        while p < p1:
            ju = np.uint64(nj[p])
            j8 = ju * _U8
            p2 = p * _U5
            p3 = p2 + _U2
            dx = px - PS[j8]
            dy = py - PS[j8 + _U1]
            rj = PS[j8 + _U5]
            rs = r + rj
            rsq = _dist2(dx, dy)
            if rsq >= rs * rs:
                # apart: the spring's energy is lost, the reference overlap is gone
                s_old = H[p2]
                if s_old != 0.0:
                    dfr += hks * s_old * s_old
                    H[p2] = 0.0
                if H[p2 + _U1] != 0.0:
                    H[p2 + _U1] = 0.0
                h0 = H[p3]
                h1 = H[p3 + _U1]
                h2 = H[p3 + _U2]
                if h0 != 0.0 or h1 != 0.0 or h2 != 0.0:
                    pv, pt = _book_pending(pv, pt, h0, h1, h2, dx, dy, vx - PS[j8 + _U2], vy - PS[j8 + _U3], r, w,
                                           rj, PS[j8 + _U4])
                    H[p3] = 0.0
                    H[p3 + _U1] = 0.0
                    H[p3 + _U2] = 0.0
                p += _U1
                continue
            d = np.sqrt(rsq)
            delta = rs - d
            d0 = H[p2 + _U1]
            if delta <= d0:
                # inside the reference overlap: no force, and the reference follows the
                # contact as it opens
                H[p2 + _U1] = delta
                s_old = H[p2]
                if s_old != 0.0:
                    dfr += hks * s_old * s_old
                    H[p2] = 0.0
                h0 = H[p3]
                h1 = H[p3 + _U1]
                h2 = H[p3 + _U2]
                if h0 != 0.0 or h1 != 0.0 or h2 != 0.0:
                    pv, pt = _book_pending(pv, pt, h0, h1, h2, dx, dy, vx - PS[j8 + _U2], vy - PS[j8 + _U3], r, w,
                                           rj, PS[j8 + _U4])
                    H[p3] = 0.0
                    H[p3 + _U1] = 0.0
                    H[p3 + _U2] = 0.0
                p += _U1
                continue
            # coincident centres (d = 0) push along +y, without a branch: a branch here, never
            # taken, cost ~10% of the loop. 1/d as d * (1/d^2): the division runs beside the
            # square root instead of after it, which shortens the chain to the normal; on the
            # AMD EPYC (Zen 3) machine the loop ran 6% faster (N = 2,500, one thread, four
            # alternating runs: 23.0-23.7 against 21.2-22.3 M particle-steps/s), on the Intel
            # one it made no difference
            inv = d * (1.0 / max(rsq, 1e-300))
            nx = dx * inv
            ny = dy * inv + (d == 0.0) * 1.0
            vrx = vx - PS[j8 + _U2]
            vry = vy - PS[j8 + _U3]
            wj = PS[j8 + _U4]
            vn = vrx * nx + vry * ny
            vtl = -vrx * ny + vry * nx
            vt = vtl - (r * w + rj * wj)
            fn, fdn, ft, fdt, s_new, dfric = contact_law(delta - d0, vn, vt, H[p2], kn, ks, eta_n, eta_s, mu,
                                                         fric_el, dash_off, limit, dt)
            H[p2] = s_new
            dfr += dfric
            ncont += 1
            armi = r - 0.5 * delta
            armj = rj - 0.5 * delta
            # energy (PENDING in the module docstring): this step's dashpot and tangential-spring
            # forces at the velocities of the step's start, and the previous step's forces at
            # the same velocities
            vta = vtl - (armi * w + armj * wj)
            fsp = ft - fdt
            pv += (fdn + H[p3]) * vn + (fdt + H[p3 + _U1]) * vta
            pt += (fsp + H[p3 + _U2]) * vta
            H[p3] = fdn
            H[p3 + _U1] = fdt
            H[p3 + _U2] = fsp
            fx = fn * nx - ft * ny
            fy = fn * ny + ft * nx
            fxi += fx
            fyi += fy
            ti -= armi * ft
            if not ghosts or ju < uhi:
                j4 = ju * _UF
                FA[j4] -= fx
                FA[j4 + _U1] -= fy
                FA[j4 + _U2] -= armj * ft
            else:
                j = nj[p]
                G[tid, j, 0] -= fx
                G[tid, j, 1] -= fy
                G[tid, j, 2] -= armj * ft
                if j > gmax:
                    gmax = j
            p += _U1
        if i >= fuse_from:
            # ---- symplectic Euler of disc i (velocity, then position)
            fxi += FA[i4]
            fyi += FA[i4 + _U1]
            ti += FA[i4 + _U2]
            im = PS[i8 + _U7]
            if im > 0.0:
                vx1 = vx + dt * (fxi * im + gx)
                vy1 = vy + dt * (fyi * im + gy)
                w1 = w + dt * ti * invI[iu]
            else:
                vx1 = 0.0
                vy1 = 0.0
                w1 = 0.0
            PS[i8 + _U2] = vx1
            PS[i8 + _U3] = vy1
            PS[i8 + _U4] = w1
            x = px + dt * vx1
            y = py + dt * vy1
            PS[i8] = x
            PS[i8 + _U1] = y
            PS[i8 + _U6] += dt * w1
            FA[i4] = 0.0
            FA[i4 + _U1] = 0.0
            FA[i4 + _U2] = 0.0
            ddx = x - XR[iu, 0]
            ddy = y - XR[iu, 1]
            dd = ddx * ddx + ddy * ddy
            if dd > md2:
                md2 = dd
            sp = vx1 * vx1 + vy1 * vy1
            if not (sp <= sp2):
                sp2 = sp
        else:
            FA[i4] += fxi
            FA[i4 + _U1] += fyi
            FA[i4 + _U2] += ti
    ACC[tid, 1] -= 0.5 * dt * pv
    ACC[tid, 7] -= 0.5 * dt * pt
    ACC[tid, 2] += dfr
    ACC[tid, 3] += ncont
    ACC[tid, 5] = md2
    ACC[tid, 6] = sp2
    return gmax


@njit(cache=True, error_model="numpy")
def _integrate_rows(lo, hi, tid, dt, gx, gy, PS, FA, invI, XR, G, GR, ACC):
    """Symplectic Euler of discs lo:hi after adding the ghost forces other threads left for them.

    The lines of these discs were written by other cores during the step: a first pass
    requests them all (BOUNDARY LINES in :func:`_thread_steps`), so they arrive together."""
    T = GR.shape[0]
    NG = G.shape[1]
    md2 = ACC[tid, 5]
    sp2 = ACC[tid, 6]
    for i in range(lo, hi):
        _sync.prefetch_write(FA, i * NFA)
        _sync.prefetch_write(PS, i * 8)
        for u in range(T):
            if GR[u, 0] <= i and i <= GR[u, 1]:
                _sync.prefetch_write(G, (u * NG + i) * NFA)
    for i in range(lo, hi):
        for u in range(T):
            if GR[u, 0] <= i and i <= GR[u, 1]:
                for k in range(3):
                    FA[i, k] += G[u, i, k]
                    G[u, i, k] = 0.0
        vx = PS[i, 2]
        vy = PS[i, 3]
        w = PS[i, 4]
        im = PS[i, 7]
        if im > 0.0:
            vx1 = vx + dt * (FA[i, 0] * im + gx)
            vy1 = vy + dt * (FA[i, 1] * im + gy)
            w1 = w + dt * FA[i, 2] * invI[i]
        else:
            vx1 = 0.0
            vy1 = 0.0
            w1 = 0.0
        PS[i, 2] = vx1
        PS[i, 3] = vy1
        PS[i, 4] = w1
        x = PS[i, 0] + dt * vx1
        y = PS[i, 1] + dt * vy1
        PS[i, 0] = x
        PS[i, 1] = y
        PS[i, 6] += dt * w1
        for k in range(3):
            FA[i, k] = 0.0
        ddx = x - XR[i, 0]
        ddy = y - XR[i, 1]
        dd = ddx * ddx + ddy * ddy
        if dd > md2:
            md2 = dd
        sp = vx1 * vx1 + vy1 * vy1
        if not (sp <= sp2):
            sp2 = sp
    ACC[tid, 5] = md2
    ACC[tid, 6] = sp2


@njit(cache=True)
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


@njit(cache=True, error_model="numpy")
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
@njit(error_model="numpy")
def run_serial(nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart, nj, H, ws, wd, WI, WH,
               BP, BV, BI, BM, VL, VW, VR, BF, BFS, G, LAW, FLG, ACC):
    """Run up to nsteps fused steps on one thread.

    Returns (steps_done, status): 0 finished, 1 lists need a rebuild, 2 blow-up.

    Not cached on disk, unlike the kernels it calls: compiled in each process (~0.2 s),
    ``python -m dem.bench --n 2500`` ran 31.8-32.4 M particle-steps/s; loaded from
    numba's cache, the same object code ran 28.1-28.2 M (numba 0.68, this machine).
    """
    N = PS.shape[0]
    # a typed zero, not the literal 0: numba compiles a kernel called with a literal as a
    # copy of its own, ~17 s more on a cold cache for the same object code
    zero = np.int64(0)
    for step in range(nsteps):
        BF[:] = 0.0
        for k in range(3, 7):
            ACC[0, k] = 0.0
        _walls(zero, N, zero, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC)
        _rows(zero, N, zero, zero, dt, gx, gy, PS, FA, invI, XR, G, nstart, nj, H, LAW, FLG, ACC)
        bd = _bodies_step(dt, gx, gy, BP, BV, BI, BM, VL, VW, VR, BF, BFS, ACC)
        if not (ACC[0, 6] <= vmax2):
            return step + 1, 2
        md = np.sqrt(ACC[0, 5])
        if 2.0 * md >= skin or md + bd >= skin:
            return step + 1, 1
    return nsteps, 0


@njit(cache=True, error_model="numpy")
def _thread_steps(t, nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart, nj, H, ws, wd, WI, WH, BP, BV, BI,
                  BM, VL, VW, VR, BF, BFS, G, LAW, FLG, ACC, chunks, fuse, GR, SYNC, MS, BD):
    """The steps of thread t in :func:`run_parallel`; returns (steps_done, status) like run_serial.

    Per step: rows of its chunk (forces on later chunks' discs go to its ghost buffer) |
    barrier | its halo discs, with the ghost forces of earlier threads; thread 0 also
    moves the bodies | barrier | every thread takes the same decision to go on, rebuild
    or stop from the per-thread maxima. MS and BD alternate between two slots by step
    parity, so a thread writing step n+1's values never overwrites what a slower one is
    still reading for step n.

    BOUNDARY LINES: the cache lines of a chunk's halo discs move between the cores every
    step (the thread before it writes their ghost forces and integrates half of them, the
    owner reads their state and adds their row forces). They are prefetched at the step's
    start, where the wall loop hides the transfer, and again before the halo integration
    (:func:`_integrate_rows`). ``python -m dem.bench --n 600 --threads 2``, five or six
    runs each, alternating: 42.9-44.7 M particle-steps/s without prefetches, 47.0-50.0 M
    with those at the step's start, 46.7-51.2 M with both (in other runs of all three
    variants, 34-39 M: the two cores of this machine are not always equally free).
    """
    T = chunks.shape[0] - 1
    lo = chunks[t]
    hi = chunks[t + 1]
    nb = BF.shape[1]
    NG = G.shape[1]
    # the halo of chunk t is shared with thread t-1 (which left most of its ghost forces):
    # discs lo:h0 are thread t-1's to integrate, h0:fuse[t] this thread's, and so are
    # hi:h1, the first part of the next chunk's halo (f1 its end)
    h0 = (lo + fuse[t]) // 2 if t > 0 else lo
    f1 = fuse[t + 1] if t + 1 < T else hi
    h1 = (hi + f1) // 2
    for step in range(nsteps):
        # the discs at the boundaries with the neighbouring chunks were last written by the
        # other core (BOUNDARY LINES, above): start fetching them now, the wall loop runs
        # while they come
        for i in range(lo, fuse[t]):
            _sync.prefetch_write(FA, i * NFA)
        for i in range(lo, h0):
            _sync.prefetch_read(PS, i * 8)
        for i in range(h1, f1):
            _sync.prefetch_read(PS, i * 8)
            _sync.prefetch_write(G, (t * NG + i) * NFA)
        for b in range(nb):
            for k in range(NBF):
                BF[t, b, k] = 0.0
        for k in range(3, 7):
            ACC[t, k] = 0.0
        _walls(lo, hi, t, dt, PS, FA, ws, wd, WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC)
        g = _rows(lo, hi, t, fuse[t], dt, gx, gy, PS, FA, invI, XR, G, nstart, nj, H, LAW, FLG, ACC)
        GR[t, 0] = hi
        GR[t, 1] = g
        _sync.barrier(SYNC, T)
        _integrate_rows(h0, fuse[t], t, dt, gx, gy, PS, FA, invI, XR, G, GR, ACC)
        if t + 1 < T:
            _integrate_rows(hi, h1, t, dt, gx, gy, PS, FA, invI, XR, G, GR, ACC)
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
        if 2.0 * md >= skin or md + BD[par] >= skin:
            return step + 1, 1
    return nsteps, 0


@njit(cache=True, parallel=True, error_model="numpy")
def run_parallel(nsteps, dt, gx, gy, skin, vmax2, PS, FA, invI, XR, nstart, nj, H, ws, wd, WI, WH,
                 BP, BV, BI, BM, VL, VW, VR, BF, BFS, G, LAW, FLG, ACC, chunks, fuse, GR, max_spins):
    """Like :func:`run_serial` on T = len(chunks) - 1 threads, in one parallel region.

    Thread t owns rows chunks[t]:chunks[t+1] and integrates each of its discs right
    after its row, except the halo discs chunks[t]:fuse[t] that rows of earlier chunks
    reach; forces on discs beyond its rows go to its ghost buffer G[t] (range GR[t]).
    The threads stay in the region for all the steps and meet at two barriers per step
    (:func:`_thread_steps`). Status 3: the threads did not all start within
    ``max_spins`` spins (nothing was changed; run the steps on one thread instead).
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
                                         nj, H, ws, wd, WI, WH, BP, BV, BI, BM, VL, VW, VR, BF, BFS, G, LAW, FLG,
                                         ACC, chunks, fuse, GR, SYNC, MS, BD)
            OUT[t, 0] = done
            OUT[t, 1] = status
        else:
            OUT[t, 0] = 0
            OUT[t, 1] = 3
    return OUT[0, 0], OUT[0, 1]


@njit(cache=True)
def halo_ends(chunks, nstart, nj):
    """First disc of each chunk that no row of an earlier chunk reaches (fuse[t])."""
    T = chunks.shape[0] - 1
    fuse = np.empty(T, np.int64)
    reach = -1
    for t in range(T):
        lo = chunks[t]
        hi = chunks[t + 1]
        f = lo
        if reach >= lo:
            f = min(reach + 1, hi)
        fuse[t] = f
        for i in range(lo, hi):
            for p in range(nstart[i], nstart[i + 1]):
                if nj[p] > reach:
                    reach = nj[p]
    return fuse


@njit(cache=True)
def force_pass(dt, PS, FA, nstart, nj, H, ws, WI, WH, BP, BV, BI, VW, BF, G, LAW, FLG, ACC):
    """One force evaluation without integration (for tests): fills FA, BF, updates H, WH."""
    XR = np.zeros((PS.shape[0], 2))
    _walls(0, PS.shape[0], 0, dt, PS, FA, ws, wall_discs(ws), WI, WH, BP, BV, BI, VW, BF, LAW, FLG, ACC)
    _rows(0, PS.shape[0], 0, PS.shape[0], dt, 0.0, 0.0, PS, FA, PS[:, 7].copy(), XR, G, nstart, nj, H, LAW, FLG,
          ACC)


@njit(cache=True, error_model="numpy", fastmath=FASTMATH)
def close_pending(dt, PS, nstart, nj, H, ws, WI, WH, BP, BV, BI, VW, FLG, ACC):
    """Book the energy terms still pending (PENDING in the module docstring) with the current
    velocities and clear them.

    Exactly what the next step would add first, so runs split into kernel calls book the
    same energy as one call; the lists and the saved state then carry nothing pending.
    """
    Hf = H.reshape(H.size)
    pv = 0.0
    pt = 0.0
    arm_c = FLG[3]
    for i in range(PS.shape[0]):
        for p in range(nstart[i], nstart[i + 1]):
            j = nj[p]
            p3 = np.uint64(p * NH + 2)
            h0 = Hf[p3]
            h1 = Hf[p3 + np.uint64(1)]
            h2 = Hf[p3 + np.uint64(2)]
            if h0 != 0.0 or h1 != 0.0 or h2 != 0.0:
                pv, pt = _book_pending(pv, pt, h0, h1, h2, PS[i, 0] - PS[j, 0], PS[i, 1] - PS[j, 1],
                                       PS[i, 2] - PS[j, 2], PS[i, 3] - PS[j, 3], PS[i, 5], PS[i, 4], PS[j, 5], PS[j, 4])
                Hf[p3] = 0.0
                Hf[p3 + np.uint64(1)] = 0.0
                Hf[p3 + np.uint64(2)] = 0.0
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
    discs runs across the specimen's shorter side and the halo of discs both reach
    (integrated after the barrier, see :func:`_thread_steps`) is as small as it can be:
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
    ncell = ncx * ncy
    count = np.zeros(ncell + 1, np.int64)
    for i in range(N):
        cx = min(int((PS[i, 0] - x0) / cell), ncx - 1)
        cy = min(int((PS[i, 1] - y0) / cell), ncy - 1)
        c = _cell_index(cx, cy, ncx, ncy)
        cid[i] = c
        count[c + 1] += 1
    for c in range(ncell):
        count[c + 1] += count[c]
    fill = count[:-1].copy()
    order = np.empty(N, np.int64)
    for i in range(N):
        c = cid[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, count, ncx, ncy, x0, y0


@njit(cache=True)
def build_pairs(PS, order, cstart, ncx, ncy, x0, y0, cell, skin, old_nstart, old_nj, old_H):
    """Half pair list (j > i) in the new order, with history carried over from the old list.

    ``PS`` is already in the new order; ``order[k]`` is the old index of new disc k.
    """
    N = PS.shape[0]
    nstart = np.zeros(N + 1, np.int64)
    for sweep in range(2):
        if sweep == 1:
            for a in range(N):
                nstart[a + 1] += nstart[a]
            P = nstart[N]
            nj = np.empty(P, np.int32)
            H = np.zeros((P, NH))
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
                                    H[p, 0] = sign * old_H[op, 0]
                                    H[p, 1] = old_H[op, 1]
    return nstart, nj, H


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
