"""The paper's static-cuboid validation (SPEC section 7): eq. 10 surface error against the
analytic solution at tau = 0.2 ... 4.0 for 31, 41 and 51 particles per side (h_ratio 2.5), and
the h_ratio sweep at 51 per side.  Plain SPH (surface_treatment = "none"): the reference mode.

    python -m benchmarks.accuracy.paper_accuracy [--quick]
"""

from __future__ import annotations

import argparse

from sphpetsc import paper

from ..common import record, run_case

PAPER_MAX = paper.MAX_ERROR_BY_RESOLUTION
PAPER_H = paper.MAX_ERROR_BY_H_RATIO


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="tau up to 1 and 21/31 per side only")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--treatment", default="none")
    ap.add_argument("--laplacian", default="standard")
    args = ap.parse_args(argv)
    end = "1.0" if args.quick else "4.0"
    sizes = (21, 31) if args.quick else (31, 41, 51)
    hs = (1.5, 2.5) if args.quick else (1.5, 2.0, 2.25, 2.5, 2.75)
    # the paper's method, with the treatment and Laplacian asked for (the table's columns)
    common = [f"run.end_tau={end}", "sph.method='paper'", f"sph.surface_treatment='{args.treatment}'",
              f"sph.laplacian='{args.laplacian}'"]
    res = {"resolution": {}, "h_ratio": {}}
    for n in sizes:
        s = run_case("static-cuboid", [f"particles.per_side={n}", "sph.h_ratio=2.5", *common], args.ranks)
        res["resolution"][n] = {"by_tau": s["error_vs_analytic"]["by_tau"], "max": s["error_vs_analytic"]["max"],
                                "particles": s["particles"], "solve_s": s["timings_s"]["solve"]}
        print(f"  {n} per side: max {s['error_vs_analytic']['max']:.2f} %", flush=True)
    nh = sizes[-1]
    for h in hs:
        s = run_case("static-cuboid", [f"particles.per_side={nh}", f"sph.h_ratio={h}", *common], args.ranks)
        res["h_ratio"][h] = {"by_tau": s["error_vs_analytic"]["by_tau"], "max": s["error_vs_analytic"]["max"],
                             "solve_s": s["timings_s"]["solve"]}
        print(f"  h_ratio {h}: max {s['error_vs_analytic']['max']:.2f} %", flush=True)

    def argmax(by_tau):
        k = max(by_tau, key=lambda t: by_tau[t])
        return by_tau[k], k

    lines = [f"# Static cuboid, eq. 10 surface error (%), surface treatment '{args.treatment}', "
             f"laplacian '{args.laplacian}'", "",
             "Against the analytic semi-infinite-body solution; Dirichlet sides and bottom; paper data.",
             "", "| per side | particles | max err (tau) | paper max (tau) | err at tau=1 |", "|---|---|---|---|---|"]
    for n, r in res["resolution"].items():
        e, t = argmax(r["by_tau"])
        figure = PAPER_MAX.get(n)
        ptxt = f"{figure[0]} ({figure[1]})" if figure else "-"
        lines.append(f"| {n} | {r['particles']} | {e:.2f} ({t}) | {ptxt} | {r['by_tau'].get('1', float('nan')):.2f} |")
    lines += ["", f"h_ratio sweep at {nh} per side:", "", "| h_ratio | max err (tau) | paper | err at tau=1 |",
              "|---|---|---|---|"]
    for h, r in res["h_ratio"].items():
        e, t = argmax(r["by_tau"])
        figure = PAPER_H.get(h)
        ptxt = f"{figure[0]} ({figure[1]})" if figure else "-"
        lines.append(f"| {h} | {e:.2f} ({t}) | {ptxt} | {r['by_tau'].get('1', float('nan')):.2f} |")
    lines += ["", "Per-tau values are in the JSON file next to this table.", ""]
    name = ("paper_accuracy" + ("_quick" if args.quick else "")
            + ("" if args.treatment == "none" else f"_{args.treatment}")
            + ("" if args.laplacian == "standard" else f"_{args.laplacian}"))
    record(name, {"end_tau": float(end), "treatment": args.treatment, "laplacian": args.laplacian, **res},
           "\n".join(lines))


if __name__ == "__main__":
    main()
