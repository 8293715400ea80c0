"""Figures of a scan (``--plots``): the beams' paths over the body, and the hot region (above
output.threshold; the melt pool at the liquidus) in top view and mid-section at each output time.

* ``scan_path.png``: the top of the body with every beam's path: lit tracks as solid lines, laser-off
  moves dashed, the start marked;
* ``hot_region_<k>.png`` (with output.threshold > 0): the top particle layer's temperature with the
  threshold contour and the spot, and the vertical section along x through the first beam's spot;
* ``powder_bed.png`` (a powder layer): the bed from above and the heated section through the beam.
"""

from __future__ import annotations

import numpy as np

from .figures import plt, save_figure
from .probes import surface_layer

_TIE = 1 + 1e-9


def _body_outline(ax, scene):
    g = scene.geometry
    hx, hy = g.size[0] / 2 * 1e6, g.size[1] / 2 * 1e6
    ax.plot([-hx, hx, hx, -hx, -hx], [-hy, -hy, hy, hy, -hy], "k-", lw=0.8)
    if g.shape == "hemisphere":
        a = np.linspace(0, 2 * np.pi, 200)
        ax.plot(g.radius * 1e6 * np.cos(a), g.radius * 1e6 * np.sin(a), "k-", lw=0.8)


def _levels(T):
    lo, hi = float(T.min()), float(T.max())
    return np.linspace(lo, hi if hi > lo else lo + 1.0, 25)


def _draw_paths(ax, scene, t_end=None, colour=None):
    for i, path in enumerate(scene.paths):
        c = colour or f"C{i}"
        for ta, tb, seg in path.pieces(path.t_start, scene.end_time if t_end is None else t_end):
            (xa, ya), (xb, yb) = seg.at(ta), seg.at(tb)
            ax.plot([xa * 1e6, xb * 1e6], [ya * 1e6, yb * 1e6], "-" if seg.power > 0 else "--",
                    color=c, lw=1.4 if seg.power > 0 else 0.7)
        x0, y0 = path.centre(path.t_start)
        ax.plot(float(x0) * 1e6, float(y0) * 1e6, "o", color=c, ms=5,
                label=f"beam {i + 1} start" if len(scene.paths) > 1 else "start")


def path_figure(out_dir, scene) -> str:
    fig, ax = plt.subplots(figsize=(6.0, 5.0))
    _body_outline(ax, scene)
    _draw_paths(ax, scene)
    ax.set_aspect("equal")
    ax.set_xlabel("x [um]")
    ax.set_ylabel("y [um]")
    ax.set_title(f"{scene.name}: scan path (solid: laser on, dashed: off), to t = {scene.end_time:.4g} s")
    ax.legend(fontsize=7)
    return save_figure(fig, out_dir / "scan_path.png")


def hot_region_figures(out_dir, scene, views, dx, snapshots) -> list:
    threshold = scene.output.threshold
    top = surface_layer(views.depth, dx)
    files = []
    for k, (tau, t, T) in enumerate(snapshots):
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.0, 4.4))
        xs, ys = views.x[top, 0] * 1e6, views.x[top, 1] * 1e6
        tri = a1.tricontourf(xs, ys, T[top], levels=_levels(T[top]), cmap="inferno")
        fig.colorbar(tri, ax=a1, label="T [K]")
        if T[top].max() > threshold > T[top].min():
            a1.tricontour(xs, ys, T[top], levels=[threshold], colors="c", linewidths=1.2)
        _draw_paths(a1, scene, t_end=t, colour="w")
        a1.set_aspect("equal")
        a1.set_title(f"top layer, tau = {tau:.3g} (cyan: T = {threshold:g} K)")
        a1.set_xlabel("x [um]")
        a1.set_ylabel("y [um]")
        cx, cy = scene.path.centre(t)
        rows = np.abs(views.cell[:, 1] - float(cy)) <= 0.5 * dx * _TIE
        if rows.sum() >= 3:
            xr, zr = views.x[rows, 0] * 1e6, views.x[rows, 2] * 1e6
            tri2 = a2.tricontourf(xr, zr, T[rows], levels=_levels(T[rows]), cmap="inferno")
            fig.colorbar(tri2, ax=a2, label="T [K]")
            if T[rows].max() > threshold > T[rows].min():
                a2.tricontour(xr, zr, T[rows], levels=[threshold], colors="c", linewidths=1.2)
        a2.set_title(f"section y = {float(cy) * 1e6:.1f} um through the spot")
        a2.set_xlabel("x [um]")
        a2.set_ylabel("z [um]")
        files.append(save_figure(fig, out_dir / f"hot_region_{k:04d}.png"))
    return files


def bed_figure(out_dir, scene, views, dx, snapshots) -> str:
    """``powder_bed.png``: the bed from above (height of each column's top particle) and the
    temperature in the section y = 0 at the last output time (the heated region)."""
    tau, _, T = snapshots[-1]
    top = surface_layer(views.depth, dx)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.0, 4.4))
    sc = a1.scatter(views.x[top, 0] * 1e6, views.x[top, 1] * 1e6, c=views.x[top, 2] * 1e6, s=4,
                    marker="s", cmap="viridis")
    fig.colorbar(sc, ax=a1, label="z of the top particle [um]")
    _draw_paths(a1, scene, colour="r")
    a1.set_aspect("equal")
    a1.set_title(f"{scene.name}: the bed from above ({len(scene.packing)} spheres)")
    a1.set_xlabel("x [um]")
    a1.set_ylabel("y [um]")
    rows = np.abs(views.cell[:, 1] - float(scene.path.centre(0.0)[1])) <= 0.5 * dx * _TIE
    sc2 = a2.scatter(views.x[rows, 0] * 1e6, views.x[rows, 2] * 1e6, c=T[rows], s=9, marker="s", cmap="inferno")
    fig.colorbar(sc2, ax=a2, label="T [K]")
    a2.set_aspect("equal")
    a2.set_title(f"section through the beam, tau = {tau:.3g}")
    a2.set_xlabel("x [um]")
    a2.set_ylabel("z [um]")
    return save_figure(fig, out_dir / "powder_bed.png")
