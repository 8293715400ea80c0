"""Run under mpiexec by test_petsc_operator: the streamed PETSc operator of every rank against the
scipy rows of the same rank (both forms), and its Gershgorin bound and wall coupling."""
import sys

import numpy as np
import scipy.sparse as sp
from mpi4py import MPI

from sphpetsc.conduction import assemble_rows, row_blocks
from sphpetsc.geometry import build_particles, free_planes
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.petsc_operator import petsc_operator
from sphpetsc.scene import load_scene
from sphpetsc.treatments import MirrorPlanes, NoTreatment

comm = MPI.COMM_WORLD
case, *overrides = sys.argv[1:]
s = load_scene(case, overrides)
p = build_particles(s)
lay = make_layout(p, comm.size, comm.rank)
ids = local_particles(p, lay, 2 * s.h)
treatment = MirrorPlanes(tuple(free_planes(s))) if s.sph.surface_treatment == "mirror" else NoTreatment()
options = dict(h=s.h, treatment=treatment)
ref = assemble_rows(p, lay, ids, **options)
cap = p.heat_capacity[lay.owned]
worst = 0.0
for scaled in (True, False):
    op = petsc_operator(comm, lay, row_blocks(p, lay, ids, **options), cap, scaled=scaled)
    ia, ja, va = op.mat.getValuesCSR()
    got = sp.csr_matrix((va, ja, ia), shape=ref.matrix.shape)
    want = sp.diags(1 / cap) @ ref.matrix if scaled else ref.matrix
    scale = abs(want).max()
    worst = max(worst, abs(got - want).max() / scale)
    gersh = abs(sp.diags(1 / cap) @ ref.matrix).sum(axis=1).max()
    worst = max(worst, abs(op.gershgorin - gersh) / gersh)
    worst = max(worst, np.abs(op.wall_diag - ref.wall_diag).max() / max(1e-300, np.abs(ref.wall_diag).max(initial=1.0)))
    assert op.pairs == ref.pairs
    assert op.mat.getOwnershipRange() == (lay.rstart, lay.rend)
worst = comm.allreduce(worst, op=MPI.MAX)
if comm.rank == 0:
    print(f"max relative difference {worst:.3e}")
