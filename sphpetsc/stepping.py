"""PETSc TS for  M dT/dt = L T + S(t): set-up, the explicit stability bound, guards.

Two forms, chosen by the TS type (see notes/petsc-skfem-api.md 1.2):
* explicit types (euler, rk, ssp): the RHS form dT/dt = A T + q with A = M^-1 L assembled
  once (rows scaled), so a step is one MatMult and one AXPY;
* implicit types (beuler, cn, theta, bdf, arkimex, ...): the IFunction form
  F = M udot - L u - S with Jacobian shift*M - L, which is symmetric positive definite, so CG +
  Jacobi is the default solver (any -ksp_type/-pc_type overrides).
The source S is cached per step by a pre-step hook (its average over the step being taken), so
every stage of every scheme sees the same step-averaged source and the deposited energy is
exact whatever the scheme.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from petsc4py import PETSc

EXPLICIT_TYPES = ("euler", "rk", "ssp")


class RunFailure(RuntimeError):
    """The run was stopped by a guard; carries where and why."""

    def __init__(self, message, step, time_s, cause):
        super().__init__(message)
        self.step, self.time_s, self.cause = step, time_s, cause


def known_ts_types() -> set:
    return {v for k, v in vars(PETSc.TS.Type).items() if k.isupper() and isinstance(v, str)}


def is_explicit(ts_type: str) -> bool:
    return ts_type in EXPLICIT_TYPES


FIRST_ORDER_TYPES = ("euler", "beuler")
AUTO_STEP_TAU = {1: 0.01, 2: 0.05}     # accuracy cap of run.dt = "auto", in units of tau


def auto_time_step(ts_type: str, dt_stable: float, tau_unit: float, spot_step: float | None = None) -> float:
    """run.dt = "auto": the largest step that is both stable and accurate.

    * stable: 0.9 dt_stable for an explicit scheme (implicit ones have no limit);
    * accurate: a share of the heating time scale tau_unit = w0^2 / (4 D): 1 % for first-order
      schemes, 5 % for the others.  Measured on static-cuboid at tau = 1 (its defaults): the
      beam-centre temperature's time-step error is +0.23 % (euler) and -0.23 % (beuler) at 0.01 and
      +0.01 % (cn) at 0.05 (against cn at 0.002), where 0.9 dt_stable (0.67 tau, cut to 0.2 tau by
      the outputs) gave +5.0 % (euler) and 10 dt_stable -4.4 % (beuler);
    * a moving spot advances at most ``spot_step`` (w0 / 10) per step."""
    order = 1 if ts_type in FIRST_ORDER_TYPES else 2
    dt = AUTO_STEP_TAU[order] * tau_unit
    if is_explicit(ts_type):
        dt = min(dt, 0.9 * dt_stable)
    if spot_step is not None:
        dt = min(dt, spot_step)
    return dt


# ---------------------------------------------------------------------------------------------
# Stability bound.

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


def stability_bound(mat: PETSc.Mat, heat_capacity: PETSc.Vec, *, scaled: bool, iterations: int = 40,
                    seed: int = 12345, gershgorin: float | None = None) -> StabilityBound:
    """|lambda_max| of M^-1 L by Lanczos on the symmetric B = M^-1/2 L M^-1/2.

    ``mat`` is A = M^-1 L when ``scaled`` (B x = M^1/2 A M^-1/2 x) or L itself.  The returned
    dt_stable uses the Ritz value plus its residual bound, so it does not over-promise."""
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
    gersh = comm.allreduce(gershgorin, op=_mpi_max())

    n = mat.getSize()[0]
    rng = np.random.default_rng(seed)
    start, end = mat.getOwnershipRange()
    v = y.duplicate()
    v.setArray(rng.standard_normal(n)[start:end])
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


def _mpi_max():
    from mpi4py import MPI
    return MPI.MAX


# ---------------------------------------------------------------------------------------------
# The time loop.

@dataclass
class StepState:
    """Energy bookkeeping and progress, updated after every step."""
    step: int = 0
    t: float = 0.0
    deposited_J: float = 0.0
    boundary_J: float = 0.0      # energy that left through the walls (positive = outflow)
    boundary_power_prev: float = 0.0
    source_power: float = 0.0     # W, of the step being taken
    wall_clock: float = field(default_factory=time.perf_counter)


class Stepper:
    """Owns the TS and the per-step hooks; knows nothing of the physics that built L and S."""

    def __init__(self, *, comm, mat, heat_capacity, source, wall_diag, wall_temperature,
                 ts_type, dt, explicit_scaled, temperature_bound, progress=None,
                 boundary_rule="trapezoid", should_stop=None):
        self.comm = comm
        self.mat = mat                        # A = M^-1 L (explicit) or L (implicit)
        self.M = heat_capacity                # Vec, J/K
        self.source = source                  # .fill(t0, t1, out) -> local W, .moving; or None
        self.wall_diag = wall_diag            # Vec or None: boundary power = wall_diag . (T - T_w)
        self.wall_temperature = wall_temperature
        self.ts_type = ts_type
        self.dt = dt
        self.explicit = explicit_scaled
        self.temperature_bound = temperature_bound   # callable(state) -> K
        self.progress = progress
        self.boundary_rule = boundary_rule
        self.should_stop = should_stop         # callable: stop after this step (e.g. SIGTERM)
        self.state = StepState()
        self.failure = None
        self._build()

    # -- set-up --------------------------------------------------------------------------
    def _build(self):
        mat = self.mat
        self.S = mat.createVecLeft()          # step-averaged source, W
        self.q = self.S.duplicate()           # S / M, K/s (explicit form)
        self.Minv = self.M.copy()
        self.Minv.reciprocal()
        self._static_source = False
        ts = PETSc.TS().create(comm=self.comm)
        ts.setProblemType(PETSc.TS.ProblemType.LINEAR)
        ts.setType(self.ts_type)
        if self.explicit:
            self.F = mat.createVecLeft()

            def rhs(ts_, t, u, f):
                mat.mult(u, f)
                f.axpy(1.0, self.q)
            ts.setRHSFunction(rhs, self.F)
        else:
            self.F = mat.createVecLeft()
            self.J = mat.duplicate(copy=True)
            self.work = self.M.duplicate()

            def ifunction(ts_, t, u, udot, f):
                mat.mult(u, f)
                f.scale(-1.0)
                self.work.pointwiseMult(self.M, udot)
                f.axpy(1.0, self.work)
                f.axpy(-1.0, self.S)

            def ijacobian(ts_, t, u, udot, shift, J, P):
                mat.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
                P.scale(-1.0)
                d = self.M.copy()
                d.scale(shift)
                P.setDiagonal(d, addv=PETSc.InsertMode.ADD_VALUES)
            ts.setIFunction(ifunction, self.F)
            ts.setIJacobian(ijacobian, self.J, self.J)
            ksp = ts.getKSP()
            ksp.setType("cg")
            ksp.getPC().setType("jacobi")
            ksp.setTolerances(rtol=1e-10, atol=1e-30)
        ts.setTime(0.0)
        ts.setTimeStep(self.dt)
        ts.setExactFinalTime(PETSc.TS.ExactFinalTime.MATCHSTEP)
        ts.setMaxSteps(10 ** 9)
        ts.setPreStep(self._prestep)
        ts.setPostStep(self._poststep)
        ts.setFromOptions()
        ts.setErrorIfStepFails(False)
        self.ts = ts
        if self.source is not None and not self.source.moving:
            self._set_source(0.0, self.dt)
            self._static_source = True

    def _set_source(self, t0, t1):
        if self.source is None:
            self.S.set(0.0)
            power = 0.0
        else:
            with self.S as array:                       # straight into the Vec, no copy
                local = self.source.fill(t0, t1, array)
            power = self.comm.allreduce(local)
        self.q.pointwiseMult(self.S, self.Minv)
        self.state.source_power = power

    def _boundary_power(self, u) -> float:
        if self.wall_diag is None:
            return 0.0
        # wall_diag (<= 0) . (T - T_wall): the power flowing into the body from the walls.
        p = self.wall_diag.dot(u)
        if self.wall_temperature:
            p -= self.wall_temperature * self.wall_diag.sum()
        return -p

    # -- hooks ---------------------------------------------------------------------------
    def _prestep(self, ts):
        if self.source is not None and not self._static_source:
            t = ts.getTime()
            self._set_source(t, t + ts.getTimeStep())

    def _poststep(self, ts):
        st = self.state
        t_new = ts.getTime()
        dt = t_new - st.t
        u = ts.getSolution()
        st.deposited_J += st.source_power * dt
        if self.wall_diag is not None:
            p_new = self._boundary_power(u)
            if self.boundary_rule == "left":
                st.boundary_J += dt * st.boundary_power_prev
            elif self.boundary_rule == "right":
                st.boundary_J += dt * p_new
            else:
                st.boundary_J += 0.5 * dt * (st.boundary_power_prev + p_new)
            st.boundary_power_prev = p_new
        st.step += 1
        st.t = t_new
        tmax = u.norm(PETSc.NormType.INFINITY)
        bound = self.temperature_bound(st)
        cause = None
        if not math.isfinite(tmax):
            cause = "non-finite temperature"
        elif tmax > bound:
            cause = (f"temperature {tmax:.4g} K exceeds the bound {bound:.4g} K that the energy "
                     "put in allows")
        if cause:
            self.failure = RunFailure(f"step {st.step}, t = {t_new:.6g} s: {cause}", st.step, t_new, cause)
            ts.setConvergedReason(PETSc.TS.ConvergedReason.DIVERGED_STEP_REJECTED)
            return
        if self.progress is not None:
            self.progress(st)
        if self.should_stop is not None and self.should_stop():
            ts.setConvergedReason(PETSc.TS.ConvergedReason.CONVERGED_USER)

    # -- running -------------------------------------------------------------------------
    def start(self, u: PETSc.Vec):
        self.u = u
        self.state.boundary_power_prev = self._boundary_power(u)
        self.last_good = u.copy()

    def advance_to(self, t_out: float):
        """Step until t_out (MATCHSTEP shortens the last step); raises RunFailure on a guard."""
        ts = self.ts
        if t_out - self.state.t <= 1e-12 * max(t_out, 1e-300):
            return
        self.last_good = self.u.copy()
        ts.setTimeStep(self.dt)     # adaptive schemes restart each segment from the scene's dt
        ts.setMaxTime(t_out)
        ts.solve(self.u)
        reason = ts.getConvergedReason()
        if self.failure is not None:
            raise self.failure
        if reason < 0:
            raise RunFailure(f"step {self.state.step + 1}, t = {ts.getTime():.6g} s: the time step "
                             f"failed ({_reason_name(reason)}); try a smaller -ts_time_step or another "
                             "-ts_type", self.state.step + 1, ts.getTime(), _reason_name(reason))
        # Snap the clock to the output time so round-off does not leave a sliver step behind.
        ts.setTime(t_out)
        self.state.t = t_out


def _reason_name(reason: int) -> str:
    for k, v in vars(PETSc.TS.ConvergedReason).items():
        if k.isupper() and v == reason:
            return k
    return str(reason)
