"""The performance suite's quick mode (issue 7) as a user runs it: ``python -m benchmarks --quick``.

It must exit 0 (its own regression guard: the explicit step within 3 times its memory-bandwidth
bound, TS temperatures equal to a plain scipy loop's and, when PySPH is installed, to PySPH's)
and write every figure.  Results go to a temporary folder, not into the repository."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _median(s):
    assert set(s) >= {"median", "min", "max"}, s
    assert s["min"] <= s["median"] <= s["max"], s
    return s["median"]


def test_quick_benchmarks(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "--quick", "--results", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
    data = json.loads((tmp_path / "performance_quick.json").read_text())
    table = (tmp_path / "performance_quick.md").read_text()
    assert data["mode"] == "quick"

    bw = data["bandwidth"]
    assert _median(bw["one_process_GBps"]) > 0.1
    assert _median(bw["two_processes_GBps"]) > 0.1

    (case,) = data["step_vs_bound"].values()
    assert case["nnz"] > case["rows"] > 1000
    assert case["matmult_bytes"] == 12 * case["nnz"] + 4 * (case["rows"] + 1) + 16 * case["rows"]
    assert case["bound_s"] > 0
    for key in ("ts_step_s", "mult_s", "scipy_step_s", "triad_GBps"):
        assert _median(case[key]) > 0
    assert case["ts_step_over_bound"]["median_ratio"] <= 3.0
    assert case["agreement"]["ts_vs_scipy_max_rel_diff"] <= 1e-10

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

    rk = data["ranks"]
    assert _median(rk["ts_1rank_step_s"]) > 0 and _median(rk["ts_2ranks_step_s"]) > 0
    assert rk["agreement_1_vs_2_ranks"]["max_rel_diff"] <= 1e-10

    assert data["targets"] and all(t["met"] for t in data["targets"] if "wall time" not in t["target"])
    for heading in ("Memory bandwidth", "bandwidth bound", "PySPH", "Set-up cost", "1 rank against 2 ranks",
                    "Targets"):
        assert heading in table
