"""Run under mpiexec by tests/test_fused_euler.py: the fused Euler step against TSEULER with the
same compiled product on several ranks, from a warm body (the wall rows carry power): rows ended in
the off-diagonal pass, the audit's wall power summed in the passes that end its rows (per side 13:
no row patterns, every row ended by the gather loop's off-diagonal pass; 21: the pattern loop, the
rows with other ranks' columns deferred to the row pass).  Prints
'@@ <T equal> <max rel T diff> <rel wall-energy diff> <steps fused> <steps TSEULER> <wall energy>'."""
import sys

import numpy as np
import petsc4py

petsc4py.init(sys.argv[:1])
from mpi4py import MPI  # noqa: E402

from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.simulation import make_stepper, set_up  # noqa: E402

comm = MPI.COMM_WORLD
sim = set_up(load_scene("static-cuboid", [f"particles.per_side={int(sys.argv[1])}", "sph.surface_treatment='mirror'",
                                          "sph.laplacian='fourth_order'"]), ts_type="euler", comm=comm)
steppers = []
for fuse in (True, False):
    st = make_stepper(sim.scene, sim.problem, sim.heat_capacity, "euler", sim.dt, comm, fuse_euler=fuse)
    T = sim.heat_capacity.duplicate()      # a warm body: the wall rows carry power from the start
    T.setArray(100.0 + np.random.default_rng(comm.rank).random(T.getLocalSize()))
    st.temperature_bound = lambda state: 1e3          # (the energy the warm start holds is not counted)
    st.start(T)
    st.advance_to(9.6 * sim.dt)
    steppers.append(st)
fused, plain = steppers
assert fused.step_kind == "fused-euler" and plain.step_kind == "petsc", (fused.step_reason, plain.step_reason)
a, b = fused.u.getArray(readonly=True), plain.u.getArray(readonly=True)
equal = comm.allreduce(int(np.array_equal(a, b)), op=MPI.MIN) == 1
scale = comm.allreduce(float(np.max(np.abs(b))), op=MPI.MAX)
diff = comm.allreduce(float(np.max(np.abs(a - b))), op=MPI.MAX) / scale
wall = abs(fused.state.boundary_J - plain.state.boundary_J) / abs(plain.state.boundary_J)
if comm.rank == 0:
    print(f"@@ {equal} {diff:.3e} {wall:.3e} {fused.state.step} {plain.state.step} {plain.state.boundary_J:.6e}", flush=True)
