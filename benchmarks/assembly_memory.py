"""Peak memory of the set-up (particles .. assembly + stability bound) per rank: sphpetsc's own
path against a zero-copy prototype of the assembly (issue 7: the 1e6 run's peak memory).

    mpiexec -n 2 python -m benchmarks.assembly_memory --per-side 126 --variant project
    mpiexec -n 2 python -m benchmarks.assembly_memory --per-side 126 --variant split

Run each variant in its own process (the peak, VmHWM, only grows).  ``split`` builds each chunk of
rows, scales it in place and splits it into the diagonal block (local columns) and the
off-diagonal block (global columns), appended to growing arrays that PETSc then uses without a
copy (``createAIJWithArrays`` -> MatCreateMPIAIJWithSplitArrays); the Gershgorin bound comes
from the chunks.  Only one copy of the operator ever exists.  A prototype for sphpetsc's
conduction.assemble_rows / solver._petsc_matrix, not used by the solver; ``--check`` compares its
matrix with sphpetsc's (small sizes).
"""

from __future__ import annotations

import argparse
import sys
import time

import petsc4py

petsc4py.init([sys.argv[0], "-options_left", "no"])
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

from sphpetsc.conduction import pair_conductivity  # noqa: E402
from sphpetsc.effects import build_problem  # noqa: E402
from sphpetsc.geometry import build_particles  # noqa: E402
from sphpetsc.kernels import KERNELS, SUPPORT  # noqa: E402
from sphpetsc.neighbours import pair_chunks  # noqa: E402
from sphpetsc.partition import local_particles, make_layout  # noqa: E402
from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.solver import _petsc_matrix  # noqa: E402
from sphpetsc.stepping import stability_bound  # noqa: E402

from .worker import memory_kib  # noqa: E402

comm = MPI.COMM_WORLD

KEEP = []                       # the arrays PETSc uses in place must outlive the matrix


class Grow:
    """A growing 1-D array (capacity estimated from the first chunk, grown by 25 % if short)."""

    def __init__(self, cap, dtype):
        self.a = np.empty(max(int(cap), 16), dtype)
        self.n = 0

    def add(self, v):
        if self.n + v.size > self.a.size:
            self.a = np.resize(self.a, int(1.25 * (self.n + v.size)))
        self.a[self.n:self.n + v.size] = v
        self.n += v.size

    def view(self):
        return self.a[:self.n]


def assemble_split(p, lay, ids, h, inv_cap):
    """The rows of A = M^-1 L for this rank as PETSc's two blocks, built chunk by chunk
    (plain operator: Wendland C2, arithmetic mean, no mirror ghosts)."""
    _, kernel_F = KERNELS["wendland_c2"]
    nl, N, rs, re = lay.n_local, lay.n_global, lay.rstart, lay.rend
    x, vol, k, col = p.x[ids], p.volume[ids], p.k[ids], lay.row_of[ids]
    d_ip = np.zeros(nl + 1, PETSc.IntType)
    o_ip = np.zeros(nl + 1, PETSc.IntType)
    dj = dv = oj = ov = None
    gersh = 0.0
    for start, stop, i, j, r in pair_chunks(x, nl, SUPPORT * h):
        w = vol[i] * vol[j] * pair_conductivity(k[i], k[j], "arithmetic") * kernel_F(r, h)
        solid = col[j] >= 0
        n = stop - start
        i = i - start
        diag = np.bincount(i, weights=w, minlength=n)
        rows = np.concatenate([i[solid], np.arange(n)])
        cols = np.concatenate([col[j[solid]], rs + start + np.arange(n)])
        vals = np.concatenate([-w[solid], diag])
        b = sp.csr_matrix((vals, (rows, cols)), shape=(n, N))
        b.sum_duplicates()
        b.sort_indices()
        del rows, cols, vals, w, i, j, r, solid
        b.data *= np.repeat(inv_cap[start:stop], np.diff(b.indptr))
        gersh = max(gersh, float(np.add.reduceat(np.abs(b.data), b.indptr[:-1]).max()))
        own = (b.indices >= rs) & (b.indices < re)
        rid = np.repeat(np.arange(n), np.diff(b.indptr))
        if dj is None:
            per = b.nnz / n * 1.05
            dj, dv = Grow(per * nl, PETSc.IntType), Grow(per * nl, float)
            oj, ov = Grow(0.2 * per * nl, PETSc.IntType), Grow(0.2 * per * nl, float)
        dj.add((b.indices[own] - rs).astype(PETSc.IntType))
        dv.add(b.data[own])
        oj.add(b.indices[~own].astype(PETSc.IntType))
        ov.add(b.data[~own])
        d_ip[start + 1:stop + 1] = np.bincount(rid[own], minlength=n)
        o_ip[start + 1:stop + 1] = np.bincount(rid[~own], minlength=n)
        del b, own, rid
    np.cumsum(d_ip, out=d_ip)
    np.cumsum(o_ip, out=o_ip)
    csr = ((d_ip, dj.view(), dv.view()), (o_ip, oj.view(), ov.view()))
    if comm.size == 1:
        csr = csr[0]                        # MatCreateSeqAIJWithArrays: no copy either
    mat = PETSc.Mat().createAIJWithArrays(size=((nl, N), (nl, N)), csr=csr, comm=comm)
    KEEP.append((dj, dv, oj, ov, d_ip, o_ip))
    return mat, gersh


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-side", type=int, default=126)
    ap.add_argument("--h-ratio", type=float, default=1.5)
    ap.add_argument("--variant", choices=("project", "split"), default="split")
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    sc = load_scene("static-cuboid", [f"particles.per_side={args.per_side}", f"sph.h_ratio={args.h_ratio}"])
    comm.Barrier()
    t0 = time.perf_counter()
    p = build_particles(sc)
    lay = make_layout(p, comm.size, comm.rank)
    hc = p.heat_capacity[lay.owned]
    if args.variant == "split":
        ids = local_particles(p, lay, SUPPORT * sc.h)
        mat, g = assemble_split(p, lay, ids, sc.h, 1.0 / hc)
        extra = {"gershgorin": g}
    else:
        prob = build_problem(sc, p, lay, comm)
        mat = _petsc_matrix(comm, lay, prob.L, row_scale=1.0 / hc)
        prob.L = None
        extra = {}
    t1 = time.perf_counter()
    M = mat.createVecLeft()
    M.setArray(hc)
    bound = stability_bound(mat, M, scaled=True, **extra)
    t2 = time.perf_counter()
    peaks = comm.gather(memory_kib()["peak_kib"] / 2 ** 20, root=0)
    if comm.rank == 0:
        print(f"{args.variant}: {lay.n_global} rows on {comm.size} rank(s): set-up {t1 - t0:.1f} s, stability "
              f"bound {t2 - t1:.1f} s (dt_stable {bound.dt_stable:.6g} s); peak GiB per rank "
              + ", ".join(f"{x:.3f}" for x in peaks) + f"; sum {sum(peaks):.3f} GiB", flush=True)
    if args.check:
        prob = build_problem(sc, p, lay, comm)
        ref = _petsc_matrix(comm, lay, prob.L, row_scale=1.0 / hc)
        x, y = mat.createVecs()
        x.setRandom()
        y2 = y.duplicate()
        mat.mult(x, y)
        ref.mult(x, y2)
        y2.axpy(-1.0, y)
        rel = y2.norm() / y.norm()
        if comm.rank == 0:
            print(f"MatMult relative difference against sphpetsc's matrix: {rel:.2e}")


if __name__ == "__main__":
    main()
