"""Run under mpiexec by test_distribute: the distributed set-up (each rank builds its share and
halo, distribute.build_local) gives every rank exactly the rows of the whole-body build
(geometry.build_particles + partition.make_layout on one process) by global id: the ids are the
whole body's Morton order (make_layout's rows), while the rows of a rank run x fastest (then y,
then z), so the two matrices are compared after renumbering rows and columns by id."""
import sys
import faulthandler
faulthandler.dump_traceback_later(60, exit=True)

import numpy as np
import scipy.sparse as sp
from mpi4py import MPI

from sphpetsc.conduction import assemble_rows
from sphpetsc.distribute import build_local, morton_keys
from sphpetsc.geometry import LatticeOccupancy, build_particles, lattice_origin
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.scene import load_scene

comm = MPI.COMM_WORLD
case, *overrides = sys.argv[1:]
s = load_scene(case, overrides)
p, lay = build_local(s, comm)
# no rank holds more than its share and the halo: every local particle is owned or within 2h of an owned one
assert np.array_equal(lay.row_of[:lay.n_local], np.arange(lay.rstart, lay.rend))
# (a) the owned rows run x fastest, then y, then z (lattice coordinates of the whole body)
origin = np.empty(3)
comm.Allreduce(p.cell[:lay.n_local].min(axis=0, initial=np.inf), origin, op=MPI.MIN)
q = np.rint((p.cell[:lay.n_local] - origin) / s.dx).astype(np.int64)
assert np.array_equal(np.lexsort((q[:, 0], q[:, 1], q[:, 2])), np.arange(lay.n_local))
# (b) the ids: a permutation of rstart..rend-1, each the cell's place in the rank's Morton order
ids = np.asarray(lay.owned_ids)
assert np.array_equal(np.sort(ids), np.arange(lay.rstart, lay.rend))
assert np.array_equal(ids[np.argsort(morton_keys(q))], np.arange(lay.rstart, lay.rend))
id_of_row = np.concatenate(comm.allgather(ids))         # global row -> global id (a test may hold N)
def options(parts):
    occupancy = LatticeOccupancy(parts.cell, parts.dx, origin=lattice_origin(s)) if s.sph.gap_pairs == "cut" else None
    return dict(h=s.h, laplacian=s.sph.laplacian, occupancy=occupancy)


rows = assemble_rows(p, lay, local_particles(p, lay, 2 * s.h), **options(p))

whole = build_particles(s)
glay = make_layout(whole, comm.size, comm.rank)
ref = assemble_rows(whole, glay, local_particles(whole, glay, 2 * s.h), **options(whole))
assert glay.ranges == lay.ranges, (glay.ranges, lay.ranges)
# the ids are make_layout's rows (the Morton order over the whole body), the owned and the halo
# (a halo particle's row is its owner's, which maps to its id)
assert np.allclose(whole.x[glay.order[ids]], p.x[:lay.n_local], rtol=0, atol=1e-15 * whole.dx)
solid = lay.row_of >= 0
assert np.allclose(whole.x[glay.order[id_of_row[lay.row_of[solid]]]], p.x[solid], rtol=0, atol=1e-15 * whole.dx)
# the matrix renumbered by id: row i holds id ids[i], column c id id_of_row[c]
coo = rows.matrix.tocoo()
by_id = sp.csr_matrix((coo.data, (ids[coo.row] - lay.rstart, id_of_row[coo.col])), shape=coo.shape)
wall_by_id = np.empty_like(rows.wall_diag)
wall_by_id[ids - lay.rstart] = rows.wall_diag
diff = abs(by_id - ref.matrix).max() / abs(ref.matrix).max()
wall = np.abs(wall_by_id - ref.wall_diag).max(initial=0.0)
assert rows.pairs == ref.pairs, (rows.pairs, ref.pairs)
n_halo = p.n_solid - lay.n_local
worst = comm.allreduce(max(diff, wall), op=MPI.MAX)
halo = comm.allreduce(n_halo)
if comm.rank == 0:
    print(f"max difference {worst:.3e} halo {halo} walls {lay.n_wall_global} of {whole.n - whole.n_solid}")
    assert lay.n_wall_global == whole.n - whole.n_solid
