"""What the defaults are chosen from (issue 11): every built-in case with the paper's method and
with the accurate method's candidates, the eq. 10 error where the analytic solution applies, the
beam-centre temperature against the FEM reference elsewhere, and the undershoot (the maximum
principle) of each.

    python -m benchmarks.accuracy.defaults

The accurate method's rule (sphpetsc/scene.py METHOD_DEFAULTS): the most accurate configuration
that keeps the maximum principle, fourth_order only where its undershoot is negligible on every
built-in case and where it makes the case more accurate.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from reference_fem import solve as fem_solve
from sphpetsc.merge import read_final
from sphpetsc.scene import load_scene

from ..common import ROOT, record, run_command

# (case, overrides): every built-in case at its own resolution, and a coarse lattice that shows what
# the fourth-order Laplacian's undershoot can be away from the built-in resolutions
CASES = (("static-cuboid", ()), ("neumann-cuboid", ()), ("moving-cuboid", ()), ("caustic-cuboid", ()),
         ("hemisphere", ()), ("static-cuboid", ("particles.per_side=11", "run.end_tau=1")))
CANDIDATES = {
    "paper (plain, h 2.5)": ["sph.method='paper'"],
    "accurate, standard Laplacian": ["sph.method='accurate'", "sph.laplacian='standard'"],
    "accurate, fourth_order": ["sph.method='accurate'", "sph.laplacian='fourth_order'"],
}


def sph_run(case, overrides):
    """One run as a user types it (1 rank); its summary and the top particle on the beam axis at the end."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = run_command("sphpetsc", case, tmp, overrides, [], 1)
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if proc.returncode:
            raise RuntimeError(proc.stderr[-2000:])
        summary = json.loads((Path(tmp) / "summary.json").read_text())
        final = read_final(tmp)
        scene = load_scene(case, overrides)
        cx, cy = scene.path.centre(summary["end_time"])
        solid = ~final["wall"]
        x, depth = final["x"][solid], final["depth"][solid]
        on_axis = np.flatnonzero(np.isfinite(depth) & (np.hypot(x[:, 0] - cx, x[:, 1] - cy) < 0.5 * summary["dx"]))
        top = on_axis[np.argmin(depth[on_axis])]
        return summary, x[top]


def fem_centre(case, extra, point):
    """The FEM reference (P2, default mesh) at the SPH beam-centre particle, at the end of the run."""
    r = fem_solve(load_scene(case, list(extra)), order=2, level=0, probe_points=np.asarray(point)[:, None])
    return float(r.probe_values[-1, 0])


def main(argv=None):
    rows = []
    for case, extra in CASES:
        for label, candidate in CANDIDATES.items():
            over = [*extra, *candidate]
            s, top = sph_run(case, over)
            e = s.get("error_vs_analytic") or {}
            low = s["maximum_principle"]["lowest"]
            rows.append({"case": case + (f" ({', '.join(extra)})" if extra else ""), "candidate": label, "sph": s["scene"]["sph"], "particles": s["particles"],
                         "end_tau": s["end_tau"], "eq10_max": e.get("max"), "eq10_tau_of_max": e.get("tau_of_max"),
                         "centre_T": s["beam_centre_history"][-1]["T"], "centre_x": top.tolist(),
                         "min_over_max": low["min_over_max"], "cost_s": s["timings_s"]["setup"] + s["timings_s"]["solve"]})
            print(f"  {case} {label}: eq10 {e.get('max')}, undershoot {low['min_over_max']:.2e}", flush=True)
        if load_scene(case).has_laser and e.get("max") is None:
            for r in rows[-len(CANDIDATES):]:
                r["centre_fem"] = fem_centre(case, extra, r["centre_x"])
                r["centre_vs_fem_pct"] = 100 * (r["centre_T"] - r["centre_fem"]) / r["centre_fem"]
    lines = ["# The defaults' evidence: every built-in case, the paper's method and the accurate candidates", "",
             "`python -m benchmarks.accuracy.defaults` (1 rank, each case's own resolution and run length). "
             "eq. 10: maximum over the output times of the surface error against the analytic solution; "
             "where it does not apply, the beam-centre temperature at the end against the FEM reference "
             "(P2, default mesh) at the same point. Undershoot: the lowest (min T - T_floor) / max T over the "
             "output times (negative: below the initial minimum). Cost: set-up + stepping, s.", "",
             "| case | candidate | h, treatment, Laplacian | eq. 10 max [%] | centre vs FEM [%] | undershoot | cost [s] |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        sph = r["sph"]
        eq = "-" if r["eq10_max"] is None else f"{r['eq10_max']:.3f} (tau {r['eq10_tau_of_max']:g})"
        fem = f"{r['centre_vs_fem_pct']:+.2f}" if "centre_vs_fem_pct" in r else "-"
        lines.append(f"| {r['case']} | {r['candidate']} | {sph['h_ratio']}, {sph['surface_treatment']}, "
                     f"{sph['laplacian']} | {eq} | {fem} | {r['min_over_max']:.1e} | {r['cost_s']:.2f} |")
    lines += ["", "The accurate method's choice (sphpetsc/scene.py METHOD_DEFAULTS) follows from this table.", ""]
    record("defaults", {"rows": rows}, "\n".join(lines))


if __name__ == "__main__":
    main()
