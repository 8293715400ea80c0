"""What every solver of a scene is judged by: when the analytic solution applies, the analytic
field in the scene frame, and the paper's error metric (eq. 10).

Shared by the SPH solver, the FEM reference (reference_fem) and the cross-checks, so that "the
error against the analytic solution" means one thing everywhere.  Imports nothing of either solver.
"""

from __future__ import annotations

import numpy as np

from . import analytic, analytic_path


def analytic_applies(scene) -> bool:
    """The semi-infinite-body integral (SPEC section 3) is a valid reference: a flat top (cuboid)
    heated by a beam along -z of constant radius, one material, walls (if any) at T = 0 and no
    wall on the top face.  The finite cuboid's side and bottom walls are far from the spot for the
    run lengths of the built-in cases (tau <= 4: diffusion length 2 w0 against 5 w0)."""
    beams_fit = all(las.radius == "constant" and las.direction[0] == 0 and las.direction[1] == 0
                    and las.direction[2] < 0 for las in scene.lasers)
    return bool(scene.has_laser and scene.geometry.shape == "cuboid" and beams_fit
                and scene.material.k_contrast == 0
                and (not scene.boundary.dirichlet or scene.boundary.temperature == 0.0)
                and "zmax" not in scene.boundary.dirichlet)


def analytic_field(scene, x, depth, t) -> np.ndarray:
    """Analytic temperature rise [K] at scene-frame points x (n, 3) whose depth below the entry
    surface is ``depth`` (n,), at time t [s], summed over the beams (the problem is linear): the
    closed-form static / constant-velocity solution for the straight pass, the path-exact oracle
    (analytic_path.temperature_path) for a scan path."""
    mat = scene.material
    z = np.maximum(depth, 0.0)
    total = np.zeros(len(x))
    for las, path in zip(scene.lasers, scene.paths):
        if path.linear is not None:
            x0, y0, velocity = path.linear
            total += analytic.temperature(x[:, 0] - x0, x[:, 1] - y0, z, t, power=las.eta * las.power,
                                          w0=las.w0, alpha=las.alpha, k=mat.k, rho=mat.rho, cp=mat.cp,
                                          velocity=velocity)
        else:
            total += analytic_path.temperature_path(x[:, 0], x[:, 1], z, t, path, w0=las.w0, alpha=las.alpha,
                                                    k=mat.k, rho=mat.rho, cp=mat.cp, eta=las.eta)
    return total


def eq10(T, T_ref) -> float:
    """Paper eq. 10 (SPEC section 6): 100/N sum |T - T_ref| / |T_ref|, in percent, over the points
    where T_ref is not zero (NaN if there are none)."""
    T, T_ref = np.asarray(T, dtype=float), np.asarray(T_ref, dtype=float)
    good = np.abs(T_ref) > 0
    if not good.any():
        return float("nan")
    return float(100.0 * np.mean(np.abs(T[good] - T_ref[good]) / np.abs(T_ref[good])))


def near_spot(x, scene, t, radius_w0: float = 3.0) -> np.ndarray:
    """Points (n, 3) within ``radius_w0`` spot radii of any beam's spot centre at time t (laterally;
    after a path's end, of its last spot)."""
    near = np.zeros(len(x), dtype=bool)
    for las, path in zip(scene.lasers, scene.paths):
        cx, cy = path.centre(t)
        near |= np.hypot(x[:, 0] - cx, x[:, 1] - cy) <= radius_w0 * las.w0 * (1 + 1e-12)
    return near
