"""reference_fem on scan paths and several beams: the exact absorbed energy of a raster, the step
load exact across a laser switch-off, superposition of beams, the straight pass unchanged, the
mesh refined along every lit segment, and the FEM against the path-exact oracle
(sphpetsc.analytic_path) converging under refinement.

Small meshes (level -4 .. -2) and short runs, plus the two command lines on a short raster:
the file runs in about 30 s.
"""

import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import run_cli
from skfem import ElementTetP2

from reference_fem import build_mesh, errors, solve
from reference_fem import source as src
from reference_fem.mesh import MeshParams, UNIT, _size_expression
from reference_fem.solver import SourceOperator, _mean_load
from sphpetsc.path import ScanPath, Segment
from sphpetsc.scene import load_scene

EXACT = 1e-10


def _independent_energy(scene, t_end):
    """sum over beams and lit segments of eta P (overlap with [0, t_end]) (1 - exp(-alpha Lz)):
    every spot centre lies > 6 w0 inside the top face, so the lateral share is 1 to 1e-17."""
    lz = scene.body_size[2]
    total = 0.0
    for las, path in zip(scene.lasers, scene.paths):
        for seg in path.segments:
            overlap = max(0.0, min(seg.t1, t_end) - max(seg.t0, 0.0))
            total += las.eta * seg.power * overlap * -math.expm1(-las.alpha * lz)
    return total


# ---------------------------------------------------------------------------------------------
# (1) the absorbed energy of a raster

@pytest.mark.parametrize("t_end", [None, 5.0e-4, 1.0e-3])       # the run's end, mid-track, in a dwell/jump
def test_absorbed_energy_of_a_raster_is_the_sum_over_its_segments(t_end):
    scene = load_scene("raster-cuboid", ["laser.eta=0.7", "scan.power=0.013"])
    t_end = scene.end_time if t_end is None else t_end
    assert len(scene.path) == 13
    # every lit centre far inside the top face
    x0, x1, y0, y1 = scene.path.bbox()
    lx, ly, _ = scene.body_size
    assert min(lx / 2 - max(-x0, x1), ly / 2 - max(-y0, y1)) > 6 * scene.laser.w0
    expected = _independent_energy(scene, t_end)
    assert src.absorbed_energy(scene, t_end) == pytest.approx(expected, rel=EXACT)
    # the power is right-continuous and zero while the laser is off
    seg = scene.path.segments[1]
    assert seg.power == 0 and src.absorbed_power(scene, 0.5 * (seg.t0 + seg.t1)) == 0.0


def _two_beam_toml(tmp_path, beams=(1, 2)):
    tables = {1: """
[[laser]]
power = 0.01
eta = 0.8
x0 = -2.0e-5
y0 = -1.5e-5
velocity = 0.1
""", 2: """
[[laser]]
power = 0.02
w0 = 1.4e-5
alpha = 1.0e5
eta = 0.6
radius = "caustic"
waist_depth = 5.0e-6
wavelength = 1.06e-6

[laser.scan]
tracks = 2
track_length = 3.0e-5
hatch = 1.5e-5
speed = 0.2
dwell = 2.0e-5
y0 = 5.0e-6
"""}
    text = f"""
name = "two-beams-{''.join(map(str, beams))}"
[geometry]
shape = "cuboid"
size = [1.6e-4, 1.6e-4, 6.0e-5]
[particles]
per_side = 32
[boundary]
dirichlet = ["xmin", "xmax", "ymin", "ymax", "zmin"]
[run]
end_time = 3.0e-4
output_every = 1.0e-4
""" + "".join(tables[b] for b in beams)
    p = tmp_path / f"beams{''.join(map(str, beams))}.toml"
    p.write_text(text)
    return load_scene(str(p))


def test_absorbed_energy_of_two_beams_sums_them(tmp_path):
    both = _two_beam_toml(tmp_path)
    assert len(both.lasers) == 2 and both.paths[0].linear is not None and both.paths[1].linear is None
    one, two = _two_beam_toml(tmp_path, (1,)), _two_beam_toml(tmp_path, (2,))
    for t_end in (both.end_time, 1.7e-4):
        e = src.absorbed_energy(both, t_end)
        assert e == pytest.approx(src.absorbed_energy(one, t_end) + src.absorbed_energy(two, t_end), rel=1e-13)
        # beam 1 has a constant radius: its share is the closed form; beam 2 (caustic) by its own
        # depth quadrature: compare with the constant-radius formula only loosely (zR >> 1/alpha)
        assert src.absorbed_energy(one, t_end) == pytest.approx(_independent_energy(one, t_end), rel=EXACT)
        assert src.absorbed_energy(two, t_end) == pytest.approx(_independent_energy(two, t_end), rel=1e-3)


# ---------------------------------------------------------------------------------------------
# (2) the load of a step across a laser switch-off

def _switch_off_scene():
    """A moving lit segment, a laser-off jump, a lit dwell at another power, on the static cuboid."""
    base = load_scene("static-cuboid", ["laser.eta=0.9", "run.end_time=8e-5", "run.output_every=8e-5"])
    path = ScanPath([Segment(0.0, 3e-5, (-1e-5, 0.0, 0.0), (1e-5, 0.0, 0.0), 0.01),
                     Segment(3e-5, 5e-5, (1e-5, 0.0, 0.0), (1e-5, 1e-5, 0.0), 0.0),
                     Segment(5e-5, 8e-5, (1e-5, 1e-5, 0.0), (1e-5, 1e-5, 0.0), 0.004)])
    return dataclasses.replace(base, paths=(path,))


def _gauss_integral(f, a, b, panels=4, nodes=16):
    x, w = np.polynomial.legendre.leggauss(nodes)
    e = np.linspace(a, b, panels + 1)
    return sum(0.5 * (hi - lo) * wk * f(0.5 * (hi + lo) + 0.5 * (hi - lo) * xk)
               for lo, hi in zip(e[:-1], e[1:]) for xk, wk in zip(x, w))


def test_mean_load_is_exact_across_a_switch_off():
    scene = _switch_off_scene()
    fm = build_mesh(scene, level=-2)
    source = SourceOperator(scene, fm.mesh, ElementTetP2(), 7)
    mean_load = _mean_load(scene, source)
    lz = scene.body_size[2]
    unit = scene.laser.eta * -math.expm1(-scene.laser.alpha * lz)
    for ta, tb in [(2.0e-5, 4.0e-5), (2.9e-5, 5.5e-5), (4.5e-5, 6.0e-5), (0.0, 8e-5)]:
        step_energy = (tb - ta) * float(mean_load(ta, tb).sum())
        # the same quadrature in space, an independent fine Gauss in time over the lit parts
        lit = [(max(ta, s.t0), min(tb, s.t1)) for s in scene.path.segments if s.power > 0]
        fine = sum(_gauss_integral(source.total, a, b) for a, b in lit if b > a)
        assert step_energy == pytest.approx(fine, rel=1e-12)
        # the path's energy in the step (by hand) times the absorbed fraction: to the FE
        # quadrature's error in space (measured 1.5e-7)
        by_hand = sum(s.power * max(0.0, min(tb, s.t1) - max(ta, s.t0)) for s in scene.path.segments)
        assert by_hand == pytest.approx(scene.path.energy(ta, tb), rel=1e-14)
        assert step_energy == pytest.approx(unit * by_hand, rel=1e-6)


def test_a_step_with_the_laser_off_has_zero_load_and_no_source_work(monkeypatch):
    scene = _switch_off_scene()
    fm = build_mesh(scene, level=-3)
    source = SourceOperator(scene, fm.mesh, ElementTetP2(), 7)
    mean_load = _mean_load(scene, source)

    def no_work(*args, **kw):
        raise AssertionError("source evaluated in a step with every beam off")
    monkeypatch.setattr(source, "add_beam", no_work)
    f = mean_load(3.2e-5, 4.9e-5)
    assert f.shape == (source.N,) and not f.any()


# ---------------------------------------------------------------------------------------------
# (3) superposition of beams

def test_two_beams_are_the_sum_of_one_beam_solves(tmp_path):
    both = _two_beam_toml(tmp_path)
    one, two = _two_beam_toml(tmp_path, (1,)), _two_beam_toml(tmp_path, (2,))
    fm = build_mesh(both, level=-3)
    # points at both spots at every output time, and a few fixed ones
    times = [both.time_of_tau(t) for t in both.output_taus]
    pts = [[*p.centre(t), 0.0] for p in both.paths for t in times] + [[0.0, 0.0, -5e-6], [2e-5, 1e-5, 0.0]]
    # one dt for all three (the default is tau 0.02 in the first beam's w0, which differs)
    kw = dict(order=1, fem_mesh=fm, probe_points=np.array(pts), linear_solver="lu", dt=5e-6)
    r12, r1, r2 = solve(both, **kw), solve(one, **kw), solve(two, **kw)
    scale = np.abs(r12.T_final).max()
    assert scale > 1.0
    assert np.abs(r12.T_final - r1.T_final - r2.T_final).max() <= EXACT * scale
    assert np.abs(r12.probe_values - r1.probe_values - r2.probe_values).max() <= EXACT * scale
    e12, e1, e2 = (r.summary["energy"] for r in (r12, r1, r2))
    assert e12["absorbed_J"] == pytest.approx(e1["absorbed_J"] + e2["absorbed_J"], rel=1e-13)
    assert e12["deposited_J"] == pytest.approx(e1["deposited_J"] + e2["deposited_J"], rel=1e-12)
    assert abs(e12["deposited_vs_absorbed"]) < 1e-4
    assert abs(e12["relative_imbalance"]) < 1e-9


# ---------------------------------------------------------------------------------------------
# (4) the straight pass is unchanged
# Measured before the scan-path change (the reference_fem of commit fd1eaf2): moving-cuboid
# (nu 7.5), end tau 0.6, outputs every 0.2, P2, level -3, default dt (the spot moves 0.15 w0 a
# step: one 2-point Gauss panel, the former rule), eq. 10 against the closed-form moving solution
# at the 441 surface points and T at the spot centre at tau 0.6.

BEFORE = {"0.2": 7.405525371698498, "0.4": 6.770529476139544, "0.6": 6.10068288176973}
BEFORE_CENTRE = 147.2342086975038
BEFORE_DEPOSITED = 1.4999496811275987e-06


def test_straight_pass_unchanged():
    scene = load_scene("moving-cuboid", ["run.end_tau=0.6", "run.output_every_tau=0.2"])
    assert scene.paths[0].linear is not None
    times = [scene.time_of_tau(t) for t in scene.output_taus]
    xc, yc = scene.path.centre(times[-1])
    pts = np.hstack([errors.all_surface_points(scene, times), [[float(xc)], [float(yc)], [0.0]]])
    r = solve(scene, order=2, level=-3, probe_points=pts)
    centre = float(r.probe_values[-1, -1])
    r.probe_values = r.probe_values[:, :-1]
    e = errors.error_vs_analytic(scene, r)
    assert set(e["by_tau"]) == set(BEFORE)
    for tau, before in BEFORE.items():
        assert e["by_tau"][tau] == pytest.approx(before, rel=1e-9)
        assert e["by_tau"][tau] < 8.0                      # and against the analytic solution
    assert centre == pytest.approx(BEFORE_CENTRE, rel=1e-9)
    assert r.summary["energy"]["deposited_J"] == pytest.approx(BEFORE_DEPOSITED, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# mesh: the refinement follows every lit segment

def _evaluate(expression, x, y, z):
    """A gmsh MathEval expression evaluated with numpy (micrometres)."""
    code = (expression.replace("^", "**").replace("Min(", "np.minimum(").replace("Max(", "np.maximum(")
            .replace("Sqrt(", "np.sqrt("))
    return eval(code, {"np": np, "x": x, "y": y, "z": z})             # noqa: S307


def _thirteen_lit_segments():
    """A raster-like path of 13 lit segments: tracks along x, hatch steps along y, diagonals,
    a lit dwell (a point) and a track along -y."""
    pts = [(-2e-5, -4e-5), (2e-5, -4e-5), (2e-5, -2e-5), (-2e-5, -2e-5), (-1e-5, 0.0), (2e-5, 0.0),
           (2e-5, 0.0), (2e-5, 2e-5), (-2e-5, 2e-5), (-2e-5, 4e-5), (2e-5, 4e-5), (3e-5, 1e-5),
           (3e-5, -3e-5), (-3e-5, 3e-5)]
    segs = [Segment(1e-5 * i, 1e-5 * (i + 1), (*a, 0.0), (*b, 0.0), 0.01 + 0.001 * i)
            for i, (a, b) in enumerate(zip(pts[:-1], pts[1:]))]
    return ScanPath(segs)


def test_size_field_follows_every_lit_segment():
    base = load_scene("raster-cuboid", ["run.end_time=1.3e-4"])
    path = _thirteen_lit_segments()
    assert len(path) == 13 and not any(s.power == 0 for s in path.segments)
    scene = dataclasses.replace(base, paths=(path,))
    params = MeshParams()
    expr = _size_expression(scene, params, 1.0)
    rng = np.random.default_rng(3)
    lx, ly, lz = scene.body_size
    p = (rng.random((3, 20000)) - [[0.5], [0.5], [1.0]]) * [[lx], [ly], [0.3 * lz]]
    got = _evaluate(expr, *(p / UNIT))
    w0, las = scene.laser.w0, scene.laser
    lat = path.distance_to_track(p[:2].T)
    d1 = max(params.plateau_depth * w0, 2 / las.alpha)
    dist = np.hypot(np.maximum(0, lat - params.plateau_radius * w0), np.maximum(0, -p[2] - d1))
    want = np.minimum(params.h_max * w0, params.h_spot * w0 + params.grading * dist) / UNIT
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9)
    # the raster of the case: only its five lit tracks count (jumps and dwells are off)
    raster = load_scene("raster-cuboid")
    got = _evaluate(_size_expression(raster, params, 1.0), *(p / UNIT))
    lat = raster.path.distance_to_track(p[:2].T)
    dist = np.hypot(np.maximum(0, lat - params.plateau_radius * w0), np.maximum(0, -p[2] - d1))
    want = np.minimum(params.h_max * w0, params.h_spot * w0 + params.grading * dist) / UNIT
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9)
    # gmsh accepts the 13-segment expression, and the fine elements lie along the track
    fm = build_mesh(scene, level=-2)
    m = fm.mesh
    mid = m.p[:, m.t].mean(axis=1)
    top = mid[2] > -0.5 * w0
    near = path.distance_to_track(mid[:2].T) < 1.0 * w0
    far = path.distance_to_track(mid[:2].T) > 5.0 * w0
    edge = np.linalg.norm(m.p[:, m.t[0]] - m.p[:, m.t[1]], axis=0)
    assert (top & near).sum() > 0 and (top & far).sum() > 0
    assert np.median(edge[top & near]) < 0.6 * np.median(edge[top & far])


# ---------------------------------------------------------------------------------------------
# (5) a small raster against the path-exact oracle
# Two tracks of 3 w0 at 0.15 m/s, 1.5 w0 apart, a 0.2-tau laser-off dwell and a jump, on a
# 12 x 12 x 6 w0 cuboid with cold walls; outputs at tau 0.47 (track 1), 0.94 (the dwell, laser
# off), 1.41 (track 2) and 1.88 (its end).  eq. 10 of the FEM (P2, default dt) against
# sphpetsc.analytic_path.temperature_path over the 441 surface points within 3 w0 of the spot,
# measured: level -3 5.16 / 3.88 / 2.26 / 2.40 %, level -2 2.09 / 1.67 / 0.97 / 1.10 %,
# level -1 0.86 / 0.60 / 0.38 / 0.38 % (not run here).  Bounds: the measured maximum + 15 %.

RASTER = ["scan.tracks=2", "scan.track_length=3e-5", "scan.hatch=1.5e-5", "run.end_time=4.7e-4",
          "run.output_every=1.175e-4", "geometry.size=[1.2e-4,1.2e-4,6e-5]", "particles.per_side=36"]
ORACLE_BOUND = {-3: 5.16 * 1.15, -2: 2.09 * 1.15}


@pytest.fixture(scope="module")
def raster_errors():
    scene = load_scene("raster-cuboid", RASTER)
    assert scene.scan_path and scene.path.linear is None
    times = [scene.time_of_tau(t) for t in scene.output_taus]
    pts = errors.all_surface_points(scene, times)
    out = {}
    for level in ORACLE_BOUND:
        r = solve(scene, order=2, level=level, probe_points=pts)
        out[level] = (errors.error_vs_analytic(scene, r), r.summary["energy"])
    return scene, out


def test_raster_against_the_path_oracle(raster_errors):
    scene, out = raster_errors
    for level, bound in ORACLE_BOUND.items():
        err, energy = out[level]
        assert len(err["by_tau"]) == 4
        assert err["max"] < bound, (level, err["by_tau"])
        assert abs(energy["deposited_vs_absorbed"]) < 1e-5
        assert abs(energy["relative_imbalance"]) < 1e-9
        assert energy["absorbed_J"] == pytest.approx(_independent_energy(scene, scene.end_time), rel=EXACT)


def test_raster_error_falls_under_refinement(raster_errors):
    _, out = raster_errors
    coarse, fine = out[-3][0], out[-2][0]
    for tau in coarse["by_tau"]:
        assert fine["by_tau"][tau] < 0.6 * coarse["by_tau"][tau]
    assert fine["max"] < 0.5 * coarse["max"]


def test_hemisphere_raster_energy():
    scene = load_scene("hemisphere", ["scan.tracks=2", "scan.track_length=2e-5", "scan.hatch=1e-5",
                                      "scan.speed=0.2", "run.end_time=2.2e-4", "run.output_every=1.1e-4"])
    assert scene.geometry.shape == "hemisphere" and scene.scan_path
    r = solve(scene, order=1, level=-3)
    e = r.summary["energy"]
    assert abs(e["deposited_vs_absorbed"]) < 1e-3
    assert abs(e["relative_imbalance"]) < 1e-9
    assert e["absorbed_J"] == pytest.approx(scene.path.energy(0, scene.end_time), rel=1e-3)


def test_a_spot_is_evaluated_only_where_it_reaches():
    """The per-node element cut (lateral reach sqrt(41) w) drops only points where Q < 1e-18 of
    its peak: the load equals the full evaluation over every active element to round-off."""
    scene = load_scene("raster-cuboid", ["laser.radius='caustic'", "laser.wavelength=1e-6"])
    fm = build_mesh(scene, level=-3)
    source = SourceOperator(scene, fm.mesh, ElementTetP2(), 7)
    las, path = source.beams[0]
    for t in (0.0, 4.0e-4, 1.2e-3):
        xc, yc = (float(v) for v in path.centre(t))
        near = source.near(0, xc, yc)
        assert 0 < near.size < source.elements.size
        q = src.unit_density(scene, las, *source.x, xc, yc, source.depth)
        full = source.scatter(float(path.power(t)) * q * source.dx)
        assert np.allclose(source.load(t), full, rtol=0, atol=1e-15 * np.abs(full).max())
        dropped = np.setdiff1d(np.arange(source.elements.size), near)
        assert q[dropped].max() < 1e-18 * q.max()


# ---------------------------------------------------------------------------------------------
# the command lines on a raster

def test_cli_on_a_raster(tmp_path):
    run_cli(["raster-cuboid", "--set", "run.end_time=2e-4", "--set", "run.output_every=1e-4", "--level", "-4",
             "--out", tmp_path], module="reference_fem", check=0, timeout=300)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert list(s["beam_centre_T"]) == ["0.4", "0.8"] and min(s["beam_centre_T"].values()) > 50
    assert set(s["error_vs_analytic"]["by_tau"]) == {"0.4", "0.8"}       # the path oracle applies
    assert abs(s["energy"]["deposited_vs_absorbed"]) < 1e-4
    assert s["scene"]["scan"]["tracks"] == 5


# Two tracks of the raster, SPH at 26 per side, FEM P2 level -3, measured: FEM vs the path oracle
# 6.40 / 7.76 / 4.31 / 2.27 %, SPH vs the oracle 2.78 / 2.60 / 3.29 / 2.28 %, SPH vs FEM at the
# beam centre -2.90 / +0.08 / -0.33 / -0.40 %.

def test_compare_runs_on_a_raster(tmp_path):
    out = tmp_path / "cmp"
    run_cli(["compare", "raster-cuboid", "--set", "particles.per_side=26", "--set", "run.end_time=4e-4",
             "--set", "run.output_every=1e-4", "--set", "scan.tracks=2", "--order", "2", "--level", "-3",
             "--out", out, "--quiet"], module="crosscheck", check=0, timeout=300)
    c = json.loads((out / "comparison.json").read_text())
    assert c["analytic_valid"] and len(c["by_tau"]) == 4
    for row in c["by_tau"]:
        assert row["fem_vs_analytic"] < 9.0
        assert row["sph_vs_analytic"] < 4.0
        assert abs(row["centre_difference_pct"]) < 4.0
    assert abs(c["methods"]["fem"]["energy"]["deposited_vs_absorbed"]) < 1e-5
    assert (out / "report.md").exists() and (out / "centre_history.png").stat().st_size > 1000


def test_a_track_split_into_rows_is_one_segment_of_the_size_field():
    base = load_scene("raster-cuboid", ["run.end_time=4e-4"])
    whole = ScanPath([Segment(0.0, 4e-4, (-2e-5, 1e-5, 0.0), (2e-5, -1e-5, 0.0), 0.01)])
    cuts = np.linspace(0.0, 1.0, 6)
    split = ScanPath([Segment(4e-4 * a, 4e-4 * b, (-2e-5 + 4e-5 * a, 1e-5 - 2e-5 * a, 0.0),
                              (-2e-5 + 4e-5 * b, 1e-5 - 2e-5 * b, 0.0), 0.01 + 0.001 * i)
                      for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:]))])
    e_whole = _size_expression(dataclasses.replace(base, paths=(whole,)), MeshParams(), 1.0)
    e_split = _size_expression(dataclasses.replace(base, paths=(split,)), MeshParams(), 1.0)
    assert e_split.count("Sqrt(") == e_whole.count("Sqrt(")
    rng = np.random.default_rng(4)
    p = (rng.random((3, 5000)) - 0.5) * 1.5e-4
    assert np.allclose(_evaluate(e_split, *(p / UNIT)), _evaluate(e_whole, *(p / UNIT)), rtol=1e-9)
