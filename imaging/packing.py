"""Dense bidisperse disc packings settled under gravity, for the synthetic renderer.

The recipe: random sequential placement of non-overlapping discs in a tall box (a
loose "rain"); energy minimisation with FIRE (Bitzek et al., PRL 97, 170201, 2006) of
soft harmonic frictionless discs under gravity between two side walls and a floor,
while a piston sweeps down from the top to level the loose pile; then, piston removed,
minimisation with a gravity strong enough to compact the pile quickly, and finally with
a gravity 30x weaker, so that the elastic overlaps shrink to <~0.3% of the small radius
while gravity keeps every contact closed.

Why not remove the last overlaps without gravity: the elastic compression of a 20-40
layer pile adds up over its depth; releasing it lifts the upper layers by ~0.1 small
radius and reopens some contacts by more than the overlaps it removes (tried: up to 2%
of the small radius). Keeping a small gravity is the better "just touching".

The soft-disc model here is a packing generator only (frictionless, dimensionless
units); the project's DEM lives in ``dem/``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from imaging.errors import ImagingError

logger = logging.getLogger(__name__)

# --- constants (dimensionless: length unit = small radius, stiffness 1, mass ~ r^2) ---
#: Packing fraction of the loose random sequential placement (monodisperse RSA jams at
#: ~0.547 in 2D; 0.48 still places every disc within a few tries, and a denser start
#: shortens the fall).
RSA_FRACTION = 0.48
RSA_TRIES_PER_DISC = 40
#: Bottom-contact overlap targeted in the compaction phase, in small radii (2%): large
#: enough for fast falling, small enough not to let discs pass through each other.
COMPACT_OVERLAP = 0.02
#: Piston levelling: final piston height puts the discs at this area fraction (about
#: the bulk fraction a frictionless bidisperse pile reaches, ~0.835), reached in
#: PISTON_STAGES steps of at most PISTON_STAGE_STEPS FIRE steps each, converged loosely.
PISTON_FRACTION = 0.83
PISTON_STAGES = 12
PISTON_STAGE_STEPS = 1500
PISTON_FORCE_TOL = 0.3
#: Gravity ratio of the compaction and the relaxation phase(s): overlaps shrink by this
#: factor, to <~0.3% of the small radius for 30; a second phase at 400 reaches ~0.015%
#: but triples the run time.
RELAX_GRAVITY_RATIOS = (30.0,)
#: FIRE parameters from Bitzek et al. 2006 (N_min, f_inc, f_dec, alpha_start, f_alpha);
#: time steps in units of sqrt(m_small / k).
FIRE = dict(n_min=5, f_inc=1.1, f_dec=0.5, alpha0=0.1, f_alpha=0.99, dt0=0.05, dt_max=0.5)
#: Convergence: largest net force on a disc, as a fraction of a small disc's weight in the
#: phase (compaction, relaxation); tighter values (down to 3e-3) were tried and change
#: neither the fraction nor the contact counts.
FORCE_TOL = (1e-2, 3e-2)
MAX_STEPS = (60000, 60000)
#: If the settled pile is taller than the requested height, the packing is regenerated
#: with proportionally fewer rods, at most this many times.
MAX_REGENERATE = 4


@dataclass
class Packing:
    """A settled disc packing in the physical frame (m, y up, origin inner bottom-left).

    Attributes
    ----------
    xy_m : ndarray of shape (N, 2)
        Disc centres, m.
    r_m : ndarray of shape (N,)
        Disc radii, m.
    size_class : ndarray of shape (N,) of int
        Index into `diameters_m` (0 = small, 1 = large).
    width_m : float
        Box width, m.
    height_m : float
        Top of the pile, ``max(y + r)``, m (where a loading plate would rest).
    fraction : float
        Disc area / (width * height_m), the specimen's packing fraction as the plate
        position measures it.
    fraction_bulk : float
        Disc area fraction in the band [0, height_m - largest diameter] (no top
        roughness).
    diameters_m : tuple of float
    steps : int
        FIRE steps used.
    max_overlap_m : float
        Largest residual overlap between discs or with a wall, m.
    """

    xy_m: np.ndarray
    r_m: np.ndarray
    size_class: np.ndarray
    width_m: float
    height_m: float
    fraction: float
    fraction_bulk: float
    diameters_m: tuple
    steps: int = 0
    max_overlap_m: float = 0.0

    @property
    def mass_share(self) -> np.ndarray:
        """Mass share of each size class (mass per rod ~ d^2), shape (n_classes,)."""
        d = np.asarray(self.diameters_m)
        mass = np.bincount(self.size_class, minlength=len(d)) * d ** 2
        return mass / mass.sum()


@numba.njit(cache=True)
def _rsa(r, width, height, cand):
    """Place discs in order without overlap; cand (n*tries, 2) uniform in [0,1)."""
    n = r.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    tries = cand.shape[0] // max(n, 1)
    c = 0
    for i in range(n):
        placed = False
        for _t in range(tries):
            px = r[i] + cand[c, 0] * (width - 2 * r[i])
            py = r[i] + cand[c, 1] * (height - 2 * r[i])
            c += 1
            ok = True
            for j in range(i):
                dx = px - x[j]
                dy = py - y[j]
                rr = r[i] + r[j]
                if dx * dx + dy * dy < rr * rr:
                    ok = False
                    break
            if ok:
                x[i] = px
                y[i] = py
                placed = True
                break
        if not placed:
            return x, y, i
        c = (i + 1) * tries
    return x, y, n


@numba.njit(cache=True)
def _forces(x, y, r, m, width, ceil, g, fx, fy, cell, head, nxt):
    """Harmonic repulsion (k = 1) between discs and with walls/floor, plus gravity.

    Returns the largest overlap.
    """
    n = x.shape[0]
    ymax = 0.0
    for i in range(n):
        if y[i] > ymax:
            ymax = y[i]
    ncx = max(1, int(width / cell))
    ncy = max(1, int((ymax + cell) / cell) + 1)
    ncell = ncx * ncy
    if head.shape[0] < ncell:
        return -1.0
    for c in range(ncell):
        head[c] = -1
    for i in range(n):
        cx = min(max(int(x[i] / cell), 0), ncx - 1)
        cy = min(max(int(y[i] / cell), 0), ncy - 1)
        c = cy * ncx + cx
        nxt[i] = head[c]
        head[c] = i
    maxov = 0.0
    for i in range(n):
        fx[i] = 0.0
        fy[i] = -m[i] * g
        if x[i] < r[i]:
            ov = r[i] - x[i]
            fx[i] += ov
            maxov = max(maxov, ov)
        if x[i] > width - r[i]:
            ov = x[i] + r[i] - width
            fx[i] -= ov
            maxov = max(maxov, ov)
        if y[i] < r[i]:
            ov = r[i] - y[i]
            fy[i] += ov
            maxov = max(maxov, ov)
        if y[i] > ceil - r[i]:
            fy[i] -= y[i] + r[i] - ceil
    for i in range(n):
        cx = min(max(int(x[i] / cell), 0), ncx - 1)
        cy = min(max(int(y[i] / cell), 0), ncy - 1)
        for ddy in range(-1, 2):
            yy = cy + ddy
            if yy < 0 or yy >= ncy:
                continue
            for ddx in range(-1, 2):
                xx = cx + ddx
                if xx < 0 or xx >= ncx:
                    continue
                j = head[yy * ncx + xx]
                while j >= 0:
                    if j > i:
                        dx = x[j] - x[i]
                        dy = y[j] - y[i]
                        rr = r[i] + r[j]
                        d2 = dx * dx + dy * dy
                        if d2 < rr * rr:
                            d = np.sqrt(d2)
                            ov = rr - d
                            if ov > maxov:
                                maxov = ov
                            if d > 0:
                                ux = dx / d
                                uy = dy / d
                            else:
                                ux = 1.0
                                uy = 0.0
                            fx[i] -= ov * ux
                            fy[i] -= ov * uy
                            fx[j] += ov * ux
                            fy[j] += ov * uy
                    j = nxt[j]
    return maxov


@numba.njit(cache=True)
def _fire(x, y, r, m, width, ceil, g, ftol, ovtol, max_steps,
          n_min, f_inc, f_dec, alpha0, f_alpha, dt0, dt_max):
    """FIRE minimisation in place (unit stiffness, masses m, time in sqrt(m/k) units).

    Stops when max|F| < ftol * g (g > 0), or the largest overlap < ovtol (g == 0).
    Returns (steps, max overlap); steps = -1 if the cell table overflowed.
    """
    n = x.shape[0]
    vx = np.zeros(n)
    vy = np.zeros(n)
    fx = np.zeros(n)
    fy = np.zeros(n)
    cell = 2.0 * r.max() * 1.0001
    head = np.empty(int((width / cell + 2) * (y.max() / cell + 4)) + 16, np.int64)
    nxt = np.empty(n, np.int64)
    dt = dt0
    alpha = alpha0
    since_neg = 0
    maxov = _forces(x, y, r, m, width, ceil, g, fx, fy, cell, head, nxt)
    step = 0
    for step in range(max_steps):
        # convergence
        fmax = 0.0
        for i in range(n):
            f = np.sqrt(fx[i] * fx[i] + fy[i] * fy[i])
            if f > fmax:
                fmax = f
        if g > 0:
            if fmax < ftol * g:
                break
        elif maxov < ovtol:
            break
        p = 0.0
        vn = 0.0
        fn = 0.0
        for i in range(n):
            p += fx[i] * vx[i] + fy[i] * vy[i]
            vn += vx[i] * vx[i] + vy[i] * vy[i]
            fn += fx[i] * fx[i] + fy[i] * fy[i]
        vn = np.sqrt(vn)
        fn = np.sqrt(fn)
        if p > 0:
            if fn > 0:
                for i in range(n):
                    vx[i] = (1 - alpha) * vx[i] + alpha * vn * fx[i] / fn
                    vy[i] = (1 - alpha) * vy[i] + alpha * vn * fy[i] / fn
            since_neg += 1
            if since_neg > n_min:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_alpha
        else:
            since_neg = 0
            dt *= f_dec
            alpha = alpha0
            for i in range(n):
                vx[i] = 0.0
                vy[i] = 0.0
        for i in range(n):
            vx[i] += dt * fx[i] / m[i]
            vy[i] += dt * fy[i] / m[i]
            x[i] += dt * vx[i]
            y[i] += dt * vy[i]
        maxov = _forces(x, y, r, m, width, ceil, g, fx, fy, cell, head, nxt)
        if maxov < 0:  # cell table too small: the pile rose (blew up); the caller raises
            return -1, maxov
    return step, maxov


def _as_rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _area_below(h, y, r):
    """Area of each disc (centre y, radius r) below the line at height h."""
    t = np.clip((h - y) / r, -1.0, 1.0)
    return r * r * (np.pi - np.arccos(t) + t * np.sqrt(1.0 - t * t))


def _radii_max(d, scale):
    return float(np.max(d)) / 2 / scale


def _run_fire(x, y, r, m, width, ceil, g, ftol, ovtol, max_steps):
    f = FIRE
    k, maxov = _fire(x, y, r, m, float(width), float(ceil), float(g), float(ftol), float(ovtol), int(max_steps),
                     f["n_min"], f["f_inc"], f["f_dec"], f["alpha0"], f["f_alpha"], f["dt0"], f["dt_max"])
    if k < 0:
        raise ImagingError("packing relaxation failed (pile blew up); report this seed")
    return k, maxov


def _settle(r, width, height, g_compact, rng):
    n = len(r)
    area = np.pi * np.sum(r * r)
    h0 = max(area / (RSA_FRACTION * width), 4 * r.max())
    for _ in range(6):
        cand = rng.random((n * RSA_TRIES_PER_DISC, 2))
        x, y, placed = _rsa(r, width, h0, cand)
        if placed == n:
            break
        h0 *= 1.3
    else:
        raise ImagingError("could not place the discs without overlap; lower target_fraction or enlarge the box")
    m = r * r
    steps = 0
    # a piston sweeping down from the top levels the pile while it is still loose
    # (a settled frictionless pile keeps the humps of the random pour otherwise)
    c_final = area / (width * PISTON_FRACTION)
    for c in np.linspace(h0, c_final, PISTON_STAGES + 1)[1:]:
        k, _ = _run_fire(x, y, r, m, width, c, g_compact, PISTON_FORCE_TOL, 0.0, PISTON_STAGE_STEPS)
        steps += k
    phases = [(g_compact, FORCE_TOL[0], 0.0, MAX_STEPS[0])]
    phases += [(g_compact / ratio, FORCE_TOL[1], 0.0, MAX_STEPS[1]) for ratio in RELAX_GRAVITY_RATIOS]

    maxov = 0.0
    for g, ftol, ovtol, ms in phases:
        k, maxov = _run_fire(x, y, r, m, width, np.inf, g, ftol, ovtol, ms)
        steps += k
        if k >= ms - 1:
            logger.warning("packing phase with g=%.3g stopped at the step limit %d (max overlap %.2e)", g, ms, maxov)
    return x, y, steps, maxov


def bidisperse_packing(width_m: float = 0.20, height_m: float = 0.10, diameters_m=(0.005, 0.009),
                       mass_ratio=(3, 2), target_fraction: float = 0.80, rng=0) -> Packing:
    """A dense random bidisperse packing of touching discs, settled under gravity.

    Parameters
    ----------
    width_m : float
        Inner box width, m.
    height_m : float
        Requested specimen height, m. The number of rods is set so that their area is
        ``target_fraction * width_m * (height_m - largest radius)``; if the settled pile ends higher than
        `height_m`, it is regenerated with proportionally fewer rods, so the pile always
        lies inside [0, width_m] x [0, height_m].
    diameters_m : tuple of float
        Rod diameters, m (small first).
    mass_ratio : tuple of float
        Mass (weight) ratio of the classes; mass per rod ~ d^2 (same material and length).
    target_fraction : float
        Packing fraction used to choose the number of rods.
    rng : numpy Generator or int

    Returns
    -------
    Packing
    """
    d = np.asarray(diameters_m, dtype=float)
    w = np.asarray(mass_ratio, dtype=float)
    if d.ndim != 1 or len(d) != len(w) or len(d) < 1 or np.any(d <= 0) or np.any(w < 0) or w.sum() <= 0:
        raise ImagingError("diameters_m and mass_ratio must be equal-length lists of positive numbers")
    if not (0.3 <= target_fraction <= 0.9):
        raise ImagingError(f"target_fraction {target_fraction} is outside 0.3..0.9; a settled pile is ~0.8")
    if not (width_m > 4 * d.max() and height_m > 2 * d.max()):
        raise ImagingError("box is too small for the rods; width must exceed 4 and height 2 large diameters")
    g = _as_rng(rng)
    scale = d.min() / 2.0  # length unit: small radius
    W = width_m / scale
    H = height_m / scale
    area_share = w / w.sum()  # area ~ mass for equal density and length
    # the top is rough by about one large diameter: aim the surface half that lower
    # so that the pile rarely ends above height_m (which costs a regeneration)
    target_area = target_fraction * W * max(H - _radii_max(d, scale), 0.5 * H)
    factor = 1.0
    for attempt in range(MAX_REGENERATE + 1):
        radii = d / 2 / scale
        counts = np.rint(factor * target_area * area_share / (np.pi * radii ** 2)).astype(int)
        if counts.sum() == 0:
            raise ImagingError("no rods fit; enlarge the box or raise target_fraction")
        cls = np.repeat(np.arange(len(d)), counts)
        # large first so that random placement succeeds, then the order is shuffled
        order = np.argsort(-radii[cls], kind="stable")
        cls = cls[order]
        r = radii[cls]
        # compaction gravity: bottom contact force ~ 0.65 g per small radius of pile height
        g_compact = COMPACT_OVERLAP / (0.65 * H)
        x, y, steps, maxov = _settle(r, W, H, g_compact, g)
        top = float(np.max(y + r))
        if top <= H or attempt == MAX_REGENERATE:
            break
        factor *= (H - 0.5) / top
        logger.info("pile top %.3f > %.3f small radii; regenerating with %.4f of the rods", top, H, factor)
    if top > H:
        raise ImagingError("settled pile is taller than height_m; lower target_fraction")
    perm = g.permutation(len(r))
    x, y, r, cls = x[perm], y[perm], r[perm], cls[perm]
    area = np.pi * np.sum(r * r)
    hb = top - 2 * radii.max()
    bulk = float(np.sum(_area_below(hb, y, r)) / (W * hb)) if hb > 0 else float("nan")
    logger.debug("packing: %d rods, %d steps, max residual overlap %.2e r_small", len(r), steps, maxov)
    return Packing(xy_m=np.stack([x, y], 1) * scale, r_m=r * scale, size_class=cls.astype(int),
                   width_m=float(width_m), height_m=top * scale, fraction=float(area / (W * top)),
                   fraction_bulk=bulk, diameters_m=tuple(float(v) for v in d), steps=int(steps),
                   max_overlap_m=float(maxov) * scale)


def contacts(xy_m, r_m, width_m, tol_m):
    """Pairs and wall contacts with |gap| <= tol_m.

    Returns
    -------
    pairs : ndarray of shape (M, 2) of int
        Disc pairs ``i < j`` in contact.
    gaps_m : ndarray of shape (M,)
        Surface gap of each pair (negative = overlap), m.
    walls : ndarray of shape (N, 3) of bool
        Contact with the left wall, right wall, floor.
    """
    from scipy.spatial import cKDTree

    xy = np.asarray(xy_m, float)
    r = np.asarray(r_m, float)
    tree = cKDTree(xy)
    cand = tree.query_pairs(2 * r.max() + tol_m, output_type="ndarray")
    if len(cand) == 0:
        cand = np.zeros((0, 2), int)
    gap = np.hypot(*(xy[cand[:, 0]] - xy[cand[:, 1]]).T) - r[cand[:, 0]] - r[cand[:, 1]]
    keep = gap <= tol_m
    walls = np.stack([xy[:, 0] - r <= tol_m, width_m - xy[:, 0] - r <= tol_m, xy[:, 1] - r <= tol_m], 1)
    return cand[keep], gap[keep], walls
