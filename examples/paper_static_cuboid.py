"""The paper's first validation (SPHERIC 2018, section III.A) on the public API, top to bottom:
a static Gaussian beam heats a cuboid whose sides and bottom are held at T = 0; the SPH surface
temperature is compared with the analytic semi-infinite-body solution by eq. 10.

    python examples/paper_static_cuboid.py [PER_SIDE] [END_TAU]       (default 31 per side, tau 1)
    mpirun -n 2 python examples/paper_static_cuboid.py
"""

import sys

import petsc4py

petsc4py.init(sys.argv[:1])
from mpi4py import MPI  # noqa: E402

from sphpetsc import reference  # noqa: E402
from sphpetsc.march import march  # noqa: E402
from sphpetsc.observers import AnalyticError, Snapshots  # noqa: E402
from sphpetsc.probes import column_at  # noqa: E402
from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.simulation import set_up  # noqa: E402
from sphpetsc.views import gather_rows, gather_views  # noqa: E402

per_side = int(sys.argv[1]) if len(sys.argv) > 1 else 31
end_tau = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
comm = MPI.COMM_WORLD
say = print if comm.rank == 0 else (lambda *a: None)

# 1. The scene: the paper's Table I data (k, cp, rho, alpha, P, w0), a 1e-4 x 1e-4 x 5e-5 m cuboid.
scene = load_scene("static-cuboid", [f"particles.per_side={per_side}", f"run.end_tau={end_tau}",
                                     "run.output_every_tau=0.2"])
say(f"dx = {scene.dx:.3g} m, h = {scene.h:.3g} m ({scene.sph.surface_treatment} surface, "
    f"{scene.sph.laplacian} Laplacian), D = {scene.material.diffusivity:g} m^2/s")

# 2-3. Particles on the cells' centres, wall layers on the Dirichlet faces, the conduction operator
# as a PETSc matrix (rows split over the ranks), the beam's deposition, and the explicit Euler stepper.
sim = set_up(scene, ts_type="euler", comm=comm)
say(f"{sim.layout.n_global} particles + {sim.layout.n_wall_global} wall particles; "
    f"dt = {sim.dt:.3g} s, explicit limit {sim.bound.dt_stable:.3g} s")

# 4. Step to every output time; the observers see each rank's own rows and reduce over the ranks.
observers = [AnalyticError(scene, sim.views, sim.particles.dx), Snapshots()]
result = march(sim, observers, say=lambda *a: None, interrupted=lambda: False)
if result.failure is not None:
    raise SystemExit(f"stopped: {result.failure}")

# 5. Eq. 10 against the analytic solution over the top layer within 3 w0 of the spot, and the beam
# centre: for this look-up the whole body is gathered on rank 0 (views and T in particle-id order).
error, snapshots = observers[0], observers[1].snapshots
tau, t, T_rows = snapshots[-1]
views = gather_views(comm, sim.views)
T = gather_rows(comm, sim.views.ids, T_rows, sim.views.n_global)
if comm.rank == 0:
    for tau_k, err in error.by_tau.items():
        say(f"tau {tau_k:>4}: eq. 10 surface error {err:6.3f} %")
    top = column_at(views.cell, views.depth, 0.0, 0.0, sim.particles.dx)[0]   # under the spot
    centre = reference.analytic_field(scene, views.x[[top]], views.depth[[top]], t)[0]
    say(f"beam centre (top particle) at tau {tau:g}: SPH {T[top]:.2f} K, analytic {centre:.2f} K")
