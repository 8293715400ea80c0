"""Set-up, the first of a run's four steps (set-up, march, observers, summary):
scene -> this rank's particles and their halo, numbered by the global Morton order (distribute.py)
-> problem (effects, operator) -> stability bound -> time step -> stepper.

``set_up`` is what every run and the performance benchmark's worker call, so a benchmark times
exactly the solver's own set-up.  Each rank keeps the views of its own rows that the observers and
the outputs need (views.py: positions, cells, beam-entry depth, surface flags, global ids); no rank
holds the whole body.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from .errors import SceneError
from .distribute import build_local
from .laser import SPOT_TRAVEL_W0
from .problem import build_problem
from .material_state import EnthalpyState
from .matmult import choose_product
from .stability import stability_bound, with_rate, with_slope
from .stepping import Stepper, audit_rule, auto_time_step, is_explicit
from .terms import StateTerm
from .views import LocalViews, local_views


@dataclass
class Simulation:
    scene: object
    comm: object
    particles: object
    layout: object
    problem: object
    heat_capacity: PETSc.Vec     # m c per row, J/K
    bound: object                # stability.StabilityBound
    ts_type: str
    dt: float
    stepper: Stepper
    wall_temperature: float      # the lowest held wall temperature (0 without walls), K
    timings: dict                # set-up phases, s (max over ranks)
    distribution: dict           # rows, halo and ghost values per rank (distribution_summary)
    views: LocalViews            # this rank's rows: positions, cells, depth, surface flags, global ids

    def stored_energy(self, T: PETSc.Vec) -> float:
        """sum m c T over the body [J] (all ranks); for a temperature-dependent material the state
        is h and the capacity m: sum m h."""
        return self.comm.allreduce(float(np.dot(self.heat_capacity.getArray(readonly=True),
                                                T.getArray(readonly=True))))


def state_term_rate(problem, heat_capacity, comm) -> float:
    """The largest rate [1/s] the state terms add to the operator's diagonal, over all ranks."""
    local = sum(term.rate_bound(heat_capacity) for term in problem.terms if isinstance(term, StateTerm))
    return comm.allreduce(local, op=MPI.MAX)


def spot_step(scene) -> float | None:
    """The longest step over which no lit spot moves more than SPOT_TRAVEL_W0 of its radius."""
    steps = [SPOT_TRAVEL_W0 * las.w0 / path.max_lit_speed for las, path in zip(scene.lasers, scene.paths)
             if las.enabled and path.max_lit_speed > 0]
    return min(steps, default=None)


def time_step(scene, ts_type, bound, allow_unstable=False) -> float:
    """The scene's run.dt ("auto": stepping.auto_time_step), or -ts_time_step; an explicit step above
    the stability limit is refused unless allowed."""
    dt = scene.run.dt
    if dt == "auto":
        spot = spot_step(scene)
        dt = auto_time_step(ts_type, bound.dt_stable, scene.time_of_tau(1.0), spot)
    opts, key = PETSc.Options(), "run.dt"
    if opts.hasName("ts_time_step"):
        dt, key = opts.getReal("ts_time_step"), "-ts_time_step"
    if is_explicit(ts_type) and dt > bound.dt_stable and not allow_unstable:
        raise SceneError(f"{key}: {dt:.4g} s exceeds the explicit stability limit dt_stable = "
                         f"{bound.dt_stable:.4g} s of this operator; use a smaller dt, run.dt = \"auto\", "
                         "an implicit -ts_type (beuler, bdf, cn), or --allow-unstable")
    return min(dt, scene.end_time)


def make_stepper(scene, problem, heat_capacity, ts_type, dt, comm, *, progress=None, should_stop=None,
                 state_map=None, fuse_euler=True, matmult=None):
    """The Stepper for a problem: its terms, the wall audit, and the temperature guard
    (``fuse_euler=False``: TSEULER even where the fused step applies, for the benchmarks' A/B;
    ``matmult``: a matmult.ProductChoice made before for the same operator, reused)."""
    walls = problem.get("walls")
    wall_coupling = wall_source = None
    if walls is not None:
        wall_coupling = heat_capacity.duplicate()
        if problem.particles.wall_mirror is None:
            wall_coupling.setArray(problem.operator.wall_diag)
        else:
            # antisymmetric walls also couple to their mirror images' columns: the power from the
            # walls is then 1^T (L T + wall source) = (L^T 1) . T + sum(source), the interior pairs
            # cancelling; L^T 1 = A^T (m c) for the scaled A = M^-1 L
            weights = heat_capacity.copy() if problem.operator.scaled else heat_capacity.duplicate()
            if not problem.operator.scaled:
                weights.set(1.0)
            problem.operator.mat.multTranspose(weights, wall_coupling)
        if comm.allreduce(problem.operator.wall_source is not None, op=MPI.LOR):
            wall_source = heat_capacity.duplicate()
            wall_source.set(0.0)
            if problem.operator.wall_source is not None:
                wall_source.setArray(problem.operator.wall_source)
    t_wall = max((abs(t) for t in walls.temperatures), default=0.0) if walls is not None else 0.0
    if state_map is not None and walls is not None:      # the guard bounds the state: enthalpy
        t_wall = float(np.max(np.abs(state_map.enthalpy_of_rise(np.array(walls.temperatures)))))
    cap = heat_capacity.getArray(readonly=True)
    min_cap = comm.allreduce(float(cap.min()) if cap.size else math.inf, op=MPI.MIN)

    def temperature_bound(state):
        """max T <= |T_wall| + 2 E_in / min(m c): no particle can hold more than all the energy in."""
        energy_in = (state.deposited_J + max(0.0, -state.boundary_J)
                     + sum(max(0.0, e) for e in state.terms_J.values()))
        return abs(t_wall) + 2.0 * energy_in / min_cap + 1e-12

    choice = matmult or choose_product(scene.run.matmult, problem.operator, comm, is_explicit(ts_type))
    if scene.run.matmult == "native" and choice.kind == "petsc" and is_explicit(ts_type):
        raise SceneError(f"run.matmult = 'native': {choice.reason}")
    stepper = Stepper(comm=comm, mat=problem.operator.mat, heat_capacity=heat_capacity, terms=problem.terms,
                   wall_coupling=wall_coupling, wall_source=wall_source, ts_type=ts_type, dt=dt,
                   explicit_scaled=is_explicit(ts_type), temperature_bound=temperature_bound,
                   progress=progress, boundary_rule=audit_rule(ts_type),
                   should_stop=should_stop, state_map=state_map, matmult=choice, fuse_euler=fuse_euler)
    return stepper


def distribution_summary(comm, particles, layout, operator) -> dict:
    """How the body is split: rows per rank, the halo each rank holds (solid particles of other
    ranks within the support of its rows) and the values a MatMult receives (8 bytes per distinct
    column of other ranks), min and max over the ranks."""
    halo = particles.n_solid - layout.n_local
    mine = np.array([layout.n_local, halo, operator.ghost_columns], dtype=np.int64)
    lo, hi = np.empty_like(mine), np.empty_like(mine)
    comm.Allreduce(mine, lo, op=MPI.MIN)
    comm.Allreduce(mine, hi, op=MPI.MAX)
    frac = comm.allreduce(halo / max(1, layout.n_local), op=MPI.MAX)
    return {"rows_min": int(lo[0]), "rows_max": int(hi[0]), "halo_max": int(hi[1]), "halo_over_rows_max": frac,
            "received_bytes_per_matmult_max": 8 * int(hi[2]),
            "received_bytes_per_matmult_total": 8 * comm.allreduce(int(operator.ghost_columns))}


def reproducible_vec_ops():
    """One VecMDot whatever the memory layout.  PETSc's VecMDot takes BLAS gemv when the vectors
    happen to lie at one stride in memory and its own loop otherwise; which one ran depended on where
    malloc put the Lanczos basis, so dt_stable changed in its last bits from run to run (the same
    command: ...034 or ...035).  A user's own -vec_mdot_use_gemv wins.  Before any Vec is created:
    PETSc reads the option when it creates one, and a duplicate inherits its operations."""
    opts = PETSc.Options()
    if not opts.hasName("vec_mdot_use_gemv"):
        opts.setValue("vec_mdot_use_gemv", "0")


def set_up(scene, *, ts_type, comm, allow_unstable=False, progress=None, should_stop=None) -> Simulation:
    reproducible_vec_ops()
    comm.Barrier()
    clock = [time.perf_counter()]

    def lap():
        clock.append(time.perf_counter())
        return clock[-1] - clock[-2]
    particles, layout = build_local(scene, comm)
    t_particles = lap()
    t_partition = 0.0        # the ownership is found while the particles are built
    # a temperature-dependent material's state is the enthalpy h: its "capacity" is the mass
    capacity = particles.rho * particles.volume if scene.material.nonlinear else particles.heat_capacity
    problem = build_problem(scene, particles, layout, comm, scaled_operator=is_explicit(ts_type),
                            capacity=capacity)
    owned_capacity = capacity[layout.owned]
    heat_capacity = problem.operator.mat.createVecLeft()
    heat_capacity.setArray(owned_capacity)
    t_problem = lap()
    bound = stability_bound(problem.operator.mat, heat_capacity, scaled=is_explicit(ts_type),
                            gershgorin=problem.operator.gershgorin, ids=layout.owned_ids)
    state_map, term_capacity = None, owned_capacity
    if scene.material.nonlinear:
        state_map = EnthalpyState(scene.material.model, layout.n_local)
        bound = with_slope(bound, state_map.slope_max())
        term_capacity = owned_capacity * state_map.cp_min()      # m c >= m cp_min
    bound = with_rate(bound, state_term_rate(problem, term_capacity, comm))
    t_bound = lap()
    dt = time_step(scene, ts_type, bound, allow_unstable)
    stepper = make_stepper(scene, problem, heat_capacity, ts_type, dt, comm, progress=progress,
                           should_stop=should_stop, state_map=state_map)
    views = local_views(particles, layout, problem)
    local = {"particles": t_particles, "partition": t_partition, "problem": t_problem,
             "stability_bound": t_bound, "stepper": lap()}
    timings = {k: comm.allreduce(v, op=MPI.MAX) for k, v in local.items()}
    distribution = distribution_summary(comm, particles, layout, problem.operator)
    timings["setup"] = sum(timings.values())
    walls = problem.get("walls")
    return Simulation(scene=scene, comm=comm, particles=particles, layout=layout, problem=problem,
                      heat_capacity=heat_capacity, bound=bound, ts_type=stepper.ts_type, dt=dt,
                      stepper=stepper, wall_temperature=min(walls.temperatures, default=0.0) if walls else 0.0,
                      timings=timings, distribution=distribution, views=views)
