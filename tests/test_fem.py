"""reference_fem: gmsh meshes with named boundaries, P1/P2 solves, probes, energy, the CLI.

Meshes are coarse (level -4 .. -2: a few hundred to a few thousand tetrahedra) and runs short,
so the file runs in well under a minute; the accuracy figures themselves come from the default
mesh (see the package docstrings and the refinement study).
"""

import json
import signal

import numpy as np
import pytest
from conftest import run_cli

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
    import gmsh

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
    from scipy.special import erf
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

def test_p1_p2_outputs_and_accuracy(cuboid, cuboid_mesh):
    scene = load_scene("static-cuboid", ["run.end_tau=0.5", "run.output_every_tau=0.2"])
    times = [scene.time_of_tau(t) for t in scene.output_taus]
    pts = errors.all_surface_points(scene, times)
    errs = {}
    for order in (1, 2):
        r = solve(scene, order=order, fem_mesh=cuboid_mesh, probe_points=pts)
        assert list(r.taus) == [0.2, 0.4, 0.5]
        assert np.allclose(r.times, [scene.time_of_tau(t) for t in (0.2, 0.4, 0.5)], rtol=1e-14)
        assert r.probe_values.shape == (3, pts.shape[1])
        assert r.summary["element_order"] == order
        assert r.T_final.shape == (r.basis.N,)
        errs[order] = errors.error_vs_analytic(scene, r)["by_tau"]["0.4"]
    assert errs[2] < 10.0 and errs[2] < errs[1] / 4      # coarse mesh: P2 is the accurate one


def test_dt_halving_changes_little(cuboid, cuboid_mesh):
    pts = np.array([[0.0, 0.0, 0.0], [1e-5, 0.0, -5e-6]])
    a = solve(cuboid, order=1, fem_mesh=cuboid_mesh, probe_points=pts, dt=cuboid.time_of_tau(0.02))
    b = solve(cuboid, order=1, fem_mesh=cuboid_mesh, probe_points=pts, dt=cuboid.time_of_tau(0.01))
    assert a.summary["steps"] < b.summary["steps"]
    assert np.max(np.abs(a.probe_values - b.probe_values) / np.abs(b.probe_values)) < 2e-3


# ---------------------------------------------------------------------------------------------
# command line

def test_cli_end_to_end(tmp_path):
    out = tmp_path / "fem"
    proc = run_cli(["static-cuboid", "--set", "run.end_tau=0.4", "--order", "1", "--level", "-4",
                    "--out", out], module="reference_fem", timeout=120, check=0)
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
             "--dt", "2.5e-5", "--out", out], module="reference_fem", timeout=120, check=0)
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
    proc = run_cli([*args, "--out", tmp_path / "x"], module="reference_fem", timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0]
