"""SPH heat conduction for laser heating, on PETSc."""

import os as _os

# One thread per MPI rank, PETSc's model.  Without this, numpy's OpenBLAS starts a thread per core in
# every rank: under `mpirun -n 2` on a 2-core machine (or beside any other load) a dot product of 1e6
# doubles took 16 ms instead of 0.7 (measured here with OPENBLAS_NUM_THREADS=2 against 1).  Set before
# numpy is first imported (python -m sphpetsc imports this package first); a user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
del _var
