"""``python -m sphpetsc`` (and the ``sphpetsc`` console script): PETSc is initialised with the
command line's PETSc options before any module imports it, so every option (-ts_type, -log_view,
...) reaches PETSc's options database."""

import sys

import petsc4py

from .cli_args import split_petsc_args

OURS, PETSC_ARGS = split_petsc_args(sys.argv[1:])
petsc4py.init([sys.argv[0], *PETSC_ARGS])

from .cli import main  # noqa: E402  (after petsc4py.init, on purpose)


def console():
    sys.exit(main(OURS, PETSC_ARGS))


if __name__ == "__main__":
    console()
