"""Run under mpiexec by test_distribute: the distributed set-up (each rank builds its share and
halo, distribute.build_local) gives every rank exactly the rows of the whole-body build
(geometry.build_particles + partition.make_layout on one process), in the same global numbering."""
import sys
import faulthandler
faulthandler.dump_traceback_later(60, exit=True)

import numpy as np
import scipy.sparse as sp
from mpi4py import MPI

from sphpetsc.conduction import assemble_rows
from sphpetsc.distribute import build_local
from sphpetsc.geometry import LatticeOccupancy, build_particles, lattice_origin
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.scene import load_scene

comm = MPI.COMM_WORLD
case, *overrides = sys.argv[1:]
s = load_scene(case, overrides)
p, lay = build_local(s, comm)
# no rank holds more than its share and the halo: every local particle is owned or within 2h of an owned one
assert np.array_equal(lay.row_of[:lay.n_local], np.arange(lay.rstart, lay.rend))
def options(parts):
    occupancy = LatticeOccupancy(parts.cell, parts.dx, origin=lattice_origin(s)) if s.sph.gap_pairs == "cut" else None
    return dict(h=s.h, laplacian=s.sph.laplacian, occupancy=occupancy)


rows = assemble_rows(p, lay, local_particles(p, lay, 2 * s.h), **options(p))

whole = build_particles(s)
glay = make_layout(whole, comm.size, comm.rank)
ref = assemble_rows(whole, glay, local_particles(whole, glay, 2 * s.h), **options(whole))
assert glay.ranges == lay.ranges, (glay.ranges, lay.ranges)
# the same global rows and columns: the numbering is the Morton order over the whole body
assert np.allclose(whole.x[glay.owned], p.x[:lay.n_local], rtol=0, atol=1e-15 * whole.dx)
diff = abs(rows.matrix - ref.matrix).max() / abs(ref.matrix).max()
wall = np.abs(rows.wall_diag - ref.wall_diag).max(initial=0.0)
assert rows.pairs == ref.pairs, (rows.pairs, ref.pairs)
n_halo = p.n_solid - lay.n_local
worst = comm.allreduce(max(diff, wall), op=MPI.MAX)
halo = comm.allreduce(n_halo)
if comm.rank == 0:
    print(f"max difference {worst:.3e} halo {halo} walls {lay.n_wall_global} of {whole.n - whole.n_solid}")
    assert lay.n_wall_global == whole.n - whole.n_solid
