"""The FE reference with real-material physics: k(T), cp(T), latent heat, surface losses.

:func:`reference_fem.solver.solve` hands a scene over to :func:`solve` here when its material is not
constant (``scene.material_model``, else ``scene.material.model``, has ``constant`` False) or its
free faces lose heat (``surface_loss.h`` or ``surface_loss.emissivity`` > 0); every other scene runs
the linear Crank-Nicolson path exactly as before (bitwise: tests/test_fem_materials.py).  The state
is the temperature RISE u above ``material.T0``, as in the linear path and the SPH solver, so the
outputs compare directly; the material is evaluated at the absolute T = T0 + u through its own
pointwise functions only (k, enthalpy, apparent_cp: the material's definition), none of the SPH
solver's numerics.

Formulation: the enthalpy form, conservative.  For every test function v,

    int rho (H(T^{n+1}) - H(T^n)) v + dt int [theta k(T^{n+1}) grad u^{n+1} + (1 - theta) k(T^n) grad u^n] . grad v
      + dt int_faces [theta g(u^{n+1}) + (1 - theta) g(u^n)] v  =  dt int Qbar v,

H the material's specific enthalpy (J/kg relative to T0, latent heat over the mushy range included,
exact), g = h (T - T_inf) + eps sigma (T^4 - T_inf^4) on the named flat faces of a cuboid
(``surface_loss.faces``, T_inf = T0 + surface_loss.temperature; curved bodies are refused), Qbar
the source averaged over the step (the linear path's load, so its energy is the linear path's).
theta = 1/2 (Crank-Nicolson, started like the linear path with two backward-Euler half steps) by
default, theta = 1 with ``scheme="be"``.  Both telescope: the sum of a step's equations over all test
functions is the step's energy balance, so

    deposited = stored + through the walls + lost through the faces

closes to the Newton tolerance (``energy.relative_imbalance``, measured 1e-13 .. 4e-12 in every run
of the tests and of the AM-Bench track): stored is sum rho (H(T_end) - H(T_0)) w over the quadrature
points the equations use, the wall heat minus the residual at the Dirichlet dofs (as in the linear
path), the loss the theta-weighted time integral of int g over the faces (``energy.lost_J``).
Crank-Nicolson stays robust through the mushy range (the Stefan problem down to a 0.5 K range;
measured: its Stefan front errors are those of backward Euler at the same step, 1.2-1.4 % at 20
elements, its Kirchhoff-slab errors 17-85x smaller), so it is the default.

Quadrature.  H, k and cp are evaluated at the quadrature points of u_h.  The rules are skfem's with
positive weights (``quadrature_rule``: 1, 4, 14, 15, 24 points, exact to degree 1, 2, 4, 5, 6; the
others have negative weights, which can make the stored enthalpy non-monotone), optionally composed
over the 8**split sub-tetrahedra of each element.  Defaults (QUADRATURE): P2 the 14-point rule (it
integrates the constant-property mass and stiffness exactly: the nonlinear path then reproduces the
linear one to 1.6e-12), P1 the 4-point rule on 8 sub-tetrahedra.  Measured on the two-phase Stefan
problem of the tests (10 K mushy range, front 40 um deep, largest front error over 4 times at 20 / 40 /
80 elements of 10 / 5 / 2.5 um): P2 14 points 1.4 / 0.39 / 0.11 %, 24 points 0.93 / 0.36 / 0.10 %,
112 (14 x 8 sub-elements) 0.64 / 0.16 / 0.11 %; P1 4 points 5.9 / 2.4 / 0.38 %, 32 (4 x 8) 4.1 / 1.4 /
0.31 %, 256 (4 x 64) 3.9 / 1.2 / 0.44 %.  The sharp enthalpy jump costs a few tenths of a percent at
most beyond what the element order gives, so no rule finer than the default pays for its points.
The loss faces use a positive triangle rule of order 2 order + 2.

Newton with the exact Jacobian: rho apparent_cp(T) phi_j v + theta dt [k grad phi_j . grad v +
k'(T) phi_j grad u . grad v] (k' a central difference of k over +-KPRIME_DT: the material gives k
only; k' makes the matrix non-symmetric) + theta dt g'(u) phi_j v on the faces.  Each step starts
from the better of u^n and the linear extrapolation of the last two steps; an update that does not
lower ||R|| is halved (line search, at most LINE_SEARCH_HALVINGS times); converged when
||R_interior|| <= NEWTON_RTOL ||R_interior(u^n)|| (relative to the step's net forcing) or below the
residual's own round-off floor (ROUNDOFF x the size of its mass term); NEWTON_MAX_ITERATIONS without
that raises :class:`NewtonFailure` naming the step, its time and the residual history.  The interior
block is solved by PETSc GMRES(200) + Jacobi (``linear_solver`` "petsc", the default when petsc4py
imports; the linear path's CG needs symmetry), to a relative 1e-6 far from convergence and to a
tenth of the Newton tolerance near it; or scipy's SuperLU ("lu") or GMRES + Jacobi ("cg").
Measured on the AM-Bench track (P2, 26e3 dofs): Jacobi 20 GMRES iterations per solve, ILU(0) 9,
but ILU's set-up made the run 17 % slower; SOR 11 iterations, no faster.

Cost: element kernels without skfem's assembly loop.  On an affine mesh grad a . grad b =
hat-g_a^T C hat-g_b with C = invDF invDF^T per element, so every local Jacobian is one BLAS product
Z (nel, 10 nq) @ B (10 nq, nb^2) of per-element quadrature-point coefficients (rho c_app dx, the 6
entries of C times theta dt k dx, the k' term's 3) with a reference table built once, and every
residual [rho dH dx | flux_a (3)] (nel, 4 nq) @ (4 nq, nb); both scatter through positions in a CSR
pattern (and its interior block) found once, into a PETSc matrix that works on the numpy values in
place.  An element's Jacobian is rebuilt only when one of its quadrature-point temperatures moved by
more than ``jacobian_refresh`` / (the material's largest relative k' / k or c_app' / c_app) since it
was built (JACOBIAN_REFRESH 1e-3: about 1 K for IN625), or crossed the solidus or the liquidus, or
theta dt changed; refresh 0 gives the exact Jacobian at every iteration.  The residual is always
exact on every element, so the converged solution does not depend on this, only the iteration count:
the first 20 steps of the AM-Bench track (coarse mesh): exact Jacobian 2.57 Newton iterations per
step, refresh 1e-3 2.62 with 13 % of the element matrices rebuilt, 1e-2 3.43 with 5 %.

Measured on the AM-Bench 2018 single track (cases/amb2018-02-b.toml: IN625 k(T), cp(T), latent
heat over 1410-1620 K, convection and radiation from the top, 179.2 W at 0.8 m/s; run with the
FEM's Beer-Lambert source of laser.w0 and alpha while the volumetric Gaussian of reference_fem/source.py
is being written, so the melt pool is not yet the case's; P2, dt 5 us, one core of a machine shared
with other jobs, CPU time):

* melt pool (liquidus) at the end of a 0.6 mm track, width / depth: 123.66 / 36.54 um at mesh level -2
  (11.7e3 dofs), 124.29 / 36.23 at -1 (26.4e3), 124.13 / 36.28 at 0 (63.3e3); dt 2.5 us at level -1:
  124.29 / 36.23.  Level -1 is converged to 0.13 % in width and 0.15 % in depth, level -2 to 0.4 % /
  0.7 %;
* one step on the full track's level 0.33 mesh (201,706 dofs, 141,261 elements): 3.4-3.7 s CPU
  (residual 45 %, GMRES 40 %, Jacobian 10 %, source 2 %), 3.7 Newton iterations, 21 GMRES
  iterations per solve, 3.7 % of the element matrices rebuilt per iteration; set-up 10 s;
* the full 2 mm track (2.5 ms, 501 steps) at level -1 (61,310 dofs): 337 s CPU (5.6 min; 0.64 s per
  step, 0.72 s over the last quarter), 3.1 Newton iterations per step (at most 4), 12 % of the element
  matrices rebuilt per iteration, energy closed to 1.5e-12, deposited against the exact absorbed
  energy 1.8e-6; melt pool at the end 123.87 / 36.20 um (the 0.6 mm track's within 0.3 %: quasi-
  steady).  Per step the cost grows about linearly with the dofs: level 0 (150e3 dofs) about
  1.6-2.6 s, 14-22 min for the track; the 200e3-dof mesh 29-31 min.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import gmres, splu
from skfem import Basis, FacetBasis, MeshTet
from skfem.mapping import MappingAffine
from skfem.quadrature import get_quadrature
from skfem.refdom import RefTet

from sphpetsc.errors import SceneError

from . import linsolve
from . import solver as linear
from .probes import as_points, probe_matrix

SIGMA = 5.670374419e-8            # Stefan-Boltzmann, W/(m^2 K^4)
NEWTON_RTOL = 1e-10
NEWTON_MAX_ITERATIONS = 40
LINE_SEARCH_HALVINGS = 10
KPRIME_DT = 1e-3                  # K, half-width of the central difference for dk/dT
JACOBIAN_REFRESH = 1e-3
ROUNDOFF = 1e-13                  # residual floor, relative to the size of the mass term
POSITIVE_TET_ORDERS = (1, 2, 5, 6, 7)
# element order -> (skfem order of the base tetrahedron rule, sub-tetrahedron levels): measured in
# tests/test_fem_materials.py and the module docstring of that file
QUADRATURE = {1: (2, 1), 2: (5, 0)}
SCHEMES = {"cn": 0.5, "be": 1.0}
PC_TYPE = "jacobi"                # PETSc preconditioner of the Newton systems (measured: module docstring)


class NewtonFailure(RuntimeError):
    """Newton did not reach its tolerance in NEWTON_MAX_ITERATIONS."""


# ---------------------------------------------------------------------------------------------
# What the scene asks for

@dataclass(frozen=True)
class Losses:
    h: float                      # W/(m^2 K)
    emissivity: float
    ambient: float                # a rise above T0, K
    faces: tuple

    @property
    def active(self) -> bool:
        return self.h > 0 or self.emissivity > 0


def losses_of(scene) -> Losses:
    """The scene's surface losses; keys that the scene does not have yet count as 0."""
    table = getattr(scene, "surface_loss", None)
    return Losses(h=float(getattr(table, "h", 0.0) or 0.0),
                  emissivity=float(getattr(table, "emissivity", 0.0) or 0.0),
                  ambient=float(getattr(table, "temperature", 0.0) or 0.0),
                  faces=tuple(getattr(table, "faces", ("zmax",)) or ()))


def model_of(scene):
    """The scene's material model (``scene.material_model``, else ``scene.material.model``) if it
    has one and it is not constant, else None."""
    model = getattr(scene, "material_model", None)
    if model is None:
        model = getattr(scene.material, "model", None)
    return None if model is None or model.constant else model


def applies(scene) -> bool:
    """Whether the scene needs this module (else the linear path runs, unchanged)."""
    return model_of(scene) is not None or losses_of(scene).active


def check(scene, losses: Losses) -> None:
    """SceneError for what this module does not solve."""
    model = model_of(scene)
    if model is not None and scene.material.k_contrast > 0:
        raise SceneError("material.k_contrast: a second conductivity needs constant properties "
                         "(the FEM reference has no k(T) for it)")
    if model is not None and getattr(model, "has_powder", False):
        raise SceneError("material: the FEM reference has no powder phase (k_powder, cp_powder)")
    if model is not None and abs(float(model.T0) - float(scene.material.T0)) > 1e-9 * float(scene.material.T0):
        raise SceneError(f"material.T0: {scene.material.T0:g} K, but the material model's T0 is {model.T0:g} K")
    if not losses.active:
        return
    area = getattr(getattr(scene, "surface_loss", None), "area", "faces")
    if scene.geometry.shape != "cuboid" or area == "detect":
        raise SceneError(f"surface_loss: flat faces of a cuboid only in the FEM reference "
                         f"(geometry.shape = {scene.geometry.shape!r}, surface_loss.area = {area!r})")
    walls = set(losses.faces) & set(scene.boundary.dirichlet)
    if walls:
        raise SceneError(f"surface_loss.faces: {', '.join(sorted(walls))} held by boundary.dirichlet")


class Material:
    """k, H and their derivatives at absolute temperatures: the scene's material model, or the
    constant k (with material.k_contrast, per point) and cp of ``scene.material`` when it has none
    or it is constant (then H = cp (T - T0) exactly)."""

    def __init__(self, scene, x_qp):
        mat = scene.material
        self.model = model_of(scene)
        self.T0 = float(mat.T0)
        if self.model is None:
            self.rho, self.cp = float(mat.rho), float(mat.cp)
            self.k_const = linear._conductivity(scene, x_qp)
        else:
            self.rho = float(self.model.rho)

    @property
    def constant(self) -> bool:
        return self.model is None

    def _call(self, fn, u):
        T = self.T0 + u
        return np.asarray(fn(T.ravel()), dtype=float).reshape(T.shape)

    def enthalpy(self, u):
        """J/kg relative to T0 at the rise u."""
        return self.cp * u if self.model is None else self._call(self.model.enthalpy, u)

    def capacity(self, u):
        """d enthalpy / dT (apparent cp), J/(kg K)."""
        return np.full(u.shape, self.cp) if self.model is None else self._call(self.model.apparent_cp, u)

    def k(self, u):
        return self.k_const if self.model is None else self._call(self.model.k, u)

    def dk(self, u):
        if self.model is None:
            return np.zeros(u.shape)
        return (self._call(self.model.k, u + KPRIME_DT) - self._call(self.model.k, u - KPRIME_DT)) / (2 * KPRIME_DT)

    def phase(self, u):
        """0 solid, 1 mushy, 2 liquid at the rise u (0 everywhere for a material that does not melt)."""
        m = self.model
        if m is None or getattr(m, "solidus", None) is None:
            return np.zeros(u.shape, dtype=np.int8)
        T = self.T0 + u
        return (T >= m.solidus).astype(np.int8) + (T >= m.liquidus)

    def sensitivity(self) -> float:
        """max |k'| / k and |c_app'| / c_app [1/K] within the phases over the model's range (0 for a
        constant material): a temperature change du changes the Jacobian's coefficients by at most
        about sensitivity * du, relative."""
        m = self.model
        if m is None:
            return 0.0
        melts = getattr(m, "solidus", None) is not None
        lo = float(getattr(m, "T_min", 0.5 * self.T0))
        hi = float(getattr(m, "T_max", max(3000.0, 2.0 * m.liquidus if melts else 0.0)))
        T = np.linspace(lo, hi, 8001)
        if melts:                                           # not across the kinks
            d = np.minimum(np.abs(T - m.solidus), np.abs(T - m.liquidus))
            T = T[d > 4 * KPRIME_DT]
        u, e = T - self.T0, 2 * KPRIME_DT
        worst = 0.0
        for f in (self.k, self.capacity):
            worst = max(worst, float(np.max(np.abs(f(u + KPRIME_DT) - f(u - KPRIME_DT)) / (e * f(u)))))
        return worst


# ---------------------------------------------------------------------------------------------
# Quadrature and the element kernels

def quadrature_rule(order: int, split: int = 0):
    """(X, W) on the reference tetrahedron: skfem's rule of ``order`` (one of POSITIVE_TET_ORDERS,
    the ones with positive weights: 1, 4, 14, 15 and 24 points, exact to degree 1, 2, 4, 5 and 6)
    on each of the 8**split sub-tetrahedra of the regular refinement."""
    if order not in POSITIVE_TET_ORDERS:
        raise ValueError(f"quadrature order must be one of {POSITIVE_TET_ORDERS} (skfem's rules with positive weights)")
    X, W = get_quadrature(RefTet, order)
    if split == 0:
        return X, W
    ref = MeshTet.init_refdom().refined(split)
    v = ref.p[:, ref.t]                                       # (3, 4, nsub)
    A = v[:, 1:] - v[:, :1]                                   # (3, 3, nsub)
    pts = v[:, 0][:, :, None] + np.einsum("ijs,jq->isq", A, X)
    det = np.abs(np.linalg.det(np.moveaxis(A, 2, 0)))        # (nsub,)
    return pts.reshape(3, -1), (det[:, None] * W[None, :]).ravel()


def _symmetric_pairs():
    return ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


class CellTerms:
    """Per-element quadrature-point data and the reference tables that turn coefficients into local
    vectors and matrices with one dense product.

    With hat-g the reference gradients and C = invDF invDF^T (the metric; constant per element on
    an affine mesh) grad a . grad b = hat-g_a^T C hat-g_b, so a local Jacobian is
    Z (nel, 10 nq) @ B (10 nq, nb^2), Z = [rho c_app dx | theta dt k dx C_p (6 entries p) |
    theta dt k' dx (C hat-g u)_a (3)], and a local residual [rho dH dx | flux_a (3)] @ (4 nq, nb)."""

    def __init__(self, basis, rule):
        X, W = rule
        elem, mapping = basis.elem, basis.mesh.mapping()
        self.nb, self.nq = basis.Nbfun, W.size
        self.dofs = basis.element_dofs                          # (nb, nel)
        self.dofs_T = np.ascontiguousarray(self.dofs.T)         # (nel, nb)
        self.N = basis.N
        self.phi = np.array([elem.lbasis(X, i)[0] for i in range(self.nb)])       # (nb, nq)
        self.dphi = np.array([elem.lbasis(X, i)[1] for i in range(self.nb)])      # (nb, 3, nq)
        if isinstance(mapping, MappingAffine):
            inv, det = mapping.invA[..., None], mapping.detA[:, None]
        else:
            inv, det = mapping.invDF(X), mapping.detDF(X)
        self.dx = np.abs(det) * W[None, :]                     # (nel, nq)
        # the metric C = invDF invDF^T: (nel, 3, 3) on an affine mesh, (nel, nq, 3, 3) on a curved one
        C = np.einsum("abeq,cbeq->eqac", inv, inv)
        self.affine = inv.shape[3] == 1
        self.C = np.ascontiguousarray(C[:, 0]) if self.affine else C
        self.C6 = np.ascontiguousarray(np.stack([C[:, :, a, c] for a, c in _symmetric_pairs()], axis=1))
        self.x = np.asarray(mapping.F(X))                      # (3, nel, nq)
        self._tables()

    def _tables(self):
        nb, nq, phi, g = self.nb, self.nq, self.phi, self.dphi
        mass = np.einsum("iq,jq->qij", phi, phi).reshape(nq, nb * nb)
        stiff = []
        for a, c in _symmetric_pairs():
            t = np.einsum("iq,jq->qij", g[:, a], g[:, c])
            stiff.append(t if a == c else t + np.swapaxes(t, 1, 2))
        stiff = np.stack(stiff).reshape(6 * nq, nb * nb)
        kprime = np.einsum("iaq,jq->aqij", g, phi).reshape(3 * nq, nb * nb)
        self.B = np.vstack([mass, stiff, kprime])               # (10 nq, nb^2)
        self.R = np.vstack([phi.T, np.moveaxis(g, 0, 2).reshape(3 * nq, nb)])   # (4 nq, nb)

    def values(self, U):
        """u at the quadrature points (nel, nq) and C hat-g u (nel, 3, nq)."""
        Ue = U[self.dofs_T]                                     # (nel, nb)
        u = Ue @ self.phi
        g = (Ue @ self.dphi.reshape(self.nb, -1)).reshape(-1, 3, self.nq)
        if self.affine:
            Cg = np.matmul(self.C, g)
        else:
            Cg = np.einsum("eqac,ecq->eaq", self.C, g)
        return u, Cg

    def scatter(self, local):
        """Global vector from local vectors (nel, nb)."""
        return np.bincount(self.dofs_T.ravel(), weights=local.ravel(), minlength=self.N)

    def jacobian_local(self, sel, cap_dx, k_dx, dk_dx, Cg):
        """Local Jacobians (nsel, nb^2) of the elements ``sel`` from their coefficients (already
        scaled by rho, theta dt): Z (nsel, 10 nq) @ B."""
        Z = np.empty((sel.size, 10, self.nq))
        Z[:, 0] = cap_dx
        np.multiply(k_dx[:, None, :], self.C6[sel], out=Z[:, 1:7])
        np.multiply(dk_dx[:, None, :], Cg[sel], out=Z[:, 7:])
        return Z.reshape(sel.size, -1) @ self.B


class FaceTerms:
    """The loss faces: the element basis at a positive triangle rule on each facet."""

    def __init__(self, basis, facets, order):
        fb = FacetBasis(basis.mesh, basis.elem, facets=facets, intorder=2 * order + 2)
        self.dofs = fb.element_dofs                             # (nb, nf)
        self.phi = np.array([np.asarray(fb.basis[i][0]) for i in range(fb.Nbfun)])   # (nb, nf, nq)
        self.ds = fb.dx                                         # (nf, nq)
        self.N = basis.N
        self.area = float(self.ds.sum())

    def values(self, U):
        return np.einsum("fi,ifq->fq", U[self.dofs].T, self.phi)


# ---------------------------------------------------------------------------------------------
# Sparse pattern and the linear solver

class Pattern:
    """The CSR pattern of the element couplings, where each local entry lands in its data array,
    and the interior block's selection of that data."""

    def __init__(self, dofs, N, I, face_dofs=None):
        nb = dofs.shape[0]
        rows = np.repeat(dofs.T, nb, axis=1).ravel()
        cols = np.tile(dofs.T, (1, nb)).ravel()
        P = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(N, N))
        P.sum_duplicates()
        P.sort_indices()
        self.indptr, self.indices, self.nnz, self.N = P.indptr, P.indices, P.nnz, N
        self.pos = self.locate(rows, cols).reshape(-1, nb * nb)            # (nel, nb^2)
        self.face_pos = None
        if face_dofs is not None and face_dofs.size:
            nf = face_dofs.shape[0]
            fr = np.repeat(face_dofs.T, nf, axis=1).ravel()
            fc = np.tile(face_dofs.T, (1, nf)).ravel()
            self.face_pos = self.locate(fr, fc).reshape(-1, nf * nf)
        Q = sp.csr_matrix((np.arange(1, self.nnz + 1, dtype=float), P.indices, P.indptr), shape=(N, N))
        QII = Q[I][:, I]
        QII.sort_indices()
        self.sel = QII.data.astype(np.int64) - 1
        self.II = (QII.indptr, QII.indices, I.size)

    def locate(self, rows, cols):
        """Positions in the CSR data of the entries (rows, cols) (every one in the pattern)."""
        n = np.int64(self.N)
        keys = np.repeat(np.arange(self.N, dtype=np.int64), np.diff(self.indptr)) * n + self.indices
        want = rows.astype(np.int64) * n + cols
        pos = np.searchsorted(keys, want)
        if np.any(keys[np.minimum(pos, keys.size - 1)] != want):
            raise RuntimeError("an element coupling is missing from the sparse pattern")
        return pos

    def interior(self, data):
        indptr, indices, n = self.II
        return sp.csr_matrix((data[self.sel], indices, indptr), shape=(n, n))


class JacobianSolver:
    """Solves the interior block of the (non-symmetric) Newton matrix.

    * "petsc": PETSc GMRES(200) + ILU(0) on PETSC_COMM_SELF, one Mat whose values are replaced each
      Newton iteration, zero initial guess, relative tolerance ``rtol``; options set in code.
    * "lu": scipy SuperLU (COLAMD, partial pivoting) per iteration (small problems).
    * "cg" (the name the linear path uses for its scipy iterative method): scipy GMRES + Jacobi."""

    def __init__(self, pattern: Pattern, method: str):
        self.method, self.pattern, self.iterations, self.solves = method, pattern, 0, 0
        if method == "petsc":
            PETSc = linsolve.PETSc
            indptr, indices, n = pattern.II
            # the Mat works on self.values in place (no copy per Newton iteration)
            self.values = np.zeros(indices.size, dtype=PETSc.ScalarType)
            self.mat = PETSc.Mat().createAIJWithArrays(
                (n, n), (indptr.astype(PETSc.IntType), indices.astype(PETSc.IntType), self.values),
                comm=PETSc.COMM_SELF)
            self.ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
            self.ksp.setType(PETSc.KSP.Type.GMRES)
            self.ksp.setGMRESRestart(200)
            self.ksp.getPC().setType(PC_TYPE)
            self.ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            self.ksp.setInitialGuessNonzero(False)
            self.x, self.b = self.mat.createVecs()

    def solve(self, data, rhs, rtol):
        self.solves += 1
        if self.method == "lu":
            return splu(self.pattern.interior(data).tocsc()).solve(rhs)
        if self.method == "cg":
            A = self.pattern.interior(data)
            count = [0]
            x, info = gmres(A, rhs, rtol=rtol, atol=0.0, restart=200, maxiter=50,
                            M=sp.diags(1.0 / A.diagonal()), callback_type="pr_norm",
                            callback=lambda _: count.__setitem__(0, count[0] + 1))
            if info != 0:
                raise RuntimeError(f"GMRES did not converge (info={info})")
            self.iterations += count[0]
            return x
        np.take(data, self.pattern.sel, out=self.values)
        self.mat.assemble()                                 # new values: the PC is set up again
        self.ksp.setOperators(self.mat)
        self.ksp.setTolerances(rtol=rtol, atol=0.0, max_it=10000)
        self.b.setArray(rhs)
        self.ksp.solve(self.b, self.x)
        if self.ksp.getConvergedReason() <= 0:
            raise RuntimeError(f"PETSc GMRES did not converge (reason {self.ksp.getConvergedReason()})")
        self.iterations += self.ksp.getIterationNumber()
        return self.x.getArray().copy()

    def close(self):
        if self.method == "petsc":
            for obj in (self.ksp, self.mat, self.x, self.b):
                obj.destroy()


# ---------------------------------------------------------------------------------------------
# The step equations

@dataclass
class Evaluation:
    """The residual at U and what the Jacobian reuses of it."""
    U: np.ndarray
    R: np.ndarray
    u: np.ndarray                 # rise at the quadrature points (nel, nq)
    Cg: np.ndarray                # C hat-g u (nel, 3, nq)
    k_dx: np.ndarray              # k dx (nel, nq)
    H: np.ndarray                 # enthalpy (nel, nq)
    u_face: np.ndarray | None
    loss_power: float             # int g over the faces, W


class StepEquations:
    """R(U) of one theta step from the old state, and its Jacobian (module docstring)."""

    def __init__(self, cells: CellTerms, faces, material: Material, losses: Losses, pattern: Pattern,
                 theta: float, refresh: float):
        self.cells, self.faces, self.mat, self.losses = cells, faces, material, losses
        self.pattern, self.theta, self.refresh = pattern, theta, refresh
        self.local = None                                   # the element Jacobians (nel, nb^2)
        self.u_built = self.phase_built = self.ths_built = None   # the state they were built at
        self.data = np.zeros(pattern.nnz)
        self.refreshed = self.built = 0                     # element rebuilds / possible rebuilds
        sensitivity = material.sensitivity()
        # a constant material's element matrices never change (theta dt aside): no rebuilds
        self.moved_K = refresh / sensitivity if sensitivity > 0 else np.inf
        if faces is not None and pattern.face_pos is not None:
            self.face_slots, self.face_inverse = np.unique(pattern.face_pos.ravel(), return_inverse=True)
        self.ambient_T = material.T0 + losses.ambient
        self.rho_dx = material.rho * cells.dx

    # --- the losses g(u) and g'(u) on the faces (W/m^2, absolute T) ---
    def _g(self, u):
        los, T = self.losses, self.mat.T0 + u
        return los.h * (u - los.ambient) + los.emissivity * SIGMA * (T ** 4 - self.ambient_T ** 4)

    def _dg(self, u):
        los = self.losses
        return los.h + 4.0 * los.emissivity * SIGMA * (self.mat.T0 + u) ** 3

    def evaluate(self, U) -> Evaluation:
        """The state terms at U without any step (the old state of the next step)."""
        u, Cg = self.cells.values(U)
        k_dx = self.mat.k(u) * self.cells.dx
        H = self.mat.enthalpy(u)
        u_face = self.faces.values(U) if self.faces is not None else None
        power = float((self._g(u_face) * self.faces.ds).sum()) if u_face is not None else 0.0
        return Evaluation(U=U, R=np.zeros(0), u=u, Cg=Cg, k_dx=k_dx, H=H, u_face=u_face,
                          loss_power=power)

    def begin(self, old: Evaluation, hs: float, f: np.ndarray):
        """Fix the step: its length, load and the old state's explicit part."""
        self.old, self.hs, self.f = old, hs, f
        th = 1.0 - self.theta
        self.flux_old = (th * hs) * old.k_dx[:, None, :] * old.Cg if th else None
        self.face_old = None
        if self.faces is not None and th:
            g = self._g(old.u_face) * self.faces.ds
            self.face_old = (th * hs) * np.einsum("fq,ifq->fi", g, self.faces.phi)

    def residual(self, U, state: Evaluation | None = None) -> Evaluation:
        """R at U; ``state``: U's evaluation if already known (the old state at a step's start)."""
        ev = self.evaluate(U) if state is None else replace(state)
        c, hs = self.cells, self.hs
        buf = np.empty((c.dx.shape[0], 4, c.nq))               # [rho dH dx | flux_a], in place
        np.subtract(ev.H, self.old.H, out=buf[:, 0])
        buf[:, 0] *= self.rho_dx
        flux = buf[:, 1:]
        np.multiply(ev.k_dx[:, None, :], ev.Cg, out=flux)
        flux *= self.theta * hs
        if self.flux_old is not None:
            flux += self.flux_old
        R = c.scatter(buf.reshape(buf.shape[0], -1) @ c.R) - hs * self.f
        if self.faces is not None:
            local = (self.theta * hs) * np.einsum("fq,ifq->fi", self._g(ev.u_face) * self.faces.ds, self.faces.phi)
            if self.face_old is not None:
                local = local + self.face_old
            R += np.bincount(self.faces.dofs.T.ravel(), weights=local.ravel(), minlength=self.cells.N)
        ev.R = R
        return ev

    def scale(self, ev: Evaluation) -> float:
        """||rho int |H| |v||| + ||dt f||: the size of the terms whose round-off bounds R."""
        local = np.abs(self.mat.rho * ev.H * self.cells.dx) @ np.abs(self.cells.phi.T)
        return _norm(self.cells.scatter(local)) + _norm(self.hs * self.f)

    def jacobian(self, ev: Evaluation) -> np.ndarray:
        """CSR data of dR/dU at ev.  An element's matrix is rebuilt when the temperature at one of
        its quadrature points moved by more than ``refresh`` / material sensitivity since it was
        built, or crossed the solidus or the liquidus there, or theta dt changed; the others are
        kept (refresh 0: every element every time, the exact Jacobian)."""
        ths = self.theta * self.hs
        phase = self.mat.phase(ev.u)
        if self.local is None or self.refresh == 0 or not np.isclose(ths, self.ths_built, rtol=1e-9, atol=0):
            sel = np.arange(ev.u.shape[0])
        else:
            moved = np.abs(ev.u - self.u_built).max(axis=1) > self.moved_K
            moved |= (phase != self.phase_built).any(axis=1)
            sel = np.nonzero(moved)[0]
        self.built += ev.u.shape[0]
        if sel.size:
            self._rebuild(ev, sel, ths, phase)
        data = self.data.copy()
        if self.faces is not None and self.pattern.face_pos is not None:
            fl = ths * self._dg(ev.u_face) * self.faces.ds
            local = np.einsum("fq,ifq,jfq->fij", fl, self.faces.phi, self.faces.phi)
            data[self.face_slots] += np.bincount(self.face_inverse, weights=local.ravel(),
                                                 minlength=self.face_slots.size)
        return data

    def _rebuild(self, ev, sel, ths, phase):
        c, m = self.cells, self.mat
        u = ev.u[sel]
        cap_dx = m.rho * m.capacity(u) * c.dx[sel]
        dk_dx = ths * m.dk(u) * c.dx[sel]
        local = c.jacobian_local(sel, cap_dx, ths * ev.k_dx[sel], dk_dx, ev.Cg)
        if sel.size == ev.u.shape[0]:
            self.local = local
            self.data = np.bincount(self.pattern.pos.ravel(), weights=local.ravel(), minlength=self.pattern.nnz)
            self.u_built, self.phase_built, self.ths_built = ev.u.copy(), phase, ths
        else:
            np.add.at(self.data, self.pattern.pos[sel].ravel(), (local - self.local[sel]).ravel())
            self.local[sel] = local
            self.u_built[sel], self.phase_built[sel] = u, phase[sel]
        self.refreshed += sel.size

    def rebuild_all(self):
        """Sum the kept element matrices afresh (no drift from the incremental updates)."""
        if self.local is not None:
            self.data = np.bincount(self.pattern.pos.ravel(), weights=self.local.ravel(), minlength=self.pattern.nnz)


# ---------------------------------------------------------------------------------------------
# Newton

@dataclass
class NewtonStats:
    steps: int = 0
    iterations: int = 0
    max_iterations: int = 0
    halvings: int = 0
    residual_evaluations: int = 0
    time_residual: float = 0.0
    time_jacobian: float = 0.0
    time_linear: float = 0.0
    time_source: float = 0.0
    worst_final: float = 0.0       # largest ||R|| / tolerance reference reached at convergence
    step_seconds: list = field(default_factory=list)   # wall time of each step
    step_cpu_seconds: list = field(default_factory=list)   # and its CPU time (the process's)


def linear_rtol(tol, r):
    """GMRES's relative tolerance at ||R|| = r: 1e-6 far from the Newton tolerance tol, a tenth of
    what is left to it near it (measured on the AM-Bench track: fewer GMRES iterations than always
    solving to tol / 10, and no more Newton iterations)."""
    return max(0.1 * tol / r, 1e-12) if r < 1e3 * tol else 1e-6


def _norm(v):
    return float(np.linalg.norm(v))


def newton(eq: StepEquations, U_old, U_guess, I, lin: JacobianSolver, stats: NewtonStats, where: str):
    """Solve R(U) = 0 for the interior dofs from U_old (and the predictor U_guess); the Dirichlet
    dofs keep their values.  Returns the converged evaluation."""
    t0 = time.perf_counter()
    ev = eq.residual(U_old, eq.old)
    ref = _norm(ev.R[I])
    if U_guess is not None:
        guess = eq.residual(U_guess)
        if _norm(guess.R[I]) < ref:
            ev = guess
    stats.residual_evaluations += 1 + (U_guess is not None)
    stats.time_residual += time.perf_counter() - t0
    tol = max(NEWTON_RTOL * ref, ROUNDOFF * eq.scale(ev))
    history = []
    for it in range(NEWTON_MAX_ITERATIONS + 1):
        r = _norm(ev.R[I])
        history.append(r)
        if r <= tol:
            stats.steps += 1
            stats.iterations += it
            stats.max_iterations = max(stats.max_iterations, it)
            stats.worst_final = max(stats.worst_final, r / ref if ref else 0.0)
            return ev
        if it == NEWTON_MAX_ITERATIONS:
            break
        t0 = time.perf_counter()
        data = eq.jacobian(ev)
        t1 = time.perf_counter()
        delta = lin.solve(data, -ev.R[I], linear_rtol(tol, r))
        t2 = time.perf_counter()
        ev = _line_search(eq, ev, delta, I, r, stats)
        stats.time_jacobian += t1 - t0
        stats.time_linear += t2 - t1
        stats.time_residual += time.perf_counter() - t2
    raise NewtonFailure(f"Newton did not converge at {where} in {NEWTON_MAX_ITERATIONS} iterations: "
                        f"||R|| {history[0]:.3e} -> {history[-1]:.3e}, tolerance {tol:.3e} "
                        f"(relative {NEWTON_RTOL:g}); history {', '.join(f'{h:.2e}' for h in history[-6:])}")


def _line_search(eq, ev, delta, I, r, stats):
    """The full update, or the first of its halvings that lowers ||R|| (the last one tried if
    none does: Newton then stops at its iteration limit with the history)."""
    step = 1.0
    for _ in range(LINE_SEARCH_HALVINGS + 1):
        U = ev.U.copy()
        U[I] += step * delta
        trial = eq.residual(U)
        stats.residual_evaluations += 1
        if _norm(trial.R[I]) < r:
            return trial
        step *= 0.5
        stats.halvings += 1
    return trial


# ---------------------------------------------------------------------------------------------
# The march

@dataclass
class Run:
    T: np.ndarray
    values: list
    steps: int
    deposited_J: float
    boundary_J: float
    lost_J: float
    stored_J: float
    residual_J: float             # sum of the interior residuals left by Newton (the closure's bound)


def march(scene, eq: StepEquations, source, U0, D, I, lin, plan, times, scheme, P, stats,
          extrapolate=True) -> Run:
    """theta steps through ``plan`` from U0 (CN: the first step as two backward-Euler half steps,
    as the linear path), the energy booked per step (module docstring)."""
    mean_load = linear._mean_load(scene, source)
    theta = SCHEMES[scheme]
    U, U_prev, h_last = U0.copy(), None, None
    old = eq.evaluate(U)
    H0 = old.H
    deposited = boundary = lost = residual = 0.0
    values, t_now, steps = [], 0.0, 0
    for (n_steps, h), t_out in zip(plan, times):
        for _ in range(n_steps):
            sub = [(0.5 * h, 1.0), (0.5 * h, 1.0)] if steps == 0 and theta < 1 else [(h, theta)]
            for hs, th in sub:
                eq.theta = th
                t0 = time.perf_counter()
                f = mean_load(t_now, t_now + hs)
                t_step, c_step = t0, time.process_time()
                stats.time_source += time.perf_counter() - t0
                eq.begin(old, hs, f)
                guess = None if U_prev is None or not extrapolate else U + (U - U_prev) * (hs / h_last)
                new = newton(eq, U, guess, I, lin, stats, f"t = {t_now + hs:.6g} s (step {steps + 1})")
                deposited += hs * float(f.sum())
                lost += hs * (th * new.loss_power + (1.0 - th) * old.loss_power)
                boundary -= float(new.R[D].sum())
                residual += float(new.R[I].sum())
                U_prev, U, old, h_last = U, new.U, new, hs
                stats.step_seconds.append(time.perf_counter() - t_step)
                stats.step_cpu_seconds.append(time.process_time() - c_step)
                t_now += hs
                steps += 1
        eq.rebuild_all()
        t_now = float(t_out)
        if P is not None:
            values.append(P @ U)
    stored = float((eq.mat.rho * (old.H - H0) * eq.cells.dx).sum())
    eq.theta = theta
    return Run(T=U, values=values, steps=steps, deposited_J=deposited, boundary_J=boundary, lost_J=lost,
               stored_J=stored, residual_J=residual)


# ---------------------------------------------------------------------------------------------
# The solve

def _loss_faces(losses: Losses, basis):
    if not losses.active:
        return None
    names = basis.mesh.boundaries or {}
    missing = [f for f in losses.faces if f not in names]
    if missing:
        raise SceneError(f"surface_loss.faces: the mesh has no face named {', '.join(missing)}")
    return np.unique(np.concatenate([names[f] for f in losses.faces]))


def _initial_state(scene, basis, D):
    """U = 0 (T = T0) with the Dirichlet dofs at their faces' temperatures."""
    U = np.zeros(basis.N)
    b = scene.boundary
    U[D] = b.temperature
    if getattr(b, "temperatures", ()):
        for face in b.dirichlet:
            U[basis.get_dofs(face).all()] = b.face_temperature(face)
    return U


def _solver_method(linear_solver, n):
    method = linsolve.choose(linear_solver, n)
    if method == "petsc" and not linsolve.have_petsc():
        raise ValueError('linear solver "petsc" needs petsc4py, which is not installed')
    return method


def energy_audit(scene, source, run: Run, t_end: float) -> dict:
    """The linear path's audit with the surface losses in the balance
    deposited = stored + boundary + lost."""
    out = linear.energy_audit(scene, type("Disc", (), {"source": source})(), run, t_end)
    scale = max(abs(run.deposited_J), abs(run.stored_J), abs(run.boundary_J), abs(run.lost_J))
    out["lost_J"] = run.lost_J
    out["relative_imbalance"] = ((run.deposited_J - run.stored_J - run.boundary_J - run.lost_J) / scale
                                 if scale else 0.0)
    out["newton_residual_J"] = run.residual_J
    out["balance"] = "deposited = stored + boundary + lost (to the Newton tolerance)"
    return out


def solve(scene, *, order: int = 2, level: int = 0, dt: float | None = None, probe_points=None,
          mesh_params=None, fem_mesh=None, linear_solver: str = "auto", depth=None,
          scheme: str = "cn", quadrature=None, jacobian_refresh: float = JACOBIAN_REFRESH,
          extrapolate: bool = True):
    """The nonlinear solve (module docstring); the arguments of :func:`reference_fem.solver.solve`
    plus ``scheme`` ("cn" or "be"), ``quadrature`` ((order, split) of :func:`quadrature_rule`,
    default QUADRATURE[order]), ``jacobian_refresh`` and ``extrapolate`` (the Newton predictor)."""
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}, got {scheme!r}")
    dt_req = linear._requested_dt(scene, order, dt)
    losses = losses_of(scene)
    check(scene, losses)
    t0 = time.perf_counter()
    fm = fem_mesh if fem_mesh is not None else linear.build_mesh(scene, level, mesh_params)
    elem = linear._ELEMENTS[order]()
    basis = Basis(fm.mesh, elem, quadrature=get_quadrature(RefTet, 1))
    t_setup = time.perf_counter() - t0

    t0 = time.perf_counter()
    rule = tuple(quadrature or QUADRATURE[order])
    cells = CellTerms(basis, quadrature_rule(*rule))
    facets = _loss_faces(losses, basis)
    faces = FaceTerms(basis, facets, order) if facets is not None else None
    D, I = linear._dirichlet_dofs(scene, basis)
    pattern = Pattern(cells.dofs, basis.N, I, None if faces is None else faces.dofs)
    eq = StepEquations(cells, faces, Material(scene, cells.x), losses, pattern, SCHEMES[scheme], jacobian_refresh)
    source = linear.SourceOperator(scene, fm.mesh, elem, linear._SOURCE_ORDER[order], depth)
    P = info = None
    if probe_points is not None:
        P, info = probe_matrix(basis, probe_points)
    times, plan = linear._step_plan(scene, dt_req)
    lin = JacobianSolver(pattern, _solver_method(linear_solver, I.size))
    t_assemble = time.perf_counter() - t0

    t0 = time.perf_counter()
    stats = NewtonStats()
    try:
        run = march(scene, eq, source, _initial_state(scene, basis, D), D, I, lin, plan, times, scheme, P, stats,
                    extrapolate)
    finally:
        lin.close()
    t_solve = time.perf_counter() - t0
    timings = {"setup": t_setup, "assemble": t_assemble, "solve": t_solve,
               "total": t_setup + t_assemble + t_solve, "residual": stats.time_residual,
               "jacobian": stats.time_jacobian, "linear": stats.time_linear,
               "source": stats.time_source}
    energy = energy_audit(scene, source, run, float(times[-1]))
    summary = _summary(scene, order, fm, basis, D, cells, faces, eq, lin, plan, run, stats, timings,
                       energy, info, scheme, rule)
    pv = np.array(run.values) if run.values else np.zeros((len(times), 0))
    return linear.FemResult(taus=np.array(scene.output_taus), times=times, probe_values=pv, summary=summary,
                            mesh=fm.mesh, basis=basis, T_final=run.T,
                            probe_points=None if probe_points is None else as_points(probe_points),
                            extra={"fem_mesh": fm})


def _tail_mean(values) -> float:
    """Mean over the last quarter of the steps (0 without steps)."""
    return float(np.mean(values[-max(1, len(values) // 4):])) if values else 0.0


def _summary(scene, order, fm, basis, D, cells, faces, eq, lin, plan, run, stats, timings, energy, info,
             scheme, rule) -> dict:
    mesh = fm.mesh
    return {
        "element_order": order, "level": fm.level, "mesh_size_min": fm.h_min, "mesh_size_max": fm.h_max,
        "mesh_volume_m3": fm.volume, "exact_volume_m3": fm.exact_volume,
        "dofs": int(basis.N), "dirichlet_dofs": int(D.size), "elements": int(mesh.t.shape[1]),
        "nodes": fm.info.get("nodes", int(mesh.p.shape[1])), "curved_geometry": fm.info.get("curved", False),
        "dt": plan[0][1], "dt_tau": scene.tau_of_time(plan[0][1]), "steps": run.steps,
        "linear_solver": lin.method, "linear_iterations": lin.iterations, "linear_solves": lin.solves,
        "time_scheme": ("crank-nicolson (enthalpy form), 2 backward-euler half steps at start"
                        if scheme == "cn" else "backward euler (enthalpy form)"),
        "nonlinear": {"material": "constant" if eq.mat.constant else "material_model",
                      "quadrature": {"skfem_order": rule[0], "split": rule[1], "points": cells.nq},
                      "loss_faces": list(eq.losses.faces) if faces is not None else [],
                      "loss_area_m2": faces.area if faces is not None else 0.0,
                      "newton_iterations": stats.iterations, "newton_max_iterations": stats.max_iterations,
                      "newton_mean_iterations": stats.iterations / max(stats.steps, 1),
                      "line_search_halvings": stats.halvings, "residual_evaluations": stats.residual_evaluations,
                      "jacobian_refresh": eq.refresh,
                      "jacobian_rebuilt_fraction": eq.refreshed / max(eq.built, 1),
                      "worst_final_relative_residual": stats.worst_final,
                      "step_seconds_mean": float(np.mean(stats.step_seconds)) if stats.step_seconds else 0.0,
                      "step_seconds_last_quarter": _tail_mean(stats.step_seconds),
                      "step_cpu_seconds_mean": float(np.mean(stats.step_cpu_seconds)) if stats.step_cpu_seconds else 0.0,
                      "step_cpu_seconds_last_quarter": _tail_mean(stats.step_cpu_seconds)},
        "timings_s": timings, "energy": energy, "probes": info,
    }
