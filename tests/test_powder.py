"""Powder layers (issue 14): the particles of the sphere union, floating spheres dropped, the beam
through the gaps (Beer-Lambert along the solid parts of each column), energy, ranks."""
import time

import numpy as np
import pytest

from conftest import read_run, run_cli
from sphpetsc.effects.column_depth import column_optical_depth
from sphpetsc.geometry import build_particles
from sphpetsc.laser import Beam, Deposition
from sphpetsc.scene import load_scene

CLUSTER = ["geometry.shape='powder_layer'", "geometry.size=[1.2e-4, 1.2e-4, 2e-5]", "particles.per_side=30",
           "boundary.dirichlet=[]", "powder.packing='cluster'", "powder.cluster_radius=1.5e-5",
           "run.end_tau=0.5", "run.output_every_tau=0.25", "run.dt='auto'"]


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


def test_cluster_particles_are_the_union_on_the_lattice():
    s = load_scene("static-cuboid", CLUSTER)
    p = build_particles(s)
    x = p.cell[:p.n_solid]
    pk = s.packing
    in_sphere = np.zeros(len(x), dtype=bool)
    for c, r in zip(pk.centres, pk.solid_radii):
        in_sphere |= np.sum((x - c) ** 2, axis=1) <= r * r
    below = x[:, 2] < -round(pk.layer_thickness / s.dx) * s.dx
    assert np.all(in_sphere | below)                        # every particle in a sphere or the substrate
    # the lattice holds each sphere's volume to within its staircase
    for c, r in zip(pk.centres, pk.solid_radii):
        inside = (np.sum((x - c) ** 2, axis=1) <= r * r) & ~below
        cap = 4 / 3 * np.pi * r ** 3
        assert abs(inside.sum() * s.dx ** 3 - cap) < 0.25 * cap


def test_optical_depth_counts_only_solid_cells_above():
    # a column: cells at z = 2.5 (a sphere's top), a gap, then -0.5, -1.5 (the substrate)
    c = np.array([[0, 0, 2.5], [0, 0, -0.5], [0, 0, -1.5], [1, 0, -0.5], [0, 0, 3.5]], float)
    assert column_optical_depth(c, 1.0).tolist() == [1.5, 2.5, 3.5, 0.5, 0.5]


@pytest.mark.parametrize("alpha", [2e5, 2e4])
def test_light_through_a_sphere_reaches_the_one_below(alpha):
    """Per column the deposited power telescopes to 1 - exp(-alpha * solid length): with a long
    absorption length the substrate under a sphere receives what the sphere lets through."""
    s = load_scene("static-cuboid", CLUSTER + [f"laser.alpha={alpha}"])
    p = build_particles(s)
    cell = p.cell[:p.n_solid]
    depth = column_optical_depth(cell, s.dx)
    dep = Deposition(lateral=cell[:, :2], depth=depth, dx=s.dx)
    beam, = Beam.all_from_scene(s)
    q = dep.power(beam, 0.0, 5e-7)
    nearest = np.argmin(np.hypot(cell[:, 0], cell[:, 1]))      # one column, the one under the beam
    axis = np.all(np.abs(cell[:, :2] - cell[nearest, :2]) < 1e-3 * s.dx, axis=1)
    n_axis = axis.sum()
    q_axis = q[axis][np.argsort(depth[axis])]
    k = np.arange(n_axis)
    expected = np.exp(-alpha * k * s.dx) - np.exp(-alpha * (k + 1) * s.dx)
    assert np.allclose(q_axis / q_axis.sum(), expected / expected.sum(), rtol=1e-10, atol=1e-300)
    sub = axis & (cell[:, 2] < -s.packing.layer_thickness)
    share = q[sub].sum() / q[axis].sum()
    assert share == pytest.approx(np.exp(-alpha * (n_axis - sub.sum()) * s.dx) * (1 - np.exp(-alpha * sub.sum() * s.dx))
                                  / (1 - np.exp(-alpha * n_axis * s.dx)), rel=1e-12)
    assert (share > 0.05) == (alpha < 1e5)          # only the long absorption length lets light through


def test_floating_sphere_is_dropped_with_a_warning(tmp_path):
    csv = tmp_path / "spheres.csv"
    csv.write_text("x,y,z,r\n0,0,-1.5e-5,1.5e-5\n4e-5,0,1.5e-5,1e-5\n")      # the second floats
    scene = tmp_path / "bed.toml"
    scene.write_text("\n".join([
        '[geometry]', 'shape = "powder_layer"', 'size = [1.2e-4, 1.2e-4, 2e-5]', '[particles]', 'per_side = 24',
        '[boundary]', 'dirichlet = []', '[powder]', 'packing = "file"', f'file = "{csv.name}"',
        'layer_thickness = 3e-5', 'neck = 0.0', '[laser]', 'power = 0.01',
        '[run]', 'end_tau = 0.2', 'output_every_tau = 0.2']) + "\n")
    out = tmp_path / "run"
    proc = run_cli([scene, "--out", out, "--no-fields"], check=0)
    summary, _ = read_run(out)
    floating = [w for w in summary["warnings"] if "conduct nowhere" in w]
    assert len(floating) == 1 and "1 sphere" in floating[0] and "conduct nowhere" in proc.stdout
    s = load_scene(str(scene))
    p = build_particles(s)
    assert not np.any(np.hypot(p.x[:p.n_solid, 0] - 4e-5, p.x[:p.n_solid, 2] - 1.5e-5) < 0.9e-5)


@pytest.mark.parametrize("ranks", [2, 3])
def test_powder_identical_on_any_number_of_ranks(tmp_path, ranks):
    one, many = tmp_path / "one", tmp_path / "many"
    run_cli(["static-cuboid", *_sets(CLUSTER), "--out", one, "--no-fields", "--quiet"], check=0)
    run_cli(["static-cuboid", *_sets(CLUSTER), "--out", many, "--no-fields", "--quiet"], ranks=ranks, check=0)
    (s1, f1), (sn, fn) = read_run(one), read_run(many)
    assert np.abs(f1["T"] - fn["T"]).max() <= 1e-12 * np.abs(f1["T"]).max()
    assert sn["energy"]["relative_imbalance"] <= 1e-12


def test_generated_bed_sets_up_1e5_particles_within_a_minute():
    from mpi4py import MPI
    from sphpetsc.simulation import set_up
    s = load_scene("powder-layer", ["particles.per_side=80"])
    t0 = time.perf_counter()
    sim = set_up(s, ts_type="euler", comm=MPI.COMM_WORLD)
    elapsed = time.perf_counter() - t0
    assert sim.particles.n_solid >= 1e5 and elapsed < 60.0, (sim.particles.n_solid, elapsed)


@pytest.mark.parametrize("case,per_side,alpha", [("powder-cluster", 28, 2e5), ("powder-cluster", 28, 1e4),
                                                 ("powder-layer", 48, 1e4)])
def test_deposited_within_one_percent_of_the_exact_union(tmp_path, case, per_side, alpha):
    """The deposited energy against the exact sphere union's absorbed energy (absorption_spheres,
    ray by ray, no code shared with the deposition): the difference is the lattice's staircase
    (README: 0.52 / 0.09 % on the bed at 48 / 72 per side with alpha = 1e4); the solver's own audit
    closes to round-off."""
    out = tmp_path / "run"
    run_cli([case, "--set", f"particles.per_side={per_side}", "--set", f"laser.alpha={alpha}",
             "--set", "run.end_tau=0.05", "--out", out, "--no-fields", "--quiet"], check=0)
    summary, _ = read_run(out)
    e = summary["energy"]
    assert abs(e["deposited_J"] / e["absorbed_J"] - 1) < 0.01
    assert e["relative_imbalance"] < 1e-12
