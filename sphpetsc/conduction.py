"""The SPH conduction operator (Cleary & Monaghan form) as rows of a sparse matrix.

Multiplying SPEC section 4 by V_a gives the heat balance of particle a in watts:

    m_a c_a dT_a/dt = sum_b V_a V_b K_ab F_ab (T_a - T_b) + S_a
                    = (L T)_a + (wall terms) + S_a,

with K_ab = k_a + k_b (arithmetic) or 4 k_a k_b / (k_a + k_b) (harmonic), F_ab < 0.  L is
symmetric with positive off-diagonal entries -V_a V_b K_ab F_ab and zero row sums over solid
neighbours; a wall neighbour b (T_b = T_wall fixed) adds V_a V_b K_ab F_ab to the diagonal only,
and -V_a V_b K_ab F_ab T_wall to the source.  Summed over all particles the pair terms cancel,
so the plain operator conserves energy exactly except through the walls.

Surface treatment "mirror": ghost particles mirrored across the planar free faces (and across
pairs and triples of them at edges and corners) carry the temperature of the particle they
mirror.  A ghost b' of b adds V_a V_b K F(|r_a - r_b'|) to the pair (a, b); since
|r_a - r_b'| = |r_b - r_a'| the matrix stays symmetric with zero row sums (exactly conservative,
an M-matrix), and the kernel support of a particle near the face is complete, which makes the
Laplacian consistent there with zero flux through the face.

Surface treatment "corrected": the same idea on an arbitrary (curved, detected) free surface, after
the multiple-boundary-tangent method of Yildiz, Rook & Suleman (2009), "SPH with the multiple
boundary tangent method", Int. J. Numer. Meth. Engng 77, 1416-1438: each particle near the surface
mirrors its neighbours across the tangent plane at its nearest surface particle (Marrone normal,
half a cell beyond its centre).  Particles a and b may see different planes, so the ghost weight
of the pair is the mean of a's ghost of b and b's ghost of a: the matrix stays symmetric,
conservative and an M-matrix; on a flat face it is the mirror treatment.  The tangent plane is a
first-order model of the surface, so the correction is consistent to first order in curvature;
at edges and corners only the nearest face is mirrored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .kernels import KERNELS, SUPPORT, fourth_order_F
from .neighbours import pair_chunks


@dataclass
class RowBlock:
    """A chunk of this rank's rows of L: rows [start, stop) in row order, global columns."""
    start: int
    stop: int
    matrix: sp.csr_matrix      # (stop - start, n_global), sorted column indices
    wall_diag: np.ndarray      # (stop - start,) sum over wall neighbours of V_a V_b K_ab F_ab (<= 0), W/K
    pairs: int                 # neighbour pairs seen by these rows


@dataclass
class ConductionRows:
    """This rank's rows of L (CSR, global columns) and the wall coupling per row."""
    matrix: sp.csr_matrix      # (n_local, n_global)
    wall_diag: np.ndarray      # (n_local,)
    pairs: int


def pair_conductivity(ka, kb, mean: str):
    if mean == "harmonic":
        return 4.0 * ka * kb / (ka + kb)
    return ka + kb


def mirror_ghosts(x, planes, radius):
    """Ghost positions and the index of the particle each mirrors.

    ``planes``: [(axis, value, zmax)]: reflect x[axis] -> 2 value - x[axis] for the particles within
    ``radius`` of the plane (and below zmax, to keep a base face's ghosts off a body above it);
    combinations of planes on distinct axes make the edge and corner ghosts."""
    from itertools import combinations
    pos, src = [], []
    for m in range(1, 4):
        for combo in combinations(planes, m):
            if len({p[0] for p in combo}) < m:
                continue
            sel = np.ones(x.shape[0], dtype=bool)
            for axis, value, zmax in combo:
                sel &= np.abs(x[:, axis] - value) < radius
                if zmax is not None:
                    sel &= x[:, 2] < zmax
            idx = np.flatnonzero(sel)
            g = x[idx].copy()
            for axis, value, _ in combo:
                g[:, axis] = 2.0 * value - g[:, axis]
            pos.append(g)
            src.append(idx)
    if not pos:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.vstack(pos), np.concatenate(src)


def _tangent_ghost_F(x, i, j, planes, kernel_F, h):
    """Mean ghost pair factor of pairs (i, j): j mirrored in i's tangent plane and i in j's."""
    point, normal, has = planes
    out = np.zeros(i.size)
    for a, b in ((i, j), (j, i)):
        sel = np.flatnonzero(has[a])
        if sel.size == 0:
            continue
        aa, bb = a[sel], b[sel]
        side = np.einsum("ij,ij->i", x[bb] - point[aa], normal[aa])
        inside = side < 0                         # b is inside the body as seen from a's plane
        ghost = x[bb] - 2.0 * side[:, None] * normal[aa]
        d = np.linalg.norm(x[aa] - ghost, axis=1)
        out[sel] += 0.5 * np.where(inside, kernel_F(d, h), 0.0)
    return out


def row_blocks(particles, layout, local_ids, *, h, kernel="wendland_c2", mean="arithmetic",
               mirror_planes=(), laplacian="standard", tangent_planes=None):
    """Yield the rows of L for the owned particles (the first layout.n_local entries of local_ids)
    chunk by chunk, so a consumer can store them in its own format without a second copy."""
    _, kernel_F = KERNELS[kernel]
    if laplacian == "fourth_order":
        kernel_F = fourth_order_F(kernel_F, h / particles.dx)
    n_global = layout.n_global
    x = particles.x[local_ids]
    vol = particles.volume[local_ids]
    k = particles.k[local_ids]
    col = layout.row_of[local_ids]                     # -1 for wall particles
    n_loc = x.shape[0]
    ghosts, ghost_src = mirror_ghosts(x, mirror_planes, SUPPORT * h)
    points = np.vstack([x, ghosts]) if ghosts.shape[0] else x
    for start, stop, i, j, r in pair_chunks(points, layout.n_local, SUPPORT * h):
        if ghosts.shape[0]:
            is_ghost = j >= n_loc
            j = np.where(is_ghost, ghost_src[np.maximum(j - n_loc, 0)], j)
            keep = ~(is_ghost & (j == i))          # a particle's own image carries no flux
            i, j, r = i[keep], j[keep], r[keep]
        F = kernel_F(r, h)
        if tangent_planes is not None:
            F = F + _tangent_ghost_F(x, i, j, tangent_planes, kernel_F, h)
        w = vol[i] * vol[j] * pair_conductivity(k[i], k[j], mean) * F   # < 0
        del F, r
        solid = col[j] >= 0
        n = stop - start
        i = i - start
        diag = np.bincount(i, weights=w, minlength=n)
        wall = np.bincount(i[~solid], weights=w[~solid], minlength=n)
        rows = np.concatenate([i[solid], np.arange(n)])
        cols = np.concatenate([col[j[solid]], layout.rstart + start + np.arange(n)])
        vals = np.concatenate([-w[solid], diag])
        pairs = i.size
        del i, j, w, solid
        block = sp.csr_matrix((vals, (rows, cols)), shape=(n, n_global))
        del rows, cols, vals
        block.sum_duplicates()
        block.sort_indices()
        yield RowBlock(start=start, stop=stop, matrix=block, wall_diag=wall, pairs=pairs)


def assemble_rows(particles, layout, local_ids, **options) -> ConductionRows:
    """All of this rank's rows of L as one scipy CSR matrix (tests and small studies; the solver
    streams row_blocks into PETSc instead, see petsc_operator.py)."""
    blocks = list(row_blocks(particles, layout, local_ids, **options))
    if not blocks:
        return ConductionRows(sp.csr_matrix((0, layout.n_global)), np.zeros(0), 0)
    return ConductionRows(matrix=sp.vstack([b.matrix for b in blocks], format="csr"),
                          wall_diag=np.concatenate([b.wall_diag for b in blocks]),
                          pairs=sum(b.pairs for b in blocks))
