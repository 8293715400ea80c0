"""Stepping to output times (Stepper.advance_to): a step that would end a few ulp short of the
output time is stretched to it instead of leaving a sliver step behind (output times converted
through tau are a few ulp off whole steps; test_stability_materials once took 5 steps for 4)."""
import pytest
from mpi4py import MPI

from sphpetsc.scene import load_scene
from sphpetsc.simulation import set_up
from sphpetsc.stepping import SLIVER

SMALL = ["particles.per_side=9", "run.end_tau=0.2"]


def stepper(ts_type):
    sim = set_up(load_scene("static-cuboid", SMALL), ts_type=ts_type, comm=MPI.COMM_WORLD)
    T = sim.heat_capacity.duplicate()
    T.set(0.0)
    sim.stepper.start(T)
    return sim.stepper


@pytest.mark.parametrize("ts_type", ["euler", "beuler"])
@pytest.mark.parametrize("excess", [1e-13, 1e-11])       # both above PETSc's own 10 machine epsilon
def test_a_step_a_few_ulp_short_of_the_output_reaches_it(ts_type, excess):
    st = stepper(ts_type)
    h = st.dt
    for k in (1, 2, 3):
        assert st.advance_to(k * h * (1 + excess))
        assert st.state.step == k and st.state.t == k * h * (1 + excess)


def test_a_real_remainder_still_gets_its_own_step():
    st = stepper("euler")
    h = st.dt
    assert st.advance_to(h * (1 + 100 * SLIVER))          # 1e-7 of a step: a step of its own
    assert st.state.step == 2
