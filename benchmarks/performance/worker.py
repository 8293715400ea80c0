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
  particles (benchmarks.performance.pysph_engine), one of its PATHS: "evaluator",
  "evaluator_rebin", "static" or "default";
* ``compare``: the engines' temperatures against the TS one (each must have taken the same steps);
* ``formats`` ``kinds``: the operator in other storage formats (``sell``: MatConvert, any rank
  count; 1 rank: ``c_f64_scalar`` / ``c_f64_avx512``, the plain C CSR product, and
  ``f32_scalar`` / ``f32_avx512``, single-precision values accumulated in double, both from
  benchmarks.performance.spmv in a MatShell), with the bytes each product reads;  ``use``
  ``kind``: the format ``ts`` and ``mult`` use from now on (``aij``: the solver's own);
  ``format_agreement`` ``steps``: each format's temperatures after ``steps`` steps from T = 0
  against AIJ's;
* ``lexmult`` ``n`` (1 rank): MatMults of the same operator in slab-lexicographic order;
* ``bound`` [``ws``] [``min_time``]: the bandwidth kernels (C: benchmarks.performance.bandwidth;
  PETSc: Vec dot, norms, AXPY) on every rank at once, each rank over ``ws`` / ranks bytes, or by
  default over its own part of the operator's working set (values, indices, offsets, x, y, ghosts);
* ``traffic`` [``steps``]: the bytes one MatMult and one TS step move (counted below), the step's
  Vec operations counted from PETSc's own event log over ``steps`` steps;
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

from sphpetsc import simulation  # noqa: E402
from sphpetsc.geometry import build_particles  # noqa: E402
from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.simulation import set_up  # noqa: E402
from sphpetsc.stepping import Stepper, StepState  # noqa: E402

from . import spmv  # noqa: E402
from .bandwidth import C_KERNELS, CKernels  # noqa: E402
from .petsc_builds import petsc_cc_flags  # noqa: E402


SCALAR = np.dtype(PETSc.ScalarType).itemsize
INDEX = np.dtype(PETSc.IntType).itemsize
# (read, written) scalars per local element of one call of each Vec operation, as a lower bound
# on what it moves: every vector read and every vector written once; the write-allocate read is
# not counted here (memcpy / memset may avoid it, and the written vector may alias an input).
# A logged operation missing from this table is reported as uncounted (0 bytes): the count stays
# a lower bound, so the bound stays a bound.
VEC_OP_RW = {
    "VecAXPY": (2, 1), "VecAYPX": (2, 1), "VecAXPBY": (2, 1), "VecWAXPY": (2, 1), "VecAXPBYCZ": (3, 1),
    "VecCopy": (1, 1), "VecSet": (0, 1), "VecScale": (1, 1), "VecNorm": (1, 0), "VecDot": (2, 0),
    "VecTDot": (2, 0), "VecPointwiseMult": (2, 1), "VecMax": (1, 0), "VecMin": (1, 0),
    "VecShift": (1, 1), "VecReciprocal": (1, 1),
}
VEC_OP_BYTES = {e: SCALAR * (r + w) for e, (r, w) in VEC_OP_RW.items()}
# Logged events that are not vector passes of their own (MatMult is counted from the matrix;
# the scatter's bytes are the ghosts' bytes of the MatMult count).
NOT_VEC_PASSES = {"MatMult", "TSStep", "TSFunctionEval", "VecScatterBegin", "VecScatterEnd",
                  "SFPack", "SFUnpack", "SFBcastBegin", "SFBcastEnd", "SFReduceBegin", "SFReduceEnd"}
PETSC_NORMS = {"petsc_norm1": "NORM_1", "petsc_norm2": "NORM_2", "petsc_norminf": "INFINITY"}
OTHER_EVENTS = ["MatMultAdd", "VecMAXPY", "VecMDot", "VecReduceArith", "VecReduceComm", "VecSetRandom",
                "VecNormalize", "VecSwap", "VecAssemblyBegin", "VecAssemblyEnd", "MatMultTranspose"]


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
    """One scene set up by the solver's own set-up (sphpetsc.simulation.set_up), explicit form: the
    matrix is A = M^-1 L.  The worker chooses its own dt, so the set-up does not refuse one."""

    def __init__(self, scene, comm, keep_csr: bool):
        self.scene, self.comm = scene, comm
        sim = set_up(scene, ts_type="euler", comm=comm, allow_unstable=True)
        t = sim.timings
        # the benchmark's set-up: particles .. PETSc assembly (the stability bound is timed apart)
        self.timings = {"particles": t["particles"], "partition": t["partition"], "operator": t["problem"],
                        "stability_bound": t["stability_bound"],
                        "setup": t["particles"] + t["partition"] + t["problem"]}
        self.sim, self.particles, self.layout, self.problem = sim, sim.particles, sim.layout, sim.problem
        self.mat, self.M, self.bound = sim.problem.operator.mat, sim.heat_capacity, sim.bound
        self.heat_cap = sim.heat_capacity.getArray(readonly=True)
        self.csr = None
        if keep_csr:                          # the same scaled matrix, for the scipy loop (a copy)
            ia, ja, va = self.mat.getValuesCSR()
            self.csr = sp.csr_matrix((va, ja, ia), shape=(self.layout.n_local, self.layout.n_global))
        info = self.mat.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)
        self.nnz = int(info["nz_used"])
        self.n = self.layout.n_global
        self.pairs = comm.allreduce(self.problem.operator.pairs)

    def info(self) -> dict:
        return {"rows": self.n, "wall_particles": int(self.particles.n - self.particles.n_solid),
                "nnz": self.nnz, "nnz_per_row": self.nnz / self.n, "pairs": self.pairs,
                "dt_stable": self.bound.dt_stable, "ranks": self.comm.size,
                "moving_source": any(getattr(term, "moving", False) for term in self.problem.terms),
                "lattice": list(self.scene.lattice_shape), "h_ratio": self.scene.sph.h_ratio,
                "sph": self.scene.to_dict()["sph"], "effects": [name for name, _ in self.problem.effects]}


def make_stepper(case: Case, dt: float, fuse_euler: bool = True, matmult=None) -> Stepper:
    """The Stepper exactly as the solver builds it for an explicit run (simulation.make_stepper);
    ``fuse_euler=False``: with PETSc's TSEULER step (the one other products are timed in);
    ``matmult``: another stepper's product choice, reused (not built and checked again)."""
    stepper = simulation.make_stepper(case.scene, case.problem, case.M, "euler", dt, case.comm,
                                      fuse_euler=fuse_euler, matmult=matmult)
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
        self._traffic = None
        self._bench = None
        if args.no_build:
            return
        self.case = Case(self.scene, comm, keep_csr=comm.size == 1 and not args.no_scipy)
        dt = self.scene.run.dt
        if dt == "auto" or dt > self.case.bound.dt_stable:
            dt = 0.9 * self.case.bound.dt_stable
        self.dt = float(dt)
        # the solver's own step (fused_euler.py where it applies), and TSEULER, which every other
        # format is timed in ("use")
        self.solver_stepper = self.stepper = make_stepper(self.case, self.dt)
        self.tseuler_stepper = make_stepper(self.case, self.dt, fuse_euler=False, matmult=self.stepper.matmult)
        self.y = self.case.mat.createVecLeft()
        # name -> what a product multiplies with (op_formats): "solver" is the explicit step's own
        # product (sphpetsc.matmult: the compiled loop, or PETSc's Mat where it falls back) in the
        # solver's step, "solver_tseuler" the same product in TSEULER's step, "aij" PETSc's MatMult
        # on the same matrix
        self.formats = {"solver": self.stepper.product, "solver_tseuler": self.stepper.product,
                        "aij": self.case.mat}
        self.mult_mat = self.stepper.product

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
        x, y, mat = self.stepper.u, self.y, self.mult_mat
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

    # -- bytes and bandwidth kernels (the bound) ------------------------------------------
    def _matmult_traffic(self) -> dict:
        """The bytes one MatMult moves on this rank, as a lower bound: each stored entry's value
        and column index once; the row offsets (the off-diagonal block's, on > 1 rank, counted
        only over its non-empty rows); x read once (the assumption: the x values a block of
        rows needs stay in cache while the block runs, which the rows numbered x fastest inside a
        Morton share make plausible); y written by the row loop with ordinary stores, so with its
        write-allocate; each ghost value landing once in the local ghost vector; the solver's
        product by row patterns (sphpetsc/row_patterns.py) also reads one byte per row, its kind.
        MPI's own buffer copies and the second pass over y by the off-diagonal block are not
        counted."""
        if self._traffic is None:
            mat, comm = self.case.mat, self.comm
            n = mat.getLocalSize()[0]
            nnz = int(mat.getInfo(PETSc.Mat.InfoType.LOCAL)["nz_used"])
            nnz_off = ghosts = rows_off = 0
            if comm.size > 1:
                r0, r1 = mat.getOwnershipRange()
                ia, ja, _ = mat.getValuesCSR()
                off = (ja < r0) | (ja >= r1)
                cum = np.concatenate([[0], np.cumsum(off)])
                nnz_off = int(cum[-1])
                ghosts = int(np.unique(ja[off]).size)
                rows_off = int(np.count_nonzero(cum[ia[1:]] - cum[ia[:-1]]))
                del ia, ja, off, cum
            terms = {"entries": (SCALAR + INDEX) * nnz,
                     "row_offsets": INDEX * (n + 1) + (INDEX * (rows_off + 1) if comm.size > 1 else 0),
                     "x_read": SCALAR * n, "y_write_and_allocate": 2 * SCALAR * n, "ghosts": SCALAR * ghosts}
            patterns = getattr(self.stepper.product, "patterns", None)
            if patterns is not None:
                terms["row_kinds"] = int(patterns.kind.nbytes)
            self._traffic = {"rows": n, "nnz": nnz, "nnz_offdiag": nnz_off, "ghosts": ghosts,
                             "offdiag_rows": rows_off, "matmult_terms": terms,
                             "matmult_bytes": sum(terms.values()),
                             # all but y's own store (its write-allocate is a read)
                             "matmult_read_bytes": sum(terms.values()) - SCALAR * n,
                             # distinct bytes touched: the working set of the bandwidth kernels
                             "footprint_bytes": sum(terms.values()) - SCALAR * n}
        return self._traffic

    def _step_ops(self, steps: int) -> dict:
        """Calls per step of each PETSc event over ``steps`` TS steps, from PETSc's event log
        (started here: the timed segments before it ran without it)."""
        PETSc.Log.begin()
        names = sorted(set(VEC_OP_BYTES) | NOT_VEC_PASSES | set(OTHER_EVENTS))
        events = {e: PETSc.Log.Event(e) for e in names}
        before = {e: ev.getPerfInfo()["count"] for e, ev in events.items()}
        product = self.stepper.product
        calls = getattr(product, "calls", 0)
        self.op_ts(steps)
        ops = {e: (ev.getPerfInfo()["count"] - before[e]) / steps for e, ev in events.items()
               if ev.getPerfInfo()["count"] != before[e]}
        if hasattr(product, "calls"):         # the solver's compiled product: a MatMult the log does not see
            ops["MatMult"] = ops.get("MatMult", 0) + (product.calls - calls) / steps
        return ops

    def op_traffic(self, steps=3):
        """Bytes of one MatMult and one TS step, per rank and in all (see _matmult_traffic and
        VEC_OP_BYTES): a TS step = its MatMults + its logged Vec passes over the local rows."""
        loc = dict(self._matmult_traffic())
        ops = self._step_ops(steps)
        n, mults = loc["rows"], ops.get("MatMult", 0)
        vec = {e: round(c * VEC_OP_BYTES[e] * n) for e, c in ops.items() if e in VEC_OP_BYTES}
        vec_read = sum(round(c * SCALAR * VEC_OP_RW[e][0] * n) for e, c in ops.items() if e in VEC_OP_RW)
        # the solver's compiled product adds the source in its own pass (no VecAXPY in the log): it
        # reads q once more per product
        fused = (SCALAR * n * mults if getattr(self.stepper.product, "fuses_source", False)
                 and self.stepper._source_on else 0)
        loc["ts_step_fused_source_bytes"] = round(fused)
        loc["ts_step_vec_bytes"] = sum(vec.values()) + loc["ts_step_fused_source_bytes"]
        loc["ts_step_bytes"] = round(mults * loc["matmult_bytes"]) + loc["ts_step_vec_bytes"]
        loc["ts_step_read_bytes"] = round(mults * loc["matmult_read_bytes"]) + vec_read + round(fused)
        per_rank = self.comm.gather(loc, root=0)
        uncounted = {e: c for e, c in ops.items() if e not in VEC_OP_BYTES and e not in NOT_VEC_PASSES}
        total = None
        if self.comm.rank == 0:
            total = {k: sum(r[k] for r in per_rank) for k in loc if isinstance(loc[k], (int, float))}
            total["matmult_terms"] = {k: sum(r["matmult_terms"][k] for r in per_rank)
                                      for k in loc["matmult_terms"]}
        return {"per_rank": per_rank, "total": total, "step_events_per_step": ops,
                "vec_op_bytes_per_element": {e: VEC_OP_BYTES[e] for e in vec},
                "uncounted_events": uncounted, "index_bytes": INDEX, "scalar_bytes": SCALAR}

    def _bench_kernels(self, ws_rank: float) -> dict:
        """name -> (one timed pass, bytes it moves, of them read) over a buffer of ws_rank bytes
        on this rank (kept for the next call of the same size): the C kernels and PETSc's Vec
        kernels on sequential Vecs that share the buffer."""
        if self._bench is not None and self._bench[0] == int(ws_rank):
            return self._bench[1]
        self._bench = None                                # free the old buffer first
        ck = CKernels(ws_rank)
        buf, n = ck.buf, ck.n
        h = n // 2
        whole, xa, xb = (PETSc.Vec().createWithArray(a, comm=PETSc.COMM_SELF)
                         for a in (buf, buf[:h], buf[h:2 * h]))

        def timed(f, invalidate=None):
            def call():
                if invalidate is not None:
                    invalidate.stateIncrease()       # PETSc caches a norm until the Vec changes
                t0 = time.perf_counter()
                f()
                return time.perf_counter() - t0
            return call
        kernels = {name: (lambda name=name: ck.run(name), ck.bytes(name), ck.read_bytes(name))
                   for name in C_KERNELS}
        kernels["petsc_dot"] = (timed(lambda: xa.dot(xb)), 2 * SCALAR * h, 2 * SCALAR * h)
        for name, kind in PETSC_NORMS.items():
            norm = getattr(PETSc.NormType, kind)
            kernels[name] = (timed(lambda norm=norm: whole.norm(norm), whole), SCALAR * n, SCALAR * n)
        # y += 1e-300 x leaves y as it is (1 + 1e-300 == 1), and alpha = 0 would return at once
        kernels["petsc_axpy"] = (timed(lambda: xb.axpy(1e-300, xa)), 3 * SCALAR * h, 2 * SCALAR * h)
        self._bench = (int(ws_rank), kernels, ck)
        return kernels

    def _collective_calls(self, call, min_time: float, min_calls: int) -> list:
        """Every rank calls at once (a barrier before each call); seconds of the slowest rank per
        call.  A first call warms up (and brings a working set that fits into cache); the number
        of calls is decided from its time, which is the same on every rank."""
        def one():
            self.comm.Barrier()
            t = call()
            return self.comm.allreduce(t, op=MPI.MAX)
        first = one()
        k = max(min_calls, min(10000, math.ceil(min_time / max(first, 1e-9))))
        return [one() for _ in range(k)]

    def op_bound(self, ws=None, min_time=0.1, min_calls=3):
        """Every bandwidth kernel on all ranks at once.  Each rank's working set: ``ws`` / ranks
        bytes, or by default its own part of the operator's footprint.  GB/s of a call = bytes
        of all ranks / the slowest rank's time; per kernel the best call (a bound takes the most
        optimistic figure) and the median call."""
        ws_rank = self._matmult_traffic()["footprint_bytes"] if ws is None else float(ws) / self.comm.size
        out = {}
        for name, (call, nbytes, nread) in self._bench_kernels(ws_rank).items():
            times = self._collective_calls(call, min_time, min_calls)
            total = self.comm.allreduce(nbytes)
            out[name] = {"best": total / min(times) / 1e9,
                         "median_call": total / float(np.median(times)) / 1e9,
                         "bytes": total, "read_bytes": self.comm.allreduce(nread), "calls": len(times)}
        ck = self._bench[2]
        rates = {"total": {k: v["best"] for k, v in out.items()},
                 "read": {k: v["best"] * v["read_bytes"] / v["bytes"] for k, v in out.items()}}
        return {"rates": rates, "detail": out,
                "fastest": max(out, key=lambda k: out[k]["best"]), "processes": self.comm.size,
                "ws_bytes_per_rank": self.comm.gather(ck.ws_bytes, root=0),
                "ws_bytes_total": self.comm.allreduce(ck.ws_bytes), "build": ck.build_info}

    # -- storage formats of the operator (benchmarks.performance.step_bound) ----------------
    def _format_bytes(self, mat) -> dict:
        """Bytes one product with PETSc matrix ``mat`` reads on this rank (as _matmult_traffic, but
        reads only: y's own store is not one): the entries as stored (SELL: with its padding), the
        row offsets, x, y's write-allocate, the ghosts."""
        aij = self._matmult_traffic()
        n, terms = aij["rows"], aij["matmult_terms"]
        if mat is self.case.mat:
            offsets = terms["row_offsets"]
        else:                                   # SELL: one offset per slice of 8 rows, per block
            offsets = INDEX * ((n + 7) // 8 + 1) * (2 if self.comm.size > 1 else 1)
        return {"entries": (SCALAR + INDEX) * _stored_entries(mat), "row_offsets": offsets,
                "x_read": SCALAR * n, "y_write_allocate": SCALAR * n, "ghosts": terms["ghosts"]}

    def op_formats(self, kinds):
        out = {}
        csr = None
        for kind in kinds:
            t0 = time.perf_counter()
            if kind in self.formats:
                pass
            elif kind == "sell":
                self.formats[kind] = self.case.mat.convert(PETSc.Mat.Type.SELL)     # MatConvert: a copy
            elif kind.startswith(("c_f64_", "f32_")):
                if self.comm.size > 1:
                    raise RuntimeError(f"{kind}: 1 rank only")
                if csr is None:
                    csr = self.case.mat.getValuesCSR()
                variant = kind.rsplit("_", 1)[1]
                op = (spmv.CSR64(*csr, variant=variant) if kind.startswith("c_f64_") else
                      spmv.F32Operator(*csr, self.case.heat_cap, variant=variant))
                if op.variant != variant:
                    raise RuntimeError(f"{kind}: the kernels were built without AVX-512")
                self.formats[kind] = _shell(op, self.case.mat, self.comm)
            else:
                raise ValueError(f"unknown format {kind!r}")
            mat = self.formats[kind]
            if not isinstance(mat, PETSc.Mat):        # the solver's compiled product: AIJ's own arrays
                rb = {k: self.comm.allreduce(v) for k, v in self._format_bytes(self.case.mat).items()}
                out[kind] = {"type": self.stepper.matmult.kind, "read_bytes_terms": rb,
                             "stored_entries": self.comm.allreduce(_stored_entries(self.case.mat)),
                             "read_bytes": sum(rb.values()), "prepare_s": 0.0}
                continue
            ctx = mat.getPythonContext() if mat.getType() == "python" else None
            if ctx is not None:
                rb = ctx.op.read_bytes()
                info = {"type": f"C {kind}", "read_bytes_terms": rb, "stored_entries": int(ctx.op.ja.size)}
                if hasattr(ctx.op, "row_sum_error"):
                    info["max_row_sum_change_W_per_K"] = ctx.op.row_sum_error
            else:
                rb = self._format_bytes(mat)
                info = {"type": mat.getType(), "read_bytes_terms": rb,
                        "stored_entries": self.comm.allreduce(_stored_entries(mat))}
                rb = {k: self.comm.allreduce(v) for k, v in rb.items()}
                info["read_bytes_terms"] = rb
            info["read_bytes"] = sum(rb.values())
            info["prepare_s"] = time.perf_counter() - t0
            out[kind] = info
        del csr
        return {"formats": out}

    def op_use(self, kind):
        """``kind``'s product in the steps and products from now on: "solver" in the solver's own
        step, every other one in TSEULER's."""
        self.stepper = self.solver_stepper if kind == "solver" else self.tseuler_stepper
        self.mult_mat = self.stepper.product = self.formats[kind]
        return {"kind": kind, "step": self.stepper.step_kind}

    def op_format_agreement(self, steps):
        """Each format's T after ``steps`` steps from T = 0, against AIJ's (max |diff| / max |T|)."""
        results = {}
        for kind in self.formats:
            self.op_use(kind)
            self.op_reset()
            self.op_ts(steps)
            results[kind] = self.stepper.u.getArray(readonly=True).copy()
        self.op_use("aij")
        self.op_reset()
        ref = results["aij"]
        scale = self.comm.allreduce(float(np.max(np.abs(ref))) if ref.size else 0.0, op=MPI.MAX) or 1.0
        return {"steps": steps, "T_max": scale, "max_rel_diff": {
            k: self.comm.allreduce(float(np.max(np.abs(v - ref))) if v.size else 0.0, op=MPI.MAX) / scale
            for k, v in results.items()}}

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
        fastest) over the whole body, PETSc's MatMult: how much the ordering's locality costs
        (1 rank; the permuted copy is built on first use)."""
        if getattr(self, "_lex", None) is None:
            if self.case.csr is None:
                raise RuntimeError("lexmult needs the scipy copy (1 rank, no --no-scipy)")
            p = self.case.particles
            cell = p.cell[self.case.layout.owned]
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
        """The TS temperatures of all particles in global id order (the same on any rank count;
        the rows inside a rank run x fastest, distribute.py), to path.npy."""
        parts = self.comm.gather((np.asarray(self.case.layout.owned_ids), self.stepper.u.getArray(readonly=True).copy()),
                                 root=0)
        if self.comm.rank == 0:
            ids = np.concatenate([i for i, _ in parts])
            T = np.empty(ids.size)
            T[ids] = np.concatenate([u for _, u in parts])
            np.save(path, T)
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

    def op_build_info(self):
        """PETSc's C flags (CC_FLAGS of the petscvariables of the PETSc this worker runs)."""
        return {"petsc_cc_flags": petsc_cc_flags(), "python": sys.executable, "petsc_version": PETSc.Sys.getVersion()}

    def op_info(self):
        if self.case is None:
            return {"ranks": self.comm.size, "built": False}
        return {**self.case.info(), "dt": self.dt, "setup_timings_s": self.case.timings,
                "steps": dict(self.steps)}


def _stored_entries(mat) -> int:
    """Entries this rank's part of ``mat`` stores and a product reads, padding included (SELL pads
    each slice of 8 rows to its longest row; PETSc's MatGetInfo counts the padding as used)."""
    return int(mat.getInfo(PETSc.Mat.InfoType.LOCAL)["nz_used"])


class _ShellContext:
    """A MatShell's context: y = op x with a compiled product (benchmarks.performance.spmv)."""

    def __init__(self, op):
        self.op = op

    def mult(self, mat, x, y):
        with y as ya:
            self.op.mult(x.getArray(readonly=True), ya)


def _shell(op, like: PETSc.Mat, comm) -> PETSc.Mat:
    shell = PETSc.Mat().createPython(like.getSizes(), context=_ShellContext(op), comm=comm)
    shell.setUp()
    return shell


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
