"""Process outputs: the size of the hot region and the thermal history at points, as pure functions
on particle arrays (what laser powder-bed users look at; the solver wires them in).

* ``hot_region``: length, width, depth, volume of {T > threshold} on the particle lattice.  The melt
  pool is the hot region at the liquidus: ``hot_region(x, T, dx, T_liquidus - T_ambient)`` (T is the
  rise above ambient).  With ``comm`` each rank passes its own particles only (collective): the
  lattice neighbours on other ranks are exchanged (``LatticeNeighbours``), the extents reduced, and the
  result is the same, to the bit, on any number of ranks.
* ``ProbeInterpolator``: the temperature at arbitrary points, linear moving least squares (corrected
  kernel, exact for linear fields, at the surface too) over the particles of every rank.
* ``ProbeHistory``: peak temperature, time above a threshold and the cooling rate through it at each
  probe, from the samples of every time step (what microstructure models take).

Particles sit at the centres of cubic cells of side dx on a lattice (a cuboid fills it; other bodies
hold the lattice points inside them), z = 0 at the top surface, z < 0 inside.
"""

from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI
from scipy import sparse
from scipy.spatial import cKDTree

from .kernels import KERNELS, SUPPORT

_ON_LATTICE = 1e-6     # |position - lattice point| / dx allowed (round-off of the builders)
_DIRECTIONS = tuple((axis, sign) for axis in range(3) for sign in (-1, 1))   # the six lattice neighbours


def _reduce(comm, value, op):
    """value reduced over the ranks (comm None: itself); arrays element by element."""
    if comm is None:
        return value
    if isinstance(value, np.ndarray):
        out = np.empty_like(value)
        comm.Allreduce(value, out, op=op)
        return out
    return comm.allreduce(value, op=op)


# ---------------------------------------------------------------------------------------- lattice

class LatticeNeighbours:
    """Integer lattice indices of a rank's particles x (n, 3) and, for each, its six axis neighbours
    (``_DIRECTIONS``: -x, +x, -y, +y, -z, +z) wherever they are: ``nbr`` (n, 6) indexes the extended
    array [this rank's n values, then the ghosts] (``extend``), -1 where the lattice point holds no
    particle.  ``comm`` None: x is the whole body.  Construction and ``extend`` are collective.

    The lattice origin is the lowest position over all ranks (as if one rank held the body).  A
    neighbour not held locally is looked up by a rendezvous: every rank sends the lattice keys of its
    particles with a missing neighbour (its frontier) and the keys it misses to the rank ``key % size``,
    which answers who holds each; the owners then send those particles' values at each ``extend``, so
    the exchange is the partition's interfaces (and the curved surfaces), never the body."""

    def __init__(self, x, dx, comm=None):
        x = np.asarray(x, dtype=float).reshape(-1, 3)
        n = self.n = x.shape[0]
        origin = _reduce(comm, x.min(axis=0) if n else np.full(3, np.inf), MPI.MIN)
        f = (x - origin) / dx
        idx = np.rint(f).astype(np.int64)
        offset = _reduce(comm, float(np.abs(f - idx).max()) if n else 0.0, MPI.MAX)
        if offset > _ON_LATTICE:
            raise ValueError("hot_region: the particles are not on a cubic lattice of spacing dx "
                             f"(largest offset {offset:.3g} dx)")
        shape = _reduce(comm, idx.max(axis=0) + 1 if n else np.zeros(3, dtype=np.int64), MPI.MAX)
        stride = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
        key = (idx * stride).sum(axis=1)
        order = np.argsort(key, kind="stable")
        ordered = key[order]
        shared = bool(np.any(ordered[1:] == ordered[:-1]))
        self.nbr = np.full((n, 6), -1, dtype=np.int64)
        missing = np.zeros((n, 6), dtype=bool)
        targets = np.zeros((n, 6), dtype=np.int64)
        for j, (axis, sign) in enumerate(_DIRECTIONS):
            target = idx[:, axis] + sign
            inside = (target >= 0) & (target < shape[axis])
            k = np.where(inside, key + sign * stride[axis], 0)
            pos = np.clip(np.searchsorted(ordered, k), 0, max(n - 1, 0))
            found = inside & (ordered[pos] == k) if n else inside
            self.nbr[found, j] = order[pos[found]]
            missing[:, j] = inside & ~found
            targets[:, j] = k
        self.n_ghost = 0
        self.send, self.slots = [], []          # per rank: my rows it needs; the ghost slots it fills
        if comm is not None and comm.size > 1:
            shared |= self._rendezvous(comm, key, missing, targets)
        if _reduce(comm, shared, MPI.LOR):
            raise ValueError("hot_region: two particles share a lattice point")

    def _rendezvous(self, comm, key, missing, targets) -> bool:
        size = comm.size
        frontier = np.flatnonzero(missing.any(axis=1))
        wanted = np.unique(targets[missing])
        home_f, home_w = key[frontier] % size, wanted % size
        published = comm.alltoall([(key[frontier[home_f == r]], frontier[home_f == r]) for r in range(size)])
        queries = comm.alltoall([wanted[home_w == r] for r in range(size)])
        # at home: who holds each published key
        pk = np.concatenate([p[0] for p in published])
        prow = np.concatenate([p[1] for p in published])
        prank = np.concatenate([np.full(p[0].size, r, dtype=np.int64) for r, p in enumerate(published)])
        order = np.argsort(pk, kind="stable")
        pk, prow, prank = pk[order], prow[order], prank[order]
        shared = bool(np.any(pk[1:] == pk[:-1]))
        answers = []
        for q in queries:
            pos = np.clip(np.searchsorted(pk, q), 0, max(pk.size - 1, 0))
            hit = (pk[pos] == q) if pk.size else np.zeros(q.size, dtype=bool)
            answers.append((np.where(hit, prank[pos] if pk.size else -1, -1),
                            np.where(hit, prow[pos] if pk.size else -1, -1)))
        answers = comm.alltoall(answers)
        owner = np.full(wanted.size, -1, dtype=np.int64)
        row = np.full(wanted.size, -1, dtype=np.int64)
        for r in range(size):
            sel = home_w == r
            owner[sel], row[sel] = answers[r]
        # ghost slots, grouped by owner; each owner learns which of its rows to send
        slot = np.full(wanted.size, -1, dtype=np.int64)
        need, nslot = [], 0
        for r in range(size):
            mine = np.flatnonzero(owner == r)
            slot[mine] = np.arange(nslot, nslot + mine.size)
            self.slots.append(np.arange(nslot, nslot + mine.size))
            need.append(row[mine])
            nslot += mine.size
        self.n_ghost = nslot
        self.send = comm.alltoall(need)
        rows, cols = np.nonzero(missing)
        at = np.searchsorted(wanted, targets[rows, cols])
        good = slot[at] >= 0
        self.nbr[rows[good], cols[good]] = self.n + slot[at[good]]
        return shared

    def extend(self, values, comm=None) -> np.ndarray:
        """[values of this rank's particles, then the ghosts' values from their owners] (collective)."""
        values = np.asarray(values)
        out = np.empty((self.n + self.n_ghost,) + values.shape[1:], dtype=values.dtype)
        out[:self.n] = values
        if comm is not None and comm.size > 1 and self.slots:      # every rank of the rendezvous
            got = comm.alltoall([values[rows] for rows in self.send])
            for r, slots in enumerate(self.slots):
                out[self.n + slots] = got[r]
        return out


# ----------------------------------------------------------------------------- hot region extents

def _crossings(nbr, x, T, dx, threshold, hot, ids):
    """Points where T crosses the threshold on the lattice edges that leave the hot set, (k, 3).

    Along each lattice axis and sign, from each hot particle p (ids) whose neighbour q is not hot:
    x_p + f dx e with f = (T_p - thr) / (T_p - T_q) (linear interpolation, f in (0, 1]); a hot
    particle with no neighbour (the body's edge) gives its cell face, f = 1/2.  T and hot are the
    extended arrays (LatticeNeighbours.extend)."""
    points = [np.zeros((0, 3))]
    for j, (axis, sign) in enumerate(_DIRECTIONS):
        q = nbr[ids, j]
        has = q >= 0
        cold = has & ~hot[np.where(has, q, 0)]
        f = np.full(ids.size, np.nan)
        f[~has] = 0.5
        tp, tq = T[ids[cold]], T[q[cold]]
        f[cold] = (tp - threshold) / (tp - tq)
        keep = np.isfinite(f)
        pt = x[ids[keep]].copy()
        pt[:, axis] += sign * f[keep] * dx
        points.append(pt)
    return np.concatenate(points)


def _gradient(nbr, T, n, dx):
    """grad T at the n particles of this rank: central differences, one-sided at the body's edge, 0
    along an axis with no neighbour on either side (exact for a linear field).  T extended."""
    g = np.zeros((n, 3))
    own = T[:n]
    for axis in range(3):
        down, up = nbr[:, 2 * axis], nbr[:, 2 * axis + 1]
        t_up = np.where(up >= 0, T[np.maximum(up, 0)], own)
        t_down = np.where(down >= 0, T[np.maximum(down, 0)], own)
        span = ((up >= 0).astype(float) + (down >= 0)) * dx
        g[:, axis] = np.divide(t_up - t_down, span, out=np.zeros(n), where=span > 0)
    return g


# ------------------------------------------------------------------- cube volume below a plane

def _cdf1(a, m3):
    return np.clip(a / m3, 0.0, 1.0)


def _pieces(a, m, knots):
    """Break points u in [0, 1] where a - m u crosses the knots (sorted, with 0 and 1)."""
    safe = np.where(m > 0, m, 1.0)
    cuts = [np.where(m > 0, np.clip((a - k) / safe, 0.0, 1.0), 0.5) for k in knots]
    return np.sort(np.stack([np.zeros_like(a), *cuts, np.ones_like(a)]), axis=0)


def _cdf2(a, m2, m3):
    """P(m2 U2 + m3 U3 < a), U uniform on [0, 1]: the mean over u of the piecewise-linear
    _cdf1(a - m2 u), exact by the midpoint rule on each linear piece."""
    e = _pieces(a, m2, (0.0, m3))
    return sum((e[k + 1] - e[k]) * _cdf1(a - m2 * 0.5 * (e[k] + e[k + 1]), m3) for k in range(e.shape[0] - 1))


def _cdf3(a, m):
    """P(m1 U1 + m2 U2 + m3 U3 < a) for m sorted ascending with m3 > 0: the mean over u of the
    piecewise-quadratic _cdf2(a - m1 u), exact by Simpson's rule on each quadratic piece.  No
    division by a small m: well conditioned for axis-aligned planes (m1 = m2 = 0) too."""
    m1, m2, m3 = m[:, 0], m[:, 1], m[:, 2]
    e = _pieces(a, m1, (0.0, m2, m3, m2 + m3))
    total = 0.0
    for k in range(e.shape[0] - 1):
        lo, hi = e[k], e[k + 1]
        f = [_cdf2(a - m1 * u, m2, m3) for u in (lo, 0.5 * (lo + hi), hi)]
        total = total + (hi - lo) / 6.0 * (f[0] + 4.0 * f[1] + f[2])
    return total


def hot_fraction(s, n):
    """Share of a unit cube, centre c, on the side n . (xi - c) < s of a plane: s (k,), n (k, 3).
    The exact volume (the cube-plane intersection), 0 or 1 if the plane misses the cube."""
    m = np.sort(np.abs(n), axis=1)
    total = m.sum(axis=1)
    out = (s > 0).astype(float)
    cut = (total > 0) & (np.abs(s) < 0.5 * total)
    if cut.any():
        mc = m[cut] / total[cut, None]
        out[cut] = _cdf3(s[cut] / total[cut] + 0.5, mc)
    return out


def _volume_cells(nbr, T, n, dx, threshold):
    """Hot share of each of this rank's cells: the linear reconstruction T_i + grad T_i . (x - x_i)
    (``_gradient``) cut at the threshold, its hot side's share of the cube (``hot_fraction``)."""
    g = _gradient(nbr, T, n, dx)
    return hot_fraction(T[:n] - threshold, -g * dx)


def _exact_sum(comm, shares) -> float:
    """The correctly rounded sum of the shares of every rank (math.fsum: independent of their order
    and of the partition): the whole cells (share 1) counted, the cut ones gathered."""
    whole = int(np.count_nonzero(shares == 1.0))
    cut = shares[(shares != 0.0) & (shares != 1.0)]
    if comm is None:
        return math.fsum([float(whole), *cut.tolist()])
    whole = comm.allreduce(whole)
    parts = comm.gather(cut, root=0)
    total = math.fsum([float(whole), *np.concatenate(parts).tolist()]) if comm.rank == 0 else None
    return comm.bcast(total, root=0)


def hot_region(x, T, dx, threshold, direction=(1.0, 0.0), top=0.0, *, comm=None, lattice=None) -> dict:
    """Size of the region T > threshold (the melt pool when threshold is the liquidus rise).

    x (n, 3) the particles (lattice points, spacing dx; the whole body, or with ``comm`` this rank's
    part of it: collective, the same result on every rank), T (n,) their temperatures.
    ``direction`` the beam's horizontal direction of travel (normalised here), ``top`` the height of
    the top surface; ``lattice`` a LatticeNeighbours of x to reuse, or a callable returning one
    (built only once a region is hot).  Returns threshold_K, length_m (along direction), width_m
    (horizontal, across it), depth_m (below top), volume_m3, particles (how many have T > threshold).

    Extents are sub-cell accurate: on every lattice edge that leaves the hot set (along the three
    axes, both ways) the crossing is interpolated linearly between the hot particle and its
    neighbour; a hot particle on the body's edge (no neighbour) ends at its cell face.  The extents
    are the spans of these crossing points projected on direction, on the horizontal normal to it,
    and on z (depth: from top to the deepest crossing, whether or not the region reaches the top).
    For a rotated direction the same crossings along the lattice axes are projected (the extreme
    then falls between crossing points: an O(dx^2) underestimate).  Exact for a field linear along
    the measured axis; for a Gaussian ellipsoid O(dx^2), worst over lattice phases with the
    region's smallest half-axis 21 dx (its others 29 and 42 dx): 0.013 dx (length), 0.007 dx (width),
    0.006 dx (depth), 0.018 dx for the length at 30 degrees (tests/test_process_outputs.py).
    Volume: sum over the cells of their hot share (math.fsum: the same on any partition); the share
    of a cell is that of its cube on the hot side of the linear reconstruction of T at its particle
    (gradient by central differences, one-sided at the body's edge), computed exactly: exact for any
    linear field, O(dx^2) otherwise (1.5e-4 relative on that ellipsoid).  An empty region gives zeros."""
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    T = np.asarray(T, dtype=float).reshape(-1)
    if T.size != x.shape[0]:
        raise ValueError(f"hot_region: {x.shape[0]} particles but {T.size} temperatures")
    d = np.asarray(direction, dtype=float).reshape(-1)[:2]
    if not np.linalg.norm(d) > 0:
        raise ValueError(f"hot_region: direction {tuple(direction)} has no horizontal length")
    d = d / np.linalg.norm(d)
    hot = T > threshold
    count = _reduce(comm, int(hot.sum()), MPI.SUM)
    out = {"threshold_K": float(threshold), "length_m": 0.0, "width_m": 0.0, "depth_m": 0.0,
           "volume_m3": 0.0, "particles": int(count)}
    if not count:
        return out
    lat = lattice() if callable(lattice) else lattice
    if lat is None:
        lat = LatticeNeighbours(x, dx, comm)
    Te = lat.extend(T, comm)
    pts = _crossings(lat.nbr, x, Te, dx, threshold, Te > threshold, np.flatnonzero(hot))
    # projections element by element (not a BLAS product): each point's value is then the same
    # whichever rank and position it has
    along = pts[:, 0] * d[0] + pts[:, 1] * d[1]
    across = pts[:, 0] * -d[1] + pts[:, 1] * d[0]
    inf = np.inf
    lo = [along.min(), across.min(), pts[:, 2].min()] if pts.size else [inf, inf, inf]
    hi = [along.max(), across.max()] if pts.size else [-inf, -inf]
    lo, hi = _reduce(comm, np.array(lo), MPI.MIN), _reduce(comm, np.array(hi), MPI.MAX)
    volume = _exact_sum(comm, _volume_cells(lat.nbr, Te, T.size, dx, threshold))
    out.update(length_m=float(hi[0] - lo[0]), width_m=float(hi[1] - lo[1]), depth_m=float(top - lo[2]),
               volume_m3=float(volume * dx ** 3))
    return out


# ------------------------------------------------------------------------------------- probes

def probe_line(start, end, n) -> np.ndarray:
    """n points evenly spaced on the segment from start to end, both included, (n, 3)."""
    if int(n) < 1:
        raise ValueError(f"probe_line: n must be at least 1, got {n}")
    s = np.linspace(0.0, 1.0, int(n)) if int(n) > 1 else np.zeros(1)
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    return a[None, :] + s[:, None] * (b - a)[None, :]


def _allreduce(comm, local):
    if comm is None:
        return local
    total = np.empty_like(local)
    comm.Allreduce(local, total)             # MPI.SUM, the default
    return total


class ProbeInterpolator:
    """T at probe points from the particles by linear moving least squares (the corrected kernel):
    T_p = sum_b W_pb T_b, exact for any linear field wherever the probe's neighbourhood is not
    degenerate: in the interior, on and just above the top surface, on edges and at corners.

    x (n, 3) the particles of this rank, h the smoothing length, points (m, 3) the probes, comm an
    mpi4py communicator (or None for one process); every rank holds only its particles and gets
    the same values (construction and ``values`` are collective).

    Weights.  For probe p and each particle b within 2 h (on any rank), w_b = W(|x_b - p|, h) and
    P_b = [1, (x_b - p) / h]; the moment matrix M_p = sum_b w_b P_b P_b^T (4 x 4, summed over the
    ranks: one allreduce of m x 17 numbers at construction, with the neighbour counts) gives the
    effective weights W_pb = w_b P_b^T M_p^-1 e_1, which reproduce 1 and x - p exactly (sum_b W_pb = 1,
    sum_b W_pb (x_b - p) = 0).  ``values`` is then one allreduce of m numbers per call.
    Shepard fallback, per probe: where M_p is degenerate, i.e. fewer than 4 neighbours or its
    reciprocal condition number (smallest / largest eigenvalue) below RCOND_MIN = 1e-8 (the
    neighbours all in a plane or on a line), the probe uses W_pb = w_b / sum_b w_b: constants exact,
    but it reads the field at the weights' centroid (O(h) off for a linear field).  On a lattice this
    happens only above the body, where a single particle layer is in reach: from 1.45 dx above the top
    surface at h = 1.5 dx (2.44 dx at h = 2 dx), i.e. about 2 h - 1.55 dx; up to there MLS
    extrapolates.  Attributes: ``W`` (m, n) sparse, the effective weights of this rank's particles;
    ``fallback`` (m,) bool, True where the probe fell back to Shepard; ``rcond`` (m,) the reciprocal
    condition numbers of M_p; ``neighbours`` (m,) the particles within 2 h on all ranks; ``moments``
    (m, 4, 4) the M_p.

    Accuracy, measured on a cubic lattice at h = 1.5 dx (tests/test_process_outputs.py):
    * a linear field (T ~ 300 K) is reproduced to round-off, relative error <= 2e-14 at random probes
      in the interior, on the top surface, 0.5 dx above it, on body edges and at corners (rcond >= 0.009
      there, the least 0.5 dx outside a corner); it grows as the neighbourhood degenerates, 1e-11 at 1.4 dx above the surface (rcond 4e-7);
    * a quadratic field has the O(h^2) error 0.5 sum_b W_pb (x_b - p)^T H (x_b - p) (second order
      exactly: 4.00x smaller per halving of dx at fixed h / dx).  For T = a z^2: 0.27 |a| h^2 in the
      interior (as Shepard), 0.022 in the top particle layer, 0.34 on the top surface (0.26 at
      h = 2 dx, 0.23 at 2.5 dx), 0.89 at 0.5 dx above it; where Shepard at the surface adds the O(h)
      bias 0.45 h |dT/dz| (it reads the field 0.45 h below the probe, 0.24 h in the top layer);
    * sum_b |W_pb| (the amplification of noise in T): 1.00 in the interior, 1.05 in the top layer,
      1.98 on the surface, 2.6 on an edge, 3.0 at a corner or 0.5 dx above the surface, at most 4.9
      before the fallback.
    A probe with no particle within 2 h on any rank is outside the body: ValueError on every rank."""

    RCOND_MIN = 1e-8

    def __init__(self, x, h, points, comm=None, kernel="wendland_c2"):
        x = np.asarray(x, dtype=float).reshape(-1, 3)
        self.points = np.asarray(points, dtype=float).reshape(-1, 3)
        self.h, self.comm = float(h), comm
        self.n_local = x.shape[0]
        m = self.points.shape[0]
        W_of, _ = KERNELS[kernel]
        pairs = cKDTree(self.points).sparse_distance_matrix(cKDTree(x), SUPPORT * self.h, output_type="ndarray")
        w = W_of(pairs["v"], self.h)
        keep = w > 0
        i, j, w = pairs["i"][keep], pairs["j"][keep], w[keep]
        P = np.column_stack([np.ones(i.size), (x[j] - self.points[i]) / self.h])
        local = np.zeros((m, 17))
        upper = [(a, b) for a in range(4) for b in range(a, 4)]
        for a, b in upper:
            local[:, 4 * a + b] = np.bincount(i, weights=w * P[:, a] * P[:, b], minlength=m)
        local[:, 16] = np.bincount(i, minlength=m)
        total = _allreduce(comm, local)
        M = total[:, :16].reshape(m, 4, 4)
        for a, b in upper:
            M[:, b, a] = M[:, a, b]
        self.moments, self.neighbours = M, np.rint(total[:, 16]).astype(np.int64)
        empty = np.flatnonzero(~(M[:, 0, 0] > 0))
        if empty.size:
            k = int(empty[0])
            p = self.points[k]
            raise ValueError(f"probe {k} at ({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) m is outside the body: "
                             f"no particle within 2 h = {SUPPORT * self.h:.4g} m"
                             + (f" ({empty.size} such probes)" if empty.size > 1 else ""))
        ev = np.linalg.eigvalsh(M)                               # ascending, M symmetric PSD
        self.rcond = np.clip(ev[:, 0], 0.0, None) / ev[:, -1]
        self.fallback = (self.neighbours < 4) | ~(self.rcond >= self.RCOND_MIN)
        coef = np.zeros((m, 4))
        coef[:, 0] = 1.0 / M[:, 0, 0]                            # Shepard
        good = ~self.fallback
        if good.any():
            e1 = np.zeros((int(good.sum()), 4, 1))
            e1[:, 0, 0] = 1.0
            coef[good] = np.linalg.solve(M[good], e1)[:, :, 0]
        self.W = sparse.csr_matrix((w * np.einsum("nk,nk->n", P, coef[i]), (i, j)), shape=(m, self.n_local))

    def values(self, T_local) -> np.ndarray:
        """(m,) the probe temperatures from this rank's particle temperatures (collective)."""
        T_local = np.asarray(T_local, dtype=float).reshape(-1)
        if T_local.size != self.n_local:
            raise ValueError(f"ProbeInterpolator.values: {T_local.size} temperatures for {self.n_local} particles")
        return _allreduce(self.comm, self.W @ T_local)


class ProbeHistory:
    """The thermal history at probe points: ``add(t, values)`` at every time step, then
    ``summary()`` (per probe) and ``rows()`` (a CSV: t_s, then T of each probe, ``header()``).

    Between samples T is taken linear in t: the time above the threshold and the crossing times are
    those of this interpolant (exact for a piecewise-linear history with kinks at the samples, else
    O(dt^2)); the peak is the largest sample (low by at most max|T''| dt^2 / 8).  ``threshold``
    None: peaks only (time_above_s, the cooling rate and above_at_end are None)."""

    def __init__(self, points, threshold):
        self.points = np.asarray(points, dtype=float).reshape(-1, 3)
        self.threshold = None if threshold is None else float(threshold)
        self.t, self.T = [], []

    def add(self, t, values):
        values = np.asarray(values, dtype=float).reshape(-1)
        if values.size != self.points.shape[0]:
            raise ValueError(f"ProbeHistory.add: {values.size} values for {self.points.shape[0]} probes")
        if self.t and not t > self.t[-1]:
            raise ValueError(f"ProbeHistory.add: time {t} does not follow {self.t[-1]}")
        self.t.append(float(t))
        self.T.append(values.copy())

    def header(self) -> list:
        return ["t_s"] + [f"T{k}_K" for k in range(self.points.shape[0])]

    def rows(self) -> list:
        return [(t, *map(float, T)) for t, T in zip(self.t, self.T)]

    def summary(self) -> list:
        """Per probe: x_m, y_m, z_m, peak_K, t_peak_s (the largest sample), time_above_s (total
        time above the threshold, crossings interpolated), cooling_rate_K_per_s (positive when
        cooling: (T_k - T_k+1) / dt over the last sample interval in which T falls through the
        threshold; None if it never does), t_cool_s (that crossing's interpolated time), above_at_end
        (still above at the last sample: time_above_s then ends there)."""
        t = np.array(self.t)
        T = np.array(self.T).reshape(t.size, self.points.shape[0])
        thr = self.threshold
        out = []
        for k, p in enumerate(self.points):
            row = {"x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]), "peak_K": None, "t_peak_s": None,
                   "time_above_s": 0.0, "cooling_rate_K_per_s": None, "t_cool_s": None, "above_at_end": False}
            if t.size:
                Tk = T[:, k]
                i = int(np.argmax(Tk))
                row.update(peak_K=float(Tk[i]), t_peak_s=float(t[i]))
                if thr is None:
                    row.update(time_above_s=None, above_at_end=None)
                    out.append(row)
                    continue
                row.update(above_at_end=bool(Tk[-1] > thr), time_above_s=_time_above(t, Tk, thr))
                row.update(_last_cooling(t, Tk, thr))
            out.append(row)
        return out


def _time_above(t, T, thr) -> float:
    """Time the piecewise-linear interpolant of the samples spends above thr."""
    dt = np.diff(t)
    a, b = T[:-1], T[1:]
    up0, up1 = a > thr, b > thr
    share = np.where(up0 & up1, 1.0, 0.0)
    down = up0 & ~up1
    rise = ~up0 & up1
    share[down] = (a[down] - thr) / (a[down] - b[down])
    share[rise] = (b[rise] - thr) / (b[rise] - a[rise])
    return float((share * dt).sum())


def _last_cooling(t, T, thr) -> dict:
    """The last sample interval in which T falls through thr: its crossing time and (T_k - T_k+1)/dt."""
    falls = np.flatnonzero((T[:-1] > thr) & (T[1:] <= thr))
    if not falls.size:
        return {}
    k = int(falls[-1])
    dt = t[k + 1] - t[k]
    drop = T[k] - T[k + 1]
    return {"cooling_rate_K_per_s": float(drop / dt), "t_cool_s": float(t[k] + dt * (T[k] - thr) / drop)}
