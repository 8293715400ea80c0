"""Surface treatments: small objects handed to the operator builder (conduction.row_blocks).

The plain SPH sum is conservative at a free surface, but with half its neighbours missing its
Laplacian is inconsistent in the surface layers (SPEC section 4).  A treatment completes the
kernel support of the particles near a free surface with ghosts that carry the temperature of the
particle they mirror, so the flux through the surface is zero and the Laplacian consistent there.
It can contribute in two ways, and the builder asks for both:

* ``ghosts(x, radius)``: extra points (positions, and the index of the particle each mirrors) that
  take part in the neighbour search like particles;
* ``pair_factor(x, i, j, kernel_F, h)``: an extra kernel factor added to F_ab of the pairs (i, j).

Both keep the matrix symmetric with zero row sums (exactly conservative) and, with a positive
kernel, an M-matrix:

``MirrorPlanes`` (``sph.surface_treatment = "mirror"``): ghosts mirrored across the body's planar
free faces, and across pairs and triples of them at edges and corners.  A ghost b' of b adds
V_a V_b K F(|r_a - r_b'|) to the pair (a, b); since |r_a - r_b'| = |r_b - r_a'| the matrix stays
symmetric.

``TangentPlanes`` (``"corrected"``): the same idea on an arbitrary (curved, detected) free surface,
after the multiple-boundary-tangent method of Yildiz, Rook & Suleman (2009), "SPH with the multiple
boundary tangent method", Int. J. Numer. Meth. Engng 77, 1416-1438: each particle near the surface
mirrors its neighbours across the tangent plane at its nearest surface particle (Marrone normal,
half a cell beyond its centre).  Particles a and b may see different planes, so the ghost weight of
the pair is the mean of a's ghost of b and b's ghost of a: symmetric, conservative, an M-matrix; on
a flat face it is the mirror treatment.  The tangent plane is a first-order model of the surface,
so the correction is consistent to first order in curvature; at edges and corners only the nearest
face is mirrored.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial import cKDTree

_NO_GHOSTS = (np.zeros((0, 3)), np.zeros(0, dtype=np.int64))


class NoTreatment:
    """The plain SPH sum (the paper's method)."""
    name = "none"

    def ghosts(self, x, radius):
        return _NO_GHOSTS

    def pair_factor(self, x, i, j, kernel_F, h):
        return None


@dataclass(frozen=True)
class MirrorPlanes:
    """``planes``: [(axis, value, zmax)]: reflect x[axis] -> 2 value - x[axis] for the particles
    within the support of the plane (and below zmax, which keeps a base face's ghosts off a body
    standing on it); combinations of planes on distinct axes make the edge and corner ghosts."""
    planes: tuple
    name = "mirror"

    def ghosts(self, x, radius):
        pos, src = [], []
        for m in range(1, 4):
            for combo in combinations(self.planes, m):
                if len({p[0] for p in combo}) < m:
                    continue
                idx = np.flatnonzero(_near_all(x, combo, radius))
                g = x[idx].copy()
                for axis, value, _ in combo:
                    g[:, axis] = 2.0 * value - g[:, axis]
                pos.append(g)
                src.append(idx)
        if not pos:
            return _NO_GHOSTS
        return np.vstack(pos), np.concatenate(src)

    def pair_factor(self, x, i, j, kernel_F, h):
        return None


def _near_all(x, planes, radius):
    sel = np.ones(x.shape[0], dtype=bool)
    for axis, value, zmax in planes:
        sel &= np.abs(x[:, axis] - value) < radius
        if zmax is not None:
            sel &= x[:, 2] < zmax
    return sel


@dataclass(frozen=True, eq=False)
class TangentPlanes:
    """Per local particle: a point on its tangent plane, the plane's outward normal, and whether it
    has one (particles farther than the support from every surface particle need none)."""
    point: np.ndarray
    normal: np.ndarray
    has: np.ndarray
    name = "corrected"

    @classmethod
    def at_nearest(cls, x, x_surface, n_surface, dx, radius):
        """The tangent plane of each point x at its nearest surface particle, half a cell beyond
        the particle's centre (SPEC 5.5: the body's surface is the cells' outer faces)."""
        n = x.shape[0]
        point, normal = np.zeros((n, 3)), np.zeros((n, 3))
        if x_surface.shape[0] == 0 or n == 0:
            return cls(point, normal, np.zeros(n, dtype=bool))
        dist, j = cKDTree(x_surface).query(x, k=1)
        has = (dist < radius + dx) & (np.linalg.norm(n_surface[j], axis=1) > 0.5)
        normal[has] = n_surface[j[has]]
        point[has] = x_surface[j[has]] + 0.5 * dx * normal[has]
        return cls(point, normal, has)

    def ghosts(self, x, radius):
        return _NO_GHOSTS

    def pair_factor(self, x, i, j, kernel_F, h):
        """Mean ghost pair factor of pairs (i, j): j mirrored in i's tangent plane and i in j's."""
        out = np.zeros(i.size)
        for a, b in ((i, j), (j, i)):
            sel = np.flatnonzero(self.has[a])
            if sel.size == 0:
                continue
            aa, bb = a[sel], b[sel]
            side = np.einsum("ij,ij->i", x[bb] - self.point[aa], self.normal[aa])
            inside = side < 0                         # b is inside the body as seen from a's plane
            ghost = x[bb] - 2.0 * side[:, None] * self.normal[aa]
            d = np.linalg.norm(x[aa] - ghost, axis=1)
            out[sel] += 0.5 * np.where(inside, kernel_F(d, h), 0.0)
        return out
