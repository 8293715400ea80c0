"""Moving laser (SPEC section 7, paper Section III.B): eq. 10 surface error against the moving
analytic solution at tau = 0.2 and 1.0 for nu = 2.5, 7.5, 25 at 31 and 51 per side, next to the
static error at the same resolution and h (the acceptance: nu = 25 within 1.5 x static).

    python -m benchmarks.accuracy.moving_accuracy [--quick] [--sizes 31 51]
"""

from __future__ import annotations

import argparse

from ..common import record, run_case


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[31, 51])
    ap.add_argument("--h", type=float, default=2.5)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--method", default="paper", help="sph.method (the recorded table: the paper's)")
    ap.add_argument("--set", action="append", default=[], help="extra scene overrides")
    args = ap.parse_args(argv)
    common = ["run.end_tau=1.0", "run.output_every_tau=0.2", f"sph.method='{args.method}'", f"sph.h_ratio={args.h}",
              *args.set]
    res = {}
    for n in args.sizes:
        static = run_case("static-cuboid", [f"particles.per_side={n}", *common], args.ranks)
        row = {"static": static["error_vs_analytic"]["by_tau"]}
        for nu in (2.5, 7.5, 25.0):
            s = run_case("moving-cuboid", [f"particles.per_side={n}", f"laser.nu={nu}", *common], args.ranks)
            row[f"nu={nu:g}"] = s["error_vs_analytic"]["by_tau"]
            row[f"nu={nu:g}_energy"] = s["energy"]["deposited_vs_absorbed"]
            print(f"  {n} per side nu {nu}: {s['error_vs_analytic']['by_tau']}", flush=True)
        res[n] = row
    lines = ["# Moving laser, eq. 10 surface error (%) against the moving analytic solution", "",
             f"sph.method '{args.method}', h_ratio {args.h}, dt 5e-7 s, extra settings: {args.set or 'none'}. "
             "`python -m benchmarks.accuracy.moving_accuracy`", "",
             "| per side | case | tau 0.2 | tau 1.0 | ratio to static at tau 1.0 |", "|---|---|---|---|---|"]
    for n, row in res.items():
        for key in ("static", "nu=2.5", "nu=7.5", "nu=25"):
            e = row[key]
            lines.append(f"| {n} | {key} | {e['0.2']:.2f} | {e['1']:.2f} | {e['1'] / row['static']['1']:.2f} |")
    lines.append("")
    tag = "_".join(s.split("=")[1].strip("'") for s in args.set) if args.set else ""
    record("moving_accuracy" + (f"_{tag}" if tag else ""), {"method": args.method, "h_ratio": args.h, "settings": args.set, "results": res},
           "\n".join(lines))


if __name__ == "__main__":
    main()
