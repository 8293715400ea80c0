"""A benchmark worker: builds one case with sphpetsc's own pieces (the same calls, in the same
order, as ``sphpetsc.solver.run``) and then answers timing commands, so that several engines can
be timed side by side, in turns, on the same matrix and the same steps.

    [mpiexec -n R] python -m benchmarks.performance.worker --set particles.per_side=51 --set sph.h_ratio=1.5

Commands arrive on stdin, one JSON object a line (rank 0 reads and broadcasts); each answer is one
line ``@@ {json}`` on stdout (rank 0).  Commands ("op"):

* ``setup``: the set-up again from scratch (particles, partition, pairs + rows, assembly,
  stability bound), timed per phase (max over ranks), then discarded;
* ``ts`` ``steps``: ``steps`` explicit steps through the real PETSc TS path (``Stepper``: RHS
  callback MatMult + AXPY of the source, pre/post-step hooks, guards), timed around ``ts.solve``;
* ``mult`` ``n``: ``n`` bare ``mat.mult`` calls;
* ``scipy`` ``steps`` (1 rank): the plain scipy loop ``T = T + dt*(A@T + q)`` on the same matrix;
* ``pysph_init`` ``integrator`` / ``pysph`` ``steps`` ``integrator`` (1 rank): PySPH on the same
  particles (benchmarks.performance.pysph_engine), integrator "default" or "static";
* ``compare``: the engines' temperatures against the TS one (each must have taken the same steps);
* ``lexmult`` ``n`` (1 rank): MatMults of the same operator in slab-lexicographic order;
* ``triad`` ``n``: the STREAM-style triad (benchmarks.performance.bandwidth) on all ranks at once;
* ``reset``: every engine back to T = 0, t = 0;  ``save_T`` ``path``: the TS temperatures (row
  order) to a .npy file;  ``size_info``: particle counts;
* ``mem``: peak and current resident memory per rank;  ``quit``.

``--no-build`` starts without building the case (for ``setup`` timings only).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import petsc4py

petsc4py.init([sys.argv[0], "-options_left", "no"])
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from sphpetsc.effects import build_problem  # noqa: E402
from sphpetsc.geometry import build_particles  # noqa: E402
from sphpetsc.partition import make_layout  # noqa: E402
from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.solver import stepper_inputs  # noqa: E402
from sphpetsc.stepping import Stepper, StepState, stability_bound  # noqa: E402


def memory_kib() -> dict:
    """VmHWM (peak resident) and VmRSS of this process, KiB."""
    out = {}
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(("VmHWM:", "VmRSS:")):
                key, val = line.split(":")
                out[key] = int(val.split()[0])
    return {"peak_kib": out.get("VmHWM", 0), "rss_kib": out.get("VmRSS", 0)}


class Case:
    """One scene built as the solver builds it; the matrix is A = M^-1 L (explicit form)."""

    def __init__(self, scene, comm, keep_csr: bool):
        self.scene, self.comm = scene, comm
        size, rank = comm.size, comm.rank
        comm.Barrier()
        t0 = time.perf_counter()
        particles = build_particles(scene)
        t1 = time.perf_counter()
        layout = make_layout(particles, size, rank)
        t2 = time.perf_counter()
        problem = build_problem(scene, particles, layout, comm)    # pairs, rows, PETSc matrix (streamed)
        t3 = time.perf_counter()
        heat_cap = particles.heat_capacity[layout.owned]
        mat = problem.operator.mat
        self.csr = None
        if keep_csr:                          # the same scaled matrix, for the scipy loop (a copy)
            ia, ja, va = mat.getValuesCSR()
            self.csr = sp.csr_matrix((va, ja, ia), shape=(layout.n_local, layout.n_global))
        t4 = time.perf_counter()
        M = mat.createVecLeft()
        M.setArray(heat_cap)
        t5 = time.perf_counter()
        bound = stability_bound(mat, M, scaled=True, gershgorin=problem.operator.gershgorin)
        t6 = time.perf_counter()
        local = {"particles": t1 - t0, "partition": t2 - t1, "operator": t3 - t2,
                 "stability_bound": t6 - t5, "setup": t3 - t0}   # particles .. operator (scipy copy excluded)
        self.timings = {k: comm.allreduce(v, op=MPI.MAX) for k, v in local.items()}
        self.particles, self.layout, self.problem = particles, layout, problem
        self.mat, self.M, self.heat_cap, self.bound = mat, M, heat_cap, bound
        info = mat.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)
        self.nnz = int(info["nz_used"])
        self.n = layout.n_global
        self.pairs = comm.allreduce(problem.pairs)

    def info(self) -> dict:
        return {"rows": self.n, "wall_particles": int(self.particles.n - self.particles.n_solid),
                "nnz": self.nnz, "nnz_per_row": self.nnz / self.n, "pairs": self.pairs,
                "dt_stable": self.bound.dt_stable, "ranks": self.comm.size,
                "moving_source": bool(self.scene.has_laser and self.problem.beam is not None
                                      and self.problem.beam.moving),
                "lattice": list(self.scene.lattice_shape), "h_ratio": self.scene.sph.h_ratio}


def make_stepper(case: Case, dt: float) -> Stepper:
    """The Stepper exactly as sphpetsc.solver builds it for an explicit run."""
    scene, comm, problem = case.scene, case.comm, case.problem
    source, wall_diag = stepper_inputs(problem, case.M)
    hc = case.heat_cap
    min_cap = comm.allreduce(float(hc.min()) if hc.size else math.inf, op=MPI.MIN)
    t_wall = scene.boundary.temperature if scene.boundary.dirichlet else 0.0

    def temperature_bound(state):
        energy_in = state.deposited_J + max(0.0, -state.boundary_J)
        return abs(t_wall) + 2.0 * energy_in / min_cap + 1e-12

    stepper = Stepper(comm=comm, mat=case.mat, heat_capacity=case.M, source=source,
                      wall_diag=wall_diag, wall_temperature=t_wall, ts_type="euler", dt=dt,
                      explicit_scaled=True, temperature_bound=temperature_bound, progress=None,
                      boundary_rule="left")
    T = case.M.duplicate()
    T.set(0.0)
    stepper.start(T)
    stepper.ts.setMaxTime(1e300)              # steps are counted, not timed out
    return stepper


class Worker:
    def __init__(self, args, comm):
        self.args, self.comm = args, comm
        self.scene = load_scene(args.case, args.set)
        self.case = None
        self.steps = {"ts": 0, "scipy": 0}
        self.T_scipy = None
        self.pysph = {}
        self._triad = None
        if args.no_build:
            return
        self.case = Case(self.scene, comm, keep_csr=comm.size == 1 and not args.no_scipy)
        dt = self.scene.run.dt
        if dt == "auto" or dt > self.case.bound.dt_stable:
            dt = 0.9 * self.case.bound.dt_stable
        self.dt = float(dt)
        self.stepper = make_stepper(self.case, self.dt)
        self.y = self.case.mat.createVecLeft()

    # -- engines ---------------------------------------------------------------------------
    def op_ts(self, steps):
        ts = self.stepper.ts
        self.comm.Barrier()
        c0, t0 = time.process_time(), time.perf_counter()
        ts.setMaxSteps(ts.getStepNumber() + steps)
        ts.solve(self.stepper.u)
        c1, t1 = time.process_time(), time.perf_counter()
        self.comm.Barrier()
        dt = time.perf_counter() - t0
        reason = ts.getConvergedReason()
        if self.stepper.failure is not None or reason != PETSc.TS.ConvergedReason.CONVERGED_ITS:
            raise RuntimeError(f"TS stopped early: reason {reason}, {self.stepper.failure}")
        self.steps["ts"] += steps
        return {"time_s": dt, "per_step_s": dt / steps, "steps": steps, **self._cpu(c1 - c0, t1 - t0)}

    def _cpu(self, cpu, wall):
        """Share of a core each rank had while timed (MPI waits spin, so ~1 unless descheduled)."""
        f = cpu / wall if wall > 0 else 1.0
        return {"cpu_fraction_min": self.comm.allreduce(f, op=MPI.MIN)}

    def op_mult(self, n):
        x, y, mat = self.stepper.u, self.y, self.case.mat
        self.comm.Barrier()
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            mat.mult(x, y)
        c1, t1 = time.process_time(), time.perf_counter()
        self.comm.Barrier()
        dt = time.perf_counter() - t0
        return {"time_s": dt, "per_mult_s": dt / n, "n": n, **self._cpu(c1 - c0, t1 - t0)}

    def _q(self):
        return self.stepper.q.getArray(readonly=True).copy()

    def op_scipy(self, steps):
        if self.case.csr is None:
            raise RuntimeError("the scipy loop needs 1 rank and no --no-scipy")
        A, dt = self.case.csr, self.dt
        if self.T_scipy is None:
            self.T_scipy = np.zeros(self.case.n)
            self.q = self._q()
        T, q = self.T_scipy, self.q
        t0 = time.perf_counter()
        for _ in range(steps):
            T = T + dt * (A @ T + q)
        dt_wall = time.perf_counter() - t0
        self.T_scipy = T
        self.steps["scipy"] += steps
        return {"time_s": dt_wall, "per_step_s": dt_wall / steps, "steps": steps}

    def op_pysph_init(self, integrator="default"):
        from .pysph_engine import PySPHConduction
        t0 = time.perf_counter()
        eng = PySPHConduction(self.case.particles, self.case.layout, h=self.scene.h,
                              q_rows=self._q(), dt=self.dt, integrator=integrator)
        t1 = time.perf_counter()
        eng.step(1)                          # first step: neighbour lists, caches
        eng.reset()
        self.pysph[integrator] = eng
        self.steps[f"pysph_{integrator}"] = 0
        return {"compile_and_build_s": t1 - t0, "first_step_s": time.perf_counter() - t1,
                **eng.describe()}

    def op_pysph(self, steps, integrator="default"):
        eng = self.pysph[integrator]
        t0 = time.perf_counter()
        eng.step(steps)
        dt = time.perf_counter() - t0
        self.steps[f"pysph_{integrator}"] += steps
        return {"time_s": dt, "per_step_s": dt / steps, "steps": steps}

    def op_compare(self):
        T = self.stepper.u.getArray(readonly=True)
        out = {"steps": dict(self.steps), "T_max": float(np.max(np.abs(T))) if T.size else 0.0}
        scale = out["T_max"] or 1.0
        if self.T_scipy is not None:
            out["scipy_same_steps"] = self.steps["scipy"] == self.steps["ts"]
            out["scipy_max_rel_diff"] = float(np.max(np.abs(self.T_scipy - T)) / scale)
        sel = np.abs(T) > 1e-6 * scale                  # pointwise, where T is not ~ 0
        for kind, eng in self.pysph.items():
            Tp = eng.temperatures_rows()
            out[f"pysph_{kind}_same_steps"] = self.steps[f"pysph_{kind}"] == self.steps["ts"]
            out[f"pysph_{kind}_max_rel_diff"] = float(np.max(np.abs(Tp - T)) / scale)
            out[f"pysph_{kind}_max_pointwise_rel_diff"] = float(
                np.max(np.abs(Tp[sel] - T[sel]) / np.abs(T[sel])))
        return out

    def op_triad(self, n, repeats=1):
        """The blocked numpy triad on every rank at once (benchmarks.performance.bandwidth); bandwidth of all
        ranks together = bytes moved by all / the slowest rank's time, best of ``repeats``."""
        from .bandwidth import Triad
        if self._triad is None or self._triad.n != n:
            self._triad = None
            self._triad = Triad(n)
            self._triad.blocked()
        best, frac = math.inf, 1.0
        for _ in range(repeats):
            self.comm.Barrier()
            c0 = time.process_time()
            t_own = self._triad.blocked()
            frac = min(frac, (time.process_time() - c0) / t_own)
            t = self.comm.allreduce(t_own, op=MPI.MAX)
            best = min(best, t)
        return {"GBps": self.comm.size * self._triad.bytes / best / 1e9, "time_s": best,
                "processes": self.comm.size, "cpu_fraction_min": self.comm.allreduce(frac, op=MPI.MIN)}

    def op_reset(self):
        """Every engine back to T = 0 at t = 0 (for an agreement check after timing rounds)."""
        st = self.stepper
        st.u.set(0.0)
        st.ts.setTime(0.0)
        st.ts.setStepNumber(0)
        st.state = StepState(source_power=st.state.source_power)   # the static source stays set
        st.failure = None
        st.start(st.u)
        self.steps = {k: 0 for k in self.steps}
        self.T_scipy = None
        for eng in self.pysph.values():
            eng.reset()
        return {}

    def op_lexmult(self, n):
        """``n`` MatMults of the same operator renumbered slab-lexicographically (x slowest, z
        fastest) instead of by the Morton curve: how much the ordering's locality costs
        (1 rank; the permuted copy is built on first use)."""
        if getattr(self, "_lex", None) is None:
            if self.case.csr is None:
                raise RuntimeError("lexmult needs the scipy copy (1 rank, no --no-scipy)")
            p = self.case.particles
            cell = p.cell[self.case.layout.order]
            k = np.rint((cell - cell.min(axis=0)) / p.dx).astype(np.int64)
            perm = np.lexsort((k[:, 2], k[:, 1], k[:, 0]))
            B = self.case.csr[perm][:, perm].tocsr()
            B.sort_indices()
            N = B.shape[0]
            self._lex = PETSc.Mat().createAIJ(size=(N, N), comm=self.comm, csr=(
                B.indptr.astype(PETSc.IntType), B.indices.astype(PETSc.IntType), B.data))
            self._lex_x, self._lex_y = self._lex.createVecs()
            self._lex_x.setArray(self.stepper.u.getArray(readonly=True)[perm])
            del B
        mat, x, y = self._lex, self._lex_x, self._lex_y
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            mat.mult(x, y)
        c1, t1 = time.process_time(), time.perf_counter()
        return {"time_s": t1 - t0, "per_mult_s": (t1 - t0) / n, "n": n, **self._cpu(c1 - c0, t1 - t0)}

    def op_save_T(self, path):
        """The TS temperatures, all rows in row order (the same on any rank count), to path.npy."""
        parts = self.comm.gather(self.stepper.u.getArray(readonly=True).copy(), root=0)
        if self.comm.rank == 0:
            np.save(path, np.concatenate(parts))
        return {"steps": self.steps["ts"]}

    def op_size_info(self):
        p = build_particles(self.scene)
        return {"rows": int(p.n_solid), "wall_particles": int(p.n - p.n_solid)}

    def op_setup(self):
        case = Case(self.scene, self.comm, keep_csr=False)
        t = dict(case.timings)
        case.mat.destroy()
        del case
        return t

    def op_mem(self):
        return {"per_rank": self.comm.gather(memory_kib(), root=0)}

    def op_info(self):
        if self.case is None:
            return {"ranks": self.comm.size, "built": False}
        return {**self.case.info(), "dt": self.dt, "setup_timings_s": self.case.timings,
                "steps": dict(self.steps)}


def _next_command(comm):
    """Rank 0 reads a line; the others wait for it without spinning (MPICH busy-polls in a
    blocking bcast, which would steal a core from whatever is being timed meanwhile)."""
    flag = np.zeros(1, dtype=np.int64)
    if comm.rank == 0:
        line = sys.stdin.readline()
        flag[0] = 1
        if comm.size > 1:
            comm.Ibcast(flag, root=0).Wait()
    else:
        line = None
        req = comm.Ibcast(flag, root=0)
        while not req.Test():
            time.sleep(0.002)
    return comm.bcast(line, root=0) if comm.size > 1 else line


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="static-cuboid")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--no-build", action="store_true")
    ap.add_argument("--no-scipy", action="store_true", help="do not keep the scipy copy of A")
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    rank = comm.rank

    def reply(obj):
        if rank == 0:
            sys.stdout.write("@@ " + json.dumps(obj) + "\n")
            sys.stdout.flush()

    try:
        worker = Worker(args, comm)
        reply({"ok": True, "op": "ready", **worker.op_info()})
    except Exception as exc:                              # noqa: BLE001 - reported to the parent
        reply({"ok": False, "op": "ready", "error": f"{type(exc).__name__}: {exc}"})
        raise
    while True:
        line = _next_command(comm)
        if not line:
            break
        cmd = json.loads(line)
        op = cmd.pop("op")
        if op == "quit":
            reply({"ok": True, "op": "quit"})
            break
        try:
            result = getattr(worker, f"op_{op}")(**cmd)
            reply({"ok": True, "op": op, **result})
        except Exception as exc:                          # noqa: BLE001
            reply({"ok": False, "op": op, "error": f"{type(exc).__name__}: {exc}"})


if __name__ == "__main__":
    main()
