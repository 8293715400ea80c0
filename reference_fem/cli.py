"""``python -m reference_fem CASE [--set key=value ...] [--out DIR] [--order 1|2] [--level N]
[--dt S] [--solver auto|lu|cg|petsc] [--refine-study LEVELS]``: FE reference solve of a scene,
written to DIR/summary.json.

The summary carries the keys sphpetsc's own summary uses where they apply (case, method, dt,
steps, timings_s, energy, error_vs_analytic) plus what only a mesh has (element_order, level,
mesh_size_min/max, dofs, elements).  ``--refine-study 0,1,2`` solves the scene on each level
and records the eq. 10 surface error at tau = 1 per level and the observed order of
convergence (least-squares slope of log error against log nominal element size, which
shrinks by 2**(-1/2) per level, plus the order between successive levels); the other keys then
describe the finest level.  Negative levels need the ``=`` form: ``--refine-study=-2,-1``.

The scene's beams may follow scan paths and there may be several ([[laser]]); "beam_centre_T" is
T at the first beam's spot centre (on its path) at each output time, on the entry surface (on a
powder layer: the top of the first solid under the spot).  On a powder layer "surface_T" gives the
temperature on the surface grid of :mod:`reference_fem.errors` (the top of the solid within 3 w0
of the spot): mean, min and max per output time.  Every bad option, scene key
or unsupported scene (a beam not along -z) is one line on stderr and exit code 2.
The summary is written by :func:`sphpetsc.output.write_json` (a temporary name renamed when
complete, so a reader never sees a half-written summary; non-finite numbers become null).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from sphpetsc.output import write_json
from sphpetsc.reference import analytic_applies
from sphpetsc.scene import SceneError, load_scene

from . import errors, linsolve
from .solver import solve
from .source import beam_along_minus_z, entry_height

PROG = "python -m reference_fem"


class UsageError(Exception):
    """Bad command line: one line on stderr, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _levels(text):
    try:
        levels = [int(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if len(levels) < 2 or len(set(levels)) != len(levels):
        raise argparse.ArgumentTypeError(f"needs at least two distinct levels, got {text!r}")
    return sorted(levels)


def _positive(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def build_parser():
    p = _Parser(prog=PROG, description="Finite-element (scikit-fem) reference solve of a sphpetsc scene.")
    p.add_argument("case", help="built-in case name or path to a scene TOML file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value by its dotted path (repeatable)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/fem-CASE-TIMESTAMP)")
    p.add_argument("--order", type=int, choices=(1, 2), default=2, help="element order (default 2)")
    p.add_argument("--level", type=int, default=0, help="mesh level: element sizes x 2**(-level/2)")
    p.add_argument("--dt", type=_positive, default=None, help="time step in s (default tau 0.02)")
    p.add_argument("--solver", choices=("auto", "lu", "cg", "petsc"), default="auto",
                   help="linear solver for the implicit steps (default auto: PETSc CG if available)")
    p.add_argument("--refine-study", type=_levels, default=None, metavar="LEVELS",
                   help="comma-separated mesh levels, e.g. 0,1,2 (negative: --refine-study=-2,-1)")
    return p


def run_one(scene, *, order, level, dt, solver="auto"):
    """Solve and evaluate; returns the summary dict (without case/method)."""
    times = np.array([scene.time_of_tau(tau) for tau in scene.output_taus])
    xc, yc = scene.path.centre(times)          # the first beam's centre on its path at every output time
    centre = np.vstack([xc, yc, entry_height(scene, xc, yc)])
    use_analytic = analytic_applies(scene)
    on_bed = scene.geometry.shape == "powder_layer"
    pts = [centre] + ([errors.all_surface_points(scene, times)] if use_analytic or on_bed else [])
    result = solve(scene, order=order, level=level, dt=dt, probe_points=np.hstack(pts),
                   linear_solver=solver)
    summary = dict(result.summary)
    nt = len(times)
    summary["beam_centre_T"] = {repr(float(tau)): float(result.probe_values[i, i])
                                for i, tau in enumerate(result.taus)}
    if on_bed:
        result.probe_values = result.probe_values[:, nt:]
        summary["surface_T"] = errors.surface_summary(scene, result)
    if use_analytic:
        t0 = time.perf_counter()
        result.probe_values = result.probe_values[:, nt:]
        summary["error_vs_analytic"] = errors.error_vs_analytic(scene, result)
        summary["timings_s"]["analytic"] = time.perf_counter() - t0
    return summary


def _tau1_error(summary):
    by_tau = summary["error_vs_analytic"]["by_tau"]
    tau = min(by_tau, key=lambda k: abs(float(k) - 1.0))
    return float(tau), by_tau[tau]


def refine_study(scene, levels, *, order, dt, solver="auto"):
    """Solve on each level; (finest summary, refinement list, observed order)."""
    if not analytic_applies(scene):
        raise UsageError("--refine-study needs the analytic reference: a cuboid scene with a "
                         "constant beam radius along -z, one material and walls at temperature 0")
    rows, summaries = [], []
    for level in levels:
        s = run_one(scene, order=order, level=level, dt=dt, solver=solver)
        tau, err = _tau1_error(s)
        rows.append({"level": level, "h_nominal_factor": 2.0 ** (-level / 2.0), "dofs": s["dofs"],
                     "elements": s["elements"], "mesh_size_min": s["mesh_size_min"], "tau": tau,
                     "error_percent": err, "max_error_percent": s["error_vs_analytic"]["max"],
                     "tau_of_max": s["error_vs_analytic"]["tau_of_max"], "timings_s": s["timings_s"]})
        summaries.append(s)
    h = np.log([r["h_nominal_factor"] for r in rows])
    e = np.log([max(r["error_percent"], 1e-300) for r in rows])
    for a, b in zip(rows[:-1], rows[1:]):
        b["order_vs_previous"] = math.log(a["error_percent"] / b["error_percent"]) / \
            math.log(a["h_nominal_factor"] / b["h_nominal_factor"])
    observed = float(np.polyfit(h, e, 1)[0])
    return summaries[-1], rows, observed


def _validate(args, scene):
    """Reject what the parser cannot see: a step longer than the run, levels out of range, a
    beam the FE source does not support, a PETSc solver without petsc4py."""
    if args.dt is not None and args.dt > scene.end_time:
        raise UsageError(f"--dt {args.dt:g} s is longer than the run ({scene.end_time:g} s)")
    levels = args.refine_study or [args.level]
    if min(levels) < -6 or max(levels) > 6:
        raise UsageError(f"mesh levels must lie in [-6, 6], got {args.refine_study or args.level}")
    if not beam_along_minus_z(scene):
        raise UsageError("laser.direction: reference_fem supports beams along -z only")
    if args.solver == "petsc" and not linsolve.have_petsc():
        raise UsageError("--solver petsc needs petsc4py, which is not installed (or its MPI is broken)")


def _document(scene, summary, rows, observed, wall_s):
    """summary.json: case and method first, then the solve's summary, the study, the scene."""
    doc = {"case": scene.name, "method": "fem", "source": scene.source}
    doc.update(summary)
    if rows is not None:
        doc["refinement"] = rows
        doc["observed_order"] = observed
    doc["wall_s"] = wall_s
    doc["scene"] = scene.to_dict()
    return doc


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        scene = load_scene(args.case, args.overrides)
        _validate(args, scene)
        out = args.out or Path("runs") / f"fem-{scene.name}-{datetime.now():%Y%m%d-%H%M%S}"
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        if args.refine_study:
            summary, rows, observed = refine_study(scene, args.refine_study, order=args.order,
                                                   dt=args.dt, solver=args.solver)
        else:
            summary = run_one(scene, order=args.order, level=args.level, dt=args.dt, solver=args.solver)
            rows = observed = None
    except (UsageError, SceneError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    write_json(out / "summary.json", _document(scene, summary, rows, observed, time.perf_counter() - t0))
    print(f"{PROG}: wrote {out / 'summary.json'}")
    return 0
