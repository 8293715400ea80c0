"""The explicit step with a beam on a scan path against the static-beam step, same body, same
operator, same machine, one process (issue 13: within 1.3 x).

    python -m benchmarks.performance.path_step [--per-side 126] [--repeats 9] [--steps 20]

Two simulations are set up with sphpetsc's own set-up (simulation.set_up): the static cuboid with
its static spot, and the same body with a five-track raster (40 um tracks at 0.15 m/s, laser-off
jumps, dwells) starting at t = 0.  Their steps are timed in turns (static, path, static, ...),
``steps`` explicit steps a turn through the real PETSc TS path (Stepper.advance_to: RHS MatMult +
AXPY, the pre-step source fill, guards); every timed path step lies on the first, lit, moving
track (so each one fills the source: the expensive case, not a laser-off one).  The step time is
the median over the turns, with the spread (min .. max).  Also timed: the source fill alone.

At 126 per side (1e6 particles, the operator 1.3 GB) everything is far outside the 480 MiB cache.
Writes benchmarks/results/path_step.json and .md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import petsc4py

petsc4py.init([sys.argv[0], "-options_left", "no"])
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.simulation import set_up  # noqa: E402

from ..common import RESULTS, record  # noqa: E402

RASTER = ["scan.tracks=5", "scan.track_length=4e-5", "scan.hatch=2e-5", "scan.speed=0.15",
          "scan.jump_speed=1.0", "scan.dwell=5e-5"]


def _simulation(per_side, extra):
    scene = load_scene("static-cuboid", [f"particles.per_side={per_side}", "run.dt=5e-7",
                                         "run.end_time=2e-3", *extra])
    sim = set_up(scene, ts_type="euler", comm=MPI.COMM_WORLD)
    T = sim.heat_capacity.duplicate()
    T.set(0.0)
    sim.stepper.start(T)
    return scene, sim


def _turn(sim, steps) -> float:
    st = sim.stepper
    t0 = time.perf_counter()
    st.advance_to(st.state.t + 10 * steps * sim.dt, max_steps=steps)
    return (time.perf_counter() - t0) / steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-side", type=int, default=126)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--results", type=Path, default=RESULTS, help="folder of the JSON and table")
    args = ap.parse_args(argv)
    static_scene, static = _simulation(args.per_side, [])
    path_scene, path = _simulation(args.per_side, RASTER)
    first_track = path_scene.path.segments[0]
    needed = (args.repeats + 1) * args.steps * path.dt
    if needed > first_track.t1:
        raise SystemExit(f"the timed steps ({needed:.3g} s) would leave the first track ({first_track.t1:.3g} s)")
    _turn(static, args.steps)              # warm-up: first touches, caches, TS set-up
    _turn(path, args.steps)
    times = {"static": [], "path": []}
    for _ in range(args.repeats):
        times["static"].append(_turn(static, args.steps))
        times["path"].append(_turn(path, args.steps))
    lit_and_moving = path_scene.path.lit(0.0, path.stepper.state.t) and path.stepper.state.t <= first_track.t1
    source = next(t for t in path.problem.terms if t.name == "laser")
    out = np.empty(path.layout.n_local)
    fills = []
    for k in range(args.repeats):
        t = path.stepper.state.t + k * path.dt
        t0 = time.perf_counter()
        source.fill(t, t + path.dt, out)
        fills.append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["path"] / med["static"]
    ratios = [p / s for p, s in zip(times["path"], times["static"])]
    data = {"per_side": args.per_side, "particles": static.particles.n_solid, "repeats": args.repeats,
            "steps_per_turn": args.steps, "dt": path.dt, "step_s": times, "median_step_s": med,
            "ratio_path_over_static": ratio, "ratio_per_turn": ratios,
            "source_fill_s": {"median": statistics.median(fills), "min": min(fills), "max": max(fills)},
            "path_effects": [name for name, _ in path.problem.effects], "timed_on_first_track": lit_and_moving,
            "target": 1.3}
    lines = [f"# Explicit step with a beam on a scan path vs the static beam ({static.particles.n_solid} "
             "particles, 1 process)", "",
             "`python -m benchmarks.performance.path_step` (results/path_step.json).  Both simulations built by "
             "`simulation.set_up`; steps timed in turns through the PETSc TS path; the path steps all on the "
             "first lit, moving track.", "",
             "| step | median [ms] | spread [ms] |", "|---|---|---|"]
    for k in ("static", "path"):
        lines.append(f"| {k} | {1e3 * med[k]:.1f} | {1e3 * min(times[k]):.1f} .. {1e3 * max(times[k]):.1f} |")
    lines += ["", f"**path / static = {ratio:.3f}** (per turn {min(ratios):.3f} .. {max(ratios):.3f}; target "
              f"<= 1.3); the source fill alone {1e3 * statistics.median(fills):.1f} ms a step.", ""]
    record("path_step", data, "\n".join(lines), results=args.results)
    return 0 if ratio <= 1.3 else 1


if __name__ == "__main__":
    raise SystemExit(main())
