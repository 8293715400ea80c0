"""The path-exact analytic oracle (sphpetsc.analytic_path): against the validated closed-form
static / constant-velocity solution, against an independent brute-force quad over emission time,
superposition, time shift, decay after the laser is off, and speed on a raster."""
import warnings

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import erfc

from benchmarks.performance.raster_case import thirty_segment_raster as raster
from sphpetsc import analytic, analytic_path
from sphpetsc.path import ScanPath, Segment

MAT = dict(w0=1e-5, alpha=2e5, k=0.1, rho=1e3, cp=1e3)      # paper data: g = alpha w0 / 2 = 1
POWER = 0.01
D = MAT["k"] / (MAT["rho"] * MAT["cp"])
W0, ALPHA = MAT["w0"], MAT["alpha"]
KAPPA = 4 * D / W0 ** 2                                      # tau = KAPPA t
NU_SPEED = 4 * D / W0                                        # v = nu * NU_SPEED
# Measured worst relative differences (module docstring): 2.8e-12 against analytic.temperature,
# 2.5e-12 against quad; bounds 1e-8 as the brief asks.
AGREEMENT = 1e-8
SUPERPOSITION = 1e-10


def T_path(x, y, z, t, segments, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error", analytic.AnalyticQuadratureWarning)
        return analytic_path.temperature_path(x, y, z, t, segments, **MAT, **kw)


def turn_path():
    """A pass along +x, a turn to +y, a laser-off jump back along -x, a dwell at a lower power,
    then a diagonal pass at a higher power."""
    rows = [(1.25e-4, (0, 0), (20e-6, 0), POWER),
            (9.375e-5, (20e-6, 0), (20e-6, 15e-6), POWER),
            (2e-5, (20e-6, 15e-6), (0, 15e-6), 0.0),
            (1e-4, (0, 15e-6), (0, 15e-6), 0.5 * POWER),
            (1.25e-4, (0, 15e-6), (10e-6, 25e-6), 2.0 * POWER)]
    segs, t = [], 0.0
    for dt, a, b, p in rows:
        segs.append(Segment(t, t + dt, (*a, 0.0), (*b, 0.0), p))
        t += dt
    return segs


def brute_force(x, y, z, t, segments, eta=1.0):
    """T by scipy.integrate.quad over the emission time t' in [0, t], the integrand of SPEC
    section 3 written out plainly (exp(g^2 s) times erfc, no erfcx), s = 4 D (t - t') / w0^2.
    Break points: the segment ends, and where the depth factor changes (s = (c zeta / g)^2,
    c = 1/8, 1/2, 2, as in tests/test_analytic.py).  Safe for tau <= 8 and zeta <= 6 (see
    tests/test_analytic.spec_integrand); quad's error estimate is returned with the value."""
    g, zeta = ALPHA * W0 / 2, ALPHA * z

    def f(tp):
        s = KAPPA * (t - tp)
        seg = next((sg for sg in segments if sg.t0 <= tp < sg.t1), None)
        if s <= 0 or seg is None or seg.power == 0:
            return 0.0
        fr = (tp - seg.t0) / (seg.t1 - seg.t0)
        cx = seg.x0[0] + fr * (seg.x1[0] - seg.x0[0])
        cy = seg.x0[1] + fr * (seg.x1[1] - seg.x0[1])
        rs = np.sqrt(s)
        lateral = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (W0 ** 2 * (1 + s)))
        depth = (np.exp(-zeta) * erfc(g * rs - zeta / (2 * g * rs))
                 + np.exp(zeta) * erfc(g * rs + zeta / (2 * g * rs)))
        return eta * seg.power * np.exp(g * g * s) / (1 + s) * lateral * depth * KAPPA

    points = [sg.t0 for sg in segments] + [sg.t1 for sg in segments]
    points += [t - (c * zeta / g) ** 2 / KAPPA for c in (1 / 8, 1 / 2, 2)]
    points = sorted({p for p in points if 0 < p < t})
    val, err = quad(f, 0.0, t, points=points, epsabs=0.0, epsrel=1e-13, limit=2000)
    scale = ALPHA / (8 * np.pi * MAT["k"])
    return scale * val, scale * err


def worst_vs_analytic(chi, xi, zeta, tau, nu):
    t, v = tau / KAPPA, nu * NU_SPEED
    x, y, z = np.asarray(chi) * W0, np.asarray(xi) * W0, np.asarray(zeta) / ALPHA
    ref = analytic.temperature(x, y, z, t, power=POWER, velocity=v, **MAT)
    got = T_path(x, y, z, t, [Segment(0.0, t, (0, 0, 0), (v * t, 0, 0), POWER)])
    assert np.all(ref > 0)
    return np.max(np.abs(got / ref - 1))


@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0, 4.0, 8.0])
def test_static_spot_matches_closed_form(tau):
    # On axis and off axis (xi up to 3, chi = 1.5, a diagonal), surface to zeta = 6.
    lateral = [(0.0, 0.0), (0.0, 1.0), (0.0, 3.0), (1.5, 0.0), (-2.0, 2.0)]
    pts = [(c, s, zeta) for c, s in lateral for zeta in (0.0, 1e-3, 0.2, 1.0, 2.0, 6.0)]
    chi, xi, zeta = zip(*pts)
    assert worst_vs_analytic(chi, xi, zeta, tau, 0.0) < AGREEMENT


@pytest.mark.parametrize("nu", [0.5, 2.5, 7.5, 25.0])
@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0, 8.0])
def test_moving_spot_matches_closed_form(nu, tau):
    # Ahead of the spot (d > 0), at it, behind it, behind the start; on and off the track.
    pts = [(nu * tau + d, xi, zeta) for d in (-6.0, -3.0, -1.0, 0.0, 1.0, 3.0, -nu * tau - 1.0)
           for xi in (0.0, 1.5) for zeta in (0.0, 1e-3, 0.5, 3.0)]
    chi, xi, zeta = zip(*pts)
    assert worst_vs_analytic(chi, xi, zeta, tau, nu) < AGREEMENT


def test_matches_brute_force_quad_on_a_path_with_turn_jump_dwell_and_power_change():
    segs = turn_path()
    times = (1.0e-4, 2.3e-4, 2.3e-4 + 1e-5, 3e-4, 4.6e-4, 6e-4)   # tau 0.4 ... 2.4
    lateral = [(10e-6, 0.0), (20e-6, 8e-6), (10e-6, 15e-6), (0.0, 15e-6), (8e-6, 22e-6),
               (-15e-6, 30e-6)]
    worst = 0.0
    for t in times:
        for x, y in lateral:
            z = np.array([0.0, 1e-3, 0.5, 2.0]) / ALPHA
            got = T_path(x, y, z, t, segs)
            for zi, gi in zip(z, got):
                ref, err = brute_force(x, y, zi, t, segs)
                assert ref > 0 and err <= 1e-11 * ref
                worst = max(worst, abs(gi / ref - 1))
    assert worst < AGREEMENT


def test_eta_scales_and_scan_path_equals_segment_list():
    segs = turn_path()
    x, y, z = np.array([10e-6, 0.0]), np.array([0.0, 15e-6]), np.array([0.0, 2e-6])
    plain = T_path(x, y, z, 4.6e-4, segs)
    assert np.array_equal(T_path(x, y, z, 4.6e-4, ScanPath(segs)), plain)
    assert np.allclose(T_path(x, y, z, 4.6e-4, segs, eta=0.3), 0.3 * plain, rtol=1e-14, atol=0)
    ref, _ = brute_force(x[1], y[1], z[1], 4.6e-4, segs, eta=0.3)
    assert T_path(x[1], y[1], z[1], 4.6e-4, segs, eta=0.3) == pytest.approx(ref, rel=AGREEMENT)


def grid_points(n=7):
    x, y, z = np.meshgrid(np.linspace(-10e-6, 50e-6, n), np.linspace(-10e-6, 90e-6, n),
                          [0.0, 2e-6, 1e-5], indexing="ij")
    return x.ravel(), y.ravel(), z.ravel()


def split(seg, frac):
    tm = seg.t0 + frac * (seg.t1 - seg.t0)
    xm = tuple(a + frac * (b - a) for a, b in zip(seg.x0, seg.x1))
    return (Segment(seg.t0, tm, seg.x0, xm, seg.power), Segment(tm, seg.t1, xm, seg.x1, seg.power))


@pytest.mark.parametrize("frac", [0.013, 0.5, 0.871])
def test_splitting_a_segment_changes_nothing(frac):
    segs = raster()
    x, y, z = grid_points()
    t = segs[-1].t1
    whole = T_path(x, y, z, t, segs)
    for i in (0, 7, 17, len(segs) - 1):       # first track, a track, the dwell, the last piece
        parts = segs[:i] + list(split(segs[i], frac)) + segs[i + 1:]
        assert np.max(np.abs(T_path(x, y, z, t, parts) / whole - 1)) < SUPERPOSITION
    # A single constant-velocity pass split while the spot is still on it.
    v = 7.5 * NU_SPEED
    one = Segment(0.0, 4e-4, (0, 0, 0), (v * 4e-4, 0, 0), POWER)
    for t in (1e-4, 4e-4):
        xs = x + v * t - 20e-6
        assert np.max(np.abs(T_path(xs, y, z, t, split(one, frac)) / T_path(xs, y, z, t, [one]) - 1)
                      ) < SUPERPOSITION


@pytest.mark.parametrize("t_split", [3.1e-4, 9.0e-4])
def test_path_is_the_sum_of_its_halves(t_split):
    segs = raster()
    i = next(j for j, s in enumerate(segs) if s.t0 < t_split < s.t1)
    parts = segs[:i] + list(split(segs[i], (t_split - segs[i].t0) / segs[i].duration)) + segs[i + 1:]
    first = [Segment(s.t0, s.t1, s.x0, s.x1, s.power if s.t1 <= t_split else 0.0) for s in parts]
    second = [Segment(s.t0, s.t1, s.x0, s.x1, s.power if s.t0 >= t_split else 0.0) for s in parts]
    x, y, z = grid_points()
    for t in (t_split + 2e-5, segs[-1].t1, segs[-1].t1 + 3e-4):
        whole = T_path(x, y, z, t, segs)
        total = T_path(x, y, z, t, first) + T_path(x, y, z, t, second)
        assert np.max(np.abs(total / whole - 1)) < SUPERPOSITION
    # Before the split the second half has not started: exactly zero.
    assert np.all(T_path(x, y, z, t_split, second) == 0.0)


def test_time_shift():
    segs, t0 = turn_path(), 3.3e-4
    shifted = [Segment(s.t0 + t0, s.t1 + t0, s.x0, s.x1, s.power) for s in segs]
    off_before = [Segment(0.0, t0, segs[0].x0, segs[0].x0, 0.0)] + shifted
    x, y, z = grid_points(5)
    for t in (1.0e-4, 2.4e-4, 4.6e-4, 8e-4):
        ref = T_path(x, y, z, t, segs)
        for path in (shifted, ScanPath(off_before)):
            assert np.max(np.abs(T_path(x, y, z, t + t0, path) / ref - 1)) < SUPERPOSITION
    # Emission times before t = 0 are not part of the problem (body at ambient at t = 0).
    early = [Segment(s.t0 - t0, s.t1 - t0, s.x0, s.x1, s.power) for s in segs]
    assert np.all(T_path(x, y, z, 0.0, early) == 0.0)


def test_decays_to_the_point_source_after_the_laser_is_off():
    # Long after a pass the field at the track is that of an instantaneous point source of the
    # absorbed energy E on the adiabatic surface: 2 E / (rho cp (4 pi D dt)^1.5); the difference
    # falls as 1/dt (measured: -8.95e-4 at dt = 1 s, -8.96e-5 at 10 s).
    v, t_end = 0.16, 2.5e-4
    segs = [Segment(0.0, t_end, (0, 0, 0), (v * t_end, 0, 0), POWER),
            Segment(t_end, 2 * t_end, (v * t_end, 0, 0), (v * t_end, 0, 0), 0.0)]
    x, y, z = 20e-6, 0.0, 0.0
    after = [T_path(x, y, z, t_end + dt, segs) for dt in (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)]
    assert np.all(np.diff(after) < 0)
    dev = []
    for dt, T in zip((1.0, 10.0), after[-2:]):
        limit = 2 * POWER * t_end / (MAT["rho"] * MAT["cp"] * (4 * np.pi * D * dt) ** 1.5)
        dev.append(abs(T / limit - 1))
    assert dev[0] < 2e-3 and dev[1] < 2e-4 and 8 < dev[0] / dev[1] < 12


def test_no_power_gives_exactly_zero_and_input_checks():
    dark = [Segment(s.t0, s.t1, s.x0, s.x1, 0.0) for s in raster()]
    x, y, z = grid_points(5)
    out = T_path(x.reshape(5, 5, 3), y.reshape(5, 5, 3), z.reshape(5, 5, 3), 1e-3, ScanPath(dark))
    assert out.shape == (5, 5, 3) and np.all(out == 0.0)
    assert T_path(0.0, 0.0, 0.0, 0.0, raster()) == 0.0
    assert T_path(x, y, z, 1e-3, raster()).shape == x.shape
    with pytest.raises(ValueError):
        analytic_path.temperature_path(0.0, 0.0, -1e-6, 1e-4, raster(), **MAT)


def test_unconverged_points_warn():
    # Measured: a point 20 w0 from a pass at tau = 0.1 needs level 2 (max_level = 1 stops after
    # comparing levels 0 and 1, estimated error 1.5e-8).
    segs = [Segment(0.0, 2.5e-4, (0, 0, 0), (40e-6, 0, 0), POWER)]
    with pytest.warns(analytic.AnalyticQuadratureWarning, match="1 of 2 points"):
        analytic_path.temperature_path([20 * W0, 0.0], 0.0, 0.0, 2.5e-5, segs, **MAT, max_level=1)


def test_ten_thousand_points_on_a_raster():
    # 10^4 points (a 25 x 25 lateral grid over the raster, 16 depths to 1.5 w0) at the raster's end.
    segs = raster()
    assert len(segs) == 30
    x, y, z = np.meshgrid(np.linspace(-20e-6, 60e-6, 25), np.linspace(-20e-6, 100e-6, 25),
                          np.linspace(0.0, 1.5e-5, 16), indexing="ij")
    T = T_path(x, y, z, segs[-1].t1, segs)
    # its time (within 20 s) is benchmarks.performance.time_limits' analytic_raster
    assert T.shape == x.shape and np.all(T > 0) and np.all(np.isfinite(T))
