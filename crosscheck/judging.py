"""What a configuration is judged against, and on which points.

* The points: the top particle layer within 3 w0 of the spot at each output time (the set of
  ``sphpetsc.reference.near_spot`` within a run's surface_history.npz), as in the paper's eq. 10.
  An SPH configuration is judged on its own particles; a FEM configuration on the particles of the
  SPH configuration at the scene's own resolution (its field sampled there), so every error on the
  study's axis averages over the same kind of points with the same weights.
* The reference: the analytic solution where ``sphpetsc.reference.analytic_applies`` says it does,
  otherwise a fine FEM solve, sampled at every point set in one solve.
* The metric: ``sphpetsc.reference.eq10`` at every output time; summarised at tau = 1 (or the last
  output of a shorter run) and as the maximum over the output times.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

import reference_fem
from sphpetsc import reference

# The reference FEM's step: half the FEM default (tau 0.02).  The solver's docstring measures the
# step error of the default at 0.11 % (tau 0.2) and 0.007 % (tau 1) of the surface field, and of
# tau 0.01 at 0.023 % and 0.0015 %: well below the errors the study resolves.
REFERENCE_DT_TAU = 0.01


@dataclass(frozen=True)
class PointSet:
    """Points with their depth below the entry surface (the analytic solution needs the depth)."""
    x: np.ndarray          # (n, 3) m
    depth: np.ndarray      # (n,) m


class AnalyticReference:
    kind = "analytic"

    def describe(self) -> dict:
        return {"kind": self.kind, "what": "the semi-infinite-body analytic solution (SPEC section 3)"}

    def evaluate(self, scene, point_sets: dict, times) -> dict:
        """{key: (n_t, n) reference temperatures} for {key: PointSet}."""
        return {key: np.array([reference.analytic_field(scene, ps.x, ps.depth, t) for t in times])
                for key, ps in point_sets.items()}


class FemReference:
    """A P2 solve on a mesh finer than any FEM configuration of the study, with a step of
    REFERENCE_DT_TAU, sampled at the union of all point sets (one probe matrix)."""
    kind = "fem"

    def __init__(self, order: int, level: int):
        self.order, self.level = order, level
        self.summary, self.wall_s = None, None

    def describe(self) -> dict:
        out = {"kind": self.kind, "what": f"FEM P{self.order}, mesh level {self.level}, "
               f"dt = tau {REFERENCE_DT_TAU:g} (finer than every FEM configuration of the study)",
               "order": self.order, "level": self.level, "dt_tau": REFERENCE_DT_TAU}
        if self.summary is not None:
            out.update(dofs=self.summary["dofs"], elements=self.summary["elements"],
                       timings_s=self.summary["timings_s"], wall_s=self.wall_s,
                       probes=self.summary.get("probes"))
        return out

    def evaluate(self, scene, point_sets: dict, times) -> dict:
        keys = list(point_sets)
        stacked = np.vstack([point_sets[k].x for k in keys])
        unique, inverse = np.unique(stacked, axis=0, return_inverse=True)
        t0 = time.perf_counter()
        fem = reference_fem.solve(scene, order=self.order, level=self.level,
                                  dt=scene.time_of_tau(REFERENCE_DT_TAU), probe_points=unique)
        self.wall_s, self.summary = time.perf_counter() - t0, fem.summary
        check_times(fem.times, times, "the reference FEM")
        values = fem.probe_values[:, inverse.ravel()]
        out, start = {}, 0
        for k in keys:
            n = point_sets[k].x.shape[0]
            out[k] = values[:, start:start + n]
            start += n
        return out


def check_times(got, expected, who) -> None:
    if len(got) != len(expected) or not np.allclose(got, expected, rtol=1e-9, atol=0.0):
        raise RuntimeError(f"{who} has output times {list(got)}, expected {list(expected)}")


def tau_one_index(taus) -> int:
    """The output at tau = 1, or the last output of a run that ends before it (else the nearest)."""
    taus = np.asarray(taus, dtype=float)
    if taus[-1] < 1.0 - 1e-9:
        return len(taus) - 1
    return int(np.argmin(np.abs(taus - 1.0)))


def eq10_errors(scene, points: PointSet, taus, times, T, T_ref) -> dict:
    """eq. 10 at every output time over the points within 3 w0 of the spot; (n_t, n) arrays."""
    by_tau = {}
    for k, (tau, t) in enumerate(zip(taus, times)):
        near = reference.near_spot(points.x, scene, t)
        by_tau[f"{tau:g}"] = reference.eq10(T[k, near], T_ref[k, near])
    k1 = tau_one_index(taus)
    finite = {k: v for k, v in by_tau.items() if np.isfinite(v)}
    worst = max(finite, key=finite.get) if finite else None
    near_one = reference.near_spot(points.x, scene, times[k1])
    return {"by_tau": by_tau, "tau1": float(taus[k1]), "error_tau1": by_tau[f"{taus[k1]:g}"],
            "error_max": finite[worst] if worst else None, "tau_of_max": float(worst) if worst else None,
            "points_at_tau1": int(near_one.sum())}
