"""``python -m sphpetsc`` (and the ``sphpetsc`` console script): PETSc is initialised with the
command line's PETSc options before any module imports it, so every option (-ts_type, -log_view,
...) reaches PETSc's options database.

``compare`` and ``study`` belong to the cross-check layer above this package (``python -m
crosscheck``): they are handed over to it as a new process image, before MPI or PETSc start, so this
package never imports that layer."""

import os
import sys

import petsc4py

from .cli_args import CROSS_CHECK_COMMANDS, split_petsc_args

OURS, PETSC_ARGS = split_petsc_args(sys.argv[1:])
if OURS and OURS[0] in CROSS_CHECK_COMMANDS:
    os.execv(sys.executable, [sys.executable, "-m", "crosscheck", *sys.argv[1:]])
petsc4py.init([sys.argv[0], *PETSC_ARGS])

from .cli import main  # noqa: E402  (after petsc4py.init, on purpose)


def console():
    sys.exit(main(OURS, PETSC_ARGS))


if __name__ == "__main__":
    console()
