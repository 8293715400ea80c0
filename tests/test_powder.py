"""Powder layers (issue 14): the particles of the sphere union, floating spheres dropped, the beam
through the gaps (Beer-Lambert along the solid parts of each column), energy, ranks."""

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


def test_generated_bed_at_80_per_side_has_1e5_particles():
    # its set-up time (issue 14: within a minute) is benchmarks.performance.time_limits' powder_setup
    p = build_particles(load_scene("powder-layer", ["particles.per_side=80"]))
    assert p.n_solid >= 1e5, p.n_solid


# The powder layer's default Laplacian is the fourth-order one (scene.METHOD_DEFAULTS: beam centre
# against the FEM at tau 1 +2.5/+1.0/+2.4 % on the cluster at 42/49/56 per side, 0.0 % on the generated
# bed, against +6.1/+4.1/+3.9 % and +12.2 % with the standard one).  Its weights beyond 2 dx are
# negative, so there is no discrete maximum principle: measured to tau 1, sampled every 0.01 tau
# (benchmarks/results/powder_fem.md), min T / max T down to -1.2e-4 on the generated bed (36 per side;
# -5.1e-5 at 48, -3.6e-5 at 72) and -5.0e-5 on the cluster (28 per side; -9e-7 at 42-56).  The bound
# is 4x the worst, for runs to tau 1 only: on a bed with gaps between spheres the undershoot grows
# with the run's length, to 0.7 % (72 per side) .. 24 % (36) of max T at the steady state.
UNDERSHOOT_TAU1 = 5e-4


@pytest.mark.parametrize("case,per_side", [("powder-layer", 36), ("powder-cluster", 28)])
def test_default_undershoot_to_tau_one_is_bounded(tmp_path, case, per_side):
    out = tmp_path / "run"
    run_cli([case, "--set", f"particles.per_side={per_side}", "--set", "run.output_every_tau=0.01",
             "--out", out, "--no-fields", "--quiet"], check=0)
    summary, _ = read_run(out)
    sph, laser = summary["scene"]["sph"], summary["scene"]["laser"]
    assert (sph["surface_treatment"], sph["laplacian"], laser["deposition"]) == ("corrected", "fourth_order", "point")
    assert summary["end_tau"] == pytest.approx(1.0)
    low = summary["maximum_principle"]["lowest"]
    print(f"{case} at {per_side} per side, defaults, to tau 1: min T / max T = {low['min_over_max']:+.2e} "
          f"(at tau {low['tau']:g}; bound -{UNDERSHOOT_TAU1:g})")
    assert low["min_over_max"] >= -UNDERSHOOT_TAU1, low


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


def test_no_undershoot_at_the_steady_state_of_a_bed_with_gaps(tmp_path):
    """The generated bed at its steady state (backward Euler, steps of tau 1000 to tau 8000): with the
    pairs across gaps cut (the default) no particle goes below its initial temperature (measured
    min T / max T = +1.0e-5 at 36 per side); with them kept the fourth-order weights across the gaps
    draw heat from cold spheres into hot ones (-24 %)."""
    from sphpetsc.scene import load_scene
    base = load_scene("powder-layer")
    step = repr(1000.0 * base.laser.w0 ** 2 / (4.0 * base.material.diffusivity))
    rows = {}
    for gaps in ("cut", "keep"):
        out = tmp_path / gaps
        run_cli(["powder-layer", "--set", "particles.per_side=36", "--set", "run.end_tau=8000.0",
                 "--set", "run.output_every_tau=4000.0", "--set", f"sph.gap_pairs='{gaps}'", "-ts_type", "beuler",
                 "-ts_time_step", step, "-ts_adapt_type", "none", "--out", out, "--no-fields", "--quiet"], check=0)
        s, f = read_run(out)
        T = f["T"][~f["wall"].astype(bool)]
        rows[gaps] = T.min() / T.max()
        if gaps == "cut":
            assert "line_of_sight" in " ".join(s["effects"])
    assert rows["cut"] >= -1e-4, rows
    assert rows["keep"] < -0.1, rows          # the test could fail: without the cut it does
