"""Figures of a run (``--plots``), in the paper's dimensionless variables (figures 5, 8, 10-17):
xi = x / w0 along the surface, zeta = alpha * depth, tau = 4 D t / w0^2, T in K.

* ``surface_profile.png``: temperature along the surface line y = y0 at the output times;
* ``depth_profiles.png``: temperature against depth at xi = 0, 0.78, 1.57 (from the spot centre)
  at the last output time;
* ``centre_history.png``: the beam-centre surface temperature against tau;
* on a scan path or with several beams, with output.threshold, and for a powder bed:
  plots_process.py's figures.
With the analytic reference as lines wherever it applies (flat top, constant radius).
"""

from __future__ import annotations

import numpy as np

from . import plots_process, reference
from .figures import plt, save_figure
from .probes import Probes, column_at, depth_columns


def _finish(fig, ax, path, *, xlabel, title, legend_size=7):
    ax.set_xlabel(xlabel)
    ax.set_ylabel("temperature rise T [K]")
    ax.set_title(title)
    ax.legend(fontsize=legend_size)
    return save_figure(fig, path)


def _surface_profile(out_dir, scene, views, dx, snapshots, with_ref):
    probes = Probes(scene, views.cell, views.depth, dx)
    idx, w0 = probes.surface, scene.laser.w0
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    picks = snapshots if len(snapshots) <= 5 else [snapshots[i] for i in
                                                    np.linspace(0, len(snapshots) - 1, 5).round().astype(int)]
    for tau, t, T in picks:
        cx, cy = scene.path.centre(t)
        xi = (views.x[idx, 0] - cx) / w0
        line, = ax.plot(xi, T[idx], "o", ms=3, label=f"SPH tau={tau:g}")
        if with_ref:
            xs = np.linspace(xi.min(), xi.max(), 200) * w0 + cx
            pts = np.column_stack([xs, np.full_like(xs, cy), np.zeros_like(xs)])
            ref = reference.analytic_field(scene, pts, np.full(xs.size, float(views.depth[idx].min())), t)
            ax.plot((xs - cx) / w0, ref, "-", color=line.get_color(), lw=1)
    return _finish(fig, ax, out_dir / "surface_profile.png", xlabel=r"$\xi = (x - x_{spot})/w_0$",
                   title=f"{scene.name}: surface (y = y0, top particle layer)"
                   + (" — lines: analytic" if with_ref else ""))


def _depth_profiles(out_dir, scene, views, dx, snapshots, with_ref):
    tau, t, T = snapshots[-1]
    alpha = scene.laser.alpha
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for xi, col in depth_columns(scene, views.cell, views.depth, dx, t):
        zeta = alpha * views.depth[col]
        line, = ax.plot(zeta, T[col], "o", ms=3, label=f"SPH xi={xi:g}")
        if with_ref:
            zs = np.linspace(0, zeta.max(), 200) / alpha
            x0, y0 = views.x[col[0], 0], views.x[col[0], 1]
            pts = np.column_stack([np.full_like(zs, x0), np.full_like(zs, y0), -zs])
            ax.plot(alpha * zs, reference.analytic_field(scene, pts, zs, t), "-", color=line.get_color(), lw=1)
    return _finish(fig, ax, out_dir / "depth_profiles.png", xlabel=r"$\zeta = \alpha \cdot$ depth",
                   title=f"{scene.name}: depth profiles at tau = {tau:g}")


def _centre_history(out_dir, scene, views, dx, history, with_ref):
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    taus = np.array([h["tau"] for h in history])
    ax.plot(taus, [h["T"] for h in history], "o-", ms=3, label="SPH, beam centre (top particle)")
    if with_ref and history:
        tt = np.linspace(taus.min() * 0.2, taus.max(), 60)
        ref = []
        for tau_i in tt:
            t_i = scene.time_of_tau(tau_i)
            cx, cy = scene.path.centre(t_i)
            col = column_at(views.cell, views.depth, float(cx), float(cy), dx)
            ref.append(float(reference.analytic_field(scene, views.x[col[:1]], views.depth[col[:1]], t_i)[0])
                       if col.size else np.nan)       # the spot off the body
        ax.plot(tt, ref, "-", lw=1, label="analytic")
    return _finish(fig, ax, out_dir / "centre_history.png", xlabel=r"$\tau = 4 D t / w_0^2$",
                   title=f"{scene.name}: beam-centre temperature", legend_size=8)


def make_plots(out_dir, scene, views, dx, snapshots, history) -> list:
    """views: the whole body's (views.gather_views), snapshots: [(tau, t, T)] with T in particle-id
    order (solid particles): a figure needs the whole field, gathered on rank 0 for it
    (results.write_results); history: the summary's beam_centre_history."""
    with_ref = reference.analytic_applies(scene)
    files = [_surface_profile(out_dir, scene, views, dx, snapshots, with_ref),
             _depth_profiles(out_dir, scene, views, dx, snapshots, with_ref),
             _centre_history(out_dir, scene, views, dx, history, with_ref)]
    if scene.scan_path or len(scene.paths) > 1:
        files.append(plots_process.path_figure(out_dir, scene))
    if scene.output.threshold > 0:
        files += plots_process.hot_region_figures(out_dir, scene, views, dx, snapshots)
    if scene.geometry.shape == "powder_layer":
        files.append(plots_process.bed_figure(out_dir, scene, views, dx, snapshots))
    return files
