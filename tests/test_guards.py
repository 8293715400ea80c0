"""Explicit stability limit, the run-time guard, and SIGTERM: complete files or none."""
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, read_run, run_cli
from sphpetsc.merge import read_final

TINY = ["--set", "particles.per_side=9", "--no-fields", "--quiet"]


@pytest.mark.stability
def test_unstable_dt_refused_then_caught_by_the_guard(tmp_path):
    run_cli(["static-cuboid", *TINY, "--set", "run.end_tau=0.2", "--out", tmp_path / "a"], check=0)
    dt_stable = read_run(tmp_path / "a")[0]["dt_stable"]
    long = ["--set", "run.end_tau=2000", "--set", "run.output_every_tau=2000",
            "--set", f"run.dt={1.3 * dt_stable!r}"]
    proc = run_cli(["static-cuboid", *TINY, *long, "--out", tmp_path / "b"])
    assert proc.returncode == 2 and "dt_stable" in proc.stderr
    out = tmp_path / "c"
    proc = run_cli(["static-cuboid", *TINY, *long, "--allow-unstable", "--out", out])
    assert proc.returncode == 3, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "bound" in summary["failure"]["cause"] or "non-finite" in summary["failure"]["cause"]
    assert summary["failure"]["step"] > 0
    assert (out / "last_good" / "index.json").exists() and not (out / "final").exists()
    T = read_final(out, "last_good")["T"]
    assert np.isfinite(T).all()


@pytest.mark.stability
def test_sigterm_leaves_only_complete_files(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sphpetsc", "static-cuboid", "--set", "particles.per_side=21",
           "--set", "run.end_tau=40", "--set", "run.output_every_tau=0.2", "--no-fields", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = ""
    while "tau  0.200" not in line:               # wait until it is stepping
        line = proc.stdout.readline()
        assert line, proc.stderr.read()
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 3
    assert "interrupted" in (stdout + stderr)
    assert not list(out.glob(".*tmp*"))
    assert not (out / "final").exists()
    summary = json.loads((out / "summary.json").read_text())      # complete, parseable
    assert summary["failure"]["cause"] == "interrupted"
    assert summary["end_tau"] < 40
    # the message reports where the run really stopped (it once named the next output time)
    fail = summary["failure"]
    assert fail["step"] == summary["steps"] and fail["time_s"] == summary["end_time"]
    assert f"at step {fail['step']}, t = {fail['time_s']:.6g} s" in stdout + stderr


@pytest.mark.stability
def test_dt_auto(tmp_path):
    tau_unit = 1e-5 ** 2 / 4e-7                 # w0^2 / 4D of the cases (D = 1e-7 m^2/s)
    for ts, share in (("euler", 0.01), ("cn", 0.05)):
        out = tmp_path / f"auto-{ts}"
        run_cli(["static-cuboid", *TINY, "--set", "run.dt='auto'", "--set", "run.end_tau=0.2", "--out", out,
                 "-ts_type", ts], check=0)
        s = read_run(out)[0]
        want = share * tau_unit
        if ts == "euler":
            want = min(want, 0.9 * s["dt_stable"])
        assert s["dt"] == pytest.approx(want, rel=1e-12)
    out = tmp_path / "auto-moving"
    run_cli(["moving-cuboid", *TINY, "--set", "run.dt='auto'", "--set", "laser.nu=25", "--set", "laser.x0=-1.7e-4",
             "--set", "run.end_tau=0.2", "--out", out], check=0)
    s = read_run(out)[0]
    v = 25 * 4e-7 / 1e-5
    assert s["dt"] <= 0.1 * 1e-5 / v * (1 + 1e-12) and s["dt"] <= 0.9 * s["dt_stable"] * (1 + 1e-12)


def test_dt_auto_is_accurate(tmp_path):
    """"auto" must not trade accuracy for speed: its step's error in the beam-centre temperature at
    tau = 1 stays below 0.5 % of a 20 times smaller step (euler), and cn's below 0.1 %."""
    def centre(ts, dt):
        out = tmp_path / f"{ts}-{dt}"
        run_cli(["static-cuboid", "--set", "particles.per_side=15", "--set", f"run.dt={dt}", "--set",
                 "run.end_tau=1", "--set", "run.output_every_tau=1", "--no-fields", "--out", out,
                 "-ts_type", ts], check=0)
        s = read_run(out)[0]
        return s["beam_centre_history"][-1]["T"], s["dt"]
    reference, dt_auto = centre("cn", "'auto'")
    fine, _ = centre("cn", dt_auto / 20)
    assert abs(reference - fine) < 1e-3 * fine
    for ts, tol in (("euler", 5e-3), ("beuler", 5e-3)):
        coarse, _ = centre(ts, "'auto'")
        assert abs(coarse - fine) < tol * fine, (ts, coarse, fine)
