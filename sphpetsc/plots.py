"""Figures of a run (``--plots``), in the paper's dimensionless variables (figures 5, 8, 10-17):
xi = x / w0 along the surface, zeta = alpha * depth, tau = 4 D t / w0^2, T in K.

* ``surface_profile.png``: temperature along the surface line y = y0 at the output times;
* ``depth_profiles.png``: temperature against depth at xi = 0, 0.78, 1.57 (from the spot centre)
  at the last output time;
* ``centre_history.png``: the beam-centre surface temperature against tau.
With the analytic reference as lines wherever it applies (flat top, constant radius).
"""

from __future__ import annotations

import numpy as np

from . import diagnostics, output


def _figure():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    output.atomic(path, lambda p: fig.savefig(p, dpi=120, bbox_inches="tight", format="png"))


def _finish(plt, fig, ax, path, *, xlabel, title, legend_size=7):
    ax.set_xlabel(xlabel)
    ax.set_ylabel("temperature rise T [K]")
    ax.set_title(title)
    ax.legend(fontsize=legend_size)
    _save(fig, path)
    plt.close(fig)
    return path.name


def _column(cell, depth, x0, y0, dx):
    col = (np.isfinite(depth) & (np.abs(cell[:, 0] - x0) <= 0.5 * dx * (1 + 1e-9))
           & (np.abs(cell[:, 1] - y0) <= 0.5 * dx * (1 + 1e-9)))
    idx = np.flatnonzero(col)
    return idx[np.argsort(depth[idx])]


def make_plots(out_dir, scene, cell, x, depth, dx, snapshots, history):
    """snapshots: [(tau, t, T)] with T in particle-id order (solid particles)."""
    plt = _figure()
    las = scene.laser
    w0, alpha = las.w0, las.alpha
    with_ref = diagnostics.analytic_applies(scene)
    probes = diagnostics.Probes(scene, cell, depth, dx)
    files = []

    # surface profile
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    idx = probes.surface
    picks = snapshots if len(snapshots) <= 5 else [snapshots[i] for i in
                                                    np.linspace(0, len(snapshots) - 1, 5).round().astype(int)]
    for tau, t, T in picks:
        cx = las.x0 + scene.velocity * t
        xi = (x[idx, 0] - cx) / w0
        line, = ax.plot(xi, T[idx], "o", ms=3, label=f"SPH tau={tau:g}")
        if with_ref:
            xs = np.linspace(xi.min(), xi.max(), 200) * w0 + cx
            pts = np.column_stack([xs, np.full_like(xs, las.y0), np.zeros_like(xs)])
            ref = diagnostics.analytic_field(scene, pts, np.full(xs.size, float(depth[idx].min())), t)
            ax.plot((xs - cx) / w0, ref, "-", color=line.get_color(), lw=1)
    files.append(_finish(plt, fig, ax, out_dir / "surface_profile.png", xlabel=r"$\xi = (x - x_{spot})/w_0$",
                         title=f"{scene.name}: surface (y = y0, top particle layer)"
                         + (" — lines: analytic" if with_ref else "")))

    # depth profiles at the last output
    tau, t, T = snapshots[-1]
    cx = las.x0 + scene.velocity * t
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for xi in (0.0, 0.78, 1.57):
        col = _column(cell, depth, cx + xi * w0, las.y0, dx)
        if col.size == 0:
            continue
        zeta = alpha * depth[col]
        line, = ax.plot(zeta, T[col], "o", ms=3, label=f"SPH xi={xi:g}")
        if with_ref:
            zs = np.linspace(0, zeta.max(), 200) / alpha
            pts = np.column_stack([np.full_like(zs, x[col[0], 0]), np.full_like(zs, x[col[0], 1]), -zs])
            ax.plot(alpha * zs, diagnostics.analytic_field(scene, pts, zs, t), "-", color=line.get_color(), lw=1)
    files.append(_finish(plt, fig, ax, out_dir / "depth_profiles.png", xlabel=r"$\zeta = \alpha \cdot$ depth",
                         title=f"{scene.name}: depth profiles at tau = {tau:g}"))

    # beam-centre history
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    taus = np.array([h[0] for h in history])
    ax.plot(taus, [h[2] for h in history], "o-", ms=3, label="SPH, beam centre (top particle)")
    if with_ref and history:
        tt = np.linspace(taus.min() * 0.2, taus.max(), 60)
        ref = []
        for tau_i in tt:
            t_i = scene.time_of_tau(tau_i)
            cxi = las.x0 + scene.velocity * t_i
            col = _column(cell, depth, cxi, las.y0, dx)
            top = col[0]
            pts = np.array([[x[top, 0], x[top, 1], x[top, 2]]])
            ref.append(float(diagnostics.analytic_field(scene, pts, depth[[top]], t_i)[0]))
        ax.plot(tt, ref, "-", lw=1, label="analytic")
    files.append(_finish(plt, fig, ax, out_dir / "centre_history.png", xlabel=r"$\tau = 4 D t / w_0^2$",
                         title=f"{scene.name}: beam-centre temperature", legend_size=8))
    return files
