"""``python -m benchmarks.performance.petsc_builds VENV_A VENV_B [--rounds 5]``: two PETSc builds (two
virtual environments, e.g. PETSc compiled at -O3 and at -O2) timed on the same kernels, in turns.

Why: setup.sh chooses PETSc's optimisation level for its compile time; this measures what the choice
costs where the project calls PETSc's own compiled code (not the BLAS it links, nor sphpetsc's product).
Each round starts one fresh process per build (A B, then B A, ...), so both see the same machine; a
quantity's figure is the median over rounds of its best of 3 repetitions in a process.

The operator: a 100^3 lattice with every offset strictly inside radius 3 (92 neighbours, as the SPH
operator at h_ratio 1.5), zero row sums; the 1e5 system for ILU is the same at 46^3.  Vectors of 1e6
(8 MB: they stay in the last-level cache, where a loop's vectorisation shows).  Writes
results/petsc_builds.json and .md.  Needs numpy, scipy and petsc4py in both environments.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

QUANTITIES = {   # name: what it times
    "aij_mult_ms": "MatMult, AIJ, 1e6 rows",
    "sell_mult_ms": "MatMult, SELL (MatConvert), 1e6 rows",
    "vec_aypx_ms": "VecAYPX (TS Euler's update), 1e6",
    "vec_axpy_ms": "VecAXPY (BLAS daxpy), 1e6",
    "vec_copy_ms": "VecCopy, 1e6",
    "vec_norminf_ms": "VecNorm(NORM_INFINITY) (the step guard), 1e6",
    "vec_maxpy4_ms": "VecMAXPY of 4 vectors (GMRES), 1e6",
    "cg_jacobi_30it_ms": "KSP CG + Jacobi, 30 iterations, (I - 0.05 L) at 1e6",
    "ts_euler_step_ms": "TS Euler step, linear RHS (MatMult + Vec updates), 1e6",
    "ilu0_setup_ms": "PCILU(0) set-up (symbolic + numeric factorisation), 1e5",
    "gmres_ilu_30it_ms": "KSP GMRES(30) + ILU(0), 30 iterations, 1e5",
    "create_aij_ms": "MatCreateSeqAIJ from CSR arrays (copying), 1e6",
}


def lattice(n: int):
    import scipy.sparse as sp
    offsets = [(i, j, k) for i in range(-3, 4) for j in range(-3, 4) for k in range(-3, 4)
               if 0 < i * i + j * j + k * k < 9]
    idx = np.arange(n ** 3).reshape(n, n, n)
    rows, cols, vals = [], [], []
    for i, j, k in offsets:
        a = idx[max(0, -i):n - max(0, i), max(0, -j):n - max(0, j), max(0, -k):n - max(0, k)]
        b = idx[max(0, i):n + min(0, i), max(0, j):n + min(0, j), max(0, k):n + min(0, k)]
        rows.append(a.ravel())
        cols.append(b.ravel())
        vals.append(np.full(a.size, 1.0 / (i * i + j * j + k * k)))
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n ** 3,) * 2)
    A = (A - sp.diags(np.asarray(A.sum(axis=1)).ravel())).tocsr()
    A.sort_indices()
    return A


def _best(f, reps=3) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def _aij(PETSc, A):
    csr = (A.indptr.astype(PETSc.IntType), A.indices.astype(PETSc.IntType), A.data)
    return PETSc.Mat().createAIJ(size=A.shape, csr=csr, comm=PETSc.COMM_SELF)


def worker(out: Path):
    """One build's figures, in this process (run under that build's Python)."""
    from petsc4py import PETSc
    res = {}
    A = lattice(100)
    res["create_aij_ms"] = 1e3 * _best(lambda: _aij(PETSc, A).destroy())
    M = _aij(PETSc, A)
    x, y = M.createVecs()
    x.setRandom()
    w = x.duplicate()
    per = lambda n, f: 1e3 * _best(lambda: [f() for _ in range(n)]) / n    # noqa: E731
    res["aij_mult_ms"] = per(10, lambda: M.mult(x, y))
    S = M.convert("sell", PETSc.Mat())                  # without a target, convert works in place
    res["sell_mult_ms"] = per(10, lambda: S.mult(x, y))
    S.destroy()
    res["vec_aypx_ms"] = per(50, lambda: y.aypx(0.5, x))
    res["vec_axpy_ms"] = per(50, lambda: y.axpy(0.5, x))
    res["vec_copy_ms"] = per(50, lambda: x.copy(w))
    res["vec_norminf_ms"] = per(50, lambda: (x.stateIncrease(), x.norm(PETSc.NormType.INFINITY)))  # no cached norm
    vs = [x.duplicate() for _ in range(4)]
    for v in vs:
        v.setRandom()
    res["vec_maxpy4_ms"] = per(20, lambda: w.maxpy([0.1, 0.2, 0.3, 0.4], vs))
    B = M.copy()
    B.scale(-0.05)
    B.shift(1.0)
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setOperators(B)
    ksp.setType("cg")
    ksp.getPC().setType("jacobi")
    ksp.setTolerances(rtol=1e-50, atol=1e-50, max_it=30)
    ksp.setNormType(PETSc.KSP.NormType.NONE)
    res["cg_jacobi_30it_ms"] = 1e3 * _best(lambda: ksp.solve(x, w))
    ts = PETSc.TS().create(PETSc.COMM_SELF)
    ts.setProblemType(PETSc.TS.ProblemType.LINEAR)
    ts.setType("euler")
    ts.setRHSFunction(PETSc.TS.computeRHSFunctionLinear)
    ts.setRHSJacobian(PETSc.TS.computeRHSJacobianConstant, M, M)
    ts.setTimeStep(1e-4)
    ts.setMaxSteps(10 ** 9)
    ts.setMaxTime(1e9)
    u = x.copy()
    ts.setSolution(u)
    ts.setUp()
    res["ts_euler_step_ms"] = per(20, ts.step)
    C = _aij(PETSc, lattice(46))
    C.scale(-0.05)
    C.shift(1.0)
    xc, bc = C.createVecs()
    bc.setRandom()

    def ilu():
        k = PETSc.KSP().create(PETSc.COMM_SELF)
        k.setOperators(C)
        k.setType("gmres")
        k.getPC().setType("ilu")
        k.setTolerances(rtol=1e-50, atol=1e-50, max_it=30)
        k.setUp()
        return k
    res["ilu0_setup_ms"] = 1e3 * _best(lambda: ilu().destroy())
    k = ilu()
    res["gmres_ilu_30it_ms"] = 1e3 * _best(lambda: k.solve(bc, xc))
    out.write_text(json.dumps({"figures": res, "petsc": PETSc.Sys.getVersionInfo(), "cc_flags": petsc_cc_flags()}))


def petsc_cc_flags() -> str:
    """CC_FLAGS of the petscvariables of the PETSc this process imports ('?' if not found)."""
    import petsc4py
    cfg = petsc4py.get_config()
    path = Path(cfg["PETSC_DIR"]) / cfg.get("PETSC_ARCH", "") / "lib" / "petsc" / "conf" / "petscvariables"
    for line in path.read_text().splitlines() if path.exists() else ():
        if line.startswith("CC_FLAGS ="):
            return line.split("=", 1)[1].strip()
    return "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("venv_a", type=Path)
    ap.add_argument("venv_b", type=Path)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--results", type=Path, default=None)
    args = ap.parse_args(argv)
    for v in (args.venv_a, args.venv_b):
        if not (v / "bin" / "python").exists():
            print(f"petsc_builds: {v}/bin/python not found (give two virtual environments)", file=sys.stderr)
            return 2
    runs = {"A": [], "B": []}
    flags = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for label in ("AB" if r % 2 == 0 else "BA"):
                venv = args.venv_a if label == "A" else args.venv_b
                out = Path(tmp) / f"{label}{r}.json"
                subprocess.run([str(venv / "bin" / "python"), "-m", "benchmarks.performance.petsc_builds",
                                "--worker", str(out)], check=True, cwd=Path(__file__).resolve().parents[2])
                got = json.loads(out.read_text())
                runs[label].append(got["figures"])
                flags[label] = got["cc_flags"]
                print(f"[petsc_builds] round {r + 1}/{args.rounds} {label}: AIJ MatMult "
                      f"{got['figures']['aij_mult_ms']:.1f} ms", file=sys.stderr)
    rows, data = [], {}
    for q, what in QUANTITIES.items():
        a, b = [x[q] for x in runs["A"]], [x[q] for x in runs["B"]]
        ma, mb = float(np.median(a)), float(np.median(b))
        data[q] = {"what": what, "A": a, "B": b, "median_A": ma, "median_B": mb, "B_over_A": mb / ma}
        rows.append(f"| {what} | {ma:.4g} [{min(a):.4g} .. {max(a):.4g}] | {mb:.4g} [{min(b):.4g} .. {max(b):.4g}] "
                    f"| {mb / ma:.3f} |")
    from ..common import RESULTS, record
    table = "\n".join([
        "# Two PETSc builds on the same kernels", "",
        f"{time.strftime('%Y-%m-%d %H:%M:%S')}; `python -m benchmarks.performance.petsc_builds {args.venv_a} "
        f"{args.venv_b} --rounds {args.rounds}`; ms, median [min .. max] over {args.rounds} rounds of the best of 3 "
        "in a fresh process, the two builds in turns.", "",
        f"* A: `{args.venv_a}`, PETSc CC_FLAGS `{flags['A']}`",
        f"* B: `{args.venv_b}`, PETSc CC_FLAGS `{flags['B']}`", "",
        "| quantity | A ms | B ms | B / A |", "|---|---|---|---|", *rows, ""])
    record("petsc_builds", {"A": str(args.venv_a), "B": str(args.venv_b), "cc_flags": flags, "rounds": args.rounds,
                            "figures": data}, table, results=args.results or RESULTS)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        worker(Path(sys.argv[2]))
    else:
        sys.exit(main())
