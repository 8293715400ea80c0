"""The march, the second of a run's four steps: from T = 0 through the scene's output times, the
observers called at each (observers.py).

Before committing to the whole run it measures the cost of the first steps and estimates the rest;
a run that would take longer than ``work_limit_s`` on this machine is refused (exit 2) with the
estimate and a hint, unless forced.  Progress: a live line on a terminal, else a line at least every
minute.  A stop (guard, failed step, SIGTERM) reports the step and time at which it happened, and
with ``checkpoints`` (checkpoint.py) writes a checkpoint of the last good state; ``resume`` continues
a run from one.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from .errors import SceneError
from .observers import Output
from .stepping import MAX_STEPS, RunFailure

WORK_LIMIT_S = 24 * 3600.0       # longer estimated runs are refused unless forced
PROBE_S = 1.0                    # the first steps are timed for at least this long (or to the first output)


class Interrupted(RuntimeError):
    def __init__(self, message, step, time_s):
        super().__init__(message)
        self.step, self.time_s, self.cause = step, time_s, "interrupted"


class Progress:
    """Rank 0: a live line on a terminal (every 0.5 s), otherwise a log line at least every minute."""

    def __init__(self, end_time, enabled, tty, interval_s=60.0):
        self.end_time, self.enabled, self.tty = end_time, enabled, tty
        self.interval = 0.5 if tty else interval_s
        self.t0 = self.last = time.perf_counter()
        self.t_begin = 0.0              # simulated time at t0 (a restarted run's resumed time)

    def resumed(self, t):
        self.t0, self.t_begin = time.perf_counter(), t

    def __call__(self, state):
        now = time.perf_counter()
        if not self.enabled or now - self.last < self.interval:
            return
        self.last = now
        frac = state.t / self.end_time
        done = (state.t - self.t_begin) / (self.end_time - self.t_begin) if self.end_time > self.t_begin else 1.0
        eta = (now - self.t0) * (1 - done) / done if done > 0 else float("nan")
        text = f"step {state.step:7d}  t = {state.t:.4e} s ({100 * frac:5.1f} %)  ETA {_duration(eta)}"
        if self.tty:
            sys.stderr.write(f"\r  {text}   ")
        else:
            sys.stderr.write(f"[sphpetsc] {text}\n")
        sys.stderr.flush()

    def done(self):
        if self.enabled and self.tty:
            sys.stderr.write("\r" + " " * 72 + "\r")
            sys.stderr.flush()


def _duration(seconds) -> str:
    if not np.isfinite(seconds):
        return "?"
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.1f} {unit}"
    return f"{seconds:.1f} s"


@dataclass
class MarchResult:
    failure: Exception | None
    solve_s: float          # stepping (the observers' time excluded)
    observe_s: float        # the observers: gathers, errors, files written at the output times
    estimate: dict


def estimate_work(sim, t_first, *, force, limit_s, say) -> dict:
    """Step towards the first output time for at least PROBE_S, then extrapolate the wall time to
    the end of the run from the simulated time per wall second (fixed or adaptive steps alike).  A
    restarted run measures from where it resumed and estimates what is left."""
    stepper, scene = sim.stepper, sim.scene
    t0, steps = time.perf_counter(), 2
    t_begin, step_begin = stepper.state.t, stepper.state.step
    reached = False
    while not reached and not stepper.interrupted and time.perf_counter() - t0 < PROBE_S:
        reached = stepper.advance_to(t_first, max_steps=steps)
        steps *= 2
    spent, st = time.perf_counter() - t0, stepper.state
    done_t, done_steps = st.t - t_begin, st.step - step_begin
    if done_t <= 0 or done_steps == 0:
        return {"measured_steps": 0}
    left = scene.end_time - t_begin
    total_s = spent * left / done_t
    total_steps = step_begin + done_steps * left / done_t
    est = {"measured_steps": done_steps, "per_step_s": spent / done_steps, "total_steps": total_steps,
           "total_s": total_s}
    countable = total_steps <= MAX_STEPS
    if not countable or (total_s > limit_s and not force):
        why = (f"this run would take about {_duration(total_s)} on this machine ({total_steps:.3g} steps "
               f"of {sim.dt:.3g} s at {1e3 * spent / done_steps:.3g} ms each, measured over the first "
               f"{done_steps})")
        if not countable:
            why += f", more steps than PETSc TS can count ({MAX_STEPS}) even with --force"
        raise SceneError(f"run.end_tau: {why}; {_hint(sim)}" + ("; or give --force to run it anyway"
                                                                if countable else ""))
    if total_s > 300:
        say(f"[sphpetsc] estimated run time {_duration(total_s)} ({total_steps:.3g} steps)")
    return est


def _hint(sim) -> str:
    scene, st = sim.scene, sim.stepper.state
    hints = ['try run.dt = "auto"', "an implicit -ts_type (beuler, bdf) with a larger -ts_time_step",
             "a shorter run.end_tau"]
    if scene.has_laser:
        share = st.source_power / (scene.laser.eta * scene.laser.power)
        if share < 0.1:
            hints.append(f"check the beam: only {100 * share:.2g} % of its power reaches the body "
                         f"(laser.w0 = {scene.laser.w0:g} m also sets the time unit w0^2/4D = "
                         f"{scene.time_of_tau(1.0):.3g} s)")
    return ", ".join(hints)


def march(sim, observers, *, say, interrupted, force=False, limit_s=WORK_LIMIT_S, progress=None,
          checkpoints=None, resume=None) -> MarchResult:
    """Step through the output times; every rank's observers see its rows at each.  A guard or failed step ends
    the march with the failure (the last good state is kept by the stepper); so does SIGTERM
    (``interrupted``, agreed over the ranks), after the step under way, with the current state as the
    last good one.  ``checkpoints`` (checkpoint.Checkpoints): written every so often by the stepper's
    after-step hook and, on any stop, of the last good state.  ``resume`` (checkpoint.Restart):
    continue from its state, at the output time it had not reached."""
    scene, stepper = sim.scene, sim.stepper
    T = sim.heat_capacity.duplicate()
    first = 0
    if resume is None:
        T.set(0.0)
        stepper.start(T)
    else:
        first = resume.apply(sim, T)
        if progress is not None:
            progress.resumed(stepper.state.t)
    where = {"next_output": first}          # what a checkpoint written now must say
    if checkpoints is not None:
        checkpoints.attach(stepper, lambda: where["next_output"])
    t_start, estimate, failure, observe_s = time.perf_counter(), {}, None, 0.0
    try:
        taus = scene.output_taus
        if first < len(taus):
            estimate = estimate_work(sim, scene.time_of_tau(taus[first]), force=force, limit_s=limit_s, say=say)
        for k in range(first, len(taus)):
            tau = taus[k]
            where["next_output"] = k
            if not stepper.interrupted:
                stepper.advance_to(scene.time_of_tau(tau))
            if stepper.interrupted or sim.comm.allreduce(int(bool(interrupted()))) > 0:
                st = stepper.state
                raise Interrupted(f"interrupted (SIGTERM) at step {st.step}, t = {st.t:.6g} s "
                                  f"(tau {scene.tau_of_time(st.t):.4g})", st.step, st.t)
            t_obs = time.perf_counter()
            _observe(sim, observers, k, tau, T, say, progress)
            observe_s += sim.comm.allreduce(time.perf_counter() - t_obs, op=MPI.MAX)
            where["next_output"] = k + 1
    except RunFailure as exc:
        failure = exc
        if checkpoints is not None:
            checkpoints.write("failure", *stepper.last_good_snapshot())
    except Interrupted as exc:
        failure = exc
        stepper.mark_good()           # a stop between steps: the current state is good
        if checkpoints is not None:
            checkpoints.write("interrupted", *stepper.last_good_snapshot())
    finally:
        if checkpoints is not None:
            checkpoints.detach(stepper)
    return MarchResult(failure=failure, solve_s=time.perf_counter() - t_start - observe_s,
                       observe_s=observe_s, estimate=estimate)


def _observe(sim, observers, k, tau, T, say, progress):
    """Every rank: the observers see this rank's rows (they reduce over the ranks themselves)."""
    stored = sim.stored_energy(T)
    T_local = sim.stepper.temperature(T).getArray(readonly=True).copy()
    out = Output(index=k, tau=tau, t=sim.scene.time_of_tau(tau), T=T_local, stored_J=stored, comm=sim.comm,
                 source_W=sim.stepper.S.getArray(readonly=True).copy())
    parts = [f"tau {tau:6.3f}", f"step {sim.stepper.state.step:7d}"]
    parts += [p for p in (obs.on_output(out) for obs in observers) if p]
    if progress is not None:
        progress.done()
    say("  " + "  ".join(parts))


