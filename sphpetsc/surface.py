"""Free-surface particles, their normals, and the beam-entry depth (SPEC section 5).

Detection follows Marrone et al. (2010), "Fast free-surface detection and level-set function
definition in SPH solvers", J. Comput. Phys. 229, 3652-3663:

1. renormalisation matrix M_a = sum_b V_b grad_a W_ab (x) (r_b - r_a) = -sum_b V_b F_ab r_ab r_ab^T
   (symmetric, ~I inside the body); its smallest eigenvalue lambda_a flags particles near the
   surface: lambda_a <= 0.2 surface for certain, lambda_a < 0.75 candidates, others interior;
2. normal n_a = -B_a sum_b V_b grad_a W_ab normalised (B_a = M_a^-1), which points outward;
3. scan region: a candidate is not a surface particle if a neighbour b has
   (|r_ba| >= sqrt(2) H and |r_b - T~| < H) or (|r_ba| < sqrt(2) H and angle(n_a, r_ba) < pi/4),
   with T~ = r_a + H n_a and H = 1.33 dx (the cone of the umbrella is not empty).

Wall particles take part as neighbours (a Dirichlet face is not a free surface), but are not
classified.  Each rank classifies its own particles from its owned + halo set, so the result
does not depend on the number of ranks.

The beam-entry depth: particles are projected onto the plane orthogonal to the beam; the surface
particles that face the beam (n . d < 0) and are not shadowed (no solid particle in front of them
within half a spacing of the beam line through them) are the entry points; each particle's depth
is its own distance along the beam minus the entry surface's distance on its beam line, plus dx/2
because the body's surface is half a cell beyond the surface particles' centres (SPEC 5.5).  The entry surface
is an inverse-distance-weighted quadratic least-squares fit to the entry points within
``idw_radius`` (6 dx by default) in the plane: the paper's plain IDW mean over 3 dx is biased by
the surface's curvature and sees a lattice terrace as flat.  A particle with no entry point in
reach gets NaN: the beam does not reach it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

from .kernels import KERNELS
from .neighbours import pair_chunks, rows_per_chunk

CERTAIN = 0.2
SCAN_MARGIN = 1e-9


@dataclass(frozen=True)
class SurfaceParameters:
    threshold: float = 0.75      # lambda below which a particle is a candidate
    scan_factor: float = 1.33    # H = scan_factor * dx
    angle: float = np.pi / 4
    idw_radius: float = 6.0      # in dx, lateral reach of the entry-surface fit (scene: surface.idw_radius)


@dataclass
class SurfaceRows:
    """Detection results for the owned particles (the first n_rows of the local set)."""
    flag: np.ndarray        # (n_rows,) bool
    normal: np.ndarray      # (n_rows, 3) unit outward normal, zero where not surface
    lam: np.ndarray         # (n_rows,) smallest eigenvalue of M_a


def detect(x_local, vol_local, solid_local, n_rows, *, h, dx, kernel="wendland_c2",
           params=SurfaceParameters(), support=2.0) -> SurfaceRows:
    """Marrone detection for rows 0..n_rows-1 of the local set (owned particles first)."""
    _, kernel_F = KERNELS[kernel]
    H = params.scan_factor * dx
    radius = max(support * h, 2.0 * H * (1 + 1e-9))
    M = np.zeros((n_rows, 3, 3))
    grad = np.zeros((n_rows, 3))
    for start, stop, i, j, r in pair_chunks(x_local, n_rows, radius):
        inside = r < support * h
        i, j, r = i[inside], j[inside], r[inside]
        rab = x_local[i] - x_local[j]
        w = vol_local[j] * kernel_F(r, h)                       # V_b F_ab < 0
        for p in range(3):
            grad[:, p] += np.bincount(i, weights=w * rab[:, p], minlength=n_rows)
            for q in range(p, 3):
                M[:, p, q] -= np.bincount(i, weights=w * rab[:, p] * rab[:, q], minlength=n_rows)
    for p in range(3):
        for q in range(p):
            M[:, p, q] = M[:, q, p]
    lam = np.linalg.eigvalsh(M)[:, 0]
    candidate = lam < params.threshold
    normal = np.zeros((n_rows, 3))
    if candidate.any():
        Mc = M[candidate]
        ok = np.abs(np.linalg.det(Mc)) > 1e-12
        nc = np.zeros((Mc.shape[0], 3))
        nc[ok] = -np.linalg.solve(Mc[ok], grad[candidate][ok][..., None])[..., 0]
        nc[~ok] = -grad[candidate][~ok]                        # singular M: plain gradient
        norm = np.linalg.norm(nc, axis=1)
        nc[norm > 0] /= norm[norm > 0, None]
        normal[candidate] = nc
    # Scan region for the uncertain candidates.
    scan = candidate & (lam > CERTAIN)
    blocked = np.zeros(n_rows, dtype=bool)
    if scan.any():
        rows = np.flatnonzero(scan)
        tree = cKDTree(x_local)
        sub = cKDTree(x_local[rows])
        m = sub.sparse_distance_matrix(tree, 2.0 * H, output_type="ndarray")
        a = rows[m["i"]]
        b = m["j"].astype(np.int64)
        keep = (a != b) & solid_local[b]
        a, b, dist = a[keep], b[keep], m["v"][keep]
        rba = x_local[b] - x_local[a]
        n_a = normal[a]
        target = x_local[a] + H * n_a
        # A lattice puts neighbours exactly on the scan region's boundary (on the cone, on the
        # sphere, and at sqrt(2) H, where the two meet); there round-off in the normal (1e-13 dx
        # of noise flipped 3 flags of the default hemisphere) would decide.  A neighbour on the
        # boundary does not block, with a margin far above round-off.
        far = (dist >= np.sqrt(2) * H) & (np.linalg.norm(x_local[b] - target, axis=1) < H * (1 - SCAN_MARGIN))
        cosang = np.einsum("ij,ij->i", n_a, rba) / np.maximum(dist, 1e-300)
        near = (dist < np.sqrt(2) * H) & (cosang > np.cos(params.angle) + SCAN_MARGIN)
        hit = far | near
        blocked[np.unique(a[hit])] = True
    flag = candidate & ~blocked
    normal[~flag] = 0.0
    return SurfaceRows(flag=flag, normal=normal, lam=lam)


def beam_frame(direction):
    """Unit beam direction d and two lateral unit vectors e1, e2 (e1 along x where possible)."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    ref = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - d * np.dot(ref, d)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return d, e1, e2


def _beam_coordinates(x, d, e1, e2):
    """(lateral coordinates (n, 2), coordinate along the beam (n,)) of points x."""
    return np.column_stack([x @ e1, x @ e2]), x @ d


def entry_points(x_surface, normal_surface, x_solid_all, direction, dx):
    """Surface particles the beam reaches first: facing it and not shadowed (no solid particle in
    the same lateral cell lies more than half a cell further up the beam)."""
    d, e1, e2 = beam_frame(direction)
    facing = normal_surface @ d < -1e-8
    xs = x_surface[facing]
    if xs.shape[0] == 0:
        return xs
    lat_all, s_all = _beam_coordinates(x_solid_all, d, e1, e2)
    lat_s, s_s = _beam_coordinates(xs, d, e1, e2)
    nbrs = cKDTree(lat_all).query_ball_point(lat_s, 0.5 * dx * (1 + 1e-9))
    counts = np.fromiter(map(len, nbrs), dtype=np.int64, count=len(nbrs))
    if counts.sum() == 0:
        return xs
    flat = np.fromiter(chain.from_iterable(nbrs), dtype=np.int64, count=int(counts.sum()))
    starts = np.minimum(np.cumsum(counts) - counts, flat.size - 1)
    first_up_beam = np.minimum.reduceat(s_all[flat], starts)
    shadowed = (counts > 0) & (first_up_beam < s_s - 0.5 * dx)
    return xs[~shadowed]


def entry_depth(x, entries, direction, dx, idw_radius=6.0):
    """Depth below the entry surface along the beam for points x; NaN where unreached.  In chunks
    of points, so the (point, entry) pairs of one chunk are all that is alive at a time."""
    d, e1, e2 = beam_frame(direction)
    depth = np.full(x.shape[0], np.nan)
    if entries.shape[0] == 0 or x.shape[0] == 0:
        return depth
    lat_e, s_e = _beam_coordinates(entries, d, e1, e2)
    lat_x, s_x = _beam_coordinates(x, d, e1, e2)
    tree = cKDTree(lat_e)
    chunk = rows_per_chunk(tree, lat_x, idw_radius * dx)
    for a in range(0, x.shape[0], chunk):
        b = min(a + chunk, x.shape[0])
        depth[a:b] = _fitted_depth(lat_x[a:b], s_x[a:b], tree, lat_e, s_e, dx, idw_radius)
    return depth


def _fitted_depth(lat_x, s_x, tree, lat_e, s_e, dx, idw_radius):
    depth = np.full(lat_x.shape[0], np.nan)
    sdm = cKDTree(lat_x).sparse_distance_matrix(tree, idw_radius * dx, output_type="ndarray")
    i, j, r = sdm["i"].astype(np.int64), sdm["j"].astype(np.int64), sdm["v"]
    # exact lateral coincidence: sparse_distance_matrix omits zero distances, so add them
    d0, j0 = tree.query(lat_x, k=1)
    zero = d0 <= 1e-12 * dx
    i = np.concatenate([i, np.flatnonzero(zero)])
    j = np.concatenate([j, j0[zero]])
    r = np.concatenate([r, np.zeros(np.count_nonzero(zero))])
    # entry points in front of the particle, or behind it by less than the lateral reach (a slope
    # under 45 degrees); further behind are other surfaces (under an overhang, the far side)
    front = s_e[j] <= s_x[i] + idw_radius * dx
    i, j, r = i[front], j[front], r[front]
    w = 1.0 / np.sqrt(r * r + (0.5 * dx) ** 2)
    n = lat_x.shape[0]
    wsum = np.bincount(i, weights=w, minlength=n)
    reach = wsum > 0
    # Inverse-distance-weighted least squares: fit s = c0 + c1 u + c2 v + c3 u^2 + c4 uv + c5 v^2
    # (u, v lateral offsets in units of dx) to the entry points around each particle; c0 is the
    # entry surface on the particle's beam line.  A plain IDW mean (the fit's constant term only)
    # is biased by the surface's curvature (~ rho^2 / 2R), the quadratic fit is not; where fewer
    # than 6 points or an ill-conditioned fit, the IDW mean is used.
    du = (lat_e[j] - lat_x[i]) / dx
    basis = np.column_stack([np.ones_like(r), du[:, 0], du[:, 1], du[:, 0] ** 2,
                             du[:, 0] * du[:, 1], du[:, 1] ** 2])
    G = np.zeros((n, 6, 6))
    rhs = np.zeros((n, 6))
    for p_ in range(6):
        rhs[:, p_] = np.bincount(i, weights=w * basis[:, p_] * s_e[j], minlength=n)
        for q_ in range(p_, 6):
            G[:, p_, q_] = np.bincount(i, weights=w * basis[:, p_] * basis[:, q_], minlength=n)
            G[:, q_, p_] = G[:, p_, q_]
    count = np.bincount(i, minlength=n)
    entry = np.full(n, np.nan)
    entry[reach] = np.bincount(i, weights=w * s_e[j], minlength=n)[reach] / wsum[reach]
    fit = reach & (count >= 6)
    if fit.any():
        Gf = G[fit]
        cond = np.linalg.cond(Gf)
        good = cond < 1e8
        sol = np.linalg.solve(Gf[good], rhs[fit][good][..., None])[..., 0]
        idx = np.flatnonzero(fit)[good]
        entry[idx] = sol[:, 0]
    depth[reach] = s_x[reach] - entry[reach] + 0.5 * dx
    return depth
