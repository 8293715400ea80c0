"""Eq. 10 of the paper (SPEC section 6) for the FE field against the analytic solution.

    err = 100/N sum |T - T_anl| / |T_anl|

The SPH version sums over particles; a FE field has no particles, so the points are those of a
regular grid of spacing w0/4 on the top surface z = 0, centred on the spot centre at the output
time, within 3 w0 of it (449 points).  A fixed grid, not mesh nodes, makes the metric the same
for P1 and P2 and for every mesh level, so a refinement study compares like with like; the grid
is also finer than the SPH particle spacings (w0/3.2 ... w0/5), so no structure is missed.

The analytic field (sphpetsc.analytic, semi-infinite body, adiabatic top) is a valid reference
only for a cuboid, with constant beam radius, one material and no wall on the top face;
:func:`analytic_applies` says whether that holds.
"""

from __future__ import annotations

import numpy as np

from .source import spot_centre

SPACING_W0 = 0.25
RADIUS_W0 = 3.0


def analytic_applies(scene) -> bool:
    return (scene.geometry.shape == "cuboid" and scene.laser.enabled
            and scene.laser.radius == "constant" and scene.material.k_contrast == 0
            and scene.boundary.temperature == 0.0 and "zmax" not in scene.boundary.dirichlet)


def surface_grid_offsets(scene) -> np.ndarray:
    """(2, n) offsets from the spot centre of the eq. 10 grid points (m)."""
    w0 = scene.laser.w0
    m = int(np.floor(RADIUS_W0 / SPACING_W0 + 1e-9))
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
    keep = i * i + j * j <= (RADIUS_W0 / SPACING_W0) ** 2 * (1 + 1e-12)
    return np.vstack([i[keep], j[keep]]).astype(float) * SPACING_W0 * w0


def surface_points(scene, t) -> np.ndarray:
    """(3, n) eq. 10 points on z = 0 around the spot centre at time t."""
    off = surface_grid_offsets(scene)
    xc, yc = spot_centre(scene, t)
    return np.vstack([off[0] + xc, off[1] + yc, np.zeros(off.shape[1])])


def all_surface_points(scene, times) -> np.ndarray:
    """The eq. 10 points of every output time, stacked: (3, n_times * n)."""
    return np.hstack([surface_points(scene, t) for t in times])


def analytic_at(scene, points, t) -> np.ndarray:
    """Analytic temperature [K] at (3, n) scene-frame points (depth = -z) at time t."""
    from sphpetsc.analytic import temperature

    las, mat = scene.laser, scene.material
    return temperature(points[0] - las.x0, points[1] - las.y0, np.maximum(-points[2], 0.0), t,
                       power=las.eta * las.power, w0=las.w0, alpha=las.alpha, k=mat.k,
                       rho=mat.rho, cp=mat.cp, velocity=scene.velocity)


def eq10(t_fem, t_anl) -> float:
    """Mean relative deviation in percent."""
    t_fem, t_anl = np.asarray(t_fem, float), np.asarray(t_anl, float)
    return float(100.0 * np.mean(np.abs(t_fem - t_anl) / np.abs(t_anl)))


def error_vs_analytic(scene, result) -> dict:
    """eq. 10 surface error per output time from a result probed at :func:`all_surface_points`."""
    n = surface_grid_offsets(scene).shape[1]
    by_tau = {}
    for i, (tau, t) in enumerate(zip(result.taus, result.times)):
        fem = result.probe_values[i, i * n:(i + 1) * n]
        by_tau[repr(float(tau))] = eq10(fem, analytic_at(scene, surface_points(scene, t), t))
    worst = max(by_tau, key=by_tau.get)
    return {"metric": "eq10_surface", "points": n, "spacing_m": SPACING_W0 * scene.laser.w0,
            "radius_m": RADIUS_W0 * scene.laser.w0, "by_tau": by_tau, "max": by_tau[worst],
            "tau_of_max": float(worst)}
