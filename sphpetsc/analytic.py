"""Analytical temperature of a semi-infinite body heated by a Gaussian Beer-Lambert beam.

SPEC section 3: the 3-D heat kernel with an image source at -z (adiabatic surface), integrated
over the source history.  With chi = x/w0, xi = y/w0, zeta = alpha*depth, tau = 4 D t / w0^2,
nu = v w0 / (4 D) and g = alpha w0 / 2,

    T = alpha P / (8 pi k) * I,
    I = int_0^tau 1/(1+s) exp(-((chi - nu (tau - s))^2 + xi^2) / (1+s)) B(s) ds,
    B(s) = exp(g^2 s) [exp(-zeta) erfc(a) + exp(zeta) erfc(b)],
    a = g sqrt(s) - zeta / (2 g sqrt(s)),  b = g sqrt(s) + zeta / (2 g sqrt(s)).

exp(g^2 s) erfc(.) overflows when evaluated as written; with erfc(x) = erfcx(x) exp(-x^2) the
exponents cancel exactly:

    B(s) = exp(-zeta^2 / (4 g^2 s)) [erfcx(a) + erfcx(b)],

and for a < 0 (deep points, small s) erfcx(a) = 2 exp(a^2) - erfcx(-a), whose first part times
the prefactor is 2 exp(g^2 s - zeta): no overflow anywhere.

Quadrature: s = u^2 removes the sqrt(s) behaviour at s = 0 (the surface source is ~1/sqrt(s));
composite Gauss-Legendre in u on panels, doubled until two successive estimates agree to the
requested tolerance, point by point (vectorised over the points still unconverged).  A moving
spot concentrates the integrand near s = tau - chi/nu; the panel doubling resolves it.
"""

from __future__ import annotations

import numpy as np
from scipy.special import erfcx

_GL_ORDER = 16
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_ORDER)


def _integrand(s, chi, xi, zeta, tau, nu, g):
    """Integrand of I at s (shape (npts, nq)); the point arrays are (npts, 1)."""
    s = np.maximum(s, 1e-300)
    rs = np.sqrt(s)
    c = zeta / (2.0 * g * rs)
    a = g * rs - c
    b = g * rs + c
    damp = np.exp(-c * c)                        # exp(-zeta^2 / (4 g^2 s))
    erfcx_abs_a = erfcx(np.abs(a))
    bracket = damp * (erfcx_abs_a + erfcx(b))
    neg = a < 0
    if neg.any():
        # erfcx(a) = 2 exp(a^2) - erfcx(-a), and damp * 2 exp(a^2) = 2 exp(g^2 s - zeta).
        expo = (g * g) * s[neg] - np.broadcast_to(zeta, s.shape)[neg]
        bracket[neg] += 2.0 * (np.exp(np.minimum(expo, 700.0)) - damp[neg] * erfcx_abs_a[neg])
    lateral = np.exp(-((chi - nu * (tau - s)) ** 2 + xi ** 2) / (1.0 + s))
    return lateral * bracket / (1.0 + s)


def _integral(chi, xi, zeta, tau, nu, g, panels):
    """Composite Gauss-Legendre in u = sqrt(s) over [0, sqrt(tau)] with ``panels`` panels."""
    umax = np.sqrt(tau)                                       # (npts, 1)
    edges = np.linspace(0.0, 1.0, panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    unit = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()   # nodes on [0, 1]
    wunit = (half[:, None] * _GL_W[None, :]).ravel()
    u = umax * unit[None, :]
    f = _integrand(u * u, chi, xi, zeta, tau, nu, g) * 2.0 * u      # ds = 2 u du
    return (f * wunit[None, :]).sum(axis=1) * umax[:, 0]


def dimensionless_integral(chi, xi, zeta, tau, *, nu=0.0, g=1.0, rtol=1e-9, max_panels=4096,
                           chunk=8192):
    """I(chi, xi, zeta, tau) of SPEC section 3, vectorised over broadcastable arrays."""
    chi, xi, zeta, tau = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (chi, xi, zeta, tau)))
    shape = chi.shape
    chi, xi, zeta, tau = (v.ravel() for v in (chi, xi, zeta, tau))
    if np.any(zeta < 0):
        raise ValueError("depth must be >= 0 (below the surface)")
    if np.any(tau < 0):
        raise ValueError("time must be >= 0")
    out = np.zeros(chi.size)
    for start in range(0, chi.size, chunk):
        idx = np.arange(start, min(start + chunk, chi.size))
        idx = idx[tau[idx] > 0]
        panels = 2
        prev = _integral(*(v[idx][:, None] for v in (chi, xi, zeta, tau)), nu, g, panels)
        while idx.size:
            panels *= 2
            cur = _integral(*(v[idx][:, None] for v in (chi, xi, zeta, tau)), nu, g, panels)
            done = np.abs(cur - prev) <= rtol * np.abs(cur)
            if panels >= max_panels:
                done[:] = True
            out[idx[done]] = cur[done]
            idx, prev = idx[~done], cur[~done]
    return out.reshape(shape)


def temperature(x, y, z, t, *, power, w0, alpha, k, rho, cp, velocity=0.0, rtol=1e-9):
    """Temperature rise [K] at (x, y, depth z >= 0) and time t [s] (t scalar or array).

    ``power`` is the absorbed power eta * P [W]; the spot starts at the origin and moves along +x
    at ``velocity`` [m/s].  z is the depth below the surface (SPEC section 3); callers in the
    scene frame (z up) pass depth = -z.
    """
    diffusivity = k / (rho * cp)
    tau = 4.0 * diffusivity * np.asarray(t, dtype=float) / w0 ** 2
    nu = velocity * w0 / (4.0 * diffusivity)
    g = alpha * w0 / 2.0
    integral = dimensionless_integral(np.asarray(x) / w0, np.asarray(y) / w0, alpha * np.asarray(z),
                                      tau, nu=nu, g=g, rtol=rtol)
    return alpha * power / (8.0 * np.pi * k) * integral


def surface_source_limit(t, *, power, w0, k, rho, cp):
    """T(0, 0, 0, t) for alpha -> infinity: P / (pi^1.5 k w0) * arctan(sqrt(tau))."""
    tau = 4.0 * k / (rho * cp) * np.asarray(t, dtype=float) / w0 ** 2
    return power / (np.pi ** 1.5 * k * w0) * np.arctan(np.sqrt(tau))
