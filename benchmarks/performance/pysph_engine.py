"""The same conduction problem in PySPH (PyPI ``pysph``), for the per-step comparison.

Same particles (sphpetsc's solid lattice + the wall particles at T_wall = 0, walls not updated),
same h, same kernel, same source, explicit Euler:

    dT_a/dt = 1/(rho_a c_a) sum_b (m_b/rho_b) (k_a + k_b) F_ab (T_a - T_b) + q_a,
    F_ab = (dW/dr)/r,

PySPH's ``WendlandQuintic`` in 3-D is Wendland C2, W = 21/(16 pi h^3) (1 - q/2)^4 (2q + 1), with
support 2h (``radius_scale = 2``): exactly sphpetsc's kernel.  Its gradient is
DWIJ = (dW/dr)/r XIJ, so F_ab = DWIJ.XIJ / |XIJ|^2 (zero for the particle itself, where PySPH's
gradient is zero and T_a - T_b = 0 anyway).

The PySPH paths timed (PATHS):
* ``evaluator``: ``pysph.tools.sph_evaluator.SPHEvaluator`` on two groups, the conduction
  equation and then an explicit Euler update (EulerUpdate), so that one compiled call is a
  whole step; the neighbour lists are found once (the NNPS cache) and reused, as the particles
  never move.  No integrator, no Python per particle: PySPH at its fastest for this step.
* ``evaluator_rebin``: the same, but the neighbours re-binned and searched again before every
  step (``SPHEvaluator.update()``), as a PySPH user does for particles that move.
* ``static``: PySPH's ``Integrator`` (StaticEulerIntegrator: ``compute_accelerations`` without
  an NNPS update, then the Euler stage): the same work as ``evaluator`` plus the integrator's
  Python-level step (measured negligible: the time is in the compiled acceleration loop);
* ``default``: PySPH's own ``EulerIntegrator``: neighbours re-binned every step (what a PySPH
  user gets out of the box).

Why PySPH is slower per step than one MatMult: its generated loop recomputes, for every pair
and every step, the distance (a square root), the kernel gradient (divisions by h and r) and
the conduction factor (two more divisions), and accumulates into d_aT[d_idx] through memory
(the generated C++ calls the inline kernel and equation functions directly); the matrix holds
those factors once, so our step is one pass of 12 bytes per pair.
The generated code is compiled with compyle's ``-O3`` on top of Python's own CFLAGS, without
OpenMP (1 process against 1 process); ``CFLAGS`` in the environment reaches that compile too.
"""

from __future__ import annotations

import os
import sysconfig

import numpy as np

IMPORT_ERROR = None
try:
    import compyle
    import pysph
    from compyle.config import get_config
    from pysph.base.kernels import WendlandQuintic
    from pysph.base.nnps import LinkedListNNPS
    from pysph.base.utils import get_particle_array
    from pysph.sph.acceleration_eval import make_acceleration_evals
    from pysph.sph.equation import Group
    from pysph.sph.integrator import EulerIntegrator
    from pysph.sph.sph_compiler import SPHCompiler

    from pysph.tools.sph_evaluator import SPHEvaluator

    from .pysph_equations import (ClearyMonaghanConduction, EulerUpdate, StaticEulerIntegrator,
                                  TemperatureEulerStep)
except Exception as exc:                                    # noqa: BLE001 - reported, not hidden
    IMPORT_ERROR = f"{type(exc).__name__}: {exc}"


PATHS = {
    "evaluator": "pysph.tools.sph_evaluator.SPHEvaluator, one compiled call per step (conduction group, "
                 "then an explicit Euler update group); neighbour lists found once and reused (NNPS cache): "
                 "the particles do not move; no integrator",
    "evaluator_rebin": "the same SPHEvaluator with the neighbours re-binned and searched again every step "
                       "(SPHEvaluator.update(), then evaluate())",
    "static": "PySPH's Integrator (StaticEulerIntegrator: compute_accelerations without an NNPS update, then "
              "the Euler stage); neighbour lists found once",
    "default": "PySPH's EulerIntegrator: neighbours re-binned and searched every step",
}


def available():
    return IMPORT_ERROR is None


class PySPHConduction:
    """PySPH on sphpetsc's particles; temperatures exchanged in sphpetsc's row order.
    ``integrator``: one of PATHS."""

    def __init__(self, particles, layout, *, h, q_rows, dt, integrator="default"):
        if IMPORT_ERROR is not None:
            raise RuntimeError(f"PySPH is not importable: {IMPORT_ERROR}")
        if integrator not in PATHS:
            raise ValueError(f"unknown PySPH path {integrator!r}; one of {sorted(PATHS)}")
        self.layout, self.dt, self.kind = layout, dt, integrator
        self.arrays, sources = self._arrays(particles, layout, h, q_rows)
        self.kernel = WendlandQuintic(dim=3)
        conduction = Group(equations=[ClearyMonaghanConduction(dest="solid", sources=sources)])
        if integrator.startswith("evaluator"):
            update = Group(equations=[EulerUpdate(dest="solid", sources=None)])
            self.evaluator = SPHEvaluator(self.arrays, [conduction, update], dim=3, kernel=self.kernel,
                                          backend="cython")
        else:
            self._integrator([conduction])
        self.t = 0.0
        self.steps = 0

    def _arrays(self, particles, layout, h, q_rows):
        n_solid = particles.n_solid
        self.n_solid, self.n_wall = n_solid, particles.n - n_solid
        q_id = np.zeros(n_solid)
        q_id[layout.owned] = q_rows                    # row order -> particle index (1 rank)
        m = particles.rho * particles.volume

        def arr(name, sl, **extra):
            x = particles.x[sl]
            return get_particle_array(name=name, x=x[:, 0].copy(), y=x[:, 1].copy(), z=x[:, 2].copy(),
                                      m=m[sl].copy(), rho=particles.rho[sl].copy(),
                                      h=np.full(x.shape[0], h), k=particles.k[sl].copy(),
                                      cp=particles.cp[sl].copy(), T=np.zeros(x.shape[0]),
                                      aT=np.zeros(x.shape[0]), **extra)
        self.solid = arr("solid", slice(0, n_solid), q=q_id)
        arrays, sources = [self.solid], ["solid"]
        if self.n_wall:
            self.wall = arr("wall", slice(n_solid, particles.n), q=np.zeros(self.n_wall))
            arrays.append(self.wall)
            sources.append("wall")
        return arrays, sources

    def _integrator(self, equations):
        step = TemperatureEulerStep()
        self.integrator = (StaticEulerIntegrator(solid=step) if self.kind == "static"
                           else EulerIntegrator(solid=step))
        evals = make_acceleration_evals(self.arrays, equations, self.kernel, "serial")
        SPHCompiler(evals, self.integrator).compile()
        self.nnps = LinkedListNNPS(dim=3, particles=self.arrays, radius_scale=self.kernel.radius_scale,
                                   cache=True)
        for ae in evals:
            ae.set_nnps(self.nnps)
        self.integrator.set_nnps(self.nnps)
        self.integrator.set_fixed_h(True)
        self.integrator.set_post_stage_callback(lambda t, dt, stage: None)

    def reset(self):
        self.solid.T[:] = 0.0
        self.solid.aT[:] = 0.0
        self.t, self.steps = 0.0, 0

    def step(self, n: int):
        dt, kind = self.dt, self.kind
        if kind == "evaluator":
            ev = self.evaluator
            for _ in range(n):
                ev.evaluate(self.t, dt)
                self.t += dt
        elif kind == "evaluator_rebin":
            ev = self.evaluator
            for _ in range(n):
                ev.update(update_domain=False)
                ev.evaluate(self.t, dt)
                self.t += dt
        else:
            integ = self.integrator
            for _ in range(n):
                integ.step(self.t, dt)
                self.t += dt
        self.steps += n

    def temperatures_rows(self) -> np.ndarray:
        return np.asarray(self.solid.T)[self.layout.owned]

    def describe(self) -> dict:
        return {"pysph_version": getattr(pysph, "__version__", "?"),
                "compyle_version": getattr(compyle, "__version__", "?"), "integrator": self.kind,
                "path": PATHS[self.kind], "compile_flags": compile_flags(),
                "openmp": bool(get_config().use_openmp),
                "solid_particles": self.n_solid, "wall_particles": self.n_wall}


def compile_flags() -> str:
    """The flags compyle compiles PySPH's generated code with: Python's own CFLAGS, the
    environment's CFLAGS (appended by distutils) and compyle's -O3."""
    return " ".join(filter(None, [sysconfig.get_config_var("CFLAGS"), os.environ.get("CFLAGS"), "-O3"]))
