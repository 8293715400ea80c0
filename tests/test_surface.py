"""Marrone surface detection, normals, beam-entry depth; hemisphere runs across ranks."""
import numpy as np
import pytest

from conftest import read_run, run_cli
from sphpetsc import surface
from sphpetsc.geometry import build_particles
from sphpetsc.scene import load_scene


@pytest.mark.parametrize("h", [1.5, 2.5])
def test_neumann_cuboid_flags_exactly_the_outer_layer(h):
    s = load_scene("neumann-cuboid", ["particles.per_side=11", f"sph.h_ratio={h}"])
    p = build_particles(s)
    n = p.n_solid
    r = surface.detect(p.x, p.volume, ~p.wall, n, h=s.h, dx=p.dx)
    x = p.x[:n]
    outer = np.any(np.isclose(x, x.min(0), atol=1e-3 * p.dx) | np.isclose(x, x.max(0), atol=1e-3 * p.dx), axis=1)
    assert np.array_equal(r.flag, outer)
    # away from the edges (beyond the kernel support) the top face's normals point straight up
    away = np.all((x[:, :2] - x[:, :2].min(0) > 2 * s.h) & (x[:, :2].max(0) - x[:, :2] > 2 * s.h), axis=1)
    top = np.isclose(x[:, 2], x[:, 2].max()) & away
    assert top.any()
    assert np.allclose(r.normal[top], [0, 0, 1], atol=1e-8)


def test_lattice_ball():
    R, dx = 10.0, 1.0
    g = np.arange(-12, 13) * dx
    X = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    X = X[np.linalg.norm(X, axis=1) <= R]
    r = surface.detect(X, np.ones(len(X)), np.ones(len(X), bool), len(X), h=2.5 * dx, dx=dx)
    rad = np.linalg.norm(X, axis=1)
    assert r.flag[rad >= R - 0.5 * dx].mean() >= 0.95
    assert not r.flag[rad < R - 1.5 * dx].any()
    cos = np.einsum("ij,ij->i", r.normal[r.flag], X[r.flag] / rad[r.flag, None])
    assert (cos > np.cos(np.radians(10))).mean() >= 0.95


def test_detected_depth_on_cuboid_top_equals_geometry(tmp_path):
    out = tmp_path / "c"
    run_cli(["static-cuboid", "--set", "particles.per_side=15", "--set", "laser.depth='detect'",
             "--set", "run.end_tau=0.2", "--no-fields", "--out", out], check=0)
    summary, f = read_run(out)
    assert "surface_detection" in summary["effects"] and "depth_detect" in summary["effects"]
    sol = ~f["wall"]
    near = sol & (np.hypot(f["x"][:, 0], f["x"][:, 1]) <= 3e-5)
    assert np.abs(f["depth"][near] + f["x"][near, 2]).max() <= 0.05 * summary["dx"]
    assert summary["energy"]["deposited_vs_absorbed"] < 1e-10


def test_hemisphere_corrected_identical_on_1_and_3_ranks(tmp_path):
    """The tangent-plane ghosts use surface particles of every rank: the operator must not care."""
    Ts = []
    for ranks in (1, 3):
        out = tmp_path / f"c{ranks}"
        run_cli(["hemisphere", "--set", "particles.per_side=19", "--set", "sph.surface_treatment='corrected'",
                 "--set", "sph.laplacian='fourth_order'", "--set", "sph.h_ratio=1.5", "--set", "run.end_tau=0.2",
                 "--no-fields", "--quiet", "--out", out], ranks=ranks, check=0)
        s, f = read_run(out)
        assert s["energy"]["relative_imbalance"] < 1e-10
        Ts.append(f["T"])
    assert np.max(np.abs(Ts[1] - Ts[0])) <= 1e-12 * np.abs(Ts[0]).max()


def test_hemisphere_identical_on_1_2_3_ranks(tmp_path):
    res = []
    for ranks in (1, 2, 3):
        out = tmp_path / f"h{ranks}"
        run_cli(["hemisphere", "--set", "particles.per_side=19", "--set", "run.end_tau=0.2",
                 "--no-fields", "--out", out], ranks=ranks, check=0)
        res.append(read_run(out))
    (s1, f1) = res[0]
    # against the exact body's absorption (absorption.py): the terraced lattice body differs from
    # the sphere by what its columns absorb (measured +2.6e-8 at 19 per side; tests/test_absorption.py)
    assert 0 < s1["energy"]["deposited_vs_absorbed"] < 1e-7
    assert s1["energy"]["relative_imbalance"] < 1e-10
    sol = ~f1["wall"]
    assert np.isfinite(f1["depth"][sol]).all()
    # depth within a quarter cell of the exact sphere for every particle within 3 w0 of the axis
    R = s1["scene"]["geometry"]["radius"]
    x = f1["x"]
    near = sol & (np.hypot(x[:, 0], x[:, 1]) <= 3e-5)
    zs = -R + np.sqrt(np.maximum(R ** 2 - x[:, 0] ** 2 - x[:, 1] ** 2, 0))
    err = np.abs(f1["depth"] - (zs - x[:, 2]))[near] / s1["dx"]
    assert err.max() < 0.25
    for s, f in res[1:]:
        assert np.array_equal(f["surface"], f1["surface"])
        assert np.allclose(f["normal"], f1["normal"], rtol=0, atol=1e-12)
        assert np.allclose(f["depth"][sol], f1["depth"][sol], rtol=1e-12, atol=0)
        assert np.max(np.abs(f["T"] - f1["T"])) <= 1e-12 * np.abs(f1["T"]).max()


def test_detection_is_not_decided_by_round_off():
    """A lattice puts neighbours exactly on the scan region's boundary; the flags must not depend on
    the last bits of the positions (1e-13 dx of noise flipped 3 flags of the default hemisphere)."""
    from sphpetsc.partition import local_particles, make_layout
    s = load_scene("hemisphere", ["particles.per_side=37"])
    p = build_particles(s)
    lay = make_layout(p, 1, 0)
    ids = local_particles(p, lay, 2 * s.h)
    x = p.x[ids]
    noise = np.random.default_rng(0).standard_normal(x.shape) * 1e-11 * p.dx
    a, b = (surface.detect(y, p.volume[ids], ~p.wall[ids], lay.n_local, h=s.h, dx=p.dx) for y in (x, x + noise))
    assert np.array_equal(a.flag, b.flag)
