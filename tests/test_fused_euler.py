"""The explicit Euler step in the product's own pass (sphpetsc/fused_euler.py): the same steps, the
same temperatures and the same energy as PETSc's TSEULER step with the same product, the same last
good state when the guard stops a run, and TSEULER wherever the fused step does not apply."""
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from benchmarks.performance.petsc_builds import petsc_cc_flags
from conftest import MPIEXEC, ROOT
from sphpetsc import matmult
from sphpetsc.scene import load_scene
from sphpetsc.simulation import make_stepper, set_up
from sphpetsc.stepping import RunFailure, Stepper

KERNELS = matmult.library()[1]["kernels"]
# walls, the mirror surface and the fourth-order Laplacian (rows of every kind); a moving spot: the
# source changes every step (the pre-step hook refills it)
MOVING = ["particles.per_side=11", "sph.surface_treatment='mirror'", "sph.laplacian='fourth_order'"]
# both contract u + dt f to one FMA where PETSc is built for this CPU: then bit for bit
CONTRACTS = "-march=native" in petsc_cc_flags()


def simulation(case="moving-cuboid", *extra, ts_type="euler"):
    return set_up(load_scene(case, [*MOVING, *extra]), ts_type=ts_type, comm=MPI.COMM_WORLD)


def stepper_with(sim, kernel, fuse, bound=None):
    """A Stepper like the solver's, with ``kernel``'s compiled product, fused or in TSEULER."""
    op = sim.problem.operator
    product = matmult.CompiledProduct(op.mat, op.diag_csr, op.off_csr, op.ghosts, kernel)
    made = make_stepper(sim.scene, sim.problem, sim.heat_capacity, "euler", sim.dt, MPI.COMM_WORLD)
    st = Stepper(comm=MPI.COMM_WORLD, mat=op.mat, heat_capacity=sim.heat_capacity, terms=sim.problem.terms,
                 wall_coupling=made.wall_coupling, wall_source=made.wall_source, ts_type="euler", dt=sim.dt,
                 explicit_scaled=True, temperature_bound=bound or made.temperature_bound,
                 boundary_rule=made.boundary_rule, fuse_euler=fuse,
                 matmult=matmult.ProductChoice(product, f"compiled-{kernel}", "test"))
    T = sim.heat_capacity.duplicate()
    T.set(0.0)
    st.start(T)
    return st


def compare(a, b):
    ta, tb = a.u.getArray(readonly=True), b.u.getArray(readonly=True)
    if CONTRACTS:
        assert np.array_equal(ta, tb)
    else:
        assert np.max(np.abs(ta - tb)) <= 1e-14 * np.max(np.abs(tb))


@pytest.mark.parametrize("kernel", KERNELS)
def test_fused_step_equals_tseuler(kernel):
    """Two output segments whose ends are not whole steps (MATCHSTEP shortens their last steps,
    PETSc's TSAdaptChoose in both), a moving source: the same step count, clock, deposited and wall
    energy, and temperatures equal bit for bit (within 1e-14 where PETSc does not contract)."""
    sim = simulation()
    fused, plain = stepper_with(sim, kernel, True), stepper_with(sim, kernel, False)
    assert fused.step_kind == "fused-euler" and plain.step_kind == "petsc"
    ends = [7.37 * sim.dt, 15.5 * sim.dt]
    for t_out in ends:
        assert fused.advance_to(t_out) and plain.advance_to(t_out)
        assert fused.state.step == plain.state.step and fused.state.t == plain.state.t == t_out
        compare(fused, plain)
    assert fused.state.step == 17                          # 8 + 9 steps: the shortened ones included
    assert fused.state.deposited_J == plain.state.deposited_J > 0
    assert fused.state.boundary_J == pytest.approx(plain.state.boundary_J, rel=1e-13, abs=1e-300)
    assert np.max(fused.u.getArray(readonly=True)) > 0
    # the last good state is the one the last step started from, in both
    ga, gb = fused.last_good.getArray(readonly=True), plain.last_good.getArray(readonly=True)
    assert np.max(np.abs(ga - gb)) <= 1e-14 * np.max(np.abs(gb))
    assert not np.array_equal(ga, fused.u.getArray(readonly=True))


def test_guard_stops_with_the_state_before_the_step():
    """A bound that the 5th step's temperature exceeds: RunFailure at step 5, the fused step's
    guard (max |T| from the product's pass) says so, and the last good state is the state after 4
    steps, as in TSEULER."""
    sim = simulation("static-cuboid")
    ref = stepper_with(sim, KERNELS[-1], True)
    ref.advance_to(4 * sim.dt)
    after4 = ref.u.getArray(readonly=True).copy()
    ref.advance_to(5 * sim.dt)
    limit = 0.5 * (np.max(after4) + np.max(ref.u.getArray(readonly=True)))
    for fuse in (True, False):
        st = stepper_with(sim, KERNELS[-1], fuse, bound=lambda state: limit)
        with pytest.raises(RunFailure, match="exceeds the bound") as err:
            st.advance_to(10 * sim.dt)
        assert err.value.step == 5
        good, snap = st.last_good_snapshot()
        assert snap["step"] == 4
        assert np.max(np.abs(good.getArray(readonly=True) - after4)) <= 1e-14 * np.max(after4)


def test_a_non_finite_state_stops_the_fused_step():
    sim = simulation("static-cuboid")
    st = stepper_with(sim, KERNELS[-1], True)
    st.advance_to(2 * sim.dt)
    with st.u as T:
        T[3] = np.nan
    with pytest.raises(RunFailure, match="non-finite temperature"):
        st.advance_to(4 * sim.dt)


@pytest.mark.parametrize("extra, ts_type, why", [
    ((), "beuler", "the scheme is beuler"),
    (("run.matmult='petsc'",), "euler", "PETSc's MatMult"),
    (("surface_loss.h=100",), "euler", "state term"),
])
def test_tseuler_where_the_fused_step_does_not_apply(extra, ts_type, why):
    """Implicit schemes, PETSc's MatMult, a state term (or a temperature-dependent material): the
    step is PETSc's own, and summary.json's reason says why; the default explicit run is fused."""
    assert simulation("static-cuboid").stepper.step_kind == "fused-euler"
    st = simulation("static-cuboid", *extra, ts_type=ts_type).stepper
    assert st.step_kind == "petsc" and why in st.step_reason


@pytest.mark.parametrize("ranks, per_side", [(2, 13), (2, 21), (3, 21)])
def test_fused_step_equals_tseuler_on_several_ranks(ranks, per_side):
    """The off-diagonal pass ends the rows next to other ranks (all of them without row patterns):
    the same temperatures and the same wall energy as TSEULER, whichever pass ends a wall row."""
    proc = subprocess.run([str(MPIEXEC), "-n", str(ranks), sys.executable, str(ROOT / "tests" / "fused_euler_check.py"),
                           str(per_side)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    equal, t_diff, wall_diff, steps_fused, steps_plain, wall = [s for s in proc.stdout.splitlines()
                                                                if s.startswith("@@ ")][0].split()[1:]
    assert (equal == "True") if CONTRACTS else float(t_diff) <= 1e-14
    assert float(wall_diff) <= 1e-13 and abs(float(wall)) > 0
    assert steps_fused == steps_plain == "10"
