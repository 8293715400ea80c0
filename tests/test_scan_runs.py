"""Runs on scan paths (issue 13): the raster against the path-exact oracle, energy through turns,
jumps and power changes, ranks, several beams, the laser off, a spot leaving the body, and the
scan-path command line."""
import json

import numpy as np
import pytest

from conftest import read_run, run_cli
from sphpetsc.absorption import absorbed_power
from sphpetsc.geometry import build_particles
from sphpetsc.laser import Beam, Deposition
from sphpetsc.path import ScanPath, Segment
from sphpetsc.scene import load_scene

# A small raster for the runs that only compare runs with each other (ranks, beams).
SMALL = ["particles.per_side=14", "geometry.size=[1.4e-4, 1.4e-4, 4e-5]", "scan.tracks=3",
         "scan.track_length=3e-5", "scan.hatch=2e-5", "run.end_time=6e-4", "run.output_every=2e-4",
         "output.threshold=50.0", "output.probes=[[0.0, 0.0, 0.0]]"]


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


def test_raster_against_the_path_oracle(tmp_path):
    """The acceptance case at the static case's spacing: eq. 10 against the path oracle at every
    output time (within 3 w0 of the spot, and of the last spot once the laser is off) <= 2 %;
    deposited energy = the path's absorbed energy (absorption.py, its own time quadrature) to 1e-12
    although the steps straddle the path's turns and jumps."""
    out = tmp_path / "run"
    run_cli(["raster-cuboid", "--out", out, "--no-fields", "--quiet"], check=0)
    summary, _ = read_run(out)
    scene = load_scene("raster-cuboid")
    assert scene.dx == pytest.approx(1e-4 / 31, rel=1e-6)          # the static case's spacing
    by_tau = summary["error_vs_analytic"]["by_tau"]
    assert len(by_tau) == len(scene.output_taus) and max(by_tau.values()) <= 2.0, by_tau
    after = [float(t) for t in by_tau if scene.time_of_tau(float(t)) > scene.path.t_end]
    assert len(after) >= 2                                           # the cool-down is judged too
    # the steps do not line up with the segment ends: energy is exact through turns anyway
    dt = summary["dt"]
    ends = np.array([s.t1 for s in scene.path.segments])
    assert np.any(np.abs(ends / dt - np.round(ends / dt)) > 1e-3)
    e = summary["energy"]
    assert e["deposited_vs_absorbed"] <= 1e-12 and e["relative_imbalance"] <= 1e-12
    # all but exp(-alpha Lz) = 1e-7 of the beam is absorbed: the run deposited the whole path
    assert e["absorbed_J"] == pytest.approx(scene.path.energy(0, scene.end_time), rel=2e-7)
    assert len(summary["hot_region"]) == len(scene.output_taus)
    assert [p["peak_K"] > 0 for p in summary["probe_history"]] == [True] * 3


@pytest.mark.parametrize("ranks", [2, 3])
def test_raster_identical_on_any_number_of_ranks(tmp_path, ranks):
    one, many = tmp_path / "one", tmp_path / "many"
    run_cli(["raster-cuboid", *_sets(SMALL), "--out", one, "--no-fields", "--quiet"], check=0)
    run_cli(["raster-cuboid", *_sets(SMALL), "--out", many, "--no-fields", "--quiet"], ranks=ranks, check=0)
    (s1, f1), (sn, fn) = read_run(one), read_run(many)
    scale = np.abs(f1["T"]).max()
    assert np.abs(f1["T"] - fn["T"]).max() <= 1e-12 * scale
    assert sn["energy"]["deposited_J"] == pytest.approx(s1["energy"]["deposited_J"], rel=1e-12)
    assert sn["probe_history"][0]["peak_K"] == pytest.approx(s1["probe_history"][0]["peak_K"], rel=1e-12)
    for a, b in zip(s1["hot_region"], sn["hot_region"]):
        assert b["volume_m3"] == pytest.approx(a["volume_m3"], rel=1e-9)


def _beam_scene(tmp_path, beams):
    lines = ['name = "beams"', "[geometry]", "size = [1.4e-4, 1.4e-4, 4e-5]", "[particles]", "per_side = 14",
             "[run]", "end_time = 4e-4", "output_every = 2e-4", 'dt = "auto"']
    for power, x0, y0, speed in beams:
        lines += ["[[laser]]", f"power = {power}", "[laser.scan]", "tracks = 2", f"x0 = {x0}", f"y0 = {y0}",
                  "track_length = 2e-5", "hatch = 1e-5", f"speed = {speed}"]
    path = tmp_path / f"beams{len(beams)}_{abs(hash(tuple(beams)))}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_two_beams_are_the_sum_of_each(tmp_path):
    """The problem is linear: two beams on one body heat it by the sum of what each does alone."""
    a, b = (0.01, -3e-5, -2e-5, 0.15), (0.02, 1e-5, 1e-5, 0.3)
    finals = []
    for beams in ([a], [b], [a, b]):
        out = tmp_path / f"run{len(finals)}"
        run_cli([_beam_scene(tmp_path, beams), "--out", out, "--no-fields", "--quiet"], check=0)
        finals.append(read_run(out))
    (_, fa), (_, fb), (sab, fab) = finals
    assert np.abs(fab["T"] - (fa["T"] + fb["T"])).max() <= 1e-12 * np.abs(fab["T"]).max()
    assert sab["energy"]["deposited_vs_absorbed"] <= 1e-12
    assert sab["effects"][-1] == "laser_pathx2"


def _deposition(scene):
    p = build_particles(scene)
    cell = p.cell[:p.n_solid]
    return Deposition(lateral=cell[:, :2], depth=-cell[:, 2], dx=p.dx)


@pytest.mark.parametrize("deposition", ["cell", "point"])
def test_a_step_straddling_a_turn_jump_and_power_change_deposits_the_path_energy(tmp_path, deposition):
    """One long step over a line, a turn, a laser-off jump, a dwell at half power and a second line:
    what the deposition puts in equals what absorption.py (its own quadrature, exact geometry)
    says the body absorbs over that step."""
    s = load_scene("static-cuboid", ["particles.per_side=15", f"laser.deposition='{deposition}'",
                                     "laser.eta=0.7"])
    dep = _deposition(s)
    if deposition == "point":
        dep = Deposition(lateral=dep.lateral, depth=dep.depth, dx=dep.dx,
                         nodes=tuple(np.unique(np.round(dep.lateral[:, a] / dep.dx, 6)) * dep.dx for a in (0, 1)))
    segs = [Segment(0.0, 1e-4, (-2e-5, 0, 0), (2e-5, 0, 0), 0.01),
            Segment(1e-4, 1.5e-4, (2e-5, 0, 0), (2e-5, 2e-5, 0), 0.01),        # a turn
            Segment(1.5e-4, 1.6e-4, (2e-5, 2e-5, 0), (-2e-5, 2e-5, 0), 0.0),   # laser-off jump
            Segment(1.6e-4, 2.0e-4, (-2e-5, 2e-5, 0), (-2e-5, 2e-5, 0), 0.005),  # dwell, half power
            Segment(2.0e-4, 3.0e-4, (-2e-5, 2e-5, 0), (1e-5, -1e-5, 0), 0.01)]  # a diagonal line
    path = ScanPath(segs)
    beam = Beam.from_laser(s.laser, path)
    import dataclasses
    scene = dataclasses.replace(s, paths=(path,))
    for t0, t1 in ((0.7e-4, 2.3e-4), (1.49e-4, 1.61e-4), (1.5e-4, 1.6e-4), (0.0, 3.0e-4)):
        power = dep.power(beam, t0, t1)
        assert power.sum() == pytest.approx(absorbed_power(scene, t0, t1), rel=1e-12)
        assert np.all(power >= 0)
    assert dep.power(beam, 1.51e-4, 1.59e-4).sum() == 0.0               # laser off: nothing


def test_laser_off_steps_do_no_source_work():
    """Through the jumps, dwells and the cool-down the stepper never calls the deposition."""
    from mpi4py import MPI
    from sphpetsc.simulation import set_up
    scene = load_scene("raster-cuboid", SMALL)
    sim = set_up(scene, ts_type="euler", comm=MPI.COMM_WORLD)
    source = next(t for t in sim.problem.terms if t.name == "laser")
    calls = []
    fill = source.fill
    source.fill = lambda t0, t1, out: calls.append((t0, t1)) or fill(t0, t1, out)
    ends = [0.0]
    sim.stepper.monitors.append(lambda t, T: ends.append(t))
    T = sim.heat_capacity.duplicate()
    T.set(0.0)
    sim.stepper.start(T)
    sim.stepper.advance_to(scene.end_time)
    assert calls and all(scene.path.lit(t0, t1) for t0, t1 in calls)
    lit_steps = sum(scene.path.lit(t0, t1) for t0, t1 in zip(ends[:-1], ends[1:]))
    # every lit step calls it once; no off step does (and they are many: jumps, dwells, cool-down)
    assert len(calls) == lit_steps and lit_steps < len(ends) - 1 - 50
    from sphpetsc.absorption import absorbed_energy
    assert sim.stepper.state.deposited_J == pytest.approx(absorbed_energy(scene, scene.end_time), rel=1e-12)


def test_auto_step_limits_the_spot_travel():
    s = load_scene("raster-cuboid", ["scan.speed=2.0", "run.end_time=2e-4"])
    from mpi4py import MPI
    from sphpetsc.simulation import set_up
    sim = set_up(s, ts_type="beuler", comm=MPI.COMM_WORLD)
    assert sim.dt == pytest.approx(0.1 * s.laser.w0 / 2.0, rel=1e-12)


def test_spot_leaving_the_body_warns_once_and_runs_on(tmp_path):
    out = tmp_path / "run"
    proc = run_cli(["raster-cuboid", *_sets(SMALL + ["scan.track_length=3e-4", "scan.tracks=1"]),
                    "--out", out, "--no-fields"], check=0)
    summary, _ = read_run(out)
    leaving = [w for w in summary["warnings"] if "leaves the body" in w]
    assert len(leaving) == 1 and proc.stdout.count("leaves the body") == 1
    scene = load_scene("raster-cuboid", SMALL + ["scan.track_length=3e-4", "scan.tracks=1"])
    assert summary["energy"]["deposited_J"] < 0.6 * scene.path.energy(0, scene.end_time)
    assert summary["energy"]["deposited_vs_absorbed"] <= 1e-12


def test_scan_path_command_round_trip(tmp_path):
    """python -m sphpetsc scan-path writes the raster so that a scene reading the file gets the
    same segments (and the same run)."""
    target = tmp_path / "raster.scanpath"
    run_cli(["scan-path", "raster-cuboid", "--format", "additivefoam", "--out", target], check=0)
    assert target.read_text().splitlines()[0].split()[0] == "Mode"
    raster = load_scene("raster-cuboid")
    scene_file = tmp_path / "from_file.toml"
    text = (raster.source and open(raster.source).read())
    text = text.split("[scan]")[0] + "\n".join(
        ["path = " + json.dumps(str(target)), 'path_format = "additivefoam"', "", "[output]"]) + text.split("[output]")[1]
    scene_file.write_text(text)
    from_file = load_scene(str(scene_file))
    a = np.array(raster.path.as_rows())
    b = np.array(from_file.path.as_rows())
    # the file adds AdditiveFOAM's implicit zero-power spot at the origin, of zero length here
    lit_a, lit_b = a[a[:, -1] > 0], b[b[:, -1] > 0]
    assert np.allclose(lit_a, lit_b, rtol=1e-12, atol=1e-18)
    assert from_file.path.energy(0, 1) == pytest.approx(raster.path.energy(0, 1), rel=1e-12)
    proc = run_cli(["scan-path", "raster-cuboid", "--format", "gcode"])
    assert proc.returncode == 2 and "--format" in proc.stderr and "additivefoam" in proc.stderr


@pytest.mark.parametrize("overrides,needle", [
    (["laser.path='p.txt'"], "laser.path_format: required"),
    (["laser.path='p.txt'", "laser.path_format='gcode'"], "laser.path_format: unknown format"),
    (["laser.path='nowhere.txt'", "laser.path_format='additivefoam'"], "not found"),
    (["laser.path='p.txt'", "laser.path_format='additivefoam'", "laser.velocity=0.1"], "laser.path"),
    (["laser.path_format='additivefoam'"], "laser.path_format: given without laser.path"),
    (["laser.2.power=1"], "one beam"),
])
def test_bad_path_keys_name_the_key(tmp_path, overrides, needle):
    (tmp_path / "p.txt").write_text("Mode X Y Z Power Param\n1 0 0 0 0.01 1e-4\n")
    scene = tmp_path / "s.toml"
    scene.write_text('[laser]\npower = 0.01\n')
    proc = run_cli([scene, *_sets(overrides), "--out", tmp_path / "o"])
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_path_file_relative_to_the_scene(tmp_path):
    folder = tmp_path / "case"
    folder.mkdir()
    (folder / "p.txt").write_text("Mode X Y Z Power Param\n1 0 0 0 0.01 2e-4\n0 1e-5 0 0 0.01 0.1\n")
    (folder / "s.toml").write_text('[laser]\npower = 0.01\npath = "p.txt"\npath_format = "additivefoam"\n')
    s = load_scene(str(folder / "s.toml"))
    assert s.path.t_end == pytest.approx(2e-4 + 1e-5 / 0.1)
    assert s.end_time == pytest.approx(s.path.t_end)      # the run ends with the path by default
