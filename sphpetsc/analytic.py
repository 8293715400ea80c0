"""Analytical temperature of a semi-infinite body heated by a Gaussian Beer-Lambert beam.

SPEC section 3: the 3-D heat kernel with an image source at -z (adiabatic surface), integrated
over the source history.  With chi = x/w0, xi = y/w0, zeta = alpha*depth, tau = 4 D t / w0^2,
nu = v w0 / (4 D) and g = alpha w0 / 2,

    T = alpha P / (8 pi k) * I,
    I = int_0^tau 1/(1+s) exp(-Phi(s)) B(s) ds,   Phi(s) = ((chi - nu (tau - s))^2 + xi^2) / (1+s),
    B(s) = exp(g^2 s) [exp(-zeta) erfc(a) + exp(zeta) erfc(b)],
    a = g sqrt(s) - zeta / (2 g sqrt(s)),  b = g sqrt(s) + zeta / (2 g sqrt(s)).

exp(g^2 s) erfc(.) overflows when evaluated as written; with erfc(x) = erfcx(x) exp(-x^2) the
exponents cancel exactly:

    B(s) = exp(-zeta^2 / (4 g^2 s)) [erfcx(a) + erfcx(b)],

and for a < 0 (deep points, small s) erfcx(a) = 2 exp(a^2) - erfcx(-a), whose first part times
the prefactor is 2 exp(g^2 s - zeta): no overflow anywhere.  B / 2 is exp(-|zeta|) smoothed by a
Gaussian of variance 2 g^2 s, so 0 < B <= 2.

Quadrature: composite Gauss-Legendre (16 nodes a panel) in u = sqrt(s), which removes the
sqrt(s) behaviour at s = 0 (the surface source is ~1/sqrt(s) for large g); the panels are
doubled until two successive estimates agree to ``rtol``, point by point (vectorised over the
points still unconverged).  Uniform panels on [0, sqrt(tau)] (the first version) resolve two
features of the integrand slowly and, worse, pass the two-estimate test before resolving them
(measured at rtol = 1e-9: 1.6e-8 relative error at zeta = 1.2e-3, 1.5 w0 ahead of a nu = 25 spot;
4.4e-9 at zeta = 0.3, 4.8 w0 ahead of a nu = 2.5 spot), so both are placed by hand:

* the lateral factor exp(-Phi).  Phi is convex in s (Phi'' = 2((nu (1+s) - y)^2 + xi^2)/(1+s)^3,
  y = chi - nu (tau - s)), so {Phi <= min Phi + 50} is one interval [s_lo, s_hi] (the window),
  found in closed form (a quadratic): for a moving spot the narrow peak around
  s* = tau - chi/nu, for a point far off axis the last stretch before s = tau.  The panels go
  into the window.  [0, s_lo] and [s_hi, tau] are integrated (with as many panels) unless
  their bound 2 exp(-min Phi - 50) * length is below 1e-3 rtol of the window's integral, so
  nothing is dropped on trust.
* the depth factor B near s = 0: for small zeta it changes over u ~ zeta / (2 g) (where
  zeta / (2 g u) = 1), for large g over u ~ 1/g.  The pieces map u = w sinh(t), uniform panels
  in t, with w = min(zeta, 1) / (2 g) (1 / (2 g) below zeta = 1e-5, where that feature is
  < 1e-14 of I): nodes graded geometrically towards u = 0 down to the scale w.

Measured against scipy.integrate.quad (as in tests/test_analytic.py) at the default
rtol = 1e-9, on 17000 random points (tau 0.01 ... 4, nu 0 ... 100, zeta 0 ... 10, |xi| <= 5,
chi from 8 w0 behind the start to 8 w0 ahead of the spot): relative error 1e-12 typically, at
worst 1.0e-11; the first version: up to 1.9e-8.  Over the ranges the project uses (tau <= 4,
nu <= 100, zeta <= 10, |chi|, |xi| <= 40) no point needs more than 64 panels (the first
version needed up to 8192, beyond its max_panels = 4096, near the underflow limit).

Convergence is tested relatively, with an absolute floor of 1e-300 (I is at most O(1)): values
below ~1e-291 come from integrands in the subnormal range, where a relative tolerance cannot be
met; they are returned with an absolute error ~1e-300.  A point that reaches ``max_panels``
without meeting the test is returned with its last estimate and an AnalyticQuadratureWarning.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.special import erfcx

_GL_ORDER = 16
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_ORDER)
_WINDOW_E = 50.0        # the window holds exp(-Phi) >= e^-50 of its maximum
_ZETA_GRADING_MIN = 1e-5
_ABS_FLOOR = 1e-300
_NODE_BUDGET = 1 << 21  # integrand values per vectorised evaluation (16 MB a temporary)


class AnalyticQuadratureWarning(RuntimeWarning):
    """dimensionless_integral reached ``max_panels`` for some points before meeting ``rtol``."""


def _integrand(u, chi, xi, zeta, tau, nu, g):
    """The integrand of I in u = sqrt(s), 2 u f(u^2) (ds = 2 u du), at nodes u > 0 of shape
    (npts, nq); the point arrays are (npts, 1).  One exp for exp(-zeta^2/(4 g^2 s) - Phi)."""
    s = u * u
    inv = 1.0 / (1.0 + s)
    c = (zeta / (2.0 * g)) / u                   # zeta / (2 g sqrt(s))
    gu = g * u
    a = gu - c
    phi = ((chi - nu * (tau - s)) ** 2 + xi * xi) * inv
    val = np.exp(-(c * c + phi)) * (erfcx(gu + c) + np.copysign(erfcx(np.abs(a)), a))
    neg = a < 0
    if neg.any():
        # erfcx(a) = 2 exp(a^2) - erfcx(-a), and exp(-c^2) 2 exp(a^2) = 2 exp(g^2 s - zeta), < 2.
        expo = (g * g) * s - zeta - phi
        val[neg] += 2.0 * np.exp(expo[neg])
    return 2.0 * u * inv * val


def _lateral_window(chi, xi, tau, nu):
    """[s_lo, s_hi] within [0, tau] where Phi(s) <= level = min_[0,tau] Phi + _WINDOW_E
    (1-D arrays); returns s_lo, s_hi, level."""
    if nu < 0:
        chi, nu = -chi, -nu                       # Phi(s; chi, nu) = Phi(s; -chi, -nu)
    A = chi - nu * tau                            # y = A + nu s
    if nu > 0:
        # dPhi/ds = 0 <=> y^2 + 2 q y - xi^2 = 0, q = nu - A; the root with 1 + s > 0, written
        # without cancellation; Phi is convex, so the clipped root is the minimum on [0, tau].
        q = nu - A
        r = np.hypot(q, xi)
        y = np.where(q > 0, xi * xi / np.where(q > 0, q + r, 1.0), r - q)
        s_min = np.clip((y - A) / nu, 0.0, tau)
    else:
        s_min = tau.copy()                        # Phi = (chi^2 + xi^2) / (1 + s) decreases
    y = A + nu * s_min
    level = (y * y + xi * xi) / (1.0 + s_min) + _WINDOW_E
    if nu > 0:
        # Phi(s) = level <=> nu^2 s^2 + (2 A nu - level) s + (A^2 + xi^2 - level) = 0; the
        # quadratic is < 0 at s_min, so its roots are real, distinct and bracket s_min.
        bq = 2.0 * A * nu - level
        cq = A * A + xi * xi - level
        disc = np.sqrt(np.maximum(bq * bq - 4.0 * nu * nu * cq, 0.0))
        qq = -0.5 * (bq + np.copysign(disc, bq))  # never 0: disc > 0
        r1, r2 = qq / (nu * nu), cq / qq
        lo, hi = np.minimum(r1, r2), np.maximum(r1, r2)
    else:
        lo, hi = (chi * chi + xi * xi) / level - 1.0, tau
    return np.clip(lo, 0.0, tau), np.clip(hi, 0.0, tau), level


def _unit_rule(panels):
    """Nodes and weights of ``panels`` equal Gauss-Legendre panels on [0, 1]."""
    edges = np.linspace(0.0, 1.0, panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    nodes = (mid[:, None] + half[:, None] * _GL_X[None, :]).ravel()
    return nodes, (half[:, None] * _GL_W[None, :]).ravel()


def _piece(pts, nu, g, panels, ua, ub, w):
    """int_{ua}^{ub} of the integrand in u, mapped u = w sinh(t), uniform panels in t.

    pts = (chi, xi, zeta, tau), ua, ub, w: 1-D arrays; evaluated in slices of at most
    _NODE_BUDGET integrand values."""
    unit, wunit = _unit_rule(panels)
    out = np.empty(ua.size)
    step = max(1, _NODE_BUDGET // unit.size)
    for k in range(0, ua.size, step):
        m = slice(k, k + step)
        cols = [v[m][:, None] for v in pts]
        ww = w[m][:, None]
        ta, tb = np.arcsinh(ua[m][:, None] / ww), np.arcsinh(ub[m][:, None] / ww)
        t = ta + (tb - ta) * unit[None, :]       # ta >= 0, so every node has u > 0
        f = _integrand(ww * np.sinh(t), *cols, nu, g) * (ww * np.cosh(t))
        out[m] = (f * wunit[None, :]).sum(axis=1) * (tb - ta)[:, 0]
    return out


def _integral(pts, nu, g, panels, cuts, neglect):
    """I for the points pts = (chi, xi, zeta, tau) (1-D), ``panels`` panels a piece.

    cuts = (u_lo, u_hi, w, bound_lo, bound_hi): the window [u_lo, u_hi] in u, the grading scale
    and upper bounds of the two outer pieces' integrals.  An outer piece is integrated unless
    its bound is below ``neglect`` relative to the window's integral (or _ABS_FLOOR)."""
    u_lo, u_hi, w, bound_lo, bound_hi = cuts
    total = _piece(pts, nu, g, panels, u_lo, u_hi, w)
    small = neglect * np.maximum(np.abs(total), _ABS_FLOOR)
    for ua, ub, bound in ((np.zeros_like(u_lo), u_lo, bound_lo), (u_hi, np.sqrt(pts[3]), bound_hi)):
        m = np.flatnonzero((ub > ua) & (bound > small))
        if m.size:
            total[m] += _piece([v[m] for v in pts], nu, g, panels, ua[m], ub[m], w[m])
    return total


def _plan(pts, nu, g):
    """The cuts of _integral for the points pts = (chi, xi, zeta, tau) (1-D)."""
    chi, xi, zeta, tau = pts
    s_lo, s_hi, level = _lateral_window(chi, xi, tau, nu)
    # Outside the window exp(-Phi) <= exp(-level), B <= 2 (module docstring) and 1/(1+s) <= 1.
    peak = 2.0 * np.exp(-level)
    w = np.where(zeta < _ZETA_GRADING_MIN, 1.0, np.minimum(zeta, 1.0)) / (2.0 * g)
    return np.sqrt(s_lo), np.sqrt(s_hi), w, peak * s_lo, peak * (tau - s_hi)


def _converge(pts, nu, g, rtol, max_panels):
    """Panel doubling for one chunk of points (1-D arrays, tau > 0).

    Returns the values and, for the points that reached max_panels unconverged, their indices
    and estimated relative errors |last - previous| / |last|."""
    cuts = _plan(pts, nu, g)
    neglect = 1e-3 * rtol
    out = np.zeros(pts[0].size)
    idx = np.arange(out.size)
    panels = 2
    prev = _integral(pts, nu, g, panels, cuts, neglect)
    while True:
        panels *= 2
        cur = _integral([v[idx] for v in pts], nu, g, panels, [v[idx] for v in cuts], neglect)
        done = np.abs(cur - prev) <= np.maximum(rtol * np.abs(cur), _ABS_FLOOR)
        out[idx] = cur
        if panels >= max_panels or done.all():
            bad = ~done
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.abs(cur[bad] - prev[bad]) / np.abs(cur[bad])
            return out, idx[bad], np.where(np.isnan(err), np.inf, err)
        idx, prev = idx[~done], cur[~done]


def dimensionless_integral(chi, xi, zeta, tau, *, nu=0.0, g=1.0, rtol=1e-9, max_panels=4096,
                           chunk=8192):
    """I(chi, xi, zeta, tau) of SPEC section 3, vectorised over broadcastable arrays.

    Each point is refined until two successive estimates agree to ``rtol`` (relative; absolute
    1e-300 for values near the underflow limit).  Points still unconverged at ``max_panels``
    panels are returned with their last estimate and an AnalyticQuadratureWarning that names
    how many there were and the largest estimated relative error."""
    chi, xi, zeta, tau = np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                               for v in (chi, xi, zeta, tau)))
    shape = chi.shape
    chi, xi, zeta, tau = (v.ravel() for v in (chi, xi, zeta, tau))
    if np.any(zeta < 0):
        raise ValueError("depth must be >= 0 (below the surface)")
    if np.any(tau < 0):
        raise ValueError("time must be >= 0")
    out = np.zeros(chi.size)
    failed, worst = 0, 0.0
    for start in range(0, chi.size, chunk):
        idx = np.arange(start, min(start + chunk, chi.size))
        idx = idx[tau[idx] > 0]
        if idx.size:
            pts = tuple(v[idx] for v in (chi, xi, zeta, tau))
            out[idx], bad, err = _converge(pts, float(nu), float(g), rtol, max_panels)
            failed += bad.size
            worst = max(worst, float(err.max(initial=0.0)))
    if failed:
        warnings.warn(f"analytic quadrature: {failed} of {chi.size} points did not reach "
                      f"rtol={rtol:g} within max_panels={max_panels}; largest estimated "
                      f"relative error {worst:.3g}", AnalyticQuadratureWarning, stacklevel=2)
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
