"""``python -m crosscheck``: PETSc is initialised with the command line's PETSc options before any
module imports it, so the SPH run of ``compare`` sees -ts_type, -log_view, ... (as sphpetsc's own
command line does)."""

import sys

import petsc4py

from sphpetsc.cli_args import split_petsc_args

OURS, PETSC_ARGS = split_petsc_args(sys.argv[1:])
petsc4py.init([sys.argv[0], *PETSC_ARGS])

from .cli import main  # noqa: E402  (after petsc4py.init, on purpose)

if __name__ == "__main__":
    sys.exit(main(OURS, PETSC_ARGS))
