"""A body made of cubic cells (the SPH lattice's) as a finite-element body: a diagnostic that
separates the lattice's staircase from the SPH operator.

SPH on a lattice solves on the union of its cells, not on the scene's body.  The FE solution on
that same union (:func:`cell_mesh`, with the beam absorbed along the cells' own columns,
:func:`cell_depth`) differs from the SPH result only by the SPH discretisation, and from the FE
solution on the exact body only by the staircase.  The cells are given by the caller (their
centres and side); nothing of the SPH solver is imported here.

The mesh: every cell cut into ``subdivide``^3 cubes, each cube into the six tetrahedra of the
Kuhn (Freudenthal) triangulation along its main diagonal, which is conforming across the cubes.
The optical depth along a beam travelling along -z at a point is the length of the cells' solid
above it in its column (cells stacked in a column, gaps between them not counted), as the SPH
column depth defines it for the cell centres (dx * the cells above + dx / 2).  Named boundaries:
``faces`` maps a name to (axis, value, z_max): the boundary facets on the plane x_axis = value
whose points lie at z <= z_max (the substrate's sides and bottom of a powder lattice).
"""

from __future__ import annotations

import itertools

import numpy as np
from skfem import Basis, ElementTetP1, MeshTet

from .mesh import FemMesh, edge_lengths


def _kuhn():
    """The six tetrahedra of the unit cube, as corner offsets (4, 3) each."""
    out = []
    for perm in itertools.permutations(range(3)):
        v = np.zeros(3, dtype=np.int64)
        tet = [v.copy()]
        for axis in perm:
            v[axis] += 1
            tet.append(v.copy())
        out.append(np.array(tet))
    return np.array(out)                                   # (6, 4, 3)


def _grid(cells, dx, subdivide):
    """Integer lattice coordinates of the sub-cubes' lower corners (m, 3), their origin and step."""
    step = dx / subdivide
    origin = cells.min(axis=0) - 0.5 * dx
    base = np.round((cells - 0.5 * dx - origin) / step).astype(np.int64)          # lower corners
    sub = np.array(list(itertools.product(range(subdivide), repeat=3)), dtype=np.int64)
    return (base[:, None, :] + sub[None, :, :]).reshape(-1, 3), origin, step


def cell_mesh(cells, dx: float, faces: dict, subdivide: int = 1) -> FemMesh:
    """The tetrahedral mesh of the union of the cubic cells (centres ``cells`` (n, 3), side
    ``dx``), each cut into ``subdivide``^3 cubes of six Kuhn tetrahedra; ``faces``: see the module
    docstring."""
    cells = np.asarray(cells, dtype=float)
    corner, origin, step = _grid(cells, dx, subdivide)
    kuhn = _kuhn()
    verts = (corner[:, None, None, :] + kuhn[None, :, :, :]).reshape(-1, 3)        # (m*6*4, 3)
    keys, inverse = np.unique(verts, axis=0, return_inverse=True)
    t = inverse.reshape(-1, 4)
    p = origin + keys * step
    a, b, c, d = (p[t[:, i]] for i in range(4))
    neg = np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) < 0
    t[neg] = t[neg][:, [0, 2, 1, 3]]
    mesh = MeshTet(p.T.copy(), t.T.copy())
    bf = mesh.boundary_facets()
    fx = mesh.p[:, mesh.facets[:, bf]]                                              # (3, 3, nb)
    tol = 1e-9 * step
    boundaries = {}
    for name, (axis, value, z_max) in faces.items():
        on = np.all(np.abs(fx[axis] - value) < tol, axis=0) & np.all(fx[2] <= z_max + tol, axis=0)
        boundaries[name] = bf[on]
    mesh = mesh.with_boundaries(boundaries)
    h = edge_lengths(mesh)
    vol = float(Basis(mesh, ElementTetP1(), intorder=1).dx.sum())
    return FemMesh(mesh=mesh, shape="lattice", level=0, h_min=float(h.min()), h_max=float(h.max()),
                   volume=vol, exact_volume=len(cells) * dx ** 3,
                   info={"nodes": int(mesh.p.shape[1]), "elements": int(mesh.t.shape[1]), "curved": False,
                         "subdivide": subdivide})


def cell_depth(cells, dx: float):
    """``depth(x, y, z)``: the cells' solid length above each point in its column (m)."""
    cells = np.asarray(cells, dtype=float)
    origin = cells[:, :2].min(axis=0) - 0.5 * dx
    ij = np.round((cells[:, :2] - 0.5 * dx - origin) / dx).astype(np.int64)
    ni, nj = ij.max(axis=0) + 1
    col = ij[:, 0] * nj + ij[:, 1]
    order = np.lexsort((-cells[:, 2], col))
    col_s, top_s = col[order], cells[order, 2] + 0.5 * dx
    first = np.searchsorted(col_s, np.arange(ni * nj))
    count = np.bincount(col_s, minlength=ni * nj)
    k = np.arange(col_s.size) - first[col_s]
    tops = np.full((ni * nj, max(1, int(count.max()))), np.nan)
    tops[col_s, k] = top_s

    def depth(x, y, z):
        shape = np.broadcast(x, y, z).shape
        x, y, z = (np.broadcast_to(v, shape).ravel() for v in (x, y, z))
        i = np.clip(np.floor((x - origin[0]) / dx).astype(np.int64), 0, ni - 1)
        j = np.clip(np.floor((y - origin[1]) / dx).astype(np.int64), 0, nj - 1)
        tp = tops[i * nj + j]                                                       # (n, kmax)
        seg = np.clip(tp - np.maximum(tp - dx, z[:, None]), 0.0, dx)
        return np.nansum(seg, axis=1).reshape(shape)

    return depth
