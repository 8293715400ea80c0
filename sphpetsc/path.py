"""The laser spot's path over the top of the body: where the beam axis is at time t, and how much
power the beam carries then.

One definition, used by the deposition, the diagnostics, the plots, the analytic oracle, the FEM
reference and the cross-checks.  Every way of describing a path (the scene's straight constant-
speed pass, a scan-path file of any dialect, a ``[scan]`` raster) normalises to a ScanPath: a
sequence of Segments, contiguous in time, each moving the spot at constant velocity from x0 to x1
over [t0, t1] with constant power (0: laser off).  Before the first segment the spot sits at the
first segment's start and after the last at its end, with the laser off.

Positions are in the scene frame, m; z (z = 0 at the top surface) is carried for the files' sake
but the spot's position is its lateral (x, y): the beam runs along -z into the body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_GL3_X, _GL3_W = np.polynomial.legendre.leggauss(3)
_TIME_EPS = 1e-12        # relative: segment ends closer than this to a step's ends are the step's ends


@dataclass(frozen=True)
class Segment:
    t0: float            # s
    t1: float            # s, > t0 (a zero-length row of a file is dropped by its reader)
    x0: tuple            # (x, y, z) at t0, m
    x1: tuple            # (x, y, z) at t1, m
    power: float         # W the beam carries (before the absorbed fraction eta); 0 = laser off

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    @property
    def speed(self) -> float:
        return math.hypot(self.x1[0] - self.x0[0], self.x1[1] - self.x0[1]) / self.duration

    @property
    def moves(self) -> bool:
        return (self.x1[0], self.x1[1]) != (self.x0[0], self.x0[1])

    def at(self, t):
        """(x, y) at times t inside the segment (clipped to it)."""
        s = np.clip((np.asarray(t, dtype=float) - self.t0) / self.duration, 0.0, 1.0)
        return (self.x0[0] + s * (self.x1[0] - self.x0[0]), self.x0[1] + s * (self.x1[1] - self.x0[1]))


class ScanPath:
    """A beam's path: contiguous constant-velocity, constant-power segments (see the module doc).

    ``linear``: (x0, y0, velocity) when the path is the scene's straight pass along +x (the case
    the closed-form moving solution and the paper's figures know); None for any other path."""

    def __init__(self, segments, linear=None, source: str = ""):
        segments = tuple(segments)
        if not segments:
            raise ValueError("a scan path needs at least one segment")
        for i, s in enumerate(segments):
            if not (s.t1 > s.t0):
                raise ValueError(f"segment {i}: t1 = {s.t1!r} is not after t0 = {s.t0!r}")
            if s.power < 0 or not math.isfinite(s.power):
                raise ValueError(f"segment {i}: power {s.power!r} must be finite and >= 0")
            if i and abs(s.t0 - segments[i - 1].t1) > _TIME_EPS * max(abs(s.t0), 1e-300):
                raise ValueError(f"segment {i}: starts at t = {s.t0!r}, the previous one ends at "
                                 f"{segments[i - 1].t1!r} (segments must be contiguous)")
        self.segments = segments
        self.linear = linear
        self.source = source
        self.t_start = segments[0].t0
        self.t_end = segments[-1].t1
        self._t0 = np.array([s.t0 for s in segments])
        self._t1 = np.array([s.t1 for s in segments])
        self._p0 = np.array([s.x0[:2] for s in segments], dtype=float)
        self._p1 = np.array([s.x1[:2] for s in segments], dtype=float)
        self._power = np.array([s.power for s in segments], dtype=float)

    # --- constructors -----------------------------------------------------------------------
    @classmethod
    def linear_pass(cls, x0: float, y0: float, velocity: float, t_end: float, power: float):
        """The scene's default path: from (x0, y0) at t = 0 along +x at ``velocity`` until t_end."""
        x1 = x0 + velocity * t_end
        seg = Segment(0.0, float(t_end), (x0, y0, 0.0), (x1, y0, 0.0), float(power))
        return cls([seg], linear=(float(x0), float(y0), float(velocity)), source="laser.x0/y0/velocity")

    # --- where and how bright ---------------------------------------------------------------
    def _index(self, t):
        """Index of the segment holding each t (the first before the start, the last after the end)."""
        return np.clip(np.searchsorted(self._t1, t, side="right"), 0, len(self.segments) - 1)

    def centre(self, t):
        """(x, y) of the spot centre at time(s) t, each with the shape of t."""
        t = np.asarray(t, dtype=float)
        i = self._index(t)
        span = self._t1[i] - self._t0[i]
        s = np.clip((t - self._t0[i]) / span, 0.0, 1.0)
        p = self._p0[i] + s[..., None] * (self._p1[i] - self._p0[i])
        return p[..., 0], p[..., 1]

    def power(self, t):
        """Power [W] at time(s) t (right-continuous; 0 outside the path)."""
        t = np.asarray(t, dtype=float)
        inside = (t >= self.t_start) & (t < self.t_end)
        return np.where(inside, self._power[self._index(t)], 0.0)

    def pieces(self, t0: float, t1: float):
        """The segments' parts inside [t0, t1]: (ta, tb, segment) with tb > ta, in time order."""
        out = []
        lo = max(int(np.searchsorted(self._t1, t0, side="right")), 0)
        for seg in self.segments[lo:]:
            if seg.t0 >= t1:
                break
            ta, tb = max(seg.t0, t0), min(seg.t1, t1)
            if tb > ta:
                out.append((ta, tb, seg))
        return out

    def lit(self, t0: float, t1: float) -> bool:
        """Whether the beam carries power anywhere in [t0, t1)."""
        return any(seg.power > 0 for _, _, seg in self.pieces(t0, t1))

    def energy(self, t0: float, t1: float) -> float:
        """Energy [J] the beam carries over [t0, t1] (before eta)."""
        return float(sum((tb - ta) * seg.power for ta, tb, seg in self.pieces(t0, t1)))

    def quadrature(self, t0: float, t1: float, max_travel: float):
        """Times and power weights [W] for averaging the source over [t0, t1]:
        sum_k w_k f(centre(t_k)) = 1/(t1 - t0) int P(t) f(centre(t)) dt for f smooth along each piece.

        Split at every segment end inside the step (turns, jumps, power changes), unlit pieces
        dropped, each lit piece in sub-intervals over which the spot moves at most ``max_travel``
        with 3 Gauss-Legendre nodes each (one node where it does not move: exact).  The weights
        sum exactly to the step's mean power (energy / (t1 - t0)) up to round-off."""
        if not t1 > t0:
            return np.array([float(t0)]), np.array([float(self.power(t0))])
        times, weights = [], []
        for ta, tb, seg in self.pieces(t0, t1):
            if seg.power <= 0:
                continue
            if not seg.moves:
                times.append(np.array([0.5 * (ta + tb)]))
                weights.append(np.array([seg.power * (tb - ta)]))
                continue
            n_sub = max(1, math.ceil(seg.speed * (tb - ta) / max_travel))
            edges = np.linspace(ta, tb, n_sub + 1)
            mid, half = 0.5 * (edges[1:] + edges[:-1]), 0.5 * (edges[1:] - edges[:-1])
            times.append((mid[:, None] + half[:, None] * _GL3_X[None, :]).ravel())
            weights.append((seg.power * half[:, None] * _GL3_W[None, :]).ravel())
        if not times:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(times), np.concatenate(weights) / (t1 - t0)

    # --- summaries ----------------------------------------------------------------------------
    @property
    def moving(self) -> bool:
        """Whether the spot moves while lit, or the power changes (the source is not constant)."""
        lit = [s for s in self.segments if s.power > 0]
        return len(self.segments) > 1 or any(s.moves for s in lit)

    @property
    def max_lit_speed(self) -> float:
        """The fastest the spot moves while the laser is on, m/s."""
        return max((s.speed for s in self.segments if s.power > 0), default=0.0)

    @property
    def max_power(self) -> float:
        return float(self._power.max())

    def lit_points(self, t_end: float | None = None) -> np.ndarray:
        """(k, 2) ends of the lit pieces up to t_end: the polyline the lit spot covers."""
        t_end = self.t_end if t_end is None else t_end
        pts = []
        for ta, tb, seg in self.pieces(self.t_start, t_end):
            if seg.power > 0:
                pts.extend([seg.at(ta), seg.at(tb)])
        return np.array(pts, dtype=float).reshape(-1, 2)

    def bbox(self, t_end: float | None = None):
        """(xmin, xmax, ymin, ymax) the lit spot centre covers up to t_end (the whole path
        when nothing is lit)."""
        pts = self.lit_points(t_end)
        if pts.size == 0:
            pts = np.vstack([self._p0, self._p1])
        return float(pts[:, 0].min()), float(pts[:, 0].max()), float(pts[:, 1].min()), float(pts[:, 1].max())

    def distance_to_track(self, xy: np.ndarray, t_end: float | None = None) -> np.ndarray:
        """Lateral distance of points (n, 2) to the lit track up to t_end (to the path's start
        when nothing was lit), m."""
        xy = np.asarray(xy, dtype=float)
        pts = self.lit_points(t_end)
        if pts.size == 0:
            return np.hypot(xy[:, 0] - self._p0[0, 0], xy[:, 1] - self._p0[0, 1])
        best = np.full(xy.shape[0], np.inf)
        for a, b in zip(pts[0::2], pts[1::2]):
            ab = b - a
            L2 = float(ab @ ab)
            s = np.zeros(xy.shape[0]) if L2 == 0 else np.clip((xy - a) @ ab / L2, 0.0, 1.0)
            best = np.minimum(best, np.hypot(*(xy - a - s[:, None] * ab).T))
        return best

    def as_rows(self):
        """(t0, t1, x0, y0, z0, x1, y1, z1, power) per segment, for files and summaries."""
        return [(s.t0, s.t1, *s.x0, *s.x1, s.power) for s in self.segments]

    def __len__(self):
        return len(self.segments)

    def __repr__(self):
        return (f"ScanPath({len(self.segments)} segments, t {self.t_start:g} .. {self.t_end:g} s, "
                f"source {self.source!r})")
