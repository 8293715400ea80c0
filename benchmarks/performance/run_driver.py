"""One whole run through ``sphpetsc.solver.run`` (what the command line does, without writing
files), then each rank's peak resident memory.

    mpiexec -n 2 python -m benchmarks.performance.run_driver --set particles.per_side=126 ...

Prints one line ``@@ {json}`` (rank 0): wall time, the summary's timings and steps, and
VmHWM / VmRSS of every rank (KiB) together with ru_maxrss.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import petsc4py

petsc4py.init([sys.argv[0], "-options_left", "no"])
from mpi4py import MPI  # noqa: E402

from sphpetsc.scene import load_scene  # noqa: E402
from sphpetsc.solver import run  # noqa: E402

from .worker import memory_kib  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="static-cuboid")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--ts-type", default="euler")
    args = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    scene = load_scene(args.case, args.set)
    base = comm.gather(memory_kib(), root=0)       # interpreter + imports, before the run
    comm.Barrier()
    t0 = time.perf_counter()
    result = run(scene, ts_type=args.ts_type, out_dir=None, write_fields=False,
                 log=lambda *a, **k: None, comm=comm)
    comm.Barrier()
    wall = time.perf_counter() - t0
    mem = memory_kib()
    mem["ru_maxrss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    mems = comm.gather(mem, root=0)
    if comm.rank == 0:
        s = result.summary
        out = {"ok": result.exit_code == 0, "wall_s": wall, "exit_code": result.exit_code,
               "particles": s.get("particles"), "wall_particles": s.get("wall_particles"),
               "steps": s.get("steps"), "dt": s.get("dt"), "ranks": comm.size,
               "timings_s": s.get("timings_s"), "memory_per_rank": mems, "memory_at_start": base,
               "error_vs_analytic_max": (s.get("error_vs_analytic") or {}).get("max")}
        sys.stdout.write("@@ " + json.dumps(out) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
