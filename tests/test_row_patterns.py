"""The explicit product's loops by row pattern (sphpetsc/row_patterns.py, matmult.c's
sph_row_patterns): the patterns describe the rows they are given to, the generated loops give PETSc's
MatMult to round-off on lattices numbered either way, and the solver's own set-up numbers its rows so
that nearly every row has a generated loop."""
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from mpi4py import MPI
from petsc4py import PETSc

from conftest import MPIEXEC, ROOT
from sphpetsc import matmult, row_patterns
from sphpetsc.distribute import morton_keys
from sphpetsc.scene import load_scene
from sphpetsc.simulation import set_up

pytestmark = pytest.mark.skipif("avx512" not in matmult.library()[1]["kernels"],
                                reason="the pattern loops are AVX-512 (not built for this CPU)")


def lattice_matrix(shape, order: str, seed=0):
    """CSR (int32) of the h_ratio 1.5 stencil (|d| < 3 dx) on a box lattice, rows numbered x fastest
    ("lex") or by the Morton curve, random values."""
    q = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    perm = np.lexsort((q[:, 0], q[:, 1], q[:, 2])) if order == "lex" else np.argsort(morton_keys(q))
    q = q[perm]
    dims = np.array(shape)
    row_of = np.empty(q.shape[0], np.int64)
    row_of[(q[:, 2] * dims[1] + q[:, 1]) * dims[0] + q[:, 0]] = np.arange(q.shape[0])
    rows, cols = [], []
    for d in [(a, b, c) for a in range(-2, 3) for b in range(-2, 3) for c in range(-2, 3) if a * a + b * b + c * c < 9]:
        qq = q + d
        ok = np.all((qq >= 0) & (qq < dims), axis=1)
        rows.append(np.flatnonzero(ok))
        cols.append(row_of[(qq[ok, 2] * dims[1] + qq[ok, 1]) * dims[0] + qq[ok, 0]])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    rng = np.random.default_rng(seed)
    A = sp.csr_matrix((rng.standard_normal(rows.size), (rows, cols)), shape=(q.shape[0],) * 2)
    A.sort_indices()
    return A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data


def test_each_pattern_describes_its_rows():
    ia, ja, _ = lattice_matrix((14, 12, 10), "lex")          # small: 59 % of the rows in 7 patterns
    found = row_patterns.detect(matmult.library()[0], ia, ja)
    assert found.specialised_share >= 0.5 and 1 <= len(found.patterns) <= row_patterns.MAX_PATTERNS
    for i in np.flatnonzero(found.kind != row_patterns.GATHER):
        runs = found.patterns[found.kind[i]]
        cols = ja[ia[i]:ia[i + 1]]
        assert sum(length for _, length in runs) == cols.size
        rebuilt = np.concatenate([cols[koff] + np.arange(length) for koff, length in runs])
        assert np.array_equal(rebuilt, cols), i


@pytest.mark.parametrize("order", ["lex", "morton"])
def test_pattern_loops_equal_petsc_matmult(order, monkeypatch):
    if order == "morton":                       # short runs, patterns of a few rows each: take them anyway
        monkeypatch.setattr(row_patterns, "MIN_ROWS", 1)
        monkeypatch.setattr(row_patterns, "MIN_SHARE", 0.0)
    ia, ja, a = lattice_matrix((20, 18, 16), order, seed=1)
    n = ia.size - 1
    mat = PETSc.Mat().createAIJWithArrays(size=(n, n), csr=(ia, ja, a), comm=PETSc.COMM_SELF)
    product = matmult.CompiledProduct(mat, (ia, ja, a), None, np.zeros(0, np.int32), "avx512")
    assert product.patterns is not None
    if order == "lex":
        assert product.patterns.specialised_share >= 0.85     # 0.87 measured (boundary rows: gather)
    rng = np.random.default_rng(2)
    x, y, ref, q = mat.createVecRight(), mat.createVecLeft(), mat.createVecLeft(), mat.createVecLeft()
    x.setArray(rng.standard_normal(n))
    q.setArray(rng.standard_normal(n) * 1e3)
    mat.mult(x, ref)
    product.mult(x, y)
    r = ref.getArray(readonly=True)
    assert np.max(np.abs(y.getArray(readonly=True) - r)) <= 1e-14 * np.max(np.abs(r))
    fused = y.duplicate()
    product.mult(x, fused, plus=q)
    y.axpy(1.0, q)                              # the source: rounded as the product, then VecAXPY
    assert np.array_equal(fused.getArray(readonly=True), y.getArray(readonly=True))


def test_the_solvers_rows_mostly_take_a_pattern_loop():
    """The set-up numbers a rank's rows x fastest (distribute.py), so the cuboid's rows fall into a
    few patterns: 30 x 30 x 15 (13 500 rows) on one rank, 0.92 in 11 patterns."""
    sim = set_up(load_scene("static-cuboid", ["particles.per_side=30"]), ts_type="euler", comm=MPI.COMM_WORLD)
    choice = sim.stepper.matmult
    assert choice.kind == "compiled-avx512"
    report = choice.to_dict()
    assert report["row_patterns"] >= 1 and report["rows_by_pattern"] >= 0.9, report


@pytest.mark.parametrize("ranks", [2, 3])
def test_pattern_loop_on_several_ranks(ranks):
    """row_patterns_check.py: MatMult to round-off, the fused source bit for bit as MatMult then
    VecAXPY, the off-diagonal pass over a small share of the rows."""
    out = subprocess.run([str(MPIEXEC), "-n", str(ranks), sys.executable, str(ROOT / "tests" / "row_patterns_check.py")],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    diff, same, off_share, pattern_share = out.stdout.split("@@")[1].split()
    assert float(diff) <= 1e-14 and same == "1"
    assert float(off_share) < 0.5 and float(pattern_share) >= 0.7      # 3 ranks: 0.44 and 0.76 measured


def test_x_prefetch_stride_is_the_lattice_line():
    """The interior pattern's runs are one lattice line (nx columns) apart within a plane of the
    stencil: the stride its loop prefetches x by."""
    ia, ja, _ = lattice_matrix((23, 17, 12), "lex")
    found = row_patterns.detect(matmult.library()[0], ia, ja)
    top = int(np.bincount(found.kind[found.kind != row_patterns.GATHER]).argmax())
    assert found.x_stride[top] == 23
    code = row_patterns.source(found.patterns, found.x_stride)
    assert code.count("] + 23), _MM_HINT_T0);") >= len(found.patterns[top])     # every run of the pattern
