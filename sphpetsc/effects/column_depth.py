"""The beam through the gaps of a powder bed: the optical depth of each cell along its lattice column.

Along a vertical beam column the light meets solid, leaves it, crosses a gap and may meet the next
sphere; Beer-Lambert absorption acts only along the solid parts.  On the lattice a column is a stack
of cells, solid or not, so the optical depth of a cell is dx times the number of solid cells above
it in its column, plus half a cell to its centre.  The deposition's cell integral
exp(-alpha (d - dx/2)) - exp(-alpha (d + dx/2)) then telescopes down each column to
1 - exp(-alpha * (its solid length)): what a sphere lets through reaches the one below, and the
column's total is exact on the lattice with no detection and no normalisation.  The lattice's
staircase against the exact sphere union is measured by absorption_spheres.py (README).
"""

from __future__ import annotations

import numpy as np

from ..gathers import gather_owned, lattice_nodes
from ..laser import BeamEntry
from .base import Effect


def column_optical_depth(cell: np.ndarray, dx: float) -> np.ndarray:
    """(n,) optical depth of each cell centre: (solid cells above it in its column + 1/2) dx."""
    key = np.round((cell[:, :2] - cell[:, :2].min(axis=0)) / dx).astype(np.int64)
    column = key[:, 0] * (key[:, 1].max() + 1) + key[:, 1]
    order = np.lexsort((-cell[:, 2], column))          # by column, top first
    first = np.r_[True, column[order][1:] != column[order][:-1]]
    start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
    above = np.empty(len(order), dtype=np.int64)
    above[order] = np.arange(len(order)) - start
    return (above + 0.5) * dx


class ColumnDepth(Effect):
    name = "depth_column"

    @staticmethod
    def active(scene):
        return (scene.has_laser and scene.geometry.shape == "powder_layer"
                and scene.laser.depth in ("auto", "column"))

    def provides(self, scene):
        return ("entry",)

    def build(self, ctx):
        parts, lay = ctx.particles, ctx.layout
        # a column crosses the ranks: its depths are counted over the whole bed's cells (gathered,
        # 24 bytes per cell; the powder layer is built whole on every rank anyway, distribute.py)
        cell = parts.cell[ctx.owned]
        depth = column_optical_depth(gather_owned(ctx.comm, lay, cell), parts.dx)[lay.rstart:lay.rend]
        nodes = tuple(lattice_nodes(cell[:, a], parts.dx, ctx.comm) for a in (0, 1))
        return {"entry": BeamEntry(depth=depth, lateral=cell[:, :2].copy(), nodes=nodes)}
