"""The figures of ``compare`` (compare.py): SPH points, FEM at the same particles (open squares) and,
where it applies, the analytic solution (lines), in the paper's variables xi = (x - x_spot) / w0,
zeta = alpha * depth and tau.

* surface_profile.png: the surface line y = y0 (top particle layer) at tau closest to 1;
* depth_profiles.png: the columns at xi = 0, 0.78, 1.57 (the paper's) at the same time;
* centre_history.png: the beam-centre temperature (top particle on the beam axis) against tau;
* error_vs_tau.png: the eq. 10 differences and errors of compare's rows against tau;
* sph_minus_fem.png: T_SPH - T_FEM on the x-z mid-plane at the last output time.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sphpetsc import output, reference  # noqa: E402
from sphpetsc.probes import depth_columns  # noqa: E402

_TIE = 1 + 1e-9                      # lattice coordinates exactly half a cell away belong to both sides


def _save(fig, out_dir, name) -> str:
    output.atomic(out_dir / name, lambda p: fig.savefig(p, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    return name


def _index_near_tau_one(snapshots) -> int:
    return min(range(len(snapshots)), key=lambda k: abs(snapshots[k][0] - 1.0))


def surface_profile(out_dir, scene, views, snapshots, fem_values, with_ref, probes) -> str:
    k = _index_near_tau_one(snapshots)
    tau, t, T = snapshots[k]
    cx, _ = scene.path.centre(t)
    idx = probes.surface
    xi = (views.x[idx, 0] - cx) / scene.laser.w0
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(xi, T[idx], "o", ms=3, label="SPH")
    ax.plot(xi, fem_values[k][idx], "s", ms=3, mfc="none", label="FEM (at the particles)")
    if with_ref:
        ax.plot(xi, reference.analytic_field(scene, views.x[idx], views.depth[idx], t), "-", lw=1,
                label="analytic")
    ax.set(xlabel=r"$\xi = (x - x_{spot})/w_0$", ylabel="temperature rise T [K]",
           title=f"{scene.name}: surface (top particle layer, y = y0), tau = {tau:g}")
    ax.legend()
    return _save(fig, out_dir, "surface_profile.png")


def depth_profiles(out_dir, scene, views, dx, snapshots, fem_values, with_ref) -> str:
    k = _index_near_tau_one(snapshots)
    tau, t, T = snapshots[k]
    alpha = scene.laser.alpha
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for xi, col in depth_columns(scene, views.cell, views.depth, dx, t):
        zeta = alpha * views.depth[col]
        line, = ax.plot(zeta, T[col], "o", ms=3, label=f"SPH xi={xi:g}")
        ax.plot(zeta, fem_values[k][col], "s", ms=3, mfc="none", color=line.get_color(), label=f"FEM xi={xi:g}")
        if with_ref:
            ax.plot(zeta, reference.analytic_field(scene, views.x[col], views.depth[col], t), "-", lw=1,
                    color=line.get_color())
    ax.set(xlabel=r"$\zeta = \alpha \cdot$ depth", ylabel="temperature rise T [K]",
           title=f"depth profiles at tau = {tau:g}" + (" (lines: analytic)" if with_ref else ""))
    ax.legend(fontsize=7)
    return _save(fig, out_dir, "depth_profiles.png")


def centre_history(out_dir, rows, with_ref) -> str:
    taus = [r["tau"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(taus, [r["centre_sph"] for r in rows], "o-", ms=3, label="SPH")
    ax.plot(taus, [r["centre_fem"] for r in rows], "s--", ms=3, mfc="none", label="FEM")
    if with_ref:
        ax.plot(taus, [r["centre_analytic"] for r in rows], "-", lw=1, label="analytic")
    ax.set(xlabel=r"$\tau$", ylabel="beam-centre temperature rise [K]", title="beam centre (top particle)")
    ax.legend()
    return _save(fig, out_dir, "centre_history.png")


def error_vs_tau(out_dir, rows, with_ref) -> str:
    taus = [r["tau"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(taus, [r["sph_vs_fem_surface"] for r in rows], "o-", ms=3, label="SPH vs FEM (surface)")
    ax.plot(taus, [r["sph_vs_fem_axis"] for r in rows], "^-", ms=3, label="SPH vs FEM (axis)")
    if with_ref:
        ax.plot(taus, [r["sph_vs_analytic"] for r in rows], "s-", ms=3, label="SPH vs analytic")
        ax.plot(taus, [r["fem_vs_analytic"] for r in rows], "d-", ms=3, label="FEM vs analytic")
    ax.set(xlabel=r"$\tau$", ylabel="eq. 10 difference [%]", title="errors and differences against tau")
    ax.set_yscale("log")
    ax.legend()
    return _save(fig, out_dir, "error_vs_tau.png")


def sph_minus_fem(out_dir, scene, views, dx, snapshots, fem_values) -> str:
    tau, t, T = snapshots[-1]
    mid = np.abs(views.cell[:, 1] - float(scene.path.centre(scene.path.t_start)[1])) <= 0.5 * dx * _TIE
    diff = T[mid] - fem_values[-1][mid]
    lim = max(float(np.abs(diff).max(initial=0.0)), 1e-12)
    w0 = scene.laser.w0
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    sc = ax.scatter(views.x[mid, 0] / w0, views.x[mid, 2] / w0, c=diff, cmap="RdBu_r", vmin=-lim, vmax=lim, s=8)
    fig.colorbar(sc, ax=ax, label="T_SPH - T_FEM [K]")
    ax.set(xlabel="x / w0", ylabel="z / w0", title=f"SPH minus FEM on the x-z mid-plane, tau = {tau:g}")
    ax.set_aspect("equal")
    return _save(fig, out_dir, "sph_minus_fem.png")


def make_figures(out_dir, scene, views, dx, snapshots, fem_values, rows, with_ref, probes) -> list:
    """Write the five figures; return their file names."""
    return [surface_profile(out_dir, scene, views, snapshots, fem_values, with_ref, probes),
            depth_profiles(out_dir, scene, views, dx, snapshots, fem_values, with_ref),
            centre_history(out_dir, rows, with_ref),
            error_vs_tau(out_dir, rows, with_ref),
            sph_minus_fem(out_dir, scene, views, dx, snapshots, fem_values)]
