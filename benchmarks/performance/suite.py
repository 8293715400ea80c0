"""The performance suite (issue 7): memory bandwidth, the explicit step against its bandwidth
bound, PETSc TS against a plain scipy loop and against PySPH, set-up cost and its growth, the
1e6-particle run (wall time, peak memory per rank), 1 rank against 2.

    python -m benchmarks [--quick] [--results DIR]

Every figure is the median of repeats with its min/max.  Comparisons are taken side by side:
the engines being compared live in worker processes (benchmarks.performance.worker) that are alive at the
same time and are timed in turns, round after round (the order rotating), so a change in the
machine's load affects each alike.  The bandwidth that sets the bound is measured in the same
worker, in the same rounds, as the step it bounds.

Quick mode (small sizes, < 2 minutes) exits with status 1 if the explicit step is more than 3
times its bandwidth bound, or if an engine's temperatures disagree with the TS ones by more
than 1e-10 relative: a regression guard, not a test of the full targets.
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

from . import bandwidth
from .bandwidth import summary
from .client import Worker
from ..common import MPIEXEC, RESULTS, ROOT, machine

H15 = "sph.h_ratio=1.5"

FULL = {
    "repeats": 7,
    "bandwidth_n": 20_000_000,
    "segment_s": 1.5,                       # target length of one timed segment
    "step_cases": {"51x51x26": ("static-cuboid", ["particles.per_side=51", H15]),
                   "126x126x63 (1e6)": ("static-cuboid", ["particles.per_side=126", H15]),
                   "moving beam 112x31x16": ("moving-cuboid", ["particles.per_side=31", H15])},
    "pysph_case": ("31x31x16", ["particles.per_side=31", H15]),
    "pysph_integrators": ("static", "default"),
    "agreement_steps": 40,
    "setup_sizes": {"1e4": 27, "1e5": 58, "1e6": 126},
    "setup_repeats": 5,
    "ranks_case": "126x126x63 (1e6)",
    "run_1e6": ["particles.per_side=126", H15, "run.end_tau=1"],
    "run_repeats": 3,
}
QUICK = {
    "repeats": 5,
    "bandwidth_n": 20_000_000,
    "segment_s": 0.25,
    "step_cases": {"41x41x21": ("static-cuboid", ["particles.per_side=41", H15])},
    "pysph_case": ("17x17x9", ["particles.per_side=17", H15]),
    "pysph_integrators": ("static",),
    "agreement_steps": 10,
    "setup_sizes": {"1e3": 12, "3e3": 18, "1e4": 27},
    "setup_repeats": 5,
    "ranks_case": "41x41x21",
    "run_1e6": None,
    "run_repeats": 0,
}
GUARD_RATIO = 3.0
AGREEMENT_TOL = 1e-10


def log(msg):
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def matmult_bytes(nnz: int, rows: int) -> int:
    """A full AIJ MatMult: 8-byte value + 4-byte column index per stored entry, 4-byte row offsets,
    read x (8 N), write y (8 N)."""
    return 12 * nnz + 4 * (rows + 1) + 16 * rows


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
    log(f"bandwidth: triad, {cfg['bandwidth_n']:.0e} doubles per array, {cfg['repeats']} rounds")
    return bandwidth.measure(cfg["bandwidth_n"], cfg["repeats"])


def step_case(name, spec, cfg, workers_keep=None):
    """1 rank: TS step, bare MatMult, scipy loop, the triad, in turns; then agreement.  A moving
    beam's source changes every step (the pre-step hook recomputes it), so no scipy loop there."""
    case, overrides = spec
    log(f"step vs bound: {name}: starting the 1-rank worker")
    t0 = time.perf_counter()
    w = Worker(overrides, ranks=1, case=case)
    info = w.ready
    moving = info.get("moving_source", False)
    log(f"  {info['rows']} rows, {info['nnz']} stored entries ({info['nnz_per_row']:.1f}/row), "
        f"built in {time.perf_counter() - t0:.1f} s")
    seg = cfg["segment_s"]
    w("ts", steps=2)                                      # warm-up
    n_ts = calibrate(lambda n: w("ts", steps=n), target_s=seg)
    n_mult = calibrate(lambda n: w("mult", n=n), target_s=seg)
    n_sp = None if moving else calibrate(lambda n: w("scipy", steps=n), target_s=seg)
    bw_n = cfg["bandwidth_n"]
    w("triad", n=bw_n)
    load0 = load()
    engines = {
        "triad_GBps": (lambda: w("triad", n=bw_n), "GBps"),
        "ts_step_s": (lambda: w("ts", steps=n_ts), "per_step_s"),
        "mult_s": (lambda: w("mult", n=n_mult), "per_mult_s"),
    }
    if not moving:
        engines["scipy_step_s"] = (lambda: w("scipy", steps=n_sp), "per_step_s")
        w("lexmult", n=1)                                  # builds the renumbered copy
        engines["mult_lex_s"] = (lambda: w("lexmult", n=n_mult), "per_mult_s")
    res, cpu = rounds(engines, cfg["repeats"])
    k = cfg["agreement_steps"]
    cmp_ = {"T_max": None}
    if not moving:
        w("reset")
        w("ts", steps=k)
        w("scipy", steps=k)
        cmp_ = w("compare")
    mem = w("mem")
    if workers_keep is not None:
        workers_keep[name] = w
    else:
        w.close()
    nbytes = matmult_bytes(info["nnz"], info["rows"])
    out = {"case": case, "overrides": overrides, "moving_source": moving, "rows": info["rows"], "wall_particles": info["wall_particles"],
           "nnz": info["nnz"], "nnz_per_row": info["nnz_per_row"], "dt": info["dt"],
           "matmult_bytes": nbytes, "steps_per_segment": {"ts": n_ts, "mult": n_mult, "scipy": n_sp},
           "worker_setup_timings_s": info["setup_timings_s"], "worker_memory": mem["per_rank"],
           "load_average_before_after": [load0, load()], "least_cpu_share": cpu}
    for key, vals in res.items():
        out[key] = summary(vals)
    bw = np.array(res["triad_GBps"])
    bound = nbytes / (out["triad_GBps"]["median"] * 1e9)
    out["bound_s"] = bound
    out["bound_s_per_round"] = summary(nbytes / (bw * 1e9))
    # ratio of medians, and the spread of the per-round ratios (each round's step / its bound)
    for key in [k2 for k2 in ("ts_step_s", "mult_s", "scipy_step_s", "mult_lex_s") if k2 in res]:
        per_round = np.array(res[key]) / (nbytes / (bw * 1e9))
        out[key[:-2] + "_over_bound"] = {
            "median_ratio": out[key]["median"] / bound, **{
                k2: v for k2, v in summary(per_round).items() if k2 != "values"},
            "per_round": per_round.tolist()}
    out["best_ratio_ts"] = out["ts_step_s"]["min"] / (nbytes / (out["triad_GBps"]["max"] * 1e9))
    out["best_ratio_mult"] = out["mult_s"]["min"] / (nbytes / (out["triad_GBps"]["max"] * 1e9))
    out["effective_GBps_ts"] = nbytes / out["ts_step_s"]["median"] / 1e9
    out["effective_GBps_mult"] = nbytes / out["mult_s"]["median"] / 1e9
    out["scipy_over_ts"] = (out["scipy_step_s"]["median"] / out["ts_step_s"]["median"]
                            if not moving else None)
    out["agreement"] = {"steps": k, "ts_vs_scipy_max_rel_diff": cmp_.get("scipy_max_rel_diff"),
                        "same_steps": cmp_.get("scipy_same_steps"), "T_max_K": cmp_["T_max"]}
    log(f"  TS step {fmt(out['ts_step_s'], 1e3, unit=' ms')}, mult {fmt(out['mult_s'], 1e3, unit=' ms')}, "
        f"scipy {fmt(out.get('scipy_step_s'), 1e3, unit=' ms')}, triad {fmt(out['triad_GBps'], unit=' GB/s')}; "
        f"bound {bound * 1e3:.3g} ms, TS/bound {out['ts_step_over_bound']['median_ratio']:.3f}")
    return out


def section_pysph(cfg):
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
        inits = {}
        for kind in cfg["pysph_integrators"]:
            t0 = time.perf_counter()
            inits[kind] = w("pysph_init", integrator=kind)
            log(f"  PySPH '{kind}' built (code generation + compile + neighbours) in "
                f"{time.perf_counter() - t0:.1f} s")
        seg = cfg["segment_s"]
        w("ts", steps=2)
        n_ts = calibrate(lambda n: w("ts", steps=n), target_s=seg)
        engines = {"ts_step_s": (lambda: w("ts", steps=n_ts), "per_step_s")}
        n_p = {}
        for kind in cfg["pysph_integrators"]:
            n_p[kind] = calibrate(lambda n, kind=kind: w("pysph", steps=n, integrator=kind),
                                  est_steps=1, target_s=seg, minimum=2)
            engines[f"pysph_{kind}_step_s"] = (lambda kind=kind: w("pysph", steps=n_p[kind],
                                                                   integrator=kind), "per_step_s")
        load0 = load()
        res, _ = rounds(engines, cfg["repeats"])
        out["load_average_before_after"] = [load0, load()]
        w("reset")
        k = cfg["agreement_steps"]
        w("ts", steps=k)
        for kind in cfg["pysph_integrators"]:
            w("pysph", steps=k, integrator=kind)
        cmp_ = w("compare")
    finally:
        w.close()
    out["ts_step_s"] = summary(res["ts_step_s"])
    out["steps_per_segment"] = {"ts": n_ts, **{f"pysph_{k}": v for k, v in n_p.items()}}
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
        overrides = [f"particles.per_side={per_side}", H15]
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
    """The step loop on 1 rank and on 2 ranks, both workers alive, in turns."""
    log(f"1 rank vs 2 ranks: {name}")
    w1 = w1 or Worker(overrides, ranks=1, extra=["--no-scipy"])
    w2 = Worker(overrides, ranks=2)
    try:
        seg = cfg["segment_s"]
        w2("ts", steps=2)
        w1("ts", steps=2)
        n = calibrate(lambda k: w1("ts", steps=k), target_s=seg)
        bw_n = cfg["bandwidth_n"]
        w2("triad", n=bw_n)
        w1("triad", n=bw_n)
        load0 = load()
        res, cpu = rounds({
            "ts_1rank_step_s": (lambda: w1("ts", steps=n), "per_step_s"),
            "ts_2ranks_step_s": (lambda: w2("ts", steps=n), "per_step_s"),
            "mult_2ranks_s": (lambda: w2("mult", n=n), "per_mult_s"),
            "triad_1proc_GBps": (lambda: w1("triad", n=bw_n), "GBps"),
            "triad_2proc_GBps": (lambda: w2("triad", n=bw_n), "GBps"),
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
        info = w2.ready
    finally:
        w1.close()                      # also when handed over by the step section: done with it
        w2.close()
    out = {"case": name, "steps_per_segment": n, "load_average_before_after": [load0, load1],
           "least_cpu_share": cpu}
    for key, vals in res.items():
        out[key] = summary(vals)
    per_round = np.array(res["ts_1rank_step_s"]) / np.array(res["ts_2ranks_step_s"])
    out["speedup_2_over_1"] = {"median_ratio": out["ts_1rank_step_s"]["median"] / out["ts_2ranks_step_s"]["median"],
                               **{k2: v for k2, v in summary(per_round).items() if k2 != "values"}}
    bw_ratio = np.array(res["triad_2proc_GBps"]) / np.array(res["triad_1proc_GBps"])
    out["bandwidth_2_over_1"] = {"median_ratio": out["triad_2proc_GBps"]["median"] / out["triad_1proc_GBps"]["median"],
                                 **{k2: v for k2, v in summary(bw_ratio).items() if k2 != "values"}}
    nbytes = matmult_bytes(info["nnz"], info["rows"])
    bound2 = nbytes / (out["triad_2proc_GBps"]["median"] * 1e9)
    out["bound_2proc_s"] = bound2
    out["ts_2ranks_over_2proc_bound"] = out["ts_2ranks_step_s"]["median"] / bound2
    out["mult_2ranks_over_2proc_bound"] = out["mult_2ranks_s"]["median"] / bound2
    out["agreement_1_vs_2_ranks"] = {"steps": k, "max_rel_diff": float(np.max(np.abs(T1 - T2))
                                                                        / max(np.max(np.abs(T1)), 1e-300))}
    log(f"  1 rank {fmt(out['ts_1rank_step_s'], 1e3, unit=' ms')}, 2 ranks "
        f"{fmt(out['ts_2ranks_step_s'], 1e3, unit=' ms')}: speed-up {out['speedup_2_over_1']['median_ratio']:.2f}")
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

def targets(res, quick, guard=None):
    guard = GUARD_RATIO if guard is None else guard
    t = []

    def add(name, target, measured, met, note=""):
        t.append({"target": name, "threshold": target, "measured": measured, "met": bool(met), "note": note})
    for name, c in res["step_vs_bound"].items():
        r = c["ts_step_over_bound"]["median_ratio"]
        if c.get("moving_source"):
            add(f"explicit step / bound with a moving beam ({name})", "informative", round(r, 3), True,
                "source recomputed every step in the pre-step hook")
            continue
        if quick:
            add(f"quick guard: TS step / bound ({name})", f"<= {guard}", round(r, 3), r <= guard)
        else:
            add(f"explicit step on 1 rank / bandwidth bound ({name})", "<= 1.3", round(r, 3), r <= 1.3)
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


def table(res, quick) -> str:
    L = [f"# Performance{' (quick)' if quick else ''}", "",
         f"{res['machine']['date']}, {res['machine']['cpus']} cores, Python {res['machine']['python']}; "
         f"median [min .. max] of {res['config']['repeats']} rounds unless noted; engines compared are "
         "timed in turns in the same run. `python -m benchmarks" + (" --quick" if quick else "") + "`. "
         f"Load average (1, 5, 15 min) at the start: {res['load_average_at_start']} on a shared machine.", ""]
    bw = res.get("bandwidth")
    if bw:
        L += ["## Memory bandwidth (STREAM triad a = b + s c, numpy)", "",
              f"{bw['n']:.3g} doubles per array ({bw['array_MB']:.0f} MB); 24 bytes per element.", "",
              "| | GB/s |", "|---|---|",
              f"| 1 process (blocked triad: STREAM traffic) | {fmt(bw['one_process_GBps'])} |",
              f"| 1 process, naive numpy `a = b + s*c` (5 arrays of traffic, counted as 3) | {fmt(bw['one_process_naive_numpy_GBps'])} |",
              f"| 2 processes at once (total) | {fmt(bw['two_processes_GBps'])} |", ""]
    if res.get("step_vs_bound"):
        L += ["## Explicit step against its bandwidth bound (1 rank)", "",
              "Bound = bytes of a full AIJ MatMult (12 per stored entry + 4 per row + 8 N read + 8 N write) / "
              "the 1-process triad bandwidth measured in the same rounds. TS step = `ts.solve` over many steps "
              "(RHS MatMult + source AXPY, pre/post-step hooks and guards) / steps.", "",
              "| case | rows | stored entries | MB per MatMult | triad GB/s | bound ms | TS step ms | TS / bound | bare MatMult ms | MatMult / bound | MatMult, lexicographic order: ms (/ bound) | scipy loop ms | scipy / TS | TS vs scipy max rel diff |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for name, c in res["step_vs_bound"].items():
            if c.get("moving_source"):
                L.append(f"| {name} (moving beam) | {c['rows']} | {c['nnz']} | {c['matmult_bytes'] / 1e6:.1f} | {fmt(c['triad_GBps'])} | "
                         f"{c['bound_s'] * 1e3:.3g} | {fmt(c['ts_step_s'], 1e3)} | {c['ts_step_over_bound']['median_ratio']:.3f} "
                         f"[{c['ts_step_over_bound']['min']:.3f} .. {c['ts_step_over_bound']['max']:.3f}] | "
                         f"{fmt(c['mult_s'], 1e3)} | {c['mult_over_bound']['median_ratio']:.3f} | - | - | - | - |")
                continue
            L.append(f"| {name} | {c['rows']} | {c['nnz']} | {c['matmult_bytes'] / 1e6:.1f} | {fmt(c['triad_GBps'])} | "
                     f"{c['bound_s'] * 1e3:.3g} | {fmt(c['ts_step_s'], 1e3)} | {c['ts_step_over_bound']['median_ratio']:.3f} "
                     f"[{c['ts_step_over_bound']['min']:.3f} .. {c['ts_step_over_bound']['max']:.3f}] | "
                     f"{fmt(c['mult_s'], 1e3)} | {c['mult_over_bound']['median_ratio']:.3f} | "
                     f"{fmt(c['mult_lex_s'], 1e3)} ({c['mult_lex_over_bound']['median_ratio']:.3f}) | {fmt(c['scipy_step_s'], 1e3)} | "
                     f"{c['scipy_over_ts']:.2f} | {c['agreement']['ts_vs_scipy_max_rel_diff']:.1e} |")
        L += ["", "TS / bound: ratio of the medians [min .. max of the per-round ratios]. 'Lexicographic order': "
              "the same operator renumbered with x slowest and z fastest (sphpetsc uses the Morton curve), "
              "for the locality of the x reads. Least share of a core "
              "that the worker had during a timed segment (1 = never descheduled; the machine is shared): "
              + ", ".join(f"{n}: {min(v for v in c['least_cpu_share'].values() if v is not None):.2f}"
                          for n, c in res["step_vs_bound"].items()) + ".", ""]
    p = res.get("pysph", {})
    if p.get("skipped") != "not selected":
        L += ["## Against PySPH (1 process each)", ""]
        if "integrators" in p:
            L += [f"Case {p['case']}: {p['solid_particles']} solid + {p['wall_particles']} wall particles, "
                  f"dt {p['dt']:g} s, same particles, h, kernel (Wendland C2 = PySPH WendlandQuintic 3-D), "
                  "source, explicit Euler. 'static': neighbour lists built once (PySPH's best case); "
                  "'default': PySPH's EulerIntegrator (re-bins every step).", "",
                  "| engine | ms per step | PySPH / ours | max rel diff of T (steps) |", "|---|---|---|---|",
                  f"| sphpetsc (PETSc TS) | {fmt(p['ts_step_s'], 1e3)} | 1 | - |"]
            for kind, e in p["integrators"].items():
                sp = e["speedup_of_ts"]
                L.append(f"| PySPH {p['integrators'][kind]['init'].get('pysph_version', '')} '{kind}' | "
                         f"{fmt(e['step_s'], 1e3)} | {sp['median_ratio']:.1f} [{sp['min']:.1f} .. {sp['max']:.1f}] | "
                         f"{e['max_rel_diff']:.1e} ({e['agreement_steps']}) |")
        else:
            L.append(f"Skipped: {p.get('skipped', '?')}")
        L.append("")
    su = res.get("setup")
    if su:
        L += ["## Set-up cost (seconds; max over ranks)", "",
              "| size | particles (+ wall) | ranks | particles | partition | operator (pairs, rows, PETSc) | set-up total | stability bound |",
              "|---|---|---|---|---|---|---|---|"]
        for label, e in su["sizes"].items():
            for r, ph in e["ranks"].items():
                L.append(f"| {label} | {e['particles']} (+{e['wall_particles']}) | {r} | {fmt(ph['particles'])} | "
                         f"{fmt(ph['partition'])} | {fmt(ph['operator'])} | "
                         f"{fmt(ph['setup'])} | {fmt(ph['stability_bound'])} |")
        L += ["", "Growth exponent (log-log slope of the medians against particles): " + "; ".join(
            f"{r} rank(s): set-up {g['setup']:.3f} (operator {g.get('operator', float('nan')):.3f}; "
            f"with the stability bound {g['setup_plus_stability_bound']:.3f})"
            for r, g in su["growth_exponent"].items()), ""]
    rk = res.get("ranks")
    if rk:
        sp = rk["speedup_2_over_1"]
        bwr = rk["bandwidth_2_over_1"]
        L += ["## 1 rank against 2 ranks (step loop through TS)", "",
              "Both workers alive, timed in turns; the triads run in the same rounds (1 process, and 2 "
              "processes at once in the 2-rank worker).", "",
              "| case | 1 rank ms/step | 2 ranks ms/step | speed-up | triad 1 proc GB/s | triad 2 procs GB/s | bandwidth 2/1 | 2-rank MatMult ms | 2 ranks / 2-process bound |",
              "|---|---|---|---|---|---|---|---|---|",
              f"| {rk['case']} | {fmt(rk['ts_1rank_step_s'], 1e3)} | {fmt(rk['ts_2ranks_step_s'], 1e3)} | "
              f"{sp['median_ratio']:.2f} [{sp['min']:.2f} .. {sp['max']:.2f}] | {fmt(rk['triad_1proc_GBps'])} | "
              f"{fmt(rk['triad_2proc_GBps'])} | {bwr['median_ratio']:.2f} [{bwr['min']:.2f} .. {bwr['max']:.2f}] | "
              f"{fmt(rk['mult_2ranks_s'], 1e3)} | {rk['ts_2ranks_over_2proc_bound']:.3f} |", "",
              "The triad's 2/1 ratio is a guide, not a ceiling: the read-mostly MatMult can draw more from "
              "two cores than the triad does (last column). "
              "Least share of a core a rank had during a timed segment: "
              + ", ".join(f"{k}: {v:.2f}" for k, v in rk["least_cpu_share"].items() if v is not None)
              + f"; load average before/after {rk['load_average_before_after']}.", ""]
        shares = [v for v in rk["least_cpu_share"].values() if v is not None]
        if shares and min(shares) < 0.8:
            L += [f"**Contended**: a rank had only {min(shares):.2f} of a core during a timed segment (other "
                  "work on the machine), so this speed-up understates the machine's; re-measure it alone "
                  "with `python -m benchmarks --only ranks` when the machine is idle.", ""]
    run = res.get("run_1e6")
    if run:
        L += ["## 1e6-particle static cuboid (h_ratio 1.5) to tau = 1 on 2 ranks (`sphpetsc.solver.run`)", "",
              f"{run['particles']} particles + {run['wall_particles']} wall, {run['steps']} steps of {run['dt']:g} s; "
              f"{len(run['runs'])} runs.", "",
              "| wall s | solve s | s per step | peak GiB rank 0 | peak GiB rank 1 | peak GiB both |", "|---|---|---|---|---|---|",
              f"| {fmt(run['wall_s'])} | {fmt(run['solve_s'])} | {fmt(run['solve_per_step_s'])} | "
              f"{fmt(run['peak_GiB_per_rank'][0])} | {fmt(run['peak_GiB_per_rank'][1])} | {fmt(run['peak_GiB_sum'])} |", "",
              "Peak = VmHWM of each rank's process (includes the interpreter and libraries: "
              f"{run['start_GiB_per_rank'][0]:.2f} GiB per rank before the run).", ""]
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
                    help="quick mode fails above this TS step / bandwidth bound ratio (default 3)")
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
    if args.quick:
        failed = [t for t in res["targets"] if not t["met"] and "wall time" not in t["target"]]
        if failed:
            for t in failed:
                print(f"REGRESSION: {t['target']}: {t['measured']} (threshold {t['threshold']})", file=sys.stderr)
            return 1
    return 0
