import re
import warnings

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import erfc

from sphpetsc import analytic

PAPER = dict(power=0.01, w0=1e-5, alpha=2e5, k=0.1, rho=1e3, cp=1e3)   # g = alpha w0 / 2 = 1
D = PAPER["k"] / (PAPER["rho"] * PAPER["cp"])
W0 = PAPER["w0"]
# Worst relative difference from the quad reference, measured on the points of the quad tests
# below at the default rtol = 1e-9: static 5.8e-13, moving 2.1e-12 (nu = 7.5, at the spot,
# zeta = 1e-3).  The first, uniform-panel quadrature was off by 4.8e-10 (static) and 1.9e-8
# (nu = 25, 3 w0 ahead of the spot, zeta = 1e-3) on them.  Bound 1e-11: a wrong erfcx branch or
# moving term, or a quadrature that stops before resolving a feature, fails.
QUAD_AGREEMENT = 1e-11


def spec_integrand(s, chi, xi, zeta, tau, nu):
    """SPEC section 3 integrand for g = 1, written as printed (no erfcx).

    For s <= tau <= 4 and zeta <= 6 this is safe in double precision: exp(s) <= 55 and
    exp(zeta) <= 403; erfc(sqrt(s) - zeta / (2 sqrt(s))) lies in [erfc(2), 2], no underflow;
    erfc(sqrt(s) + zeta / (2 sqrt(s))) underflows only where it is below 1e-300, and times
    exp(zeta) it is then negligible against the first term (>= exp(-6) erfc(2) = 1e-5); both
    terms are positive, so their sum does not cancel."""
    rs = np.sqrt(s)
    lateral = np.exp(-((chi - nu * (tau - s)) ** 2 + xi ** 2) / (1.0 + s))
    depth = (np.exp(-zeta) * erfc(rs - zeta / (2.0 * rs))
             + np.exp(zeta) * erfc(rs + zeta / (2.0 * rs)))
    return np.exp(s) / (1.0 + s) * lateral * depth


def quad_reference(chi, xi, zeta, tau, nu=0.0):
    """I by scipy.integrate.quad in u = sqrt(s) (ds = 2 u du), with its error estimate checked.

    Break points: the depth factor changes over u ~ zeta / 2 (where zeta / (2 u) = 1), and quad's
    first 21-point rule can step over that (measured: without them it misses 1e-9 of I at
    zeta = 1e-3 and reports an error of 1e-15); a moving spot's peak sits at u = sqrt(s*),
    s* = tau - chi / nu."""
    assert tau <= 4.0 and zeta <= 6.0             # the range spec_integrand is safe in
    u_end = np.sqrt(tau)
    points = [zeta / 8.0, zeta / 2.0, 2.0 * zeta]
    if nu > 0:
        points.append(np.sqrt(max(tau - chi / nu, 0.0)))
    points = sorted(p for p in points if 0.0 < p < u_end)
    f = lambda u: 2.0 * u * spec_integrand(u * u, chi, xi, zeta, tau, nu) if u > 0 else 0.0
    val, err = quad(f, 0.0, u_end, points=points or None, epsabs=0.0, epsrel=1e-13, limit=200)
    assert val > 0 and err <= 1e-12 * val
    return val


def worst_relative_difference(points, nu):
    chi, xi, zeta, tau = (np.array(v) for v in zip(*points))
    ref = np.array([quad_reference(*p, nu=nu) for p in points])
    got = analytic.dimensionless_integral(chi, xi, zeta, tau, nu=nu)
    return np.max(np.abs(got / ref - 1.0))


def test_paper_values_at_the_surface_centre():
    # SPEC section 3: I(tau = 1) = 0.80146..., I(tau = 0.2) = 0.27203... for g = 1.
    assert analytic.dimensionless_integral(0, 0, 0, 1.0) == pytest.approx(0.80146, abs=1e-5)
    assert analytic.dimensionless_integral(0, 0, 0, 0.2) == pytest.approx(0.27203, abs=1e-5)


def test_static_depth_profiles_match_quad():
    # On the beam axis and off axis (xi up to 3, and chi = 1.5), from the surface to zeta = 6;
    # zeta = 1e-3 is the depth where the depth factor's narrow feature fooled the old quadrature.
    points = [(chi, xi, zeta, tau) for tau in (0.05, 0.2, 1.0, 4.0)
              for zeta in (0.0, 1e-3, 0.2, 0.5, 1.0, 2.0, 4.0, 6.0)
              for chi, xi in ((0.0, 0.0), (0.0, 1.0), (0.0, 3.0), (1.5, 0.0))]
    assert worst_relative_difference(points, 0.0) < QUAD_AGREEMENT


def test_moving_spot_matches_quad():
    # Behind the spot (d < 0), at it and ahead, behind the start (chi < 0); surface and depth.
    for nu in (2.5, 7.5, 25.0):
        points = [(nu * tau + d, xi, zeta, tau) for tau in (0.2, 1.0)
                  for d in (-6.0, -3.0, -1.0, 0.0, 1.0, 3.0, -nu * tau - 1.0)
                  for zeta in (0.0, 1e-3, 0.5, 3.0) for xi in (0.0, 1.5)]
        assert worst_relative_difference(points, nu) < QUAD_AGREEMENT, nu


def test_temperature_scaling_matches_quad():
    # temperature() = alpha P / (8 pi k) * I at chi = x/w0, xi = y/w0, zeta = alpha z,
    # tau = 4 D t / w0^2, nu = v w0 / (4 D): a static and a moving (nu = 7.5) point.
    t = 2.5e-4                                    # tau = 1
    scale = PAPER["alpha"] * PAPER["power"] / (8 * np.pi * PAPER["k"])
    T = analytic.temperature(1.2e-5, -0.5e-5, 5e-6, t, **PAPER)
    assert T == pytest.approx(scale * quad_reference(1.2, -0.5, 1.0, 1.0), rel=QUAD_AGREEMENT)
    v = 7.5 * 4 * D / W0
    T = analytic.temperature(6e-5, 1e-5, 2.5e-6, t, **PAPER, velocity=v)
    ref = scale * quad_reference(6.0, 1.0, 0.5, 1.0, nu=7.5)
    assert T == pytest.approx(ref, rel=QUAD_AGREEMENT)


def test_surface_source_limit():
    # alpha -> infinity: T(0,0,0,t) -> P / (pi^1.5 k w0) arctan(sqrt(tau)); error ~ 1/g.
    t = 2.5e-4  # tau = 1
    ref = analytic.surface_source_limit(t, power=0.01, w0=1e-5, k=0.1, rho=1e3, cp=1e3)
    errs = []
    for alpha in (2e7, 2e8, 2e9):
        val = analytic.temperature(0.0, 0.0, 0.0, t, **dict(PAPER, alpha=alpha))
        errs.append(abs(val / ref - 1))
    assert errs[-1] < 2e-3
    assert errs[0] > errs[1] > errs[2]


def test_vectorised_equals_pointwise_and_broadcasts():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-3e-5, 3e-5, (2, 6))
    z = rng.uniform(0, 2e-5, 6)
    fast = analytic.temperature(x, y, z, 2.5e-4, **PAPER)
    one = [analytic.temperature(x[i], y[i], z[i], 2.5e-4, **PAPER) for i in range(6)]
    assert np.allclose(one, fast, rtol=1e-12, atol=0)
    grid = analytic.dimensionless_integral(np.zeros((3, 1)), 0.0, np.array([0.0, 1.0]), 1.0)
    assert grid.shape == (3, 2) and np.all(grid[:, 0] > grid[:, 1])


def test_moving_spot_hotter_behind_and_mirror_symmetric():
    v = 25 * 4 * D / W0               # nu = 25
    xs = v * 2.5e-4                   # spot centre at tau = 1
    behind = analytic.temperature(xs - 1e-5, 0, 1e-6, 2.5e-4, **PAPER, velocity=v)
    ahead = analytic.temperature(xs + 1e-5, 0, 1e-6, 2.5e-4, **PAPER, velocity=v)
    assert behind > ahead
    # A spot moving along -x is the mirror image: I(chi, nu) = I(-chi, -nu).
    chi = np.array([-30.0, -3.0, 0.0, 5.0, 25.0])
    plus = analytic.dimensionless_integral(chi, 0.5, 0.3, 1.0, nu=25.0)
    minus = analytic.dimensionless_integral(-chi, 0.5, 0.3, 1.0, nu=-25.0)
    assert np.allclose(plus, minus, rtol=1e-12, atol=0)


def test_unconverged_points_warn_with_count_and_error():
    # max_panels = 4 stops the doubling after one comparison (2 vs 4 panels).  Measured: the five
    # points at the start of the path (25 w0 behind the nu = 25 spot) converge there; the three
    # at zeta = 1e-3 just behind the spot need 64, 16 and 32 panels.
    hard = [(19.2, 0.0, 1e-3, 1.0), (24.0, 0.5, 1e-3, 1.0), (22.0, 0.0, 1e-3, 1.0)]
    easy = [(0.0, 0.0, zeta, 1.0) for zeta in (0.5, 1.0, 2.0, 3.0, 4.0)]
    chi, xi, zeta, tau = (np.array(v) for v in zip(*(hard + easy)))
    with pytest.warns(analytic.AnalyticQuadratureWarning) as record:
        rough = analytic.dimensionless_integral(chi, xi, zeta, tau, nu=25.0, max_panels=4)
    assert len(record) == 1
    message = str(record[0].message)
    assert re.search(r"\b3 of 8 points\b", message), message
    estimate = float(re.search(r"largest estimated relative error (\S+)", message).group(1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", analytic.AnalyticQuadratureWarning)
        good = analytic.dimensionless_integral(chi, xi, zeta, tau, nu=25.0)
    true_error = np.abs(rough / good - 1)
    assert np.max(true_error[3:]) < 1e-12      # the converged ones are the final values
    assert 1e-9 < np.max(true_error[:3]) <= estimate


def test_default_settings_never_warn_over_the_project_ranges():
    # tau up to 4, nu up to 25 and 100, zeta up to 10, |chi|, |xi| up to 40 (values down to the
    # underflow limit included).
    with warnings.catch_warnings():
        warnings.simplefilter("error", analytic.AnalyticQuadratureWarning)
        for nu in (0.0, 2.5, 7.5, 25.0, 100.0):
            chi = np.unique(np.r_[np.linspace(-40, 40, 17), np.linspace(-8, 4 * nu + 8, 24)])
            grid = np.meshgrid(chi, [0.0, 1.0, 3.0, 10.0, 40.0], [0.0, 1e-3, 0.2, 1.0, 10.0],
                               [0.01, 0.2, 1.0, 4.0], indexing="ij")
            values = analytic.dimensionless_integral(*grid, nu=nu)
            assert np.all(np.isfinite(values)) and np.all(values >= 0)


def test_rejects_negative_depth_and_time():
    with pytest.raises(ValueError):
        analytic.temperature(0.0, 0.0, -1e-6, 1e-4, **PAPER)
    with pytest.raises(ValueError):
        analytic.dimensionless_integral(0.0, 0.0, 0.0, -1.0)
