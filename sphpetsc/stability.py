"""The explicit stability limit of the assembled operator: dt_stable = 2 / |lambda_max(M^-1 L)|.

|lambda_max| comes from Lanczos on the distributed matrix (symmetrised as M^-1/2 L M^-1/2, with full
re-orthogonalisation), plus the Ritz value's residual bound so the limit does not over-promise, and
capped by the Gershgorin bound (always safe, usually pessimistic) taken from the rows as they are
assembled (petsc_operator.py), so the matrix is never read back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from .geometry import _splitmix64


@dataclass(frozen=True)
class StabilityBound:
    dt_stable: float            # 2 / |lambda_max| from Lanczos, with its residual bound
    dt_gershgorin: float        # 2 / (Gershgorin bound): always safe, usually pessimistic
    lambda_max: float           # Ritz estimate of |lambda_max| of M^-1 L


def gershgorin_local(indptr, data, heat_capacity=None, chunk=65536) -> float:
    """max over this rank's rows of sum_b |A_ab| (rows divided by heat_capacity when given), in
    chunks so no nnz-sized temporary is made."""
    best = 0.0
    for a in range(0, indptr.size - 1, chunk):
        b = min(a + chunk, indptr.size - 1)
        seg = np.abs(data[indptr[a]:indptr[b]])
        sums = np.add.reduceat(seg, indptr[a:b] - indptr[a]) if seg.size else np.zeros(b - a)
        sums[np.diff(indptr[a:b + 1]) == 0] = 0.0
        if heat_capacity is not None:
            sums = sums / heat_capacity[a:b]
        if sums.size:
            best = max(best, float(sums.max()))
    return best


def start_vector(ids: np.ndarray, seed: int) -> np.ndarray:
    """Lanczos's start vector on the rows whose global ids are ``ids``: uniform in [-1, 1), a hash
    of each id and the seed (splitmix64), so it is the same vector on any number of ranks, whatever
    the row order inside a rank, and no rank draws N numbers."""
    with np.errstate(over="ignore"):
        z = _splitmix64(np.asarray(ids, dtype=np.uint64) ^ _splitmix64(np.full(1, seed, dtype=np.uint64)))
    return 2.0 * (z >> np.uint64(11)).astype(np.float64) * (2.0 ** -53) - 1.0


def stability_bound(mat: PETSc.Mat, heat_capacity: PETSc.Vec, *, scaled: bool, iterations: int = 40,
                    seed: int = 12345, gershgorin: float | None = None, ids=None) -> StabilityBound:
    """|lambda_max| of M^-1 L by Lanczos on the symmetric B = M^-1/2 L M^-1/2.

    ``mat`` is A = M^-1 L when ``scaled`` (B x = M^1/2 A M^-1/2 x) or L itself.  ``ids``: the global
    ids of this rank's rows, row order (layout.owned_ids; None: the rows themselves), on which the
    start vector depends.  The returned dt_stable uses the Ritz value plus its residual bound, so it
    does not over-promise."""
    sqrt_m = heat_capacity.copy()
    sqrt_m.sqrtabs()
    inv_sqrt_m = sqrt_m.copy()
    inv_sqrt_m.reciprocal()
    pre, post = (inv_sqrt_m, sqrt_m) if scaled else (inv_sqrt_m, inv_sqrt_m)
    tmp, y = mat.createVecs()

    def apply(x, out):
        tmp.pointwiseMult(pre, x)
        mat.mult(tmp, out)
        out.pointwiseMult(out, post)

    comm = mat.getComm().tompi4py()
    if gershgorin is None:
        ia, ja, va = mat.getValuesCSR()             # a full copy: pass ``gershgorin`` to avoid it
        gershgorin = gershgorin_local(ia, va, None if scaled else heat_capacity.getArray(readonly=True))
    gersh = comm.allreduce(gershgorin, op=MPI.MAX)

    n = mat.getSize()[0]
    if ids is None:
        ids = np.arange(*mat.getOwnershipRange())
    v = y.duplicate()
    v.setArray(start_vector(ids, seed))
    v.scale(1.0 / v.norm())
    basis, alphas, betas = [v], [], []
    w = y.duplicate()
    for it in range(min(iterations, n)):
        apply(basis[-1], w)
        a = w.dot(basis[-1])
        alphas.append(a)
        for _ in range(2):                    # full (classical Gram-Schmidt) re-orthogonalisation,
            coeffs = w.mDot(basis)            # twice ("twice is enough": one pass loses
            w.maxpy(-np.asarray(coeffs), basis)   # orthogonality geometrically here)
        beta = w.norm()
        if beta < 1e-14 * abs(a) or it == min(iterations, n) - 1:
            betas.append(beta)
            break
        betas.append(beta)
        nxt = w.copy()
        nxt.scale(1.0 / beta)
        basis.append(nxt)
    k = len(alphas)
    tri = np.diag(alphas) + np.diag(betas[:k - 1], 1) + np.diag(betas[:k - 1], -1)
    evals, evecs = np.linalg.eigh(tri)
    idx = int(np.argmax(np.abs(evals)))
    ritz = abs(evals[idx])
    resid = abs(betas[k - 1] * evecs[-1, idx])
    lam = min(ritz + resid, gersh) if gersh > 0 else ritz + resid
    dt_stable = 2.0 / lam if lam > 0 else math.inf
    return StabilityBound(dt_stable=dt_stable, dt_gershgorin=2.0 / gersh if gersh > 0 else math.inf,
                          lambda_max=ritz)


def with_rate(bound: StabilityBound, rate: float) -> StabilityBound:
    """The limit when diagonal terms of at most ``rate`` [1/s] are added to M^-1 L (the state terms'
    Jacobians): |lambda_max| grows by at most ``rate`` (Weyl's inequality, symmetric M^-1/2 L M^-1/2
    plus a diagonal), so 2 / (2/dt + rate) stays a bound."""
    if rate <= 0:
        return bound
    lam = 2.0 / bound.dt_stable + rate
    return StabilityBound(dt_stable=2.0 / lam, dt_gershgorin=2.0 / (2.0 / bound.dt_gershgorin + rate),
                          lambda_max=bound.lambda_max + rate)


def with_slope(bound: StabilityBound, slope: float) -> StabilityBound:
    """The limit for a temperature-dependent material, whose linearised operator is M^-1 L diag(s)
    with s = du/dh = k / c_app in [0, slope] (material_state.py): diag(s)^1/2 M^-1/2 L M^-1/2
    diag(s)^1/2 is similar to it and has norm at most slope |lambda_max(M^-1 L)|, so the geometric
    operator's limit divided by the largest k / cp the material reaches stays a bound."""
    return StabilityBound(dt_stable=bound.dt_stable / slope, dt_gershgorin=bound.dt_gershgorin / slope,
                          lambda_max=bound.lambda_max * slope)
