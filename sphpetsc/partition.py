"""Ordering and ownership over the whole body held by one process: a Morton (Z-order) curve over
the solid particles, split into one contiguous block of rows per rank, and the halo a rank needs to
build its own rows (tests and studies that emulate ranks).  A run builds only each rank's share with
the same global ids (distribute.py), its PETSc rows numbered x fastest inside each rank instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _spread_bits(v):
    """Insert two zero bits between the low 21 bits of v (for 3-D interleaving)."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


def morton_order(cells: np.ndarray, cell_size: float) -> np.ndarray:
    """Permutation that sorts lattice cell centres along the Z-order curve of the lattice (the
    order of distribute.build_local's global ids; its rows run x fastest inside a rank)."""
    q = np.rint((cells - cells.min(axis=0)) / cell_size).astype(np.int64)
    key = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | (_spread_bits(q[:, 2]) << np.uint64(2))
    return np.argsort(key, kind="stable")


@dataclass(frozen=True)
class Layout:
    """Row numbering of the solid particles and this rank's share of it."""
    order: np.ndarray        # order[row] = solid particle index (id)
    row_of: np.ndarray       # row_of[id] = global row (solid particles), -1 for walls
    ranges: tuple            # ((start, end), ...) per rank
    rank: int

    @property
    def rstart(self) -> int:
        return self.ranges[self.rank][0]

    @property
    def rend(self) -> int:
        return self.ranges[self.rank][1]

    @property
    def n_local(self) -> int:
        return self.rend - self.rstart

    @property
    def n_global(self) -> int:
        return self.order.size

    @property
    def owned(self) -> np.ndarray:
        """Indices into the Particles arrays of this rank's rows, in row order."""
        return self.order[self.rstart:self.rend]

    @property
    def owned_ids(self) -> np.ndarray:
        """The global ids of this rank's rows (what output files and merges key on), in row order."""
        return self.order[self.rstart:self.rend]

    @property
    def n_wall_global(self) -> int:
        return int(np.count_nonzero(self.row_of < 0))

    @property
    def is_local(self) -> bool:
        """False: the Particles hold the whole body (distribute.LocalLayout: only this rank's share)."""
        return False


def make_layout(particles, size: int, rank: int) -> Layout:
    n_solid = particles.n_solid
    order = morton_order(particles.cell[:n_solid], particles.dx)
    bounds = np.linspace(0, n_solid, size + 1).round().astype(np.int64)
    ranges = tuple((int(bounds[r]), int(bounds[r + 1])) for r in range(size))
    row_of = np.full(particles.n, -1, dtype=np.int64)
    row_of[order] = np.arange(n_solid)
    return Layout(order=order, row_of=row_of, ranges=ranges, rank=rank)


def local_particles(particles, layout: Layout, radius: float) -> np.ndarray:
    """Ids of the owned particles followed by the halo: every other particle (solid or wall)
    within ``radius`` of the owned particles' bounding box.  With a distribute.LocalLayout the
    particles are already the owned ones and their halo: all of them."""
    if layout.is_local:
        return np.arange(particles.n)
    owned = layout.owned
    if owned.size == 0:
        return owned
    lo = particles.x[owned].min(axis=0) - radius
    hi = particles.x[owned].max(axis=0) + radius
    near = np.all((particles.x >= lo) & (particles.x <= hi), axis=1)
    near[owned] = False
    return np.concatenate([owned, np.flatnonzero(near)])
