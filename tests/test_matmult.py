"""The explicit step's compiled product (sphpetsc/matmult.py, run.matmult): the same y = A x as
PETSc's MatMult on PETSc's own arrays, the same run on 1, 2 and 3 ranks, and a fallback that never
lets an unexpected storage change a result."""
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from conftest import MPIEXEC, ROOT, read_run, run_cli
from sphpetsc import matmult
from sphpetsc.scene import load_scene
from sphpetsc.simulation import set_up

# walls held at T0 and the fourth-order Laplacian: rows of every kind (interior, surface, wall-coupled)
SMALL = ["particles.per_side=11", "sph.surface_treatment='mirror'", "sph.laplacian='fourth_order'",
         "run.end_tau=0.2"]
KERNELS = matmult.library()[1]["kernels"]


def simulation(*extra, ts_type="euler"):
    return set_up(load_scene("static-cuboid", [*SMALL, *extra]), ts_type=ts_type, comm=MPI.COMM_WORLD)


@pytest.mark.parametrize("kernel", KERNELS)
def test_compiled_product_equals_petsc_matmult(kernel):
    """Each built loop against PETSc's MatMult on a random vector: equal to summation-order round-off."""
    sim = simulation()
    op = sim.problem.operator
    product = matmult.CompiledProduct(op.mat, op.diag_csr, op.off_csr, op.ghosts, kernel)
    rng = np.random.default_rng(3)
    x, y, ref = op.mat.createVecRight(), op.mat.createVecLeft(), op.mat.createVecLeft()
    x.setArray(rng.standard_normal(x.getLocalSize()))
    op.mat.mult(x, ref)
    product.mult(x, y)
    r = ref.getArray(readonly=True)
    assert np.max(np.abs(y.getArray(readonly=True) - r)) <= 1e-14 * np.max(np.abs(r))
    assert product.agreement(MPI.COMM_WORLD) <= 1e-14


@pytest.mark.parametrize("kernel", KERNELS)
def test_fused_source_rounds_as_matmult_then_axpy(kernel):
    """mult(x, y, plus=q) (the explicit RHS's source added in the product's own pass) equals the
    product followed by VecAXPY(1, q) bit for bit, as the RHS computed it before."""
    sim = simulation()
    op = sim.problem.operator
    product = matmult.CompiledProduct(op.mat, op.diag_csr, op.off_csr, op.ghosts, kernel)
    rng = np.random.default_rng(5)
    x, q, y, ref = (op.mat.createVecRight(), op.mat.createVecLeft(), op.mat.createVecLeft(),
                    op.mat.createVecLeft())
    x.setArray(rng.standard_normal(x.getLocalSize()))
    q.setArray(rng.standard_normal(q.getLocalSize()) * 1e3)
    product.mult(x, ref)
    ref.axpy(1.0, q)
    product.mult(x, y, plus=q)
    assert np.array_equal(y.getArray(readonly=True), ref.getArray(readonly=True))
    assert product.calls == 2


def test_auto_uses_the_compiled_loop_for_explicit_schemes_only():
    explicit = simulation()
    expected = "compiled-avx512" if "avx512" in KERNELS else "petsc"
    assert explicit.stepper.matmult.kind == expected
    assert explicit.stepper.product is not explicit.stepper.mat or expected == "petsc"
    implicit = simulation(ts_type="beuler")
    assert implicit.stepper.matmult.kind == "petsc" and "implicit" in implicit.stepper.matmult.reason
    assert simulation("run.matmult='petsc'").stepper.matmult.kind == "petsc"


def test_a_product_that_disagrees_falls_back_to_petsc():
    """Storage not as the loop expects (here: values changed behind PETSc's back in a copy): the check
    against MatMult refuses the compiled product, and the run multiplies with PETSc's Mat."""
    sim = simulation()
    op = sim.problem.operator
    ia, ja, a = op.diag_csr
    op.diag_csr = (ia, ja, a * (1 + 1e-9))
    choice = matmult.choose_product("native", op, MPI.COMM_WORLD, explicit=True)
    assert choice.kind == "petsc" and choice.agreement_failed and choice.product is op.mat
    assert choice.agreement > 1e-10


@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_runs_equal_petscs_on_any_rank_count(ranks, tmp_path):
    """The whole run with the compiled loop (in the fused Euler step) against PETSc's MatMult (in
    TSEULER), on 1 to 3 ranks (the off-diagonal block and its ghost scatter from 2 on): temperatures
    equal to round-off, energy audit unchanged, and the summary says which product and step ran."""
    base = ["static-cuboid", *[a for s in SMALL for a in ("--set", s)], "--no-fields", "--quiet"]
    runs = {}
    modes = ["petsc", "native"]          # "auto" picks the same loop as "native" where AVX-512 builds (tested above)
    for mode in modes:
        out = tmp_path / mode
        run_cli([*base, "--set", f"run.matmult='{mode}'", "--out", out], ranks=ranks, check=0)
        runs[mode] = read_run(out)
    s_ref, f_ref = runs["petsc"]
    assert s_ref["matmult"]["kind"] == "petsc" and s_ref["step"]["kind"] == "petsc"
    for mode in modes[1:]:
        s, f = runs[mode]
        assert s["matmult"]["kind"].startswith("compiled-"), s["matmult"]
        assert s["step"]["kind"] == "fused-euler", s["step"]       # sphpetsc/fused_euler.py
        assert s["matmult"]["max_rel_diff_vs_petsc"] <= 1e-14
        assert np.max(np.abs(f["T"] - f_ref["T"])) <= 1e-13 * np.max(np.abs(f_ref["T"]))
        assert s["energy"]["relative_imbalance"] == pytest.approx(s_ref["energy"]["relative_imbalance"], abs=1e-12)
        assert s["steps"] == s_ref["steps"]


def test_bad_matmult_value_is_one_line(tmp_path):
    proc = run_cli(["static-cuboid", "--set", "particles.per_side=7", "--set", "run.matmult='fast'",
                    "--out", tmp_path / "o"], check=2)
    assert "run.matmult" in proc.stderr and "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_a_rank_without_ghost_columns_takes_part_in_the_scatter():
    """The ghost scatter is collective: a rank whose rows reach no other rank's columns (here rank 0)
    still joins it, and the product equals PETSc's MatMult on every rank."""
    proc = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(ROOT / "tests" / "matmult_check.py")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [s for s in proc.stdout.splitlines() if s.startswith("@@ ")][0].split()
    assert line[2] == "True" and line[3] == "1"          # rank 0 has no ghosts, rank 1 has
    assert float(line[1]) <= 1e-15
