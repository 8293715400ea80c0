"""The Gaussian Beer-Lambert beam and its energy-conserving deposition (SPEC section 2).

A point sample of Q at a particle centre over-counts the steep exp(-alpha d) profile when
alpha dx is not small (0.4 to 0.65 here).  Instead each particle receives the integral of Q over
its cell: along the beam exp(-alpha d_top) - exp(-alpha d_bot) (exact), across it the Gaussian
integrated over the cell's lateral extent with erf (exact), so on a lattice whose cells tile
each beam column the deposited power sums, to round-off, to the absorbed power
eta P * (fraction of the beam inside the footprint) * (1 - exp(-alpha L)).  With the caustic
radius w(d) the lateral fraction varies with depth, and the depth integral over the cell is
done by Gauss-Legendre (8 nodes; the integrand is smooth on a cell).

A spot on a path (path.ScanPath: lines, turns, laser-off jumps, dwells, power changes) deposits
the source averaged over each time step: the path's quadrature splits the step at every segment
end and puts Gauss-Legendre nodes on sub-intervals over which the spot moves at most w0/10, with
each node weighted by the power then, so a fast spot does not jump from sample to sample and the
energy of a step is what the path puts into it, whatever dt is and wherever the step falls.

The volumetric Gaussian (laser.shape = "gaussian", AdditiveFOAM's and 3DThesis's source; scene.py
SCHEMA["laser"] has the definitions): the lateral profile is the same separable Gaussian with the
1/e radii w_x = sqrt(2) sigma_x, w_y = sqrt(2) sigma_y (the G-matrix machinery with one radius per
axis), the depth factor the half-Gaussian's share of the cell, erf(d_bot/(sqrt 2 sigma_z)) -
erf(d_top/(sqrt 2 sigma_z)) (exact), so a column of cells below the entry surface telescopes to
erf(L/(sqrt 2 sigma_z)) and the total is eta P times the share of the source inside the body, as
for Beer-Lambert.  The path quadrature is the same (its travel limit in the narrower radius).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import erf, erfc

from .path import ScanPath

_DEPTH_NODES, _DEPTH_WEIGHTS = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True, eq=False)
class Beam:
    eta: float            # absorbed fraction; the path carries the power
    w0: float
    alpha: float
    caustic: bool
    rayleigh: float
    waist_depth: float
    path: ScanPath        # the spot centre and the power over time
    direction: tuple
    shape: str = "beer_lambert"   # or "gaussian": the volumetric Gaussian (module docstring)
    widths: tuple = ()            # "gaussian": the lateral 1/e radii (w_x, w_y) = sqrt(2) (sigma_x, sigma_y)
    sigma_z: float = 0.0          # "gaussian": sigma of the half-Gaussian in depth

    @classmethod
    def from_laser(cls, las, path):
        d = np.asarray(las.direction, dtype=float)
        shape = getattr(las, "shape", "beer_lambert")
        extra = {}
        if shape == "gaussian":
            sx, sy, sz = las.sigmas
            extra = dict(shape=shape, widths=(math.sqrt(2.0) * sx, math.sqrt(2.0) * sy), sigma_z=sz)
        return cls(eta=las.eta, w0=las.w0, alpha=las.alpha, caustic=las.radius == "caustic",
                   rayleigh=las.rayleigh_length, waist_depth=las.waist_depth, path=path,
                   direction=tuple(d / np.linalg.norm(d)), **extra)

    @classmethod
    def all_from_scene(cls, scene) -> list:
        return [cls.from_laser(las, path) for las, path in zip(scene.lasers, scene.paths) if las.enabled]

    @property
    def lateral_radii(self) -> tuple:
        """The lateral 1/e radii (along x, along y) of a constant-radius beam."""
        return self.widths if self.shape == "gaussian" else (self.w0, self.w0)

    def depth_share(self, top, bot):
        """Share of the beam's power per unit cross-section absorbed between the depths top <= bot
        below the entry surface: Beer-Lambert's e^{-alpha top} - e^{-alpha bot}, or the
        half-Gaussian's erf difference (erfc's in its tail, where erf rounds to 1)."""
        if self.shape != "gaussian":
            return np.exp(-self.alpha * top) - np.exp(-self.alpha * bot)
        s = math.sqrt(2.0) * self.sigma_z
        a, b = np.asarray(top, dtype=float) / s, np.asarray(bot, dtype=float) / s
        return np.where(a > 1.0, erfc(a) - erfc(b), erf(b) - erf(a))

    def radius(self, depth):
        """1/e radius w at a depth below the entry surface."""
        if not self.caustic:
            return np.full_like(np.asarray(depth, dtype=float), self.w0)
        return self.w0 * np.sqrt(1.0 + ((np.asarray(depth) - self.waist_depth) / self.rayleigh) ** 2)

    def centre(self, t):
        return self.path.centre(t)

    @property
    def moving(self) -> bool:
        return self.path.moving

    def time_nodes(self, t0, t1):
        """Times and absorbed-power weights [W] averaging the source over [t0, t1]: the path's
        quadrature (split at its segment ends, the spot moving at most w0/10 between nodes, the
        narrower lateral radius for an elliptic Gaussian) times
        eta.  Empty when the laser is off throughout."""
        times, weights = self.path.quadrature(t0, t1, max_travel=SPOT_TRAVEL_W0 * min(self.lateral_radii))
        return times, self.eta * weights


SPOT_TRAVEL_W0 = 0.1      # the spot moves at most this many w0 between time nodes (and per auto step)


def _fraction(lo, hi, centre, w):
    """Share of a unit 1-D Gaussian exp(-s^2/w^2)/(sqrt(pi) w) between lo and hi."""
    return 0.5 * (erf((hi - centre) / w) - erf((lo - centre) / w))


def _sampled_fraction(u, centre, w, nodes, dx):
    """The Gaussian sampled at u, normalised so that its samples at the lattice's cell centres
    ``nodes`` along this axis sum to the exact share of the beam over the lattice's extent.

    The shape is the point value (what an SPH particle represents); the total is exact.  A
    cell average instead smears the Gaussian's curvature into the particle values (several
    per cent at 2-3 w0 from the spot at dx = 0.2 w0)."""
    u = np.asarray(u, dtype=float)
    w = np.broadcast_to(np.asarray(w, dtype=float), u.shape)
    lo, hi = nodes.min() - 0.5 * dx, nodes.max() + 0.5 * dx
    out = np.empty(u.shape)
    for wv in np.unique(w):
        sel = w == wv
        total = np.exp(-((nodes - centre) / wv) ** 2).sum()
        # a spot far off the lattice: every sample underflows, and so does its share
        norm = _fraction(lo, hi, centre, wv) / total if total > 0 else 0.0
        out[sel] = np.exp(-((u[sel] - centre) / wv) ** 2) * norm
    return out


@dataclass(frozen=True, eq=False)
class BeamEntry:
    """How the beam sees the body: what the deposition needs of each particle.  Provided by the
    depth effects (a declared flat top, or the detected surface)."""
    depth: np.ndarray          # (n_local,) depth of each owned cell centre below the entry surface, NaN: unreached
    lateral: np.ndarray        # (n_local, 2) owned cell centres in the beam's lateral frame
    nodes: tuple               # the distinct lateral cell-centre coordinates of the whole lattice, per axis
    lateral_all: np.ndarray | None = None   # detected depth only: (n_solid, 2) every solid particle, row order
    reached_all: np.ndarray | None = None   # (n_solid,) detected depth only: the columns are normalised


class BeamSource:
    """The beams as a per-step source term (terms.SourceTerm): ``fill(t0, t1, out)`` writes the
    power per owned particle [W], averaged over the step, into ``out`` and returns this rank's
    total.  ``lit(t0, t1)``: whether any beam carries power in the step (when none does the stepper
    does no source work at all).  ``moving`` is False only when every beam's source is constant over
    the whole run (one static segment lasting it), so it is filled once."""

    def __init__(self, deposition, beams, end_time: float):
        self.deposition, self.beams = deposition, list(beams)
        self.name = "laser"
        self.moving = any(b.moving or b.path.t_start > 0 or b.path.t_end < end_time for b in self.beams)
        self._extra = None

    def lit(self, t0, t1) -> bool:
        return any(b.path.lit(t0, t1) for b in self.beams)

    def fill(self, t0, t1, out) -> float:
        total = self.deposition.fill(self.beams[0], t0, t1, out)
        for beam in self.beams[1:]:
            if self._extra is None:
                self._extra = np.empty(out.shape)
            total += self.deposition.fill(beam, t0, t1, self._extra)
            out += self._extra
        return total


@dataclass(frozen=True)
class Deposition:
    """What the deposition needs of each receiving particle, computed once (particles are static)."""
    lateral: np.ndarray   # (n, 2) cell centre in the beam's lateral frame (x, y for a -z beam)
    depth: np.ndarray     # (n,) depth of the cell centre below the entry surface (NaN: unreached)
    dx: float
    nodes: tuple = None   # (cell centres along lateral axis 1, along axis 2): point-sample mode
    _fixed: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def _lateral(self, axis, u, centre, w):
        if self.nodes is None:
            half = 0.5 * self.dx
            return _fraction(u - half, u + half, centre, w)
        return _sampled_fraction(u, centre, w, self.nodes[axis], self.dx)

    def _lateral_rows(self, axis, u, centres, w):
        """(K, len(u)): the lateral share along ``axis`` at positions u for each of K spot centres."""
        c = np.asarray(centres, dtype=float)[:, None]
        if self.nodes is None:
            half = 0.5 * self.dx
            return _fraction(u[None, :] - half, u[None, :] + half, c, w)
        nodes = self.nodes[axis]
        lo, hi = nodes.min() - 0.5 * self.dx, nodes.max() + 0.5 * self.dx
        total = np.exp(-((nodes[None, :] - c) / w) ** 2).sum(axis=1)
        share = _fraction(lo, hi, c[:, 0], w)
        norm = np.divide(share, total, out=np.zeros_like(share), where=total > 0)   # see _sampled_fraction
        return norm[:, None] * np.exp(-((u[None, :] - c) / w) ** 2)

    def _constant_radius_factors(self, beam):
        """What does not change while a constant-radius spot moves: per reached particle the depth
        factor, the distinct lateral x and y positions and each particle's index into them (on a
        lattice the particles' columns form a small grid of x and y values)."""
        fixed = self._fixed.get(id(beam))
        if fixed is None:
            reach = np.flatnonzero(np.isfinite(self.depth))
            lat, d = self.lateral[reach], self.depth[reach]
            half = 0.5 * self.dx
            along = beam.depth_share(np.maximum(d - half, 0.0), d + half)
            ux, ix = np.unique(lat[:, 0], return_inverse=True)
            uy, iy = np.unique(lat[:, 1], return_inverse=True)
            ix, iy = ix.ravel(), iy.ravel()
            grid = ux.size * uy.size <= 4 * max(reach.size, 1)
            fixed = dict(reach=reach, everywhere=reach.size == self.depth.size, along=along, ux=ux, uy=uy,
                         ix=ix, iy=iy, grid=grid)
            if grid:
                col = ix * uy.size + iy
                fixed.update(col=col, along_per_col=np.bincount(col, weights=along, minlength=ux.size * uy.size))
            self._fixed[id(beam)] = fixed
        return fixed

    def power(self, beam: Beam, t0: float, t1: float) -> np.ndarray:
        """Power [W] each particle receives, averaged over [t0, t1]."""
        out = np.empty(self.depth.shape)
        self.fill(beam, t0, t1, out)
        return out

    def fill(self, beam: Beam, t0: float, t1: float, out: np.ndarray) -> float:
        """power() written into ``out`` (e.g. a PETSc Vec's array); returns its sum, W."""
        times, weights = beam.time_nodes(t0, t1)
        if times.size == 0 or not weights.any():
            out[:] = 0.0
            return 0.0
        if beam.caustic:
            out[:] = self._caustic_power(beam, times, weights)
            return float(out.sum())
        # The lateral Gaussian is separable: fx(x; t_k) fy(y; t_k), so the step's average is the
        # small matrix G = sum_k weight_k fx_k fy_k^T on the distinct (x, y) of the lattice's
        # columns, gathered per particle: one pass over the particles per step, whatever the
        # path does within the step.
        fixed = self._constant_radius_factors(beam)
        cx, cy = beam.centre(times)
        wx, wy = beam.lateral_radii
        fx = self._lateral_rows(0, fixed["ux"], cx, wx)
        fy = self._lateral_rows(1, fixed["uy"], cy, wy)
        reach = fixed["reach"]
        if fixed["grid"]:
            G = ((fx * weights[:, None]).T @ fy).ravel()
            if fixed["everywhere"]:
                np.take(G, fixed["col"], out=out)
                out *= fixed["along"]
            else:
                out[:] = 0.0
                out[reach] = fixed["along"] * G[fixed["col"]]
            return float(G @ fixed["along_per_col"])
        value = np.zeros(reach.size)
        for k in range(times.size):
            value += weights[k] * fx[k, fixed["ix"]] * fy[k, fixed["iy"]]
        out[:] = 0.0
        out[reach] = fixed["along"] * value
        return float(out.sum())

    def _caustic_power(self, beam: Beam, times, weights) -> np.ndarray:
        """The caustic radius: alpha exp(-alpha s) fx(w(s)) fy(w(s)) integrated over each cell's depth."""
        out = np.zeros(self.depth.shape)
        reach = np.isfinite(self.depth)
        if not reach.any():
            return out
        lat = self.lateral[reach]
        d = self.depth[reach]
        half = 0.5 * self.dx
        top = np.maximum(d - half, 0.0)
        bot = d + half
        mid, hw = 0.5 * (top + bot), 0.5 * (bot - top)
        acc = np.zeros(d.shape)
        cx, cy = beam.centre(times)
        for node, wnode in zip(_DEPTH_NODES, _DEPTH_WEIGHTS):
            s = mid + hw * node
            w = beam.radius(s)
            lateral = np.zeros(d.shape)
            for k in range(times.size):
                lateral += weights[k] * self._lateral(0, lat[:, 0], cx[k], w) * self._lateral(1, lat[:, 1], cy[k], w)
            acc += wnode * hw * beam.alpha * np.exp(-beam.alpha * s) * lateral
        out[reach] = acc
        return out


class ColumnNormalised:
    """Deposition on a detected (approximate) depth, made energy-exact column by column.

    The IDW depth of SPEC 5.4 is not exactly spaced by dx down a column, so the cell integrals
    of a column would not telescope.  Each beam column (particles sharing a lateral lattice cell)
    is scaled so that it receives what an ideal stack of its reached cells, starting at the
    entry surface, absorbs: the detected depths shape the profile, the column total is exact.
    Columns span ranks, hence the reductions over ``comm``."""

    def __init__(self, deposition, column, ideal, ideal_column, n_columns, comm):
        self.deposition, self.column, self.ideal = deposition, column, ideal
        self.ideal_column, self.n_columns, self.comm = ideal_column, n_columns, comm

    def power(self, beam, t0, t1):
        raw = self.deposition.power(beam, t0, t1)
        reach = self.column >= 0
        local = np.bincount(self.column[reach], weights=raw[reach], minlength=self.n_columns)
        total = np.empty_like(local)
        self.comm.Allreduce(local, total)             # MPI.SUM, the default
        target = np.bincount(self.ideal_column, weights=self.ideal.power(beam, t0, t1),
                             minlength=self.n_columns)
        scale = np.divide(target, total, out=np.zeros_like(total), where=total > 0)
        out = np.zeros_like(raw)
        out[reach] = raw[reach] * scale[self.column[reach]]
        return out

    def fill(self, beam, t0, t1, out) -> float:
        """power() written into ``out``; returns its sum (this rank's), W."""
        out[:] = self.power(beam, t0, t1)
        return float(out.sum())


def column_deposition(deposition, lateral_all, reached_all, comm, owned_rows):
    """Build ColumnNormalised from the lateral cell coordinates of all solid particles (every rank
    holds them, gathered in global row order) and which of them the beam reaches; ``owned_rows``
    are this rank's places in those arrays (its rows rstart..rend-1, not its ids)."""
    dx = deposition.dx
    # relative to the lattice corner: column centres at half-integer multiples of dx would round
    # half-to-even and merge neighbouring columns (even lattices)
    key = np.round((lateral_all - lateral_all.min(axis=0)) / dx).astype(np.int64)
    uniq, col_all = np.unique(key, axis=0, return_inverse=True)
    col_all = col_all.ravel()
    col_all[~reached_all] = -1
    n_col = uniq.shape[0]
    count = np.bincount(col_all[reached_all], minlength=n_col)
    # the ideal stacks: count cells per column below a flat entry at depth 0
    ideal_col = np.repeat(np.arange(n_col), count)
    start = np.repeat(np.cumsum(count) - count, count)
    k = np.arange(ideal_col.size) - start
    centre = np.zeros((n_col, 2))
    np.add.at(centre, col_all[reached_all], lateral_all[reached_all])
    centre /= np.maximum(count, 1)[:, None]
    ideal = Deposition(lateral=centre[ideal_col], depth=(k + 0.5) * dx, dx=dx, nodes=deposition.nodes)
    return ColumnNormalised(deposition, col_all[owned_rows], ideal, ideal_col, n_col, comm)
