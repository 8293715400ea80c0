"""Checkpoint and restart (--checkpoint-every, --restart, SIGTERM): a restarted run ends where the
uninterrupted one does, bitwise for euler and the fixed-step implicit schemes."""
import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, read_run, run_cli

# euler, 10000 steps of 1183 particles: long enough for a SIGTERM to land in the middle
LONG = ["static-cuboid", "--set", "particles.per_side=13", "--set", "run.end_tau=20",
        "--set", "run.output_every_tau=1", "--quiet"]
# beuler / bdf with steps of 0.016 tau: a checkpoint at 0.15 lands inside the second output interval
IMPLICIT = ["static-cuboid", "--set", "particles.per_side=9", "--set", "run.end_tau=0.4", "--no-fields",
            "--quiet", "-ts_time_step", "4e-6"]
# a moving beam on a raster with laser-off jumps, probes at every step and the hot region
RASTER = ["raster-cuboid", "--set", "particles.per_side=14", "--set", "geometry.size=[1.4e-4, 1.4e-4, 4e-5]",
          "--set", "scan.tracks=3", "--set", "scan.track_length=3e-5", "--set", "scan.hatch=2e-5",
          "--set", "run.end_time=6e-4", "--set", "run.output_every=2e-4", "--set", "output.threshold=50.0",
          "--set", "output.probes=[[0.0, 0.0, 0.0]]", "--no-fields", "--quiet"]
# what may differ between a run and its restarted twin: timings, the restart's own record, the work
# estimate (measured from the restart), and the Lanczos bound's last digits (not seeded in BLAS)
NOT_COMPARED = {"timings_s", "effects_s", "work_estimate", "restarted", "dt_stable", "dt_stable_gershgorin"}


def restart_copy(run_dir, to):
    """A run folder holding only run_dir's checkpoint: as if the run had stopped where it was written."""
    to.mkdir()
    shutil.copytree(run_dir / "checkpoint", to / "checkpoint")
    return to


def meta(run_dir):
    return json.loads((run_dir / "checkpoint" / "meta.json").read_text())


def outputs(run_dir) -> dict:
    """Every file a run wrote (relative path: bytes), but summary.json (timings) and the checkpoint."""
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*"))
            if p.is_file() and p.name != "summary.json" and p.relative_to(run_dir).parts[0] != "checkpoint"}


def assert_same_run(a, b, *, exact=True, skip=()):
    sa, fa = read_run(a)
    sb, fb = read_run(b)
    assert sb["steps"] == sa["steps"] and sb["end_time"] == sa["end_time"]
    for key in fa:
        if exact:
            assert np.array_equal(fa[key], fb[key], equal_nan=True), key
        else:
            np.testing.assert_allclose(fb[key], fa[key], rtol=0, atol=1e-12 * np.nanmax(np.abs(fa[key])) + 1e-300)
    differ = sorted(k for k in set(sa) | set(sb) if sa.get(k) != sb.get(k) and k not in NOT_COMPARED | set(skip))
    if exact:
        assert differ == [], differ
        files_a, files_b = outputs(a), outputs(b)       # the final state, probes, histories, fields
        assert sorted(files_b) == sorted(files_a)
        assert [name for name in files_a if files_b[name] != files_a[name]] == []
    return sa, sb


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """LONG uninterrupted, without --checkpoint-every."""
    out = tmp_path_factory.mktemp("ckpt") / "reference"
    run_cli([*LONG, "--out", out], check=0)
    assert not (out / "checkpoint").exists()          # a complete run without the option writes none
    return out


def test_euler_restart_at_half_time_is_bitwise(reference, tmp_path):
    """A checkpoint at tau 10 (half of 20): the run with it is the run without (checkpoints do not
    bend the steps), and the run continued from it ends bitwise where the uninterrupted one does,
    with the same summary (energy audit, histories, errors) and the same files."""
    full = tmp_path / "full"
    run_cli([*LONG, "--no-fields", "--checkpoint-every", "10", "--out", full], check=0)
    m = meta(full)
    assert m["reason"] == "every" and m["tau"] == pytest.approx(10.0, abs=1e-3) and m["next_output"] == 9
    assert m["stepper"]["step"] == 5000 and m["ranks"] == 1
    assert not list(full.glob(".checkpoint*"))                  # the temporary folders are gone
    assert np.array_equal(read_run(full)[1]["T"], read_run(reference)[1]["T"])
    half = restart_copy(full, tmp_path / "half")
    run_cli(["run", "--restart", half], check=0)
    s_full, s_half = assert_same_run(full, half)
    assert s_half["energy"] == s_full["energy"]
    assert s_half["restarted"][0]["step"] == 5000 and s_half["restarted"][0]["reason"] == "every"


def test_sigterm_then_restart_equals_the_uninterrupted_run(reference, tmp_path):
    """SIGTERM once the first checkpoint is there: the run stops after the step under way (exit 3),
    writes a checkpoint of that state, and --restart DIR runs it to the end: final state, summary,
    probes and field files (the stopped run's and the restart's) equal to the uninterrupted run's, and
    no file of the stopped attempt left over (its last good state)."""
    out = tmp_path / "stopped"
    cmd = [sys.executable, "-m", "sphpetsc", *LONG, "--checkpoint-every", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (out / "checkpoint" / "meta.json").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 300                      # a hang guard, not a timing
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 3, stderr
    stopped = json.loads((out / "summary.json").read_text())
    assert stopped["failure"]["cause"] == "interrupted" and stopped["end_tau"] < 20
    m = meta(out)
    assert m["reason"] == "interrupted" and m["stepper"]["step"] == stopped["steps"]
    assert m["stepper"]["t"] == stopped["end_time"]
    assert not list(out.glob(".checkpoint*"))
    run_cli(["run", "--restart", out], check=0)
    assert_same_run(reference, out)
    assert any("vtu" in name for name in outputs(out))


@pytest.mark.parametrize("scheme, bound", [("beuler", 0.0), ("bdf", 2e-4)])
def test_implicit_restart(scheme, bound, tmp_path):
    """beuler from a checkpoint inside an output interval: bitwise (so within 1e-12).  bdf keeps its
    previous states inside PETSc, where a checkpoint cannot reach them: the restart restarts its
    history (its start-up as at t = 0), measured here at 1.0e-4 of max T with steps of 0.016 tau."""
    full = tmp_path / "full"
    extra = ["-ts_adapt_type", "none"] if scheme == "bdf" else []
    run_cli([*IMPLICIT, "-ts_type", scheme, *extra, "--checkpoint-every", "0.15", "--out", full], check=0)
    m = meta(full)
    assert m["tau"] == pytest.approx(0.312) and m["next_output"] == 1 and m["petsc_options"]["ts_type"] == scheme
    part = restart_copy(full, tmp_path / "part")
    run_cli(["run", "--restart", part], check=0)              # the checkpoint's PETSc options come back
    T_full, T_part = read_run(full)[1]["T"], read_run(part)[1]["T"]
    difference = np.max(np.abs(T_part - T_full)) / np.max(np.abs(T_full))
    assert difference <= max(bound, 1e-12), difference
    if scheme == "beuler":
        assert_same_run(full, part)               # the solver counts too: those before the restart are kept
        s = read_run(part)[0]
        assert s["ts_type"] == "beuler" and s["energy"] == read_run(full)[0]["energy"]


def test_two_ranks_restart(tmp_path):
    """mpirun -n 2 on a raster (moving beam, laser-off jumps, probes every step, hot region): the
    restart on 2 ranks is bitwise the uninterrupted run; on 1 rank it is refused."""
    full = tmp_path / "full"
    run_cli([*RASTER, "--checkpoint-every", "1.3", "--out", full], ranks=2, check=0)
    m = meta(full)
    assert m["ranks"] == 2 and m["tau"] == pytest.approx(1.3, abs=1e-9) and m["next_output"] == 1
    part = restart_copy(full, tmp_path / "part")
    run_cli(["run", "--restart", part], ranks=2, check=0)
    s_full, s_part = assert_same_run(full, part)
    assert s_part["probe_history"] == s_full["probe_history"] and s_part["hot_region"] == s_full["hot_region"]
    proc = run_cli(["run", "--restart", part])
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "2 MPI rank(s), this run has 1" in proc.stderr


@pytest.fixture(scope="module")
def small_checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "small"
    run_cli(["static-cuboid", "--set", "particles.per_side=9", "--set", "run.end_tau=0.4", "--no-fields",
             "--quiet", "--checkpoint-every", "0.2", "--out", out], check=0)
    return out


@pytest.mark.parametrize("name, args, needle", [
    ("no-checkpoint", ["static-cuboid", "--restart", "{empty}"], "no checkpoint in this folder"),
    ("no-folder", ["run", "--restart", "{tmp}/nothere"], "no such folder"),
    ("other-scene", ["static-cuboid", "--set", "particles.per_side=11", "--set", "run.end_tau=0.4",
                     "--restart", "{ckpt}"], "particles.per_side = 11 here, 9 in the checkpoint"),
    ("other-case", ["neumann-cuboid", "--restart", "{ckpt}"], "another scene"),
    ("other-out", ["run", "--restart", "{ckpt}", "--out", "{tmp}/elsewhere"], "--out"),
    ("every-zero", ["static-cuboid", "--checkpoint-every", "0", "--out", "{tmp}/run"], "--checkpoint-every 0"),
    ("every-negative", ["static-cuboid", "--checkpoint-every", "-1", "--out", "{tmp}/run"], "--checkpoint-every -1"),
    ("every-nan", ["static-cuboid", "--checkpoint-every", "nan", "--out", "{tmp}/run"], "--checkpoint-every nan"),
    ("every-word", ["static-cuboid", "--checkpoint-every", "often", "--out", "{tmp}/run"], "--checkpoint-every"),
])
def test_bad_restart_and_checkpoint_options(name, args, needle, small_checkpoint, tmp_path):
    """One line on stderr naming what is wrong, exit 2, nothing written."""
    (tmp_path / "empty").mkdir()
    before = sorted(p.name for p in small_checkpoint.rglob("*"))
    args = [a.format(tmp=tmp_path, empty=tmp_path / "empty", ckpt=small_checkpoint) for a in args]
    proc = run_cli(args)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and needle in proc.stderr, proc.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "elsewhere").exists()
    assert list((tmp_path / "empty").iterdir()) == []
    assert sorted(p.name for p in small_checkpoint.rglob("*")) == before
