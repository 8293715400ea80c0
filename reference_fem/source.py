"""The laser source of SPEC section 2 evaluated pointwise, and the exact absorbed power.

The FE load vector integrates Q at quadrature points with the *exact* geometric depth: d = -z
under a flat top, d = z_s(x, y) - z with z_s = -R + sqrt(R^2 - x^2 - y^2) under the hemisphere's
footprint (and d = -R - z under the base's top annulus).  The beam travels along -z, so no part of
either body shadows another.  The spot centre at time t is ``scene.path.centre(t)``
(:mod:`sphpetsc.path`), the one definition the SPH solver uses too.

The absorbed power is computed independently of the mesh and of its quadrature, so comparing
the two measures the FE source quadrature (and, for the hemisphere, the faceting of the sphere):

    P_abs(t) = eta P int_0^dmax alpha exp(-alpha d) G(d, t) dd,
    G(d, t)  = int over the columns longer than d of exp(-r^2/w(d)^2) / (pi w(d)^2) dx dy.

Every column of the cuboid has length Lz, so G is a product of erf differences over the top face.
In the hemisphere scene the columns outside the sphere's footprint have length Lz and those
inside sqrt(R^2 - rho^2) + Lz, so for d < Lz G is again the erf product over the base, and for
d > Lz it is the Gaussian's mass on the disk rho < sqrt(R^2 - (d - Lz)^2), done by Gauss-Legendre
in the radius and the trapezoidal rule in the angle (periodic: spectrally accurate).  The depth
integral uses u = 1 - exp(-alpha d), on which the integrand is smooth.
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

_GL_DEPTH = np.polynomial.legendre.leggauss(64)
_GL_RADIUS = np.polynomial.legendre.leggauss(96)
_N_ANGLE = 128


def beam_radius(scene, depth):
    """1/e radius w at a depth below the entry surface (constant or Gaussian caustic)."""
    las = scene.laser
    depth = np.asarray(depth, dtype=float)
    if las.radius != "caustic":
        return np.full_like(depth, las.w0)
    return las.w0 * np.sqrt(1.0 + ((depth - las.waist_depth) / las.rayleigh_length) ** 2)


def beam_along_minus_z(scene) -> bool:
    """The only beam direction the FE source (and its exact depth) is written for."""
    direction = np.asarray(scene.laser.direction, dtype=float)
    return bool(np.allclose(direction / np.linalg.norm(direction), (0.0, 0.0, -1.0)))


def entry_height(scene, x, y):
    """z of the surface where a beam along -z enters the body above (x, y)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if scene.geometry.shape != "hemisphere":
        return np.zeros(np.broadcast(x, y).shape)
    r = scene.geometry.radius
    rho2 = x * x + y * y
    return np.where(rho2 < r * r, -r + np.sqrt(np.maximum(r * r - rho2, 0.0)), -r)


def depth(scene, x, y, z):
    """Depth below the entry surface along the beam (>= 0 inside the body, clipped at 0)."""
    return np.maximum(entry_height(scene, x, y) - np.asarray(z, dtype=float), 0.0)


def source_density(scene, x, y, z, t):
    """Q [W/m^3] at points (x, y, z) and time t (arrays broadcast)."""
    las = scene.laser
    if not las.enabled:
        return np.zeros(np.broadcast(x, y, z).shape)
    d = depth(scene, x, y, z)
    w = beam_radius(scene, d)
    xc, yc = scene.path.centre(t)
    r2 = (x - xc) ** 2 + (y - yc) ** 2
    return las.eta * las.alpha * las.power / (np.pi * w * w) * np.exp(-las.alpha * d - r2 / (w * w))


def _rect_fraction(scene, w, xc, yc):
    """Mass of the unit lateral Gaussian of radius w centred at (xc, yc) on the top rectangle."""
    lx, ly = scene.body_size[0] / 2, scene.body_size[1] / 2
    fx = 0.5 * (erf((lx - xc) / w) + erf((lx + xc) / w))
    fy = 0.5 * (erf((ly - yc) / w) + erf((ly + yc) / w))
    return fx * fy


def _disk_fraction(radius, w, xc, yc):
    """Mass of the unit Gaussian (radius w, centre (xc, yc)) on the disk |(x, y)| < radius.

    ``radius`` and ``w`` are arrays of depth nodes (nd,); xc, yc scalars."""
    xr, wr = _GL_RADIUS
    rho = 0.5 * radius[:, None] * (xr[None, :] + 1.0)                      # (nd, nr)
    wrho = 0.5 * radius[:, None] * wr[None, :]
    phi = 2.0 * np.pi * np.arange(_N_ANGLE) / _N_ANGLE
    px = rho[:, :, None] * np.cos(phi) - xc
    py = rho[:, :, None] * np.sin(phi) - yc
    ww = (w * w)[:, None, None]
    dens = np.exp(-(px * px + py * py) / ww) / (np.pi * ww)
    return (dens.mean(axis=2) * 2.0 * np.pi * rho * wrho).sum(axis=1)


def _depth_integral(scene, d_lo, d_hi, fraction):
    """int_{d_lo}^{d_hi} alpha exp(-alpha d) fraction(d) dd by Gauss-Legendre in u = 1 - e^{-alpha d}."""
    a = scene.laser.alpha
    u_lo, u_hi = -np.expm1(-a * d_lo), -np.expm1(-a * d_hi)
    xg, wg = _GL_DEPTH
    u = u_lo + 0.5 * (u_hi - u_lo) * (xg + 1.0)
    d = -np.log1p(-u) / a
    return 0.5 * (u_hi - u_lo) * float(np.dot(wg, fraction(d)))


def absorbed_power(scene, t) -> float:
    """Exact power [W] absorbed in the body at time t (independent of any mesh)."""
    las = scene.laser
    if not las.enabled:
        return 0.0
    xc, yc = scene.path.centre(t)
    lz = scene.body_size[2]
    if las.radius != "caustic":
        # separable: lateral fraction times the Beer-Lambert fraction of each column
        total = float(_rect_fraction(scene, las.w0, xc, yc)) * -np.expm1(-las.alpha * lz)
        if scene.geometry.shape == "hemisphere":
            total += _depth_integral(
                scene, lz, lz + scene.geometry.radius,
                lambda d: _disk_fraction(np.sqrt(np.maximum(scene.geometry.radius ** 2 - (d - lz) ** 2, 0.0)),
                                         np.full_like(d, las.w0), xc, yc))
        return las.eta * las.power * total
    total = _depth_integral(scene, 0.0, lz, lambda d: _rect_fraction(scene, beam_radius(scene, d), xc, yc))
    if scene.geometry.shape == "hemisphere":
        r = scene.geometry.radius
        total += _depth_integral(
            scene, lz, lz + r,
            lambda d: _disk_fraction(np.sqrt(np.maximum(r * r - (d - lz) ** 2, 0.0)),
                                     beam_radius(scene, d), xc, yc))
    return las.eta * las.power * total


def absorbed_energy(scene, t_end: float, n_panels: int = 32) -> float:
    """int_0^t_end P_abs dt [J]; a static spot needs one evaluation, a moving one Gauss-Legendre
    (8 nodes on each of ``n_panels`` panels; P_abs is smooth in t)."""
    if not scene.path.moving or not scene.laser.enabled:
        return absorbed_power(scene, 0.0) * t_end
    xg, wg = np.polynomial.legendre.leggauss(8)
    edges = np.linspace(0.0, t_end, n_panels + 1)
    half, mid = 0.5 * np.diff(edges), 0.5 * (edges[1:] + edges[:-1])
    ts = (mid[:, None] + half[:, None] * xg).ravel()
    ws = (half[:, None] * wg).ravel()
    return float(sum(w * absorbed_power(scene, t) for t, w in zip(ts, ws)))
