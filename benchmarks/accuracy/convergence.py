"""Observed order of convergence of the SPH operator under refinement at fixed h_ratio:
eq. 10 surface error at tau = 1 (and the maximum over tau <= end) for 21, 31, 41, 51 per side,
per surface treatment / Laplacian; order = -d log(err) / d log(per_side) (least squares and per pair).

    python -m benchmarks.accuracy.convergence [--treatments corrected mirror none] [--h 1.5] [--end-tau 4]
"""

from __future__ import annotations

import argparse

import numpy as np

from ..common import record, run_case


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[21, 31, 41, 51])
    ap.add_argument("--variants", nargs="+", default=["corrected:fourth_order", "corrected:standard", "none:standard"])
    ap.add_argument("--h", type=float, default=1.5)
    ap.add_argument("--end-tau", type=float, default=4.0)
    ap.add_argument("--ranks", type=int, default=2)
    args = ap.parse_args(argv)
    res = {}
    for variant in args.variants:
        treat, lap = variant.split(":")
        rows = []
        for n in args.sizes:
            s = run_case("static-cuboid", [f"particles.per_side={n}", f"sph.h_ratio={args.h}",
                                           f"sph.surface_treatment='{treat}'", f"sph.laplacian='{lap}'",
                                           f"run.end_tau={args.end_tau}"], args.ranks)
            e = s["error_vs_analytic"]
            rows.append({"per_side": n, "dx": s["dx"], "error_tau1": e["by_tau"]["1"], "error_max": e["max"],
                         "solve_s": s["timings_s"]["solve"], "imbalance": s["energy"]["relative_imbalance"]})
            print(f"  {variant} {n}: tau1 {e['by_tau']['1']:.3f} %, max {e['max']:.3f} %", flush=True)
        n = np.array([r["per_side"] for r in rows], float)
        for key in ("error_tau1", "error_max"):
            err = np.array([r[key] for r in rows])
            slope = -np.polyfit(np.log(n), np.log(err), 1)[0]
            pair = [-np.log(err[i + 1] / err[i]) / np.log(n[i + 1] / n[i]) for i in range(len(n) - 1)]
            res.setdefault(variant, {})[f"order_{key}"] = {"least_squares": slope, "pairs": pair}
        res[variant]["rows"] = rows
    lines = [f"# Convergence under refinement (static cuboid, h_ratio {args.h}, eq. 10 surface error)", "",
             "| variant | " + " | ".join(f"{n}/side tau=1 (max)" for n in args.sizes) + " | order at tau=1 | order of max |",
             "|---|" + "---|" * len(args.sizes) + "---|---|"]
    for variant, r in res.items():
        cells = " | ".join(f"{row['error_tau1']:.3f} ({row['error_max']:.3f})" for row in r["rows"])
        lines.append(f"| {variant} | {cells} | {r['order_error_tau1']['least_squares']:.2f} | "
                     f"{r['order_error_max']['least_squares']:.2f} |")
    lines += ["", "Orders are least-squares slopes over all sizes; pairwise orders are in the JSON.", ""]
    record("convergence", {"h_ratio": args.h, "end_tau": args.end_tau, "variants": res}, "\n".join(lines))


if __name__ == "__main__":
    main()
