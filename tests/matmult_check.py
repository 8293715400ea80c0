"""Run under mpiexec by tests/test_matmult.py: the compiled product on a matrix whose rank 0 has no
columns of other ranks while rank 1 has (the ghost scatter is collective: it must not hang or skip),
against PETSc's MatMult on the same arrays."""
import sys

import numpy as np
import petsc4py

petsc4py.init(sys.argv[:1])
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from sphpetsc.matmult import CompiledProduct, library  # noqa: E402

comm = MPI.COMM_WORLD
rank, n = comm.rank, 5
rstart, N = rank * n, comm.size * n
itype = PETSc.IntType
rng = np.random.default_rng(rank)
di, dj, dv, oi, oj, ov = [0], [], [], [0], [], []
for i in range(rstart, rstart + n):
    # rank 0: a chain inside its rows; the others also couple to the previous rank's last rows
    for j in (i - 7, i - 6, i - 1, i, i + 1):
        if 0 <= j < N and (rank > 0 or j < rstart + n):
            if rstart <= j < rstart + n:
                dj.append(j - rstart)
                dv.append(rng.standard_normal())
            elif j < rstart:
                oj.append(j)
                ov.append(rng.standard_normal())
    di.append(len(dj))
    oi.append(len(oj))
diag = (np.array(di, itype), np.array(dj, itype), np.array(dv))
off = (np.array(oi, itype), np.array(oj, itype), np.array(ov, dtype=float))
ghosts = np.unique(off[1]) if off[1].size else np.zeros(0, itype)
mat = PETSc.Mat().createAIJWithArrays(size=((n, N), (n, N)), csr=(diag, off), comm=comm)
worst = 0.0
for kernel in library()[1]["kernels"]:
    product = CompiledProduct(mat, diag, off, ghosts, kernel)
    x, y, ref = mat.createVecRight(), mat.createVecLeft(), mat.createVecLeft()
    x.setArray(np.cos(np.arange(rstart, rstart + n)))
    mat.mult(x, ref)
    product.mult(x, y)
    worst = max(worst, float(np.max(np.abs(y.getArray() - ref.getArray()))))
worst = comm.allreduce(worst, op=MPI.MAX)
no_ghosts = comm.allgather(off[1].size == 0)
if rank == 0:
    print(f"@@ {worst!r} {no_ghosts[0]} {sum(no_ghosts)}")
