"""``python -m crosscheck study accuracy-cost [CASE] [--quick] [--out DIR]``: what accuracy costs, for
any scene with a laser.

Each SPH configuration (configurations.py) runs as a user would run it, a subprocess of the
command line with its own ranks and PETSc options; each FEM configuration runs in this process
(reference_fem.solve).  Every configuration is judged the same way (judging.py):

* error: eq. 10 against the reference (the analytic solution where it applies, else a fine FEM
  solve) over the top particle layer within 3 w0 of the spot, at tau = 1 (or the last output) and
  as the maximum over the output times; SPH on its own particles, FEM on the particles of the SPH
  configuration at the scene's own resolution;
* cost: the phases a user waits for, with error evaluation excluded for both: SPH set-up + solve
  from its summary.json (solve is the stepping alone, without the observers), FEM set-up +
  assemble + solve from its summary.  The whole wall time of each configuration (for SPH the
  process, interpreter start-up included) is recorded beside it.

Writes study.json, study.md (the cheapest configuration per target error), accuracy_cost.png
(study_report.py) and runs/ (each SPH sub-run's summary.json and surface_history.npz).
"""

from __future__ import annotations

import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import reference_fem
from reference_fem.source import beam_along_minus_z
from sphpetsc import output
from sphpetsc.errors import SceneError
from sphpetsc.reference import analytic_applies
from sphpetsc.scene import load_scene

from . import study_report
from .configurations import (FemConfig, SphConfig, fem_configurations, reference_level,
                             sph_configurations)
from .judging import AnalyticReference, FemReference, PointSet, check_times, eq10_errors
from .subruns import SubRunFailed, run_sph

QUICK_END_TAU = 1.0
TARGETS = (20, 10, 5, 2, 1, 0.5, 0.25, 0.1)
COST_DEFINITION = ("the phases a user waits for, error evaluation excluded: SPH timings_s.setup + "
                   "timings_s.solve of its summary.json (solve = stepping only, observers excluded); FEM "
                   "timings_s setup + assemble + solve of reference_fem.solve")
POINTS_DEFINITION = ("eq. 10 over the top particle layer within 3 w0 of the spot at each output time "
                     "(surface_history.npz + sphpetsc.reference.near_spot): SPH configurations on their "
                     "own particles, FEM configurations on those of {points}")


@dataclass
class FemOutcome:
    values: np.ndarray             # (n_t, n) at the FEM judging points
    summary: dict
    wall_s: float
    probe_matrix_s: float          # building the probe matrix (part of 'assemble'), measured again


def study_scene(case, quick):
    """The scene as the study runs it: quick mode ends at tau = 1 (a shorter scene keeps its end)."""
    scene = load_scene(case)
    if quick and scene.run.end_tau > QUICK_END_TAU:
        scene = load_scene(case, [f"run.end_tau={QUICK_END_TAU:g}"])
    if not scene.has_laser:
        raise SceneError(f"{case}: the accuracy-cost study needs a scene with a laser ([laser] enabled)")
    if not beam_along_minus_z(scene):
        raise SceneError("laser.direction: the FEM reference supports a beam along -z only")
    return scene


def common_overrides(scene) -> list:
    """What every SPH configuration sets besides its own keys: the study's run length and outputs."""
    return [f"run.end_tau={scene.run.end_tau:g}", f"run.output_every_tau={scene.run.output_every_tau:g}"]


def _slug(index, label) -> str:
    return f"{index:02d}-" + re.sub(r"[^A-Za-z0-9]+", "-", label).strip("-").lower()


def run_sph_configurations(case, scene, configs, runs_dir: Path, log) -> dict:
    """{config: SphSubRun, or the failure message}; keeps each run's summary and surface history."""
    common = common_overrides(scene)
    results = {}
    for i, cfg in enumerate(configs):
        keep = runs_dir / _slug(i, cfg.label)
        with tempfile.TemporaryDirectory() as tmp:
            try:
                res = run_sph(case, Path(tmp) / "run", cfg.overrides(common), cfg.petsc, cfg.ranks)
            except SubRunFailed as exc:
                results[cfg] = str(exc)
                log(f"  {cfg.label}: failed ({exc})")
                continue
            keep.mkdir(parents=True, exist_ok=True)
            for name in ("summary.json", "surface_history.npz"):
                output.atomic(keep / name, lambda p, n=name: shutil.copyfile(Path(tmp) / "run" / n, p))
        res.kept_in = str(keep.relative_to(runs_dir.parent))
        results[cfg] = res
        t = res.summary["timings_s"]
        log(f"  {cfg.label}: {res.summary['particles']} particles, set-up + solve "
            f"{t['setup'] + t['solve']:.2f} s (process {res.wall_s:.1f} s)")
    return results


def run_fem_configuration(scene, cfg: FemConfig, points: PointSet) -> FemOutcome:
    t0 = time.perf_counter()
    fem = reference_fem.solve(scene, order=cfg.order, level=cfg.level, probe_points=points.x)
    wall = time.perf_counter() - t0
    check_times(fem.times, [scene.time_of_tau(t) for t in scene.output_taus], cfg.label)
    t0 = time.perf_counter()
    reference_fem.probe_matrix(fem.basis, points.x)
    return FemOutcome(values=fem.probe_values, summary=fem.summary, wall_s=wall,
                      probe_matrix_s=time.perf_counter() - t0)


def run_fem_configurations(scene, configs, points: PointSet | None, log) -> dict:
    results = {}
    for cfg in configs:
        if points is None:
            results[cfg] = "no judging points: the SPH run at the scene's own resolution failed"
            continue
        try:
            res = run_fem_configuration(scene, cfg, points)
        except Exception as exc:         # noqa: BLE001  one configuration failing must not end the study
            results[cfg] = f"{type(exc).__name__}: {exc}"
            log(f"  {cfg.label}: failed ({results[cfg]})")
            continue
        results[cfg] = res
        t = res.summary["timings_s"]
        log(f"  {cfg.label}: {res.summary['dofs']} dofs, set-up + assemble + solve "
            f"{t['setup'] + t['assemble'] + t['solve']:.2f} s")
    return results


def sph_record(scene, cfg: SphConfig, res, points: PointSet, ref) -> dict:
    s, t = res.summary, res.summary["timings_s"]
    h = res.history
    check_times(h.tau, scene.output_taus, cfg.label)
    rec = {"label": cfg.label, "family": cfg.family, "method": "sph", "resolution": cfg.resolution,
           "size": s["particles"], "size_unit": "particles", "ranks": s["ranks"], "ts_type": s["ts_type"],
           "dt": s["dt"], "command": res.command, "kept_in": res.kept_in,
           "cost_s": t["setup"] + t["solve"], "cost_phases_s": {"setup": t["setup"], "solve": t["solve"]},
           "observe_s": t.get("observe"), "wall_s": res.wall_s}
    rec.update(eq10_errors(scene, points, h.tau, h.t, h.T, ref))
    rec["run_error_vs_analytic_max"] = (s.get("error_vs_analytic") or {}).get("max")
    return rec


def fem_record(scene, cfg: FemConfig, res: FemOutcome, points: PointSet, ref) -> dict:
    s, t = res.summary, res.summary["timings_s"]
    times = [scene.time_of_tau(tau) for tau in scene.output_taus]
    rec = {"label": cfg.label, "family": cfg.family, "method": "fem", "resolution": cfg.resolution,
           "size": s["dofs"], "size_unit": "dofs", "elements": s["elements"], "order": cfg.order,
           "level": cfg.level, "dt": s["dt"], "steps": s["steps"], "linear_solver": s.get("linear_solver"),
           "command": f"in-process reference_fem.solve(scene, order={cfg.order}, level={cfg.level}, "
                      "probe_points=<the judging points>)",
           "cost_s": t["setup"] + t["assemble"] + t["solve"],
           "cost_phases_s": {k: t[k] for k in ("setup", "assemble", "solve")},
           "probe_matrix_s": res.probe_matrix_s, "wall_s": res.wall_s}
    rec.update(eq10_errors(scene, points, scene.output_taus, times, res.values, ref))
    return rec


def pareto(points) -> list:
    """Indices of the non-dominated (cost, error) points, cheapest first."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], np.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def targets(records) -> dict:
    """For each target error: the cheapest configuration whose max error reaches it."""
    out = {}
    for e in TARGETS:
        ok = [r for r in records if r["error_max"] <= e]
        best = min(ok, key=lambda r: r["cost_s"]) if ok else None
        out[f"{e:g}"] = None if best is None else {k: best[k] for k in ("label", "cost_s", "error_max")}
    return out


def _judging_sets(sph_results, points):
    sets = {cfg.label: PointSet(res.history.x, res.history.depth)
            for cfg, res in sph_results.items() if not isinstance(res, str)}
    if points is not None:
        sets["fem judging points"] = points
    return sets


def _records(scene, sph_results, fem_results, points, ref_values) -> list:
    records = []
    for cfg, res in list(sph_results.items()) + list(fem_results.items()):
        if isinstance(res, str):
            records.append({"label": cfg.label, "family": cfg.family, "method": cfg.method,
                            "resolution": cfg.resolution, "failed": res})
        elif cfg.method == "sph":
            ps = PointSet(res.history.x, res.history.depth)
            records.append(sph_record(scene, cfg, res, ps, ref_values[cfg.label]))
        else:
            records.append(fem_record(scene, cfg, res, points, ref_values["fem judging points"]))
    return records


def accuracy_cost(case: str, out_dir: Path, quick: bool, log=print) -> dict:
    t_start = time.perf_counter()
    scene = study_scene(case, quick)
    analytic = analytic_applies(scene)
    sph_configs, points_config = sph_configurations(scene, quick)
    fem_configs = fem_configurations(quick, analytic)
    ref = AnalyticReference() if analytic else FemReference(2, reference_level(fem_configs))
    log(f"[crosscheck] accuracy-cost study of {scene.name} ({'quick' if quick else 'full'}): "
        f"{len(sph_configs)} SPH and {len(fem_configs)} FEM configurations; reference: {ref.describe()['what']}")
    sph_results = run_sph_configurations(case, scene, sph_configs, out_dir / "runs", log)
    own = sph_results[points_config]
    points = None if isinstance(own, str) else PointSet(own.history.x, own.history.depth)
    fem_results = run_fem_configurations(scene, fem_configs, points, log)
    times = [scene.time_of_tau(t) for t in scene.output_taus]
    ref_values = ref.evaluate(scene, _judging_sets(sph_results, points), times)
    records = _records(scene, sph_results, fem_results, points, ref_values)
    good = [r for r in records if "failed" not in r and r["error_max"] is not None]
    front = [good[i]["label"] for i in pareto([(r["cost_s"], r["error_max"]) for r in good])]
    for r in good:
        r["pareto"] = r["label"] in front
    result = {"study": "accuracy-cost", "case": scene.name, "quick": quick, "reference": ref.describe(),
              "points": {"definition": POINTS_DEFINITION.format(points=points_config.label),
                         "fem_judged_on": points_config.label,
                         "fem_points": None if points is None else int(points.x.shape[0])},
              "cost_definition": COST_DEFINITION, "output_taus": list(scene.output_taus),
              "records": records, "front": front, "targets": targets(good),
              "study_wall_s": time.perf_counter() - t_start, "scene": scene.to_dict()}
    result["figure"] = study_report.figure(out_dir / "accuracy_cost.png", result)
    output.write_json(out_dir / "study.json", result)
    output.atomic(out_dir / "study.md", lambda p: p.write_text(study_report.markdown(result)))
    log(f"[crosscheck] study in {out_dir}/ (study.md, study.json, accuracy_cost.png, runs/)")
    return result
