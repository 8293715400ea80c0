"""The performance suite's quick mode (issues 7 and 11) as a user runs it: ``python -m benchmarks --quick``.

It must exit 0 (its own regression guard: the explicit step within GUARD_RATIO times its
memory-bandwidth bound, no measured kernel faster than its bound, TS temperatures equal to a
plain scipy loop's and, when PySPH is installed, to PySPH's) and write every figure, with the
bound's byte counts and the kernel that defines it.  Results go to a temporary folder, not into
the repository.  The first tests check the bound's pieces on their own, in a second or so."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.performance import bandwidth, suite

ROOT = Path(__file__).resolve().parent.parent


def _median(s):
    assert set(s) >= {"median", "min", "max"}, s
    assert s["min"] <= s["median"] <= s["max"], s
    return s["median"]


def test_c_kernels_count_every_byte():
    k = bandwidth.CKernels(4e6)
    wa = k.build_info["write_allocate_counted"]
    assert wa == (not k.build_info["streaming_stores_in_assembly"])
    n = k.n
    assert k.bytes("c_sum") == 8 * n
    assert k.bytes("c_dot") == 16 * (n // 2)
    assert k.bytes("c_sum4") == 32 * (n // 4)
    assert k.bytes("c_copy") == (24 if wa else 16) * (n // 2)
    assert k.bytes("c_triad") == (32 if wa else 24) * (n // 3)
    for name in bandwidth.C_KERNELS:
        assert k.run(name) > 0
    assert set(bandwidth.C_KERNELS) <= set(bandwidth.KERNELS)
    assert k.read_bytes("c_sum") == 8 * n and k.read_bytes("c_copy") == (16 if wa else 8) * (n // 2)
    # the assembly scan that decides whether the write-allocate is counted
    assert bandwidth.STREAMING_STORE.search("\tvmovntpd %zmm0, (%rdi)")
    assert bandwidth.STREAMING_STORE.search("\tcall\tmemcpy@PLT")
    assert not bandwidth.STREAMING_STORE.search("\tvmovupd %ymm0, (%rdi,%rax)")


def _rates(gbps):
    return [{"total": {"c_sum": g, "c_copy": 0.5 * g}, "read": {"c_sum": g, "c_copy": g / 3}} for g in gbps]


def _case(ts_times, nbytes, gbps):
    bw = suite.kernel_rounds(_rates(gbps))
    vb = suite.versus_bound(ts_times, nbytes, bw)
    return {"moving_source": False, "vs_bound": {"ts_step_s": vb},
            "agreement": {"ts_vs_scipy_max_rel_diff": 0.0}}


def test_a_kernel_faster_than_its_bound_fails_the_suite():
    bw = suite.kernel_rounds(_rates([10.0, 12.0]))
    assert bw["defining_kernel"] == "c_sum" and bw["best_GBps"] == 12.0 and bw["read"]["defining_kernel"] == "c_sum"
    slow = _case([2.0, 2.2], 10e9, [10.0, 12.0])["vs_bound"]["ts_step_s"]
    assert slow["bound_s"] == 10e9 / 11e9 and not slow["beats_bound"] and slow["best_ratio"] == 2.0 / (10 / 12)
    for quick in (True, False):
        res = {"step_vs_bound": {"x": _case([0.5, 0.9], 10e9, [10.0, 12.0])}, "pysph": {}, "elapsed_s": 1.0}
        bound = [t for t in suite.targets(res, quick) if t["kind"] == "bound"]
        assert bound and not bound[0]["met"], bound        # 0.5 s < 10 GB / 12 GB/s


def test_the_read_ceiling_binds_a_read_dominated_kernel():
    """Two measured ceilings: all bytes at the fastest bandwidth (here c_copy's 20 GB/s: reads and
    writes), reads at the fastest read rate (c_sum's 10 GB/s).  A kernel of 10 GB, 9 GB of them read,
    cannot take less than 0.9 s, so 0.7 s beats the bound, which the all-bytes ceiling alone (0.5 s)
    would not show."""
    rates = [{"total": {"c_sum": 10.0, "c_copy": 20.0}, "read": {"c_sum": 10.0, "c_copy": 20.0 / 3}}] * 2
    bw = suite.kernel_rounds(rates)
    vb = suite.versus_bound([0.7, 0.8], 10e9, bw, read_bytes=9e9)
    assert vb["binding_ceiling"] == "reads" and vb["bound_s"] == 0.9 and vb["beats_bound"]
    assert vb["all_bytes_ratio"] == 0.75 / 0.5
    assert not suite.versus_bound([0.95], 10e9, bw, read_bytes=9e9)["beats_bound"]


@pytest.mark.alone             # bandwidth and step times measured in one run, compared: the machine to itself
def test_quick_benchmarks(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--results", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
    data = json.loads((tmp_path / "performance_quick.json").read_text())
    table = (tmp_path / "performance_quick.md").read_text()
    assert data["mode"] == "quick"

    bw = data["bandwidth"]
    above_cache = [e for e in bw["sizes"].values() if e["1_process"]["ws_bytes_total"] > 480 * 2 ** 20]   # the last-level cache
    assert above_cache
    for entry in bw["sizes"].values():
        for procs in ("1_process", "2_processes"):
            e = entry[procs]
            assert set(e["kernels_GBps"]) == set(bandwidth.KERNELS)
            assert e["defining_kernel"] == max(e["kernels_GBps"], key=lambda k: e["kernels_GBps"][k]["median"])
            assert _median(e["GBps"]) > 0.1

    (case,) = data["step_vs_bound"].values()
    assert case["nnz"] > case["rows"] > 1000
    tr = case["traffic"]
    terms, ib, sb = tr["total"]["matmult_terms"], tr["index_bytes"], tr["scalar_bytes"]
    assert terms["entries"] == (sb + ib) * case["nnz"]
    assert terms["row_offsets"] == ib * (case["rows"] + 1)
    assert terms["x_read"] == sb * case["rows"] and terms["y_write_and_allocate"] == 2 * sb * case["rows"]
    assert case["matmult_bytes"] == sum(terms.values())
    assert tr["step_events_per_step"]["MatMult"] == 1 and not tr["uncounted_events"]
    assert case["ts_step_bytes"] > case["matmult_bytes"]
    assert tr["total"]["matmult_read_bytes"] == case["matmult_bytes"] - sb * case["rows"]
    assert case["bandwidth"]["defining_kernel"] in bandwidth.KERNELS
    for key in ("ts_step_s", "mult_s", "scipy_step_s"):
        assert _median(case[key]) > 0
    assert case["vs_bound"]["ts_step_s"]["bytes"] == case["ts_step_bytes"]
    assert case["vs_bound"]["mult_s"]["bytes"] == case["matmult_bytes"]
    assert case["vs_bound"]["ts_step_s"]["median_ratio"] <= suite.GUARD_RATIO
    assert case["agreement"]["ts_vs_scipy_max_rel_diff"] <= 1e-10

    rk = data["ranks"]
    assert _median(rk["ts_1rank_step_s"]) > 0 and _median(rk["ts_2ranks_step_s"]) > 0
    assert rk["agreement_1_vs_2_ranks"]["max_rel_diff"] <= 1e-10
    assert rk["traffic_2ranks"]["total"]["ghosts"] > 0
    assert rk["matmult_bytes_2ranks"] > case["matmult_bytes"]           # + ghosts, off-diagonal offsets

    # no measured kernel ran faster than its bound
    checks = list(suite.bound_checks(data))
    assert len(checks) >= 7, [c[0] for c in checks]
    for label, vb in checks:
        assert vb["bound_s"] > 0 and vb["best_bound_s"] <= vb["bound_s"], label
        assert vb["best_ratio"] >= 1.0 and not vb["beats_bound"], (label, vb["best_ratio"])

    p = data["pysph"]
    if "skipped" in p:
        assert "PySPH" in p["skipped"] and "PySPH" in table
    else:
        for kind, e in p["integrators"].items():
            assert _median(e["step_s"]) > 0
            assert e["max_rel_diff"] <= 1e-10, (kind, e["max_rel_diff"])
            assert e["same_steps"]

    su = data["setup"]
    assert len(su["sizes"]) == 3
    for entry in su["sizes"].values():
        for phases in entry["ranks"].values():
            assert _median(phases["setup"]) > 0
            assert _median(phases["operator"]) > 0
    for r in ("1", "2"):
        assert 0.3 < su["growth_exponent"][r]["setup"] < 3.0

    assert data["targets"] and all(t["met"] for t in data["targets"] if "wall time" not in t["target"])
    assert any(t["kind"] == "bound" for t in data["targets"])
    for heading in ("Memory bandwidth", "bandwidth bound", "write-allocate", "Bound = ", "PySPH",
                    "Set-up cost", "1 rank against 2 ranks", "Targets"):
        assert heading in table


def test_path_step_benchmark_runs_and_records(tmp_path):
    """benchmarks.performance.path_step at a small size (the figure itself is the 1e6 run's): both
    step times recorded, every timed path step on the lit first track, the fill timed."""
    proc = subprocess.run([sys.executable, "-m", "benchmarks.performance.path_step", "--per-side", "20",
                           "--repeats", "3", "--steps", "5", "--results", str(tmp_path)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode in (0, 1), proc.stderr           # 1: the small case missed the target
    data = json.loads((tmp_path / "path_step.json").read_text())
    assert data["timed_on_first_track"] and data["path_effects"][-1] == "laser_path"
    assert len(data["step_s"]["path"]) == len(data["step_s"]["static"]) == 3
    assert data["ratio_path_over_static"] > 0 and data["source_fill_s"]["median"] > 0
    assert (tmp_path / "path_step.md").read_text().count("path / static") == 1


def test_time_limits_benchmark_runs_and_records(tmp_path):
    """benchmarks.performance.time_limits at its quick sizes: every operation timed per repeat, its
    case recorded, no limit checked (the limits are the full sizes'); bad --repeats exits 2."""
    cmd = [sys.executable, "-m", "benchmarks.performance.time_limits", "--quick", "--results", str(tmp_path)]
    proc = subprocess.run([*cmd, "--repeats", "2"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((tmp_path / "time_limits_quick.json").read_text())
    ops = data["operations"]
    assert sorted(ops) == ["analytic_raster", "chords", "cluster_absorption", "powder_setup"]
    for r in ops.values():
        assert len(r["seconds"]) == 2 and min(r["seconds"]) > 0
        assert r["limit_s"] is None and r["holds"] is None
    assert ops["powder_setup"]["case"]["particles"] > 1000
    assert ops["analytic_raster"]["case"] == {"points": 400, "segments": 30}
    assert 0.5 < ops["cluster_absorption"]["case"]["absorbed_fraction"] <= 1.0
    assert (tmp_path / "time_limits_quick.md").read_text().count("| analytic T on a raster |") == 1
    bad = subprocess.run([*cmd, "--repeats", "0"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert bad.returncode == 2 and "--repeats" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.alone             # no kernel faster than the bandwidth measured in the same run
def test_step_bound_benchmark_runs_and_records(tmp_path):
    """benchmarks.performance.step_bound at its smoke size (the figures are the 1e6 run's): every
    storage format timed on 1 rank and the solver's (in its own step and in TSEULER's), AIJ and SELL
    on 2, the bytes as stored, the same temperatures, no kernel faster than its bound."""
    proc = subprocess.run([sys.executable, "-m", "benchmarks.performance.step_bound", "--quick",
                           "--results", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    data = json.loads((tmp_path / "step_bound_quick.json").read_text())
    a = data["analysis"]
    rows, nnz = a["rows"], a["nnz"]
    one, two = a["ranks"]["1"]["formats"], a["ranks"]["2"]["formats"]
    assert (set(one) >= {"solver", "solver_tseuler", "aij", "sell", "c_f64_scalar", "f32_scalar"}
            and set(two) == {"solver", "solver_tseuler", "aij", "sell"})
    assert one["aij"]["stored_entries"] == nnz == two["aij"]["stored_entries"]
    assert one["solver"]["stored_entries"] == nnz == two["solver"]["stored_entries"]
    assert one["solver"]["read_bytes_terms"] == one["aij"]["read_bytes_terms"]     # the same arrays
    # the solver's fused step reads its source and TSStep's own copy of the state; TSEULER's step
    # also its AYPX, its copy back, the stepper's copy of the last good state and the guard's norm
    n8 = 8 * rows
    own = a["ranks"]["1"]["own_vec_read_bytes_per_step"]
    assert own["solver"] == 2 * n8 and own["solver_tseuler"] == 7 * n8
    assert a["ranks"]["1"]["vec_read_bytes_per_step"] == 8 * n8            # and PETSc's AXPY of the source
    assert one["sell"]["stored_entries"] >= nnz and one["f32_scalar"]["stored_entries"] == nnz - rows
    assert one["aij"]["read_bytes_terms"]["entries"] == 12 * nnz
    assert one["f32_scalar"]["read_bytes_terms"]["values"] == 4 * (nnz - rows)
    assert one["f32_scalar"]["matmult_read_bytes"] < one["aij"]["matmult_read_bytes"]
    for r, fm in (("1", one), ("2", two)):
        for kind, f in fm.items():
            assert _median(f["ts_step_s"]) > 0 and _median(f["mult_s"]) > 0, (r, kind)
            assert f["ts_vs_bound"]["best_ratio"] >= 1.0 and f["mult_vs_bound"]["best_ratio"] >= 1.0, (r, kind)
            assert f["max_rel_diff_vs_aij"] <= (1e-6 if kind.startswith("f32") else 1e-12), (r, kind)
    assert a["ranks"]["2"]["bandwidth"]["read"]["GBps"]["median"] > 0
    assert {"solver", "aij"} <= set(a["speedup_2_over_1"]) and any("2 ranks vs 1" in t["target"] for t in a["targets"])
    table = (tmp_path / "step_bound_quick.md").read_text()
    assert "Read bandwidth" in table and "2 ranks against 1" in table and "Targets" in table
