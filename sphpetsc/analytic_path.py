"""Path-exact analytic oracle: the semi-infinite body (SPEC section 3: adiabatic surface, one
material, beam along -z of constant radius w0) heated along any scan path (path.py): contiguous
segments, each moving the spot centre at constant velocity with constant power.

Formula.  With s = 4 D (t - t') / w0^2 (t' the emission time), tau = 4 D t / w0^2,
(chi, xi) = (x, y) / w0, zeta = alpha z (depth), g = alpha w0 / 2 and (chi_c, xi_c)(s) the spot
centre at t' = t - s w0^2 / (4 D), in units of w0:

    T = alpha / (8 pi k) int_0^tau eta P(t') / (1 + s)
          exp(-((chi - chi_c(s))^2 + (xi - xi_c(s))^2) / (1 + s)) B(s) ds,
    B(s) = exp(g^2 s) [exp(-zeta) erfc(g sqrt(s) - zeta / (2 g sqrt(s)))
                       + exp(zeta) erfc(g sqrt(s) + zeta / (2 g sqrt(s)))],

B evaluated with erfcx as in analytic.py (analytic._integrand with no lateral part gives
2 sqrt(s) B / (1 + s), the integrand in u = sqrt(s)).  For one segment from the origin along +x
at speed v, chi_c = nu (tau - s) with nu = v w0 / (4 D): SPEC section 3's integrand with the
same prefactor, so the two must (and do) agree.  P is the segment's power (0 outside the
segments) times eta; emission times before t = 0 are not part of the problem (the body is at
ambient at t = 0), so t' runs over [0, t].

Quadrature.  The lit segments' parts inside [0, t] are the pieces (split at every segment end,
in s; unlit ones dropped), on each of which the centre is linear in s and the integrand smooth.
Each piece is integrated in analytic.py's graded variable theta = asinh(u / w), u = sqrt(s),
w = min(zeta, 1) / (2 g) (1 / (2 g) below zeta = 1e-5): the substitution removes the sqrt(s)
behaviour at s = 0, and the nodes are graded geometrically towards s = 0 down to the depth
factor's scale w; for old history (s >> w^2) a panel in theta is a fixed ratio in s, so a long past
needs few panels.  Panels, 16 Gauss-Legendre nodes each:
  * n0 = ceil(length in theta / 1) uniform panels in theta,
  * each cut into the fewest equal parts over which the spot travels at most one kernel width
    w0 sqrt(1 + s) (the lateral Gaussian's change in the recent past of a moving piece).
Level L has 2^L times the panels (both criteria halved; every level is a strictly finer rule).
The rule depends only on the path and the depth, not on (x, y): per depth it is a table of nodes
(1 / (1 + s_j), centre c_j, weight W_j = power x depth factor x Jacobian x weight), and a point
costs one exp a node, I = sum_j W_j exp(-|(chi, xi) - c_j|^2 / (1 + s_j)); points are grouped by
depth and evaluated vectorised.  Each point is taken through levels 0, 1, ... until two
successive levels agree to ``rtol`` (relative; absolute 1e-300 near the underflow limit); a point
still unconverged at ``max_level`` (9) is returned with its last value and an
analytic.AnalyticQuadratureWarning (test_unconverged_points_warn).  The placement makes the
doubling cheap, the doubling decides: on the raster below at rtol = 1e-9 every point converges
at level 1; without the travel cut it needs more levels (1.7 s instead of 1.1 s, 10^4 depths).
(A first version counted panels as ceil(length * 2^L), which is 1 at two levels for a short
piece: the two estimates were identical and "agreed", 5e-6 off for a far point; fixed.)

Measured accuracy (default rtol = 1e-9; the tests' bounds are 1e-8 and 1e-10):
  * against analytic.temperature, one static or constant-velocity segment from the origin
    (test_static_spot_matches_closed_form, test_moving_spot_matches_closed_form: tau 0.05 to 8,
    nu 0.5 to 25, surface and depth, on and off axis, ahead of and behind the spot): worst
    2.2e-13 static, 1.3e-12 moving; on 16000 random points (tau 0.01 to 8, nu 0 to 100,
    zeta 0 to 10, |xi| <= 5, chi from 8 w0 behind the start to 8 w0 ahead of the spot) worst
    1.2e-12, median 1.3e-15; for g = 0.05 to 1e4 worst 6e-12 (analytic.py's own error level);
  * against a brute-force scipy quad over t' with the integrand written with erfc
    (test_matches_brute_force_quad_on_a_path_with_turn_jump_dwell_and_power_change: a turn, a
    laser-off jump, a dwell, power changes): 2.1e-14 on its 144 points; on 2000 random paths
    (1 to 11 segments, random directions, nu up to 100, unlit and dwell segments, three powers)
    at 18500 points where quad's own error estimate is below 1e-11: worst 5.1e-12; on the
    5-track raster at 13500 random points (9 times, during a jump, the dwell and after the end,
    zeta 0 to 6): worst 7.4e-13;
  * splitting a segment, the sum of the two halves (test_splitting_a_segment_changes_nothing,
    test_path_is_the_sum_of_its_halves): 1.8e-15; time shift (test_time_shift): 1.3e-14;
  * long after the laser is off, T at the track tends to the instantaneous point source of the
    absorbed energy on the adiabatic surface, the difference falling as 1/dt (-9.0e-4 at 1 s,
    -9.0e-5 at 10 s; test_decays_to_the_point_source_after_the_laser_is_off); all powers 0
    give exactly 0.

Measured speed (2-core machine): 10^4 points at the end of the 30-segment, 5-track raster of
benchmarks/performance/raster_case.py (40e-6 m tracks at 0.16 m/s, 20e-6 m hatch, laser-off jumps at
1 m/s, a 1e-4 s dwell): 0.13 s for 16 depths (benchmarks.performance.time_limits' analytic_raster,
limit 20 s, results/time_limits.md).  The depth factor is evaluated once per distinct depth,
so points that share few depths cost several times more.

Limitations: a flat top heated by a beam along -z of constant radius (no caustic w(z), no finite
body or walls; only the segments' lateral x, y are used); one time t per call; the cost grows
with the number of lit pieces and, on fast pieces, with 2 nu (sqrt(1 + s_hi) - sqrt(1 + s_lo))
panels even where the old track is far from every point (no lateral window as in analytic.py);
values below ~1e-291 come from subnormal integrands and have an absolute error ~1e-300.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .analytic import (_ABS_FLOOR, _GL_W, _GL_X, _ZETA_GRADING_MIN, AnalyticQuadratureWarning,
                       _integrand)

_T_STEP = 1.0          # level 0: panel width in the graded variable theta = asinh(sqrt(s) / w)
_TRAVEL = 1.0          # level 0: spot travel a panel, in kernel widths w0 sqrt(1 + s)
_MAX_LEVEL = 9         # panels x 2^level; level 9 = 512 times level 0
_NODE_BUDGET = 1 << 21  # table entries per vectorised evaluation (16 MB a temporary)
_POINT_BATCH = 4096    # points evaluated together (sharing the node tables of their depths)
_DEPTH_BATCH = 512     # distinct depths a batch (a table row each)


def _lit_pieces(segments, t, kappa, w0, eta):
    """The lit parts of the path with emission times t' in [0, t], in s = kappa (t - t').

    Rows (s_lo, s_hi, eta P, cx, cy, dcx, dcy): the spot centre at s is (cx, cy) + (s - s_lo)
    (dcx, dcy), in units of w0 (cx, cy at s_lo, the piece's latest emission time)."""
    rows = []
    for seg in segments:
        ta, tb = max(float(seg.t0), 0.0), min(float(seg.t1), t)
        if not (seg.power > 0 and tb > ta):
            continue
        dur = float(seg.t1) - float(seg.t0)
        dx, dy = float(seg.x1[0]) - float(seg.x0[0]), float(seg.x1[1]) - float(seg.x0[1])
        f = (tb - float(seg.t0)) / dur
        rows.append((kappa * (t - tb), kappa * (t - ta), eta * float(seg.power),
                     (float(seg.x0[0]) + f * dx) / w0, (float(seg.x0[1]) + f * dy) / w0,
                     -dx / (dur * kappa * w0), -dy / (dur * kappa * w0)))
    return np.array(rows, dtype=float).reshape(-1, 7)


def _unit_rule(ta, tb, w, speed, level):
    """Gauss-Legendre nodes q and weights wq on [0, 1] for theta = ta + (tb - ta) q, shared by the
    depths of a batch (ta, tb, w: arrays over them).

    n = 2^level n0 uniform panels in theta, n0 the fewest of width <= _T_STEP (the grading towards
    s = 0; every level halves them, so two levels never give the same rule), each cut
    into m equal parts so that the spot travels at most _TRAVEL / 2^level kernel widths
    sqrt(1 + s) a part (the lateral Gaussian's change); n, m: the largest any depth needs."""
    n = max(1, math.ceil(float(np.max(tb - ta)) / _T_STEP)) * 2 ** level
    edges = ta[:, None] + (tb - ta)[:, None] * np.linspace(0.0, 1.0, n + 1)[None, :]
    s = (w[:, None] * np.sinh(edges)) ** 2
    travel = speed * np.diff(s, axis=1) / np.sqrt(1.0 + s[:, :-1])
    m = np.maximum(1, np.ceil(travel.max(axis=0) * 2 ** level / _TRAVEL)).astype(int)
    panel = np.repeat(np.arange(n), m)
    part = np.arange(panel.size) - np.repeat(np.cumsum(m) - m, m)
    width = 1.0 / (n * m[panel])
    left = panel / n + part * width
    half = 0.5 * width[:, None]
    q = (left[:, None] + half * (1.0 + _GL_X[None, :])).ravel()
    return q, (half * _GL_W[None, :]).ravel()


def _tables(pieces, zeta, g, level):
    """Node tables (a, cx, cy, W), each (len(zeta), nodes), of the quadrature

        I(chi, xi) = sum_j W_j exp(-((chi - cx_j)^2 + (xi - cy_j)^2) a_j)

    for the depths zeta (1-D): a = 1 / (1 + s), (cx, cy) the spot centre at emission, W the
    power times the depth factor (analytic._integrand with no lateral part: 2 u B / (1 + s))
    times the Jacobian of u = w sinh(theta) and the weight."""
    w = np.where(zeta < _ZETA_GRADING_MIN, 1.0, np.minimum(zeta, 1.0)) / (2.0 * g)
    zcol, wcol = zeta[:, None], w[:, None]
    out = [[], [], [], []]
    for s_lo, s_hi, power, cx, cy, dcx, dcy in pieces:
        ta = np.arcsinh(math.sqrt(s_lo) / w)
        tb = np.arcsinh(math.sqrt(s_hi) / w)
        q, wq = _unit_rule(ta, tb, w, math.hypot(dcx, dcy), level)
        theta = ta[:, None] + (tb - ta)[:, None] * q[None, :]
        u = wcol * np.sinh(theta)
        s = u * u
        depth = _integrand(u, 0.0, 0.0, zcol, 0.0, 0.0, g)
        out[0].append(1.0 / (1.0 + s))
        out[1].append(cx + (s - s_lo) * dcx)
        out[2].append(cy + (s - s_lo) * dcy)
        out[3].append(power * depth * (wcol * np.cosh(theta)) * ((tb - ta)[:, None] * wq[None, :]))
    return [np.concatenate(v, axis=1) for v in out]


def _sum(chi, xi, tables, rows):
    """I at the points (chi, xi) (1-D) with the tables' rows ``rows`` (one per point; None: the
    tables have one row, shared), in slices of at most _NODE_BUDGET values."""
    a, cx, cy, W = tables
    out = np.empty(chi.size)
    step = max(1, _NODE_BUDGET // a.shape[1])
    for k in range(0, chi.size, step):
        m = slice(k, k + step)
        tab = [v if rows is None else v[rows[m]] for v in (a, cx, cy, W)]
        d2 = (chi[m, None] - tab[1]) ** 2 + (xi[m, None] - tab[2]) ** 2
        out[m] = (tab[3] * np.exp(-d2 * tab[0])).sum(axis=1)
    return out


def _estimate(chi, xi, zeta, pieces, g, level):
    """I at the points (1-D arrays) on the level-``level`` rule: one table row per depth, the
    depths in groups of at most _NODE_BUDGET table entries."""
    order = np.argsort(zeta, kind="stable")
    zu, first = np.unique(zeta[order], return_index=True)
    bounds = np.r_[first, zeta.size]
    probe = _tables(pieces, zu[:1], g, level)
    per = max(1, _NODE_BUDGET // probe[0].shape[1])
    out = np.empty(zeta.size)
    for j in range(0, zu.size, per):
        group = zu[j:j + per]
        pts = order[bounds[j]:bounds[min(j + per, zu.size)]]
        tables = probe if group.size == 1 and j == 0 else _tables(pieces, group, g, level)
        rows = None if group.size == 1 else np.searchsorted(group, zeta[pts])
        out[pts] = _sum(chi[pts], xi[pts], tables, rows)
    return out


def _converge(chi, xi, zeta, pieces, g, rtol, max_level):
    """Level doubling for one batch of points: each point until two successive levels agree to
    rtol (absolute 1e-300).  Returns the values, the count of points unconverged at max_level
    and their largest estimated relative error."""
    out = np.zeros(chi.size)
    idx = np.arange(chi.size)
    prev = _estimate(chi, xi, zeta, pieces, g, 0)
    level = 0
    while True:
        level += 1
        cur = _estimate(chi[idx], xi[idx], zeta[idx], pieces, g, level)
        done = np.abs(cur - prev) <= np.maximum(rtol * np.abs(cur), _ABS_FLOOR)
        out[idx] = cur
        if level >= max_level or done.all():
            bad = ~done
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.abs(cur[bad] - prev[bad]) / np.abs(cur[bad])
            err = np.where(np.isnan(err), np.inf, err)
            return out, int(bad.sum()), float(err.max(initial=0.0))
        idx, prev = idx[~done], cur[~done]


def _batches(zeta):
    """Indices of the points in batches of at most _POINT_BATCH points and _DEPTH_BATCH distinct
    depths (each depth has its own row of node tables), the depths sorted."""
    order = np.argsort(zeta, kind="stable")
    zs = zeta[order]
    group = np.cumsum(np.r_[True, zs[1:] != zs[:-1]]) - 1
    start = 0
    while start < order.size:
        end = min(start + _POINT_BATCH, order.size,
                  int(np.searchsorted(group, group[start] + _DEPTH_BATCH)))
        yield order[start:end]
        start = end


def _path_integral(chi, xi, zeta, pieces, *, g, rtol, max_level):
    """The sum over the lit pieces of int eta P kernel ds (the module docstring) at the points
    (chi, xi, zeta) (1-D arrays), ``pieces`` from _lit_pieces.  Warns
    (AnalyticQuadratureWarning) when points are left unconverged at max_level."""
    out = np.zeros(chi.size)
    if pieces.shape[0] == 0 or chi.size == 0:
        return out
    failed, worst = 0, 0.0
    for idx in _batches(zeta):
        out[idx], bad, err = _converge(chi[idx], xi[idx], zeta[idx], pieces, g, rtol, max_level)
        failed, worst = failed + bad, max(worst, err)
    if failed:
        warnings.warn(f"analytic path quadrature: {failed} of {chi.size} points did not reach "
                      f"rtol={rtol:g} within max_level={max_level}; largest estimated relative "
                      f"error {worst:.3g}", AnalyticQuadratureWarning, stacklevel=3)
    return out


def temperature_path(x, y, z, t, segments, *, w0, alpha, k, rho, cp, eta=1.0, rtol=1e-9,
                     max_level=_MAX_LEVEL):
    """Temperature rise [K] at scene-frame lateral points (x, y) [m], depth z >= 0 below the
    surface [m] (broadcast arrays), at one time t [s], of a semi-infinite body heated along the
    path ``segments`` (a path.ScanPath or a sequence of path.Segment; a segment's power is the
    beam's, eta of it is absorbed).  Emission times before t = 0 (the body at ambient) are
    ignored, as are unlit segments.  Each point is refined until two successive quadrature
    levels agree to ``rtol``; points unconverged at ``max_level`` warn
    (analytic.AnalyticQuadratureWarning).  The module docstring states the formula, the
    quadrature and the measured accuracy and speed."""
    segments = tuple(getattr(segments, "segments", segments))
    x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, z)))
    if np.any(z < 0):
        raise ValueError("depth z must be >= 0 (below the surface)")
    t = float(t)
    out = np.zeros(x.shape)
    if not t > 0:
        return out
    kappa = 4.0 * k / (rho * cp) / w0 ** 2          # s = kappa (t - t')
    pieces = _lit_pieces(segments, t, kappa, w0, float(eta))
    integral = _path_integral((x / w0).ravel(), (y / w0).ravel(), (alpha * z).ravel(), pieces,
                              g=alpha * w0 / 2.0, rtol=rtol, max_level=max_level)
    return alpha / (8.0 * np.pi * k) * integral.reshape(x.shape)
