"""reference_fem: gmsh meshes with named boundaries, P1/P2 solves, probes, energy, accuracy
against the analytic solution under refinement, the layering rule, the CLI.

Meshes are coarse (level -4 .. -1: a few hundred to ten thousand dofs) and runs short, so the
file runs in well under a minute; the figures on the default and finer meshes are in
benchmarks/results/fem_refinement.md (python -m benchmarks.accuracy.fem_refinement).
"""

import ast
import json
import signal
import subprocess
import sys

import gmsh
import numpy as np
import pytest
from conftest import ROOT, run_cli
from scipy.special import erf

from sphpetsc.scene import load_scene

from reference_fem import build_mesh, probe_matrix, solve
from reference_fem import errors
from reference_fem import source as src
from skfem import Basis, ElementTetP1, ElementTetP2

HEMI = ["geometry.shape='hemisphere'", "geometry.size=[1.2e-4,1.2e-4,2e-5]", "geometry.radius=5e-5",
        "boundary.dirichlet=[]"]


@pytest.fixture(scope="module")
def cuboid():
    return load_scene("static-cuboid", ["run.end_tau=0.4"])


@pytest.fixture(scope="module")
def cuboid_mesh(cuboid):
    return build_mesh(cuboid, level=-3)


@pytest.fixture(scope="module")
def hemi():
    return load_scene("neumann-cuboid", HEMI + ["run.end_tau=0.2"])


@pytest.fixture(scope="module")
def hemi_mesh(hemi):
    return build_mesh(hemi, level=-3)


# ---------------------------------------------------------------------------------------------
# meshes

def test_cuboid_mesh_named_faces(cuboid, cuboid_mesh):
    m = cuboid_mesh.mesh
    lx, ly, lz = cuboid.body_size
    planes = {"xmin": (0, -lx / 2), "xmax": (0, lx / 2), "ymin": (1, -ly / 2), "ymax": (1, ly / 2),
              "zmin": (2, -lz), "zmax": (2, 0.0), "top": (2, 0.0)}
    assert set(planes) <= set(m.boundaries)
    allb = set()
    for name, (axis, value) in planes.items():
        mid = m.p[:, m.facets[:, m.boundaries[name]]].mean(axis=1)
        assert m.boundaries[name].size > 0
        assert np.allclose(mid[axis], value, atol=1e-12)
        if name != "top":
            allb |= set(m.boundaries[name].tolist())
    assert allb == set(m.boundary_facets().tolist())       # the six faces cover the boundary
    assert abs(cuboid_mesh.volume / cuboid_mesh.exact_volume - 1) < 1e-12


@pytest.mark.parametrize("element", [ElementTetP1, ElementTetP2])
def test_dirichlet_dofs_by_name(cuboid, cuboid_mesh, element):
    basis = Basis(cuboid_mesh.mesh, element())
    D = basis.get_dofs(set(cuboid.boundary.dirichlet)).all()
    x = basis.doflocs
    lx, ly, lz = cuboid.body_size
    on_wall = (np.isclose(np.abs(x[0]), lx / 2, atol=1e-12) | np.isclose(np.abs(x[1]), ly / 2, atol=1e-12)
               | np.isclose(x[2], -lz, atol=1e-12))
    assert np.array_equal(np.sort(D), np.nonzero(on_wall)[0])


def test_hemisphere_mesh(hemi, hemi_mesh):
    m = hemi_mesh.mesh
    r = hemi.geometry.radius
    assert {"sphere", "top", "zmax", "zmin", "xmin"} <= set(m.boundaries)
    nv = hemi_mesh.info["nodes"]
    sphere_nodes = np.unique(m.facets[:, m.boundaries["sphere"]])
    dist = np.linalg.norm(m.p[:, sphere_nodes] - np.array([[0], [0], [-r]]), axis=0)
    assert np.allclose(dist, r, rtol=1e-9)
    assert sphere_nodes.max() < nv
    ann = m.p[:, np.unique(m.facets[:, m.boundaries["zmax"]])]
    assert np.allclose(ann[2], -r) and np.all(np.hypot(ann[0], ann[1]) >= r * (1 - 1e-9))
    assert abs(hemi_mesh.volume / hemi_mesh.exact_volume - 1) < 2e-4       # curved sphere


def test_gmsh_left_clean(cuboid):
    before = signal.getsignal(signal.SIGINT)
    build_mesh(cuboid, level=-4)
    assert not gmsh.isInitialized()
    assert signal.getsignal(signal.SIGINT) is before
    # a caller's own gmsh session survives
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("callers")
        build_mesh(cuboid, level=-4)
        assert gmsh.isInitialized() and "callers" in gmsh.model.list()
    finally:
        gmsh.finalize()


# ---------------------------------------------------------------------------------------------
# probes

@pytest.mark.parametrize("element", [ElementTetP1, ElementTetP2])
def test_probe_linear_field_exact(cuboid, cuboid_mesh, element):
    basis = Basis(cuboid_mesh.mesh, element())
    lin = lambda x: 3.0 + 2e4 * x[0] - 1e4 * x[1] + 5e4 * x[2]      # noqa: E731
    u = lin(basis.doflocs)
    rng = np.random.default_rng(1)
    lx, ly, lz = cuboid.body_size
    pts = (rng.random((3, 500)) - [[0.5], [0.5], [1.0]]) * [[lx], [ly], [lz]]
    pts[2, :50] = 0.0                                                   # on the top face
    P, info = probe_matrix(basis, pts.T)                                # (n, 3) accepted
    assert np.allclose(P @ u, lin(pts), rtol=0, atol=1e-12)
    assert info["projected"] == 0
    out = pts[:, :20].copy()
    out[2] = 1e-9                                                       # 1 nm above the top
    P, info = probe_matrix(basis, out)
    assert info["projected"] == 20 and info["max_shift_m"] < 2e-9
    # the value is the field's at the projection, within |grad| * shift of the point's own
    assert np.allclose(P @ u, lin(out), rtol=0, atol=5.5e4 * info["max_shift_m"] * (1 + 1e-6))


def test_probe_curved_hemisphere(hemi, hemi_mesh):
    basis = Basis(hemi_mesh.mesh, ElementTetP2())
    lin = lambda x: 1.0 + 1e4 * (x[0] + 2 * x[1] - 3 * x[2])           # noqa: E731
    u = lin(basis.doflocs)                                              # isoparametric: exact
    r = hemi.geometry.radius
    rng = np.random.default_rng(2)
    th, ph = rng.random(300) * 1.4, rng.random(300) * 2 * np.pi
    rad = r * rng.random(300) ** (1 / 3) * 0.999
    pts = np.vstack([rad * np.sin(th) * np.cos(ph), rad * np.sin(th) * np.sin(ph), rad * np.cos(th) - r])
    P, info = probe_matrix(basis, pts)
    assert info["max_shift_m"] < 1e-8
    assert np.allclose(P @ u, lin(pts), atol=1e-6)


# ---------------------------------------------------------------------------------------------
# source and energy

def test_absorbed_power_independent_checks(cuboid, hemi):
    las = cuboid.laser
    lx, ly, lz = cuboid.body_size
    exact = las.power * erf(lx / 2 / las.w0) * erf(ly / 2 / las.w0) * -np.expm1(-las.alpha * lz)
    assert src.absorbed_power(cuboid, 0.0) == pytest.approx(exact, rel=1e-12)
    # hemisphere: brute-force column sum on a fine lateral grid against the depth/disk quadrature
    lx, ly, lz = hemi.body_size
    r = hemi.geometry.radius
    n = 1201
    x = np.linspace(-lx / 2, lx / 2, n)
    X, Y = np.meshgrid(x, x, indexing="ij")
    rho2 = X ** 2 + Y ** 2
    col = lz + np.where(rho2 < r * r, np.sqrt(np.maximum(r * r - rho2, 0)), 0.0)
    dens = np.exp(-((X - 5e-6) ** 2 + Y ** 2) / las.w0 ** 2) / (np.pi * las.w0 ** 2)
    brute = las.power * np.trapezoid(np.trapezoid(dens * -np.expm1(-las.alpha * col), x), x)
    shifted = load_scene("neumann-cuboid", HEMI + ["laser.x0=5e-6"])
    assert src.absorbed_power(shifted, 0.0) == pytest.approx(brute, rel=1e-5)


@pytest.mark.parametrize("order", [1, 2])
def test_neumann_energy_and_deposition(order):
    scene = load_scene("neumann-cuboid", ["run.end_tau=0.4"])
    r = solve(scene, order=order, level=-3, dt=scene.time_of_tau(0.05))
    e = r.summary["energy"]
    assert e["boundary_J"] == 0.0
    assert abs(e["stored_J"] - e["deposited_J"]) <= 1e-10 * e["deposited_J"]
    assert abs(e["deposited_vs_absorbed"]) < 5e-3
    assert e["absorbed_J"] == pytest.approx(scene.laser.power * scene.end_time, rel=1e-3)


def test_dirichlet_energy_balance():
    # a small body, so a visible share of the heat reaches the walls
    scene = load_scene("static-cuboid", ["geometry.size=[4e-5,4e-5,2e-5]", "run.end_tau=2"])
    r = solve(scene, order=1, level=-2, dt=scene.time_of_tau(0.1))
    e = r.summary["energy"]
    assert e["boundary_J"] > 0.05 * e["deposited_J"]
    assert abs(e["relative_imbalance"]) < 1e-9
    assert abs(e["deposited_vs_absorbed"]) < 5e-3


def test_hemisphere_and_moving_deposition(hemi, hemi_mesh):
    r = solve(hemi, order=1, fem_mesh=hemi_mesh, dt=hemi.time_of_tau(0.1))
    assert abs(r.summary["energy"]["deposited_vs_absorbed"]) < 5e-3
    assert abs(r.summary["energy"]["relative_imbalance"]) < 1e-9
    moving = load_scene("moving-cuboid", ["laser.nu=25", "run.end_tau=0.4", "laser.radius='caustic'"])
    r = solve(moving, order=1, level=-3, dt=moving.time_of_tau(0.05))
    e = r.summary["energy"]
    assert abs(e["deposited_vs_absorbed"]) < 5e-3
    assert abs(e["relative_imbalance"]) < 1e-9


# ---------------------------------------------------------------------------------------------
# solves

def test_p1_p2_outputs(cuboid, cuboid_mesh):
    scene = load_scene("static-cuboid", ["run.end_tau=0.5", "run.output_every_tau=0.2"])
    times = [scene.time_of_tau(t) for t in scene.output_taus]
    pts = errors.all_surface_points(scene, times)
    for order in (1, 2):
        r = solve(scene, order=order, fem_mesh=cuboid_mesh, probe_points=pts)
        assert list(r.taus) == [0.2, 0.4, 0.5]
        assert np.allclose(r.times, [scene.time_of_tau(t) for t in (0.2, 0.4, 0.5)], rtol=1e-14)
        assert r.probe_values.shape == (3, pts.shape[1])
        assert r.summary["element_order"] == order
        assert r.T_final.shape == (r.basis.N,)
        e = errors.error_vs_analytic(scene, r)
        assert set(e["by_tau"]) == {"0.2", "0.4", "0.5"} and e["points"] == 441


def test_dt_halving_changes_little(cuboid, cuboid_mesh):
    pts = np.array([[0.0, 0.0, 0.0], [1e-5, 0.0, -5e-6]])
    a = solve(cuboid, order=1, fem_mesh=cuboid_mesh, probe_points=pts, dt=cuboid.time_of_tau(0.02))
    b = solve(cuboid, order=1, fem_mesh=cuboid_mesh, probe_points=pts, dt=cuboid.time_of_tau(0.01))
    assert a.summary["steps"] < b.summary["steps"]
    assert np.max(np.abs(a.probe_values - b.probe_values) / np.abs(b.probe_values)) < 2e-3


# ---------------------------------------------------------------------------------------------
# accuracy against the analytic solution: the static cuboid, eq. 10 on the top surface, through
# the CLI's refinement study as a user runs it.  Measured here (levels -3 / -2 / -1, end tau 1,
# default dt tau 0.02; the maximum over tau is at tau 0.2 on every level):
#   P1: tau 1  28.80 / 15.24 / 7.31 %,    max 43.36 / 25.09 / 12.92 %,  order (least squares) 1.98
#   P2: tau 1  2.735 / 0.925 / 0.335 %,   max 6.357 / 2.239 / 0.921 %,  order 3.03
# The error bounds are the measured values + 15 %; pairwise orders were 1.84, 2.12 (P1) and
# 3.13, 2.93 (P2), inside the ranges asserted below.

STUDY_LEVELS = (-3, -2, -1)
MARGIN = 1.15
MEASURED = {
    1: {"tau1": (28.80, 15.24, 7.31), "max": (43.36, 25.09, 12.92), "order_range": (1.7, 2.3),
        "deposited_vs_absorbed": 2.48e-6},
    2: {"tau1": (2.735, 0.925, 0.335), "max": (6.357, 2.239, 0.921), "order_range": (2.6, 3.4),
        "deposited_vs_absorbed": 1.80e-7},
}


@pytest.fixture(scope="module")
def refinement(tmp_path_factory):
    """{order: summary.json of ``--refine-study=-3,-2,-1``}; energy and the rest are the finest level's."""
    summaries = {}
    for order in (1, 2):
        out = tmp_path_factory.mktemp(f"refine-p{order}")
        run_cli(["static-cuboid", "--set", "run.end_tau=1", "--order", order,
                 "--refine-study=" + ",".join(map(str, STUDY_LEVELS)), "--out", out],
                module="reference_fem", timeout=300, check=0)
        summaries[order] = json.loads((out / "summary.json").read_text())
    return summaries


@pytest.mark.parametrize("order", [1, 2])
def test_error_vs_analytic_within_measured_bounds(refinement, order):
    rows = refinement[order]["refinement"]
    assert [r["level"] for r in rows] == list(STUDY_LEVELS)
    for row, tau1, worst in zip(rows, MEASURED[order]["tau1"], MEASURED[order]["max"]):
        assert row["tau"] == 1.0
        assert row["error_percent"] < MARGIN * tau1, row
        assert row["max_error_percent"] < MARGIN * worst, row


@pytest.mark.parametrize("order", [1, 2])
def test_error_falls_at_the_element_order(refinement, order):
    # P1: 2 (nodal, second order), P2: 3; a lower order means a regression in the assembly,
    # the source quadrature or the mesh grading
    lo, hi = MEASURED[order]["order_range"]
    rows = refinement[order]["refinement"]
    assert lo < refinement[order]["observed_order"] < hi
    for row in rows[1:]:
        assert lo < row["order_vs_previous"] < hi, row


def test_p2_far_more_accurate_than_p1(refinement):
    # measured P1 / P2 error at tau 1: 10.5, 16.5, 21.8 on levels -3, -2, -1 (bounds: / 1.15)
    for p1, p2, factor in zip(refinement[1]["refinement"], refinement[2]["refinement"], (9.0, 14.0, 18.0)):
        assert p1["error_percent"] > factor * p2["error_percent"], (p1["level"], p1["error_percent"],
                                                                    p2["error_percent"])


@pytest.mark.parametrize("order", [1, 2])
def test_energy_audit_bounds(refinement, order):
    e = refinement[order]["energy"]                  # level -1
    bound = MARGIN * MEASURED[order]["deposited_vs_absorbed"]
    assert abs(e["deposited_vs_absorbed"]) < bound
    assert abs(e["deposited_vs_absorbed_power_t0"]) < bound      # static spot: the same ratio
    # deposited = stored + boundary to the linear solver's tolerance (CG, rtol 1e-12); measured
    # 1.2e-12 (P1) and 1.5e-13 (P2)
    assert abs(e["relative_imbalance"]) < 1e-11


# ---------------------------------------------------------------------------------------------
# layering (DESIGN: reference_fem may use the shared scene schema and judging pieces, never the
# SPH solver)

SHARED = {"sphpetsc", "sphpetsc.scene", "sphpetsc.errors",      # errors: where SceneError lives
          "sphpetsc.reference", "sphpetsc.analytic", "sphpetsc.path", "sphpetsc.output",
          "sphpetsc.powder"}                                           # the bed's spheres (data)


def _module_level_imports(tree):
    """Import nodes at module level, including a top-level try/except ImportError block."""
    nodes = []
    for stmt in tree.body:
        block = [stmt]
        if isinstance(stmt, ast.Try):
            block = stmt.body + [s for h in stmt.handlers for s in h.body]
        nodes += [s for s in block if isinstance(s, (ast.Import, ast.ImportFrom))]
    return nodes


@pytest.mark.parametrize("path", sorted((ROOT / "reference_fem").glob("*.py")), ids=lambda p: p.name)
def test_reference_fem_imports_shared_pieces_at_module_level(path):
    tree = ast.parse(path.read_text())
    every = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    top = _module_level_imports(tree)
    assert len(every) == len(top), [n.lineno for n in every if n not in top]
    names = [a.name for n in top if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in top if isinstance(n, ast.ImportFrom) and n.level == 0]
    assert {m for m in names if m.split(".")[0] == "sphpetsc"} <= SHARED


# The SPH machinery that builds and steps a run.  Importing the shared scene schema loads the
# effects' declarations (each effect brings its own scene table: sphpetsc/effects/base.py) and the
# physics modules they are written with, but never this.
SPH_SOLVER = {"sphpetsc.solver", "sphpetsc.simulation", "sphpetsc.march", "sphpetsc.problem",
              "sphpetsc.stepping", "sphpetsc.stability", "sphpetsc.petsc_operator", "sphpetsc.cli",
              "sphpetsc.observers", "sphpetsc.results", "sphpetsc.partition"}


def test_importing_reference_fem_loads_no_sph_solver():
    code = ("import sys, reference_fem, reference_fem.cli, reference_fem.errors; "
            "print(' '.join(m for m in sys.modules if m.split('.')[0] == 'sphpetsc'))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          check=True, timeout=300)
    loaded = set(proc.stdout.split())
    assert SHARED <= loaded | {"sphpetsc.errors"}
    assert not loaded & SPH_SOLVER, f"importing reference_fem loads the SPH solver: {sorted(loaded & SPH_SOLVER)}"


# ---------------------------------------------------------------------------------------------
# command line

def test_cli_end_to_end(tmp_path):
    out = tmp_path / "fem"
    proc = run_cli(["static-cuboid", "--set", "run.end_tau=0.4", "--order", "1", "--level", "-4",
                    "--out", out], module="reference_fem", timeout=300, check=0)
    assert "summary.json" in proc.stdout
    s = json.loads((out / "summary.json").read_text())
    for key in ("case", "method", "element_order", "level", "mesh_size_min", "mesh_size_max", "dofs",
                "elements", "dt", "steps", "timings_s", "energy", "error_vs_analytic"):
        assert key in s
    assert s["method"] == "fem" and s["case"] == "static-cuboid" and s["element_order"] == 1
    assert set(s["timings_s"]) >= {"setup", "assemble", "solve", "total"}
    assert set(s["error_vs_analytic"]["by_tau"]) == {"0.2", "0.4"}
    assert s["error_vs_analytic"]["metric"] == "eq10_surface"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]     # no temporary left


def test_cli_refine_study(tmp_path):
    out = tmp_path / "study"
    run_cli(["static-cuboid", "--set", "run.end_tau=0.2", "--order", "1", "--refine-study=-4,-3",
             "--dt", "2.5e-5", "--out", out], module="reference_fem", timeout=300, check=0)
    s = json.loads((out / "summary.json").read_text())
    assert [r["level"] for r in s["refinement"]] == [-4, -3]
    assert s["refinement"][1]["dofs"] > s["refinement"][0]["dofs"]
    assert np.isfinite(s["observed_order"])


@pytest.mark.parametrize("args", [
    ["static-cuboid", "--order", "3"],
    ["static-cuboid", "--set", "laser.powr=1"],
    ["no-such-case"],
    ["static-cuboid", "--dt", "-1"],
    ["static-cuboid", "--refine-study", "0"],
    ["static-cuboid", "--bogus"],
    ["neumann-cuboid", "--refine-study", "0,1", *sum((["--set", h] for h in HEMI), [])],
])
def test_cli_bad_options(args, tmp_path):
    proc = run_cli([*args, "--out", tmp_path / "x"], module="reference_fem", timeout=300)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0]
