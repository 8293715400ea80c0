"""Command line of the cross-check layer (``python -m crosscheck``):

    python -m crosscheck compare CASE [--set key=value ...] [--out DIR] [--order 1|2] [--level N]
                                      [--quiet] [PETSc options, e.g. -ts_type cn]
    python -m crosscheck study accuracy-cost [CASE] [--quick] [--out DIR] [--list]

``compare`` may run under mpiexec (the SPH run on every rank, the FEM solve on rank 0).  ``study``
runs its SPH configurations as their own command lines (their ranks and PETSc options are part of
the configuration), so it takes no PETSc options and runs without mpiexec.  Bad input gives one
line on stderr and exit code 2; a compare whose SPH run a guard stopped exits with 3.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

from reference_fem.source import beam_along_minus_z
from sphpetsc.cli import ArgumentParser, check_out_dir, make_out_dir, remove_if_empty, ts_type_of
from sphpetsc.cli_args import command_line, usage_exit
from sphpetsc.errors import SceneError
from sphpetsc.reference import analytic_applies
from sphpetsc.scene import load_scene

from . import compare, study
from .configurations import fem_configurations, sph_configurations
from .subruns import as_typed, run_command

USAGE = __doc__.split("\n\n")[1]
STUDIES = ("accuracy-cost",)
FEM_LEVELS = range(-6, 7)


def error(msg: str) -> int:
    if MPI.COMM_WORLD.rank == 0:
        print(f"crosscheck: error: {msg}", file=sys.stderr)
    return 2


def compare_parser():
    p = ArgumentParser(prog="python -m crosscheck compare", add_help=False)
    p.add_argument("case")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path)
    p.add_argument("--order", type=int, choices=(1, 2), default=2)
    p.add_argument("--level", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    return p


def study_parser():
    p = ArgumentParser(prog="python -m crosscheck study", add_help=False)
    p.add_argument("study")
    p.add_argument("case", nargs="?", default="static-cuboid")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path)
    p.add_argument("--list", action="store_true", help="print the configurations' command lines and stop")
    return p


def comparable_scene(case, overrides, level):
    """The scene, refused (SceneError) if the FEM reference cannot solve it."""
    scene = load_scene(case, overrides)
    if not scene.has_laser:
        raise SceneError(f"{case}: compare needs a scene with a laser ([laser] enabled = true)")
    if not beam_along_minus_z(scene):
        raise SceneError("laser.direction: the FEM reference supports a beam along -z only")
    if level not in FEM_LEVELS:
        raise SceneError(f"--level {level}: mesh levels lie in [{FEM_LEVELS[0]}, {FEM_LEVELS[-1]}]")
    return scene


def cmd_compare(args) -> int:
    comm = MPI.COMM_WORLD
    out_dir = None
    try:
        ns = compare_parser().parse_args(args)
        scene = comparable_scene(ns.case, ns.set, ns.level)
        ts_type = ts_type_of(scene)
        out_dir = ns.out or Path("runs") / f"compare-{scene.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        check_out_dir(out_dir)
        make_out_dir(out_dir / "sph", comm)
        log = None if ns.quiet else (lambda *a, **k: print(*a, **k, flush=True))
        return compare.compare(scene, ts_type=ts_type, out_dir=out_dir, fem_order=ns.order,
                               fem_level=ns.level, comm=comm, log=log)
    except SceneError as exc:
        if out_dir is not None and comm.rank == 0:
            remove_if_empty(out_dir / "sph")
            remove_if_empty(out_dir)
        return error(str(exc))
    except PETSc.Error as exc:
        lines = [ln.split("] ", 1)[-1].strip() for ln in str(exc).splitlines() if ln.strip()]
        return error(f"PETSc: {lines[-1] if lines else exc}")


def list_configurations(case, quick) -> int:
    scene = study.study_scene(case, quick)
    sph_configs, points_config = sph_configurations(scene, quick)
    common = study.common_overrides(scene)
    for cfg in sph_configs:
        mark = "  (judges the FEM)" if cfg == points_config else ""
        cmd = run_command("sphpetsc", case, "OUT", cfg.overrides(common), cfg.petsc, cfg.ranks)
        print(f"{cfg.label}{mark}:\n  {as_typed(cmd)}")
    for cfg in fem_configurations(quick, analytic_applies(scene)):
        print(f"{cfg.label}: in-process reference_fem.solve(order={cfg.order}, level={cfg.level})")
    return 0


def cmd_study(args, petsc_args) -> int:
    try:
        ns = study_parser().parse_args(args)
        if ns.study not in STUDIES:
            raise SceneError(f"unknown study {ns.study!r}; studies: {', '.join(STUDIES)}")
        if petsc_args:
            for name in petsc_args:              # refused, so not "left unused" at PETSc's exit either
                if name.startswith("-"):
                    PETSc.Options().delValue(name[1:])
            raise SceneError(f"study takes no PETSc options ({' '.join(petsc_args)}): its configurations "
                             "carry their own")
        if MPI.COMM_WORLD.size > 1:
            raise SceneError("run the study without mpiexec: its configurations choose their own rank counts")
        if ns.list:
            return list_configurations(ns.case, ns.quick)
        study.study_scene(ns.case, ns.quick)             # a bad case fails here, before any folder
        out_dir = ns.out or Path("runs") / f"study-{ns.study}-{Path(ns.case).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
        check_out_dir(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    except SceneError as exc:
        return error(str(exc))
    except OSError as exc:
        return error(f"--out {str(ns.out)!r}: {exc.strerror}")
    study.accuracy_cost(ns.case, out_dir, ns.quick, log=lambda *a, **k: print(*a, **k, flush=True))
    return 0


def main(argv=None, petsc_args=None) -> int:
    """The cross-check commands; ``argv`` and ``petsc_args`` as in sphpetsc.cli.main."""
    ours, petsc_args = command_line(argv, petsc_args)
    if (code := usage_exit(ours, USAGE)) is not None:
        return code
    try:
        if ours[0] == "compare":
            return cmd_compare(ours[1:])
        if ours[0] == "study":
            return cmd_study(ours[1:], petsc_args)
        return error(f"unknown command {ours[0]!r}; commands: compare, study")
    except KeyboardInterrupt:
        print("crosscheck: interrupted", file=sys.stderr)
        return 130
