"""The same command gives the same numbers: PETSc's VecMDot takes BLAS gemv when the vectors lie at
one stride in memory and its own loop otherwise, so the Lanczos stability bound (its basis placed
wherever malloc put it) changed in its last bits from run to run.  simulation.set_up turns the gemv
path off unless the user chose (sphpetsc.simulation.reproducible_vec_ops)."""
import subprocess
import sys

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from sphpetsc.scene import load_scene
from sphpetsc.simulation import reproducible_vec_ops, set_up

N = 1331


def mdot_two_layouts():
    """VecMDot of one vector against 12, once with the 12 at one stride in one block of memory (the
    layout gemv takes) and once each in its own allocation: (strided, scattered)."""
    rng = np.random.default_rng(7)
    data = rng.standard_normal((13, N))
    block = np.zeros((12, N + 8))                   # rows at a constant stride
    block[:, :N] = data[1:]
    strided = [PETSc.Vec().createWithArray(block[i, :N], comm=PETSc.COMM_SELF) for i in range(12)]
    scattered = [PETSc.Vec().createWithArray(data[1 + i].copy(), comm=PETSc.COMM_SELF) for i in range(12)]
    w = PETSc.Vec().createWithArray(data[0].copy(), comm=PETSc.COMM_SELF)
    return np.asarray(w.mDot(strided)), np.asarray(w.mDot(scattered))


def test_set_up_turns_petscs_layout_dependent_mdot_off():
    set_up(load_scene("static-cuboid", ["particles.per_side=7"]), ts_type="euler", comm=MPI.COMM_WORLD)
    assert PETSc.Options().getBool("vec_mdot_use_gemv") is False
    a, b = mdot_two_layouts()
    assert np.array_equal(a, b)                     # the result no longer depends on the layout


def test_petscs_default_depends_on_the_layout():
    """Why: with PETSc's default the two layouts give different bits (run in a fresh process)."""
    code = ("import sys; sys.path.insert(0, 'tests')\n"
            "import petsc4py; petsc4py.init([])\n"
            "from test_reproducible import mdot_two_layouts\n"
            "import numpy as np\n"
            "a, b = mdot_two_layouts(); print(int(np.array_equal(a, b)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "0", out.stdout + out.stderr


def test_a_users_own_choice_wins():
    opts = PETSc.Options()
    opts.setValue("vec_mdot_use_gemv", "1")          # as -vec_mdot_use_gemv 1 on the command line
    try:
        reproducible_vec_ops()
        assert opts.getBool("vec_mdot_use_gemv") is True
    finally:
        opts.setValue("vec_mdot_use_gemv", "0")
