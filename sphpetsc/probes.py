"""Which particles a measurement looks at: the top particle layer, the beam column under a point,
the surface line through the spot.  One definition of each, used by the observers, the plots and
the cross-checks.  The arrays are per particle of one rank (its rows, ``ids`` their global ids) or
of the whole body in id order (``ids`` None); the indices returned are into those arrays, ties in
an ordering broken by the global id, so that every rank orders its part of a set as the whole set
is ordered (the observers merge the parts: observers.py)."""

from __future__ import annotations

import numpy as np

_TIE = 1 + 1e-9      # lattice coordinates exactly half a cell away belong to both sides: take them


def surface_layer(depth, dx) -> np.ndarray:
    """The top particle layer: the particles whose cell touches the entry surface."""
    return np.isfinite(depth) & (depth < dx)


def _ordered(idx, key, ids):
    """idx sorted by key[idx], ties by the global id (ids None: the arrays are in id order)."""
    if ids is None:
        return idx[np.argsort(key[idx], kind="stable")]
    return idx[np.lexsort((np.asarray(ids)[idx], key[idx]))]


def column_at(cell, depth, x, y, dx, ids=None) -> np.ndarray:
    """Indices of the reached particles whose lattice cell contains the vertical line through
    (x, y), from the entry surface down."""
    col = (np.isfinite(depth) & (np.abs(cell[:, 0] - x) <= 0.5 * dx * _TIE)
           & (np.abs(cell[:, 1] - y) <= 0.5 * dx * _TIE))
    return _ordered(np.flatnonzero(col), depth, ids)


def surface_line(cell, depth, y, dx, ids=None) -> np.ndarray:
    """Indices of the top-layer particles on the line y = const, ordered along x."""
    row = surface_layer(depth, dx) & (np.abs(cell[:, 1] - y) <= 0.5 * dx * _TIE)
    return _ordered(np.flatnonzero(row), cell[:, 0], ids)


XI_COLUMNS = (0.0, 0.78, 1.57)       # the paper's depth-profile positions, in w0 from the spot


def depth_columns(scene, cell, depth, dx, t, xis=XI_COLUMNS, ids=None) -> list:
    """[(xi, indices)]: the beam columns xi spot radii ahead of the spot centre at time t (paper
    figs. 6-7), those the lattice has, each from the surface down."""
    cx, cy = scene.path.centre(t)
    cols = [(xi, column_at(cell, depth, float(cx) + xi * scene.laser.w0, cy, dx, ids)) for xi in xis]
    return [(xi, col) for xi, col in cols if col.size]


class Probes:
    """The beam axis (the column under the first beam's spot, which moves with it) and the surface
    line through the spot's start, y = y(t_start), among the particles given (``ids`` their global
    ids; None: the whole body in id order, ids = positions)."""

    def __init__(self, scene, cell, depth, dx, ids=None):
        self.scene, self.cell, self.depth, self.dx = scene, cell, depth, dx
        self.ids = np.arange(len(depth), dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
        self.surface = surface_line(cell, depth, float(scene.path.centre(scene.path.t_start)[1]), dx, self.ids)

    def axis(self, t) -> np.ndarray:
        cx, cy = self.scene.path.centre(t)
        return column_at(self.cell, self.depth, float(cx), cy, self.dx, self.ids)

    def rows(self, t, tau, T, x) -> list:
        """CSV rows: tau, t, line, x, y, z, depth, T (of the particles given)."""
        out = []
        for line, idx in (("axis", self.axis(t)), ("surface", self.surface)):
            for i in idx:
                out.append((tau, t, line, x[i, 0], x[i, 1], x[i, 2], self.depth[i], T[i]))
        return out
