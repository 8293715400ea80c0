"""PETSc TS for  M dT/dt = L T + terms: the TS-type rules, the step, guards and the energy audit.

Two forms, chosen by the TS type (see notes/petsc-skfem-api.md 1.2):
* explicit types (euler, rk, ssp): the RHS form dT/dt = A T + q with A = M^-1 L assembled
  once (rows scaled), so a step is one MatMult and one AXPY; euler with the compiled product and
  constant properties takes the step in the product's own pass (fused_euler.py: a TS of type
  python, PETSc's TSAdapt choosing the steps as for TSEULER);
* implicit types (beuler, cn, theta, bdf, arkimex, ...): the IFunction form
  F = M udot - L u - S with Jacobian shift*M - L, which is symmetric positive definite, so CG +
  Jacobi is the default solver (any -ksp_type/-pc_type overrides).
The terms come from the effects (terms.py): the source terms' sum S is cached per step by a
pre-step hook (its average over the step being taken), so every stage of every scheme sees the
same step-averaged source and the deposited energy is exact whatever the scheme; state terms are
evaluated at each stage's temperature, with their Jacobian in the implicit form.  The explicit
stability limit of the operator is in stability.py.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from petsc4py import PETSc

from .fused_euler import FusedEuler
from .fused_euler import Unavailable as FusedUnavailable
from .terms import SourceTerm, StateTerm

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
# The energy audit integrates the wall flux and the state terms' power over each step with the
# scheme's own rule where it has one (exact for euler and beuler), else the trapezoid rule.
AUDIT_RULE = {"euler": "left", "beuler": "right"}


def audit_rule(ts_type: str) -> str:
    return AUDIT_RULE.get(ts_type, "trapezoid")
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
# The time loop.

@dataclass
class StepState:
    """Energy bookkeeping and progress, updated after every step."""
    step: int = 0
    t: float = 0.0
    deposited_J: float = 0.0      # by the source terms
    boundary_J: float = 0.0       # energy that left through the walls (positive = outflow)
    terms_J: dict = field(default_factory=dict)   # energy each state term put in (negative = loss)
    source_power: float = 0.0     # W, of the step being taken
    wall_clock: float = field(default_factory=time.perf_counter)
    _previous: dict = field(default_factory=dict, repr=False)   # powers at the step's start


MAX_STEPS = int(np.iinfo(PETSc.IntType).max)    # TS counts its steps in a PetscInt
SLIVER = 1e-9     # a step within this relative length of what remains to t_out takes all of it


class Stepper:
    """Owns the TS and the per-step hooks; knows nothing of the physics that built L and the terms.

    ``terms``: terms.SourceTerm and terms.StateTerm objects (the effects' "term:*" products);
    ``wall_coupling``: a Vec (rows' sums over wall neighbours, W/K) when Dirichlet walls are audited;
    ``wall_source``: a Vec, the constant power [W] that walls held away from zero put into each row
    (part of the right-hand side; its energy is counted as the walls', not as deposited);
    ``state_map``: None for a constant-property material (the state is T, ``mat`` is L or M^-1 L
    and ``heat_capacity`` is m c: today's path, untouched), or a material_state.EnthalpyState: the
    state is the specific enthalpy h, ``mat`` the geometric operator applied to u(h), and
    ``heat_capacity`` the masses m."""

    def __init__(self, *, comm, mat, heat_capacity, terms=(), wall_coupling=None, wall_source=None,
                 ts_type, dt, explicit_scaled, temperature_bound, progress=None,
                 boundary_rule="trapezoid", should_stop=None, state_map=None, matmult=None, fuse_euler=True):
        self.comm = comm
        self.map = state_map
        self.mat = mat                        # A = M^-1 L (explicit) or L (implicit)
        self.matmult = matmult                # matmult.ProductChoice: which product, and why (summary.json)
        self.product = mat if matmult is None else matmult.product   # what the explicit RHS multiplies with
        self.M = heat_capacity                # Vec, J/K
        self.sources = [t for t in terms if isinstance(t, SourceTerm)]
        self.state_terms = [t for t in terms if isinstance(t, StateTerm)]
        self.wall_coupling = wall_coupling
        # the audit's wall power is a dot product over the rows the walls couple to (those within the
        # support of a wall: a few percent of the body), not over every row: a one-row sparse matrix
        # (scipy's compiled product: no temporaries, 0.07 against 0.13 ms for numpy's gather and sum
        # at 1e6, 92k wall rows; and no BLAS threads)
        self._wall_row = None
        if wall_coupling is not None:
            weights = wall_coupling.getArray(readonly=True)
            rows = np.flatnonzero(weights)
            self._wall_row = sp.csr_matrix((weights[rows], rows, np.array([0, rows.size])),
                                           shape=(1, weights.size))
        self.wall_source = wall_source
        self._wall_source_power = wall_source.sum() if wall_source is not None else 0.0
        self.ts_type, self.dt, self.explicit = ts_type, dt, explicit_scaled
        self.temperature_bound = temperature_bound   # callable(state) -> K
        self.progress = progress
        self.boundary_rule = boundary_rule
        self.should_stop = should_stop         # callable: stop after this step (e.g. SIGTERM)
        self.state = StepState()
        self.failure = None
        self.interrupted = False               # should_stop was seen (on any rank) after a step
        self.monitors = []                     # callables (t, T of the owned rows) after every step, all ranks
        self.after_step = None                 # callable(stepper) after the monitors (checkpoints), all ranks
        self.last_good = None                  # the state before the step being taken (a Vec), and
        self._good = None                      # its bookkeeping (``snapshot``)
        self._segment_end = None               # the t_out of an advance_to left unfinished (max_steps, a stop)
        self._counts_offset = {}               # solver counts of the run before a restart
        self.S = mat.createVecLeft()          # step-averaged source, W
        self.q = self.S.duplicate()           # S / M, K/s (explicit form)
        self.Minv = self.M.copy()
        self.Minv.reciprocal()
        self._work = np.zeros(self.S.getLocalSize())
        if state_map is not None:
            self._kirchhoff = self.S.duplicate()     # u(h) of the stage being evaluated
            self._temperature = self.S.duplicate()   # T - T0 of the outputs
            self._slope = self.S.duplicate()         # du/dh of the Jacobian being built
        self._term_rows = None                      # the rows the state terms read (if they say)
        if state_map is not None and self.state_terms and all(hasattr(t, "rows") for t in self.state_terms):
            self._term_rows = np.unique(np.concatenate([np.asarray(t.rows, dtype=np.int64) for t in self.state_terms]))
            self._terms_T = np.full(self._work.size, np.nan)
            self._terms_buffer = np.empty(self._term_rows.size)
        self.fused = None                           # fused_euler.FusedEuler when the step is fused
        self.step_kind = "petsc"                    # summary.json "step": which step ran, and why
        self.ts = self._make_ts(fuse_euler)
        self._static_source = not any(s.moving for s in self.sources)
        self._source_on = True          # S (and q) hold a source; False: both are zero
        self._lit = None                # whether S holds the sources' fill (None: not set yet)
        self._set_source(0.0, self.dt)

    # -- set-up --------------------------------------------------------------------------
    def _make_ts(self, fuse_euler: bool):
        ts = PETSc.TS().create(comm=self.comm)
        ts.setProblemType(PETSc.TS.ProblemType.LINEAR if not self.state_terms and self.map is None
                          else PETSc.TS.ProblemType.NONLINEAR)
        ts.setType(self.ts_type)
        self.F = self.mat.createVecLeft()
        if self.explicit:
            ts.setRHSFunction(self._rhs, self.F)
        else:
            self.J = self.mat.duplicate(copy=True)
            self._mdot = self.M.duplicate()
            ts.setIFunction(self._ifunction, self.F)
            ts.setIJacobian(self._ijacobian, self.J, self.J)
            ksp = ts.getSNES().getKSP()
            # L diag(du/dh) of a temperature-dependent material is not symmetric: GMRES
            ksp.setType("cg" if self.map is None else "gmres")
            ksp.getPC().setType("jacobi")
            ksp.setTolerances(rtol=1e-10, atol=1e-30)
            if self.map is not None:
                # Newton from the previous step's state converges in 2-4 full steps on the melting
                # and k(T) tests; the default backtracking (bt) rejected exact full steps on the
                # k(T) slab with antisymmetric walls and stalled (l2 and cp also converge)
                ts.getSNES().getLineSearch().setType("basic")
        ts.setTime(0.0)
        ts.setTimeStep(self.dt)
        ts.setExactFinalTime(PETSc.TS.ExactFinalTime.MATCHSTEP)
        ts.setMaxSteps(MAX_STEPS)
        ts.setPreStep(self._prestep)
        ts.setPostStep(self._poststep)
        ts.setFromOptions()
        ts.setErrorIfStepFails(False)
        self.step_reason = self._fuse(ts) if fuse_euler else "Stepper(fuse_euler=False)"
        return ts

    def _fuse(self, ts) -> str:
        """Make the TS's euler step the fused one (fused_euler.py) where it applies; says why (not)."""
        if ts.getType() != "euler":
            return f"the scheme is {ts.getType()}, not euler"
        if not hasattr(self.product, "euler_step"):
            return "PETSc's MatMult is the product (run.matmult)"
        if self.map is not None or self.state_terms:
            return "a temperature-dependent material or a state term: TSEULER evaluates them"
        try:
            fused = FusedEuler(self)
        except FusedUnavailable as exc:
            return str(exc)
        ts.setType(PETSc.TS.Type.PYTHON)
        ts.setPythonContext(fused)
        self.fused, self.step_kind = fused, "fused-euler"
        return "explicit Euler in the product's pass (TSPYTHON)"

    # -- the right-hand side ---------------------------------------------------------------
    def _conducted(self, u):
        """What the operator multiplies: the state itself, or u(h) for a material with k(T)."""
        if self.map is None:
            return u
        with self._kirchhoff as out:
            self.map.kirchhoff(u.getArray(readonly=True), out)
        return self._kirchhoff

    def _rise(self, u, terms_only=False) -> np.ndarray:
        """T - T0 of this rank's rows at state u (a view of u for the constant-property path).
        ``terms_only``: only the rows the state terms read are mapped (the surface's: a few percent of
        the body), the others are NaN, so a term reading another row would stop the run."""
        if self.map is None:
            return u.getArray(readonly=True)
        h = u.getArray(readonly=True)
        if terms_only and self._term_rows is not None:
            T = self._terms_T
            T[self._term_rows] = self.map.temperature_rise(h[self._term_rows], out=self._terms_buffer)
            return T
        return self.map.temperature_rise(h)

    def temperature(self, u=None) -> PETSc.Vec:
        """T - T0 at the state u (default the current one) as a Vec: u itself for constant properties."""
        u = self.u if u is None else u
        if self.map is None:
            return u
        with self._temperature as out:
            self.map.temperature_rise(u.getArray(readonly=True), out)
        return self._temperature

    def _state_power(self, t, u):
        """sum of the state terms' power per row [W] at u, in the work array (None without any)."""
        if not self.state_terms:
            return None
        self._work[:] = 0.0
        T = self._rise(u, terms_only=True)
        for term in self.state_terms:
            term.add(t, T, self._work)
        return self._work

    def _rhs(self, ts, t, u, f):                  # explicit: f = M^-1 (L u + S + terms(u))
        if self._source_on and getattr(self.product, "fuses_source", False):   # one pass fewer over f
            self.product.mult(self._conducted(u), f, plus=self.q)
        else:
            self.product.mult(self._conducted(u), f)
            if self._source_on:
                f.axpy(1.0, self.q)
        extra = self._state_power(t, u)
        if extra is not None:
            with f as farr:
                farr += extra * self.Minv.getArray(readonly=True)

    def _ifunction(self, ts, t, u, udot, f):      # implicit: F = M udot - L u - S - terms(u)
        self.mat.mult(self._conducted(u), f)
        f.scale(-1.0)
        self._mdot.pointwiseMult(self.M, udot)
        f.axpy(1.0, self._mdot)
        if self._source_on:
            f.axpy(-1.0, self.S)
        extra = self._state_power(t, u)
        if extra is not None:
            with f as farr:
                farr -= extra

    def _ijacobian(self, ts, t, u, udot, shift, J, P):   # shift M - L - d terms / dT
        self.mat.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        P.scale(-1.0)
        if self.map is not None:                  # d(L u(h))/dh = L diag(du/dh)
            with self._slope as s:
                self.map.kirchhoff_slope(u.getArray(readonly=True), s)
            P.diagonalScale(None, self._slope)
        d = self.M.copy()
        d.scale(shift)
        if self.state_terms:
            jac = np.zeros(self._work.size)
            T = self._rise(u, terms_only=True)
            for term in self.state_terms:
                term.add_jacobian(t, T, jac)
            if self.map is not None:              # the terms act on T(h): chain rule
                rows = self._term_rows if self._term_rows is not None else slice(None)
                jac[rows] *= self.map.temperature_slope(u.getArray(readonly=True)[rows])
            with d as darr:
                darr -= jac
        P.setDiagonal(d, addv=PETSc.InsertMode.ADD_VALUES)

    def _set_source(self, t0, t1):
        """S = the sources' average over [t0, t1] (plus the held walls' constant source).  With every
        source off in the step (a laser-off jump, a dwell, the cool-down) no source work is done: S
        and q are set once (to zero, or to the walls' source) and left."""
        if not any(src.lit(t0, t1) for src in self.sources):
            if self._lit is not False:
                self.S.zeroEntries()
                if self.wall_source is not None:
                    self.S.axpy(1.0, self.wall_source)
                self.q.pointwiseMult(self.S, self.Minv)
                self._lit = False
            self._source_on = self.wall_source is not None
            self.state.source_power = 0.0
            return
        self._lit = self._source_on = True
        with self.S as array:                       # straight into the Vec, no copy
            array[:] = 0.0
            local = 0.0
            for i, src in enumerate(self.sources):
                if i == 0:
                    local += src.fill(t0, t1, array)
                else:
                    extra = np.zeros(array.size)
                    local += src.fill(t0, t1, extra)
                    array += extra
        if self.wall_source is not None:
            self.S.axpy(1.0, self.wall_source)
        self.q.pointwiseMult(self.S, self.Minv)
        self.state.source_power = self.comm.allreduce(local)

    # -- energy audit ----------------------------------------------------------------------
    def _powers(self, t, u, wall_local: float | None = None) -> dict:
        """Powers into the body that the audit integrates over each step: the walls' (as outflow)
        and each state term's, W (all ranks).  ``wall_local``: this rank's wall_coupling . T at u,
        when the step has summed it already (the fused step)."""
        out = {}
        if self.wall_coupling is not None:
            # wall_coupling (<= 0) . T + the walls' source: the power flowing into the body from the walls
            if wall_local is None:
                wall_local = float((self._wall_row @ self._conducted(u).getArray(readonly=True))[0])
            out["boundary"] = -(self.comm.allreduce(wall_local) + self._wall_source_power)
        if self.state_terms:
            T = self._rise(u, terms_only=True)
            for term in self.state_terms:
                out[term.name] = self.comm.allreduce(term.power(t, T))
        return out

    def _integrate(self, dt, new: dict):
        st = self.state
        for name, p_new in new.items():
            p_old = st._previous.get(name, 0.0)
            e = dt * {"left": p_old, "right": p_new}.get(self.boundary_rule, 0.5 * (p_old + p_new))
            if name == "boundary":
                st.boundary_J += e
            else:
                st.terms_J[name] = st.terms_J.get(name, 0.0) + e
        st._previous = new

    # -- hooks ---------------------------------------------------------------------------
    def _prestep(self, ts):
        # the last good state: the one this step starts from (a guard stop or a failed step falls
        # back to it); the fused step leaves it in place of the state it read, without a copy
        if self.fused is None:
            ts.getSolution().copy(self.last_good)
        self._good = self.snapshot()
        if not self._static_source:
            t = ts.getTime()
            self._set_source(t, t + ts.getTimeStep())

    def _poststep(self, ts):
        st = self.state
        t_new = ts.getTime()
        u = ts.getSolution()
        st.deposited_J += st.source_power * (t_new - st.t)
        self._integrate(t_new - st.t, self._powers(t_new, u, None if self.fused is None else self.fused.wall_sum))
        st.step += 1
        st.t = t_new
        cause = self._guard(u)
        if cause:
            self.failure = RunFailure(f"step {st.step}, t = {t_new:.6g} s: {cause}", st.step, t_new, cause)
            ts.setConvergedReason(PETSc.TS.ConvergedReason.DIVERGED_STEP_REJECTED)
            return
        if self.monitors:
            T = self._rise(u)
            for monitor in self.monitors:
                monitor(t_new, T)
        if self.progress is not None:
            self.progress(st)
        if self.after_step is not None:
            self.after_step(self)
        if self.should_stop is not None:
            stop = bool(self.should_stop())
            if self.comm.size > 1:              # a signal reaches the ranks at different steps: agree
                stop = self.comm.allreduce(int(stop)) > 0
            if stop:
                self.interrupted = True
                if ts.getConvergedReason() == PETSc.TS.ConvergedReason.CONVERGED_ITERATING:
                    ts.setConvergedReason(PETSc.TS.ConvergedReason.CONVERGED_USER)   # (not over a reached t_out)

    def _guard(self, u):
        tmax = u.norm(PETSc.NormType.INFINITY) if self.fused is None else self.fused.global_max(self.comm)
        bound = self.temperature_bound(self.state)
        if not math.isfinite(tmax):
            return "non-finite temperature"
        if tmax > bound:
            if self.map is not None:
                return (f"enthalpy {tmax:.4g} J/kg exceeds the bound {bound:.4g} J/kg that the energy put "
                        "in allows")
            return f"temperature {tmax:.4g} K exceeds the bound {bound:.4g} K that the energy put in allows"
        return None

    # -- running -------------------------------------------------------------------------
    def start(self, u: PETSc.Vec):
        self.u = u
        self.state._previous = self._powers(0.0, u)
        self.last_good = u.copy()
        self._good = self.snapshot()

    # -- the state a checkpoint holds (checkpoint.py) ----------------------------------------
    def snapshot(self) -> dict:
        """Everything but the state vector that the next step depends on, as plain data: the clock,
        the step count, the energy bookkeeping, the TS's next time step and the unfinished segment.
        TS history (bdf's previous states, an FSAL stage) is not in it: ``resume`` restarts it."""
        st = self.state
        return {"step": st.step, "t": st.t, "deposited_J": st.deposited_J, "boundary_J": st.boundary_J,
                "terms_J": dict(st.terms_J), "source_power": st.source_power, "previous": dict(st._previous),
                "ts_time_step": self.ts.getTimeStep(), "segment_end": self._segment_end,
                "ts_type": self.ts_type, "dt": self.dt, "counts": self.solver_counts()}

    def last_good_snapshot(self) -> tuple:
        """(Vec, snapshot) of the last good state: the one the last step started from."""
        return self.last_good, self._good

    def mark_good(self):
        """The current state is good (a stop between steps): make it the last good one."""
        self.u.copy(self.last_good)
        self._good = self.snapshot()

    def resume(self, u: PETSc.Vec, snap: dict, same_steps: bool):
        """Continue from a checkpoint: u holds its state, ``snap`` its ``snapshot``.  ``same_steps``
        (same scheme and dt): the TS's next step and the unfinished segment are restored, so the steps
        that follow are those of the uninterrupted run; otherwise the run continues from the scene's
        dt.  The TS history is restarted (TSRestartStep: bdf starts again as at t = 0, rk recomputes
        its first stage), a fresh TS having none."""
        self.start(u)
        st, ts = self.state, self.ts
        st.step, st.t = int(snap["step"]), float(snap["t"])
        st.deposited_J, st.boundary_J = float(snap["deposited_J"]), float(snap["boundary_J"])
        st.terms_J = {k: float(v) for k, v in snap["terms_J"].items()}
        st.source_power = float(snap["source_power"])
        st._previous = {k: float(v) for k, v in snap["previous"].items()}
        self._counts_offset = dict(snap.get("counts", {}))
        ts.setTime(st.t)
        ts.setStepNumber(st.step)
        if same_steps:
            ts.setTimeStep(float(snap["ts_time_step"]))
            self._segment_end = snap["segment_end"]
        ts.restartStep()
        self._good = self.snapshot()

    def solver_counts(self) -> dict:
        """The TS's iteration counts over the whole run (a restarted run adds those before it)."""
        ts, off = self.ts, self._counts_offset
        return {"nonlinear_iterations": off.get("nonlinear_iterations", 0) + ts.getSNESIterations(),
                "linear_iterations": off.get("linear_iterations", 0) + ts.getKSPIterations(),
                "step_rejections": off.get("step_rejections", 0) + ts.getStepRejections()}

    def advance_to(self, t_out: float, max_steps: int | None = None) -> bool:
        """Step until t_out (MATCHSTEP shortens the last step), or for at most ``max_steps`` steps;
        True when t_out was reached.  Raises RunFailure on a guard or a failed step.  A call that
        continues an unfinished one (same t_out, after max_steps or a stop) goes on with the TS as it
        was, so the steps are those of one uninterrupted call."""
        ts = self.ts
        continuing = self._segment_end == t_out
        if t_out - self.state.t <= 1e-12 * max(t_out, 1e-300):
            if continuing:   # a max_steps stop on the step that reached t_out (to round-off): no sliver step
                self.ts.setTime(t_out)
                self.state.t = t_out
                self._segment_end = None
            return True
        if not continuing:
            ts.setTimeStep(self.dt)     # adaptive schemes restart each segment from the scene's dt
            self._segment_end = t_out
        # A step that would end a few ulp short of t_out is stretched to it.  PETSc merges only within
        # 10 machine epsilon at a segment's start, and output times converted through tau are a few ulp
        # off whole steps; without this the next step is a sliver (seen: 5 steps where 4 reach t_out).
        remaining, h = t_out - self.state.t, ts.getTimeStep()
        if h < remaining <= h * (1.0 + SLIVER):
            ts.setTimeStep(remaining)
        ts.setMaxTime(t_out)
        ts.setMaxSteps(MAX_STEPS if max_steps is None else min(MAX_STEPS, ts.getStepNumber() + max_steps))
        ts.solve(self.u)
        reason = ts.getConvergedReason()
        if self.failure is not None:
            raise self.failure
        if reason < 0:
            raise RunFailure(f"step {self.state.step + 1}, t = {ts.getTime():.6g} s: the time step "
                             f"failed ({_reason_name(reason)}); try a smaller -ts_time_step or another "
                             "-ts_type", self.state.step + 1, ts.getTime(), _reason_name(reason))
        if reason != PETSc.TS.ConvergedReason.CONVERGED_TIME:
            return False             # stopped by max_steps or by should_stop: the clock stays true
        # Snap the clock to the output time so round-off does not leave a sliver step behind.
        ts.setTime(t_out)
        self.state.t = t_out
        self._segment_end = None
        return True


def _reason_name(reason: int) -> str:
    for k, v in vars(PETSc.TS.ConvergedReason).items():
        if k.isupper() and v == reason:
            return k
    return str(reason)
