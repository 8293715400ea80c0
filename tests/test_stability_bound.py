"""dt_stable of the assembled operator against an independent scipy eigsh, and its independence of
the row order (the start vector is a function of the global ids)."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from petsc4py import PETSc

from sphpetsc.conduction import assemble_rows
from sphpetsc.geometry import build_particles
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.scene import load_scene
from sphpetsc.stability import stability_bound


def _operator(n, h):
    """The conduction matrix L and heat capacities of the static cuboid, one rank, row order."""
    s = load_scene("static-cuboid", [f"particles.per_side={n}", f"sph.h_ratio={h}"])
    p = build_particles(s)
    lay = make_layout(p, 1, 0)
    return assemble_rows(p, lay, local_particles(p, lay, 2 * s.h), h=s.h).matrix, p.heat_capacity[lay.order]


def _petsc(A, cap):
    A = sp.csr_matrix(A)
    A.sort_indices()
    mat = PETSc.Mat().createAIJ(size=A.shape, csr=(A.indptr.astype(PETSc.IntType),
                                                    A.indices.astype(PETSc.IntType), A.data))
    M = mat.createVecLeft()
    M.setArray(cap)
    return mat, M


@pytest.mark.parametrize("n,h", [(9, 1.5), (9, 2.5), (13, 1.5), (13, 2.5)])
@pytest.mark.parametrize("scaled", [True, False])
def test_dt_stable_within_10_percent_of_eigsh(n, h, scaled):
    L, cap = _operator(n, h)
    bound = stability_bound(*_petsc(sp.diags(1 / cap) @ L if scaled else L, cap), scaled=scaled)
    # independent: the generalised symmetric problem L v = lambda M v
    lam = sla.eigsh(L, k=1, M=sp.diags(cap), which="LM", return_eigenvectors=False)[0]
    true_dt = 2 / abs(lam)
    assert bound.dt_stable <= true_dt * (1 + 1e-9)          # never over-promises
    assert bound.dt_stable >= 0.9 * true_dt                  # and within 10 %
    assert bound.dt_gershgorin <= true_dt * (1 + 1e-9)


def test_the_bound_depends_on_the_ids_not_on_the_row_order():
    """The Lanczos start vector is a hash of each row's global id (stability.start_vector): the rows
    of a rank run x fastest while the ids are the Morton order (distribute.py), so the same operator
    with its rows permuted and the ids passed gives the same dt_stable, on any number of ranks."""
    L, cap = _operator(9, 1.5)
    A = sp.csr_matrix(sp.diags(1 / cap) @ L)
    perm = np.random.default_rng(3).permutation(A.shape[0])       # row i of the permuted: id perm[i]
    one = stability_bound(*_petsc(A, cap), scaled=True)
    same = stability_bound(*_petsc(A[perm][:, perm], cap[perm]), scaled=True, ids=perm)
    by_row = stability_bound(*_petsc(A[perm][:, perm], cap[perm]), scaled=True)
    assert same.dt_stable == pytest.approx(one.dt_stable, rel=1e-12)
    assert by_row.dt_stable != pytest.approx(one.dt_stable, rel=1e-9)      # the start vector matters
