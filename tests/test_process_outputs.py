"""Process outputs (sphpetsc/process_outputs.py) against fields whose answers are known in closed form:
the hot region of a Gaussian ellipsoid (extents and volume, their convergence with dx, a rotated
direction), linear fields (exact to round-off), the thermal history of a triangle and a Gaussian pulse
in time, the probe interpolator (linear MLS) on linear fields (exact, at the surface, edges and corners
too) and quadratic ones (O(h^2)), its Shepard fallback, across two ranks."""
import itertools
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sphpetsc.kernels import wendland_c2
from sphpetsc.process_outputs import (ProbeHistory, ProbeInterpolator, hot_fraction, hot_region,
                                      probe_line)

ROOT = Path(__file__).resolve().parent.parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"

# ------------------------------------------------------------------------------- hot region

A, THR = 3.0, 1.0                       # T = A exp(-(u/a)^2 - (v/b)^2 - ((z - z0)/c)^2), threshold 1
SEMI = (1.0, 0.7, 0.5)                  # a, b, c
L = np.sqrt(np.log(A / THR))            # {T > thr} is the ellipsoid of half-axes (a, b, c) L
HALF = (1.12, 1.12, 0.66)               # half-sizes of the body (x, y) and its depth


def _body(dx, shift):
    """Cell centres of a cuboid, top face at z = 0, the lattice shifted by shift (x, y) cells."""
    n = [int(np.ceil(h / dx)) for h in HALF]
    gx = (np.arange(-n[0], n[0] + 1) + shift[0]) * dx
    gy = (np.arange(-n[1], n[1] + 1) + shift[1]) * dx
    gz = -(np.arange(n[2]) + 0.5) * dx
    return np.stack(np.meshgrid(gx, gy, gz, indexing="ij"), -1).reshape(-1, 3)


def _ellipsoid(X, angle, z0):
    a, b, c = SEMI
    u = X[:, 0] * np.cos(angle) + X[:, 1] * np.sin(angle)
    v = -X[:, 0] * np.sin(angle) + X[:, 1] * np.cos(angle)
    return A * np.exp(-(u / a) ** 2 - (v / b) ** 2 - ((X[:, 2] - z0) / c) ** 2)


def _exact(z0):
    """Extents and volume of the ellipsoid centred at depth -z0 <= 0, cut by the top face z = 0."""
    a, b, c = SEMI
    w = -z0 / c
    return {"length_m": 2 * a * L, "width_m": 2 * b * L, "depth_m": c * L - z0,
            "volume_m3": np.pi * a * b * c * (L ** 2 * w - w ** 3 / 3 + 2 * L ** 3 / 3)}


# lattice phases (x, y in cells; the centre's depth -z0 in dx): the worst over them converges cleanly
SHIFTS = np.random.default_rng(5).random((8, 3))


def _worst_errors(dx, angle=0.0):
    """Largest error of each quantity over the lattice phases SHIFTS."""
    worst = dict.fromkeys(_exact(0.0), 0.0)
    for sx, sy, sz in SHIFTS:
        X = _body(dx, (sx, sy))
        z0 = -sz * dx
        r = hot_region(X, _ellipsoid(X, angle, z0), dx, THR, direction=(np.cos(angle), np.sin(angle)))
        for k, v in _exact(z0).items():
            worst[k] = max(worst[k], abs(r[k] - v))
    return worst


DXS = (0.1, 0.05, 0.025)


@pytest.fixture(scope="module")
def aligned():
    return [_worst_errors(dx) for dx in DXS]


@pytest.fixture(scope="module")
def rotated():
    return [_worst_errors(dx, np.radians(30.0)) for dx in DXS]


@pytest.mark.parametrize("key", ["length_m", "width_m", "depth_m"])
def test_ellipsoid_extents_converge_at_second_order(aligned, key):
    err = np.array([e[key] for e in aligned])
    assert err[-1] < DXS[-1] / 10                      # measured: length 0.013, width 0.007, depth 0.006 dx
    step = np.log2(err[:-1] / err[1:])
    overall = np.log2(err[0] / err[-1]) / 2
    assert np.all(step > 1.5) and 1.8 < overall < 2.5, (step, overall)   # measured 1.8-2.4, 1.9-2.2


def test_ellipsoid_volume_converges_at_second_order(aligned):
    err = np.array([e["volume_m3"] for e in aligned])
    assert err[-1] / _exact(0.0)["volume_m3"] < 3e-4     # measured 1.7e-4 at dx = 0.025
    order = np.log2(err[:-1] / err[1:])
    assert np.all(order > 1.8), order                     # measured 2.6, 2.1


@pytest.mark.parametrize("key", ["length_m", "width_m"])
def test_rotated_direction_extents(rotated, key):
    """Beam at 30 degrees to the lattice, ellipsoid turned with it: the crossings along the lattice
    axes projected on the direction and across it."""
    err = [e[key] for e in rotated]
    assert err[-1] < DXS[-1] / 10
    order = np.log2(err[0] / err[-1]) / 2
    assert order > 1.7, order


def test_direction_swaps_length_and_width():
    dx = 0.05
    X = _body(dx, (0.3, 0.6))
    T = _ellipsoid(X, 0.0, 0.0)
    along_x = hot_region(X, T, dx, THR)
    along_y = hot_region(X, T, dx, THR, direction=(0.0, 2.0))
    backwards = hot_region(X, T, dx, THR, direction=(-1.0, 0.0))
    assert along_y["length_m"] == pytest.approx(along_x["width_m"], rel=1e-12)
    assert along_y["width_m"] == pytest.approx(along_x["length_m"], rel=1e-12)
    assert backwards == pytest.approx(along_x, rel=1e-12)


def _cuboid(n, dx):
    g = [(np.arange(k) + 0.5) * dx for k in n]
    return np.stack(np.meshgrid(g[0], g[1], -g[2], indexing="ij"), -1).reshape(-1, 3)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_linear_field_is_exact(axis):
    """T linear along one axis: the crossing, hence the extent, and the volume are exact."""
    n, dx = (13, 9, 7), 0.1
    X = _cuboid(n, dx)
    size = np.array(n) * dx
    cut = 0.437 * size[axis] * (-1 if axis == 2 else 1)
    T = THR + 2.5 * (X[:, axis] - cut)                    # hot where x_axis > cut
    r = hot_region(X, T, dx, THR, top=0.0)
    hot_span = [size[0], size[1], size[2]]
    hot_span[axis] = size[axis] - cut if axis < 2 else -cut
    assert r["length_m"] == pytest.approx(hot_span[0], rel=1e-13)
    assert r["width_m"] == pytest.approx(hot_span[1], rel=1e-13)
    assert r["depth_m"] == pytest.approx(size[2] if axis < 2 else -cut, rel=1e-13)
    assert r["volume_m3"] == pytest.approx(np.prod(hot_span), rel=1e-13)


def _box_below_plane(s, n, size):
    """Volume of the box [0, size] on the side n . (x - centre) < s: inclusion-exclusion over the
    corners (all n != 0), the independent reference."""
    m = np.abs(n) * size
    a = s + 0.5 * m.sum()
    v = sum((-1) ** sum(c) * max(a - np.dot(m, c), 0.0) ** 3 for c in itertools.product((0, 1), repeat=3))
    return np.prod(size) * v / (6 * np.prod(m))


def test_oblique_linear_field_volume_is_exact():
    n, dx = (12, 10, 8), 0.1
    X = _cuboid(n, dx)
    size = np.array(n) * dx
    g = np.array([1.3, -0.7, 2.1])
    centre = np.array([size[0] / 2, size[1] / 2, -size[2] / 2])
    T = 5.0 + (X - centre) @ g
    for thr in (4.0, 5.3, 6.2):
        r = hot_region(X, T, dx, thr)
        exact = _box_below_plane(5.0 - thr, -g, size)
        assert r["volume_m3"] == pytest.approx(exact, rel=1e-12)


def test_hot_fraction_is_the_exact_cube_plane_volume():
    rng = np.random.default_rng(3)
    n = rng.uniform(0.05, 1.0, (500, 3)) * rng.choice([-1, 1], (500, 3))
    s = rng.uniform(-0.6, 0.6, 500) * np.abs(n).sum(1)
    exact = [_box_below_plane(si, ni, np.ones(3)) for si, ni in zip(s, n)]
    assert np.allclose(hot_fraction(s, n), exact, atol=1e-13, rtol=0)
    # degenerate normals: axis-aligned planes and one in a coordinate plane
    assert np.allclose(hot_fraction(np.array([0.1, -0.2, 0.0, 0.0]),
                                   np.array([[0, 0, 1.0], [0, -1.0, 0], [1e-300, 0, 1.0], [1.0, 1.0, 0]])),
                       [0.6, 0.3, 0.5, 0.5], atol=1e-15)


def test_empty_and_full_regions():
    dx = 0.1
    X = _cuboid((6, 5, 4), dx)
    T = np.linspace(0, 1, len(X))
    empty = hot_region(X, T, dx, 2.0)
    assert empty == {"threshold_K": 2.0, "length_m": 0.0, "width_m": 0.0, "depth_m": 0.0,
                     "volume_m3": 0.0, "particles": 0}
    full = hot_region(X, T + 3.0, dx, 2.0)           # every particle hot: the extents end at the faces
    assert full["particles"] == len(X)
    assert [full[k] for k in ("length_m", "width_m", "depth_m")] == pytest.approx([0.6, 0.5, 0.4], rel=1e-13)
    assert full["volume_m3"] == pytest.approx(0.6 * 0.5 * 0.4, rel=1e-13)


def test_single_hot_particle_fills_its_cell_at_the_edge():
    """A hot particle at the body's corner, its neighbours at the threshold: its cell face at the
    body's edge, the crossing on its neighbours elsewhere."""
    dx = 0.1
    X = _cuboid((4, 4, 4), dx)
    T = np.zeros(len(X))
    corner = np.argmin(np.abs(X - [0.05, 0.05, -0.05]).sum(1))
    T[corner] = 1.0
    r = hot_region(X, T, dx, 0.0)
    assert r["particles"] == 1
    assert [r["length_m"], r["width_m"], r["depth_m"]] == pytest.approx([0.15, 0.15, 0.15], rel=1e-13)


def test_bad_input():
    X = _cuboid((3, 3, 3), 0.1)
    with pytest.raises(ValueError, match="lattice"):
        hot_region(X + [0.01, 0, 0] * (np.arange(len(X)) % 2)[:, None], np.ones(len(X)), 0.1, 0.5)
    with pytest.raises(ValueError, match="direction"):
        hot_region(X, np.ones(len(X)), 0.1, 0.5, direction=(0.0, 0.0))
    with pytest.raises(ValueError, match="temperatures"):
        hot_region(X, np.ones(5), 0.1, 0.5)


# ----------------------------------------------------------------------------- probe history

def _history(times, curve, thr):
    hist = ProbeHistory(probe_line((0, 0, -1e-4), (1e-3, 0, -1e-4), 2), thr)
    for t in times:
        hist.add(t, [curve(t), 0.5 * curve(t)])
    return hist


def test_triangle_history_is_exact_where_linear():
    """T rises at 2e6 K/s to 1000 K at t = 1 ms and falls at 1e6 K/s: the threshold 300 K is crossed
    on the straight flanks, so time above, crossing and cooling rate are exact; the peak is low by
    at most slope * dt / 2 (the kink is between samples)."""
    def tri(t):
        return np.where(t < 1e-3, 1000.0 * t / 1e-3, 1000.0 * (1 - (t - 1e-3) / 1e-3)).clip(0) * 1.0
    dt = 0.07e-3
    times = np.arange(0.0, 2.5e-3, dt)
    s = _history(times, lambda t: float(tri(t)), 300.0).summary()[0]
    t_up, t_down = 0.3e-3, 1e-3 + 0.7e-3
    assert s["time_above_s"] == pytest.approx(t_down - t_up, rel=1e-12)
    assert s["t_cool_s"] == pytest.approx(t_down, rel=1e-12)
    assert s["cooling_rate_K_per_s"] == pytest.approx(1e6, rel=1e-9)
    assert 0 <= 1000.0 - s["peak_K"] <= 2e6 * dt / 2
    assert abs(s["t_peak_s"] - 1e-3) <= dt
    assert s["above_at_end"] is False
    assert (s["x_m"], s["y_m"], s["z_m"]) == (0.0, 0.0, -1e-4)


def _pulse_errors(dt, sigma=1e-3, t0=3e-3, peak=1500.0, thr=600.0):
    """The worst errors over 8 phases of the sampling against the pulse."""
    root = np.sqrt(np.log(peak / thr))
    worst = {}
    for phase in np.arange(8) / 8:
        times = np.arange(0.0, 7e-3, dt) + phase * dt
        s = _history(times, lambda t: peak * np.exp(-((t - t0) / sigma) ** 2), thr).summary()[0]
        e = {"peak": peak - s["peak_K"], "above": abs(s["time_above_s"] - 2 * sigma * root),
             "t_cool": abs(s["t_cool_s"] - (t0 + sigma * root)),
             "rate": abs(s["cooling_rate_K_per_s"] - 2 * thr * root / sigma)}
        worst = {k: max(worst.get(k, -np.inf), v) for k, v in e.items()}
    return worst


def test_gaussian_pulse_history_within_interpolation_bounds():
    """T = 1500 exp(-((t - 3 ms) / 1 ms)^2), threshold 600 K: peak, time above 2 sigma sqrt(ln 2.5),
    crossing and cooling rate 2 thr sqrt(ln 2.5) / sigma are known.  Bounds (T'' <= 2 peak/sigma^2):
    peak low by <= max|T''| dt^2 / 8; the secant slope is T' somewhere in the interval, so the rate
    is off by <= max|T''| dt; crossing times O(dt^2), rate O(dt)."""
    sigma, peak = 1e-3, 1500.0
    d2 = 2 * peak / sigma ** 2
    errs = {dt: _pulse_errors(dt) for dt in (0.2e-3, 0.1e-3, 0.05e-3)}
    for dt, e in errs.items():
        assert -1e-9 <= e["peak"] <= d2 * dt ** 2 / 8
        assert e["rate"] <= d2 * dt
        assert e["t_cool"] <= d2 * dt ** 2 / (8 * 2 * 600 * 0.957 / sigma)   # / |T'| at the crossing
    coarse, fine = errs[0.2e-3], errs[0.05e-3]
    assert np.log2(coarse["above"] / fine["above"]) / 2 > 1.8      # measured 2.0
    assert np.log2(coarse["t_cool"] / fine["t_cool"]) / 2 > 1.8    # measured 2.0
    assert np.log2(coarse["rate"] / fine["rate"]) / 2 > 0.9        # measured 1.04


def test_history_rows_and_edge_cases():
    hist = ProbeHistory(np.zeros((2, 3)), 1.0)
    assert hist.summary()[0]["peak_K"] is None
    hist.add(0.0, [0.0, 2.0])
    hist.add(1.0, [3.0, 2.0])
    assert hist.header() == ["t_s", "T0_K", "T1_K"]
    assert hist.rows() == [(0.0, 0.0, 2.0), (1.0, 3.0, 2.0)]
    s0, s1 = hist.summary()
    assert s0["time_above_s"] == pytest.approx(2 / 3) and s0["cooling_rate_K_per_s"] is None
    assert s0["above_at_end"] and s1["time_above_s"] == 1.0 and s1["t_cool_s"] is None
    with pytest.raises(ValueError, match="follow"):
        hist.add(1.0, [0.0, 0.0])
    with pytest.raises(ValueError, match="probes"):
        hist.add(2.0, [0.0])


def test_probe_line():
    p = probe_line((0, 0, 0), (1, 2, -3), 5)
    assert p.shape == (5, 3) and np.allclose(p[[0, -1]], [[0, 0, 0], [1, 2, -3]]) and np.allclose(p[2], [0.5, 1, -1.5])
    assert np.allclose(probe_line((1, 1, 1), (2, 2, 2), 1), [[1, 1, 1]])
    with pytest.raises(ValueError):
        probe_line((0, 0, 0), (1, 0, 0), 0)


# ---------------------------------------------------------------------------- interpolator

DX, H = 1e-5, 1.5e-5                     # h = 1.5 dx, the default plain-SPH smoothing length
GRAD = np.array([2.0e6, -1.0e6, 0.5e6])  # K/m


def _block(n=16):
    g = (np.arange(n) + 0.5) * DX
    return np.stack(np.meshgrid(g, g, -g, indexing="ij"), -1).reshape(-1, 3)


def _linear(P):
    return 300.0 + P @ GRAD


def _probe_sets(n=16, k=60, seed=1):
    """Random probes in a block of n^3 cells: in the interior, on the top surface, in the top
    particle layer, 0.5 dx above the surface, on the top and vertical edges, at and near corners."""
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: rng.uniform(lo, hi, k) * DX        # noqa: E731
    zero, side = np.zeros(k), np.full(k, n * DX)
    corners = np.array(list(itertools.product((0, n), (0, n), (0, -n)))) * DX
    return {
        "interior": np.column_stack([u(4, n - 4), u(4, n - 4), -u(4, n - 4)]),
        "surface": np.column_stack([u(4, n - 4), u(4, n - 4), zero]),
        "top layer": np.column_stack([u(4, n - 4), u(4, n - 4), zero - 0.5 * DX]),
        "above": np.column_stack([u(4, n - 4), u(4, n - 4), zero + 0.5 * DX]),
        "top edge": np.vstack([np.column_stack([zero, u(0, n), zero]), np.column_stack([u(0, n), side, zero])]),
        "vertical edge": np.column_stack([side, zero, -u(0, n)]),
        "corner": np.vstack([corners, corners + rng.uniform(-0.5, 0.5, corners.shape) * DX]),
    }


def test_interpolator_linear_field_exact_everywhere():
    """Linear MLS reproduces a linear field to round-off at any probe with a non-degenerate
    neighbourhood: interior, surface, just above it, edges, corners (measured <= 2e-14 relative);
    the effective weights W sum to 1 and have no first moment."""
    X = _block()
    for name, P in _probe_sets().items():
        I = ProbeInterpolator(X, H, P)
        assert not I.fallback.any(), name
        assert I.rcond.min() > 5e-3, name                  # measured 0.0095 (0.5 dx outside a corner)
        err = np.abs(I.values(_linear(X)) - _linear(P)) / _linear(P)
        assert err.max() <= 1e-13, (name, err.max())
        assert np.allclose(I.values(np.full(len(X), 7.0)), 7.0, rtol=1e-13, atol=0), name
        assert np.allclose(np.asarray(I.W.sum(axis=1)).ravel(), 1.0, rtol=1e-13, atol=0), name
        assert np.abs(I.W @ X - P).max() <= 1e-12 * H, name


def test_interpolator_quadratic_field_is_second_order():
    """T = 300 + G z + a z^2 with a steep depth gradient G: at the top surface the error is a h^2 C,
    C = 0.34 at h = 1.5 dx (0.27 in the interior, 0.022 in the top particle layer, 0.89 at 0.5 dx
    above the surface), with no O(h) term: Shepard read 0.45 h deep there, an error G 0.45 h =
    6.75 K here against 0.0077 K.  A general quadratic at surface, edge and corner probes: 4.00 times smaller
    per halving of dx (and h = 1.5 dx)."""
    X = _block()
    G, a = 1e6, -1e8                                     # K/m, K/m^2
    sets = _probe_sets()
    for name, C in (("interior", 0.267), ("top layer", 0.022), ("surface", 0.342), ("above", 0.889)):
        P = sets[name]
        I = ProbeInterpolator(X, H, P)
        err = I.values(300 + G * X[:, 2] + a * X[:, 2] ** 2) - (300 + G * P[:, 2] + a * P[:, 2] ** 2)
        assert np.allclose(np.abs(err) / (abs(a) * H ** 2), C, rtol=0, atol=2e-3), (name, err)
        if name == "surface":
            assert np.abs(err).max() < 2e-3 * G * 0.45 * H      # the O(h) bias of Shepard is gone
    Hm = np.array([[1.0, 0.3, -0.2], [0.3, -0.5, 0.4], [-0.2, 0.4, 2.0]]) * 1e10
    size = 16 * DX
    centre = np.array([0.5, 0.5, -0.5]) * size

    def quad(P):
        d = P - centre
        return 300 + d @ GRAD + 0.5 * np.einsum("ni,ij,nj->n", d, Hm, d)

    errs = []
    for n in (8, 16, 32):                                # the probes at the same lattice phase
        dx = size / n
        g = (np.arange(n) + 0.5) * dx
        Xn = np.stack(np.meshgrid(g, g, -g, indexing="ij"), -1).reshape(-1, 3)
        P = np.array([[0.5, 0.5, 0.0], [0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [1.0, 0.0, -0.5], [0.5, 0.5, -0.5]]) * size \
            + np.array([[0.13, -0.21, 0.0], [0, 0, 0], [0, 0.3, 0], [0, 0, -0.4], [0.1, 0.2, 0.3]]) * dx
        I = ProbeInterpolator(Xn, 1.5 * dx, P)
        errs.append(np.abs(I.values(quad(Xn)) - quad(P)))
        assert errs[-1].max() <= 0.33 * (1.5 * dx) ** 2 * np.abs(Hm).max()     # measured 0.317 (an edge)
    assert np.allclose(errs[0] / errs[1], 4.0, rtol=1e-3) and np.allclose(errs[1] / errs[2], 4.0, rtol=1e-3)


def test_interpolator_falls_back_to_shepard_when_degenerate():
    """Above the body the neighbourhood thins to the top particle layer alone (a plane): from
    1.45 dx up (h = 1.5 dx) the probe uses Shepard weights, reads the field at their centroid, and
    says so in ``fallback``; below that the extrapolation stays exact.  Fewer than 4 particles or
    4 in a plane: Shepard; 4 not in a plane: exact."""
    X = _block()
    z = np.arange(0.0, 2.45, 0.05) * DX
    P = np.column_stack([np.full(z.size, 8.3 * DX), np.full(z.size, 7.9 * DX), z])
    I = ProbeInterpolator(X, H, P)
    assert np.array_equal(I.fallback, z >= 1.449 * DX)
    fb = I.fallback
    assert (I.rcond[~fb] >= 1e-8).all() and (I.rcond[fb] < 1e-8).all()
    T = I.values(_linear(X))
    assert np.allclose(T[~fb], _linear(P[~fb]), rtol=1e-10, atol=0)         # measured 1.3e-11 at 1.4 dx
    assert np.allclose(I.values(np.ones(len(X)))[~fb], 1.0, rtol=1e-10, atol=0)
    w = wendland_c2(np.linalg.norm(P[fb][:, None, :] - X[None, :, :], axis=2), H)
    centroid = (w @ X) / w.sum(axis=1, keepdims=True)
    assert np.allclose(T[fb], _linear(centroid), rtol=1e-13, atol=0)
    assert np.allclose(I.values(np.ones(len(X)))[fb], 1.0, rtol=1e-13, atol=0)
    assert np.allclose(centroid[:, 2], -0.5 * DX, rtol=1e-12)              # the top layer's depth

    p = np.array([[0.3, 0.2, 0.4]]) * DX
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]) * DX
    for pts, falls in ((flat[:3], True), (flat, True), (np.vstack([flat[:3], [[0, 0, DX]]]), False)):
        I = ProbeInterpolator(pts, H, p)
        assert I.fallback[0] == falls and I.neighbours[0] == len(pts)
        if not falls:
            assert I.values(_linear(pts))[0] == pytest.approx(_linear(p)[0], rel=1e-13)


def test_probe_outside_the_body_is_an_error():
    X = _block(6)
    P = np.array([[3, 3, -3], [3, 3, 2.6], [3, 3, -2]]) * DX     # the second is 2.6 cells above the top
    with pytest.raises(ValueError, match=r"probe 1 at \(3e-05, 3e-05, 2.6e-05\) m is outside the body"):
        ProbeInterpolator(X, H, P)
    ProbeInterpolator(X, H, P[[0, 2]])
    with pytest.raises(ValueError, match="temperatures"):
        ProbeInterpolator(X, H, P[[0, 2]]).values(np.ones(3))


@pytest.mark.skipif(not MPIEXEC.exists(), reason="no mpiexec next to the interpreter")
def test_interpolator_across_two_ranks_equals_one():
    """Each rank holds half the particles (a slab each, one with no particle near some probes): the
    moments are allreduced, so both ranks take the same weights (and the same fallbacks) as one
    process and the allreduced values equal the one-process ones to 1e-13, at interior, surface,
    corner, edge and fallback probes; a linear field stays exact; a probe outside raises on both
    ranks."""
    script = textwrap.dedent("""
        import numpy as np
        from mpi4py import MPI
        from sphpetsc.process_outputs import ProbeInterpolator, probe_line
        comm = MPI.COMM_WORLD
        dx, h = 1e-5, 1.5e-5
        g = (np.arange(10) + 0.5) * dx
        X = np.stack(np.meshgrid(g, g, -g, indexing="ij"), -1).reshape(-1, 3)
        T = 300 + 1e6 * X[:, 0] ** 2 / dx + 3e6 * X[:, 2]
        lin = lambda P: 300 + P @ np.array([2e6, -1e6, 5e5])
        P = np.vstack([probe_line((0.2 * dx, 5 * dx, -dx), (9.8 * dx, 4 * dx, -6 * dx), 7),
                       probe_line((0.0, 3.3 * dx, 0.0), (10 * dx, 6.1 * dx, 0.0), 6),      # the top surface
                       [[0, 0, 0], [10 * dx, 10 * dx, -10 * dx], [5 * dx, 0, 0], [4.9 * dx, 5.2 * dx, 2 * dx]]])
        mine = (X[:, 0] < 5 * dx) == (comm.rank == 0)
        I = ProbeInterpolator(X[mine], h, P, comm=comm)
        S = ProbeInterpolator(X, h, P)
        both, serial = I.values(T[mine]), S.values(T)
        assert np.allclose(both, serial, rtol=1e-13, atol=0), (both, serial)
        assert np.array_equal(I.fallback, S.fallback) and I.fallback.tolist() == [False] * 16 + [True]
        assert np.allclose(I.values(lin(X[mine]))[:16], lin(P[:16]), rtol=1e-13, atol=0)
        assert I.W.shape == (17, mine.sum())
        try:
            ProbeInterpolator(X[mine], h, np.vstack([P, [[5 * dx, 5 * dx, 5 * dx]]]), comm=comm)
        except ValueError as e:
            assert "probe 17" in str(e)
        else:
            raise AssertionError("no error")
        done = comm.allreduce(1)
        if comm.rank == 0:
            print("ok", done)
    """)
    proc = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-c", script], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.split() == ["ok", "2"]


def test_history_without_a_threshold_reports_peaks_only():
    from sphpetsc.process_outputs import ProbeHistory
    h = ProbeHistory([[0.0, 0.0, 0.0]], None)
    for t, v in ((0.0, 0.0), (1.0, 3.0), (2.0, 1.0)):
        h.add(t, [v])
    row, = h.summary()
    assert row["peak_K"] == 3.0 and row["t_peak_s"] == 1.0
    assert row["time_above_s"] is None and row["cooling_rate_K_per_s"] is None
