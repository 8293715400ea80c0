"""The performance suite (issues 7 and 11): memory bandwidth, the explicit step against its
bandwidth bound, PETSc TS against a plain scipy loop and against PySPH, set-up cost and its
growth, the 1e6-particle run (wall time, peak memory per rank), 1 rank against 2.

    python -m benchmarks [--quick] [--results DIR]

Every figure is the median of repeats with its min/max.  Comparisons are taken side by side:
the engines being compared live in worker processes (benchmarks.performance.worker) that are alive at the
same time and are timed in turns, round after round (the order rotating), so a change in the
machine's load affects each alike.  The bandwidth that sets a bound is measured in the same
worker, in the same rounds, as the step it bounds, by compiled kernels (C sum, dot, 4-stream
sum, copy, triad and PETSc's Vec dot, norms, AXPY: benchmarks.performance.bandwidth) over the operator's own
working set, so that an operator that fits in the last-level cache gets a cache-level bound.

The bound of a kernel (MatMult, TS step) = the bytes it moves, counted as a lower bound
(worker.Worker._matmult_traffic, worker.VEC_OP_BYTES), / the fastest bandwidth any of those
kernels reached.  Both modes exit with status 1 if any measured kernel (TS step, MatMult, the
scipy loop, on 1 or 2 ranks) ran faster than its bound: its best time below the bytes / the
best bandwidth seen, which would mean the bound is wrong.  Quick mode (small sizes, < 2
minutes) also exits 1 if the explicit step is more than GUARD_RATIO times its bound, or if an
engine's temperatures disagree with the TS ones by more than 1e-10 relative: a regression
guard, not a test of the full targets.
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

import numpy as np

from .bandwidth import KERNELS, last_level_cache, summary
from .client import Worker
from ..common import MPIEXEC, RESULTS, ROOT, machine

H15 = "sph.h_ratio=1.5"
# the operator users run by default (sph.method = "accurate" on a cuboid), stated in full
DEFAULT_OPERATOR = [H15, "sph.surface_treatment='mirror'", "sph.laplacian='fourth_order'"]
# PySPH's equation (pysph_equations.py) is the plain SPH sum: the comparison uses that operator
PLAIN_OPERATOR = [H15, "sph.surface_treatment='none'", "sph.laplacian='standard'"]

FULL = {
    "repeats": 7,
    # working sets of the machine's bandwidth table (all processes together): L2-sized, inside
    # the reported 480 MiB last-level cache, and well above it
    "bandwidth_ws": [1e6, 16e6, 76e6, 256e6, 1.3e9, 2.6e9],
    "bandwidth_repeats": 5,
    "kernel_min_s": 0.2,                    # each bandwidth kernel: calls for at least this long
    "segment_s": 1.5,                       # target length of one timed segment
    "step_cases": {"51x51x26": ("static-cuboid", ["particles.per_side=51", *DEFAULT_OPERATOR]),
                   "126x126x63 (1e6)": ("static-cuboid", ["particles.per_side=126", *DEFAULT_OPERATOR]),
                   "moving beam 112x31x16": ("moving-cuboid", ["particles.per_side=31", *DEFAULT_OPERATOR])},
    "pysph_case": ("31x31x16", ["particles.per_side=31", *PLAIN_OPERATOR]),
    "pysph_integrators": ("evaluator", "evaluator_rebin", "static", "default"),
    "agreement_steps": 40,
    "setup_sizes": {"1e4": 27, "1e5": 58, "1e6": 126},
    "setup_repeats": 5,
    "ranks_case": "126x126x63 (1e6)",
    "run_1e6": ["particles.per_side=126", *DEFAULT_OPERATOR, "run.end_tau=1"],
    "run_repeats": 3,
}
QUICK = {
    "repeats": 5,
    "bandwidth_ws": [6e8],                  # above the 480 MiB last-level cache, half the time of 1.3e9
    "bandwidth_repeats": 2,
    "kernel_min_s": 0.05,
    "segment_s": 0.25,
    "step_cases": {"41x41x21": ("static-cuboid", ["particles.per_side=41", *DEFAULT_OPERATOR])},
    "pysph_case": ("17x17x9", ["particles.per_side=17", *PLAIN_OPERATOR]),
    "pysph_integrators": ("evaluator",),
    "agreement_steps": 10,
    "setup_sizes": {"1e3": 12, "3e3": 18, "1e4": 27},
    "setup_repeats": 3,
    "ranks_case": "41x41x21",
    "run_1e6": None,
    "run_repeats": 0,
}
# The quick case (41 per side, 42 MB) fits in the last-level cache, so its bound is a cache-level
# one, and a cache-resident step is the noisiest to time on a shared machine (a neighbour's
# process shares that cache): two quick runs on a lightly loaded machine put its step at 2.7
# and 4.7 times its bound.  The guard leaves room for that noise, so it catches a step that got
# several times slower, not a small regression (the full run's ratios are the measurement).
GUARD_RATIO = 10.0       # quick mode: the in-cache 41 x 41 x 21 step measured 2.7 ... 4.7 x its bound (noisy); a gross regression guard
AGREEMENT_TOL = 1e-10


def log(msg):
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _fastest(per_round: list) -> dict:
    """Rounds of kernel -> GB/s: each kernel's summary, the kernel with the highest median
    (it defines the bound: a bound takes the most optimistic honest figure), the fastest of each
    round and the best of all."""
    ks = {k: summary([r[k] for r in per_round]) for k in per_round[0]}
    fastest = max(ks, key=lambda k: ks[k]["median"])
    per_round_max = [max(r.values()) for r in per_round]
    return {"kernels_GBps": ks, "defining_kernel": fastest, "GBps": ks[fastest],
            "per_round_fastest_GBps": per_round_max, "best_GBps": max(per_round_max)}


def kernel_rounds(per_round: list) -> dict:
    """The bandwidth kernels over the rounds (each round: the worker's ``rates``: kernel -> GB/s
    of its best call, all its bytes ("total") and its reads alone ("read"))."""
    return {**_fastest([r["total"] for r in per_round]), "read": _fastest([r["read"] for r in per_round])}


def _ceiling(nbytes, read_bytes, total_GBps, read_GBps):
    """The time no kernel can beat: all its bytes at the fastest rate any kernel moved bytes, and its
    reads at the fastest rate any kernel read (one core's reads are capped apart from its writes: a
    kernel that reads and writes, AXPY, moves more bytes/s than one that only reads)."""
    t = np.asarray(nbytes / (np.asarray(total_GBps) * 1e9))
    if read_bytes is not None:
        t = np.maximum(t, read_bytes / (np.asarray(read_GBps) * 1e9))
    return t


def versus_bound(times, nbytes: float, bw: dict, read_bytes: float | None = None) -> dict:
    """A kernel's per-round times against its bound, the larger of two measured ceilings (_ceiling):
    bytes / the fastest bandwidth of any kernel, read bytes / the fastest read rate of any kernel, in
    the same rounds.  median_ratio: ratio of the medians; min/max: of the per-round ratios;
    best_ratio: the kernel's best time / the bound from the best rates of any round.  best_ratio < 1
    means the kernel beat its bound: then the bound is wrong.  all_bytes_ratio (informative): against
    the all-bytes ceiling alone."""
    t = np.asarray(times, dtype=float)
    rd = bw["read"]
    bound = float(_ceiling(nbytes, read_bytes, bw["GBps"]["median"], rd["GBps"]["median"]))
    best_bound = float(_ceiling(nbytes, read_bytes, bw["best_GBps"], rd["best_GBps"]))
    per_round = t / _ceiling(nbytes, read_bytes, bw["per_round_fastest_GBps"], rd["per_round_fastest_GBps"])
    best_ratio = float(t.min() / best_bound)
    all_bytes = nbytes / (bw["GBps"]["median"] * 1e9)
    binding = ("reads" if read_bytes is not None and read_bytes / (rd["GBps"]["median"] * 1e9) >= all_bytes
               else "all bytes")
    out = {"bytes": nbytes, "read_bytes": read_bytes, "bound_s": bound, "best_bound_s": best_bound,
           "binding_ceiling": binding,
           "median_ratio": float(np.median(t)) / bound, "min": float(per_round.min()),
           "max": float(per_round.max()), "per_round": per_round.tolist(),
           "best_ratio": best_ratio, "beats_bound": best_ratio < 1.0,
           "all_bytes_ratio": float(np.median(t)) / all_bytes,
           "effective_GBps": nbytes / float(np.median(t)) / 1e9}
    return out


def traffic_of(w) -> dict:
    """The worker's byte counts (worker.Worker.op_traffic), without the reply's envelope."""
    return {k: v for k, v in w("traffic").items() if k not in ("ok", "op")}


def bound_engine(w, cfg, ws=None):
    """A rounds() engine: every bandwidth kernel in worker ``w`` at working set ``ws`` (default:
    the operator's own, per rank)."""
    return (lambda: w("bound", ws=ws, min_time=cfg["kernel_min_s"]), "rates")


def calibrate(call, est_steps=2, target_s=1.0, minimum=3, maximum=100000):
    """Steps per segment so that one segment takes about target_s."""
    r = call(est_steps)
    per = max(r["time_s"] / est_steps, 1e-9)
    return int(min(maximum, max(minimum, round(target_s / per))))


def rounds(engines: dict, repeats: int):
    """engines: name -> (callable() -> worker reply, key of the value).  Run them in turns,
    rotating the order each round.  Returns (name -> values, name -> least CPU share of a rank)."""
    names = list(engines)
    out = {n: [] for n in names}
    cpu = {n: [] for n in names}
    for r in range(repeats):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            call, key = engines[name]
            reply = call()
            out[name].append(reply[key])
            if "cpu_fraction_min" in reply:
                cpu[name].append(reply["cpu_fraction_min"])
    return out, {n: (min(v) if v else None) for n, v in cpu.items()}


def load():
    return [round(x, 2) for x in os.getloadavg()]


WAITS = []


def wait_quiet(max_s: float, label: str, threshold: float = 2.5):
    """On a shared machine, wait (up to max_s) for the 1-minute load average to drop below
    ``threshold`` before a timed section; what was waited for is recorded."""
    t0 = time.perf_counter()
    while max_s > 0 and os.getloadavg()[0] >= threshold and time.perf_counter() - t0 < max_s:
        time.sleep(10)
    WAITS.append({"section": label, "waited_s": round(time.perf_counter() - t0, 1), "load": load()})


def fmt(s, scale=1.0, digits=3, unit=""):
    """median [min .. max] of a summary dict."""
    if s is None:
        return "-"
    return (f"{s['median'] * scale:.{digits}g}{unit} [{s['min'] * scale:.{digits}g} .. "
            f"{s['max'] * scale:.{digits}g}]")


# ---------------------------------------------------------------------------------------------
# sections

def section_bandwidth(cfg):
    """The machine's bandwidth: every kernel on 1 process and on 2 processes at once (a 1-rank
    and a 2-rank worker, alive together, in turns) at each working set (all processes
    together; a 2-process working set is split between them)."""
    sizes, reps = cfg["bandwidth_ws"], cfg["bandwidth_repeats"]
    log(f"bandwidth: {len(KERNELS)} compiled kernels at {', '.join(f'{x / 1e6:g}' for x in sizes)} MB, "
        f"1 and 2 processes, {reps} rounds")
    ws = {1: Worker([], ranks=1, extra=["--no-build"]), 2: Worker([], ranks=2, extra=["--no-build"])}
    out = {"working_sets_bytes": sizes, "rounds": reps, "kernels": KERNELS, "sizes": {},
           "last_level_cache": last_level_cache()}
    try:
        for size in sizes:
            first = {r: w("bound", ws=size, min_time=0.0, min_calls=1) for r, w in ws.items()}  # allocate
            res, _ = rounds({r: bound_engine(w, cfg, ws=size) for r, w in ws.items()}, reps)
            entry = {}
            for r in ws:
                entry[f"{r}_process{'es' if r > 1 else ''}"] = {
                    **kernel_rounds(res[r]), "ws_bytes_total": first[r]["ws_bytes_total"]}
            out["sizes"][f"{size:g}"] = entry
            one, two = entry["1_process"], entry["2_processes"]
            log(f"  {size / 1e6:g} MB: 1 process {one['defining_kernel']} {fmt(one['GBps'], unit=' GB/s')}; "
                f"2 processes {two['defining_kernel']} {fmt(two['GBps'], unit=' GB/s')}")
        out["build"] = first[1]["build"]
    finally:
        for w in ws.values():
            w.close()
    return out


def _calibrated_engines(w, cfg, moving):
    """The timed engines of a 1-rank step case, each calibrated to a segment of cfg['segment_s']."""
    seg = cfg["segment_s"]
    w("ts", steps=2)                                      # warm-up
    n_ts = calibrate(lambda n: w("ts", steps=n), target_s=seg)
    n_mult = calibrate(lambda n: w("mult", n=n), target_s=seg)
    engines = {"bound": bound_engine(w, cfg),
               "ts_step_s": (lambda: w("ts", steps=n_ts), "per_step_s"),
               "mult_s": (lambda: w("mult", n=n_mult), "per_mult_s")}
    steps = {"ts": n_ts, "mult": n_mult, "scipy": None}
    if not moving:
        n_sp = calibrate(lambda n: w("scipy", steps=n), target_s=seg)
        engines["scipy_step_s"] = (lambda: w("scipy", steps=n_sp), "per_step_s")
        w("lexmult", n=1)                                  # builds the renumbered copy
        engines["mult_lex_s"] = (lambda: w("lexmult", n=n_mult), "per_mult_s")
        steps["scipy"] = n_sp
    w("bound", min_time=0.0, min_calls=1)                  # allocates the kernels' buffer
    return engines, steps


def _fits_cache(nbytes):
    llc = last_level_cache()
    return None if llc is None else bool(nbytes < llc["bytes"])


# what each timed engine moves: a TS step its MatMult and Vec passes; the others one MatMult
# (the scipy loop's numpy vector passes are not counted: a lower bound on its bytes)
BYTES_OF = {"ts_step_s": "ts_step", "mult_s": "matmult", "mult_lex_s": "matmult", "scipy_step_s": "matmult"}


def step_case(name, spec, cfg, workers_keep=None):
    """1 rank: TS step, bare MatMult, scipy loop, the bandwidth kernels, in turns; then
    agreement and the byte counts.  A moving beam's source changes every step (the pre-step
    hook recomputes it), so no scipy loop there."""
    case, overrides = spec
    log(f"step vs bound: {name}: starting the 1-rank worker")
    t0 = time.perf_counter()
    w = Worker(overrides, ranks=1, case=case)
    info = w.ready
    moving = info.get("moving_source", False)
    log(f"  {info['rows']} rows, {info['nnz']} stored entries ({info['nnz_per_row']:.1f}/row), "
        f"built in {time.perf_counter() - t0:.1f} s")
    engines, steps = _calibrated_engines(w, cfg, moving)
    load0 = load()
    res, cpu = rounds(engines, cfg["repeats"])
    k = cfg["agreement_steps"]
    cmp_ = {"T_max": None}
    if not moving:
        w("reset")
        w("ts", steps=k)
        w("scipy", steps=k)
        cmp_ = w("compare")
    mem = w("mem")
    traffic = traffic_of(w)                              # after the timings: it starts PETSc's log
    if workers_keep is not None:
        workers_keep[name] = w
    else:
        w.close()
    tot = traffic["total"]
    bw = kernel_rounds(res.pop("bound"))
    out = {"case": case, "overrides": overrides, "moving_source": moving, "rows": info["rows"],
           "wall_particles": info["wall_particles"], "nnz": info["nnz"], "nnz_per_row": info["nnz_per_row"],
           "dt": info["dt"], "matmult_bytes": tot["matmult_bytes"], "ts_step_bytes": tot["ts_step_bytes"],
           "footprint_bytes": tot["footprint_bytes"], "traffic": traffic, "bandwidth": bw,
           "fits_last_level_cache": _fits_cache(tot["footprint_bytes"]),
           "steps_per_segment": steps, "worker_setup_timings_s": info["setup_timings_s"],
           "worker_memory": mem["per_rank"], "load_average_before_after": [load0, load()],
           "least_cpu_share": cpu, "vs_bound": {}}
    for key, vals in res.items():
        out[key] = summary(vals)
        what = BYTES_OF[key]
        out["vs_bound"][key] = versus_bound(vals, tot[f"{what}_bytes"], bw, tot[f"{what}_read_bytes"])
    out["scipy_over_ts"] = (out["scipy_step_s"]["median"] / out["ts_step_s"]["median"]
                            if not moving else None)
    out["agreement"] = {"steps": k, "ts_vs_scipy_max_rel_diff": cmp_.get("scipy_max_rel_diff"),
                        "same_steps": cmp_.get("scipy_same_steps"), "T_max_K": cmp_["T_max"]}
    vb = out["vs_bound"]
    log(f"  TS step {fmt(out['ts_step_s'], 1e3, unit=' ms')}, mult {fmt(out['mult_s'], 1e3, unit=' ms')}, "
        f"scipy {fmt(out.get('scipy_step_s'), 1e3, unit=' ms')}; {bw['defining_kernel']} "
        f"{fmt(bw['GBps'], unit=' GB/s')} over {tot['footprint_bytes'] / 1e6:.1f} MB; TS bound "
        f"{vb['ts_step_s']['bound_s'] * 1e3:.3g} ms, TS/bound {vb['ts_step_s']['median_ratio']:.3f}, "
        f"MatMult/bound {vb['mult_s']['median_ratio']:.3f}")
    return out


def _pysph_rounds(w, cfg):
    """Build each PySPH path, then time ours, each path and the bandwidth kernels in turns."""
    inits = {}
    for kind in cfg["pysph_integrators"]:
        t0 = time.perf_counter()
        inits[kind] = w("pysph_init", integrator=kind)
        log(f"  PySPH '{kind}' built (code generation + compile + neighbours) in "
            f"{time.perf_counter() - t0:.1f} s")
    seg = cfg["segment_s"]
    w("ts", steps=2)
    n_ts = calibrate(lambda n: w("ts", steps=n), target_s=seg)
    engines = {"ts_step_s": (lambda: w("ts", steps=n_ts), "per_step_s"), "bound": bound_engine(w, cfg)}
    n_p = {}
    for kind in cfg["pysph_integrators"]:
        n_p[kind] = calibrate(lambda n, kind=kind: w("pysph", steps=n, integrator=kind),
                              est_steps=1, target_s=seg, minimum=2)
        engines[f"pysph_{kind}_step_s"] = (lambda kind=kind: w("pysph", steps=n_p[kind],
                                                               integrator=kind), "per_step_s")
    w("bound", min_time=0.0, min_calls=1)
    res, _ = rounds(engines, cfg["repeats"])
    return inits, res, {"ts": n_ts, **{f"pysph_{k}": v for k, v in n_p.items()}}


def section_pysph(cfg):
    """Ours against each PySPH path on the same particles, 1 process each, in turns; then the
    temperatures after the same steps."""
    name, overrides = cfg["pysph_case"]
    from . import pysph_engine
    if not pysph_engine.available():
        reason = (f"PySPH is not importable in this environment ({pysph_engine.IMPORT_ERROR}); "
                  "install it with `.venv/bin/pip install pysph` (PyPI 1.0b2; it builds from source "
                  "with Cython, needs a C compiler)")
        log(f"pysph: skipped: {reason}")
        return {"skipped": reason}
    log(f"pysph: {name}: starting the worker")
    w = Worker(overrides, ranks=1, extra=["--no-scipy"])
    info = w.ready
    out = {"case": name, "overrides": overrides, "solid_particles": info["rows"],
           "wall_particles": info["wall_particles"], "dt": info["dt"], "integrators": {}}
    try:
        load0 = load()
        inits, res, out["steps_per_segment"] = _pysph_rounds(w, cfg)
        out["load_average_before_after"] = [load0, load()]
        traffic = traffic_of(w)
        w("reset")
        k = cfg["agreement_steps"]
        w("ts", steps=k)
        for kind in cfg["pysph_integrators"]:
            w("pysph", steps=k, integrator=kind)
        cmp_ = w("compare")
    finally:
        w.close()
    out["ts_step_s"] = summary(res["ts_step_s"])
    out["bandwidth"] = kernel_rounds(res["bound"])
    out["footprint_bytes"] = traffic["total"]["footprint_bytes"]
    tot = traffic["total"]
    out["vs_bound"] = versus_bound(res["ts_step_s"], tot["ts_step_bytes"], out["bandwidth"], tot["ts_step_read_bytes"])
    for kind in cfg["pysph_integrators"]:
        s = summary(res[f"pysph_{kind}_step_s"])
        per_round = np.array(res[f"pysph_{kind}_step_s"]) / np.array(res["ts_step_s"])
        out["integrators"][kind] = {
            "init": inits[kind], "step_s": s,
            "speedup_of_ts": {"median_ratio": s["median"] / out["ts_step_s"]["median"],
                              **{k2: v for k2, v in summary(per_round).items() if k2 != "values"}},
            "agreement_steps": k,
            "max_rel_diff": cmp_[f"pysph_{kind}_max_rel_diff"],
            "max_pointwise_rel_diff": cmp_[f"pysph_{kind}_max_pointwise_rel_diff"],
            "same_steps": cmp_[f"pysph_{kind}_same_steps"]}
        log(f"  PySPH {kind}: {fmt(s, 1e3, unit=' ms')}/step, ours {fmt(out['ts_step_s'], 1e3, unit=' ms')}"
            f" -> {s['median'] / out['ts_step_s']['median']:.1f}x; max rel diff "
            f"{cmp_[f'pysph_{kind}_max_rel_diff']:.2e} after {k} steps")
    out["T_max_K"] = cmp_["T_max"]
    return out


def section_setup(cfg):
    """Set-up phases for each size, 1 and 2 ranks: both workers alive, timed in turns."""
    out = {"sizes": {}, "repeats": cfg["setup_repeats"]}
    for label, per_side in cfg["setup_sizes"].items():
        overrides = [f"particles.per_side={per_side}", *DEFAULT_OPERATOR]
        log(f"set-up: {label} ({per_side} per side), 1 and 2 ranks, {cfg['setup_repeats']} rounds")
        ws = {}
        try:
            for r in (1, 2):
                ws[r] = Worker(overrides, ranks=r, extra=["--no-build"])
            if per_side < 100:                                   # warm-up (first touch); the
                ws[1]("setup")                                   # 1e6 size is long enough
                ws[2]("setup")                                   # without one
            load0 = load()
            samples, _ = rounds({r: (lambda r=r: {"v": ws[r]("setup")}, "v") for r in ws},
                                cfg["setup_repeats"])
            n = ws[1]("size_info")
        finally:
            for w in ws.values():
                w.close()
        entry = {"per_side": per_side, "particles": n["rows"], "wall_particles": n["wall_particles"],
                 "ranks": {}, "load_average_before_after": [load0, load()]}
        for r, lst in samples.items():
            phases = {}
            for key in lst[0]:
                if key in ("ok", "op"):
                    continue
                phases[key] = summary([d[key] for d in lst])
            entry["ranks"][r] = phases
            log(f"  {r} rank(s): set-up {fmt(phases['setup'], unit=' s')} "
                f"(operator: pairs, rows and PETSc assembly {phases['operator']['median']:.3g} s), stability bound "
                f"{phases['stability_bound']['median']:.3g} s")
        out["sizes"][label] = entry
    # growth exponents: log-log least-squares slope of the median times against particles
    n = np.array([e["particles"] for e in out["sizes"].values()], dtype=float)
    out["growth_exponent"] = {}
    for r in (1, 2):
        out["growth_exponent"][r] = {}
        for key in ("setup", "operator", "particles", "partition"):
            t = np.array([e["ranks"][r][key]["median"] for e in out["sizes"].values()])
            if np.all(t > 0):
                out["growth_exponent"][r][key] = float(np.polyfit(np.log(n), np.log(t), 1)[0])
        t = np.array([e["ranks"][r]["setup"]["median"] + e["ranks"][r]["stability_bound"]["median"]
                      for e in out["sizes"].values()])
        out["growth_exponent"][r]["setup_plus_stability_bound"] = float(
            np.polyfit(np.log(n), np.log(t), 1)[0])
    log(f"  growth exponent of set-up: 1 rank {out['growth_exponent'][1]['setup']:.3f}, "
        f"2 ranks {out['growth_exponent'][2]['setup']:.3f}")
    return out


def section_ranks(cfg, name, overrides, w1=None):
    """The step loop on 1 rank and on 2 ranks, both workers alive, in turns, with the bandwidth
    kernels of each (1 process; 2 processes at once, each over its own part of the operator)."""
    log(f"1 rank vs 2 ranks: {name}")
    w1 = w1 or Worker(overrides, ranks=1, extra=["--no-scipy"])
    w2 = Worker(overrides, ranks=2)
    try:
        seg = cfg["segment_s"]
        w2("ts", steps=2)
        w1("ts", steps=2)
        n = calibrate(lambda k: w1("ts", steps=k), target_s=seg)
        w2("bound", min_time=0.0, min_calls=1)
        w1("bound", min_time=0.0, min_calls=1)
        load0 = load()
        res, cpu = rounds({
            "ts_1rank_step_s": (lambda: w1("ts", steps=n), "per_step_s"),
            "ts_2ranks_step_s": (lambda: w2("ts", steps=n), "per_step_s"),
            "mult_2ranks_s": (lambda: w2("mult", n=n), "per_mult_s"),
            "bound_1proc": bound_engine(w1, cfg),
            "bound_2proc": bound_engine(w2, cfg),
        }, cfg["repeats"])
        load1 = load()
        w1("reset")
        w2("reset")
        k = cfg["agreement_steps"]
        w1("ts", steps=k)
        w2("ts", steps=k)
        with tempfile.TemporaryDirectory() as tmp:
            w1("save_T", path=f"{tmp}/T1.npy")
            w2("save_T", path=f"{tmp}/T2.npy")
            T1, T2 = np.load(f"{tmp}/T1.npy"), np.load(f"{tmp}/T2.npy")
        tr = {1: traffic_of(w1)["total"], 2: traffic_of(w2)}
    finally:
        w1.close()                      # also when handed over by the step section: done with it
        w2.close()
    bw = {1: kernel_rounds(res.pop("bound_1proc")), 2: kernel_rounds(res.pop("bound_2proc"))}
    out = {"case": name, "steps_per_segment": n, "load_average_before_after": [load0, load1],
           "least_cpu_share": {k2: v for k2, v in cpu.items() if not k2.startswith("bound")},
           "bandwidth_1proc": bw[1], "bandwidth_2proc": bw[2], "traffic_2ranks": tr[2],
           "ts_step_bytes_1rank": tr[1]["ts_step_bytes"], "ts_step_bytes_2ranks": tr[2]["total"]["ts_step_bytes"],
           "matmult_bytes_2ranks": tr[2]["total"]["matmult_bytes"]}
    for key, vals in res.items():
        out[key] = summary(vals)
    per_round = np.array(res["ts_1rank_step_s"]) / np.array(res["ts_2ranks_step_s"])
    out["speedup_2_over_1"] = {"median_ratio": out["ts_1rank_step_s"]["median"] / out["ts_2ranks_step_s"]["median"],
                               **{k2: v for k2, v in summary(per_round).items() if k2 != "values"}}
    out["bandwidth_2_over_1"] = bw[2]["GBps"]["median"] / bw[1]["GBps"]["median"]
    out["vs_bound"] = {
        "ts_1rank_step_s": versus_bound(res["ts_1rank_step_s"], tr[1]["ts_step_bytes"], bw[1],
                                        tr[1]["ts_step_read_bytes"]),
        "ts_2ranks_step_s": versus_bound(res["ts_2ranks_step_s"], out["ts_step_bytes_2ranks"], bw[2],
                                         tr[2]["total"]["ts_step_read_bytes"]),
        "mult_2ranks_s": versus_bound(res["mult_2ranks_s"], out["matmult_bytes_2ranks"], bw[2],
                                      tr[2]["total"]["matmult_read_bytes"])}
    out["agreement_1_vs_2_ranks"] = {"steps": k, "max_rel_diff": float(np.max(np.abs(T1 - T2))
                                                                        / max(np.max(np.abs(T1)), 1e-300))}
    log(f"  1 rank {fmt(out['ts_1rank_step_s'], 1e3, unit=' ms')}, 2 ranks "
        f"{fmt(out['ts_2ranks_step_s'], 1e3, unit=' ms')}: speed-up {out['speedup_2_over_1']['median_ratio']:.2f}; "
        f"2-rank step / 2-process bound {out['vs_bound']['ts_2ranks_step_s']['median_ratio']:.3f}")
    return out


def section_run(cfg):
    """The whole 1e6-particle run to tau = 1 on 2 ranks (solver.run), wall time and memory."""
    overrides = cfg["run_1e6"]
    runs = []
    for r in range(cfg["run_repeats"]):
        log(f"1e6 run to tau = 1 on 2 ranks: {r + 1}/{cfg['run_repeats']}")
        cmd = [str(MPIEXEC), "-n", "2", sys.executable, "-m", "benchmarks.performance.run_driver"]
        for o in overrides:
            cmd += ["--set", o]
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("@@ ")]
        if proc.returncode != 0 or not lines:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
        res = json.loads(lines[-1][3:])
        runs.append(res)
        peaks = [m["peak_kib"] / 2 ** 20 for m in res["memory_per_rank"]]
        log(f"  wall {res['wall_s']:.1f} s, {res['steps']} steps, solve {res['timings_s']['solve']:.1f} s, "
            f"peak memory per rank {', '.join(f'{p:.2f}' for p in peaks)} GiB")
    if not runs:
        return None
    out = {"overrides": overrides, "ranks": 2, "particles": runs[0]["particles"],
           "wall_particles": runs[0]["wall_particles"], "steps": runs[0]["steps"], "dt": runs[0]["dt"],
           "wall_s": summary([r["wall_s"] for r in runs]),
           "solve_s": summary([r["timings_s"]["solve"] for r in runs]),
           "solve_per_step_s": summary([r["timings_s"]["solve"] / r["steps"] for r in runs]),
           "summary_timings_s": {k: summary([r["timings_s"][k] for r in runs]) for k in runs[0]["timings_s"]},
           "peak_GiB_per_rank": [summary([r["memory_per_rank"][i]["peak_kib"] / 2 ** 20 for r in runs])
                                 for i in range(2)],
           "peak_GiB_sum": summary([sum(m["peak_kib"] for m in r["memory_per_rank"]) / 2 ** 20 for r in runs]),
           "start_GiB_per_rank": [m["peak_kib"] / 2 ** 20 for m in runs[0]["memory_at_start"]],
           "error_vs_analytic_max_pct": runs[0]["error_vs_analytic_max"], "runs": runs}
    return out


# ---------------------------------------------------------------------------------------------
# targets and the table

ENGINE_LABEL = {"ts_step_s": "TS step", "mult_s": "MatMult", "mult_lex_s": "MatMult (lexicographic order)",
                "scipy_step_s": "scipy loop", "ts_1rank_step_s": "TS step, 1 rank",
                "ts_2ranks_step_s": "TS step, 2 ranks", "mult_2ranks_s": "MatMult, 2 ranks"}


def bound_checks(res):
    """(label, versus_bound entry) of every measured kernel that has a bound."""
    for name, c in (res.get("step_vs_bound") or {}).items():
        for key, vb in c["vs_bound"].items():
            yield f"{ENGINE_LABEL[key]} ({name}{', 1 rank' if 'rank' not in ENGINE_LABEL[key] else ''})", vb
    rk = res.get("ranks")
    if rk:
        for key, vb in rk["vs_bound"].items():
            yield f"{ENGINE_LABEL[key]} ({rk['case']}, ranks section)", vb
    p = res.get("pysph") or {}
    if "vs_bound" in p:
        yield f"TS step ({p['case']}, PySPH section, 1 rank)", p["vs_bound"]


def targets(res, quick, guard=None):
    guard = GUARD_RATIO if guard is None else guard
    t = []

    def add(name, target, measured, met, note="", kind=""):
        t.append({"target": name, "threshold": target, "measured": measured, "met": bool(met), "note": note,
                  "kind": kind})
    for label, vb in bound_checks(res):
        add(f"{label} no faster than its bound", "best time / best bound >= 1", round(vb["best_ratio"], 3),
            not vb["beats_bound"], "a kernel faster than its bound means the bound is wrong", kind="bound")
    for name, c in res["step_vs_bound"].items():
        r = c["vs_bound"]["ts_step_s"]["median_ratio"]
        if c.get("moving_source"):
            add(f"explicit step / bound with a moving beam ({name})", "informative", round(r, 3), True,
                "source recomputed every step in the pre-step hook")
            continue
        if quick:
            add(f"quick guard: TS step / bound ({name})", f"<= {guard}", round(r, 3), r <= guard)
        else:
            add(f"explicit step on 1 rank / bandwidth bound ({name})", "<= 1.3", round(r, 3), r <= 1.3,
                "issue 7's target, against the compiled kernels' bound since issue 11")
        d = c["agreement"]["ts_vs_scipy_max_rel_diff"]
        add(f"TS vs scipy loop temperatures ({name})", f"<= {AGREEMENT_TOL:g} rel", d, d <= AGREEMENT_TOL)
    rk = res.get("ranks")
    if rk and not quick:
        s = rk["speedup_2_over_1"]["median_ratio"]
        add(f"2 ranks vs 1 rank on the step loop ({rk['case']})", ">= 1.6", round(s, 3), s >= 1.6)
    p = res.get("pysph", {})
    if "integrators" in p:
        for kind, e in p["integrators"].items():
            s = e["speedup_of_ts"]["median_ratio"]
            if not quick:
                add(f"per step vs PySPH '{kind}' ({p['case']})", ">= 10x", round(s, 2), s >= 10)
            add(f"PySPH '{kind}' temperatures match", f"<= {AGREEMENT_TOL:g} rel", e["max_rel_diff"],
                e["max_rel_diff"] <= AGREEMENT_TOL)
    elif not quick and p.get("skipped") != "not selected":
        add("per step vs PySPH", ">= 10x", None, False, p.get("skipped", ""))
    su = res.get("setup")
    if su and not quick:
        big = list(su["sizes"].values())[-1]
        s2 = big["ranks"][2]["setup"]["median"]
        add(f"set-up of {big['particles']} particles on 2 ranks (particles .. assembly)", "< 60 s",
            round(s2, 2), s2 < 60)
        sb = s2 + big["ranks"][2]["stability_bound"]["median"]
        add("the same + the stability bound (Lanczos)", "< 60 s", round(sb, 2), sb < 60,
            "informative: the issue's set-up lists particles, partition, pairs, assembly")
        for r in (1, 2):
            g = su["growth_exponent"][r]["setup"]
            add(f"set-up growth exponent, {r} rank(s)", "<= 1.15", round(g, 3), g <= 1.15)
    run = res.get("run_1e6")
    if run and not quick:
        m = run["peak_GiB_sum"]["median"]
        add("peak memory of the 1e6 run, both ranks together", "< 3 GB (2.79 GiB)",
            round(m * 2 ** 30 / 1e9, 3), m * 2 ** 30 < 3e9, "GB = 1e9 bytes")
    add("suite wall time" + (" (quick)" if quick else ""), "< 120 s" if quick else "-",
        round(res["elapsed_s"], 1), res["elapsed_s"] < 120 if quick else True)
    return t


BOUND_TEXT = (
    "Bound = the larger of two ceilings measured by the compiled kernels (the table above; C -O3 "
    "-march=native, and PETSc's Vec kernels) in the same worker and the same rounds, over the operator's "
    "own working set (its footprint: values, indices, row offsets, x, y), so that an operator the "
    "last-level cache can hold gets a cache-level bound: the kernel's read bytes / the fastest rate at "
    "which any kernel read (its reads alone; for the read-dominated MatMult this one binds), and all its "
    "bytes / the fastest bandwidth of any kernel (AXPY's, whose writes come on top of its reads). Bytes of a MatMult, a lower "
    "bound on its traffic: 8 (value) + 4 (column index) per stored entry, 4 per row offset, x read once "
    "(8 per row; the assumption: the x entries a block of rows needs stay in cache while it runs), y "
    "written (8 per row) with ordinary stores, so with its write-allocate (8 per row); on 2 ranks also the "
    "off-diagonal block's row offsets and each ghost value once (MPI's own copies not counted). A TS step: "
    "its MatMult + the Vec passes that PETSc's event log counts per step ({vec_ops}; bytes per row, every "
    "vector read and written once, no write-allocate counted for Vec operations). "
    "The scipy loop is given the MatMult's bytes only. Ratios: of the medians [min .. max of the "
    "per-round ratios]; 'best': the best time over the bytes / the best bandwidth of any round, which must "
    "be >= 1 (the suite fails otherwise: a kernel faster than its bound means the bound is wrong).")


def _ratio(vb, digits=3):
    return f"{vb['median_ratio']:.{digits}f} [{vb['min']:.{digits}f} .. {vb['max']:.{digits}f}]"


def _llc_text(bw) -> str:
    llc = bw.get("last_level_cache")
    if not llc:
        return "The machine reports no cache sizes."
    return (f"The machine reports a {llc['bytes'] / 2 ** 20:.0f} MiB level-{llc['level']} cache shared by "
            f"CPUs {llc['shared_cpu_list']} (under a hypervisor, what the guest is told): working sets below it "
            "can be served from it, the columns show what it serves.")


def table_bandwidth(bw) -> list:
    sizes = list(bw["sizes"])
    b = bw["build"]
    L = ["## Memory bandwidth (compiled kernels)", "",
         f"GB/s = bytes moved / time of one pass, best pass of a round (2 processes: both at once, the "
         f"bytes of both / the slower one's time); median [min .. max] of {bw['rounds']} rounds. Working set "
         "= all the bytes the kernel's arrays occupy, all processes together. C kernels "
         f"(`stream_kernels.c`) built with `{Path(b['compiler']).name} {' '.join(b['flags'])}`; streaming stores "
         f"in their assembly: {'yes' if b['streaming_stores_in_assembly'] else 'none'}, so the write-allocate "
         f"read of a written array is {'' if b['write_allocate_counted'] else 'not '}counted. {_llc_text(bw)}", "",
         "| kernel (bytes per element) | processes | " + " | ".join(f"{float(x) / 1e6:g} MB" for x in sizes) + " |",
         "|---|---|" + "---|" * len(sizes)]
    for k, what in bw["kernels"].items():
        for procs in ("1_process", "2_processes"):
            cells = [fmt(bw["sizes"][x][procs]["kernels_GBps"][k]) for x in sizes]
            L.append(f"| `{k}`: {what} | {procs[0]} | " + " | ".join(cells) + " |")
    for procs in ("1_process", "2_processes"):
        L.append(f"| **fastest: defines the bound** | {procs[0]} | " + " | ".join(
            f"{bw['sizes'][x][procs]['defining_kernel']} {bw['sizes'][x][procs]['GBps']['median']:.3g}"
            for x in sizes) + " |")
    for procs in ("1_process", "2_processes"):
        L.append(f"| fastest read rate (reads alone) | {procs[0]} | " + " | ".join(
            f"{bw['sizes'][x][procs]['read']['defining_kernel']} {bw['sizes'][x][procs]['read']['GBps']['median']:.3g}"
            for x in sizes) + " |")
    return L + [""]


def table_steps(steps) -> list:
    tr = next(iter(steps.values()))["traffic"]
    ops = ", ".join(f"{c:g} x {e} {tr['vec_op_bytes_per_element'][e]}"
                    for e, c in tr["step_events_per_step"].items() if e in tr["vec_op_bytes_per_element"])
    L = ["## Explicit step against its bandwidth bound (1 rank)", "", BOUND_TEXT.format(vec_ops=ops), "",
         "| case | rows | stored entries | working set MB | MB per MatMult | MB per TS step | bound kernel GB/s | "
         "TS bound ms | TS step ms | TS / bound | TS / all-bytes ceiling (fastest kernel GB/s) | MatMult ms | MatMult / bound | "
         "MatMult, lexicographic order: ms (/ bound) | scipy loop ms (/ bound) | scipy / TS | best ratio | "
         "TS vs scipy max rel diff |", "|" + "---|" * 18]
    for name, c in steps.items():
        vb, bw = c["vs_bound"], c["bandwidth"]
        lex = (f"{fmt(c['mult_lex_s'], 1e3)} ({vb['mult_lex_s']['median_ratio']:.3f})" if "mult_lex_s" in c else "-")
        sci = (f"{fmt(c['scipy_step_s'], 1e3)} ({vb['scipy_step_s']['median_ratio']:.3f})" if "scipy_step_s" in c else "-")
        diff = c["agreement"]["ts_vs_scipy_max_rel_diff"]
        L.append(f"| {name}{' (moving beam)' if c.get('moving_source') else ''} | {c['rows']} | {c['nnz']} | "
                 f"{c['footprint_bytes'] / 1e6:.1f}{' (fits the LLC)' if c.get('fits_last_level_cache') else ''} | "
                 f"{c['matmult_bytes'] / 1e6:.1f} | {c['ts_step_bytes'] / 1e6:.1f} | "
                 f"reads: {bw['read']['defining_kernel']} {fmt(bw['read']['GBps'])} | "
                 f"{vb['ts_step_s']['bound_s'] * 1e3:.3g} | "
                 f"{fmt(c['ts_step_s'], 1e3)} | {_ratio(vb['ts_step_s'])} | "
                 f"{vb['ts_step_s']['all_bytes_ratio']:.3f} ({bw['defining_kernel']} "
                 f"{bw['GBps']['median']:.3g}) | "
                 f"{fmt(c['mult_s'], 1e3)} | {_ratio(vb['mult_s'])} | {lex} | {sci} | "
                 f"{'-' if c['scipy_over_ts'] is None else format(c['scipy_over_ts'], '.2f')} | "
                 f"{min(v['best_ratio'] for v in vb.values()):.3f} | {'-' if diff is None else format(diff, '.1e')} |")
    return L + ["", "Read bytes: all but y's and the vectors' own stores (a write-allocate is a read). The "
                "'bound kernel' column names the fastest reader, whose ceiling binds for every case here; "
                "the all-bytes ceiling alone (informative) is looser because a core's writes come on top of "
                "its reads. "
                "'Lexicographic order': PETSc's MatMult on the same operator renumbered with x slowest and "
                "z fastest over the whole body (sphpetsc's rows run x fastest inside each rank's Morton "
                "share), for the locality of the x reads. Least share of a core that the "
                "worker had during a timed segment (1 = never descheduled; the machine is shared): "
                + ", ".join(f"{n}: {min(v for v in c['least_cpu_share'].values() if v is not None):.2f}"
                            for n, c in steps.items()) + ".", ""]


def table_pysph(p) -> list:
    L = ["## Against PySPH (1 process each)", ""]
    if "integrators" not in p:
        return L + [f"Skipped: {p.get('skipped', '?')}", ""]
    first = next(iter(p["integrators"].values()))["init"]
    vb = p["vs_bound"]
    L += [f"Case {p['case']}: {p['solid_particles']} solid + {p['wall_particles']} wall particles, "
          f"dt {p['dt']:g} s, same particles, h, kernel (Wendland C2 = PySPH WendlandQuintic 3-D), "
          "source, explicit Euler; temperatures compared after the same steps. PySPH "
          f"{first.get('pysph_version', '?')}, compyle {first.get('compyle_version', '?')}, its generated "
          f"code compiled with `{first.get('compile_flags', '?')}` (OpenMP {'on' if first.get('openmp') else 'off'}: "
          "1 process against 1 process). The PySPH paths (benchmarks.performance.pysph_engine):", ""]
    for kind, e in p["integrators"].items():
        L.append(f"* '{kind}': {e['init'].get('path', '')}")
    L += ["", f"Our TS step here: {_ratio(vb)} times its bound ({vb['bound_s'] * 1e3:.3g} ms, the "
          f"{vb['binding_ceiling']} ceiling at {p['footprint_bytes'] / 1e6:.1f} MB).", "",
          "| engine | ms per step | PySPH / ours | max rel diff of T (steps) |", "|---|---|---|---|",
          f"| sphpetsc (PETSc TS) | {fmt(p['ts_step_s'], 1e3)} | 1 | - |"]
    for kind, e in p["integrators"].items():
        sp = e["speedup_of_ts"]
        L.append(f"| PySPH '{kind}' | {fmt(e['step_s'], 1e3)} | {sp['median_ratio']:.1f} "
                 f"[{sp['min']:.1f} .. {sp['max']:.1f}] | {e['max_rel_diff']:.1e} ({e['agreement_steps']}) |")
    return L + [""]


def table_setup(su) -> list:
    L = ["## Set-up cost (seconds; max over ranks)", "",
         "| size | particles (+ wall) | ranks | particles | partition | operator (pairs, rows, PETSc) | set-up total | stability bound |",
         "|---|---|---|---|---|---|---|---|"]
    for label, e in su["sizes"].items():
        for r, ph in e["ranks"].items():
            L.append(f"| {label} | {e['particles']} (+{e['wall_particles']}) | {r} | {fmt(ph['particles'])} | "
                     f"{fmt(ph['partition'])} | {fmt(ph['operator'])} | "
                     f"{fmt(ph['setup'])} | {fmt(ph['stability_bound'])} |")
    return L + ["", "Growth exponent (log-log slope of the medians against particles): " + "; ".join(
        f"{r} rank(s): set-up {g['setup']:.3f} (operator {g.get('operator', float('nan')):.3f}; "
        f"with the stability bound {g['setup_plus_stability_bound']:.3f})"
        for r, g in su["growth_exponent"].items()), ""]


def table_ranks(rk) -> list:
    sp, vb = rk["speedup_2_over_1"], rk["vs_bound"]
    b1, b2 = rk["bandwidth_1proc"], rk["bandwidth_2proc"]
    L = ["## 1 rank against 2 ranks (step loop through TS)", "",
         "Both workers alive, timed in turns, with their bandwidth kernels in the same rounds (1 process; 2 "
         "processes at once in the 2-rank worker, each over its own part of the operator). Bounds as above; "
         f"2 ranks: {rk['matmult_bytes_2ranks'] / 1e6:.1f} MB per MatMult (with "
         f"{rk['traffic_2ranks']['total']['ghosts']} ghosts), {rk['ts_step_bytes_2ranks'] / 1e6:.1f} MB per TS step.", "",
         "| case | 1 rank ms/step | 2 ranks ms/step | speed-up | fastest reader 1 proc GB/s | 2 procs GB/s | "
         "bandwidth 2/1 | 1 rank / bound | 2 ranks / 2-process bound | 2 ranks / all-bytes ceiling | 2-rank MatMult ms | "
         "2-rank MatMult / bound | best ratio |",
         "|" + "---|" * 13,
         f"| {rk['case']} | {fmt(rk['ts_1rank_step_s'], 1e3)} | {fmt(rk['ts_2ranks_step_s'], 1e3)} | "
         f"{sp['median_ratio']:.2f} [{sp['min']:.2f} .. {sp['max']:.2f}] | "
         f"{b1['read']['defining_kernel']} {fmt(b1['read']['GBps'])} | "
         f"{b2['read']['defining_kernel']} {fmt(b2['read']['GBps'])} | {rk['bandwidth_2_over_1']:.2f} | "
         f"{_ratio(vb['ts_1rank_step_s'])} | {_ratio(vb['ts_2ranks_step_s'])} | "
         f"{vb['ts_2ranks_step_s']['all_bytes_ratio']:.3f} | {fmt(rk['mult_2ranks_s'], 1e3)} | "
         f"{_ratio(vb['mult_2ranks_s'])} | {min(v['best_ratio'] for v in vb.values()):.3f} |", "",
         "Least share of a core a rank had during a timed segment: "
         + ", ".join(f"{k}: {v:.2f}" for k, v in rk["least_cpu_share"].items() if v is not None)
         + f"; load average before/after {rk['load_average_before_after']}.", ""]
    shares = [v for v in rk["least_cpu_share"].values() if v is not None]
    if shares and min(shares) < 0.8:
        L += [f"**Contended**: a rank had only {min(shares):.2f} of a core during a timed segment (other "
              "work on the machine), so this speed-up understates the machine's; re-measure it alone "
              "with `python -m benchmarks --only ranks` when the machine is idle.", ""]
    return L


def table_run(run) -> list:
    return ["## 1e6-particle static cuboid (h_ratio 1.5) to tau = 1 on 2 ranks (`sphpetsc.solver.run`)", "",
            f"{run['particles']} particles + {run['wall_particles']} wall, {run['steps']} steps of {run['dt']:g} s; "
            f"{len(run['runs'])} runs.", "",
            "| wall s | solve s | s per step | peak GiB rank 0 | peak GiB rank 1 | peak GiB both |", "|---|---|---|---|---|---|",
            f"| {fmt(run['wall_s'])} | {fmt(run['solve_s'])} | {fmt(run['solve_per_step_s'])} | "
            f"{fmt(run['peak_GiB_per_rank'][0])} | {fmt(run['peak_GiB_per_rank'][1])} | {fmt(run['peak_GiB_sum'])} |", "",
            "Peak = VmHWM of each rank's process (includes the interpreter and libraries: "
            f"{run['start_GiB_per_rank'][0]:.2f} GiB per rank before the run).", ""]


def table(res, quick) -> str:
    L = [f"# Performance{' (quick)' if quick else ''}", "",
         f"{res['machine']['date']}, {res['machine']['cpus']} cores, Python {res['machine']['python']}; "
         f"median [min .. max] of {res['config']['repeats']} rounds unless noted; engines compared are "
         "timed in turns in the same run. `python -m benchmarks" + (" --quick" if quick else "") + "`. "
         f"Load average (1, 5, 15 min) at the start: {res['load_average_at_start']} on a shared machine.", ""]
    if res.get("bandwidth"):
        L += table_bandwidth(res["bandwidth"])
    if res.get("step_vs_bound"):
        L += table_steps(res["step_vs_bound"])
    p = res.get("pysph", {})
    if p.get("skipped") != "not selected":
        L += table_pysph(p)
    if res.get("setup"):
        L += table_setup(res["setup"])
    if res.get("ranks"):
        L += table_ranks(res["ranks"])
    if res.get("run_1e6"):
        L += table_run(res["run_1e6"])
    elif not quick and not res.get("partial"):
        L += ["## 1e6-particle run", "", "Not run.", ""]
    L += ["## Targets", "", "| target | threshold | measured | met |", "|---|---|---|---|"]
    for t in res["targets"]:
        note = f" ({t['note']})" if t["note"] else ""
        L.append(f"| {t['target']}{note} | {t['threshold']} | {t['measured']} | {'yes' if t['met'] else '**no**'} |")
    L += ["", f"Suite wall time {res['elapsed_s']:.0f} s.", ""]
    return "\n".join(L)


def write(results_dir: Path, name: str, data: dict, text: str):
    results_dir.mkdir(parents=True, exist_ok=True)
    for path, body in ((results_dir / f"{name}.json", json.dumps(data, indent=2, default=float) + "\n"),
                       (results_dir / f"{name}.md", text)):
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(body)
        os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only (< 2 min); a regression guard")
    ap.add_argument("--results", type=Path, default=RESULTS, help="folder for performance[_quick].json/.md")
    ap.add_argument("--no-pysph", action="store_true", help="skip the PySPH comparison")
    ap.add_argument("--skip-1e6", action="store_true", help="full mode without the 1e6-particle cases")
    ap.add_argument("--wait-quiet", type=float, default=None, metavar="SECONDS",
                    help="before each timed section wait up to SECONDS for the load average to drop "
                         "below 2.5 (1.5 before the sections that time 2 processes at once; "
                         "default 300 in full mode, 0 in quick mode)")
    ap.add_argument("--guard-ratio", type=float, default=GUARD_RATIO,
                    help=f"quick mode fails above this TS step / bandwidth bound ratio (default {GUARD_RATIO:g})")
    ap.add_argument("--only", default="", help="comma-separated sections: bandwidth,step,pysph,setup,ranks,run")
    args = ap.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    if args.skip_1e6 and not args.quick:
        cfg["step_cases"] = {k: v for k, v in cfg["step_cases"].items() if "1e6" not in k}
        cfg["setup_sizes"] = {k: v for k, v in cfg["setup_sizes"].items() if k != "1e6"}
        cfg["ranks_case"] = next(iter(cfg["step_cases"]))
        cfg["run_1e6"] = None
    only = set(filter(None, args.only.split(",")))

    quiet = args.wait_quiet if args.wait_quiet is not None else (0 if args.quick else 300)

    def want(s):
        return not only or s in only

    def section(label):
        # the sections that time 2 processes at once need both cores: a stricter threshold
        two = label in ("bandwidth", "ranks", "setup", "run")
        wait_quiet(quiet, label, threshold=1.5 if two else 2.5)
        return True
    t_start = time.perf_counter()
    res = {"mode": "quick" if args.quick else "full", "load_average_at_start": load(),
           "partial": sorted(only),
           "config": {k: v for k, v in cfg.items()}, "machine": machine()}
    res["bandwidth"] = section_bandwidth(cfg) if want("bandwidth") and section("bandwidth") else None
    keep = {}
    res["step_vs_bound"] = {}
    if want("step"):
        for name, spec in cfg["step_cases"].items():
            section(f"step {name}")
            keep_it = name == cfg["ranks_case"] and want("ranks")
            res["step_vs_bound"][name] = step_case(name, spec, cfg, workers_keep=keep if keep_it else None)
    if want("ranks"):
        name = cfg["ranks_case"]
        section("ranks")
        res["ranks"] = section_ranks(cfg, name, cfg["step_cases"][name][1], w1=keep.pop(name, None))
    for w in keep.values():
        w.close()
    if want("pysph") and not args.no_pysph:
        section("pysph")
        res["pysph"] = section_pysph(cfg)
    else:
        res["pysph"] = {"skipped": "--no-pysph" if args.no_pysph else "not selected"}
    res["setup"] = section_setup(cfg) if want("setup") and section("setup") else None
    res["run_1e6"] = (section_run(cfg) if (want("run") and cfg["run_1e6"] and section("run"))
                      else None)
    res["elapsed_s"] = time.perf_counter() - t_start
    res["quiet_waits"] = WAITS
    res["targets"] = targets(res, args.quick, args.guard_ratio)
    try:
        text = table(res, args.quick)
    except (KeyError, TypeError) as exc:                 # a partial run (--only): JSON only
        text = (f"# Performance (partial run: {args.only})\n\nSee the JSON file ({exc!r}).\n\n"
                + "\n".join(f"- {t['target']}: {t['measured']} ({t['threshold']}): "
                             f"{'met' if t['met'] else 'NOT met'}" for t in res["targets"]) + "\n")
    name = "performance_quick" if args.quick else "performance"
    if only:
        name += "_" + "_".join(sorted(only))
    write(args.results, name, res, text)
    print(text)
    log(f"wrote {args.results / name}.json and .md ({res['elapsed_s']:.0f} s)")
    # both modes: a kernel faster than its bound; quick mode also: any other target (the guard)
    failed = [t for t in res["targets"] if not t["met"] and (
        t["kind"] == "bound" or (args.quick and "wall time" not in t["target"]))]
    for t in failed:
        what = "BOUND VIOLATED" if t["kind"] == "bound" else "REGRESSION"
        print(f"{what}: {t['target']}: {t['measured']} (threshold {t['threshold']})", file=sys.stderr)
    return 1 if failed else 0
