"""Error against the analytic reference (paper eq. 10), probes, and the energy audit."""

from __future__ import annotations

import numpy as np

from . import analytic


def analytic_applies(scene) -> bool:
    """The semi-infinite-body integral is a valid reference for a flat top with a -z beam of
    constant radius (the finite cuboid's walls are far from the spot for tau <= 4)."""
    las = scene.laser
    return (scene.has_laser and scene.geometry.shape == "cuboid" and las.radius == "constant"
            and las.direction[0] == 0 and las.direction[1] == 0)


def analytic_field(scene, x, depth, t):
    las = scene.laser
    return analytic.temperature(x[:, 0] - las.x0, x[:, 1] - las.y0, np.maximum(depth, 0.0), t,
                                power=las.eta * las.power, w0=las.w0, alpha=las.alpha,
                                k=scene.material.k, rho=scene.material.rho, cp=scene.material.cp,
                                velocity=scene.velocity)


def eq10_error(T, T_ref) -> float:
    """100/N sum |T - T_ref| / |T_ref| (SPEC section 6), in percent."""
    T_ref = np.asarray(T_ref)
    good = np.abs(T_ref) > 0
    if not good.any():
        return float("nan")
    return float(100.0 * np.mean(np.abs(T[good] - T_ref[good]) / np.abs(T_ref[good])))


def surface_mask(depth, dx) -> np.ndarray:
    """The top particle layer: the particles whose cell touches the entry surface."""
    return np.isfinite(depth) & (depth < dx)


def near_spot(x, scene, t, radius_w0=3.0) -> np.ndarray:
    las = scene.laser
    cx = las.x0 + scene.velocity * t
    return np.hypot(x[:, 0] - cx, x[:, 1] - las.y0) <= radius_w0 * las.w0 * (1 + 1e-12)


class Probes:
    """Particles along the beam axis (the column under the spot) and along the surface (the top
    particle of each column on the line y = y0), chosen from the lattice cells."""

    def __init__(self, scene, cell, depth, dx):
        self.scene, self.cell, self.depth, self.dx = scene, cell, depth, dx
        reach = np.isfinite(depth)
        y0 = scene.laser.y0 if scene.has_laser else 0.0
        row = reach & (np.abs(cell[:, 1] - y0) <= 0.5 * dx * (1 + 1e-9))
        surf = row & surface_mask(depth, dx)
        self.surface = np.flatnonzero(surf)[np.argsort(cell[surf, 0])]

    def axis(self, t):
        las = self.scene.laser
        cx = las.x0 + self.scene.velocity * t
        col = (np.isfinite(self.depth) & (np.abs(self.cell[:, 0] - cx) <= 0.5 * self.dx * (1 + 1e-9))
               & (np.abs(self.cell[:, 1] - las.y0) <= 0.5 * self.dx * (1 + 1e-9)))
        idx = np.flatnonzero(col)
        return idx[np.argsort(self.depth[idx])]

    def rows(self, t, tau, T, x):
        """CSV rows: tau, t, line, x, y, z, depth, T."""
        out = []
        for line, idx in (("axis", self.axis(t)), ("surface", self.surface)):
            for i in idx:
                out.append((tau, t, line, x[i, 0], x[i, 1], x[i, 2], self.depth[i], T[i]))
        return out
