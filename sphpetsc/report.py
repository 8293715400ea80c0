"""``python -m sphpetsc compare CASE``: SPH, the scikit-fem reference and (where valid) the analytic
solution on the same scene; writes comparison.json, report.md and PNG figures.

The FEM field is evaluated at the SPH particle positions with one probe matrix built once
(reference_fem.solve(probe_points=...)); the SPH-versus-FEM difference uses the eq. 10 form with
the FEM field in place of the analytic one, over the surface particles within 3 w0 of the spot
and over the particles on the beam axis.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import diagnostics, output


def _eq10(T, ref):
    return diagnostics.eq10_error(np.asarray(T), np.asarray(ref))


def compare(scene, *, ts_type, out_dir: Path, fem_order=2, fem_level=0, comm=None, log=print):
    from mpi4py import MPI

    from . import solver
    comm = comm or MPI.COMM_WORLD
    if comm.rank == 0:
        (out_dir / "sph").mkdir(parents=True, exist_ok=True)
    comm.barrier()
    t0 = time.perf_counter()
    sph = solver.run(scene, ts_type=ts_type, out_dir=out_dir / "sph", write_fields=False,
                     keep_snapshots=True, log=log, comm=comm)
    t_sph = time.perf_counter() - t0
    if comm.rank != 0:
        comm.barrier()
        return sph.exit_code
    f = np.load(out_dir / "sph" / "final.npz")
    solid = ~f["wall"]
    x, depth = f["x"][solid], f["depth"][solid]
    dx = sph.summary["dx"]

    from reference_fem import solve as fem_solve
    t0 = time.perf_counter()
    fem = fem_solve(scene, order=fem_order, level=fem_level, probe_points=x)
    t_fem = time.perf_counter() - t0
    comm.barrier()

    las = scene.laser
    with_ref = diagnostics.analytic_applies(scene)
    surf = diagnostics.surface_mask(depth, dx)
    from .geometry import build_particles
    cell = build_particles(scene).cell[:x.shape[0]]
    probes = diagnostics.Probes(scene, cell, depth, dx)
    rows = []
    for k, (tau, t, T_sph) in enumerate(sph.snapshots):
        T_fem = fem.probe_values[k]
        near = surf & diagnostics.near_spot(x, scene, t)
        axis_all = probes.axis(t)
        axis = axis_all[depth[axis_all] <= 3 * las.w0]          # the heated part of the axis
        row = {"tau": tau, "sph_vs_fem_surface": _eq10(T_sph[near], T_fem[near]),
               "sph_vs_fem_axis": _eq10(T_sph[axis], T_fem[axis]),
               "centre_sph": float(T_sph[axis_all[0]]), "centre_fem": float(T_fem[axis_all[0]])}
        row["centre_difference_pct"] = 100 * (row["centre_sph"] - row["centre_fem"]) / row["centre_fem"]
        if with_ref:
            ref = diagnostics.analytic_field(scene, x[near], depth[near], t)
            row["sph_vs_analytic"] = _eq10(T_sph[near], ref)
            row["fem_vs_analytic"] = _eq10(T_fem[near], ref)
            row["centre_analytic"] = float(diagnostics.analytic_field(scene, x[axis_all[:1]], depth[axis_all[:1]], t)[0])
        rows.append(row)

    fs = fem.summary
    methods = {
        "sph": {"size": sph.summary["particles"], "unit": "particles", "setup_s": sph.summary["timings_s"]["setup"],
                "solve_s": sph.summary["timings_s"]["solve"], "total_s": t_sph, "ranks": sph.summary["ranks"],
                "ts_type": sph.summary["ts_type"], "treatment": scene.sph.surface_treatment,
                "laplacian": scene.sph.laplacian, "h_ratio": scene.sph.h_ratio,
                "max_error_vs_analytic": (sph.summary.get("error_vs_analytic") or {}).get("max")},
        "fem": {"size": fs.get("dofs"), "unit": "dofs", "element_order": fem_order, "level": fem_level,
                "elements": fs.get("elements"), "setup_s": fs.get("timings_s", {}).get("setup"),
                "solve_s": fs.get("timings_s", {}).get("solve"), "total_s": t_fem,
                "energy": fs.get("energy"),
                "max_error_vs_analytic": (max(r["fem_vs_analytic"] for r in rows) if with_ref else None)},
    }
    result = {"case": scene.name, "scene": scene.to_dict(), "methods": methods, "by_tau": rows,
              "analytic_valid": with_ref}
    figures = _figures(out_dir, scene, x, depth, dx, sph.snapshots, fem, rows, with_ref, probes)
    result["figures"] = figures
    output.write_json(out_dir / "comparison.json", result)
    output.atomic(out_dir / "report.md", lambda p: p.write_text(_markdown(result)))
    log(f"[compare] report in {out_dir}/report.md")
    return sph.exit_code


def _markdown(r):
    m = r["methods"]
    lines = [f"# {r['case']}: SPH vs FEM" + (" vs analytic" if r["analytic_valid"] else ""), "",
             "| method | size | set-up [s] | solve [s] | total [s] | max eq.10 error vs analytic [%] |",
             "|---|---|---|---|---|---|"]
    for name in ("sph", "fem"):
        d = m[name]
        err = d["max_error_vs_analytic"]
        lines.append(f"| {name} | {d['size']} {d['unit']} | {d['setup_s'] or 0:.2f} | {d['solve_s'] or 0:.2f} | "
                     f"{d['total_s']:.2f} | {'-' if err is None else f'{err:.2f}'} |")
    lines += ["", f"SPH: ts {m['sph']['ts_type']}, h_ratio {m['sph']['h_ratio']}, surface treatment "
              f"{m['sph']['treatment']}, laplacian {m['sph']['laplacian']}, {m['sph']['ranks']} rank(s). "
              f"FEM: P{m['fem']['element_order']}, mesh level {m['fem']['level']}, {m['fem']['elements']} elements.", ""]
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
    lines += ["", "The SPH-vs-FEM columns use the eq. 10 form (mean relative difference, FEM as the reference) "
              "over the top particle layer within 3 w0 of the spot, and over the particles on the beam axis down to "
              "3 w0 deep; errors against the analytic solution are over the same surface particles "
              "(FEM evaluated at the particle positions).", ""]
    lines += [f"![{f}]({f})" for f in r.get("figures", [])]
    return "\n".join(lines) + "\n"


def _figures(out_dir, scene, x, depth, dx, snapshots, fem, rows, with_ref, probes):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    las = scene.laser
    w0, alpha = las.w0, las.alpha
    files = []

    def save(fig, name):
        output.atomic(out_dir / name, lambda p: fig.savefig(p, dpi=110, bbox_inches="tight", format="png"))
        plt.close(fig)
        files.append(name)

    k_end = len(snapshots) - 1
    k_one = min(range(len(snapshots)), key=lambda k: abs(snapshots[k][0] - 1.0))
    tau, t, T = snapshots[k_one]
    Tf = fem.probe_values[k_one]
    cx = las.x0 + scene.velocity * t
    idx = probes.surface
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    xi = (x[idx, 0] - cx) / w0
    ax.plot(xi, T[idx], "o", ms=3, label="SPH")
    ax.plot(xi, Tf[idx], "s", ms=3, mfc="none", label="FEM (at the particles)")
    if with_ref:
        ax.plot(xi, diagnostics.analytic_field(scene, x[idx], depth[idx], t), "-", lw=1, label="analytic")
    ax.set(xlabel=r"$\xi = (x - x_{spot})/w_0$", ylabel="temperature rise T [K]",
           title=f"{scene.name}: surface (top particle layer, y = y0), tau = {tau:g}")
    ax.legend()
    save(fig, "surface_profile.png")

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for xi_c in (0.0, 0.78, 1.57):
        col = (np.isfinite(depth) & (np.abs(x[:, 0] - (cx + xi_c * w0)) <= 0.5 * dx * 1.000001)
               & (np.abs(x[:, 1] - las.y0) <= 0.5 * dx * 1.000001))
        col = np.flatnonzero(col)
        if col.size == 0:
            continue
        col = col[np.argsort(depth[col])]
        ln, = ax.plot(alpha * depth[col], T[col], "o", ms=3, label=f"SPH xi={xi_c:g}")
        ax.plot(alpha * depth[col], Tf[col], "s", ms=3, mfc="none", color=ln.get_color(), label=f"FEM xi={xi_c:g}")
        if with_ref:
            ax.plot(alpha * depth[col], diagnostics.analytic_field(scene, x[col], depth[col], t), "-", lw=1,
                    color=ln.get_color())
    ax.set(xlabel=r"$\zeta = \alpha \cdot$ depth", ylabel="temperature rise T [K]",
           title=f"depth profiles at tau = {tau:g}" + (" (lines: analytic)" if with_ref else ""))
    ax.legend(fontsize=7)
    save(fig, "depth_profiles.png")

    taus = [r["tau"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(taus, [r["centre_sph"] for r in rows], "o-", ms=3, label="SPH")
    ax.plot(taus, [r["centre_fem"] for r in rows], "s--", ms=3, label="FEM")
    if with_ref:
        ax.plot(taus, [r["centre_analytic"] for r in rows], "-", lw=1, label="analytic")
    ax.set(xlabel=r"$\tau$", ylabel="beam-centre temperature rise [K]", title="beam centre (top particle)")
    ax.legend()
    save(fig, "centre_history.png")

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(taus, [r["sph_vs_fem_surface"] for r in rows], "o-", ms=3, label="SPH vs FEM (surface)")
    ax.plot(taus, [r["sph_vs_fem_axis"] for r in rows], "^-", ms=3, label="SPH vs FEM (axis)")
    if with_ref:
        ax.plot(taus, [r["sph_vs_analytic"] for r in rows], "s-", ms=3, label="SPH vs analytic")
        ax.plot(taus, [r["fem_vs_analytic"] for r in rows], "d-", ms=3, label="FEM vs analytic")
    ax.set(xlabel=r"$\tau$", ylabel="eq. 10 difference [%]", title="errors and differences against tau")
    ax.set_yscale("log")
    ax.legend()
    save(fig, "error_vs_tau.png")

    tau, t, T = snapshots[k_end]
    Tf = fem.probe_values[k_end]
    mid = np.abs(x[:, 1] - las.y0) <= 0.5 * dx * 1.000001
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    diff = T[mid] - Tf[mid]
    lim = max(np.abs(diff).max(), 1e-12)
    sc = ax.scatter(x[mid, 0] / w0, x[mid, 2] / w0, c=diff, cmap="RdBu_r", vmin=-lim, vmax=lim, s=8)
    fig.colorbar(sc, ax=ax, label="T_SPH - T_FEM [K]")
    ax.set(xlabel="x / w0", ylabel="z / w0", title=f"SPH minus FEM on the x-z mid-plane, tau = {tau:g}")
    ax.set_aspect("equal")
    save(fig, "sph_minus_fem.png")
    return files
