"""The 1e6 explicit step against the read-bandwidth bound, with the operator's storage formats
compared (issue 16, item 5).  In one run, side by side, in turns (benchmarks.performance.suite's
machinery: workers built by sphpetsc.simulation.set_up, timed round after round, the order rotating):

* the compiled bandwidth kernels (benchmarks.performance.bandwidth: C sum, dot, 4-stream sum, copy,
  triad, PETSc's Vec dot, norms, AXPY) at the operator's own working set and above the last-level
  cache, on 1 process and on 2 at once;
* the explicit step through PETSc TS and the bare product, on 1 rank in each format: the solver's
  own (sphpetsc.matmult: a compiled loop with software prefetch over PETSc's AIJ arrays) in the
  solver's own step (sphpetsc.fused_euler: the Euler update in the product's pass) and in
  PETSc's TSEULER step (the product, then AYPX and copies), PETSc AIJ's MatMult, PETSc SELL (MatConvert), the plain C CSR product
  (scalar, AVX-512) and single-precision values accumulated in double (scalar, AVX-512; spmv.py);
* the step on 2 ranks (the solver's, AIJ, SELL).

The bound of a kernel = the bytes it must read (the stored values, column indices and row offsets
as the matrix really holds them, x, y's write-allocate, the step's Vec reads from PETSc's event
log) / the fastest read rate any bandwidth kernel reached in the same rounds; the larger of that
and all its bytes / the fastest bandwidth (benchmarks.performance.suite.versus_bound).

    python -m benchmarks.performance.step_bound [--per-side 126] [--repeats 7] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


from . import spmv
from .bandwidth import last_level_cache, summary
from .client import Worker
from .suite import DEFAULT_OPERATOR, calibrate, fmt, kernel_rounds, load, rounds, versus_bound, wait_quiet
from ..common import RESULTS, machine, record

# 1 rank: the solver's own product (sphpetsc.matmult), PETSc's formats, then the benchmark's compiled
# products (their AVX-512 loops when the compiler targets it)
FORMATS_1 = ["solver", "solver_tseuler", "aij", "sell", "c_f64_scalar", "c_f64_avx512", "f32_scalar", "f32_avx512"]
FORMATS_2 = ["solver", "solver_tseuler", "aij", "sell"]
LABEL = {"solver": "the solver's (sphpetsc.matmult on AIJ's arrays, the fused Euler step)",
         "solver_tseuler": "the solver's product in PETSc's TSEULER step", "aij": "PETSc AIJ MatMult",
         "sell": "PETSc SELL (MatConvert)",
         "c_f64_scalar": "C CSR, double, scalar loop", "c_f64_avx512": "C CSR, double, AVX-512 gather",
         "f32_scalar": "C, float values + double diagonal, scalar", "f32_avx512": "C, float values + double diagonal, AVX-512"}
FULL = {"per_side": 126, "repeats": 7, "segment_s": 1.5, "kernel_min_s": 0.2, "big_ws": 2.6e9,
        "agreement_steps": 20}
QUICK = {"per_side": 21, "repeats": 2, "segment_s": 0.05, "kernel_min_s": 0.01, "big_ws": 64e6,
         "agreement_steps": 5}
TARGET_RATIO, TARGET_SPEEDUP = 1.2, 1.8
# formats whose step's Vec passes are measured on their own (the others take TSEULER's with MatMult)
OWN_STEP_TRAFFIC = ("solver", "solver_tseuler")


def log(msg):
    print(f"[step_bound {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def merge_ws(per_ws: dict) -> list:
    """Rounds of the worker's ``rates`` at several working sets -> rounds of kernel@ws -> GB/s, so
    that kernel_rounds picks the fastest of any kernel at any working set (a bound takes the most
    optimistic honest figure)."""
    labels = list(per_ws)
    out = []
    for r in range(len(per_ws[labels[0]])):
        out.append({kind: {f"{k} @ {lab}": v for lab in labels for k, v in per_ws[lab][r][kind].items()}
                    for kind in ("total", "read")})
    return out


def formats_engines(w, kinds, n, prefix):
    """A rounds() engine per format: select it, then n TS steps (and n bare products)."""
    def ts(kind):
        return lambda: (w("use", kind=kind), w("ts", steps=n))[1]

    def mult(kind):
        return lambda: (w("use", kind=kind), w("mult", n=n))[1]
    eng = {}
    for kind in kinds:
        eng[f"{prefix}ts {kind}"] = (ts(kind), "per_step_s")
        eng[f"{prefix}mult {kind}"] = (mult(kind), "per_mult_s")
    return eng


def bound_engines(w, cfg, prefix):
    return {f"{prefix}bound operator": (lambda: w("bound", min_time=cfg["kernel_min_s"]), "rates"),
            f"{prefix}bound big": (lambda: w("bound", ws=cfg["big_ws"], min_time=cfg["kernel_min_s"]), "rates")}


def formats_1() -> list:
    """FORMATS_1 without the AVX-512 products when the kernels were built without AVX-512."""
    variants = spmv.library()[1]
    return [k for k in FORMATS_1 if not k.endswith("_avx512") or "avx512" in variants]


def start_workers(cfg, overrides, baseline):
    """group -> (worker, formats): "1" and "2" ranks of this venv, "1b" 1 rank of the baseline venv."""
    groups = {"1": (Worker(overrides, ranks=1, extra=["--no-scipy"]), formats_1()),
              "2": (Worker(overrides, ranks=2), FORMATS_2)}
    if baseline:
        groups["1b"] = (Worker(overrides, ranks=1, extra=["--no-scipy"], python=baseline), FORMATS_2[2:])
    return groups


def measure(cfg, overrides, baseline=None):
    log(f"starting the workers ({cfg['per_side']} per side{', and the baseline build' if baseline else ''})")
    t0 = time.perf_counter()
    groups = start_workers(cfg, overrides, baseline)
    w1 = groups["1"][0]
    try:
        info = w1.ready
        log(f"  {info['rows']} rows, {info['nnz']} stored entries ({info['nnz_per_row']:.1f}/row), "
            f"{time.perf_counter() - t0:.0f} s")
        formats = {g: w("formats", kinds=kinds)["formats"] for g, (w, kinds) in groups.items()}
        builds = {g: w("build_info") for g, (w, _) in groups.items()}
        for g, (w, _) in groups.items():
            w("use", kind="aij")
            w("ts", steps=2)
            if g != "1b":
                w("bound", min_time=0.0, min_calls=1)
                w("bound", ws=cfg["big_ws"], min_time=0.0, min_calls=1)
        n = calibrate(lambda k: w1("ts", steps=k), target_s=cfg["segment_s"], minimum=2)
        engines = {}
        for g, (w, kinds) in groups.items():
            engines.update(formats_engines(w, kinds, n, f"{g}: "))
            if g != "1b":
                engines.update(bound_engines(w, cfg, f"{g}: "))
        log(f"  {len(engines)} engines, {n} steps per segment, {cfg['repeats']} rounds")
        load0 = load()
        res, cpu = rounds(engines, cfg["repeats"])
        load1 = load()
        agree, traffic, own_traffic = {}, {}, {}
        for g, (w, _) in groups.items():
            w("use", kind="aij")
            agree[g] = w("format_agreement", steps=cfg["agreement_steps"])
            if g != "1b":
                traffic[g] = w("traffic")             # TSEULER's step with PETSc's MatMult (and its AXPY)
                own_traffic[g] = {}
                for kind in OWN_STEP_TRAFFIC:         # the compiled product's steps: their own Vec passes
                    w("use", kind=kind)
                    own_traffic[g][kind] = w("traffic")
                w("use", kind="aij")
    finally:
        for w, _ in groups.values():
            w.close()
    traffic["1b"] = traffic["1"]                     # the same operator, the same bytes
    return {"info": info, "formats": formats, "builds": builds, "steps_per_segment": n, "rounds": res,
            "least_cpu_share": cpu, "load_average_before_after": [load0, load1], "agreement": agree,
            "traffic": traffic, "own_traffic": own_traffic}


def step_vec_bytes(traffic: dict) -> tuple:
    """(read, all) bytes a step moves besides its products: its logged Vec passes and the source
    the compiled product reads in its pass (worker.op_traffic)."""
    tr = traffic["total"]
    return (tr["ts_step_read_bytes"] - tr["matmult_read_bytes"], tr["ts_step_bytes"] - tr["matmult_bytes"])


def group_analysis(m, cfg, g):
    """One group's bandwidth (a baseline build is bounded by the 1-rank kernels of the same rounds),
    formats, bytes and ratios."""
    res, r = m["rounds"], "1" if g == "1b" else g
    big = "2.6 GB" if cfg["big_ws"] > 1e9 else f"{cfg['big_ws'] / 1e6:g} MB"
    bw = kernel_rounds(merge_ws({"operator ws": res[f"{r}: bound operator"], big: res[f"{r}: bound big"]}))
    vec_read, vec_all = step_vec_bytes(m["traffic"][g])              # TSEULER's step
    y_store = 8 * m["info"]["rows"]
    per = {}
    for kind, f in m["formats"][g].items():
        read = f["read_bytes"]
        vec_read, vec_all = step_vec_bytes(m["own_traffic"].get(g, {}).get(kind) or m["traffic"][g])
        ts, mult = res[f"{g}: ts {kind}"], res[f"{g}: mult {kind}"]
        per[kind] = {"label": LABEL[kind], "type": f["type"], "stored_entries": f["stored_entries"],
                     "read_bytes_terms": f["read_bytes_terms"], "matmult_read_bytes": read,
                     "step_read_bytes": read + vec_read, "ts_step_s": summary(ts), "mult_s": summary(mult),
                     "ts_vs_bound": versus_bound(ts, read + y_store + vec_all, bw, read + vec_read),
                     "mult_vs_bound": versus_bound(mult, read + y_store, bw, read),
                     "mult_effective_read_GBps": read / float(np.median(mult)) / 1e9,
                     "max_rel_diff_vs_aij": m["agreement"][g]["max_rel_diff"][kind],
                     **{k: f[k] for k in ("max_row_sum_change_W_per_K",) if k in f}}
    aij_bound = per["aij"]["ts_vs_bound"]["bound_s"]
    for f in per.values():
        f["ts_over_aij_bound"] = f["ts_step_s"]["median"] / aij_bound
    own = m["own_traffic"].get(g, {})
    return {"bandwidth": bw, "traffic": m["traffic"][g], "own_traffic": own, "formats": per,
            "vec_read_bytes_per_step": step_vec_bytes(m["traffic"][g])[0],
            "own_vec_read_bytes_per_step": {k: step_vec_bytes(t)[0] for k, t in own.items()},
            "build": m["builds"][g]}


def speedups(res, g, kinds, ref="1") -> dict:
    """Per format: the median time of group ``ref`` over group ``g``'s, and the per-round ratios."""
    out = {}
    for kind in kinds:
        a, b = np.array(res[f"{ref}: ts {kind}"]), np.array(res[f"{g}: ts {kind}"])
        out[kind] = {"median_ratio": float(np.median(a) / np.median(b)),
                     **{k: v for k, v in summary(a / b).items() if k != "values"}}
    return out


def targets(out) -> list:
    one = out["ranks"]["1"]["formats"]
    best = out["fastest_1_rank"]
    t = [{"target": f"1-rank step ({k.upper()}) / read bound <= {TARGET_RATIO}",
          "measured": one[k]["ts_vs_bound"]["median_ratio"], "met": one[k]["ts_vs_bound"]["median_ratio"] <= TARGET_RATIO}
         for k in ("solver", "aij", "sell")]
    t.append({"target": f"1-rank step, fastest format ({best}) / its own read bound <= {TARGET_RATIO}",
              "measured": one[best]["ts_vs_bound"]["median_ratio"],
              "met": one[best]["ts_vs_bound"]["median_ratio"] <= TARGET_RATIO})
    t += [{"target": f"2 ranks vs 1 ({k.upper()}) >= {TARGET_SPEEDUP}", "measured": s["median_ratio"],
           "met": s["median_ratio"] >= TARGET_SPEEDUP} for k, s in out["speedup_2_over_1"].items()]
    checks = [f[w]["best_ratio"] for g in out["ranks"].values() for f in g["formats"].values()
              for w in ("ts_vs_bound", "mult_vs_bound")]
    t.append({"target": "no kernel faster than its bound (best time / best bound >= 1)", "measured": min(checks),
              "met": min(checks) >= 1.0, "kind": "bound"})
    return t


def analyse(m, cfg):
    out = {"rows": m["info"]["rows"], "nnz": m["info"]["nnz"], "nnz_per_row": m["info"]["nnz_per_row"],
           "wall_particles": m["info"]["wall_particles"], "steps_per_segment": m["steps_per_segment"],
           "load_average_before_after": m["load_average_before_after"],
           "least_cpu_share": {k: v for k, v in m["least_cpu_share"].items() if v is not None},
           "last_level_cache": last_level_cache(),
           "ranks": {g: group_analysis(m, cfg, g) for g in m["formats"]}}
    out["speedup_2_over_1"] = speedups(m["rounds"], "2", FORMATS_2)
    if "1b" in m["formats"]:
        out["speedup_over_baseline_build"] = speedups(m["rounds"], "1", FORMATS_2[2:], ref="1b")
    out["bandwidth_2_over_1"] = (out["ranks"]["2"]["bandwidth"]["read"]["GBps"]["median"]
                                 / out["ranks"]["1"]["bandwidth"]["read"]["GBps"]["median"])
    one = out["ranks"]["1"]["formats"]
    out["fastest_1_rank"] = min(one, key=lambda k: one[k]["ts_step_s"]["median"])
    out["targets"] = targets(out)
    return out


def _r(vb):
    return f"{vb['median_ratio']:.3f} [{vb['min']:.3f} .. {vb['max']:.3f}]"


GROUP_TITLE = {"1": "1 rank", "2": "2 ranks", "1b": "1 rank, the baseline build"}


def table_group(a, g, steps) -> list:
    grp = a["ranks"][g]
    L = [f"## {GROUP_TITLE[g]}: the step in each storage format", "",
         f"PETSc {'.'.join(map(str, grp['build']['petsc_version']))} built with `{grp['build']['petsc_cc_flags']}`"
         + (" (bounded by the 1-rank kernels of the same rounds)." if g == "1b" else "."), "",
         "| format | stored entries | MB read per product | product ms | product read GB/s | "
         "product / bound | TS step ms | step / its read bound | step / AIJ's bound | "
         f"max rel diff of T vs AIJ ({steps} steps) |", "|" + "---|" * 10]
    for f in grp["formats"].values():
        L.append(f"| {f['label']} | {f['stored_entries']} | {f['matmult_read_bytes'] / 1e6:.1f} | "
                 f"{fmt(f['mult_s'], 1e3)} | {f['mult_effective_read_GBps']:.2f} | {_r(f['mult_vs_bound'])} | "
                 f"{fmt(f['ts_step_s'], 1e3)} | {_r(f['ts_vs_bound'])} | {f['ts_over_aij_bound']:.3f} | "
                 f"{f['max_rel_diff_vs_aij']:.1e} |")
    return L + [""]


def table(res) -> str:
    a = res["analysis"]
    base = "1b" in a["ranks"]
    L = [f"# The explicit step against its read-bandwidth bound ({a['rows']} rows)", "",
         f"{res['machine']['date']}; `{res['command']}`; median [min .. max] of {res['config']['repeats']} "
         f"rounds, every engine timed in turns in the same run ({a['steps_per_segment']} steps or products per "
         f"segment); load average before/after {a['load_average_before_after']} on a shared 2-core machine.", "",
         f"Operator: {a['nnz']} stored entries ({a['nnz_per_row']:.1f} per row), the default operator "
         f"({', '.join(DEFAULT_OPERATOR)}).", "",
         "## Read bandwidth (compiled kernels, same rounds)", "",
         "| processes | fastest reader | read GB/s | fastest kernel (all bytes) | GB/s |", "|---|---|---|---|---|"]
    for r in ("1", "2"):
        bw = a["ranks"][r]["bandwidth"]
        L.append(f"| {r} | {bw['read']['defining_kernel']} | {fmt(bw['read']['GBps'])} | "
                 f"{bw['defining_kernel']} | {fmt(bw['GBps'])} |")
    L += ["", "Working sets: the operator's own footprint (values, indices, offsets, x, y) and "
          f"{res['config']['big_ws'] / 1e9:g} GB (all processes together), above the "
          f"{(a['last_level_cache'] or {}).get('bytes', 0) / 2 ** 20:.0f} MiB last-level cache the "
          "machine reports; the bound takes the fastest read rate of any kernel at either.", ""]
    for g in a["ranks"]:
        L += table_group(a, g, res["config"]["agreement_steps"])
    L += ["## 2 ranks against 1" + (", this build against the baseline" if base else ""), "",
          "| format | 2 ranks / 1 rank: speed-up [min .. max of per-round ratios] |"
          + (" this build / baseline build, 1 rank |" if base else ""), "|---|---|" + ("---|" if base else "")]
    for kind, s in a["speedup_2_over_1"].items():
        b = a.get("speedup_over_baseline_build", {}).get(kind)
        L.append(f"| {LABEL[kind]} | {s['median_ratio']:.2f} [{s['min']:.2f} .. {s['max']:.2f}] |"
                 + (f" {b['median_ratio']:.2f} [{b['min']:.2f} .. {b['max']:.2f}] |" if b else ""))
    L += ["", f"Read bandwidth 2 processes / 1: {a['bandwidth_2_over_1']:.2f}. Least share of a core during a "
          "timed segment: " + ", ".join(f"{k} {v:.2f}" for k, v in a["least_cpu_share"].items()) + ".", "",
          "Bytes read: values 8 (float: 4) + column index 4 per stored entry (SELL: padding included), "
          "4 per row offset (SELL: per slice of 8 rows), x 8 and y's write-allocate 8 per row, the float "
          "form's double diagonal and M^-1 16 per row, on 2 ranks the off-diagonal block's offsets and "
          "the ghosts; a step adds its Vec reads from PETSc's event log and the source its product reads "
          f"(on 1 rank: {a['ranks']['1']['vec_read_bytes_per_step'] / 1e6:.1f} MB in TSEULER's step with "
          "PETSc's MatMult, " + ", ".join(f"{v / 1e6:.1f} MB with {LABEL[k][0].lower()}{LABEL[k][1:]}"
                                          for k, v in a['ranks']['1']['own_vec_read_bytes_per_step'].items())
          + "). "
          "'AIJ's bound': the step's "
          "time over the AIJ step's bound (a format that reads fewer bytes can go below 1).", "",
          "## Targets", "", "| target | measured | met |", "|---|---|---|"]
    for t in a["targets"]:
        L.append(f"| {t['target']} | {t['measured']:.3f} | {'yes' if t['met'] else '**no**'} |")
    return "\n".join(L) + f"\n\nWall time {res['elapsed_s']:.0f} s.\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.performance.step_bound",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a small case, 2 rounds (a smoke test)")
    ap.add_argument("--per-side", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--wait-quiet", type=float, default=None, metavar="SECONDS",
                    help="wait up to SECONDS for the load average to drop below 1.5 (default 300, quick 0)")
    ap.add_argument("--baseline-python", default=None, metavar="PYTHON",
                    help="also time AIJ and SELL on 1 rank with another venv's PETSc build (its python), "
                         "in the same rounds (e.g. a portable -O3 build against this -march=native one)")
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    for key in ("per_side", "repeats"):
        if getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    overrides = [f"particles.per_side={cfg['per_side']}", *DEFAULT_OPERATOR]
    t0 = time.perf_counter()
    wait_quiet(args.wait_quiet if args.wait_quiet is not None else (0 if args.quick else 300), "step_bound", 1.5)
    m = measure(cfg, overrides, args.baseline_python)
    command = "python -m benchmarks.performance.step_bound" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:]))
    res = {"quick": args.quick, "config": cfg, "overrides": overrides, "command": command,
           "analysis": analyse(m, cfg), "machine": machine()}
    res["elapsed_s"] = time.perf_counter() - t0
    record("step_bound_quick" if args.quick else "step_bound", res, table(res), results=args.results)
    failed = [t for t in res["analysis"]["targets"] if not t["met"] and t.get("kind") == "bound"]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
