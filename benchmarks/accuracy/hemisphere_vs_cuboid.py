"""Paper figures 15-17: beam-centre temperature histories and depth profiles under the beam for
the flat (Neumann) cuboid and the hemisphere on its base, with constant radius w0 and with the
caustic w(z).  One command, recorded as JSON + a table + one PNG figure:

    python -m benchmarks.accuracy.hemisphere_vs_cuboid [--per-side 37] [--end-tau 1]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sphpetsc.merge import read_final
from sphpetsc.probes import column_at

from ..common import MPIEXEC, RESULTS, ROOT, record


def _run(case, overrides, ranks):
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(MPIEXEC), "-n", str(ranks), sys.executable, "-m", "sphpetsc", case, "--out", tmp,
               "--no-fields", "--quiet"]
        for o in overrides:
            cmd += ["--set", o]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if proc.returncode:
            raise RuntimeError(proc.stderr)
        summary = json.loads((Path(tmp) / "summary.json").read_text())
        f = read_final(tmp)
        sol = ~f["wall"]
        x, d, T = f["x"][sol], f["depth"][sol], f["T"][sol]
        dx = summary["dx"]
        axis = column_at(x, d, 0.0, 0.0, dx)           # unjittered: positions are the cells
        return summary, d[axis], T[axis]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-side", type=int, default=37, help="hemisphere base particles per side")
    ap.add_argument("--end-tau", type=float, default=1.0)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--method", default="paper", help="sph.method (the recorded figures: the paper's)")
    args = ap.parse_args(argv)
    dx = 1.2e-4 / args.per_side
    cuboid_n = int(round(1e-4 / dx))
    common = [f"run.end_tau={args.end_tau}", "run.output_every_tau=0.1", f"sph.method='{args.method}'"]
    runs = {
        "cuboid w0": ("neumann-cuboid", [f"particles.per_side={cuboid_n}"]),
        "cuboid w(z)": ("neumann-cuboid", [f"particles.per_side={cuboid_n}", "laser.radius='caustic'"]),
        "hemisphere w0": ("hemisphere", [f"particles.per_side={args.per_side}"]),
        "hemisphere w(z)": ("hemisphere", [f"particles.per_side={args.per_side}", "laser.radius='caustic'"]),
    }
    data = {}
    for name, (case, over) in runs.items():
        summary, depth, T = _run(case, over + common, args.ranks)
        data[name] = {"history": summary["beam_centre_history"], "depth_m": depth.tolist(), "T_K": T.tolist(),
                      "particles": summary["particles"], "dx": summary["dx"],
                      "deposited_vs_absorbed": summary["energy"]["deposited_vs_absorbed"],
                      "relative_imbalance": summary["energy"]["relative_imbalance"]}
        print(f"  {name}: centre T at tau {args.end_tau}: {summary['beam_centre_history'][-1]['T']:.1f} K", flush=True)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, d in data.items():
        style = "-" if "w0" in name else "--"
        a1.plot([h["tau"] for h in d["history"]], [h["T"] for h in d["history"]], style, marker="o", ms=3, label=name)
        a2.plot(2e5 * np.array(d["depth_m"]), d["T_K"], style, marker="o", ms=3, label=name)
    a1.set_xlabel(r"$\tau$"), a1.set_ylabel("beam-centre temperature rise [K]"), a1.legend()
    a1.set_title("beam centre (top particle under the beam)")
    a2.set_xlabel(r"$\zeta = \alpha \cdot$ depth"), a2.set_ylabel("temperature rise [K]"), a2.legend()
    a2.set_title(f"under the beam at tau = {args.end_tau:g}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "hemisphere_vs_cuboid.png", dpi=110, bbox_inches="tight")
    lines = ["# Hemisphere on its base vs flat cuboid, Neumann everywhere (paper figs. 15-17)", "",
             f"dx = {dx:.3g} m (hemisphere base {args.per_side} per side), plain SPH; figure: hemisphere_vs_cuboid.png", "",
             "| case | particles | T centre at tau 0.5 | T centre at tau end | T at depth 2/alpha | energy: deposited vs absorbed |",
             "|---|---|---|---|---|---|"]
    for name, d in data.items():
        hist = {round(h["tau"], 6): h["T"] for h in d["history"]}
        t_half = hist.get(0.5, float("nan"))
        deep = float(np.interp(2 / 2e5, d["depth_m"], d["T_K"]))
        lines.append(f"| {name} | {d['particles']} | {t_half:.1f} | {d['history'][-1]['T']:.1f} | {deep:.1f} | "
                     f"{d['deposited_vs_absorbed']:.1e} |")
    lines.append("")
    record("hemisphere_vs_cuboid", {"per_side": args.per_side, "end_tau": args.end_tau, "runs": data}, "\n".join(lines))


if __name__ == "__main__":
    main()
