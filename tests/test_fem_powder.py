"""reference_fem on a powder bed (geometry.shape = "powder_layer"): the exact optical depth through
the gaps, the absorbed power of the bed against closed forms and under refinement of its
quadrature, the FE load against it, the mesh of the fused body (named faces, volume, curved
spheres), the energy audit, a coarse cluster solve against a finer one, and the command line.

Meshes are coarse (levels -4 and -3) and runs short; the figures on the fine meshes are in
benchmarks/results/powder_fem.md (python -m benchmarks.accuracy.powder_fem).
"""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import run_cli
from scipy.integrate import quad
from scipy.special import erf

from sphpetsc.powder import Packing
from sphpetsc.scene import load_scene

from reference_fem import bed as fbed
from reference_fem import build_mesh, solve
from reference_fem import source as src
from reference_fem.cli import run_one
from reference_fem.solver import SourceOperator
from skfem import ElementTetP2

R = 1.5e-5
CLUSTER = ["geometry.shape='powder_layer'", "geometry.size=[1.2e-4, 1.2e-4, 2e-5]", "particles.per_side=36",
           "boundary.dirichlet=['xmin', 'xmax', 'ymin', 'ymax', 'zmin']", "powder.packing='cluster'",
           f"powder.cluster_radius={R}", "powder.neck=0.05", "run.end_tau=0.5", "run.output_every_tau=0.25",
           "run.dt='auto'"]
ALPHA, W0 = 2.0e5, 1.0e-5


@pytest.fixture(scope="module")
def cluster():
    return load_scene("static-cuboid", CLUSTER)


@pytest.fixture(scope="module")
def cluster_mesh(cluster):
    return build_mesh(cluster, level=-4)


def _one_sphere(z_centre, radius=R, box_top=-2 * R, thickness=2e-5):
    """One sphere above (or sunk into) a wide substrate."""
    return fbed.make_bed([[0.0, 0.0, z_centre]], [radius], (-6e-5, 6e-5, -6e-5, 6e-5, box_top - thickness, box_top))


# ---------------------------------------------------------------------------------------------
# the optical depth

def test_depth_below_a_sphere_over_the_substrate_is_its_chord_plus_the_substrate_above():
    bed = _one_sphere(z_centre=-0.5 * R)             # its bottom at -1.5 R, a gap of R/2 above the top -2 R
    x, y = 0.3 * R, -0.4 * R
    chord = 2 * math.sqrt(R * R - x * x - y * y)
    for z in (-2 * R - 1e-6, -2 * R - 1.5e-5):       # in the substrate under the sphere
        assert fbed.optical_depth(bed, x, y, z) == pytest.approx(chord + (-2 * R - z), rel=1e-13)
    # in the gap between the sphere and the substrate: the chord only
    assert fbed.optical_depth(bed, x, y, -1.9 * R) == pytest.approx(chord, rel=1e-13)
    # inside the sphere: the part of the chord above
    s = 0.5 * chord
    assert fbed.optical_depth(bed, x, y, -0.5 * R) == pytest.approx(s, rel=1e-13)
    # in a gap beside the sphere: the depth below the substrate's top only
    assert fbed.optical_depth(bed, 1.2 * R, 0.0, -2 * R - 4e-6) == pytest.approx(4e-6, rel=1e-12)
    assert fbed.optical_depth(bed, 1.2 * R, 0.0, -R) == 0.0
    assert fbed.entry_height(bed, x, y) == pytest.approx(-0.5 * R + s, rel=1e-13)
    assert fbed.entry_height(bed, 1.2 * R, 0.0) == -2 * R
    assert fbed.column_length(bed, x, y) == pytest.approx(chord + 2e-5, rel=1e-13)


def test_depth_counts_a_sunk_sphere_and_a_neck_once():
    bed = _one_sphere(z_centre=-R, radius=1.05 * R)  # sunk 0.05 R into the substrate (top at -2 R)
    z = -2 * R - 5e-6
    top = -R + 1.05 * R
    assert fbed.optical_depth(bed, 0.0, 0.0, z) == pytest.approx(top - z, rel=1e-13)
    # two overlapping spheres side by side: the line through their neck meets one solid
    two = fbed.make_bed([[0, 0, -R], [2 * R, 0, -R]], [1.05 * R, 1.05 * R], bed.box)
    s = math.sqrt((1.05 * R) ** 2 - R * R)
    assert fbed.optical_depth(two, R, 0.0, -R) == pytest.approx(s, rel=1e-12)
    assert fbed.column_length(two, R, 0.0) == pytest.approx(2 * s + 2e-5, rel=1e-12)


def test_depth_matches_the_packing_sampled_along_the_line(cluster):
    """Against Packing.inside (sphpetsc.powder's own test of the body) sampled every 5 nm above each point."""
    rng = np.random.default_rng(3)
    bed = fbed.bed_of(cluster)
    lo, hi = cluster.packing.bounds
    pts = np.column_stack([rng.uniform(-3.2 * R, 3.2 * R, 40), rng.uniform(-3 * R, 3 * R, 40),
                           rng.uniform(lo[2], hi[2], 40)])
    d = fbed.optical_depth(bed, pts[:, 0], pts[:, 1], pts[:, 2])
    step = 5e-9
    for p, di in zip(pts, d):
        z = np.arange(p[2] + 0.5 * step, hi[2] + step, step)
        line = np.column_stack([np.full(z.size, p[0]), np.full(z.size, p[1]), z])
        assert abs(cluster.packing.inside(line).sum() * step - di) < 4 * step


# ---------------------------------------------------------------------------------------------
# the absorbed power

def test_absorbed_fraction_closed_forms():
    bare = fbed.make_bed(np.zeros((0, 3)), [], (-6e-5, 6e-5, -5e-5, 5e-5, -6e-5, -4e-5))
    for xc, yc in ((0.0, 0.0), (5.5e-5, 1e-5)):
        exact = 0.25 * (erf((6e-5 - xc) / W0) + erf((6e-5 + xc) / W0)) * (erf((5e-5 - yc) / W0)
                                                                       + erf((5e-5 + yc) / W0))
        exact *= -math.expm1(-ALPHA * 2e-5)
        assert fbed.absorbed_fraction(bare, ALPHA, xc, yc, W0) == pytest.approx(exact, rel=1e-10)
    # a sphere on the beam axis over a (nearly) bare substrate of thickness h
    r, h = 2.1e-5, 1e-9
    one = fbed.make_bed([[0, 0, 0]], [r], (-1e-3, 1e-3, -1e-3, 1e-3, -0.5, -0.5 + h))

    def excess(rho):
        chord = 2 * math.sqrt(max(r * r - rho * rho, 0.0))
        return (math.exp(-ALPHA * h) - math.exp(-ALPHA * (h + chord))) * math.exp(-rho * rho / W0 ** 2) * 2 * rho / W0 ** 2

    exact = -math.expm1(-ALPHA * h) + quad(excess, 0, r, epsabs=1e-16, epsrel=1e-13, limit=200)[0]
    assert fbed.absorbed_fraction(one, ALPHA, 0.0, 0.0, W0) == pytest.approx(exact, rel=1e-11)


def test_absorbed_fraction_of_the_cluster_converges_to_round_off(cluster):
    bed = fbed.bed_of(cluster)
    for xc, yc in ((0.0, 0.0), (1.3e-5, 0.7e-5)):
        f8, f16, f32 = (fbed.absorbed_fraction(bed, ALPHA, xc, yc, W0, nodes=n) for n in (8, 16, 32))
        assert abs(f8 - f16) < 1e-7 * f16
        assert abs(f16 - f32) < 1e-12 * f32            # the default (16) is converged
        assert 0.9 < f16 < 1.0


def test_fe_load_of_the_cluster_equals_its_absorbed_power(cluster):
    """The FE load (exact optical depth at the points of a degree-7 rule on the curved P2 mesh)
    against the mesh-free absorbed power, whose own error is < 1e-12: what is left is the FE
    quadrature and geometry, stated in reference_fem/bed.py (this cluster: -4.0e-3, -7.2e-4 and
    +5.3e-5 at levels -4, -2 and 0; without the curved spheres -13 % at level -4)."""
    exact = src.absorbed_power(cluster, 0.0)
    errs = []
    for level in (-4, -2):
        fm = build_mesh(cluster, level=level)
        op = SourceOperator(cluster, fm.mesh, ElementTetP2(), 7)
        errs.append(op.total(0.0) / exact - 1)
    assert abs(errs[0]) < 6e-3 and abs(errs[1]) < 1.2e-3
    assert abs(errs[1]) < 0.3 * abs(errs[0])


# ---------------------------------------------------------------------------------------------
# the mesh and the solve

def test_cluster_mesh_faces_volume_and_curved_spheres(cluster, cluster_mesh):
    m = cluster_mesh.mesh
    bed = fbed.bed_of(cluster)
    xmin, xmax, ymin, ymax, zmin, zmax = bed.box
    assert {"xmin", "xmax", "ymin", "ymax", "zmin", "zmax", "spheres", "top"} <= set(m.boundaries)
    planes = {"xmin": (0, xmin), "xmax": (0, xmax), "ymin": (1, ymin), "ymax": (1, ymax), "zmin": (2, zmin),
              "zmax": (2, zmax)}
    for name, (axis, value) in planes.items():
        f = m.p[:, m.facets[:, m.boundaries[name]]]
        assert np.allclose(f[axis], value, atol=1e-12)
        if axis < 2:
            assert f[2].max() <= zmax + 1e-12                    # the substrate's sides only
    # sphere facets: vertices on a sphere; edge midpoints curved onto it except on the neck curves
    def off_sphere(x):
        return np.min(np.abs(np.linalg.norm(x.T[:, None, :] - bed.centres[None], axis=2) - bed.radii), axis=1)

    f = m.facets[:, m.boundaries["spheres"]]
    assert off_sphere(m.doflocs[:, np.unique(f)]).max() < 1e-12
    nv = int(m.t.max()) + 1
    e = np.unique(np.sort(np.hstack([f[[0, 1]], f[[1, 2]], f[[0, 2]]]), axis=0), axis=1)
    key = np.sort(m.edges, axis=0)
    key = key[0] * nv + key[1]
    order = np.argsort(key)
    mid = m.doflocs[:, nv + order[np.searchsorted(key, e[0] * nv + e[1], sorter=order)]]
    d = off_sphere(mid)
    assert np.mean(d < 1e-12) > 0.85 and d.max() < 0.1 * cluster_mesh.h_max ** 2 / R
    assert cluster_mesh.info["curved"]
    assert cluster_mesh.volume == pytest.approx(cluster_mesh.exact_volume, rel=2e-3)
    flat = build_mesh(cluster, level=-4, curved=False)
    assert abs(flat.volume / flat.exact_volume - 1) > 10 * abs(cluster_mesh.volume / cluster_mesh.exact_volume - 1)


def test_a_sphere_standing_out_of_the_footprint_is_clipped_to_a_free_face(cluster):
    """Its solid radius (contact radius * 1.05) crosses x = Lx/2: the body is cut there, and that cut
    face is free; the Dirichlet face xmax stays the substrate's side below its top."""
    lx, ly, lz, z_top = cluster.packing.substrate
    pk = Packing([[0, 0, -R], [lx / 2 - R, 0, -R]], [R, R], cluster.packing.substrate, 0.05)
    fm = build_mesh(replace(cluster, packing=pk), level=-4)
    m = fm.mesh
    xmax = m.p[:, m.facets[:, m.boundaries["xmax"]]]
    clip = m.p[:, m.facets[:, m.boundaries["clip"]]]
    assert np.allclose(xmax[0], lx / 2) and xmax[2].max() <= z_top + 1e-12
    assert np.allclose(clip[0], lx / 2) and clip[2].min() >= z_top - 1e-12
    body = pk.inside(np.random.default_rng(1).uniform(*pk.bounds, (400_000, 3))).mean()
    assert fm.exact_volume == pytest.approx(body * np.prod(np.subtract(pk.bounds[1], pk.bounds[0])), rel=5e-3)


def test_coarse_cluster_solve_audit_and_a_finer_one(cluster):
    coarse = run_one(cluster, order=2, level=-4, dt=None)
    fine = run_one(cluster, order=2, level=-3, dt=None)
    for s in (coarse, fine):
        e = s["energy"]
        assert abs(e["relative_imbalance"]) < 1e-9                       # deposited = stored + boundary
        assert abs(e["deposited_vs_absorbed"]) < 6e-3                     # the load at level -4
        assert e["absorbed_J"] == pytest.approx(e["absorbed_power_W_t0"] * cluster.end_time, rel=1e-12)
        # the surface points lie on the exact spheres, a hair outside the P2 geometry at places
        assert s["probes"]["max_shift_m"] < 2e-7
    tc, tf = coarse["beam_centre_T"]["0.5"], fine["beam_centre_T"]["0.5"]
    assert tc > 100 and abs(tc - tf) < 0.03 * tf
    sc, sf = coarse["surface_T"]["by_tau"]["0.5"], fine["surface_T"]["by_tau"]["0.5"]
    assert abs(sc["mean"] - sf["mean"]) < 0.03 * sf["mean"]
    assert sf["max"] == pytest.approx(tf, rel=0.02)                      # the spot's apex is the hottest


def test_cli_on_a_powder_cluster(tmp_path):
    out = tmp_path / "fem"
    proc = run_cli(["static-cuboid", "--out", out, "--level", "-4", "--dt", "2.5e-5",
                    *[a for o in CLUSTER for a in ("--set", o)]], module="reference_fem", timeout=300)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["method"] == "fem" and set(s["beam_centre_T"]) == {"0.25", "0.5"}
    assert s["surface_T"]["points"] > 400 and s["curved_geometry"]
