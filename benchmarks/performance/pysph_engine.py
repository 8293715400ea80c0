"""The same conduction problem in PySPH (PyPI ``pysph``), for the per-step comparison.

Same particles (sphpetsc's solid lattice + the wall particles at T_wall = 0, walls not updated),
same h, same kernel, same source, explicit Euler:

    dT_a/dt = 1/(rho_a c_a) sum_b (m_b/rho_b) (k_a + k_b) F_ab (T_a - T_b) + q_a,
    F_ab = (dW/dr)/r,

PySPH's ``WendlandQuintic`` in 3-D is Wendland C2, W = 21/(16 pi h^3) (1 - q/2)^4 (2q + 1), with
support 2h (``radius_scale = 2``): exactly sphpetsc's kernel.  Its gradient is
DWIJ = (dW/dr)/r XIJ, so F_ab = DWIJ.XIJ / |XIJ|^2 (zero for the particle itself, where PySPH's
gradient is zero and T_a - T_b = 0 anyway).

Two integrators are timed:
* ``default``: PySPH's own ``EulerIntegrator``: neighbours re-binned every step (what a PySPH
  user gets out of the box);
* ``static``: the particles never move, so the neighbour lists are built once and reused
  (``compute_accelerations(update_nnps=False)``, the NNPS cache on): PySPH's best case.
"""

from __future__ import annotations

import numpy as np

IMPORT_ERROR = None
try:
    from pysph.base.kernels import WendlandQuintic
    from pysph.base.nnps import LinkedListNNPS
    from pysph.base.utils import get_particle_array
    from pysph.sph.acceleration_eval import make_acceleration_evals
    from pysph.sph.equation import Group
    from pysph.sph.integrator import EulerIntegrator
    from pysph.sph.sph_compiler import SPHCompiler

    from .pysph_equations import (ClearyMonaghanConduction, StaticEulerIntegrator,
                                  TemperatureEulerStep)
except Exception as exc:                                    # noqa: BLE001 - reported, not hidden
    IMPORT_ERROR = f"{type(exc).__name__}: {exc}"


def available():
    return IMPORT_ERROR is None


class PySPHConduction:
    """PySPH on sphpetsc's particles; temperatures exchanged in sphpetsc's row order."""

    def __init__(self, particles, layout, *, h, q_rows, dt, integrator="default"):
        if IMPORT_ERROR is not None:
            raise RuntimeError(f"PySPH is not importable: {IMPORT_ERROR}")
        self.layout, self.dt, self.kind = layout, dt, integrator
        n_solid = particles.n_solid
        self.n_solid, self.n_wall = n_solid, particles.n - n_solid
        q_id = np.zeros(n_solid)
        q_id[layout.order] = q_rows                    # row order -> particle id order
        m = particles.rho * particles.volume

        def arr(name, sl, **extra):
            x = particles.x[sl]
            return get_particle_array(name=name, x=x[:, 0].copy(), y=x[:, 1].copy(), z=x[:, 2].copy(),
                                      m=m[sl].copy(), rho=particles.rho[sl].copy(),
                                      h=np.full(x.shape[0], h), k=particles.k[sl].copy(),
                                      cp=particles.cp[sl].copy(), T=np.zeros(x.shape[0]),
                                      aT=np.zeros(x.shape[0]), **extra)
        self.solid = arr("solid", slice(0, n_solid), q=q_id)
        arrays = [self.solid]
        sources = ["solid"]
        if self.n_wall:
            self.wall = arr("wall", slice(n_solid, particles.n), q=np.zeros(self.n_wall))
            arrays.append(self.wall)
            sources.append("wall")
        kernel = WendlandQuintic(dim=3)
        equations = [Group(equations=[ClearyMonaghanConduction(dest="solid", sources=sources)])]
        step = TemperatureEulerStep()
        self.integrator = (StaticEulerIntegrator(solid=step) if integrator == "static"
                           else EulerIntegrator(solid=step))
        evals = make_acceleration_evals(arrays, equations, kernel, "serial")
        SPHCompiler(evals, self.integrator).compile()
        self.nnps = LinkedListNNPS(dim=3, particles=arrays, radius_scale=kernel.radius_scale,
                                   cache=True)
        for ae in evals:
            ae.set_nnps(self.nnps)
        self.integrator.set_nnps(self.nnps)
        self.integrator.set_fixed_h(True)
        self.integrator.set_post_stage_callback(lambda t, dt, stage: None)
        self.t = 0.0
        self.steps = 0

    def reset(self):
        self.solid.T[:] = 0.0
        self.solid.aT[:] = 0.0
        self.t, self.steps = 0.0, 0

    def step(self, n: int):
        integ, dt = self.integrator, self.dt
        for _ in range(n):
            integ.step(self.t, dt)
            self.t += dt
            self.steps += 1

    def temperatures_rows(self) -> np.ndarray:
        return np.asarray(self.solid.T)[self.layout.order]

    def describe(self) -> dict:
        import pysph
        return {"pysph_version": getattr(pysph, "__version__", "?"), "integrator": self.kind,
                "solid_particles": self.n_solid, "wall_particles": self.n_wall}
