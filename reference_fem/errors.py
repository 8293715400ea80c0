"""Eq. 10 of the paper (SPEC section 6) for the FE field against the analytic solution.

    err = 100/N sum |T - T_anl| / |T_anl|

The metric itself (:func:`sphpetsc.reference.eq10`), the rule for when the analytic solution
applies (:func:`sphpetsc.reference.analytic_applies`) and the analytic field in the scene frame
(:func:`sphpetsc.reference.analytic_field`) are the shared ones, so "the error against the
analytic solution" means the same for SPH and FEM.  What is the FEM's own is where the metric is
evaluated: the SPH version sums over particles, and a FE field has no particles, so the points
are those of a regular grid of spacing w0/4 on the top surface z = 0, centred on the spot centre
at the output time, within 3 w0 of it (441 points).  A fixed grid, not mesh nodes, makes the
metric the same for P1 and P2 and for every mesh level, so a refinement study compares like with
like; the grid is also finer than the SPH particle spacings (w0/3.2 ... w0/5), so no structure is
missed.

On a powder layer there is no analytic solution; the same grid then lies on the top of the solid
under each of its lateral points (:func:`reference_fem.source.entry_height`: the first solid
along the vertical line from above, a sphere's cap or the substrate in a gap), and
:func:`surface_summary` reports the FE temperature there (mean, min, max per output time), so two
FE solves (levels, orders) can be compared on the surface the beam heats.
"""

from __future__ import annotations

import numpy as np

from sphpetsc.reference import analytic_field, eq10

from .source import entry_height

SPACING_W0 = 0.25
RADIUS_W0 = 3.0


def surface_grid_offsets(scene) -> np.ndarray:
    """(2, n) offsets from the spot centre of the eq. 10 grid points (m)."""
    w0 = scene.laser.w0
    m = int(np.floor(RADIUS_W0 / SPACING_W0 + 1e-9))
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
    keep = i * i + j * j <= (RADIUS_W0 / SPACING_W0) ** 2 * (1 + 1e-12)
    return np.vstack([i[keep], j[keep]]).astype(float) * SPACING_W0 * w0


def surface_points(scene, t) -> np.ndarray:
    """(3, n) eq. 10 points on z = 0 around the spot centre at time t (on a powder layer: on the
    top of the solid under each point)."""
    off = surface_grid_offsets(scene)
    xc, yc = scene.path.centre(t)
    x, y = off[0] + xc, off[1] + yc
    z = entry_height(scene, x, y) if scene.geometry.shape == "powder_layer" else np.zeros(off.shape[1])
    return np.vstack([x, y, z])


def all_surface_points(scene, times) -> np.ndarray:
    """The eq. 10 points of every output time, stacked: (3, n_times * n)."""
    return np.hstack([surface_points(scene, t) for t in times])


def error_vs_analytic(scene, result) -> dict:
    """eq. 10 surface error per output time from a result probed at :func:`all_surface_points`
    (the caller checks :func:`sphpetsc.reference.analytic_applies` first)."""
    n = surface_grid_offsets(scene).shape[1]
    by_tau = {}
    for i, (tau, t) in enumerate(zip(result.taus, result.times)):
        fem = result.probe_values[i, i * n:(i + 1) * n]
        points = surface_points(scene, t).T                  # (n, 3), all on the top: depth 0
        by_tau[repr(float(tau))] = eq10(fem, analytic_field(scene, points, np.zeros(n), t))
    worst = max(by_tau, key=by_tau.get)
    return {"metric": "eq10_surface", "points": n, "spacing_m": SPACING_W0 * scene.laser.w0,
            "radius_m": RADIUS_W0 * scene.laser.w0, "by_tau": by_tau, "max": by_tau[worst],
            "tau_of_max": float(worst)}


def surface_summary(scene, result) -> dict:
    """The FE temperature [K] on the surface grid (:func:`surface_points`) per output time, from a
    result probed at :func:`all_surface_points`: mean, min and max, and the values themselves."""
    n = surface_grid_offsets(scene).shape[1]
    by_tau = {}
    for i, tau in enumerate(result.taus):
        T = np.asarray(result.probe_values[i, i * n:(i + 1) * n], dtype=float)
        by_tau[repr(float(tau))] = {"mean": float(T.mean()), "min": float(T.min()), "max": float(T.max())}
    return {"where": "the top of the solid under each grid point", "points": n,
            "spacing_m": SPACING_W0 * scene.laser.w0, "radius_m": RADIUS_W0 * scene.laser.w0, "by_tau": by_tau}
