"""Command line: ``python -m sphpetsc [run] CASE``, ``cases``; PETSc options pass through.

Arguments that start with a single '-' and are not ours go to PETSc's options database
(``-ts_type beuler -ts_monitor``), together with the value that follows them.  Bad input gives
one line on stderr and exit code 2; a run stopped by a guard exits with 3.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .scene import SceneError, builtin_cases, load_scene

USAGE = """usage: python -m sphpetsc [run] CASE [--set key=value ...] [--out DIR] [--allow-unstable]
                          [--no-fields] [--plots] [PETSc options, e.g. -ts_type beuler]
       python -m sphpetsc compare CASE [--set ...] [--out DIR] [--order 1|2] [--level N]
       python -m sphpetsc study accuracy-cost [--quick] [--out DIR]
       python -m sphpetsc cases"""


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def split_petsc_args(argv):
    """Separate PETSc options (single dash) from ours (double dash and positionals)."""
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


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise SceneError(message)


def _run_parser():
    p = _Parser(prog="python -m sphpetsc run", add_help=False)
    p.add_argument("case")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path)
    p.add_argument("--allow-unstable", action="store_true")
    p.add_argument("--no-fields", action="store_true", help="skip the VTU field files")
    p.add_argument("--plots", action="store_true", help="write PNG figures (matplotlib)")
    p.add_argument("--quiet", action="store_true")
    return p


def _check_out_dir(path: Path) -> None:
    probe = path if path.exists() else path.parent
    while not probe.exists():
        probe = probe.parent
    if path.exists() and not path.is_dir():
        raise SceneError(f"--out {str(path)!r}: exists and is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise SceneError(f"--out {str(path)!r}: not writable")


def _error(msg: str) -> int:
    from mpi4py import MPI
    if MPI.COMM_WORLD.rank == 0:
        print(f"sphpetsc: error: {msg}", file=sys.stderr)
    return 2


def cmd_cases() -> int:
    import tomllib
    for name, path in builtin_cases().items():
        desc = tomllib.loads(path.read_text()).get("description", "")
        print(f"{name:24s} {desc}")
    return 0


def cmd_run(args, petsc_args, compare=False) -> int:
    import petsc4py
    petsc4py.init([sys.argv[0]] + petsc_args)
    from mpi4py import MPI
    from petsc4py import PETSc

    from .stepping import known_ts_types
    comm = MPI.COMM_WORLD
    try:
        parser = _run_parser()
        if compare:
            parser.add_argument("--order", type=int, choices=(1, 2), default=2, help="FEM element order")
            parser.add_argument("--level", type=int, default=0, help="FEM mesh refinement level")
        ns = parser.parse_args(args)
        scene = load_scene(ns.case, ns.set)
        opts = PETSc.Options()
        ts_type = opts.getString("ts_type", scene.run.ts_type)
        if ts_type not in known_ts_types():
            key = "-ts_type" if opts.hasName("ts_type") else "run.ts_type"
            raise SceneError(f"{key}: unknown TS type {ts_type!r}; try euler, rk, beuler, cn, bdf, arkimex")
        stamp = time.strftime('%Y%m%d-%H%M%S')
        out_dir = ns.out or Path("runs") / (f"compare-{scene.name}-{stamp}" if compare else f"{scene.name}-{stamp}")
        _check_out_dir(out_dir)
        from . import solver
        # Validation done: only now create the folder (a bad scene leaves nothing behind).
        made = None
        if comm.rank == 0:
            try:
                out_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                made = f"--out {str(out_dir)!r}: cannot create the folder ({exc.strerror})"
        made = comm.bcast(made, root=0)
        if made:
            raise SceneError(made)
        log = (lambda *a, **k: None) if ns.quiet else (lambda *a, **k: print(*a, **k, flush=True))
        if compare:
            from .report import compare as run_compare
            if not scene.has_laser:
                raise SceneError("compare: the scene has no [laser] table; nothing to compare")
            code = run_compare(scene, ts_type=ts_type, out_dir=out_dir, fem_order=ns.order,
                               fem_level=ns.level, comm=comm, log=log)
            if comm.rank == 0 and not ns.quiet:
                print(f"[sphpetsc] comparison in {out_dir}/ (report.md, comparison.json, *.png; sph/ holds the SPH run)")
            return code
        result = solver.run(scene, ts_type=ts_type, out_dir=out_dir, allow_unstable=ns.allow_unstable,
                            write_fields=not ns.no_fields, plots=ns.plots, log=log, comm=comm)
    except SceneError as exc:
        if "out_dir" in locals() and comm.rank == 0:
            _remove_if_empty(out_dir)
        return _error(str(exc))
    except NotImplementedError as exc:
        return _error(str(exc))
    except PETSc.Error as exc:
        if "out_dir" in locals() and comm.rank == 0:
            _remove_if_empty(out_dir)
        lines = [ln.split("] ", 1)[-1].strip() for ln in str(exc).splitlines() if ln.strip()]
        return _error(f"PETSc: {lines[-1] if lines else exc}")
    if comm.rank == 0 and not ns.quiet:
        print(f"[sphpetsc] outputs in {result.out_dir}/ (summary.json, final.npz, fields.pvd, probes.csv)")
    return result.exit_code


def cmd_study(args) -> int:
    p = _Parser(prog="python -m sphpetsc study", add_help=False)
    p.add_argument("name", choices=["accuracy-cost"])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path)
    try:
        ns = p.parse_args(args)
        out = ns.out or Path("runs") / f"study-{ns.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        _check_out_dir(out)
    except SceneError as exc:
        return _error(str(exc))
    from .study import accuracy_cost
    result = accuracy_cost(out, ns.quick, log=lambda *a: print(*a, flush=True))
    print(f"[sphpetsc] study in {out}/ (study.json, study.md, accuracy_cost.png); "
          f"Pareto front: {len(result['front'])} configurations")
    return 0


def _remove_if_empty(path: Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, petsc_args = split_petsc_args(argv)
    if not ours or ours[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if ours else 2
    command = ours[0]
    try:
        if command == "cases":
            return cmd_cases()
        if command == "run":
            return cmd_run(ours[1:], petsc_args)
        if command == "compare":
            return cmd_run(ours[1:], petsc_args, compare=True)
        if command == "study":
            return cmd_study(ours[1:])
        return cmd_run(ours, petsc_args)
    except KeyboardInterrupt:
        print("sphpetsc: interrupted", file=sys.stderr)
        return 130
