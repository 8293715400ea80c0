"""One run, in four steps: set-up (simulation.py), march (march.py), observers (observers.py) and
summary (results.py).

Every rank runs ``run``; MPI appears only through the layout (which rows are whose), the PETSc
objects and the observers' reductions; each rank writes its own pieces of the fields and of the
final state.  A run returns its results on every rank (its own rows, and the whole body merged on
rank 0 on request), so a caller (the cross-checks, a notebook) needs no file read-back.
"""

from __future__ import annotations

import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mpi4py import MPI

from . import paper, reference
from .beam_paths import spot_leaves_body
from .checkpoint import Checkpoints, describe_run
from .march import Progress, march
from .effects.surface_loss import SurfaceLoss
from .observers import (AnalyticError, BeamCentre, FieldFiles, HotRegion, MaximumPrinciple, MeltPool, Notices,
                        ProbeFile, ProbeHistories, Snapshots, SurfaceHistory)
from .probes import Probes
from .merge import merge_pieces
from .results import final_piece, summarise, write_results
from .simulation import set_up
from .views import LocalViews, gather_rows, gather_views


@dataclass
class RunResult:
    """What a run returns on every rank.  The arrays are this rank's rows (row order, ``views.ids``
    their global ids); the merged_* methods (collective) give the whole body in id order on rank 0,
    for a caller that asks for one array."""
    summary: dict                      # complete on rank 0 (elsewhere without probe_history)
    out_dir: Path | None
    exit_code: int                     # 0 done, 3 stopped by a guard or SIGTERM
    views: LocalViews | None = None    # this rank's rows: positions, cells, depth, surface flags, ids
    snapshots: list | None = None      # with keep_snapshots: [(tau, t, T of this rank's rows)]
    final: dict | None = None          # this rank's piece of the final state (merge.py's piece keys)
    comm: object = None

    def merged_views(self) -> LocalViews | None:
        """Every rank's views in id order on rank 0, None elsewhere (collective)."""
        return gather_views(self.comm, self.views)

    def merged_snapshots(self) -> list | None:
        """[(tau, t, T in id order)] on rank 0, None elsewhere (collective)."""
        n, ids = self.views.n_global, self.views.ids
        snaps = [(tau, t, gather_rows(self.comm, ids, T, n)) for tau, t, T in (self.snapshots or [])]
        return snaps if self.comm.rank == 0 else None

    def merged_final(self) -> dict | None:
        """The final (or last good) state as final.npz holds it after ``merge`` (solid particles in id
        order, then the walls) on rank 0, None elsewhere (collective)."""
        pieces = self.comm.gather(self.final, root=0)
        return merge_pieces(pieces, self.views.n_global) if pieces is not None else None


def observers_for(sim, out_dir, write_fields, keep, say) -> list:
    """The observers a run's scene and options call for, the same on every rank (their on_output
    is collective: each reduces over the ranks; observers.py).  The probe histories are also fed at
    every step (Stepper monitors)."""
    scene, views, dx = sim.scene, sim.views, sim.particles.dx
    per_step = []
    if scene.output.probe_points:
        per_step.append(ProbeHistories(scene, sim))
        sim.stepper.monitors += per_step
    # the lowest temperature anything can pull the body to: the initial state, a held wall, the ambient
    ambient = scene.surface_loss.temperature if SurfaceLoss.active(scene) else 0.0
    t_floor = min(0.0, sim.wall_temperature, ambient)
    obs = [Notices(spot_leaves_body(scene) + list(sim.particles.warnings), say),
           MaximumPrinciple(t_floor, sim.ts_type, sim.dt, say, scene.sph.laplacian)]
    if scene.has_laser:
        probes = Probes(scene, views.cell, views.depth, dx, ids=views.ids)
        obs += [BeamCentre(probes), ProbeFile(probes, views.x), SurfaceHistory(scene, views, dx, sim.comm)]
        if reference.analytic_applies(scene):
            obs.append(AnalyticError(scene, views, dx))
    if scene.output.threshold > 0:
        obs.append(HotRegion(scene, views, dx))
    if scene.material.model is not None and scene.material.model.liquidus is not None:
        obs.append(MeltPool(scene, views, dx))
    obs += per_step
    if out_dir is not None and write_fields:
        obs.append(FieldFiles(out_dir, views, sim.particles.volume[sim.layout.owned], sim.comm.rank))
    if keep:
        obs.append(Snapshots())
    return obs


def paper_line(scene, summary) -> str | None:
    """The eq. 10 error next to the paper's figure for the same scene, when there is one."""
    err = (summary.get("error_vs_analytic") or {}).get("max")
    fig = paper.paper_figure(scene)
    if err is None:
        return None
    line = (f"[sphpetsc] eq. 10 surface error, max over tau <= {scene.run.end_tau:g}: {err:.2f} % "
            f"(at tau {summary['error_vs_analytic']['tau_of_max']:g}; sph.method = '{scene.sph.method}')")
    if fig is not None:
        line += (f"; the paper reports {fig[0]} % (tau {fig[1]}) with its method at {fig[2]} "
                 "(--set sph.method='paper')")
    return line


def run(scene, *, ts_type: str, out_dir: Path | None, allow_unstable=False, write_fields=True,
        plots=False, keep_snapshots=False, force=False, log=print, comm=MPI.COMM_WORLD,
        checkpoint_every=None, restart=None, command=None) -> RunResult:
    """Run a scene to its end; ``log`` prints rank 0's lines (None: quiet).  See the README for the
    options' meaning and the files written into ``out_dir`` (None: no files).

    Checkpoints (checkpoint.py) go to out_dir/checkpoint: every ``checkpoint_every`` tau, and,
    whenever there is an out_dir, on a stop (SIGTERM, a guard, a failed step) of the last good state.
    ``restart`` (checkpoint.Restart, of a checkpoint in out_dir): continue that run to the end.
    ``command``: how the run was asked for (case, --set values, run options), kept in a checkpoint."""
    quiet = log is None
    say = log if comm.rank == 0 and not quiet else (lambda *a, **k: None)
    t_start = time.perf_counter()
    stop = {"flag": False}
    old_handler = signal.signal(signal.SIGTERM, lambda signum, frame: stop.update(flag=True))
    try:
        progress = Progress(scene.end_time, enabled=comm.rank == 0 and not quiet,
                            tty=sys.stderr.isatty())
        sim = set_up(scene, ts_type=ts_type, comm=comm, allow_unstable=allow_unstable, progress=progress,
                     should_stop=lambda: stop["flag"])
        out_dir = Path(out_dir) if out_dir is not None else None
        observers = observers_for(sim, out_dir, write_fields, keep_snapshots or plots, say)
        checkpoints = None
        if out_dir is not None:        # before a restart's observers' state: their baseline
            checkpoints = Checkpoints(sim, observers, out_dir, describe_run(scene, sim, command),
                                      checkpoint_every, say, restart)
        say(f"[sphpetsc] {scene.name}: {sim.layout.n_global} particles + "
            f"{sim.layout.n_wall_global} wall, {comm.size} rank(s), ts {sim.ts_type}, "
            f"dt {sim.dt:.3g} s (stable < {sim.bound.dt_stable:.3g} s), to tau {scene.run.end_tau:g}")
        if restart is not None:
            restart.load(sim, observers, say)
            observers.append(restart.note())
        marched = march(sim, observers, say=say, interrupted=lambda: stop["flag"], force=force,
                        progress=progress, checkpoints=checkpoints, resume=restart)
        result = _finish(sim, marched, observers, out_dir, plots, keep_snapshots, say, t_start)
        if marched.failure is not None and checkpoints is not None and checkpoints.written is not None:
            step, t = checkpoints.written
            say(f"[sphpetsc] checkpoint of step {step}, t = {t:.6g} s in {out_dir / 'checkpoint'}; "
                f"continue with: python -m sphpetsc run --restart {out_dir}")
        if restart is not None and comm.rank == 0 and out_dir is not None:
            # the previous attempt's final or last good state, whichever this one did not write
            stale = "final" if marched.failure is not None else "last_good"
            for path in (out_dir / stale, out_dir / f"{stale}.npz"):
                shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
        return result
    finally:
        signal.signal(signal.SIGTERM, old_handler)


def _finish(sim, marched, observers, out_dir, plots, keep, say, t_start) -> RunResult:
    summary = summarise(sim, marched, observers, time.perf_counter() - t_start)
    piece = final_piece(sim, failed=marched.failure is not None)
    snaps = next((o.snapshots for o in observers if isinstance(o, Snapshots)), None)
    if out_dir is not None:
        write_results(out_dir, sim, summary, observers, piece, snaps, plots)      # collective
    if marched.failure is not None:
        say(f"[sphpetsc] run stopped: {marched.failure}")
    elif (line := paper_line(sim.scene, summary)) is not None:
        say(line)
    return RunResult(summary=summary, out_dir=out_dir, exit_code=0 if marched.failure is None else 3,
                     views=sim.views, snapshots=snaps if keep else None, final=piece, comm=sim.comm)
