import numpy as np
import pytest

from sphpetsc import analytic

PAPER = dict(power=0.01, w0=1e-5, alpha=2e5, k=0.1, rho=1e3, cp=1e3)


def test_paper_values_at_the_surface_centre():
    # SPEC section 3: I(tau = 1) = 0.80146..., I(tau = 0.2) = 0.27203... for g = 1.
    assert analytic.dimensionless_integral(0, 0, 0, 1.0) == pytest.approx(0.80146, abs=1e-5)
    assert analytic.dimensionless_integral(0, 0, 0, 0.2) == pytest.approx(0.27203, abs=1e-5)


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


def test_accuracy_1e8_and_vectorised():
    rng = np.random.default_rng(1)
    n = 300
    x, y = rng.uniform(-3e-5, 3e-5, (2, n))
    z = rng.uniform(0, 2e-5, n)
    fast = analytic.temperature(x, y, z, 2.5e-4, **PAPER)
    tight = analytic.temperature(x, y, z, 2.5e-4, **PAPER, rtol=1e-13)
    assert np.max(np.abs(fast - tight) / np.abs(tight)) < 1e-8
    one = [analytic.temperature(x[i], y[i], z[i], 2.5e-4, **PAPER) for i in range(5)]
    assert np.allclose(one, fast[:5], rtol=1e-12)


def test_moving_spot_accuracy_and_symmetry():
    v = 25 * 4 * 1e-7 / 1e-5          # nu = 25
    x = np.linspace(-3e-5, 3e-5, 41)
    T = analytic.temperature(x, 0 * x, 0 * x + 1e-6, 2.5e-4, **PAPER, velocity=v)
    ref = analytic.temperature(x, 0 * x, 0 * x + 1e-6, 2.5e-4, **PAPER, velocity=v, rtol=1e-13)
    assert np.max(np.abs(T - ref) / ref) < 1e-8
    # The hot spot trails the beam: hotter behind (x < x_spot) than ahead.
    xs = v * 2.5e-4
    behind = analytic.temperature(xs - 1e-5, 0, 1e-6, 2.5e-4, **PAPER, velocity=v)
    ahead = analytic.temperature(xs + 1e-5, 0, 1e-6, 2.5e-4, **PAPER, velocity=v)
    assert behind > ahead


def test_rejects_negative_depth():
    with pytest.raises(ValueError):
        analytic.temperature(0.0, 0.0, -1e-6, 1e-4, **PAPER)
