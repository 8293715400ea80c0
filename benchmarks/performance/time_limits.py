"""Wall-clock limits that issues set on single operations, timed here rather than in unit tests
(a shared CI machine can run two to four times slower than this one, so a timed unit test
fails for the machine, not for the code).

    python -m benchmarks.performance.time_limits [--repeats 3] [--quick] [--results DIR]

Each operation is timed ``repeats`` times in this one process, the first call included (what a
user's first call costs: compiled helpers built or loaded, caches cold).  The limit holds only if
every repeat is within it; the exit status is 1 if one is not.  ``--quick`` (small sizes, for
the test suite) records the same fields and checks no limit.

* ``powder_setup``: ``simulation.set_up`` of the generated powder bed (``powder-layer`` at 80 per
  side: 1.16e5 particles; issue 14: within a minute); the packing (``load_scene``) timed apart.
* ``chords``: ``absorption_spheres.chord_lengths`` of 1e6 vertical rays through 1000 random
  spheres above a box (within 10 s).
* ``cluster_absorption``: ``absorption_spheres.absorbed_fraction`` at the default number of rays,
  the beam on a neck of the seven-sphere cluster (cases/powder-cluster.toml; within 3 s).
* ``analytic_raster``: ``analytic_path.temperature_path`` at 10^4 points (25 x 25 laterally, 16
  depths to 1.5 w0) at the end of a 30-segment, 5-track raster (the one of
  benchmarks/performance/raster_case.py, which tests/test_analytic_path also uses; within 20 s).

Writes benchmarks/results/time_limits.json and .md.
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

from sphpetsc import analytic_path  # noqa: E402
from sphpetsc.absorption_spheres import absorbed_fraction, chord_lengths, substrate_of  # noqa: E402
from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.simulation import set_up  # noqa: E402

from ..common import RESULTS, record  # noqa: E402
from .raster_case import thirty_segment_raster  # noqa: E402

FULL = {"powder_per_side": 80, "rays": 10 ** 6, "spheres": 1000, "lateral": 25, "depths": 16}
QUICK = {"powder_per_side": 30, "rays": 10 ** 5, "spheres": 100, "lateral": 10, "depths": 4}
LIMITS_S = {"powder_setup": 60.0, "chords": 10.0, "cluster_absorption": 3.0, "analytic_raster": 20.0}
WHAT = {"powder_setup": "set_up of the generated bed",
        "chords": "chord lengths through spheres",
        "cluster_absorption": "absorbed fraction, cluster neck",
        "analytic_raster": "analytic T on a raster"}
PAPER = dict(w0=1e-5, alpha=2e5, k=0.1, rho=1e3, cp=1e3)     # the paper's material and beam


def _timed(call):
    t0 = time.perf_counter()
    value = call()
    return time.perf_counter() - t0, value


def powder_setup(size):
    pack_s, scene = _timed(lambda: load_scene("powder-layer", [f"particles.per_side={size['powder_per_side']}"]))
    setup_s, sim = _timed(lambda: set_up(scene, ts_type="euler", comm=MPI.COMM_WORLD))
    return setup_s, {"particles": int(sim.particles.n_solid), "packing_s": pack_s}


def chords(size):
    rng = np.random.default_rng(5)
    n = size["spheres"]
    side = 30.0 * (n / 1000) ** 0.5                   # the same sphere density at any count
    centres = rng.uniform([0, 0, 0], [side, side, 2], (n, 3))
    radii = rng.uniform(0.5, 1.0, n)
    x, y = rng.uniform(0, side, size["rays"]), rng.uniform(0, side, size["rays"])
    seconds, length = _timed(lambda: chord_lengths(x, y, centres, radii, (0, side, 0, side, -2, 0)))
    return seconds, {"rays": size["rays"], "spheres": n, "mean_chord": float(length.mean())}


def cluster_absorption(size):
    scene = load_scene("powder-cluster")
    box, _ = substrate_of(scene.packing)
    neck = (scene.packing.radii[0] * 1.0, 0.0)     # half-way to the first neighbour (centre distance 2 r)
    seconds, fraction = _timed(lambda: absorbed_fraction(*neck, scene.laser.w0, scene.laser.alpha,
                                                         scene.packing.centres, scene.packing.solid_radii, box))
    return seconds, {"absorbed_fraction": float(fraction)}


def analytic_raster(size):
    segs = thirty_segment_raster()
    n = size["lateral"]
    x, y, z = np.meshgrid(np.linspace(-20e-6, 60e-6, n), np.linspace(-20e-6, 100e-6, n),
                          np.linspace(0.0, 1.5e-5, size["depths"]), indexing="ij")
    seconds, T = _timed(lambda: analytic_path.temperature_path(x, y, z, segs[-1].t1, segs, **PAPER))
    if not np.all(np.isfinite(T)) or not np.all(T > 0):
        raise RuntimeError("analytic_raster: a temperature is not finite and positive")
    return seconds, {"points": int(T.size), "segments": len(segs)}


OPERATIONS = {"powder_setup": powder_setup, "chords": chords, "cluster_absorption": cluster_absorption,
              "analytic_raster": analytic_raster}


def _table(data) -> str:
    lines = ["# Wall-clock limits of single operations", "",
             f"`python -m benchmarks.performance.time_limits` (results/time_limits.json; {data['mode']} sizes, "
             f"{data['repeats']} repeats in one process, the first call included).  A limit holds if every "
             "repeat is within it.", "",
             "| operation | case | first [s] | median [s] | spread [s] | limit [s] | holds |",
             "|---|---|---|---|---|---|---|"]
    for name, r in data["operations"].items():
        case = ", ".join(f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in r["case"].items() if not k.endswith("_s"))
        limit = "-" if r["limit_s"] is None else f"{r['limit_s']:g}"
        holds = "-" if r["holds"] is None else ("yes" if r["holds"] else "**no**")
        lines.append(f"| {WHAT[name]} | {case} | {r['seconds'][0]:.2f} | {r['median_s']:.2f} | "
                     f"{min(r['seconds']):.2f} .. {max(r['seconds']):.2f} | {limit} | {holds} |")
    return "\n".join(lines + [""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="small sizes; no limit is checked")
    ap.add_argument("--results", type=Path, default=RESULTS, help="folder of the JSON and table")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        print(f"time_limits: --repeats must be >= 1, got {args.repeats}", file=sys.stderr)
        return 2
    size = QUICK if args.quick else FULL
    operations = {}
    for name, operation in OPERATIONS.items():
        seconds, facts = [], None
        for _ in range(args.repeats):
            s, facts = operation(size)
            seconds.append(s)
        limit = None if args.quick else LIMITS_S[name]
        operations[name] = {"seconds": seconds, "median_s": statistics.median(seconds), "case": facts,
                            "limit_s": limit, "holds": None if limit is None else max(seconds) <= limit}
    data = {"mode": "quick" if args.quick else "full", "repeats": args.repeats, "operations": operations}
    name = "time_limits_quick" if args.quick else "time_limits"
    record(name, data, _table(data), results=args.results)
    return 1 if any(r["holds"] is False for r in operations.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
