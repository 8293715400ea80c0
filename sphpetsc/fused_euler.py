"""The explicit Euler step inside the product's own pass: a PETSc TS of type python.

PETSc's TSEULER step is TSComputeRHSFunction (here the compiled product, the source added in its
pass), then VecAYPX into a work vector and VecCopy back into the state; the stepper adds a VecCopy
of the state the step starts from (the last good state) and a norm (the guard).  Those are four
passes over the state besides the product's own, and on 2 ranks they shortened the step's speed-up
(the product's 1.83, the step's 1.78 in benchmarks/results/step_bound.md of 2026-12-24).  Here the
product writes u + dt (A u + q) into a second buffer and returns max |u_new| and the audit's wall
power on the way (matmult.CompiledProduct.euler_step); the state Vec then takes that buffer
(VecPlaceArray) and the last good state the one the step read.  What remains besides the product is
the copy TSStep itself makes of every step's start (ts->vec_sol0, for a roll-back; out of
petsc4py's reach), one pass that scales with the rows.

The step is TSStep_Euler's (PETSc's src/ts/impls/explicit/euler/euler.c) but for the vector work:
the same TSAdaptCheckStage, the same TSAdaptChoose for the next step (MATCHSTEP's shortening of the
last step of a segment), called through ctypes in the libpetsc petsc4py loaded (petsc4py binds no
TSAdapt), then the clock.  It rounds as TSEULER does on this build (tests/test_fused_euler.py
compares the two bitwise).

stepping.Stepper uses it when the scheme is euler, the product is the compiled one, the state is T
(constant properties) and no state term acts (``Stepper(fuse_euler=False)`` keeps TSEULER: the
benchmarks' A/B).  summary.json's ``step`` says which step ran.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc


class Unavailable(RuntimeError):
    """The fused step cannot be used here (the message says why)."""


_PETSC = None


def libpetsc() -> ctypes.CDLL:
    """The libpetsc that petsc4py loaded (from this process's memory map), for the TSAdapt calls."""
    global _PETSC
    if _PETSC is None:
        try:
            paths = {line.split()[-1] for line in Path("/proc/self/maps").read_text().splitlines()
                     if "/libpetsc.so" in line}
        except OSError as exc:
            raise Unavailable(f"cannot find the loaded libpetsc: {exc}") from None
        if len(paths) != 1:
            raise Unavailable(f"cannot tell which libpetsc petsc4py loaded ({sorted(paths) or 'none found'})")
        lib = ctypes.CDLL(paths.pop())
        P, R = ctypes.c_void_p, ctypes.c_double
        lib.TSGetAdapt.argtypes = [P, ctypes.POINTER(P)]
        lib.TSAdaptCheckStage.argtypes = [P, P, R, P, ctypes.POINTER(ctypes.c_int)]
        lib.TSAdaptChoose.argtypes = [P, P, R, P, ctypes.POINTER(R), ctypes.POINTER(ctypes.c_int)]
        for fn in (lib.TSGetAdapt, lib.TSAdaptCheckStage, lib.TSAdaptChoose):
            fn.restype = ctypes.c_int
        _PETSC = lib
    return _PETSC


def _check(code: int, call: str):
    if code:
        raise RuntimeError(f"PETSc's {call} failed with error {code}")


class FusedEuler:
    """The TSPYTHON context: ``step`` is explicit Euler with the product's fused pass.

    ``stepper`` (stepping.Stepper) gives the product, the source q (``_source_on``), the last
    good state's Vec and the wall rows of the energy audit; after each step ``max_abs`` and
    ``finite`` describe the new state of this rank's rows (the guard reads them instead of a norm)
    and ``wall_sum`` is their w . T (the audit reads it instead of its own pass)."""

    def __init__(self, stepper):
        self.stepper = stepper
        self.lib = libpetsc()
        n = stepper.S.getLocalSize()
        self._buffers = (np.empty(n), np.empty(n))
        self._placed = None                 # (state Vec, last good Vec) holding the buffers
        self._current = 0                   # the buffer the state holds
        # the energy audit's wall power w . T at the new state, summed in the same pass
        wall = stepper._wall_row
        self.wall = None if wall is None else stepper.product.wall_rows(wall.indices, wall.data)
        self.max_abs, self.finite, self.wall_sum = 0.0, True, 0.0

    # -- the buffers ---------------------------------------------------------------------
    def bind(self, u: PETSc.Vec, good: PETSc.Vec):
        """The state u and the last good state take the two buffers (their values copied in); Vecs
        bound before get their values back in their own arrays."""
        self.release()
        a, b = self._buffers
        a[:] = u.getArray(readonly=True)
        b[:] = good.getArray(readonly=True)
        u.placeArray(a)
        good.placeArray(b)
        self._placed, self._current = (u, good), 0

    def release(self):
        """The bound Vecs take back their own arrays, with the values they hold now."""
        if self._placed is None:
            return
        for v in self._placed:
            values = v.getArray(readonly=True).copy()
            v.resetArray()
            v.setArray(values)
        self._placed = None

    # -- the TSPYTHON methods --------------------------------------------------------------
    def step(self, ts):
        st = self.stepper
        u, good = ts.getSolution(), st.last_good
        if self._placed is None or self._placed[0].handle != u.handle or self._placed[1].handle != good.handle:
            self.bind(u, good)
        lib, ts_h = self.lib, ctypes.c_void_p(ts.handle)
        adapt = ctypes.c_void_p()
        _check(lib.TSGetAdapt(ts_h, ctypes.byref(adapt)), "TSGetAdapt")
        t, h = ts.getTime(), ts.getTimeStep()
        # the new state goes into the last good state's buffer (u stays the state until accepted)
        self.max_abs, self.finite, self.wall_sum = st.product.euler_step(
            u, good, h, plus=st.q if st._source_on else None, wall=self.wall)
        ok, next_h, accept = ctypes.c_int(1), ctypes.c_double(h), ctypes.c_int(1)
        _check(lib.TSAdaptCheckStage(adapt, ts_h, t, ctypes.c_void_p(u.handle), ctypes.byref(ok)), "TSAdaptCheckStage")
        if ok.value:
            _check(lib.TSAdaptChoose(adapt, ts_h, h, None, ctypes.byref(next_h), ctypes.byref(accept)), "TSAdaptChoose")
        if not (ok.value and accept.value):        # not taken: the last good state is still u
            u.copy(good)
            ts.setConvergedReason(PETSc.TS.ConvergedReason.DIVERGED_STEP_REJECTED)
            return
        # the state Vec takes the new state's buffer, the last good state the one this step read
        new, old = self._buffers[1 - self._current], self._buffers[self._current]
        u.resetArray()
        good.resetArray()
        u.placeArray(new)
        good.placeArray(old)
        self._current = 1 - self._current
        ts.setTime(t + h)
        ts.setTimeStep(next_h.value)

    def global_max(self, comm) -> float:
        """max |T| over all ranks after the last step (inf when any rank holds a non-finite value)."""
        local = self.max_abs if self.finite else math.inf
        return comm.allreduce(local, op=MPI.MAX) if comm.size > 1 else local
