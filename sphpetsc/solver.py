"""One run: scene -> particles -> partition -> effects -> PETSc operator -> TS -> outputs.

Every rank runs this function; MPI appears only through the layout (which rows are whose),
the PETSc objects, and the gathers to rank 0 for output.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from . import diagnostics, output
from .effects import build_problem
from .geometry import build_particles
from .partition import make_layout
from .scene import SceneError
from .stepping import RunFailure, Stepper, auto_time_step, is_explicit, stability_bound


class Interrupted(RuntimeError):
    pass


@dataclass
class RunResult:
    summary: dict
    out_dir: Path | None
    exit_code: int
    snapshots: list = None     # rank 0, with keep_snapshots: [(tau, t, T in id order)]


def _gather_rows(comm, layout, local: np.ndarray, n_total: int, fill=0.0):
    """Gather per-row arrays (owned particles, row order) to rank 0 in particle-id order."""
    parts = comm.gather((layout.owned, local), root=0)
    if comm.rank != 0:
        return None
    shape = (n_total,) + local.shape[1:]
    out = np.full(shape, fill, dtype=local.dtype)
    for ids, vals in parts:
        out[ids] = vals
    return out


class BeamSource:
    """The Stepper's source: ``fill(t0, t1, out)`` writes the power per owned particle [W], averaged
    over the step, into ``out`` (the source Vec's array) and returns this rank's total."""

    def __init__(self, deposition, beam):
        self.moving = beam.moving
        self.fill = lambda t0, t1, out: deposition.fill(beam, t0, t1, out)


def stepper_inputs(problem, M):
    """The Stepper's view of the physics: the source (BeamSource, None without a laser) and the
    wall coupling as a Vec (None without Dirichlet walls)."""
    source = BeamSource(problem.deposition, problem.beam) if problem.scene.has_laser else None
    wall_diag = None
    if problem.wall_diag is not None:
        wall_diag = M.duplicate()
        wall_diag.setArray(problem.wall_diag)
    return source, wall_diag


class Progress:
    """A live line on a terminal (rank 0), nothing otherwise (the per-output log line suffices)."""

    def __init__(self, end_time, enabled):
        self.end_time, self.enabled = end_time, enabled
        self.t0 = time.perf_counter()
        self.last = 0.0

    def __call__(self, state):
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.5:
            return
        self.last = now
        frac = state.t / self.end_time
        eta = (now - self.t0) * (1 - frac) / frac if frac > 0 else float("nan")
        sys.stderr.write(f"\r  step {state.step:7d}  t = {state.t:.4e} s ({100 * frac:5.1f} %)"
                         f"  ETA {eta:6.1f} s   ")
        sys.stderr.flush()

    def done(self):
        if self.enabled:
            sys.stderr.write("\r" + " " * 72 + "\r")
            sys.stderr.flush()


def run(scene, *, ts_type: str, out_dir: Path | None, allow_unstable=False, write_fields=True,
        plots=False, keep_snapshots=False, log=print, comm=MPI.COMM_WORLD) -> RunResult:
    rank, size = comm.rank, comm.size
    say = log if rank == 0 else (lambda *a, **k: None)
    t_start = time.perf_counter()
    interrupted = {"flag": False}

    def on_term(signum, frame):
        interrupted["flag"] = True
    old_handler = signal.signal(signal.SIGTERM, on_term)
    try:
        return _run(scene, ts_type, out_dir, allow_unstable, write_fields, plots, keep_snapshots, say, comm,
                    rank, size, t_start, interrupted)
    finally:
        signal.signal(signal.SIGTERM, old_handler)


def _run(scene, ts_type, out_dir, allow_unstable, write_fields, plots, keep_snapshots, say, comm, rank, size,
         t_start, interrupted):
    explicit = is_explicit(ts_type)
    # --- set-up: particles, partition, pairs, operator --------------------------------------
    particles = build_particles(scene)
    layout = make_layout(particles, size, rank)
    t_particles = time.perf_counter()
    problem = build_problem(scene, particles, layout, comm, scaled_operator=explicit)
    owned = layout.owned
    heat_cap = particles.heat_capacity[owned]
    mat, gersh = problem.operator.mat, problem.operator.gershgorin
    M = mat.createVecLeft()
    M.setArray(heat_cap)
    t_assembled = time.perf_counter()
    bound = stability_bound(mat, M, scaled=explicit, gershgorin=gersh)
    t_bound = time.perf_counter()

    # --- time step ---------------------------------------------------------------------------
    dt = scene.run.dt
    if dt == "auto":
        moving = scene.has_laser and scene.velocity > 0
        dt = auto_time_step(ts_type, bound.dt_stable, scene.time_of_tau(1.0),
                            0.1 * scene.laser.w0 / scene.velocity if moving else None)
    opts = PETSc.Options()
    if opts.hasName("ts_time_step"):
        dt = opts.getReal("ts_time_step")
    if explicit and dt > bound.dt_stable and not allow_unstable:
        raise SceneError(f"run.dt: {dt:.4g} s exceeds the explicit stability limit dt_stable = "
                         f"{bound.dt_stable:.4g} s of this operator; use a smaller dt, run.dt = \"auto\", "
                         "an implicit -ts_type (beuler, bdf, cn), or --allow-unstable")

    # --- source and guards -------------------------------------------------------------------
    source, wall_diag = stepper_inputs(problem, M)
    min_cap = comm.allreduce(float(heat_cap.min()) if heat_cap.size else math.inf, op=MPI.MIN)
    t_wall = scene.boundary.temperature if scene.boundary.dirichlet else 0.0

    def temperature_bound(state):
        energy_in = state.deposited_J + max(0.0, -state.boundary_J)
        return abs(t_wall) + 2.0 * energy_in / min_cap + 1e-12

    rule = {"euler": "left", "beuler": "right"}.get(ts_type, "trapezoid")
    progress = Progress(scene.end_time, enabled=rank == 0 and sys.stderr.isatty())
    stepper = Stepper(comm=comm, mat=mat, heat_capacity=M, source=source, wall_diag=wall_diag,
                      wall_temperature=t_wall, ts_type=ts_type, dt=dt, explicit_scaled=explicit,
                      temperature_bound=temperature_bound, progress=progress, boundary_rule=rule,
                      should_stop=lambda: interrupted["flag"])
    actual_ts_type = stepper.ts.getType()

    # --- rank-0 views for output -------------------------------------------------------------
    n_solid = particles.n_solid
    depth_all = _gather_rows(comm, layout, problem.depth if problem.depth is not None
                             else np.full(layout.n_local, np.nan), n_solid, fill=np.nan)
    use_analytic = diagnostics.analytic_applies(scene)
    probes = None
    if rank == 0:
        x_solid = particles.x[:n_solid]
        if scene.has_laser:
            probes = diagnostics.Probes(scene, particles.cell[:n_solid], depth_all, particles.dx)
            surf = diagnostics.surface_mask(depth_all, particles.dx)

    T = M.duplicate()
    T.set(0.0)
    stepper.start(T)
    history, errors, probe_rows, pvd, snapshots = [], {}, [], [], []
    warnings = []
    if scene.sph.laplacian == "fourth_order":
        warnings.append("sph.laplacian = 'fourth_order' has negative off-diagonal weights: no discrete "
                        "maximum principle is promised (small undershoots near steep fronts are possible)")
    for w in warnings:
        say(f"[sphpetsc] warning: {w}")
    t_floor = min(0.0, t_wall)             # the initial minimum (T = 0, walls at T_wall)
    undershoot = None
    out_dir = Path(out_dir) if out_dir is not None else None
    failure = None
    t_solve0 = time.perf_counter()
    total_pairs = comm.allreduce(problem.pairs)
    say(f"[sphpetsc] {scene.name}: {n_solid} particles + {particles.n - n_solid} wall, {size} rank(s), "
        f"{total_pairs} pairs, ts {actual_ts_type}, dt {dt:.3g} s "
        f"(stable < {bound.dt_stable:.3g} s), to tau {scene.run.end_tau:g}")
    try:
        for k, tau in enumerate(scene.output_taus):
            t_out = scene.time_of_tau(tau)
            stepper.advance_to(t_out)
            if interrupted["flag"]:
                raise Interrupted(f"interrupted (SIGTERM) at step {stepper.state.step}, "
                                  f"t = {stepper.state.t:.6g} s")
            T_all = _gather_rows(comm, layout, T.getArray(readonly=True).copy(), n_solid)
            stored_now = comm.allreduce(float(np.dot(heat_cap, T.getArray(readonly=True))))
            if rank == 0:
                line = f"  tau {tau:6.3f}  step {stepper.state.step:7d}  Tmax {T_all.max():.5g} K"
                tmin = float(T_all.min())
                if tmin < t_floor - 1e-9 * max(abs(T_all.max()), 1e-300) and undershoot is None:
                    undershoot = {"tau": tau, "min_T": tmin, "max_T": float(T_all.max())}
                    msg = (f"discrete maximum principle violated at tau {tau:g}: min T = {tmin:.4g} K below "
                           f"the initial minimum {t_floor:g} K ({actual_ts_type}, dt {dt:.3g} s); an "
                           "L-stable scheme (beuler, bdf) or a smaller step avoids it")
                    warnings.append(msg)
                    say(f"[sphpetsc] warning: {msg}")
                if scene.has_laser:
                    centre = probes.axis(t_out)
                    history.append((tau, t_out, float(T_all[centre[0]]) if centre.size else float("nan"),
                                    stored_now))
                    probe_rows += probes.rows(t_out, tau, T_all, x_solid)
                    if use_analytic:
                        sel = surf & diagnostics.near_spot(x_solid, scene, t_out)
                        ref = diagnostics.analytic_field(scene, x_solid[sel], -x_solid[sel, 2], t_out)
                        errors[f"{tau:g}"] = diagnostics.eq10_error(T_all[sel], ref)
                        line += f"  eq10 {errors[f'{tau:g}']:.3f} %"
                if keep_snapshots or (plots and scene.has_laser):
                    snapshots.append((tau, t_out, T_all))
                if out_dir is not None and write_fields:
                    name = f"fields_{k:04d}.vtu"
                    fields = {"T": np.concatenate([T_all, np.full(particles.n - n_solid, t_wall)]),
                              "wall": particles.wall.astype(np.uint8)}
                    output.write_vtu(out_dir / name, particles.x, fields)
                    pvd.append((t_out, name))
                progress.done()
                say(line)
    except RunFailure as exc:
        failure = exc
    except Interrupted as exc:
        failure = exc
    t_solve = time.perf_counter() - t_solve0

    # --- summary -----------------------------------------------------------------------------
    st = stepper.state
    stored = comm.allreduce(float(np.dot(heat_cap, T.getArray(readonly=True))))
    absorbed = None
    if scene.has_laser and problem.absorbed_power is not None:
        absorbed = problem.absorbed_power(0.0, st.t) * st.t if st.t > 0 else 0.0
    deposited = st.deposited_J
    imbalance = abs(deposited - stored - st.boundary_J) / deposited if deposited > 0 else 0.0
    summary = {
        "case": scene.name,
        "source": scene.source,
        "ranks": size,
        "particles": n_solid,
        "wall_particles": particles.n - n_solid,
        "dx": particles.dx,
        "h": scene.h,
        "pairs": total_pairs,
        "steps": st.step,
        "dt": dt,
        "dt_stable": bound.dt_stable,
        "dt_stable_gershgorin": bound.dt_gershgorin,
        "ts_type": actual_ts_type,
        "end_time": st.t,
        "end_tau": scene.tau_of_time(st.t),
        "effects": [name for name, _ in problem.effects],
        "effects_s": {name: sec for name, sec in problem.effects},
        # non-overlapping phases; "setup" is their sum up to the time loop
        "timings_s": {"particles": t_particles - t_start, "problem": t_assembled - t_particles,
                      "stability_bound": t_bound - t_assembled, "setup": t_bound - t_start,
                      "solve": t_solve, "total": time.perf_counter() - t_start},
        "energy": {"deposited_J": deposited, "absorbed_J": absorbed, "stored_J": stored,
                   "boundary_J": st.boundary_J, "relative_imbalance": imbalance,
                   "deposited_vs_absorbed": (abs(deposited - absorbed) / absorbed
                                             if absorbed else None)},
        "scene": scene.to_dict(),
    }
    summary["warnings"] = warnings
    summary["maximum_principle"] = {"violated": undershoot is not None, **(undershoot or {})}
    if use_analytic and rank == 0:
        summary["error_vs_analytic"] = {"metric": "eq10_surface", "by_tau": errors,
                                        "max": max(errors.values()) if errors else None}
    if scene.has_laser and rank == 0:
        summary["beam_centre_history"] = [{"tau": a, "t": b, "T": c, "stored_J": e} for a, b, c, e in history]
    if failure is not None:
        summary["failure"] = {"message": str(failure), "step": getattr(failure, "step", st.step),
                              "time_s": getattr(failure, "time_s", st.t),
                              "cause": getattr(failure, "cause", "interrupted")}

    # --- files -------------------------------------------------------------------------------
    T_final = _gather_rows(comm, layout, (stepper.last_good if failure else T).getArray(readonly=True).copy(),
                           n_solid)
    q_rows = stepper.S.getArray(readonly=True) / particles.volume[owned]   # W/m^3, last step
    q_all = _gather_rows(comm, layout, q_rows.copy(), n_solid)
    flag_rows = problem.surface_flag if problem.surface_flag is not None else np.zeros(layout.n_local, bool)
    normal_rows = problem.surface_normal if problem.surface_normal is not None else np.zeros((layout.n_local, 3))
    flag_all = _gather_rows(comm, layout, flag_rows, n_solid, fill=False)
    normal_all = _gather_rows(comm, layout, normal_rows, n_solid)
    if rank == 0 and out_dir is not None:
        n_wall = particles.n - n_solid
        arrays = dict(x=particles.x, T=np.concatenate([T_final, np.full(n_wall, t_wall)]),
                      id=np.arange(particles.n), wall=particles.wall,
                      depth=np.concatenate([depth_all, np.full(n_wall, np.nan)]),
                      q=np.concatenate([q_all, np.zeros(n_wall)]),
                      surface=np.concatenate([flag_all, np.zeros(n_wall, bool)]),
                      normal=np.concatenate([normal_all, np.zeros((n_wall, 3))]))
        if failure is None:
            output.write_npz(out_dir / "final.npz", **arrays)
        else:
            output.write_npz(out_dir / "last_good.npz", **arrays)
        if pvd:
            output.write_pvd(out_dir / "fields.pvd", pvd)
        if probe_rows:
            output.write_csv(out_dir / "probes.csv", ["tau", "t_s", "line", "x_m", "y_m", "z_m",
                                                      "depth_m", "T_K"], probe_rows)
        if plots and snapshots:
            from .plots import make_plots
            summary["plots"] = make_plots(out_dir, scene, particles.cell[:n_solid], particles.x[:n_solid],
                                          depth_all, particles.dx, snapshots, history)
        output.write_json(out_dir / "summary.json", summary)
    if failure is not None:
        say(f"[sphpetsc] run stopped: {failure}")
    return RunResult(summary=summary, out_dir=out_dir, exit_code=0 if failure is None else 3,
                     snapshots=snapshots if keep_snapshots else None)
