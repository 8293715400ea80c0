"""Splitting a command line into our arguments and PETSc's (no PETSc import here: the split must
happen before PETSc is initialised, so that its options database sees the command line)."""

from __future__ import annotations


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
