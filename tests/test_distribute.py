"""The distributed set-up (distribute.py): each rank builds only its share and its halo, with the
global ids (the Morton order) and the rows of the whole-body build, on any number of ranks; a rank's
PETSc rows run x fastest (the product's runs, sphpetsc/matmult.c)."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import read_run, run_cli
from mpi4py import MPI

from sphpetsc.distribute import build_local, morton_keys, split_keys
from sphpetsc.geometry import cell_jitter
from sphpetsc.kernels import SUPPORT
from sphpetsc.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
MPIRUN = Path(sys.executable).with_name("mpirun")

CASES = [
    ("static-cuboid", "particles.per_side=9"),
    ("hemisphere", "particles.per_side=13"),
    ("powder-cluster", "particles.per_side=12"),
    ("neumann-cuboid", "particles.per_side=8", "particles.jitter=0.3"),
    ("neumann-cuboid", "particles.per_side=8", 'boundary.walls="antisymmetric"',
     'boundary.dirichlet=["xmin","xmax","zmin","zmax"]', "laser.enabled=false"),
]


def _distribute_check(case, ranks):
    """distribute_check.py under mpirun: the largest difference to the whole-body rows, by id."""
    out = subprocess.run([str(MPIRUN), "-n", str(ranks), sys.executable, str(ROOT / "tests" / "distribute_check.py"),
                          *case], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return float(out.stdout.split("max difference")[1].split()[0])


@pytest.mark.parametrize("ranks", [2, 3])
@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(c[:1] + c[2:3]))
def test_distributed_rows_equal_the_whole_body_build(case, ranks):
    assert _distribute_check(case, ranks) < 1e-13


@pytest.mark.parametrize("ranks", [1, 3])
def test_rows_run_x_fastest_and_the_ids_are_the_morton_order(ranks):
    """distribute_check.py asserts on every rank that the owned rows are in lexicographic order of
    their lattice cells (x fastest), that the owned ids are a permutation of rstart..rend-1 in the
    rank's Morton order and are make_layout's rows (owned and halo); the matrix is the whole body's
    by id.  A jittered hemisphere: not a box, so a rank's cells are not whole x lines."""
    assert _distribute_check(("hemisphere", "particles.per_side=11", "particles.jitter=0.2"), ranks) < 1e-13


def test_splitters_give_exact_shares():
    rng = np.random.default_rng(1)
    keys = rng.choice(2 ** 40, size=1001, replace=False).astype(np.uint64)
    comm = MPI.COMM_SELF
    assert split_keys(comm, keys, keys.size).size == 0       # one rank: no splitter

    class Fake:                      # P ranks emulated on one process: each holds all keys / P
        size = 4

        def Allreduce(self, a, b, op):
            b[...] = a * 1               # one holder of every key
    s = split_keys(Fake(), keys, keys.size)
    srt = np.sort(keys)
    assert [int(np.searchsorted(srt, v)) for v in s] == [250, 500, 751]


def test_jitter_is_a_function_of_the_cell_and_the_seed():
    q = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 7, 9]])
    a = cell_jitter(q, 3)
    assert np.array_equal(a[1:3], cell_jitter(q[1:3], 3))       # independent of who else is built
    assert not np.array_equal(a, cell_jitter(q, 4))
    assert a.min() >= -1 and a.max() < 1 and np.unique(a).size == a.size
    big = cell_jitter(np.stack(np.meshgrid(*[np.arange(20)] * 3), -1).reshape(-1, 3), 0)
    assert abs(big.mean()) < 0.02 and abs(big.var() - 1 / 3) < 0.02       # uniform on [-1, 1)


def test_one_rank_holds_the_whole_body_rows_x_fastest_ids_in_morton_order():
    s = load_scene("static-cuboid", ["particles.per_side=7"])
    p, lay = build_local(s, MPI.COMM_SELF)
    q = np.rint((p.cell[:lay.n_local] - p.cell[:lay.n_local].min(axis=0)) / s.dx).astype(np.int64)
    # the rows: x fastest on the box; the ids: the Morton order
    nx, ny, _ = q.max(axis=0) + 1
    assert np.array_equal(q[:, 0] + nx * (q[:, 1] + ny * q[:, 2]), np.arange(lay.n_local))
    ids = lay.owned_ids
    assert np.array_equal(ids[np.argsort(morton_keys(q))], np.arange(lay.n_local))
    assert not np.array_equal(ids, np.arange(lay.n_local))
    assert lay.n_global == np.prod(s.lattice_shape) == p.n_solid
    # every wall kept is within the support of a solid particle
    from scipy.spatial import cKDTree
    d, _ = cKDTree(p.x[~p.wall]).query(p.x[p.wall])
    assert d.max() < SUPPORT * s.h


def test_the_summary_reports_how_the_body_is_split(tmp_path):
    out = tmp_path / "two"
    run_cli(["static-cuboid", "--set", "particles.per_side=9", "--set", "run.end_tau=0.1", "--out", out,
             "--no-fields", "--quiet"], ranks=2, check=0)
    summary, final = read_run(out)
    d = summary["distribution"]
    assert d["rows_min"] + d["rows_max"] == summary["particles"] == final["T"][~final["wall"]].size
    assert 0 < d["halo_max"] < d["rows_max"] and 0 < d["halo_over_rows_max"] < 1
    # a MatMult receives the ghost values: some halo particles, 8 bytes each
    assert 0 < d["received_bytes_per_matmult_max"] <= 8 * d["halo_max"]
