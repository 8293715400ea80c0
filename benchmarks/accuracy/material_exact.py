"""Temperature-dependent materials against exact solutions (issue 15), through the command line:

* Kirchhoff: cp proportional to k (constant diffusivity), both linear in T, static laser on the
  Neumann-top cuboid: eq. 10 against the analytic solution mapped through u^-1 (reference.py),
  beside the constant-property run's eq. 10 at the same resolution (target: within 10 % of it);
* steady 1-D conduction with k(T) between two held faces (antisymmetric walls): max |T - exact|
  over the range (target 0.1 %);
* Neumann's two-phase Stefan problem (sphpetsc/stefan.py): the melting front at t = 0.2 s against
  2 lambda sqrt(alpha_l t), as the mushy range and the spacing shrink (target 2 % at the finest).

    python -m benchmarks.accuracy.material_exact [--quick]

Writes results/material_exact.json and .md.  tests/test_material_runs.py runs the smallest of each.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sphpetsc import stefan
from sphpetsc.merge import read_final

from ..common import ROOT, record

K0, CP0, T0 = 0.1, 1000.0, 300.0
KIRCHHOFF_BETA = 1.0 / 150.0     # k and cp grow 4.5x over the 533 K rise of the beam centre at tau 1

SLAB = """
name = "slab-kT"
[material]
k = {k}
cp = 1000.0
rho = 1000.0
T0 = 300.0
T_max = 2000.0
[geometry]
size = [2.0e-5, 2.0e-5, 1.0e-4]
[particles]
per_side = {per_side}
[laser]
enabled = false
[boundary]
dirichlet = ["zmin", "zmax"]
temperatures = [0.0, {dT}]
walls = "antisymmetric"
[run]
end_tau = 600.0
output_every_tau = 600.0
dt = 2.0e-3
ts_type = "beuler"
"""
SLAB_BETA, SLAB_DT = 1.0 / 150.0, 450.0      # k grows 4x across the slab

STEFAN = """
name = "stefan"
[material]
k = 0.2
cp = 1000.0
k_liquid = 0.1
cp_liquid = 1200.0
rho = 1000.0
T0 = 300.0
solidus = {solidus}
liquidus = {liquidus}
latent_heat = 1.0e5
T_max = 1000.0
[geometry]
size = [{width}, {width}, 8.0e-4]
[particles]
per_side = 4
[laser]
enabled = false
[boundary]
dirichlet = ["zmax"]
temperatures = [200.0]
walls = "antisymmetric"
[run]
end_time = {end}
output_every = {end}
dt = {dt}
"""
STEFAN_PROPS = dict(k_s=0.2, c_s=1000.0, k_l=0.1, c_l=1200.0, rho=1000.0, latent=1.0e5,
                    T_i=300.0, T_m=400.0, T_h=500.0)
STEFAN_END = 0.2
STEFAN_DT_FACTOR = 0.15          # dt = 0.15 dx^2 / max(k / rho cp): below the explicit limit (~0.22 here)


def linear_in_T(v0, beta):
    """The {polynomial} of absolute T for v0 (1 + beta (T - T0))."""
    return f"{{polynomial = [{v0 * (1 - beta * T0)!r}, {v0 * beta!r}]}}"


def run(args, out: Path):
    cmd = [sys.executable, "-m", "sphpetsc", *map(str, args), "--no-fields", "--quiet", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return summary, read_final(out)


def kirchhoff(per_side, tmp: Path) -> dict:
    common = ["neumann-cuboid", "--set", f"particles.per_side={per_side}", "--set", "run.end_tau=1",
              "--set", "run.output_every_tau=0.5"]
    s_c, _ = run(common, tmp / f"const-{per_side}")
    s_n, _ = run(common + ["--set", f"material.k={linear_in_T(K0, KIRCHHOFF_BETA)}",
                           "--set", f"material.cp={linear_in_T(CP0, KIRCHHOFF_BETA)}",
                           "--set", "material.T_max=5000"], tmp / f"kirchhoff-{per_side}")
    return {"per_side": per_side, "eq10_constant": s_c["error_vs_analytic"]["max"],
            "eq10_kirchhoff": s_n["error_vs_analytic"]["max"],
            "centre_constant_K": s_c["beam_centre_history"][-1]["T"],
            "centre_kirchhoff_K": s_n["beam_centre_history"][-1]["T"],
            "imbalance": s_n["energy"]["relative_imbalance"]}


def steady_slab(per_side, tmp: Path) -> dict:
    scene = tmp / f"slab-{per_side}.toml"
    scene.write_text(SLAB.format(k=linear_in_T(K0, SLAB_BETA), per_side=per_side, dT=SLAB_DT))
    s, f = run([scene], tmp / f"slab-{per_side}")
    solid = ~f["wall"].astype(bool)
    z = f["x"][solid, 2]
    u = K0 * (SLAB_DT + SLAB_BETA * SLAB_DT ** 2 / 2) * (z + 1e-4) / 1e-4     # u linear in z
    exact = (np.sqrt(1 + 2 * SLAB_BETA * u / K0) - 1) / SLAB_BETA
    return {"per_side": per_side, "cells": int(round(1e-4 / s["dx"])),
            "max_error_of_range": float(np.abs(f["T"][solid] - exact).max() / SLAB_DT)}


def stefan_front(f, dx, solidus_rise, liquidus_rise):
    """The melted depth: sum over the column of each cell's liquid fraction times dx, per column (the
    enthalpy method's front, which advances smoothly; where T crosses T_m jumps cell by cell when the
    mushy range is narrower than a cell's temperature step)."""
    solid = ~f["wall"].astype(bool)
    T = f["T"][solid]
    phi = np.clip((T - solidus_rise) / (liquidus_rise - solidus_rise), 0.0, 1.0)
    columns = np.unique(np.round(f["x"][solid, :2], 12), axis=0).shape[0]
    return float(phi.sum() * dx / columns)


def stefan_run(dx, half_width, tmp: Path) -> dict:
    scene = tmp / f"stefan-{dx:.3g}-{half_width:g}.toml"
    T_m = STEFAN_PROPS["T_m"]
    d_max = max(STEFAN_PROPS["k_s"] / STEFAN_PROPS["c_s"], STEFAN_PROPS["k_l"] / STEFAN_PROPS["c_l"]) / STEFAN_PROPS["rho"]
    scene.write_text(STEFAN.format(solidus=T_m - half_width, liquidus=T_m + half_width, width=4 * dx,
                                   end=STEFAN_END, dt=repr(STEFAN_DT_FACTOR * dx * dx / d_max)))
    s, f = run([scene], tmp / scene.stem)
    X = stefan_front(f, dx, T_m - half_width - T0, T_m + half_width - T0)
    exact = stefan.front_position(STEFAN_END, **STEFAN_PROPS)
    return {"dx_m": dx, "mushy_half_width_K": half_width, "front_m": X, "exact_m": exact,
            "error": X / exact - 1, "steps": s["steps"], "imbalance": s["energy"]["relative_imbalance"],
            "wall_s": s["timings_s"]["total"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the smallest of each only")
    ap.add_argument("--stefan-only", action="store_true", help="only the Stefan table (for a re-run)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        kir = [] if args.stefan_only else [kirchhoff(n, tmp) for n in ((15,) if args.quick else (15, 31))]
        slab = [] if args.stefan_only else [steady_slab(n, tmp) for n in ((4,) if args.quick else (4, 8))]
        grid = ([(5e-6, 2.0)] if args.quick else
                [(dx, w) for dx in (1e-5, 5e-6, 2.5e-6) for w in (8.0, 2.0, 0.5)])
        st = [stefan_run(dx, w, tmp) for dx, w in grid]
    lines = ["# Temperature-dependent materials against exact solutions", "",
             "`python -m benchmarks.accuracy.material_exact` (results/material_exact.json).", "",
             "## Kirchhoff (cp proportional to k, both linear in T; neumann-cuboid, static beam, tau <= 1)", "",
             "| per side | eq. 10 constant [%] | eq. 10 k(T) vs mapped analytic [%] | ratio | centre const / k(T) [K] | audit |",
             "|---|---|---|---|---|---|"]
    for r in kir:
        lines.append(f"| {r['per_side']} | {r['eq10_constant']:.3f} | {r['eq10_kirchhoff']:.3f} | "
                     f"{r['eq10_kirchhoff'] / r['eq10_constant']:.3f} | {r['centre_constant_K']:.1f} / "
                     f"{r['centre_kirchhoff_K']:.1f} | {r['imbalance']:.1e} |")
    lines += ["", "## Steady 1-D, k(T) growing 4x between two held faces (antisymmetric walls, beuler to steady)", "",
              "| cells across | max abs error / range |", "|---|---|"]
    lines += [f"| {r['cells']} | {r['max_error_of_range']:.2e} |" for r in slab]
    lines += ["", f"## Two-phase Stefan problem: melting front (the melted depth, sum of liquid fraction x dx) at "
              f"t = {STEFAN_END} s, euler at {STEFAN_DT_FACTOR} dx^2 / max D (exact "
              f"{1e6 * st[0]['exact_m']:.2f} um)", "",
              "| dx [um] | mushy range T_m +- [K] | front [um] | error [%] | steps | audit |", "|---|---|---|---|---|---|"]
    lines += [f"| {1e6 * r['dx_m']:.2f} | {r['mushy_half_width_K']:g} | {1e6 * r['front_m']:.2f} | "
              f"{100 * r['error']:+.2f} | {r['steps']} | {r['imbalance']:.1e} |" for r in st]
    record("material_exact", {"kirchhoff": kir, "steady_slab": slab, "stefan": st}, "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
