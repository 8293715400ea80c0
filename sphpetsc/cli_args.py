"""Splitting a command line into our arguments and PETSc's (no PETSc import here: the split must
happen before PETSc is initialised, so that its options database sees the command line)."""

from __future__ import annotations

import sys

# the commands of the cross-check layer (python -m crosscheck), reachable as python -m sphpetsc too
CROSS_CHECK_COMMANDS = ("compare", "study")


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def split_petsc_args(argv):
    """Separate PETSc options (single dash, with the value that follows them) from ours (double
    dash and positionals)."""
    ours, petsc = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("-") and not a.startswith("--") and len(a) > 1 and not _is_number(a):
            petsc.append(a)
            if i + 1 < len(argv) and (not argv[i + 1].startswith("-") or _is_number(argv[i + 1])):
                petsc.append(argv[i + 1])
                i += 1
        else:
            ours.append(a)
        i += 1
    return ours, petsc


def command_line(argv=None, petsc_args=None) -> tuple:
    """(ours, PETSc's): ``argv`` as given when ``petsc_args`` were already split off (and handed to
    petsc4py.init), else both split from ``argv`` (default sys.argv[1:])."""
    if petsc_args is None:
        argv, petsc_args = split_petsc_args(list(sys.argv[1:] if argv is None else argv))
    return list(argv), list(petsc_args)


def usage_exit(ours, usage) -> int | None:
    """Print the usage and return the exit code when no command or help is asked for, else None."""
    if ours and ours[0] not in ("-h", "--help", "help"):
        return None
    print(usage)
    return 0 if ours else 2
