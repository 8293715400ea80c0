"""Scaling of the distributed set-up (issue 16): peak memory per rank, set-up time, halo and bytes
exchanged per step, at 1, 2, 4 and 8 ranks, for a fixed problem and for a fixed problem per rank.

    python -m benchmarks.performance.scaling [--ranks 1 2 4 8] [--fixed 126] [--per-rank 63 79 100 126]

Each point is one ``mpiexec -n P`` run of this module's worker: it sets up the static cuboid with the
default operator (sph.method = "accurate" at h_ratio 1.5) through the solver's own set-up
(simulation.set_up), takes STEPS explicit steps and reports, per rank, VmHWM (the peak resident
memory, /proc/self/status) after the imports, after the set-up and after the steps; the rank's
rows, halo particles, stored matrix entries (diagonal and off-diagonal blocks); and the bytes it
receives per MatMult: 8 per distinct column of its off-diagonal block (PETSc's scatter of the
ghost values).  The machine has 2 cores: 4 and 8 ranks are oversubscribed, so their memory and
message volume are meaningful and their times are not.

"Above imports" is the peak after the set-up (or the steps) minus the peak after importing Python,
numpy, scipy, mpi4py and PETSc (about 120 MiB per process, the same on every rank and for every
problem): the part that must fall as 1/P.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

STEPS = 5
OPERATOR = ["sph.h_ratio=1.5", "sph.method='accurate'", "run.dt=1e-9"]


def worker(per_side: int) -> None:
    import petsc4py
    petsc4py.init([sys.argv[0]])
    from mpi4py import MPI

    from benchmarks.performance.worker import memory_kib
    from sphpetsc.scene import load_scene
    from sphpetsc.simulation import set_up

    comm = MPI.COMM_WORLD
    scene = load_scene("static-cuboid", [f"particles.per_side={per_side}", *OPERATOR])
    at_imports = memory_kib()["peak_kib"]
    comm.Barrier()
    t0 = time.perf_counter()
    sim = set_up(scene, ts_type="euler", comm=comm)
    comm.Barrier()
    setup_s = time.perf_counter() - t0
    after_setup = memory_kib()["peak_kib"]
    lay, parts = sim.layout, sim.particles
    T = sim.heat_capacity.duplicate()
    T.set(0.0)
    sim.stepper.start(T)
    comm.Barrier()
    t1 = time.perf_counter()
    sim.stepper.advance_to(STEPS * sim.dt * (1 + 1e-9))
    comm.Barrier()
    step_s = (time.perf_counter() - t1) / max(1, sim.stepper.state.step)
    after_steps = memory_kib()["peak_kib"]
    # counted after the peaks are taken: getValuesCSR copies the rows
    _, cols, _ = sim.problem.operator.mat.getValuesCSR()
    off = (cols < lay.rstart) | (cols >= lay.rend)
    entries_diag, entries_off = int(np.count_nonzero(~off)), int(np.count_nonzero(off))
    ghost_columns = int(np.unique(cols[off]).size)
    del cols, off
    row = {"rank": comm.rank, "rows": lay.n_local, "halo": int(parts.n_solid - lay.n_local),
           "walls_local": int(parts.n - parts.n_solid), "entries_diag": entries_diag, "entries_off": entries_off,
           "bytes_in_per_matmult": 8 * ghost_columns, "peak_kib_imports": at_imports,
           "peak_kib_setup": after_setup, "peak_kib_steps": after_steps}
    rows = comm.gather(row, root=0)
    if comm.rank == 0:
        out = {"ranks": comm.size, "per_side": per_side, "particles": lay.n_global, "setup_s": setup_s,
               "step_s": step_s, "steps": sim.stepper.state.step, "timings_s": sim.timings, "per_rank": rows}
        print("@@ " + json.dumps(out), flush=True)


def run_point(ranks: int, per_side: int) -> dict:
    from benchmarks.common import MPIEXEC, ROOT
    cmd = [str(MPIEXEC), "-n", str(ranks), sys.executable, "-m", "benchmarks.performance.scaling", "--worker",
           str(per_side)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    line = next(l for l in proc.stdout.splitlines() if l.startswith("@@ "))
    return json.loads(line[3:])


def _mib(kib):
    return kib / 1024.0


def table(points: list, title: str, base: dict | None) -> str:
    lines = [f"### {title}", "",
             "| ranks | particles | per rank | halo / rows | peak per rank, max (MiB) | above imports, max (MiB) "
             "| x 1/P of 1 rank | in per MatMult, max (KiB) | set-up (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for p in points:
        r = p["per_rank"]
        peak = max(max(x["peak_kib_setup"], x["peak_kib_steps"]) for x in r)
        above = max(max(x["peak_kib_setup"], x["peak_kib_steps"]) - x["peak_kib_imports"] for x in r)
        halo = max(x["halo"] / max(1, x["rows"]) for x in r)
        ratio = ""
        if base is not None:
            b = max(max(x["peak_kib_setup"], x["peak_kib_steps"]) - x["peak_kib_imports"] for x in base["per_rank"])
            ratio = f"{above / (b / p['ranks']):.2f}" if p["particles"] == base["particles"] else \
                f"{above / b:.2f} (same N/P)"
        lines.append(f"| {p['ranks']} | {p['particles']} | {max(x['rows'] for x in r)} | {halo:.3f} | {_mib(peak):.0f} "
                     f"| {_mib(above):.0f} | {ratio} | {max(x['bytes_in_per_matmult'] for x in r) / 1024:.0f} "
                     f"| {p['setup_s']:.1f} |")
    return "\n".join(lines) + "\n"


def _fit_power(xs, ys, power):
    """The least-squares c in y = c x^power."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    f = xs ** power
    return float(np.dot(f, ys) / np.dot(f, f))


def model(fixed: list, weak: list) -> tuple[dict, str]:
    """A 64-1024-rank run on paper from the measured points: per-rank memory = imports + a per row +
    b per halo particle, halo = c n^(-1/3) per row, values received per MatMult = g n^(2/3) (n rows per
    rank: the surface of a Morton block scales as its volume to the 2/3)."""
    pts = [(x, p) for p in fixed + weak if p["ranks"] > 1 for x in p["per_rank"]]
    n = np.array([x["rows"] for x, _ in pts], float)
    halo = np.array([x["halo"] for x, _ in pts], float)
    ghosts = np.array([x["bytes_in_per_matmult"] / 8 for x, _ in pts], float)
    above = np.array([(max(x["peak_kib_setup"], x["peak_kib_steps"]) - x["peak_kib_imports"]) * 1024 for x, _ in pts])
    imports = float(np.median([x["peak_kib_imports"] * 1024 for x, _ in pts]))
    c = _fit_power(n, halo / n, -1 / 3)
    g = _fit_power(n, ghosts, 2 / 3)
    A = np.column_stack([n, halo])
    (a, b), *_ = np.linalg.lstsq(A, above, rcond=None)
    fit = {"halo_per_row_c": c, "ghosts_g": g, "bytes_per_row": float(a), "bytes_per_halo": float(b),
           "imports_bytes": imports}
    lines = ["### A 64-1024-rank run on paper (fitted to the points above)", "",
             f"Per rank, n rows: halo = {c:.2f} n^(-1/3) per row, values received per MatMult = {g:.2f} n^(2/3), "
             f"peak memory = {imports / 2**20:.0f} MiB (imports) + {a:.0f} B per row + {b:.0f} B per halo particle "
             "(least squares over every rank of every multi-rank point). A step adds 3 allreduces of 8 bytes "
             "(the temperature guard's max norm, the wall audit's dot product, the stop flag) to the MatMult's "
             "halo exchange with the neighbouring ranks.", "",
             "| particles | ranks | rows per rank | halo / rows | memory per rank (MiB) | received per MatMult (KiB) |",
             "|---:|---:|---:|---:|---:|---:|"]
    for N in (1e8, 1e9):
        for P in (64, 128, 256, 512, 1024):
            rows = N / P
            h = c * rows ** (-1 / 3)
            mem = imports + a * rows + b * h * rows
            lines.append(f"| {N:.0e} | {P} | {rows:.3g} | {h:.3f} | {mem / 2**20:.0f} | {8 * g * rows ** (2 / 3) / 1024:.0f} |")
    return fit, "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--fixed", type=int, default=126, help="per_side of the fixed problem (126: 1e6 particles)")
    ap.add_argument("--per-rank", type=int, nargs="+", default=[63, 79, 100, 126],
                    help="per_side at each rank count for a fixed problem per rank (about 1.25e5 per rank)")
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args.worker)
    from benchmarks.common import record
    fixed = [run_point(p, args.fixed) for p in args.ranks]
    weak = [run_point(p, n) for p, n in zip(args.ranks, args.per_rank)]
    text = ("# Distributed set-up: memory per rank and halo (benchmarks/performance/scaling.py)\n\n"
            "Static cuboid, default operator, h_ratio 1.5, 5 explicit steps. 4 and 8 ranks run oversubscribed on "
            "2 cores: their memory and message volume are meaningful, their times are not.\n\n"
            + table(fixed, f"Fixed problem ({fixed[0]['particles']} particles)", fixed[0]) + "\n"
            + table(weak, "Fixed problem per rank", weak[0]))
    fit, text_model = model(fixed, weak)
    record("scaling", {"fixed": fixed, "per_rank": weak, "steps": STEPS, "operator": OPERATOR, "model": fit},
           text + "\n" + text_model)


if __name__ == "__main__":
    main()
