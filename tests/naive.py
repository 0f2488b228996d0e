"""Plain NumPy/Python references of the DEM force kernel (for tests only).

Written from the contact law's specification (LAMMPS ``pair granular`` hooke +
linear_history + velocity damping + limit_damping), in the LAMMPS vector form: the
tangential history is a 2D vector that is projected onto the current tangent plane and
rescaled to keep its magnitude, then incremented. The compiled kernel keeps a signed
scalar along t instead; the tests check that both agree.
"""

from __future__ import annotations

import numpy as np


def tangential_update(h_old, n, vt_vec, ks, eta_s, fs_crit, dt, dashpot_off=False):
    """LAMMPS linear_history on 2D vectors: returns (force on i, damping part, new history)."""
    h = np.array(h_old, dtype=float)
    rsht = h @ n
    if rsht != 0.0:
        mag = np.linalg.norm(h)
        h = h - rsht * n
        pm = np.linalg.norm(h)
        h = h * (mag / pm) if pm > 0 else h * 0.0
    h = h + vt_vec * dt
    fd = -eta_s * vt_vec
    fsp = -ks * h
    fs = fsp + fd
    if dashpot_off:
        if np.linalg.norm(fsp) > fs_crit:
            h = h * (fs_crit / (ks * np.linalg.norm(h)))
            fs = -ks * h
            fd = 0.0 * fd
        elif np.linalg.norm(fs) > fs_crit:
            fs = fs * (fs_crit / np.linalg.norm(fs))
            fd = fs - fsp
    elif np.linalg.norm(fs) > fs_crit:
        if np.linalg.norm(h) != 0.0:
            fs = fs * (fs_crit / np.linalg.norm(fs))
            h = -(fs - fd) / ks
        else:
            fs = 0.0 * fs
            fd = 0.0 * fd
    return fs, fd, h


def contact(delta_el, n, vrel, w_term_t, h_old, p, flags, dt):
    """Force on the first body of one touching contact.

    Parameters
    ----------
    delta_el : float
        Elastic overlap delta - delta0 (> 0), m.
    n : ndarray (2,)
        Unit normal towards the first body.
    vrel : ndarray (2,)
        Relative velocity of the first body's centre w.r.t. the other body's contact point.
    w_term_t : ndarray (2,)
        Rotational contribution to subtract from the tangential velocity (vector), m/s.
    h_old : ndarray (2,)
        Previous history vector, m.
    p : sequence
        kn, ks, eta_n, eta_s, mu.
    flags : sequence
        friction on elastic normal force, dashpot off while sliding, limit damping.
    """
    kn, ks, eta_n, eta_s, mu = p
    vn = vrel @ n
    fne = kn * delta_el
    fnt = fne - eta_n * vn
    if flags[2] and fnt < 0:
        fnt = 0.0
    fcrit = fne if flags[0] else abs(fnt)
    vt_vec = vrel - vn * n - w_term_t
    fs, fd_t, h = tangential_update(h_old, n, vt_vec, ks, eta_s, mu * fcrit, dt, bool(flags[1]))
    return fnt, fnt - fne, fs, fd_t, h


def _closest_on_segment(p, a, b):
    e = b - a
    t = ((p - a) @ e) / (e @ e)
    return t, a + min(max(t, 0.0), 1.0) * e


def wall_features(p, r, verts, closed):
    """Touching features of one body for a disc: list of (kind, index, delta, n, point).

    An edge owns the contact when the centre projects strictly inside it; a corner when
    the closest point of each adjacent edge is the corner itself.
    """
    m = len(verts)
    ne = m if closed else m - 1
    out = []
    for e in range(ne):
        a, b = verts[e], verts[(e + 1) % m]
        t, c = _closest_on_segment(p, a, b)
        d = np.linalg.norm(p - c)
        if 0.0 < t < 1.0 and d < r:
            out.append((1, e, r - d, (p - c) / d, c))
    for k in range(m):
        v = verts[k]
        ok = True
        if closed or k > 0:
            t, c = _closest_on_segment(p, verts[(k - 1) % m], v)
            ok &= t >= 1.0
        if closed or k < m - 1:
            t, c = _closest_on_segment(p, v, verts[(k + 1) % m])
            ok &= t <= 0.0
        d = np.linalg.norm(p - v)
        if ok and d < r:
            out.append((2, k, r - d, (p - v) / d, v))
    return out


def forces(xy, v, omega, r, pairs, s_pairs, d0_pairs, bodies, wall_hist, law, flags, dt, t_old_pairs=None):
    """Contact forces of a configuration (one step's force evaluation).

    Parameters
    ----------
    xy, v : ndarray (N, 2)
    omega, r : ndarray (N,)
    pairs : ndarray (P, 2) int
        Candidate pairs (i, j); normal from j to i.
    s_pairs, d0_pairs : ndarray (P,)
        Stored tangential displacement (along t of ``t_old_pairs`` if given, else of the
        current tangent) and reference overlap.
    bodies : list of dict
        ``verts`` (M, 2) world, ``closed``, ``pos`` (2,), ``vel`` (2,), ``omega``, ``ctype``.
    wall_hist : dict
        (disc, body, kind, feature) -> (s, delta0).
    law : ndarray (3, 5)
    flags : sequence of 4 int
    dt : float
    t_old_pairs : ndarray (P, 2), optional
        Tangent direction the stored pair history refers to (to test the rotation).

    Returns
    -------
    F : ndarray (N, 3)
        Force x, y and torque on each disc.
    BF : ndarray (n_bodies, 3)
        Contact force and torque (about ``pos``) on each body.
    s_new, d0_new : ndarray (P,)
        Updated pair history (s along the current tangent t = (-n_y, n_x)).
    wall_new : dict
        Updated wall history for touching features.
    """
    n = len(xy)
    F = np.zeros((n, 3))
    BF = np.zeros((len(bodies), 3))
    s_new = np.zeros(len(pairs))
    d0_new = np.array(d0_pairs, dtype=float).copy()
    for c, (i, j) in enumerate(pairs):
        dvec = xy[i] - xy[j]
        # sqrt(dx^2 + dy^2) rounded as written (np.linalg.norm may round it otherwise): the
        # overlap a delta0 cancels must be the one every part of the code computes
        d = np.sqrt(dvec[0] * dvec[0] + dvec[1] * dvec[1])
        delta = r[i] + r[j] - d
        if delta <= 0:
            d0_new[c] = 0.0
            continue
        if delta <= d0_pairs[c]:
            d0_new[c] = delta
            continue
        nv = dvec / d
        tv = np.array([-nv[1], nv[0]])
        told = tv if t_old_pairs is None else t_old_pairs[c]
        h_old = s_pairs[c] * told
        w_term = (r[i] * omega[i] + r[j] * omega[j]) * tv
        fn, fdn, fs, fdt, h = contact(delta - d0_pairs[c], nv, v[i] - v[j], w_term, h_old, law[0], flags, dt)
        s_new[c] = h @ tv
        f = fn * nv + fs
        F[i, :2] += f
        F[j, :2] -= f
        ft = fs @ tv
        F[i, 2] -= (r[i] - 0.5 * delta) * ft
        F[j, 2] -= (r[j] - 0.5 * delta) * ft
    wall_new = {}
    for b, body in enumerate(bodies):
        verts = np.asarray(body["verts"], dtype=float)
        p_law = law[body["ctype"]]
        for i in range(n):
            for kind, feat, delta, nv, cpt in wall_features(xy[i], r[i], verts, body["closed"]):
                s0, d0 = wall_hist.get((i, b, kind, feat), (0.0, 0.0))
                if delta <= d0:
                    wall_new[(i, b, kind, feat)] = (0.0, delta)
                    continue
                tv = np.array([-nv[1], nv[0]])
                rel = cpt - body["pos"]
                vwall = np.asarray(body["vel"]) + body["omega"] * np.array([-rel[1], rel[0]])
                w_term = r[i] * omega[i] * tv
                fn, fdn, fs, fdt, h = contact(delta - d0, nv, v[i] - vwall, w_term, s0 * tv, p_law, flags, dt)
                wall_new[(i, b, kind, feat)] = (h @ tv, d0)
                f = fn * nv + fs
                arm = r[i] - 0.5 * delta if flags[3] else r[i]
                F[i, :2] += f
                F[i, 2] -= arm * (fs @ tv)
                BF[b, :2] -= f
                BF[b, 2] += rel[0] * (-f[1]) - rel[1] * (-f[0])
    return F, BF, s_new, d0_new, wall_new
