"""The power a powder bed (a substrate box with spheres on it) absorbs from beams along -z, ray by
ray on the exact geometry: the independent reference the lattice deposition is judged by.

It shares no code with the solver: it imports numpy and scipy only (a ScanPath is used through
its methods ``pieces``, ``centre`` and ``power``; a powder.Packing through ``centres``,
``solid_radii`` and ``substrate``).

Geometry.  The solid is the union of the spheres (centres c_j, radii R_j: the solid radii, necks
included) and the axis-aligned box ``box = (xmin, xmax, ymin, ymax, zmin, zmax)`` (the substrate;
None: none), optionally clipped to a vertical ``column`` (xmin, xmax, ymin, ymax), as
powder.Packing.inside clips the body to its footprint.  A vertical ray at (x, y) meets sphere j
on [cz_j - s_j, cz_j + s_j], s_j = sqrt(R_j^2 - rho_j^2) (rho_j its lateral distance from c_j),
and the box on [zmin, zmax] over its top.  The light meets solid, leaves it, crosses a gap and may
meet the next sphere; Beer-Lambert absorption acts along the solid only, so the ray keeps
exp(-alpha L) of its power, L(x, y) = the length of the union of its intervals (the necks of
sintered spheres and the parts of spheres sunk in the box counted once).  ``chord_lengths``
computes L exactly: the (ray, sphere) pairs from a hash grid on the spheres' (x, y) (cells of the
largest radius), the union of each ray's intervals by one sort and a running maximum of the
interval ends; an isolated interval counts its own 2 s_j, bit for bit.  1e6 rays on 1000 spheres:
~1.2 s.

Beam (SPEC 2, constant radius w0): G = exp(-r^2/w0^2) / (pi w0^2) about the spot centre (xc, yc);
the fraction of eta P absorbed is F = int G (1 - exp(-alpha L)) dx dy.  As in absorption.py it is
split into the bare box and the spheres' excess,

    F = F_rect (1 - e^{-alpha H}) + int G (e^{-alpha L_box} - e^{-alpha L}) dx dy,

F_rect the Gaussian's mass on the box's top (erf differences, exact), H = zmax - zmin, L_box = H over
the box's top and 0 elsewhere.  The excess vanishes outside the spheres' footprints, so only they
are integrated, within |x - xc|, |y - yc| <= 5 w0 (beyond: < 3e-12 of the beam).

Quadrature of the excess.  L is not smooth: it has a square root at each silhouette (s_j -> 0), a
kink where two interval ends cross (the ray passes through the circle where two spheres' surfaces
meet, or where a sphere meets a box face z = zmin, zmax) and jumps at the box's edges; with alpha
infinite the integrand is the footprints' indicator, so a plain ray grid converges erratically (as
lattice points fill a disk, ~h^1.5) and Gauss over the plane not at all.  Between those curves the
integrand is analytic, and every curve is known in closed form, so:

* Strips and lines.  The window is cut into strips in y about 1.5 R_max high (their edges moved,
  within a quarter strip, away from the curves' vertical tangents), each strip into lines
  x = const; on each line the y of every curve crossing it is known (a silhouette circle, a
  sphere/face circle, the projection of two spheres' meeting circle: an ellipse, or a segment when
  they sit at one height, the strip's edges, which include the box's y-edges), so the line splits
  into pieces on which the integrand is analytic up to square roots at their ends.  Only pieces
  inside a footprint are integrated.
* Pieces.  Each [a, b] is mapped by y = a + (b - a) sin^2(pi u / 2), which turns a square root at
  either end into an analytic function of u, and integrated by composite 8-node Gauss-Legendre in
  u on panels at most h wide in y, h = 8 min(w0, min R_j) / rays: ``rays`` nodes across the smaller
  of w0 and the smallest sphere.
* The lines.  The integral over x of each strip is the same rule on the intervals between the x
  where the curves have vertical tangents inside the strip, cross each other (two circles) or
  cross the strip's edges, and the box's x-edges.  Crossings involving an ellipse are not break
  points: the x-integrand is C1 there, which is what limits the observed order.
* Finite alpha.  Across a silhouette 1 - e^{-alpha L} rises in a layer ~1/(alpha^2 R) wide; in u it
  is e^{-beta u}-like, beta = pi alpha sqrt(2 R_max (b - a)).  Where the light reaching the layer
  is not negligible (e^{-alpha L} > 1e-10 at the end: a silhouette hidden in another sphere or over
  a thick substrate has none), the end panel is graded geometrically (ratio 4, at most 10 levels)
  until beta times its width is below 4, where 8-node Gauss is good to ~1e-9 on it.

Accuracy, measured by doubling ``rays`` (tests/test_absorption_spheres.py and the study behind the
numbers here): on the powder-cluster case (7 spheres of radius 2 w0 with 5 % necks on a 2 w0
substrate; alpha = 2e4 and 2e5 1/m; beam on the middle sphere, a neck, the rim) the relative change
from the default rays = 16 to 32 is <= 4e-10 (8 to 16: <= 2e-9; 4 to 8: <= 3e-7), ~0.05-0.15 s a
fraction (1e4-1e5 rays).  On a tilted, polydisperse 7-sphere cluster sunk in a thin substrate
(w0 = 0.3 ... 3 R, alpha R = 0.3 ... 300 and infinite, 45 beam positions) the error against
rays = 64 is <= 1.3e-9 at the default, <= 6e-8 at 8, ~0.2 s.  Closed forms (one sphere under any
beam, a weakly absorbing sphere over the substrate) are met to 1e-11, absorption.py's hemisphere
on its base to 2e-9, a brute-force ray grid to its own error (1e-7 at 4000^2 rays).  The cost
grows with the curves in the window: a beam of w0 = R on a two-layer bed (~130 spheres in its
window) takes ~2e6 rays, ~3 s; w0 = 2.5 R (~540 spheres) ~1.3e7 rays, ~20 s.

Power, W: eta times the path's power times the fraction, averaged over [t0, t1] by Gauss-Legendre
in time on each lit piece of the path between segment ends (8 nodes on panels over which the spot
travels at most w0 / 2: the fraction, the Gaussian's convolution with the absorptance, is analytic
on the scale w0) and one node on a piece whose spot does not move (exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import erf

DEFAULT_RAYS = 16            # quadrature nodes across min(w0, smallest radius), in x and in y
_GL8 = np.polynomial.legendre.leggauss(8)
_WINDOW = 5.0                # the beam is integrated over |x - xc|, |y - yc| <= 5 w0
_STRIP = 1.5                 # the window is cut into strips in y about 1.5 (largest radius) high
_GRADE = 4.0                 # ratio of the graded end panels
_GRADE_FROM = 4.0            # grade an end where beta exceeds 4 / (its panel in u)
_LAYER_CUT = 1e-10           # no grading where the light reaching the layer is below 1e-10
_MAX_GRADE = 10              # at most 10 graded panels at each end of a piece
_TIME_PANEL = 0.5            # the spot travels at most this many w0 per time panel
_CHUNK = 250_000             # rays per batch in chord_lengths
_PIECES = 50_000             # pieces (lines' analytic intervals) per batch of rays


# ---------------------------------------------------------------------------------------------
# Geometry: rays against spheres and the box

def _as_spheres(centres, radii):
    c = np.asarray(centres, dtype=float).reshape(-1, 3)
    r = np.asarray(radii, dtype=float).reshape(-1)
    if len(c) != len(r):
        raise ValueError(f"absorption_spheres: {len(c)} centres but {len(r)} radii")
    if np.any(r < 0) or not np.all(np.isfinite(r)) or not np.all(np.isfinite(c)):
        raise ValueError("absorption_spheres: radii must be finite and >= 0, centres finite")
    keep = r > 0
    return c[keep], r[keep]


def _as_box(box):
    if box is None:
        return None
    b = tuple(float(v) for v in box)
    if len(b) != 6 or not (b[0] < b[1] and b[2] < b[3] and b[4] < b[5]):
        raise ValueError(f"absorption_spheres: box must be (xmin, xmax, ymin, ymax, zmin, zmax) with "
                         f"min < max, got {box!r}")
    return b


def _footprint_pairs(x, y, cxy, r):
    """(ray, sphere) index pairs with the ray strictly inside the sphere's footprint, and rho^2.
    A hash grid on the spheres: cells of side max(r); a sphere is listed in every cell its
    footprint's bounding box touches (at most 3 x 3), a ray looks in its own cell."""
    m, n = len(r), len(x)
    if m == 0 or n == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    cell = float(r.max())
    pad = 1e-12 * cell + 1e-12 * float(np.abs(cxy).max())
    ox, oy = float(cxy[:, 0].min()) - 2 * cell, float(cxy[:, 1].min()) - 2 * cell
    i0 = np.floor((cxy[:, 0] - r - pad - ox) / cell).astype(np.int64)
    i1 = np.floor((cxy[:, 0] + r + pad - ox) / cell).astype(np.int64)
    j0 = np.floor((cxy[:, 1] - r - pad - oy) / cell).astype(np.int64)
    j1 = np.floor((cxy[:, 1] + r + pad - oy) / cell).astype(np.int64)
    ny = int(j1.max()) + 2
    nj = j1 - j0 + 1
    cnt = (i1 - i0 + 1) * nj
    sph = np.repeat(np.arange(m), cnt)
    k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    key = (i0[sph] + k // nj[sph]) * ny + (j0[sph] + k % nj[sph])
    order = np.argsort(key, kind="stable")
    key, sph = key[order], sph[order]
    ukey, start, count = np.unique(key, return_index=True, return_counts=True)

    ri = np.floor((x - ox) / cell)
    rj = np.floor((y - oy) / cell)
    ok = (ri >= 0) & (rj >= 0) & (rj < ny) & (ri <= i1.max())
    rkey = np.where(ok, ri, 0).astype(np.int64) * ny + np.where(ok, rj, 0).astype(np.int64)
    pos = np.minimum(np.searchsorted(ukey, rkey), len(ukey) - 1)
    found = ok & (ukey[pos] == rkey)
    rc = np.where(found, count[pos], 0)
    ray = np.repeat(np.arange(n), rc)
    off = np.arange(int(rc.sum())) - np.repeat(np.cumsum(rc) - rc, rc)
    s = sph[np.repeat(start[pos], rc) + off]
    rho2 = (x[ray] - cxy[s, 0]) ** 2 + (y[ray] - cxy[s, 1]) ** 2
    inside = rho2 < r[s] ** 2
    return ray[inside], s[inside], rho2[inside]


def _union_length(ray, lo, hi, length, n):
    """Total length of the union of the intervals [lo, hi] (lengths ``length`` = hi - lo, carried
    so that an isolated interval counts exactly) of each ray 0..n-1."""
    if len(ray) == 0:
        return np.zeros(n)
    k = len(ray)
    ray = ray.astype(np.int64)
    # sort by ray, then lo (ties in any order): ranks of lo offset by ray * k, one integer sort
    rank = np.empty(k, dtype=np.int64)
    rank[np.argsort(lo)] = np.arange(k)
    order = np.argsort(ray * k + rank)
    ray, lo, hi, length = ray[order], lo[order], hi[order], length[order]
    # running maximum of hi within each ray: ranks of hi offset by ray * k, one cumulative max
    by_hi = np.argsort(hi)
    rank[by_hi] = np.arange(k)
    run = np.maximum.accumulate(ray * k + rank) - ray * k
    run_hi = hi[by_hi][run]
    prev = np.empty(k)
    prev[0] = -np.inf
    prev[1:] = run_hi[:-1]
    first = np.ones(k, dtype=bool)
    first[1:] = ray[1:] != ray[:-1]
    prev[first] = -np.inf
    part = np.where(prev <= lo, length, np.maximum(hi - prev, 0.0))
    return np.bincount(ray, weights=part, minlength=n)


def _in_box(x, y, box):
    return (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])


def chord_lengths(x, y, centres, radii, box=None) -> np.ndarray:
    """Length of each vertical ray (x_i, y_i) inside the union of the spheres (centres (m, 3),
    radii (m,)) and the box (xmin, xmax, ymin, ymax, zmin, zmax) (None: no box); the shape of
    x and y broadcast together.  Exact: the union of each ray's intervals."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    shape = x.shape
    x, y = x.ravel(), y.ravel()
    c, r = _as_spheres(centres, radii)
    box = _as_box(box)
    out = np.zeros(x.size)
    for a in range(0, x.size, _CHUNK):
        xs, ys = x[a:a + _CHUNK], y[a:a + _CHUNK]
        ray, sph, rho2 = _footprint_pairs(xs, ys, c[:, :2], r)
        s = np.sqrt(r[sph] ** 2 - rho2)
        lo, hi, length = c[sph, 2] - s, c[sph, 2] + s, 2.0 * s
        if box is not None:
            over = np.flatnonzero(_in_box(xs, ys, box))
            h = box[5] - box[4]
            ray = np.concatenate([ray, over])
            lo = np.concatenate([lo, np.full(over.size, box[4])])
            hi = np.concatenate([hi, np.full(over.size, box[5])])
            length = np.concatenate([length, np.full(over.size, h)])
        out[a:a + _CHUNK] = _union_length(ray, lo, hi, length, xs.size)
    return out.reshape(shape)


# ---------------------------------------------------------------------------------------------
# Quadrature

def _piece_rule(a, b, h, beta_a, beta_b):
    """Nodes and weights for int_a^b f on each piece [a_p, b_p]: y = a + (b - a) sin^2(pi u / 2)
    (a square root at either end becomes analytic in u), u in [0, 1] split into n uniform panels
    (at most h wide in y), an end panel graded geometrically (ratio 4) where beta there (0: no
    layer) times its width exceeds 4, 8-node Gauss on each panel.  Returns (piece index, node,
    weight) per node."""
    width = b - a
    n = np.maximum(1, np.ceil(0.5 * math.pi * width / h)).astype(np.int64)
    d = 1.0 / n                                        # uniform panel in u

    def levels(beta):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            bd = np.where(np.isfinite(beta), beta * d / _GRADE_FROM, 0.0)
            g = np.where(bd > 1.0, np.ceil(np.log(np.maximum(bd, 1.0)) / math.log(_GRADE)), 0.0)
        return np.minimum(g, _MAX_GRADE).astype(np.int64)

    gl, gr = levels(np.broadcast_to(beta_a, a.shape)), levels(np.broadcast_to(beta_b, a.shape))
    cnt = n + gl + gr                                  # panels per piece
    piece = np.repeat(np.arange(len(a)), cnt)
    k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    gp, grp, dp, np_ = gl[piece], gr[piece], d[piece], n[piece]

    def edge(j):
        """u of edge j of a piece: 0, the left graded edges, the uniform ones, the right graded, 1."""
        jr = gp + np_ - 1                              # index of the last uniform edge
        return np.select(
            [j == 0, j <= gp, j <= jr, j < jr + grp + 1],
            [0.0, dp * _GRADE ** (j - gp - 1.0), dp * (j - gp), 1.0 - dp * _GRADE ** (-(j - jr) + 0.0)],
            1.0)

    left, right = edge(k), edge(k + 1)
    mid, half = 0.5 * (left + right), 0.5 * (right - left)
    t, wt = _GL8
    u = (mid[:, None] + half[:, None] * t[None, :]).ravel()
    wu = (half[:, None] * wt[None, :]).ravel()
    piece = np.repeat(piece, len(t))
    wp = width[piece]
    # y = a + W sin^2(pi u / 2) = b - W cos^2(pi u / 2): each end computed from its own side
    lower = u <= 0.5
    y = np.where(lower, a[piece] + wp * np.sin(0.5 * math.pi * u) ** 2,
                 b[piece] - wp * np.cos(0.5 * math.pi * u) ** 2)
    w = wu * wp * 0.5 * math.pi * np.sin(math.pi * u)
    return piece, y, w


def _transmitted(alpha, length):
    """exp(-alpha L), with alpha = inf meaning opaque (0 for L > 0, 1 for L = 0)."""
    if math.isinf(alpha):
        return (length <= 0).astype(float)
    return np.exp(-alpha * length)


def _rect_mass(box, w0, xc, yc):
    fx = 0.5 * (erf((box[1] - xc) / w0) - erf((box[0] - xc) / w0))
    fy = 0.5 * (erf((box[3] - yc) / w0) - erf((box[2] - yc) / w0))
    return float(fx * fy)


def _pairs_within(xy, reach):
    """Index pairs (i, j), i < j, of points closer than reach[i] + reach[j] (in the plane)."""
    if len(xy) < 2:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    p = cKDTree(xy).query_pairs(2.0 * float(reach.max()), output_type="ndarray")
    if len(p) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    i, j = p[:, 0], p[:, 1]
    keep = np.hypot(*(xy[j] - xy[i]).T) < reach[i] + reach[j]
    return i[keep], j[keep]


def _intersection_circles(c, r):
    """The circles where the surfaces of two spheres meet: centre p (k, 3), unit normal e (k, 3)
    (along the line of centres), radius rho (k,)."""
    i, j = _pairs_within(c[:, :2], r)
    dv = c[j] - c[i]
    d = np.linalg.norm(dv, axis=1)
    meet = (d < r[i] + r[j]) & (d > np.abs(r[i] - r[j]))
    dv, d, ri, rj, ci = dv[meet], d[meet], r[i][meet], r[j][meet], c[i][meet]
    e = dv / d[:, None]
    a = (d * d + ri * ri - rj * rj) / (2.0 * d)
    rho = np.sqrt(np.maximum(ri * ri - a * a, 0.0))
    return ci + a[:, None] * e, e, rho


def _circles(c, r, box):
    """The circles in the plane that bound analytic pieces: the silhouettes, and where the spheres
    meet the box's faces z = zmin, zmax.  (cx, cy, radius) and a silhouette flag."""
    out, sil = [np.column_stack([c[:, 0], c[:, 1], r])], [np.ones(len(r), bool)]
    if box is not None:
        for zf in (box[4], box[5]):
            q = r * r - (c[:, 2] - zf) ** 2
            k = q > 0
            out.append(np.column_stack([c[k, 0], c[k, 1], np.sqrt(q[k])]))
            sil.append(np.zeros(int(k.sum()), bool))
    return np.vstack(out), np.concatenate(sil)


def _circle_crossings(circ, sil):
    """Points where two of the circles cross: (x, y, flag: one of them is a silhouette)."""
    i, j = _pairs_within(circ[:, :2], circ[:, 2])
    dv = circ[j, :2] - circ[i, :2]
    d = np.hypot(dv[:, 0], dv[:, 1])
    ok = d > 0
    i, j, dv, d = i[ok], j[ok], dv[ok], d[ok]
    a = (d * d + circ[i, 2] ** 2 - circ[j, 2] ** 2) / (2.0 * d)
    q = circ[i, 2] ** 2 - a * a
    k = q > 0
    i, j, dv, d, a, hq = i[k], j[k], dv[k], d[k], a[k], np.sqrt(q[k])
    ex, ey = dv[:, 0] / d, dv[:, 1] / d
    bx, by = circ[i, 0] + a * ex, circ[i, 1] + a * ey
    flag = sil[i] | sil[j]
    return (np.concatenate([bx - hq * ey, bx + hq * ey]), np.concatenate([by + hq * ex, by - hq * ex]),
            np.concatenate([flag, flag]))


def _ellipse_cut(p, e, rho, axis, value):
    """Where the projections of the circles (p, e, rho) meet the lines {coordinate ``axis`` =
    value} of the plane: the other coordinate's two values (NaN: no meeting).  On the circle's
    plane e_o d_o + e_z d_z = -d_k e_k and d_o^2 + d_z^2 = rho^2 - d_k^2 (k = axis, o = the other)."""
    o = 1 - axis
    dk = value - p[:, axis]
    n2 = e[:, o] ** 2 + e[:, 2] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        cc = -dk * e[:, axis]
        disc = rho * rho - dk * dk - cc * cc / n2
        ok = (n2 > 1e-24) & (disc >= 0)
        mid = p[:, o] + cc * e[:, o] / n2
        off = np.sqrt(np.where(ok, disc, 0.0)) * np.abs(e[:, 2]) / np.sqrt(n2)
    return np.where(ok, mid - off, np.nan), np.where(ok, mid + off, np.nan)


def _ellipse_extents(p, e, rho, axis):
    """The projected circles' extreme points along ``axis``: (coordinate, other coordinate) of the
    lower and of the upper one."""
    o = 1 - axis
    s = np.sqrt(np.maximum(1.0 - e[:, axis] ** 2, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(s > 0, rho * e[:, axis] * e[:, o] / s, 0.0)
    return (p[:, axis] - rho * s, p[:, o] + shift), (p[:, axis] + rho * s, p[:, o] - shift)


def _pieces(keys, values, flags, lo, hi, tiny):
    """The pieces between consecutive break points of each key (values clipped to [lo, hi] (per
    key or scalars), coincident points merged keeping a silhouette flag if any has it): (key, a,
    b, flag at a, flag at b)."""
    values = np.clip(values, lo, hi)
    order = np.lexsort((~flags, values, keys))
    keys, values, flags = keys[order], values[order], flags[order]
    same = keys[1:] == keys[:-1]
    start = np.ones(keys.size, bool)
    start[1:] = ~same | (values[1:] - values[:-1] > tiny)
    keys, values, flags = keys[start], values[start], flags[start]
    same = keys[1:] == keys[:-1]
    return keys[:-1][same], values[:-1][same], values[1:][same], flags[:-1][same], flags[1:][same]


def _over(lines, lo, hi):
    """(line, feature) pairs with lo_f < lines[l] < hi_f (lines sorted)."""
    a = np.searchsorted(lines, lo, side="right")
    b = np.searchsorted(lines, hi, side="left")
    cnt = np.maximum(b - a, 0)
    f = np.repeat(np.arange(len(lo)), cnt)
    ln = np.repeat(a, cnt) + np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return ln, f


def _strip_nodes(ya, yb, x_window, feats, box, h, beta, layer, tiny):
    """Rays and weights of the excess on the strip ya <= y <= yb (module docstring)."""
    circ, sil, (p, e, rho), (kx, ky, kf) = feats
    cin = (circ[:, 1] - circ[:, 2] < yb) & (circ[:, 1] + circ[:, 2] > ya)
    circ, sil = circ[cin], sil[cin]
    if not sil.any():
        return None
    ey_ext = rho * np.sqrt(np.maximum(1.0 - e[:, 1] ** 2, 0.0))
    ein = (p[:, 1] - ey_ext < yb) & (p[:, 1] + ey_ext > ya)
    p, e, rho = p[ein], e[ein], rho[ein]
    x_lo = max(x_window[0], float((circ[sil, 0] - circ[sil, 2]).min()))
    x_hi = min(x_window[1], float((circ[sil, 0] + circ[sil, 2]).max()))
    if not x_hi > x_lo:
        return None

    # x break points: the curves' vertical tangents and crossings inside the strip, where they
    # cross its edges, the box's x-edges
    xs, ys, fl = [np.array([x_lo, x_hi])], [np.full(2, np.nan)], [np.zeros(2, bool)]

    def add(x, y, flag):
        xs.append(x)
        ys.append(np.broadcast_to(y, x.shape))
        fl.append(np.broadcast_to(flag, x.shape))

    at = (circ[:, 1] >= ya) & (circ[:, 1] <= yb)
    for side in (-1.0, 1.0):
        add(circ[at, 0] + side * circ[at, 2], circ[at, 1], sil[at])
    for y_edge in (ya, yb):
        q = circ[:, 2] ** 2 - (y_edge - circ[:, 1]) ** 2
        k = q > 0
        for side in (-1.0, 1.0):
            add(circ[k, 0] + side * np.sqrt(q[k]), y_edge, sil[k])
        for v in _ellipse_cut(p, e, rho, 1, y_edge):
            add(v[np.isfinite(v)], y_edge, False)
    k = (ky >= ya) & (ky <= yb)
    add(kx[k], ky[k], kf[k])
    for xe, ye in _ellipse_extents(p, e, rho, 0):
        k = (ye >= ya) & (ye <= yb)
        add(xe[k], ye[k], False)
    if box is not None:
        add(np.array([box[0], box[1]]), np.nan, False)
    xb, yq, xf = np.concatenate(xs), np.concatenate(ys), np.concatenate(fl)
    xf = xf.copy()
    xf[xf] = layer(xb[xf], yq[xf])                    # only where the layer carries power
    _, a, b, fa, fb = _pieces(np.zeros(xb.size, np.int64), xb, xf, x_lo, x_hi, tiny)
    _, lines, wx = _piece_rule(a, b, h, beta(b - a, fa), beta(b - a, fb))
    order = np.argsort(lines, kind="stable")
    lines, wx = lines[order], wx[order]

    # y break points on each line: the circles and projected circles it crosses, the strip's edges
    nl = len(lines)
    idx, ys, fl = [np.arange(nl), np.arange(nl)], [np.full(nl, ya), np.full(nl, yb)], [np.zeros(2 * nl, bool)]
    ln, f = _over(lines, circ[:, 0] - circ[:, 2], circ[:, 0] + circ[:, 2])
    half = np.sqrt(np.maximum(circ[f, 2] ** 2 - (lines[ln] - circ[f, 0]) ** 2, 0.0))
    idx += [ln, ln]
    ys += [circ[f, 1] - half, circ[f, 1] + half]
    fl += [sil[f], sil[f]]
    (lo, _), (hi, _) = _ellipse_extents(p, e, rho, 0)
    ln, f = _over(lines, lo, hi)
    for v in _ellipse_cut(p[f], e[f], rho[f], 0, lines[ln]):
        k = np.isfinite(v)
        idx.append(ln[k])
        ys.append(v[k])
        fl.append(np.zeros(int(k.sum()), bool))
    pl, pa, pb, fa, fb = _pieces(np.concatenate(idx), np.concatenate(ys), np.concatenate(fl), ya, yb, tiny)
    return lines, wx, pl, pa, pb, fa, fb


def _strip_edges(lo, hi, r_max, tangents):
    """Edges of the strips in y, about _STRIP r_max apart: each inner edge the candidate within
    r_max / 2 (and a quarter strip) of its nominal place farthest from the y of the curves'
    vertical tangents (an edge that cuts a curve near one leaves its square root in x just
    outside an x-interval, where Gauss converges slowly)."""
    n = max(1, math.ceil((hi - lo) / (_STRIP * r_max)))
    edges = np.linspace(lo, hi, n + 1)
    if n > 1:
        ext = np.sort(np.concatenate([tangents, [-np.inf, np.inf]]))
        reach = min(0.5 * r_max, 0.25 * (hi - lo) / n)
        cand = edges[1:-1, None] + reach * np.linspace(-1.0, 1.0, 41)[None, :]
        pos = np.clip(np.searchsorted(ext, cand), 1, len(ext) - 1)
        dist = np.minimum(np.abs(cand - ext[pos - 1]), np.abs(cand - ext[pos]))
        edges[1:-1] = cand[np.arange(n - 1), np.argmax(dist, axis=1)]
    return edges


def _excess_nodes(window, w0, alpha, c, r, box, rays):
    """Rays (x, y) and weights of the quadrature of the spheres' excess over the rectangle
    ``window`` = (x0, x1, y0, y1) (module docstring), in batches."""
    h = len(_GL8[0]) * min(w0, float(r.min())) / rays
    r_max = float(r.max())
    tiny = 1e-13 * max(window[1] - window[0], window[3] - window[2], r_max)

    def beta(width, flag):                  # the end's absorption layer, in u (module docstring)
        return np.where(flag, math.pi * alpha * np.sqrt(2.0 * r_max * width), 0.0)

    def layer(x, y):
        """Whether a silhouette's absorption layer at (x, y) carries power: the light that reaches
        it, e^{-alpha L} there, is not negligible (the layer is resolved by grading)."""
        if math.isinf(alpha) or len(x) == 0:
            return np.zeros(len(x), bool)
        return np.exp(-alpha * chord_lengths(x, y, c, r, box)) > _LAYER_CUT

    circ, sil = _circles(c, r, box)
    feats = (circ, sil, _intersection_circles(c, r), _circle_crossings(circ, sil))
    y_lo = max(window[2], float((c[:, 1] - r).min()))
    y_hi = min(window[3], float((c[:, 1] + r).max()))
    if not y_hi > y_lo:
        return
    (_, lo), (_, hi) = _ellipse_extents(*feats[2], 0)
    edges = _strip_edges(y_lo, y_hi, r_max, np.concatenate([circ[:, 1], lo, hi]))
    if box is not None:
        edges = np.union1d(edges, [v for v in box[2:4] if y_lo < v < y_hi])
    for ya, yb in zip(edges[:-1], edges[1:]):
        got = _strip_nodes(ya, yb, window[:2], feats, box, h, beta, layer, tiny)
        if got is None:
            continue
        lines, wx, pl, pa, pb, fa, fb = got
        # a piece carries the excess only inside some footprint (the order of the ends is fixed on it)
        covered = np.bincount(_footprint_pairs(lines[pl], 0.5 * (pa + pb), c[:, :2], r)[0],
                              minlength=len(pl)) > 0
        pl, pa, pb, fa, fb = pl[covered], pa[covered], pb[covered], fa[covered], fb[covered]
        for f, y_end in ((fa, pa), (fb, pb)):
            f[f] = layer(lines[pl[f]], y_end[f])
        ba, bb = beta(pb - pa, fa), beta(pb - pa, fb)
        for s in range(0, len(pl), _PIECES):         # batches: bounded memory
            cut = slice(s, s + _PIECES)
            piece, yn, wy = _piece_rule(pa[cut], pb[cut], h, ba[cut], bb[cut])
            line = pl[cut][piece]
            yield lines[line], yn, wx[line] * wy


def absorbed_fraction(xc, yc, w0, alpha, centres, radii, box=None, rays: int = DEFAULT_RAYS,
                      column=None) -> float:
    """Fraction of a Gaussian beam (1/e radius w0, centred at (xc, yc), along -z) that the union of
    the spheres (centres (m, 3), radii (m,)) and the box (xmin, xmax, ymin, ymax, zmin, zmax)
    (None: no box) absorbs: int exp(-r^2/w0^2) / (pi w0^2) (1 - exp(-alpha L)) dx dy, alpha in
    1/m (math.inf: opaque).  ``column`` = (xmin, xmax, ymin, ymax): the body is clipped to that
    column (rays outside it meet nothing), as powder.Packing.inside clips to the footprint; None:
    not clipped.  ``rays``: quadrature nodes across min(w0, smallest radius) in x and in y
    (module docstring: the measured error)."""
    w0, alpha, xc, yc = float(w0), float(alpha), float(xc), float(yc)
    if not (w0 > 0 and alpha >= 0 and rays >= 1):
        raise ValueError(f"absorption_spheres: need w0 > 0, alpha >= 0, rays >= 1 "
                         f"(w0 = {w0!r}, alpha = {alpha!r}, rays = {rays!r})")
    c, r = _as_spheres(centres, radii)
    box = _as_box(box)
    half = _WINDOW * w0
    window = [xc - half, xc + half, yc - half, yc + half]
    if column is not None:
        col = tuple(float(v) for v in column)
        if len(col) != 4 or not (col[0] < col[1] and col[2] < col[3]):
            raise ValueError(f"absorption_spheres: column must be (xmin, xmax, ymin, ymax), got {column!r}")
        window = [max(window[0], col[0]), min(window[1], col[1]),
                  max(window[2], col[2]), min(window[3], col[3])]
        if box is not None:
            box = (max(box[0], col[0]), min(box[1], col[1]), max(box[2], col[2]), min(box[3], col[3]),
                   box[4], box[5])
            if not (box[0] < box[1] and box[2] < box[3]):
                box = None
    if not (window[1] > window[0] and window[3] > window[2]):
        return 0.0
    total = 0.0
    if box is not None:
        total += _rect_mass(box, w0, xc, yc) * (1.0 - float(_transmitted(alpha, np.array(box[5] - box[4]))))
    if alpha == 0 or len(r) == 0:
        return total
    near = ((c[:, 0] + r > window[0]) & (c[:, 0] - r < window[1])
            & (c[:, 1] + r > window[2]) & (c[:, 1] - r < window[3]))
    if not near.any():
        return total
    c, r = c[near], r[near]
    for x, y, w in _excess_nodes(window, w0, alpha, c, r, box, rays):
        length = chord_lengths(x, y, c, r, box)
        length_box = np.where(_in_box(x, y, box), box[5] - box[4], 0.0) if box is not None else 0.0 * x
        gauss = np.exp(-((x - xc) ** 2 + (y - yc) ** 2) / (w0 * w0)) / (math.pi * w0 * w0)
        total += float(np.dot(w, gauss * (_transmitted(alpha, length_box) - _transmitted(alpha, length))))
    return total


# ---------------------------------------------------------------------------------------------
# Power over a time interval

@dataclass(frozen=True)
class Beam:
    """One beam along -z: absorbed fraction eta, 1/e radius w0 [m] (SPEC 2's constant radius),
    absorption coefficient alpha [1/m], and its ScanPath (the power and the spot centre)."""
    eta: float
    w0: float
    alpha: float
    path: object


def _as_beam(item) -> Beam:
    if isinstance(item, Beam):
        return item
    item = tuple(item)
    if len(item) == 4:
        return Beam(*item)
    if len(item) == 2:                  # (laser, path), e.g. zip(scene.lasers, scene.paths)
        las, path = item
        if getattr(las, "radius", "constant") != "constant":
            raise ValueError("absorption_spheres: only the constant beam radius is supported "
                             f"(laser.radius = {las.radius!r})")
        d = np.asarray(getattr(las, "direction", (0.0, 0.0, -1.0)), dtype=float)
        if not (d[0] == 0 and d[1] == 0 and d[2] < 0):
            raise ValueError(f"absorption_spheres: the beam must run along -z (laser.direction = "
                             f"{tuple(d)})")
        return Beam(las.eta, las.w0, las.alpha, path)
    raise ValueError(f"absorption_spheres: a beam is a Beam, (eta, w0, alpha, path) or (laser, path); "
                     f"got {item!r}")


def substrate_of(packing):
    """(box, column) of a powder.Packing-like object with ``substrate`` = (Lx, Ly, Lz, z_top): the
    substrate cuboid [-Lx/2, Lx/2] x [-Ly/2, Ly/2] x [z_top - Lz, z_top] and its footprint's column
    (the body is clipped to it: Packing.inside)."""
    lx, ly, lz, z_top = (float(v) for v in packing.substrate)
    box = (-0.5 * lx, 0.5 * lx, -0.5 * ly, 0.5 * ly, z_top - lz, z_top)
    return box, box[:4]


def _spheres_of(spheres):
    """(centres, radii) of a packing-like object (centres and solid_radii, or radii) or a pair."""
    if hasattr(spheres, "centres"):
        radii = getattr(spheres, "solid_radii", None)
        return spheres.centres, spheres.radii if radii is None else radii
    centres, radii = spheres
    return centres, radii


def time_nodes(path, w0: float, t0: float, t1: float):
    """Times and power weights [W] with sum_k w_k f(centre(t_k)) = 1/(t1 - t0) int P f dt (t1 = t0:
    the power at t0): 8-node Gauss-Legendre on panels of each lit piece of the path (between
    segment ends, path.pieces) over which the spot travels at most w0 / 2, one node on a piece
    whose spot does not move (exact: the power is constant on it)."""
    t0, t1 = float(t0), float(t1)
    if t1 < t0:
        raise ValueError(f"absorption_spheres: t1 = {t1!r} is before t0 = {t0!r}")
    if t1 == t0:
        return np.array([t0]), np.array([float(path.power(t0))])
    x, wx = _GL8
    times, weights = [], []
    for ta, tb, seg in path.pieces(t0, t1):
        if seg.power <= 0:
            continue
        travel = seg.speed * (tb - ta)
        if travel == 0:
            times.append(np.array([0.5 * (ta + tb)]))
            weights.append(np.array([seg.power * (tb - ta) / (t1 - t0)]))
            continue
        n = max(1, math.ceil(travel / (_TIME_PANEL * w0)))
        edges = np.linspace(ta, tb, n + 1)
        mid, half = 0.5 * (edges[1:] + edges[:-1]), 0.5 * np.diff(edges)
        times.append((mid[:, None] + half[:, None] * x).ravel())
        weights.append((half[:, None] * wx).ravel() * seg.power / (t1 - t0))
    if not times:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(times), np.concatenate(weights)


def absorbed_power(spheres, box, beams, t0: float, t1: float, *, column=None,
                   rays: int = DEFAULT_RAYS) -> float:
    """Power [W] the bed absorbs from every beam, averaged over [t0, t1] (t1 = t0: at t0).

    spheres: a powder.Packing (its solid radii are used) or any object with ``centres`` (m, 3)
    and ``solid_radii`` (or ``radii``), or a pair (centres, radii);
    box: the substrate (xmin, xmax, ymin, ymax, zmin, zmax), None (spheres in free space), or
    "substrate": the packing's own (substrate_of), the body then clipped to its footprint's
    column unless ``column`` is given;
    beams: an iterable of Beam(eta, w0, alpha, path), (eta, w0, alpha, path) tuples or
    (laser, path) pairs (zip(scene.lasers, scene.paths): laser.eta, .w0, .alpha; a constant
    radius along -z), path a ScanPath;
    column: (xmin, xmax, ymin, ymax) the body is clipped to, or None;
    rays: the quadrature's resolution (absorbed_fraction)."""
    centres, radii = _spheres_of(spheres)
    if isinstance(box, str):
        if box != "substrate":
            raise ValueError(f"absorption_spheres: box must be a 6-tuple, None or 'substrate', got {box!r}")
        box, own_column = substrate_of(spheres)
        column = own_column if column is None else column
    c, r = _as_spheres(centres, radii)
    total = 0.0
    for item in beams:
        beam = _as_beam(item)
        times, weights = time_nodes(beam.path, beam.w0, t0, t1)
        if len(times) == 0:
            continue
        xs, ys = beam.path.centre(times)
        frac = [absorbed_fraction(float(xc), float(yc), beam.w0, beam.alpha, c, r, box, rays, column)
                for xc, yc in zip(np.ravel(xs), np.ravel(ys))]
        total += float(beam.eta) * float(np.dot(weights, frac))
    return float(total)
