"""``python -m sphpetsc study accuracy-cost [--quick] [--out DIR]``: what accuracy costs.

Each configuration (resolution, h_ratio, surface treatment and Laplacian, TS type and step, ranks;
FEM element order and mesh level) is run as a user would run it (a subprocess of the command line),
and its eq. 10 surface error against the analytic solution (at tau = 1 and the maximum over the
output times) is put next to its wall time (set-up + solve).  The Pareto front (no configuration
both cheaper and more accurate) is marked in a log-log figure, and a table answers "to reach e %,
the cheapest configuration is ..., costing ... s".
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import output

MPIEXEC = Path(sys.executable).parent / "mpiexec"


def _configs(quick: bool):
    """(label, module, case, overrides, petsc args, ranks)."""
    out = []
    end = "run.end_tau=1.0" if quick else "run.end_tau=4.0"
    sizes = (11, 15, 21) if quick else (21, 31, 41, 51, 61)
    variants = [("none", "standard", 2.5), ("mirror", "standard", 1.5), ("corrected", "fourth_order", 1.5)]
    for n in sizes:
        for treat, lap, h in variants:
            if not quick and h > 2 and n > 51:
                continue                       # the plain wide kernel at 61+: minutes, no news
            over = [f"particles.per_side={n}", f"sph.h_ratio={h}", f"sph.surface_treatment='{treat}'",
                    f"sph.laplacian='{lap}'", end]
            label = f"SPH {n}/side h{h} {treat}{'+4th' if lap == 'fourth_order' else ''}"
            out.append((label + " euler", "sphpetsc", "static-cuboid", over, [], 1))
            if not quick and n in (31, 51) and lap == "fourth_order":
                out.append((label + " euler 2 ranks", "sphpetsc", "static-cuboid", over, [], 2))
                out.append((label + " euler dt=auto", "sphpetsc", "static-cuboid", over + ["run.dt='auto'"], [], 1))
                out.append((label + " cn dt=auto", "sphpetsc", "static-cuboid", over + ["run.dt='auto'"],
                            ["-ts_type", "cn"], 1))
                for ts, factor in (("beuler", 10), ("cn", 10), ("bdf", 20)):
                    out.append((label + f" {ts} dt={factor}x", "sphpetsc", "static-cuboid", over,
                                ["-ts_type", ts, "-ts_time_step", f"{5e-7 * factor:g}", "-ts_adapt_type", "none"], 1))
            if not quick and n in (31, 51) and lap == "fourth_order":
                mv = over[:-1] + ["laser.nu=7.5", "run.end_tau=1.0"]
                out.append((label + " moving nu=7.5", "sphpetsc", "moving-cuboid", mv, [], 2))
    for order, levels in ((1, (0, 1) if quick else (0, 1, 2)), (2, () if quick else (0, 1))):
        for lev in levels:
            out.append((f"FEM P{order} level {lev}", "reference_fem", "static-cuboid", [end],
                        ["--order", str(order), "--level", str(lev)], 1))
    return out


def run_command(module, case, out, overrides=(), extra=(), ranks=1):
    """The command line that runs ``case`` with ``module`` (sphpetsc or reference_fem) into ``out``,
    as a user would type it: --set overrides, then extra (PETSc) options; under mpiexec for ranks > 1."""
    cmd = [sys.executable, "-m", module, case, "--out", str(out)]
    if module == "sphpetsc":
        cmd += ["--no-fields", "--quiet"]
    for o in overrides:
        cmd += ["--set", o]
    cmd += list(extra)
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    return cmd


def _run(module, case, overrides, extra, ranks):
    with tempfile.TemporaryDirectory() as tmp:
        cmd = run_command(module, case, tmp, overrides, extra, ranks)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            return None, f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:] or ''}"
        return json.loads((Path(tmp) / "summary.json").read_text()), wall


def pareto(points):
    """Indices of the non-dominated (cost, error) points, cheapest first."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], np.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def accuracy_cost(out_dir: Path, quick: bool, log=print) -> dict:
    records = []
    for label, module, case, over, extra, ranks in _configs(quick):
        summary, wall = _run(module, case, over, extra, ranks)
        if summary is None:
            log(f"  {label}: failed ({wall})")
            records.append({"label": label, "failed": wall})
            continue
        err = summary.get("error_vs_analytic") or {}
        by_tau = err.get("by_tau", {})
        t = summary.get("timings_s", {})
        tau1 = next((v for k, v in by_tau.items() if abs(float(k) - 1.0) < 1e-9), None)
        rec = {"label": label, "module": module, "case": case, "overrides": over, "options": extra,
               "ranks": ranks, "error_tau1": tau1, "error_max": err.get("max"),
               "setup_s": t.get("setup"), "solve_s": t.get("solve"),
               "cost_s": (t.get("setup") or 0) + (t.get("solve") or 0), "process_wall_s": wall,
               "size": summary.get("particles") or summary.get("dofs")}
        records.append(rec)
        log(f"  {label}: error max {rec['error_max']}, tau=1 {rec['error_tau1']}, cost {rec['cost_s']:.2f} s")
    # the front and the targets are over the static cuboid; the moving case is reported beside it
    good = [r for r in records if "failed" not in r and r["error_max"] is not None
            and r["case"] == "static-cuboid"]
    pts = [(r["cost_s"], r["error_max"]) for r in good]
    front = [good[i]["label"] for i in pareto(pts)]
    for r in good:
        r["pareto"] = r["label"] in front
    targets = {}
    for e in (20, 10, 5, 2, 1, 0.5, 0.25):
        ok = [r for r in good if r["error_max"] <= e]
        if ok:
            best = min(ok, key=lambda r: r["cost_s"])
            targets[str(e)] = {"label": best["label"], "cost_s": best["cost_s"], "error_max": best["error_max"]}
        else:
            targets[str(e)] = None
    result = {"study": "accuracy-cost", "quick": quick, "records": records, "front": front, "targets": targets}
    out_dir.mkdir(parents=True, exist_ok=True)
    _figure(out_dir / "accuracy_cost.png", good, front)
    output.write_json(out_dir / "study.json", result)
    output.atomic(out_dir / "study.md", lambda p: p.write_text(_table(result)))
    return result


def _table(result):
    lines = ["# Accuracy against cost (static cuboid, eq. 10 surface error, max over tau)", "",
             "| to reach | cheapest configuration | cost [s] | its error [%] |", "|---|---|---|---|"]
    for e, best in result["targets"].items():
        if best:
            lines.append(f"| {e} % | {best['label']} | {best['cost_s']:.2f} | {best['error_max']:.3f} |")
        else:
            lines.append(f"| {e} % | not reached | - | - |")
    lines += ["", "| configuration | size | error at tau=1 [%] | max error [%] | set-up + solve [s] | Pareto |",
              "|---|---|---|---|---|---|"]
    for r in result["records"]:
        if "failed" in r:
            lines.append(f"| {r['label']} | failed: {r['failed']} | | | | |")
            continue
        e1 = r["error_tau1"]
        lines.append(f"| {r['label']} | {r['size']} | {'-' if e1 is None else f'{e1:.3f}'} | "
                     f"{r['error_max']:.3f} | {r['cost_s']:.2f} | {'yes' if r.get('pareto') else ''} |")
    lines += ["", "Cost = set-up + solve as measured inside each run (wall seconds, one run each on a shared "
              "2-core machine: compare orders of magnitude, not percent).", ""]
    return "\n".join(lines)


def _figure(path, good, front):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5))
    import re
    groups = {}
    for r in good:
        key = re.sub(r" \d+/side| level \d+", "", r["label"])     # one series per method
        groups.setdefault(key, []).append(r)
    for key, rs in groups.items():
        ax.plot([r["cost_s"] for r in rs], [r["error_max"] for r in rs], "o", ms=4, label=key)
    fr = [r for r in good if r["label"] in front]
    fr.sort(key=lambda r: r["cost_s"])
    ax.plot([r["cost_s"] for r in fr], [r["error_max"] for r in fr], "k-", lw=1.5, label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time: set-up + solve [s]")
    ax.set_ylabel("max eq. 10 surface error over tau [%]")
    ax.set_title("static cuboid: accuracy against cost")
    ax.legend(fontsize=7)
    output.atomic(path, lambda p: fig.savefig(p, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
