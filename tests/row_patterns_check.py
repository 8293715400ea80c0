"""Run under mpiexec by tests/test_row_patterns.py: on several ranks the pattern loop with the
off-diagonal pass over that block's non-empty rows gives PETSc's MatMult to round-off, and
mult(x, y, plus=q) equals the product followed by VecAXPY(1, q) bit for bit (the source deferred to
the off-diagonal pass on the rows next to another rank's)."""
import sys

import numpy as np
import petsc4py

petsc4py.init(sys.argv[:1])
from mpi4py import MPI  # noqa: E402

from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.simulation import set_up  # noqa: E402

comm = MPI.COMM_WORLD
sim = set_up(load_scene("static-cuboid", ["particles.per_side=30"]), ts_type="euler", comm=comm)
product = sim.stepper.matmult.product
mat = sim.problem.operator.mat
assert product.patterns is not None and product.off_rows is not None
x, y, ref, q, fused = (mat.createVecRight(), mat.createVecLeft(), mat.createVecLeft(), mat.createVecLeft(),
                       mat.createVecLeft())
ids = np.asarray(sim.layout.owned_ids)
x.setArray(np.sin(ids * 0.37) + 1.0)
q.setArray(np.cos(ids * 0.11) * 1e3)
mat.mult(x, ref)
product.mult(x, y)
scale = comm.allreduce(float(np.max(np.abs(ref.getArray()))), op=MPI.MAX)
diff = comm.allreduce(float(np.max(np.abs(y.getArray() - ref.getArray()))), op=MPI.MAX) / scale
product.mult(x, fused, plus=q)
y.axpy(1.0, q)
same = comm.allreduce(int(np.array_equal(fused.getArray(), y.getArray())), op=MPI.MIN)
share = comm.allreduce(product.off_rows.size / product.diag.rows, op=MPI.MAX)
if comm.rank == 0:
    print(f"@@ {diff!r} {same} {share!r} {product.patterns.specialised_share!r}")
