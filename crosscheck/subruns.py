"""Sub-runs: a solver run as a user would type it, in its own process.

The accuracy-cost study and the benchmarks run each SPH configuration as a separate command line,
because a configuration chooses its own rank count (mpiexec) and PETSc options, and PETSc reads
its options database once per process.  This module imports no solver (in particular no PETSc),
so ``benchmarks.common`` can use it without initialising PETSc.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# The mpiexec of the environment the solver was installed in (the one that matches its MPI).
MPIEXEC = Path(sys.executable).parent / "mpiexec"


# The flags that make a run quiet and small (no per-step log, no VTU fields), per command.
QUIET = {"sphpetsc": ("--no-fields", "--quiet"), "crosscheck compare": ("--quiet",)}


def run_command(module, case, out, overrides=(), extra=(), ranks=1, subcommand=None) -> list:
    """The command line that runs ``case`` with ``module`` (sphpetsc, reference_fem, or crosscheck
    with subcommand "compare") into ``out``, as a user would type it: --set overrides, then extra
    (PETSc) options; under mpiexec for ranks > 1."""
    cmd = [sys.executable, "-m", module, *([subcommand] if subcommand else []), str(case), "--out", str(out)]
    cmd += QUIET.get(f"{module} {subcommand}" if subcommand else module, ())
    for o in overrides:
        cmd += ["--set", o]
    cmd += list(extra)
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    return cmd


def as_typed(cmd) -> str:
    """A command line as one shell-quoted string (how study.json and study.md show it)."""
    return shlex.join(str(c) for c in cmd)


@dataclass
class SurfaceHistory:
    """A run's surface_history.npz: the top particle layer within 3 w0 of the spot's track (the
    points eq. 10 looks at), with its temperature at every output time."""
    tau: np.ndarray        # (n_t,)
    t: np.ndarray          # (n_t,) s
    x: np.ndarray          # (n, 3) m
    depth: np.ndarray      # (n,) m below the entry surface
    T: np.ndarray          # (n_t, n) K

    @classmethod
    def read(cls, path: Path) -> "SurfaceHistory":
        with np.load(path) as f:
            return cls(tau=f["tau"], t=f["t"], x=f["x"], depth=f["depth"], T=f["T"])


@dataclass
class SphSubRun:
    """What a finished SPH sub-run left: its summary and surface history, and the wall time of the
    whole process (interpreter start, imports, set-up, stepping, observers, files)."""
    summary: dict
    history: SurfaceHistory
    wall_s: float
    command: str
    kept_in: str = ""      # where the caller kept its files, if it did


class SubRunFailed(RuntimeError):
    """A sub-run exited with a non-zero code; the message is its last line on stderr."""


def run_sph(case, out: Path, overrides=(), petsc=(), ranks=1, cwd=None) -> SphSubRun:
    """Run one SPH configuration into ``out`` (created by the run) and read what it wrote."""
    cmd = run_command("sphpetsc", case, out, overrides, petsc, ranks)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SubRunFailed(f"exit {proc.returncode}: {last}")
    summary = json.loads((Path(out) / "summary.json").read_text())
    return SphSubRun(summary=summary, history=SurfaceHistory.read(Path(out) / "surface_history.npz"),
                     wall_s=wall, command=as_typed(cmd))
