"""``python -m crosscheck compare CASE``: SPH, the scikit-fem reference and (where it applies) the
analytic solution on the same scene; writes comparison.json, report.md, PNG figures
(compare_figures.py) and the SPH run itself in DIR/sph/.

The SPH run happens in this process on every rank (``sphpetsc.solver.run``, its field kept at every
output time); the FEM solve on rank 0, its field sampled at the SPH particle positions through one
probe matrix (``reference_fem.solve(probe_points=...)``).  The SPH-versus-FEM difference is eq. 10
with the FEM field in place of the analytic one, over the top particle layer within 3 w0 of the
spot and over the beam axis down to 3 w0; errors against the analytic solution use the same
surface points for both solvers.
"""

from __future__ import annotations

import time
from pathlib import Path

from mpi4py import MPI

import reference_fem
from sphpetsc import output, reference, solver
from sphpetsc.probes import Probes, surface_layer

from . import compare_figures
from .judging import check_times

AXIS_DEPTH_W0 = 3.0          # the heated part of the beam axis, in w0 below the surface


def wait_for_all(comm) -> None:
    """A barrier that sleeps: the ranks that only ran SPH wait for rank 0's FEM solve without
    spinning on a core it needs (a plain MPI barrier polls)."""
    request = comm.Ibarrier()
    while not request.Test():
        time.sleep(0.05)


def compare(scene, *, ts_type, out_dir: Path, fem_order=2, fem_level=0, comm=MPI.COMM_WORLD,
            log=print) -> int:
    """Run both solvers on ``scene`` and write the comparison into ``out_dir`` (which exists, with
    its sph/ sub-folder); returns the exit code (3 if the SPH run was stopped by a guard)."""
    t0 = time.perf_counter()
    sph = solver.run(scene, ts_type=ts_type, out_dir=out_dir / "sph", write_fields=False,
                     keep_snapshots=True, log=log, comm=comm)
    sph_wall = time.perf_counter() - t0
    # the FEM is sampled at every SPH particle on rank 0: the comparison asks for the whole body there
    views, snapshots = sph.merged_views(), sph.merged_snapshots()
    try:
        if comm.rank == 0 and sph.exit_code == 0:
            write_comparison(scene, sph, views, snapshots, sph_wall, out_dir, fem_order, fem_level,
                             log or (lambda *a: None))
        elif comm.rank == 0:
            (log or print)("[crosscheck] the SPH run stopped early: no comparison written")
    finally:
        wait_for_all(comm)
    return sph.exit_code


def solve_fem(scene, x, order, level):
    t0 = time.perf_counter()
    fem = reference_fem.solve(scene, order=order, level=level, probe_points=x)
    return fem, time.perf_counter() - t0


def rows_by_tau(scene, views, dx, snapshots, fem, with_ref, probes) -> list:
    """Per output time: SPH-vs-FEM over the surface and the axis, the beam-centre temperatures and,
    where it applies, both solvers' error against the analytic solution."""
    x, depth = views.x, views.depth
    surf = surface_layer(depth, dx)
    rows = []
    for k, (tau, t, T_sph) in enumerate(snapshots):
        T_fem = fem.probe_values[k]
        near = surf & reference.near_spot(x, scene, t)
        axis_all = probes.axis(t)
        axis = axis_all[depth[axis_all] <= AXIS_DEPTH_W0 * scene.laser.w0]
        centre = axis_all[:1]
        row = {"tau": tau, "sph_vs_fem_surface": reference.eq10(T_sph[near], T_fem[near]),
               "sph_vs_fem_axis": reference.eq10(T_sph[axis], T_fem[axis]),
               "centre_sph": float(T_sph[centre][0]), "centre_fem": float(T_fem[centre][0]),
               "surface_points": int(near.sum())}
        row["centre_difference_pct"] = 100 * (row["centre_sph"] - row["centre_fem"]) / row["centre_fem"]
        if with_ref:
            ref = reference.analytic_field(scene, x[near], depth[near], t)
            row["sph_vs_analytic"] = reference.eq10(T_sph[near], ref)
            row["fem_vs_analytic"] = reference.eq10(T_fem[near], ref)
            row["centre_analytic"] = float(reference.analytic_field(scene, x[centre], depth[centre], t)[0])
        rows.append(row)
    return rows


def methods_block(scene, sph, sph_wall, fem, fem_wall, fem_order, fem_level, rows, with_ref) -> dict:
    """Size and cost of each solver; cost = the phases a user waits for (SPH set-up + stepping, FEM
    set-up + assembly + solve), error evaluation excluded, as in the accuracy-cost study."""
    st, fs = sph.summary["timings_s"], fem.summary
    ft = fs["timings_s"]
    return {
        "sph": {"size": sph.summary["particles"], "unit": "particles", "setup_s": st["setup"],
                "solve_s": st["solve"], "cost_s": st["setup"] + st["solve"], "wall_s": sph_wall,
                "ranks": sph.summary["ranks"], "ts_type": sph.summary["ts_type"], "dt": sph.summary["dt"],
                "method": scene.sph.method, "h_ratio": scene.sph.h_ratio,
                "treatment": scene.sph.surface_treatment, "laplacian": scene.sph.laplacian,
                "max_error_vs_analytic": (sph.summary.get("error_vs_analytic") or {}).get("max")},
        "fem": {"size": fs["dofs"], "unit": "dofs", "element_order": fem_order, "level": fem_level,
                "elements": fs["elements"], "setup_s": ft["setup"], "assemble_s": ft["assemble"],
                "solve_s": ft["solve"], "cost_s": ft["setup"] + ft["assemble"] + ft["solve"],
                "wall_s": fem_wall, "dt": fs["dt"], "energy": fs["energy"], "probes": fs.get("probes"),
                "max_error_vs_analytic": max(r["fem_vs_analytic"] for r in rows) if with_ref else None},
    }


def write_comparison(scene, sph, views, snapshots, sph_wall, out_dir: Path, fem_order, fem_level, log) -> None:
    """Rank 0: the FEM solve at the particles, the rows, the figures, comparison.json and report.md
    (``views``, ``snapshots``: the SPH run's, the whole body in id order)."""
    dx = sph.summary["dx"]
    fem, fem_wall = solve_fem(scene, views.x, fem_order, fem_level)
    check_times(fem.times, [t for _, t, _ in snapshots], "the FEM solve")
    with_ref = reference.analytic_applies(scene)
    probes = Probes(scene, views.cell, views.depth, dx)
    rows = rows_by_tau(scene, views, dx, snapshots, fem, with_ref, probes)
    result = {"case": scene.name, "scene": scene.to_dict(), "analytic_valid": with_ref,
              "methods": methods_block(scene, sph, sph_wall, fem, fem_wall, fem_order, fem_level, rows, with_ref),
              "by_tau": rows}
    result["figures"] = compare_figures.make_figures(out_dir, scene, views, dx, snapshots, fem.probe_values,
                                                     rows, with_ref, probes)
    output.write_json(out_dir / "comparison.json", result)
    output.atomic(out_dir / "report.md", lambda p: p.write_text(markdown(result)))
    log(f"[crosscheck] report in {out_dir}/report.md")


def _f(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def _methods_table(m) -> list:
    lines = ["| method | size | set-up [s] | assembly [s] | solve [s] | cost [s] | wall [s] | "
             "max eq. 10 error vs analytic [%] |", "|---|---|---|---|---|---|---|---|"]
    for name in ("sph", "fem"):
        d = m[name]
        lines.append(f"| {name} | {d['size']} {d['unit']} | {d['setup_s']:.2f} | {_f(d.get('assemble_s'))} | "
                     f"{d['solve_s']:.2f} | {d['cost_s']:.2f} | {d['wall_s']:.2f} | {_f(d['max_error_vs_analytic'])} |")
    s, f = m["sph"], m["fem"]
    return lines + ["", f"SPH: sph.method {s['method']}, h_ratio {s['h_ratio']}, surface treatment {s['treatment']}, "
                    f"laplacian {s['laplacian']}, ts {s['ts_type']} (dt {s['dt']:.3g} s), {s['ranks']} rank(s). "
                    f"FEM: P{f['element_order']}, mesh level {f['level']}, {f['elements']} elements "
                    f"(dt {f['dt']:.3g} s). "
                    "Cost = set-up + solve (FEM: + assembly), error evaluation excluded; wall = the whole "
                    "call (SPH: with its observers and files; FEM: with its probe matrix).", ""]


def markdown(r) -> str:
    lines = [f"# {r['case']}: SPH vs FEM" + (" vs analytic" if r["analytic_valid"] else ""), ""]
    lines += _methods_table(r["methods"])
    head = "| tau | SPH vs FEM surface [%] | SPH vs FEM axis [%] | centre SPH [K] | centre FEM [K] | centre diff [%] |"
    sep = "|---|---|---|---|---|---|"
    if r["analytic_valid"]:
        head += " SPH vs anl [%] | FEM vs anl [%] |"
        sep += "---|---|"
    lines += [head, sep]
    for row in r["by_tau"]:
        line = (f"| {row['tau']:g} | {row['sph_vs_fem_surface']:.2f} | {row['sph_vs_fem_axis']:.2f} | "
                f"{row['centre_sph']:.2f} | {row['centre_fem']:.2f} | {row['centre_difference_pct']:+.2f} |")
        if r["analytic_valid"]:
            line += f" {row['sph_vs_analytic']:.2f} | {row['fem_vs_analytic']:.2f} |"
        lines.append(line)
    lines += ["", "The SPH-vs-FEM columns are eq. 10 with the FEM field as the reference, over the top particle "
              "layer within 3 w0 of the spot and over the particles on the beam axis down to 3 w0; the centre is "
              "the top particle on the beam axis; errors against the analytic solution are over the same surface "
              "particles (FEM evaluated at the particle positions).", ""]
    lines += [f"![{f}]({f})" for f in r.get("figures", [])]
    return "\n".join(lines) + "\n"
