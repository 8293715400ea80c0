"""Accuracy of the FE reference under mesh refinement: the static cuboid against the analytic
solution (eq. 10 on the top surface, reference_fem.errors), P1 and P2, levels 0 / 1 / 2 (element
sizes x 2**(-level/2)), through the command line as a user runs it:

    python -m reference_fem static-cuboid --set run.end_tau=1 --order {1,2} --refine-study 0,1,2

Records per level the error at tau = 1 and its maximum over tau, dofs, elements, the solve's own
timings, the observed order (least-squares slope of log error against log nominal size, and
between successive levels) and, per order, the process's wall time and peak memory.  dt is the
solver's default (tau 0.02) on every level, so the finest P2 levels also carry the time error;
``--dt-check`` repeats the finest P2 level with dt halved to show how much of its error that is.

    python -m benchmarks.accuracy.fem_refinement [--orders 1 2] [--levels 0 1 2] [--no-dt-check]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from reference_fem.solver import DEFAULT_DT_TAU
from sphpetsc.scene import load_scene

from ..common import ROOT, record

CASE = "static-cuboid"


def run_fem(args):
    """Run ``python -m reference_fem CASE ...``; (summary, {wall_s, cpu_s, peak_rss_mb} of the process).
    CPU time is recorded next to wall time because the machine is shared: wall time grows with
    the other jobs, CPU time much less."""
    with tempfile.TemporaryDirectory() as tmp, open(Path(tmp) / "stderr", "w+") as err:
        cmd = [sys.executable, "-m", "reference_fem", CASE, "--out", tmp, *args]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)          # wait4: this child's own peak memory
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err.read()[-2000:]}")
        summary = json.loads((Path(tmp) / "summary.json").read_text())
    return summary, {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
                     "peak_rss_mb": usage.ru_maxrss / 1024.0}          # ru_maxrss: KiB on Linux


def study(order, levels, end_tau):
    s, process = run_fem(["--set", f"run.end_tau={end_tau}", "--order", str(order),
                            "--refine-study=" + ",".join(map(str, levels))])
    rows = [{"level": r["level"], "dofs": r["dofs"], "elements": r["elements"],
             "mesh_size_min_m": r["mesh_size_min"], "error_tau1_percent": r["error_percent"],
             "error_max_percent": r["max_error_percent"], "error_max_tau": r["tau_of_max"],
             "order_vs_previous": r.get("order_vs_previous"),
             "solve_wall_s": r["timings_s"]["total"] + r["timings_s"].get("analytic", 0.0),
             "timings_s": r["timings_s"]} for r in s["refinement"]]
    return {"rows": rows, "observed_order_tau1": s["observed_order"], "process": process,
            "linear_solver": s["linear_solver"], "dt_tau": s["dt_tau"],
            "finest_energy": s["energy"]}


def dt_check(level, end_tau):
    """The finest P2 level again at half the default dt."""
    overrides = [f"run.end_tau={end_tau}"]
    dt = load_scene(CASE, overrides).time_of_tau(DEFAULT_DT_TAU / 2)
    s, process = run_fem(["--set", overrides[0], "--order", "2", "--level", str(level), "--dt", repr(dt)])
    e = s["error_vs_analytic"]
    tau1 = min(e["by_tau"], key=lambda k: abs(float(k) - 1.0))
    return {"level": level, "dt_tau": s["dt_tau"], "error_tau1_percent": e["by_tau"][tau1],
            "error_max_percent": e["max"], "error_max_tau": e["tau_of_max"], "process": process}


def table(res, levels, end_tau):
    lines = [f"# FE reference under refinement ({CASE}, end tau {end_tau}, eq. 10 surface error vs analytic)", "",
             "`python -m reference_fem static-cuboid --set run.end_tau=1 --order P --refine-study "
             f"{','.join(map(str, levels))}`; dt = tau {DEFAULT_DT_TAU} on every level, PETSc CG + Jacobi, one process.",
             "", "| element | level | dofs | err tau=1 [%] | max err [%] (at tau) | order vs previous | solve wall [s] |",
             "|---|---|---|---|---|---|---|"]
    for order, r in res["orders"].items():
        for row in r["rows"]:
            ov = row["order_vs_previous"]
            lines.append(f"| P{order} | {row['level']} | {row['dofs']} | {row['error_tau1_percent']:.4f} | "
                         f"{row['error_max_percent']:.4f} ({row['error_max_tau']:g}) | {'-' if ov is None else f'{ov:.2f}'} | "
                         f"{row['solve_wall_s']:.1f} |")
    lines += ["", "| element | observed order at tau=1 (least squares) | process wall [s] | process CPU [s] | "
              "peak memory [MB] | deposited vs absorbed (finest) | energy imbalance (finest) |",
              "|---|---|---|---|---|---|---|"]
    for order, r in res["orders"].items():
        e = r["finest_energy"]
        p = r["process"]
        lines.append(f"| P{order} | {r['observed_order_tau1']:.2f} | {p['wall_s']:.0f} | {p['cpu_s']:.0f} | {p['peak_rss_mb']:.0f} | "
                     f"{e['deposited_vs_absorbed']:.2e} | {e['relative_imbalance']:.1e} |")
    if res.get("dt_check"):
        d = res["dt_check"]
        base = next(row for row in res["orders"][2]["rows"] if row["level"] == d["level"])
        lines += ["", f"Time error: P2 level {d['level']} at dt = tau {d['dt_tau']:.3g} (half the default): "
                  f"{d['error_tau1_percent']:.4f} % at tau = 1 (default dt: {base['error_tau1_percent']:.4f} %), "
                  f"max {d['error_max_percent']:.4f} % at tau {d['error_max_tau']:g} "
                  f"(default dt: {base['error_max_percent']:.4f} % at tau {base['error_max_tau']:g})."]
    lines += ["", "Solve wall: the solve's own timings (mesh, assembly, march, analytic) per level; the process "
              "figures cover all levels of one order plus start-up.  The machine is shared (2 cores), so wall "
              "times include waiting for other jobs; CPU time is the better cost figure.", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--orders", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--levels", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--end-tau", type=float, default=1.0)
    ap.add_argument("--no-dt-check", dest="dt_check", action="store_false")
    args = ap.parse_args(argv)
    res = {"case": CASE, "end_tau": args.end_tau, "levels": args.levels, "orders": {}}
    for order in args.orders:
        res["orders"][order] = r = study(order, args.levels, args.end_tau)
        for row in r["rows"]:
            print(f"  P{order} level {row['level']}: {row['dofs']} dofs, tau1 {row['error_tau1_percent']:.4f} %, "
                  f"max {row['error_max_percent']:.4f} %, {row['solve_wall_s']:.1f} s", flush=True)
    if args.dt_check and 2 in args.orders:
        res["dt_check"] = dt_check(max(args.levels), args.end_tau)
    record("fem_refinement", res, table(res, args.levels, args.end_tau))


if __name__ == "__main__":
    main()
