"""Solvers for the interior block of M + dt/2 K (symmetric positive definite, mass-dominated).

Why three: the matrix is the same at every step, so a factorisation pays for itself over the
hundreds of steps of a run, but a 3-D P2 factor fills in heavily (26e6 entries for 31e3 dofs),
and its triangular solves then cost as much as dozens of sparse products.  Because
dt D / h^2 < 1 on the default meshes, the matrix is close to the mass matrix and Jacobi-
preconditioned CG converges in ~45 iterations with no set-up.  Measured on the default P2
hemisphere mesh (31e3 dofs, one core): SuperLU 10-20 s to factorise and 0.06-0.1 s per solve;
scipy CG 0.6 s per solve (its Python loop dominates); PETSc CG + Jacobi 0.05 s and no set-up.

* "lu": scipy SuperLU, symmetric ordering (MMD on A^T + A), no pivoting (valid for SPD):
  4x to 60x faster to factorise than the default COLAMD with partial pivoting on P2 matrices.
* "cg": scipy CG + Jacobi, warm-started from the last step (no extra dependency).
* "petsc": PETSc KSP CG + Jacobi on PETSC_COMM_SELF (so it also runs on rank 0 of an MPI job
  while the other ranks wait), warm-started, relative true-residual tolerance 1e-12; its
  options are set in code, never read from the options database, so the SPH solver's PETSc
  options cannot change it.
* "auto": "petsc" if petsc4py imports, else "lu" up to LU_MAX_DOFS unknowns, else "cg".
"""

from __future__ import annotations

import scipy.sparse as sp
from scipy.sparse.linalg import cg, splu

# petsc4py is an optional dependency of the FE reference, not a hidden one: without it "auto"
# falls back to scipy ("lu" or "cg") and only an explicit "petsc" fails.
try:
    from petsc4py import PETSc
except ImportError:
    PETSc = None

LU_MAX_DOFS = 60000
RTOL = 1e-12
METHODS = ("auto", "lu", "cg", "petsc")


def have_petsc() -> bool:
    """petsc4py imports and its MPI works."""
    if PETSc is None:
        return False
    try:
        PETSc.COMM_SELF.getSize()
    except Exception:                                   # an installed petsc4py with a broken MPI
        return False
    return True


def choose(method: str, n: int) -> str:
    if method not in METHODS:
        raise ValueError(f"linear solver must be one of {', '.join(METHODS)}, got {method!r}")
    if method != "auto":
        return method
    if have_petsc():
        return "petsc"
    return "lu" if n <= LU_MAX_DOFS else "cg"


class InteriorSolver:
    """``solve(b, x0)`` with a fixed SPD matrix A; counts iterations of the iterative methods."""

    def __init__(self, A, method: str):
        self.method = method
        self.iterations = 0
        A = A.tocsr()
        if method == "lu":
            self.lu = splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        elif method == "cg":
            self.A = A
            self.pc = sp.diags(1.0 / A.diagonal())
        elif method == "petsc":
            if PETSc is None:
                raise ValueError('linear solver "petsc" needs petsc4py, which is not installed')
            A.sort_indices()
            comm = PETSc.COMM_SELF
            self.mat = PETSc.Mat().createAIJ(
                size=A.shape, comm=comm,
                csr=(A.indptr.astype(PETSc.IntType), A.indices.astype(PETSc.IntType), A.data))
            self.mat.assemble()
            ksp = PETSc.KSP().create(comm=comm)
            ksp.setOperators(self.mat)
            ksp.setType(PETSc.KSP.Type.CG)
            ksp.getPC().setType(PETSc.PC.Type.JACOBI)
            ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            ksp.setTolerances(rtol=RTOL, atol=0.0, max_it=5000)
            ksp.setInitialGuessNonzero(True)
            ksp.setUp()
            self.ksp = ksp
            self.x, self.b = self.mat.createVecs()
        else:
            raise ValueError(f"unknown linear solver {method!r}")

    def solve(self, b, x0):
        if self.method == "lu":
            return self.lu.solve(b)
        if self.method == "cg":
            count = [0]
            x, info = cg(self.A, b, x0=x0, rtol=RTOL, atol=0.0, M=self.pc, maxiter=5000,
                         callback=lambda _: count.__setitem__(0, count[0] + 1))
            if info != 0:
                raise RuntimeError(f"CG did not converge (info={info})")
            self.iterations += count[0]
            return x
        self.b.setArray(b)
        self.x.setArray(x0)
        self.ksp.solve(self.b, self.x)
        if self.ksp.getConvergedReason() <= 0:
            raise RuntimeError(f"PETSc CG did not converge (reason {self.ksp.getConvergedReason()})")
        self.iterations += self.ksp.getIterationNumber()
        return self.x.getArray().copy()

    def close(self):
        if self.method == "petsc":
            self.ksp.destroy()
            self.mat.destroy()
            self.x.destroy()
            self.b.destroy()
