"""The conduction rows: symmetry, conservation, consistency, rank independence."""
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.distance import cdist

from sphpetsc.conduction import assemble_rows
from sphpetsc.geometry import build_particles, wall_layers
from sphpetsc.kernels import wendland_c2, wendland_c2_F
from sphpetsc.partition import local_particles, make_layout, morton_order
from sphpetsc.scene import load_scene

from conftest import MPIEXEC, ROOT


def _rows(scene, size=1, rank=0):
    p = build_particles(scene)
    lay = make_layout(p, size, rank)
    ids = local_particles(p, lay, 2 * scene.h)
    return p, lay, assemble_rows(p, lay, ids, h=scene.h)


def test_kernel_normalised_and_F_is_derivative():
    h = 1.0
    r = np.linspace(0, 2, 200001)
    integral = np.trapezoid(4 * np.pi * r ** 2 * wendland_c2(r, h), r)
    assert integral == pytest.approx(1.0, rel=1e-6)
    rr = np.linspace(0.1, 1.9, 50)
    dw = (wendland_c2(rr + 1e-6, h) - wendland_c2(rr - 1e-6, h)) / 2e-6
    assert np.allclose(wendland_c2_F(rr, h) * rr, dw, rtol=1e-6)


def test_lattice_counts_and_walls():
    s = load_scene("static-cuboid", ["particles.per_side=11", "sph.h_ratio=2.5"])
    p = build_particles(s)
    nx, ny, nz = s.lattice_shape
    assert p.n_solid == nx * ny * nz
    nl = wall_layers(s)
    assert nl == 5
    total = (nx + 2 * nl) * (ny + 2 * nl) * (nz + nl)
    assert p.n == total
    # top layer centres at depth dx/2, walls never above the top face
    assert np.isclose(p.x[:p.n_solid, 2].max(), -s.dx / 2)
    assert p.x[p.wall, 2].max() < 0
    n = load_scene("neumann-cuboid", ["particles.per_side=11"])
    assert build_particles(n).n == build_particles(n).n_solid


def test_matrix_symmetric_conservative_and_brute_force():
    s = load_scene("static-cuboid", ["particles.per_side=7", "sph.h_ratio=1.5"])
    p, lay, rows = _rows(s)
    L = rows.matrix.toarray()
    perm = lay.order
    # brute force in particle-id order
    x, vol, k = p.x, p.volume, p.k
    r = cdist(x[:p.n_solid], x)
    w = vol[:p.n_solid, None] * vol[None, :] * (k[:p.n_solid, None] + k[None, :]) * wendland_c2_F(r, s.h)
    np.fill_diagonal(w[:, :p.n_solid], 0.0)
    ref = np.zeros((p.n_solid, p.n_solid))
    ref -= w[:, :p.n_solid]
    ref[np.diag_indices(p.n_solid)] += w.sum(axis=1)
    Lid = L[np.ix_(np.argsort(perm), np.argsort(perm))]   # rows/cols back to id order
    assert np.allclose(Lid, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert np.allclose(L, L.T, rtol=1e-12, atol=0)
    off = L - np.diag(np.diag(L))
    assert off.min() >= 0
    # row sums: zero without walls, equal to the wall coupling with them
    assert np.allclose(L.sum(axis=1), rows.wall_diag, atol=1e-12 * np.abs(L).max())
    assert np.all(rows.wall_diag <= 0) and rows.wall_diag.min() < 0


def test_neumann_rows_sum_to_zero():
    s = load_scene("neumann-cuboid", ["particles.per_side=9"])
    _, _, rows = _rows(s)
    assert np.abs(rows.matrix.sum(axis=1)).max() < 1e-12 * abs(rows.matrix.diagonal()).max()
    assert np.all(rows.wall_diag == 0)


def test_interior_laplacian_of_quadratic():
    # For T = x^2 + y^2 + z^2 the Laplacian is 6 everywhere; deep inside the lattice the SPH sum
    # (L T)_a / (V_a k) must reproduce it closely.
    s = load_scene("neumann-cuboid", ["particles.per_side=21", "geometry.size=[1e-4,1e-4,1e-4]",
                                      "sph.h_ratio=2.0"])
    p, lay, rows = _rows(s)
    x = p.x[lay.order]
    T = (x ** 2).sum(axis=1)
    lap = rows.matrix @ T / (p.volume[0] * s.material.k)
    centre = np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1))
    assert lap[centre] == pytest.approx(6.0, rel=0.02)


def test_rows_split_across_ranks_equal_serial():
    s = load_scene("static-cuboid", ["particles.per_side=9", "sph.h_ratio=2.0"])
    _, _, serial = _rows(s)
    parts = [_rows(s, 3, r)[2].matrix.toarray() for r in range(3)]
    diff = np.abs(np.vstack(parts) - serial.matrix.toarray()).max()
    assert diff <= 1e-14 * np.abs(serial.matrix.data).max()


def test_morton_order_is_a_permutation_with_locality():
    x = np.random.default_rng(0).uniform(0, 1, (5000, 3))
    perm = morton_order(x, 0.05)
    assert np.array_equal(np.sort(perm), np.arange(5000))
    steps = np.linalg.norm(np.diff(x[perm], axis=0), axis=1).mean()
    assert steps < 0.5 * np.linalg.norm(np.diff(x, axis=0), axis=1).mean()


@pytest.mark.parametrize("ranks", [1, 2, 3])
@pytest.mark.parametrize("case", [("static-cuboid",), ("neumann-cuboid", "sph.surface_treatment='mirror'")],
                         ids=["walls", "mirror"])
def test_petsc_operator_equals_scipy_rows(case, ranks):
    """The streamed split-array PETSc matrix (scaled and not) holds exactly the assembled rows."""
    cmd = [sys.executable, str(ROOT / "tests" / "operator_check.py"), *case, "particles.per_side=9"]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert float(out.stdout.split()[-1]) < 1e-14


@pytest.mark.parametrize("h_ratio", [1.5, 2.5])
def test_pair_chunks_bounded_by_pairs_not_rows(h_ratio, monkeypatch):
    """A chunk holds about the requested number of pairs whatever the kernel width (the wide
    kernel's temporaries once made the hemisphere's set-up peak at 1.7 GB for 74k particles)."""
    from sphpetsc import neighbours
    from sphpetsc.neighbours import pair_chunks
    s = load_scene("neumann-cuboid", ["particles.per_side=31", f"sph.h_ratio={h_ratio}"])
    p = build_particles(s)
    target = 300_000
    with monkeypatch.context() as m:
        m.setattr(neighbours, "CHUNKS_PER_RANK", 1)
        sizes = [i.size for _, _, i, _, _ in pair_chunks(p.x, p.n, 2 * s.h, pairs=target)]
    assert len(sizes) > 3
    assert max(sizes) <= target
    assert np.median(sizes) >= 0.5 * target
    # and at most 1/CHUNKS_PER_RANK of the rows' pairs (then memory per rank falls as 1/P)
    whole = [i.size for _, _, i, _, _ in pair_chunks(p.x, p.n, 2 * s.h, pairs=10 ** 9)]
    share = max(neighbours.MIN_PAIRS_PER_CHUNK, sum(whole) // neighbours.CHUNKS_PER_RANK)
    assert max(whole) <= 1.25 * share and np.median(whole) >= 0.5 * share   # (a chunk has at least 256 rows)


def test_pairs_strictly_inside_the_support(monkeypatch):
    """At h_ratio 1.5 the lattice puts neighbours at exactly 2h, whose weights are round-off: none is
    stored (11.5 % of the entries at 21 per side), the operator stays symmetric with zero row sums."""
    import sphpetsc.neighbours as neighbours
    s = load_scene("neumann-cuboid", ["particles.per_side=12", "sph.h_ratio=1.5", "sph.surface_treatment='none'",
                                      "sph.laplacian='standard'"])
    p = build_particles(s)
    lay = make_layout(p, 1, 0)
    ids = local_particles(p, lay, 2 * s.h)
    L = assemble_rows(p, lay, ids, h=s.h).matrix
    off = L - sp.diags(L.diagonal())
    off.eliminate_zeros()
    assert abs(off).data.min() > 1e-9 * abs(off).data.max()      # no round-off entries (~1e-17 at 2h)
    assert abs(L - L.T).max() <= 1e-14 * abs(L).max()
    assert abs(np.asarray(L.sum(axis=1))).max() <= 1e-12 * abs(L).max()
    monkeypatch.setattr(neighbours, "SUPPORT_EDGE", 0.0)
    full = assemble_rows(p, lay, ids, h=s.h).matrix
    assert full.nnz > 1.08 * L.nnz            # the edge pairs are there to drop (9.2 % at 12 per side)
    assert abs(full - L).max() < 1e-30 * abs(L).max()
