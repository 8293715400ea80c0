"""Surface losses: convection (Newton cooling) and radiation from the body's free surface to an
ambient, on the flat faces of a cuboid or on a curved (detected) surface.

The law.  A particle a with exposed area A_a exchanges, per unit area, the flux

    q(T_s) = h (T_s - T_inf) + eps sigma (T_s^4 - T_inf^4)        [W/m^2, T absolute]

with the ambient T_inf = T0 + ``temperature`` (material.T0 the absolute temperature of the solver's
zero: every temperature key is a rise above it, this one included), at its surface temperature T_s.
The particle's temperature T0 + T_a sits half a cell inside the surface (the cells' outer faces are
the body's surface, SPEC 5.5), so the heat crosses half a cell of conduction and then the film in
series: T_s solves

    T_s + r_a q(T_s) = T0 + T_a,      r_a = dx / (2 k_a),

and P_a = -A_a q(T_s) is the particle's power, with dP_a/dT_a = -A_a q'(T_s) / (1 + r_a q'(T_s)),
q' = h + 4 eps sigma T_s^3.  For convection alone this is
P_a = -h A_a (T_a - temperature) / (1 + h dx / (2 k_a)), in closed form (without the half cell the
loss is first-order in dx: 1.7 % of the ambient too warm at 15 per side on the Robin slab of
tests/test_surface_loss.py); with radiation T_s is found by Newton's method per particle
(f(T_s) = T_s + r q(T_s) - T_a is increasing and convex for T_s >= 0, so the iteration converges
from any start, monotonically after its first step; to round-off in two or three iterations from
the last step's T_s).  With r_a = 0 the law is the bare
P_a = -eps sigma A_a ((T0 + T_a)^4 - T_inf^4) and its Jacobian -4 eps sigma A_a (T0 + T_a)^3.  Each
surface element radiates to the ambient only: no view factors, no exchange between parts of the body
that see each other (in a powder bed's gaps the radiative loss is an upper bound).

A term that acts at every step and depends on the temperature (terms.StateTerm), with its Jacobian
for the implicit schemes and its power for the energy audit.

The explicit limit.  The term adds |dP_a/dT_a| / (m_a c_a) to the explicit limit's |lambda_max|
(stability.with_rate).  Radiation's grows as T_s^3, so the bound is taken at ``max_temperature``
(absolute; T_s lies between T_inf and T0 + T_a, so it holds while every particle stays at or below
it), and the run is held to it: a state term cannot stop the stepper, so when a particle with
exposed area is handed to the term above ``max_temperature`` (or below absolute zero) the term
returns NaN for it, the stepper's guard stops the run after that step (exit 3, "non-finite
temperature"; last_good/ holds the state before, the first one over the bound, reached by a step
taken from below it) and the term says why on stderr, naming the key. Every state the scheme
evaluates therefore lies within the bound the limit was set for.  The default, 5000 K, lies above
the boiling point of the common engineering metals (Al 2743, Fe 3134, Ni 3186, Ti 3560 K; not W, Re,
Ta): a model without vaporisation is outside its validity beyond it anyway; raise it for a
refractory metal.  The half cell caps each face's rate at
A q' / (1 + r q') / (m c) < 2 k / (rho c dx^2) = 2 D / dx^2 whatever q', so the term can shorten the
limit by at most a few times the conduction operator's own scale: negligible for a metal (the
AM-Bench IN625 plate, emissivity 0.4, estimated: 4e2 against 5e4 1/s), 44 % on the stiff test of
tests/test_surface_loss.py (k = 0.1 W/(m K), emissivity 1 at 4000 K on every face, corner cells with
three faces), where euler is measured stable at 1.05 times the limit and unstable at 1.2 (still
inside conduction's own limit): the bound is needed and near tight.  r_a uses the particle's k at T0
(particles.k) for a temperature-dependent material too.

Area.  ``area = "faces"``: the listed flat ``faces`` of a cuboid, each particle's cell faces on them
(dx^2 each: a corner cell of two chosen faces has 2 dx^2).  ``area = "detect"``: the whole free
surface of any body, from the lattice: every cell face of a solid particle that borders an empty
lattice cell (neither solid nor wall: a Dirichlet face is not free) is exposed.  A face on a plane
of the body's flat part (the cuboid's faces, the base or substrate's sides, bottom and top, the
footprint's column that clips a powder bed) is flat and counts dx^2.  The other faces are a
staircase of a curved surface: a plane with unit normal n is tiled by sum_i |n_i| dx^2 of cell faces
per unit of its area, so each such face of particle a counts dx^2 / |n_a|_1, with n_a the Marrone
normal of the particle (the "surface" product; the nearest detected particle's normal for a particle
the detection did not flag).  The estimator is unbiased on a lattice plane of any orientation when
n_a is exact.  Measured (tests/test_surface_loss.py), the dome of the hemisphere (2 pi R |z_base|)
at 19 / 37 / 55 / 73 / 91 per side (R / dx = 7.9 to 38): -3.8 / -1.3 / -0.68 / -0.36 / -0.23 %; the
seven fused spheres of powder-cluster above the substrate at r / dx = 4.2 / 6.3 / 9.5 / 15.8:
-14.9 / -9.4 / -4.9 / -2.6 %, which is the lattice's body and not the estimator (with the exact
normals -15.1 / -8.7 / -4.2 / -2.9 %): the crevices at the necks and at the substrate contacts
narrower than a cell are filled or empty, so their surface is not there.  The same faces weighted by
n_a . e_face (the projection, second-order in an exact normal's error) do not converge
(+0.37 / +0.90 / +1.19 % at 55 / 73 / 91 per side): the Marrone normal's error (6 degrees on average
at every resolution, it sees the staircase within its fixed support in cells) is correlated with the
particle's own faces, and |n|_1 averages it out where the projection does not.  The half-cell
correction carries over unchanged: r_a = dx / (2 k_a), the distance along the normal at which the
tangent-plane ghosts and the beam-entry depth place the surface (SPEC 5.5). (The geometric mean
depth of the centres of a lattice plane's exposed particles is dx / (2 |n|_1), 0.36-0.39 dx on the
hemisphere; the solver's conduction sees its boundary at dx / 2.)  ``"auto"`` (default): faces on a
cuboid, detect otherwise.

Scene table ``[surface_loss]``: ``h`` [W/(m^2 K)] (0: no convection), ``emissivity`` (0..1, 0: no
radiation; the effect is active when either is > 0), ``temperature`` [K, the ambient as a rise above
material.T0], ``max_temperature`` [K absolute, with radiation], ``area``, ``faces`` (with area
"faces"; default the top face, zmax).
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import cKDTree

from ..errors import SceneError
from ..geometry import base_top
from ..materials import SIGMA
from .base import Effect



MAX_TEMPERATURE = 5000.0          # K absolute, default of surface_loss.max_temperature (module doc)
NEWTON_ITERATIONS = 60
AREAS = ("auto", "faces", "detect")

_FACE_AXES = {"xmin": (0, -1), "xmax": (0, 1), "ymin": (1, -1), "ymax": (1, 1), "zmin": (2, -1), "zmax": (2, 1)}
_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])


def area_mode(scene) -> str:
    """surface_loss.area resolved: "faces" on a cuboid and "detect" otherwise for "auto"."""
    mode = scene.surface_loss.area
    if mode == "auto":
        return "faces" if scene.geometry.shape == "cuboid" else "detect"
    return mode


def is_active(scene) -> bool:
    return scene.surface_loss.h > 0 or scene.surface_loss.emissivity > 0


def needs_surface(scene) -> bool:
    """The loss needs the Marrone detection's normals: detected area on a body with curved faces
    (on a cuboid every exposed face is flat)."""
    return is_active(scene) and area_mode(scene) == "detect" and scene.geometry.shape != "cuboid"


class SurfaceExchange:
    """The state term: convection and radiation of the rows with exposed area (most have none).

    ``rows``: indices into this rank's rows; ``area`` [m^2] and ``resistance`` r = dx / (2 k) [m^2 K/W]
    per such row; ``T0`` and ``max_temperature`` absolute [K], ``ambient_rise`` the ambient above T0."""

    def __init__(self, rows, area, resistance, *, h, emissivity, T0, ambient_rise, max_temperature):
        self.name = "surface_loss"
        self.rows = np.asarray(rows, dtype=np.int64)
        self.area = np.asarray(area, dtype=float)
        self.r = np.asarray(resistance, dtype=float)
        self.h, self.eps, self.T0 = float(h), float(emissivity), float(T0)
        self.ambient_rise = float(ambient_rise)
        self.ambient = self.T0 + self.ambient_rise                  # T_inf, absolute
        self.max_temperature = float(max_temperature)
        self.radiates = self.eps > 0
        self.g = self.h * self.area / (1.0 + self.h * self.r)      # W/K: the convective conductance
        self._es, self._ambient4 = self.eps * SIGMA, self.ambient ** 4
        self._Ts = None                  # the last surface temperatures (Newton's start)
        self._cache = None
        self._warned = False

    # -- the law -------------------------------------------------------------------------
    def _flux(self, Ts):
        """q(T_s) [W/m^2] and q'(T_s) [W/(m^2 K)] at absolute surface temperatures T_s."""
        Ts3 = Ts * Ts * Ts
        q = self.h * (Ts - self.ambient) + self._es * (Ts3 * Ts - self._ambient4)
        dq = self.h + 4.0 * self._es * Ts3
        return q, dq

    def _surface_temperature(self, Tabs):
        """T_s of every row: Newton on T_s + r q(T_s) = Tabs from the last call's T_s (the state moves
        little per step: two or three iterations), or from Tabs."""
        Ts = self._Ts if self._Ts is not None else Tabs.copy()
        tol = 1e-13 * max(float(Tabs.max(initial=0.0)), self.ambient, 1.0)
        for _ in range(NEWTON_ITERATIONS):
            q, dq = self._flux(Ts)
            step = (Ts + self.r * q - Tabs) / (1.0 + self.r * dq)
            Ts -= step
            if float(np.abs(step).max(initial=0.0)) <= tol:
                break
        self._Ts = Ts
        return Ts

    def _solve(self, T):
        """(P_a, dP_a/dT_a) of the rows at rise T (this rank's rows), cached for the last T."""
        Ta = T[self.rows]
        if self._cache is not None and np.array_equal(self._cache[0], Ta):
            return self._cache[1], self._cache[2]
        if not self.radiates:
            p = -self.g * (Ta - self.ambient_rise)
            dp = -self.g
        else:
            Tabs = self.T0 + Ta
            bad = None
            if not (Tabs.min(initial=0.0) >= 0.0 and Tabs.max(initial=0.0) <= self.max_temperature):
                bad = ~((Tabs >= 0.0) & (Tabs <= self.max_temperature))      # also NaN
                self._refuse(Tabs[bad])
                Tabs = np.where(bad, self.ambient, Tabs)
                self._Ts = None
            Ts = self._surface_temperature(Tabs)
            q, dq = self._flux(Ts)
            p = -self.area * q
            dp = -self.area * dq / (1.0 + self.r * dq)
            if bad is not None:
                p[bad] = np.nan
                dp[bad] = np.nan
                self._Ts = None
        self._cache = (Ta.copy(), p, dp)
        return p, dp

    def _refuse(self, Tabs):
        """A particle is outside the temperatures the explicit limit was set for: the term returns
        NaN there (the stepper's guard stops the run) and says why, once."""
        if self._warned:
            return
        self._warned = True
        worst = float(np.nanmax(Tabs)) if np.isfinite(Tabs).any() else float("nan")
        print(f"sphpetsc: surface_loss: a surface particle reached {worst:.6g} K (absolute), outside "
              f"[0, surface_loss.max_temperature = {self.max_temperature:.6g} K], the range the radiation's "
              "explicit stability limit was set for: the run stops here (raise surface_loss.max_temperature)",
              file=sys.stderr, flush=True)

    # -- terms.StateTerm -----------------------------------------------------------------
    def add(self, t, T, out):
        p, _ = self._solve(T)
        out[self.rows] += p

    def add_jacobian(self, t, T, diag):
        _, dp = self._solve(T)
        diag[self.rows] += dp

    def power(self, t, T) -> float:
        p, _ = self._solve(T)
        return float(np.sum(p))

    def rate_bound(self, heat_capacity) -> float:
        """max_a A_a q'/(1 + r_a q') / (m_a c_a) with q' at max_temperature (its largest there):
        x / (1 + r x) grows with x, and q' with T_s <= max_temperature."""
        dq = self.h + (4.0 * self.eps * SIGMA * self.max_temperature ** 3 if self.radiates else 0.0)
        rate = self.area * dq / (1.0 + self.r * dq) / heat_capacity[self.rows]
        return float(rate.max(initial=0.0))

    @property
    def total_area(self) -> float:
        """This rank's exposed area [m^2]."""
        return float(self.area.sum())


# ---------------------------------------------------------------------------------------------
# Exposed areas.

def _cell_keys(ijk, shape):
    return (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]


def exposed_faces(cell_all, cell_rows, dx):
    """The cell faces of the rows (cell centres ``cell_rows``) that border no cell of ``cell_all``
    (every particle, solid and wall): (row index, direction index into _DIRECTIONS) per face."""
    lo = cell_all.min(axis=0)
    ijk_all = np.rint((cell_all - lo) / dx).astype(np.int64) + 1
    shape = ijk_all.max(axis=0) + 2
    keys = np.sort(_cell_keys(ijk_all, shape))
    ijk = np.rint((cell_rows - lo) / dx).astype(np.int64) + 1
    rows, dirs = [], []
    for d, e in enumerate(_DIRECTIONS):
        k = _cell_keys(ijk + e, shape)
        pos = np.minimum(np.searchsorted(keys, k), keys.size - 1)
        r = np.flatnonzero(keys[pos] != k)
        rows.append(r)
        dirs.append(np.full(r.size, d))
    return np.concatenate(rows), np.concatenate(dirs)


def flat_planes(scene):
    """The planes of the body's flat part as (axis, side, value): the cuboid's six faces; for the
    hemisphere and the powder layer the base's (substrate's) sides, bottom and top face (outward
    faces on the sides at any height: the footprint's column clips a powder bed there)."""
    lx, ly, lz = scene.body_size
    zb = base_top(scene)
    return ((0, -1, -lx / 2), (0, 1, lx / 2), (1, -1, -ly / 2), (1, 1, ly / 2), (2, -1, zb - lz), (2, 1, zb))


def detected_areas(cell_all, cell_rows, dx, planes, x_surface=None, n_surface=None, n_rows=None):
    """Exposed area [m^2] of each row (area = "detect", module doc): dx^2 per face on one of
    ``planes`` ((axis, side, value)), dx^2 / |n_a|_1 per other exposed face, n_a the row's detected
    unit normal (``n_rows``, zero where not detected) or else the nearest detected particle's
    (``x_surface``, ``n_surface``).  Returns (area per row, flat area per row)."""
    n = cell_rows.shape[0]
    rows, dirs = exposed_faces(cell_all, cell_rows, dx)
    e = _DIRECTIONS[dirs]
    axis = np.argmax(np.abs(e), axis=1)
    side = e[np.arange(e.shape[0]), axis]
    coord = cell_rows[rows, axis] + 0.5 * dx * side
    flat = np.zeros(rows.size, dtype=bool)
    for ax, sd, value in planes:
        flat |= (axis == ax) & (side == sd) & (np.abs(coord - value) < 1e-6 * dx)
    flat_area = dx * dx * np.bincount(rows[flat], minlength=n).astype(float)
    curved_count = np.bincount(rows[~flat], minlength=n).astype(float)
    need = np.flatnonzero(curved_count > 0)
    l1 = np.ones(n)
    if need.size:
        normal = np.zeros((need.size, 3)) if n_rows is None else np.array(n_rows[need], dtype=float)
        missing = np.linalg.norm(normal, axis=1) < 0.5
        if missing.any() and x_surface is not None and len(x_surface):
            _, j = cKDTree(x_surface).query(cell_rows[need[missing]], k=1)
            normal[missing] = n_surface[j]
            missing[:] = False
        if missing.any():             # nothing detected at all: the row's own curved faces' mean direction
            own = np.zeros((n, 3))
            for p in range(3):
                own[:, p] = np.bincount(rows[~flat], weights=e[~flat, p], minlength=n)
            normal[missing] = own[need[missing]]
        norm = np.linalg.norm(normal, axis=1)
        l1[need] = np.where(norm > 0, np.abs(normal).sum(axis=1) / np.maximum(norm, 1e-300), 1.0)
    return flat_area + dx * dx * curved_count / l1, flat_area


def face_areas(scene, cell_rows, dx):
    """Exposed area [m^2] of each row (area = "faces"): dx^2 per cell face on a chosen face."""
    half = 0.5 * np.asarray(scene.body_size)
    top = np.array([half[0], half[1], 0.0])          # the body spans [-L/2, L/2]^2 x [-Lz, 0]
    exposed = np.zeros(cell_rows.shape[0])
    for face in scene.surface_loss.faces:
        axis, side = _FACE_AXES[face]
        plane = top[axis] if side > 0 else top[axis] - 2 * half[axis]
        exposed += np.abs(cell_rows[:, axis] - plane) < 0.5 * dx * (1 + 1e-9)
    return dx * dx * exposed


class SurfaceLoss(Effect):
    name = "surface_loss"
    table = "surface_loss"
    schema = {
        "h": ("float", 0.0, (lambda v: v >= 0, "must be >= 0")),      # heat transfer coefficient, W/(m^2 K)
        "emissivity": ("float", 0.0, (lambda v: 0 <= v <= 1, "must lie in [0, 1]")),
        "temperature": ("float", 0.0, None),                           # ambient, K above material.T0
        "max_temperature": ("float", MAX_TEMPERATURE, (lambda v: v > 0, "must be > 0")),   # K absolute
        "area": ("str", "auto", (lambda v: v in AREAS, "must be one of " + ", ".join(map(repr, AREAS)))),
        "faces": ("faces", ("zmax",), (lambda v: len(v) > 0, "must name at least one face")),
    }

    @staticmethod
    def active(scene):
        return is_active(scene)

    def needs(self, scene):
        return ("surface",) if needs_surface(scene) else ()

    def provides(self, scene):
        return ("term:surface_loss",)

    def label(self, scene):
        kinds = [k for k, on in (("convection", scene.surface_loss.h > 0),
                                 ("radiation", scene.surface_loss.emissivity > 0)) if on]
        return f"surface_loss ({' + '.join(kinds)}, {area_mode(scene)})"

    def build(self, ctx):
        s, parts = ctx.scene, ctx.particles
        sl = s.surface_loss
        mode = area_mode(s)
        T0 = s.material.T0
        ambient = T0 + sl.temperature
        if sl.emissivity > 0:
            if ambient < 0:
                raise SceneError(f"surface_loss.temperature: the ambient T0 + temperature = {ambient:g} K "
                                 "is below absolute zero")
            if sl.max_temperature < max(ambient, T0):
                raise SceneError(f"surface_loss.max_temperature: {sl.max_temperature:g} K is below the ambient "
                                 f"({ambient:g} K) or material.T0 ({T0:g} K)")
        cell, dx = parts.cell[ctx.owned], parts.dx
        if mode == "faces":
            if s.geometry.shape != "cuboid":
                raise SceneError(f"surface_loss.area: \"faces\" are the flat faces of a cuboid only (geometry.shape = "
                                 f"{s.geometry.shape!r}); use \"detect\" for the whole free surface")
            walls = set(sl.faces) & set(s.boundary.dirichlet)
            if walls:
                raise SceneError(f"surface_loss.faces: {', '.join(sorted(walls))} held by boundary.dirichlet")
            area = face_areas(s, cell, dx)
        else:
            found = ctx["surface"] if needs_surface(s) else None
            area, _ = detected_areas(
                parts.cell, cell, dx, flat_planes(s),
                x_surface=None if found is None else found.x,
                n_surface=None if found is None else found.normals,
                n_rows=None if found is None else found.normal_rows[:cell.shape[0]])
        rows = np.flatnonzero(area > 0)
        r = dx / (2.0 * parts.k[ctx.owned][rows])
        term = SurfaceExchange(rows, area[rows], r, h=sl.h, emissivity=sl.emissivity, T0=T0,
                               ambient_rise=sl.temperature, max_temperature=sl.max_temperature)
        return {"term:surface_loss": term}
