"""The conduction operator as a PETSc AIJ matrix, built from the row blocks with one copy only.

PETSc's MPIAIJ stores a rank's rows as two CSR blocks: the diagonal block (columns this rank owns,
numbered locally) and the off-diagonal block (the other columns).  Each chunk of rows from
conduction.row_blocks is scaled (explicit form A = M^-1 L), split into these two blocks and
appended to growing arrays, which PETSc then uses in place (MatCreateMPIAIJWithSplitArrays,
MatCreateSeqAIJWithArrays on one rank: no copy; petsc4py keeps the arrays alive with the Mat).
So only one copy of the operator exists at any time, plus the chunk being built: the 1e6-particle
case needs 12 bytes per stored entry and not twice that (issue 7).  The Gershgorin bound of the
stability estimate is taken from the chunks on the way, so the matrix is never read back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from petsc4py import PETSc

from .errors import SceneError
from .stability import gershgorin_local


@dataclass
class Operator:
    mat: PETSc.Mat
    scaled: bool              # True: mat = M^-1 L (explicit form); False: mat = L
    gershgorin: float         # max over this rank's rows of sum_b |(M^-1 L)_ab|
    wall_diag: np.ndarray     # (n_local,) wall coupling of each row, W/K (zero without walls)
    pairs: int                # neighbour pairs seen by this rank's rows
    wall_source: np.ndarray | None = None   # (n_local,) the constant power the held walls put into each row, W
    ghost_columns: int = 0    # distinct columns of other ranks in these rows: the values a MatMult receives
    # PETSc's own storage of the Mat (the arrays it was created on, no copy; matmult.py reads them):
    # the diagonal block (ia, ja local, a) and the off-diagonal block, whose column indices PETSc
    # renumbers in place into positions in ``ghosts``, the sorted global ids of those columns
    diag_csr: tuple = ()
    off_csr: tuple | None = None
    ghosts: np.ndarray | None = None


class _Growing:
    """A 1-D array appended to in place; ndarray.resize reallocates (no second buffer alive for the
    large, mmap-backed arrays) and trims the slack at the end."""

    def __init__(self, dtype):
        self.array = np.empty(0, dtype)
        self.size = 0

    def extend(self, values, expected_total):
        need = self.size + values.size
        if need > self.array.size:
            self.array.resize(max(need, int(expected_total)), refcheck=False)
        self.array[self.size:need] = values
        self.size = need

    def finish(self):
        self.array.resize(self.size, refcheck=False)
        return self.array


def petsc_operator(comm, layout, blocks, heat_capacity: np.ndarray, *, scaled: bool) -> Operator:
    """Stream ``blocks`` (conduction.RowBlock, in row order) into PETSc's split AIJ storage.

    ``heat_capacity``: m c per owned row (J/K); the rows are divided by it when ``scaled``."""
    n_local, n_global, rstart, rend = layout.n_local, layout.n_global, layout.rstart, layout.rend
    itype = PETSc.IntType
    diag_ptr = np.zeros(n_local + 1, itype)
    off_ptr = np.zeros(n_local + 1, itype)
    diag_cols, diag_vals = _Growing(itype), _Growing(np.float64)
    off_cols, off_vals = _Growing(itype), _Growing(np.float64)
    wall_diag = np.zeros(n_local)
    wall_source = None
    gershgorin, pairs = 0.0, 0
    for block in blocks:
        a, b, csr = block.start, block.stop, block.matrix
        counts = np.diff(csr.indptr)
        if scaled:
            csr.data *= np.repeat(1.0 / heat_capacity[a:b], counts)
        row_capacity = None if scaled else heat_capacity[a:b]
        gershgorin = max(gershgorin, gershgorin_local(csr.indptr, csr.data, row_capacity))
        own = (csr.indices >= rstart) & (csr.indices < rend)
        row = np.repeat(np.arange(b - a), counts)
        # grow to this chunk's density extrapolated over the rows still to come (2 % slack)
        per_row = 1.02 * (n_local - a) / (b - a)
        n_own = int(own.sum())
        diag_cols.extend((csr.indices[own] - rstart).astype(itype), diag_cols.size + per_row * n_own)
        diag_vals.extend(csr.data[own], diag_vals.size + per_row * n_own)
        off = ~own
        off_cols.extend(csr.indices[off].astype(itype), off_cols.size + per_row * (csr.nnz - n_own))
        off_vals.extend(csr.data[off], off_vals.size + per_row * (csr.nnz - n_own))
        diag_ptr[a + 1:b + 1] = np.bincount(row[own], minlength=b - a)
        off_ptr[a + 1:b + 1] = np.bincount(row[off], minlength=b - a)
        wall_diag[a:b] = block.wall_diag
        if block.wall_source is not None:
            if wall_source is None:
                wall_source = np.zeros(n_local)
            wall_source[a:b] = block.wall_source
        pairs += block.pairs
        del csr, block, own, off, row
    if np.iinfo(itype).max < int(diag_ptr.sum()) + int(off_ptr.sum()):
        raise SceneError(f"particles.per_side: this rank's {n_local} rows store {int(diag_ptr.sum() + off_ptr.sum())} "
                         f"entries, more than PETSc's {np.dtype(itype).itemsize * 8}-bit indices hold; run on more ranks")
    np.cumsum(diag_ptr, out=diag_ptr)
    np.cumsum(off_ptr, out=off_ptr)
    diag = (diag_ptr, diag_cols.finish(), diag_vals.finish())
    off = (off_ptr, off_cols.finish(), off_vals.finish())
    ghosts = np.unique(off[1]) if off[1].size else np.zeros(0, itype)
    size = ((n_local, n_global), (n_local, n_global))
    if comm.size == 1:
        mat = PETSc.Mat().createAIJWithArrays(size=size, csr=diag, comm=comm)
    else:
        mat = PETSc.Mat().createAIJWithArrays(size=size, csr=(diag, off), comm=comm)
    mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
    return Operator(mat=mat, scaled=scaled, gershgorin=gershgorin, wall_diag=wall_diag, pairs=pairs,
                    wall_source=wall_source, ghost_columns=int(ghosts.size), diag_csr=diag,
                    off_csr=off if comm.size > 1 else None, ghosts=ghosts)
