"""Command line: ``python -m sphpetsc [run] CASE``, ``cases``; PETSc options pass through.

Arguments that start with a single '-' and are not ours go to PETSc's options database
(``-ts_type beuler -ts_monitor``), together with the value that follows them (__main__.py hands
them to petsc4py.init).  Bad input gives one line on stderr and exit code 2; a run stopped by a
guard exits with 3.  The cross-checks against the FEM reference (compare, study) are a layer above
this package: ``python -m crosscheck``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

from . import merge, solver
from .checkpoint import Restart
from .cli_args import CROSS_CHECK_COMMANDS, command_line, usage_exit
from .errors import SceneError
from .scanpath_files import FORMATS as PATH_FORMATS
from .scanpath_files import write_scan_path
from .scene import builtin_cases, load_scene
from .stepping import known_ts_types

USAGE = """usage: python -m sphpetsc [run] CASE [--set key=value ...] [--out DIR] [--allow-unstable]
                          [--force] [--no-fields] [--plots] [--quiet] [--checkpoint-every TAU]
                          [PETSc options, e.g. -ts_type beuler]
       python -m sphpetsc run [CASE] --restart DIR [options]   (continue a run from its checkpoint)
       python -m sphpetsc cases
       python -m sphpetsc merge DIR      (a run's final-state pieces, DIR/final/, into one DIR/final.npz)
       python -m sphpetsc scan-path CASE [--set key=value ...] --format FORMAT [--beam N] [--out FILE]
                          (write a beam's path as a scan-path file: additivefoam, 3dthesis, adamantine,
                          event_series; to stdout without --out)
       python -m sphpetsc compare|study ...     (= python -m crosscheck compare|study: SPH against the FEM
                                                reference and the analytic solution)"""


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose errors are SceneErrors: one line on stderr, exit 2."""

    def error(self, message):
        raise SceneError(message)


def run_parser(prog="python -m sphpetsc run"):
    p = ArgumentParser(prog=prog, add_help=False)
    p.add_argument("case", nargs="?")          # optional with --restart: the checkpoint's
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path)
    p.add_argument("--allow-unstable", action="store_true")
    p.add_argument("--force", action="store_true", help="run even if the estimated run time exceeds a day")
    p.add_argument("--no-fields", action="store_true", help="skip the VTU field files")
    p.add_argument("--plots", action="store_true", help="write PNG figures (matplotlib)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--checkpoint-every", type=float, metavar="TAU",
                   help="write a checkpoint at the first step at or after every multiple of TAU (scene tau units)")
    p.add_argument("--restart", type=Path, metavar="DIR", help="continue the run in DIR from its checkpoint")
    return p


def resolve_run(ns, comm) -> tuple:
    """(case, sets, restart, run options) of a run's command line: with --restart, what the command
    line does not give comes from the checkpoint (its case, --set values, options and PETSc options)."""
    every = ns.checkpoint_every
    if every is not None and not (math.isfinite(every) and every > 0):
        raise SceneError(f"--checkpoint-every {every:g}: give a positive interval in tau (the unit of run.end_tau)")
    options = {"no_fields": ns.no_fields, "plots": ns.plots, "allow_unstable": ns.allow_unstable,
               "force": ns.force}
    case, sets, restart = ns.case, list(ns.set), None
    if ns.restart is not None:
        if ns.out is not None and ns.out.resolve() != ns.restart.resolve():
            raise SceneError(f"--out {str(ns.out)!r}: a restart writes into its --restart folder")
        restart = Restart.open(ns.restart, comm)
        if case is None:
            case, sets = restart.case, restart.sets + sets
        for key, value in restart.run_options.items():
            if key in options:
                options[key] = options[key] or bool(value)
        if every is None:
            every = restart.run_options.get("checkpoint_every")
        restart.apply_petsc_options()
    elif case is None:
        raise SceneError("the following arguments are required: case")
    if case not in builtin_cases() and Path(case).exists():
        case = str(Path(case).resolve())       # a restart from elsewhere finds it
    options["checkpoint_every"] = every
    return case, sets, restart, options


def check_out_dir(path: Path) -> None:
    probe = path if path.exists() else path.parent
    while not probe.exists():
        probe = probe.parent
    if path.exists() and not path.is_dir():
        raise SceneError(f"--out {str(path)!r}: exists and is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise SceneError(f"--out {str(path)!r}: not writable")


def make_out_dir(path: Path, comm) -> None:
    """Create the output folder on rank 0 (only once the input is validated: a bad scene leaves
    nothing behind); a failure is a SceneError on every rank."""
    made = None
    if comm.rank == 0:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            made = f"--out {str(path)!r}: cannot create the folder ({exc.strerror})"
    made = comm.bcast(made, root=0)
    if made:
        raise SceneError(made)


def ts_type_of(scene) -> str:
    opts = PETSc.Options()
    ts_type = opts.getString("ts_type", scene.run.ts_type)
    if ts_type not in known_ts_types():
        key = "-ts_type" if opts.hasName("ts_type") else "run.ts_type"
        raise SceneError(f"{key}: unknown TS type {ts_type!r}; try euler, rk, beuler, cn, bdf, arkimex")
    return ts_type


def error(msg: str) -> int:
    if MPI.COMM_WORLD.rank == 0:
        print(f"sphpetsc: error: {msg}", file=sys.stderr)
    return 2


def remove_if_empty(path) -> None:
    try:
        Path(path).rmdir()
    except (OSError, TypeError):
        pass


def cmd_cases() -> int:
    for name, path in builtin_cases().items():
        desc = tomllib.loads(path.read_text()).get("description", "")
        print(f"{name:24s} {desc}")
    return 0


def cmd_scan_path(args) -> int:
    """Write a scene's beam path in a peer's scan-path format, so other tools run the same path."""
    p = ArgumentParser(prog="python -m sphpetsc scan-path", add_help=False)
    p.add_argument("case")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--format", required=True, dest="fmt")
    p.add_argument("--beam", type=int, default=1)
    p.add_argument("--out", type=Path)
    try:
        ns = p.parse_args(args)
        if ns.fmt not in PATH_FORMATS:
            raise SceneError(f"--format: unknown format {ns.fmt!r}; one of {', '.join(PATH_FORMATS)}")
        scene = load_scene(ns.case, ns.set)
        if not 1 <= ns.beam <= len(scene.paths):
            raise SceneError(f"--beam {ns.beam}: the scene has {len(scene.paths)} beam(s)")
        las, path = scene.lasers[ns.beam - 1], scene.paths[ns.beam - 1]
        if ns.out is not None:
            write_scan_path(path, ns.out, ns.fmt, las.power)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                target = Path(tmp) / "path.txt"
                write_scan_path(path, target, ns.fmt, las.power)
                sys.stdout.write(target.read_text())
    except SceneError as exc:
        return error(str(exc))
    return 0


def cmd_merge(args) -> int:
    """The pieces of a run's final (or last good) state into DIR/final.npz (merge.py), on rank 0."""
    p = ArgumentParser(prog="python -m sphpetsc merge", add_help=False)
    p.add_argument("dir", type=Path)
    comm, line = MPI.COMM_WORLD, None
    try:
        ns = p.parse_args(args)
        if comm.rank == 0:
            try:
                target, arrays = merge.write_merged(ns.dir)
                n_wall = int(arrays["wall"].sum())
                line = (f"[sphpetsc] {target}: {arrays['id'].size - n_wall} particles + {n_wall} wall "
                        "in id order (keys " + ", ".join(arrays) + ")")
            except SceneError as exc:
                line = exc
        line = comm.bcast(line, root=0)
        if isinstance(line, SceneError):
            raise line
    except SceneError as exc:
        return error(str(exc))
    if comm.rank == 0:
        print(line)
    return 0


def cmd_run(args) -> int:
    comm = MPI.COMM_WORLD
    out_dir = None
    try:
        ns = run_parser().parse_args(args)
        case, sets, restart, opts = resolve_run(ns, comm)
        scene = load_scene(case, sets)
        if restart is not None:
            restart.check(scene, comm)
        ts_type = ts_type_of(scene)
        out_dir = ns.restart or ns.out or Path("runs") / f"{scene.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        check_out_dir(out_dir)
        make_out_dir(out_dir, comm)
        log = None if ns.quiet else (lambda *a, **k: print(*a, **k, flush=True))
        result = solver.run(scene, ts_type=ts_type, out_dir=out_dir, allow_unstable=opts["allow_unstable"],
                            write_fields=not opts["no_fields"], plots=opts["plots"], force=opts["force"], log=log,
                            comm=comm, checkpoint_every=opts["checkpoint_every"], restart=restart,
                            command={"case": case, "sets": sets, "run_options": opts})
    except SceneError as exc:
        if out_dir is not None and comm.rank == 0:
            remove_if_empty(out_dir)
        return error(str(exc))
    except PETSc.Error as exc:
        if out_dir is not None and comm.rank == 0:
            remove_if_empty(out_dir)
        lines = [ln.split("] ", 1)[-1].strip() for ln in str(exc).splitlines() if ln.strip()]
        return error(f"PETSc: {lines[-1] if lines else exc}")
    if comm.rank == 0 and not ns.quiet:
        print(f"[sphpetsc] outputs in {result.out_dir}/ (summary.json, final/ (pieces: python -m sphpetsc merge DIR), fields.pvd, probes.csv)")
    return result.exit_code


def main(argv=None, petsc_args=None) -> int:
    """``argv``: our arguments (with ``petsc_args`` already given to PETSc), or a whole command
    line when called without them."""
    ours, petsc_args = command_line(argv, petsc_args)
    if (code := usage_exit(ours, USAGE)) is not None:
        return code
    command = ours[0]
    try:
        if command == "cases":
            return cmd_cases()
        if command == "scan-path":
            return cmd_scan_path(ours[1:])
        if command == "merge":
            return cmd_merge(ours[1:])
        if command in CROSS_CHECK_COMMANDS:        # reached only when main() is called in-process
            return error(f"'{command}' is part of the cross-check layer: python -m crosscheck {command} ...")
        return cmd_run(ours[1:] if command == "run" else ours)
    except KeyboardInterrupt:
        print("sphpetsc: interrupted", file=sys.stderr)
        return 130
