"""The summary and the files of a run, the last of its four steps.

summary.json (see the README's outputs table), the final state as per-rank pieces (final/, or
last_good/ after a failure: merge.py), the observers' files, and the figures with --plots.  Every
file is written under a temporary name and renamed when complete (output.py).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from . import absorption, absorption_spheres, merge, output
from .kernels import SUPPORT
from .plots import make_plots
from .views import gather_rows, gather_views


def powder_absorbed_energy(scene, t_end) -> float:
    """Energy [J] the exact powder bed (the sphere union on the substrate) absorbs over [0, t_end],
    ray by ray (absorption_spheres.py, which shares no code with the deposition)."""
    lx, ly, lz, z_top = scene.packing.substrate
    box = (-lx / 2, lx / 2, -ly / 2, ly / 2, z_top - lz, z_top)
    beams = [(las, path) for las, path in zip(scene.lasers, scene.paths) if las.enabled]
    return absorption_spheres.absorbed_power(scene.packing, box, beams, 0.0, t_end) * t_end


def energy_summary(sim) -> dict:
    """The energy audit: deposited = stored + out through the walls - put in by the state terms; and
    the deposited energy against the absorbed one computed from the exact geometry (absorption.py,
    independent of the deposition), where the geometry is known exactly."""
    st, scene = sim.stepper.state, sim.scene
    stored = sim.stored_energy(sim.stepper.u)
    terms = sum(st.terms_J.values())
    put_in = st.deposited_J + terms
    scale = max(abs(st.deposited_J), abs(stored), abs(st.boundary_J), abs(terms))
    absorbed = None
    if scene.has_laser and absorption.exact_geometry(scene):
        absorbed = absorption.absorbed_energy(scene, st.t) if st.t > 0 else 0.0
    elif (scene.has_laser and scene.geometry.shape == "powder_layer" and scene.laser.radius == "constant"
          and all(las.shape == "beer_lambert" for las in scene.lasers)):
        absorbed = powder_absorbed_energy(scene, st.t) if st.t > 0 else 0.0
    return {"deposited_J": st.deposited_J, "absorbed_J": absorbed, "stored_J": stored,
            "boundary_J": st.boundary_J, "terms_J": dict(st.terms_J),
            "relative_imbalance": abs(put_in - stored - st.boundary_J) / scale if scale > 0 else 0.0,
            "deposited_vs_absorbed": (abs(st.deposited_J - absorbed) / absorbed if absorbed else None)}


def summarise(sim, marched, observers, t_total) -> dict:
    scene, st = sim.scene, sim.stepper.state
    timings = dict(sim.timings, solve=marched.solve_s, observe=marched.observe_s, total=t_total)
    problem = sim.problem
    summary = {
        "case": scene.name, "source": scene.source, "ranks": sim.comm.size,
        "particles": sim.layout.n_global,
        "wall_particles": getattr(sim.layout, "n_wall_global", sim.particles.n - sim.particles.n_solid),
        "dx": sim.particles.dx, "h": scene.h, "pairs": sim.comm.allreduce(problem.operator.pairs),
        "steps": st.step, "dt": sim.dt, "dt_stable": sim.bound.dt_stable,
        "dt_stable_gershgorin": sim.bound.dt_gershgorin, "ts_type": sim.ts_type,
        "end_time": st.t, "end_tau": scene.tau_of_time(st.t),
        "effects": [name for name, _ in problem.effects],
        "effects_s": {name: sec for name, sec in problem.effects},
        "timings_s": timings, "distribution": sim.distribution, "work_estimate": marched.estimate,
        "solver": sim.stepper.solver_counts(),       # a restarted run's include those before it
        "energy": energy_summary(sim), "scene": scene.to_dict(), "warnings": [],
        "matmult": sim.stepper.matmult.to_dict(),
        "step": {"kind": sim.stepper.step_kind, "reason": sim.stepper.step_reason},
    }
    if sim.stepper.matmult.agreement_failed:
        summary["warnings"].append(sim.stepper.matmult.reason)
    for obs in observers:
        for key, value in obs.summary().items():
            if key == "warnings":
                summary["warnings"] += value
            else:
                summary[key] = value
    failure = marched.failure
    if failure is not None:
        summary["failure"] = {"message": str(failure), "step": failure.step, "time_s": failure.time_s,
                              "tau": scene.tau_of_time(failure.time_s), "cause": failure.cause}
    return summary


def final_piece(sim, failed: bool) -> dict:
    """This rank's share of the final (or last good) state (merge.py: its rows, row order, with their
    global ids, and the wall particles it holds within a kernel support of them, corners included)."""
    p, views, stepper = sim.particles, sim.views, sim.stepper
    T = stepper.temperature(stepper.last_good if failed else None).getArray(readonly=True).copy()
    q = stepper.S.getArray(readonly=True) / p.volume[sim.layout.owned]     # W/m^3, last step
    walls = np.flatnonzero(p.wall)
    if walls.size and views.n:
        reach = math.sqrt(3.0) * (SUPPORT * sim.scene.h + p.dx) * (1 + 1e-9)
        dist, _ = cKDTree(views.x).query(p.x[walls], distance_upper_bound=reach)
        walls = walls[np.isfinite(dist)]
    else:
        walls = walls[:0]
    held = p.wall_temperature if p.wall_temperature is not None else np.zeros(p.n)
    return dict(id=views.ids, x=views.x, T=T, q=np.asarray(q, dtype=float), depth=views.depth,
                surface=views.surface, normal=views.normal, wall_x=p.x[walls].reshape(-1, 3),
                wall_T=np.asarray(held[walls], dtype=float))


def write_results(out_dir, sim, summary, observers, piece, snapshots=None, plots=False) -> None:
    """The files of the run into out_dir (collective): every rank its piece of the final state
    (merge.py), rank 0 the index, the observers' files, the figures and summary.json (last)."""
    comm, scene = sim.comm, sim.scene
    st = sim.stepper.state
    failed = "failure" in summary
    merge.write_pieces(out_dir, piece, comm, "last_good" if failed else "final",
                       {"particles": sim.layout.n_global, "time_s": st.t, "step": st.step})
    figures = None
    if plots and snapshots and scene.has_laser:
        # a figure is a format that demands the whole field: the one place a run gathers it to rank 0
        n, ids = sim.layout.n_global, sim.views.ids
        figures = (gather_views(comm, sim.views),
                   [(tau, t, gather_rows(comm, ids, T, n)) for tau, t, T in snapshots])
    if comm.rank != 0:
        return
    files = [f for obs in observers for f in obs.finish(out_dir)]
    if figures is not None:
        history = summary.get("beam_centre_history", [])
        files += make_plots(out_dir, scene, figures[0], sim.particles.dx, figures[1], history)
        summary["plots"] = [f for f in files if f.endswith(".png")]
    output.write_json(out_dir / "summary.json", summary)
