"""Brute-force checks of the surface treatments (mirror, corrected) and the fourth-order Laplacian.

Each assembled operator (conduction.assemble_rows, its treatment built the way effects.heat_conduction
builds it) is compared entry by entry with an O(N^2) sum written here from the formulas of SPEC
section 4 and the docstrings of conduction.py, treatments.py and kernels.py, on bodies of a few hundred particles.
Nothing of the code under test is reused except the kernel wendland_c2_F (brute-force tested in
test_operator.py), the scene/particle/layout set-up and, for "corrected", the Marrone detection
output (flags and normals: an input of the treatment, tested in test_surface.py).

The brute force, in particle-id order, builds the pair factor G[a, b] (a solid, b any particle)
as the real pair plus every ghost of b that a sees; then L_ab = -V_a V_b K_ab G_ab (b solid),
L_aa = sum_b V_a V_b K_ab G_ab and wall_diag_a = the same sum over wall particles b.
"""
import itertools
import math
from functools import lru_cache

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from sphpetsc import surface
from sphpetsc.conduction import assemble_rows
from sphpetsc.geometry import build_particles, free_planes
from sphpetsc.kernels import wendland_c2_F
from sphpetsc.partition import local_particles, make_layout
from sphpetsc.scene import load_scene
from sphpetsc.treatments import MirrorPlanes, TangentPlanes

RATIO = 2.0 / 3.0        # fourth order: h2 = (2/3) h (kernels.fourth_order_F docstring)
RTOL = 1e-12             # entry-by-entry agreement, relative to the largest entry


# ---------------------------------------------------------------------------------------------
# bodies and the assembled operators

class Body:
    def __init__(self, case, overrides):
        self.scene = s = load_scene(case, list(overrides))
        self.p = p = build_particles(s)
        self.lay = make_layout(p, 1, 0)
        self.ids = local_particles(p, self.lay, 2.0 * s.h)
        self.n = p.n_solid
        self.x = p.x                     # id order: solid first, then walls
        self.h = s.h
        self.dx = p.dx
        # one rank: every particle is local, so the local set is a permutation of all ids
        assert np.array_equal(np.sort(self.ids), np.arange(p.n))

    def detection(self):
        """The Marrone surface particles (ids, sorted) and their normals, as effects.SurfaceDetection
        gathers them."""
        s, p, lay, ids = self.scene, self.p, self.lay, self.ids
        sp = s.surface
        params = surface.SurfaceParameters(threshold=sp.threshold, scan_factor=sp.scan_factor,
                                           angle=np.radians(sp.scan_angle_deg), idw_radius=sp.idw_radius)
        rows = surface.detect(p.x[ids], p.volume[ids], ~p.wall[ids], lay.n_local, h=s.h, dx=p.dx,
                              kernel=s.sph.kernel, params=params)
        sid, normal = lay.owned[rows.flag], rows.normal[rows.flag]
        order = np.argsort(sid)
        return sid[order], normal[order]

    def assembled(self, treatment, laplacian):
        """(L, wall_diag) of the code, rows and columns in particle-id order (as in
        test_operator.test_matrix_symmetric_conservative_and_brute_force)."""
        s, p, lay, ids = self.scene, self.p, self.lay, self.ids
        opts = dict(h=s.h, kernel=s.sph.kernel, mean=s.sph.conductivity_mean, laplacian=laplacian)
        if treatment == "mirror":
            opts["treatment"] = MirrorPlanes(tuple(free_planes(s)))
        elif treatment == "corrected":
            sid, normal = self.detection()
            opts["treatment"] = TangentPlanes.at_nearest(p.x[ids], p.x[sid], normal, p.dx, 2.0 * s.h)
        rows = assemble_rows(p, lay, ids, **opts)
        back = lay.row_of[:self.n]                    # row of each solid id
        return rows.matrix.toarray()[np.ix_(back, back)], rows.wall_diag[back]


@lru_cache(maxsize=None)
def body(case, overrides):
    return Body(case, overrides)


@lru_cache(maxsize=None)
def assembled(case, overrides, treatment, laplacian):
    return body(case, overrides).assembled(treatment, laplacian)


# ---------------------------------------------------------------------------------------------
# the brute force

@lru_cache(maxsize=None)
def lattice_second_moment(h_ratio):
    """-sum_b F(|X_b|, h_ratio) X_b,1^2 over the infinite cubic lattice of unit spacing, b != 0:
    a direct sum over every lattice point inside the support (F vanishes beyond 2 h_ratio)."""
    n = math.floor(2.0 * h_ratio)
    total = 0.0
    for X in itertools.product(range(-n, n + 1), repeat=3):
        r = math.sqrt(X[0] ** 2 + X[1] ** 2 + X[2] ** 2)
        if 0 < r < 2.0 * h_ratio:
            total -= float(wendland_c2_F(r, h_ratio)) * X[0] ** 2
    return total


def pair_factor(laplacian, dx):
    """F(r, h) of the operator: Wendland C2, or the fourth-order combination
    a F(r, h2) / m(h2) - a ratio^2 F(r, h) / m(h), h2 = ratio h, a = 1 / (1 - ratio^2),
    m the lattice second moment at h / dx (a dimensionless lattice sum: F(l r, l h) = l^-5 F(r, h),
    so the sum over the lattice of spacing dx equals the unit-lattice one)."""
    if laplacian == "standard":
        return wendland_c2_F
    a = 1.0 / (1.0 - RATIO ** 2)

    def F4(r, h):
        m_h = lattice_second_moment(h / dx)
        m_h2 = lattice_second_moment(RATIO * h / dx)
        return a * wendland_c2_F(r, RATIO * h) / m_h2 - a * RATIO ** 2 * wendland_c2_F(r, h) / m_h
    return F4


def cuboid_free_faces(b):
    """The free faces of a cuboid body as (axis, value): the outer faces of the cells the particles
    sit in (SPEC 4: particles at the cell centres, the surface half a cell beyond the outer layer),
    less the Dirichlet faces of the scene."""
    assert b.scene.geometry.shape == "cuboid"
    xs = b.x[:b.n]
    lo, hi = xs.min(axis=0) - 0.5 * b.dx, xs.max(axis=0) + 0.5 * b.dx
    faces = {"xmin": (0, lo[0]), "xmax": (0, hi[0]), "ymin": (1, lo[1]), "ymax": (1, hi[1]),
             "zmin": (2, lo[2]), "zmax": (2, hi[2])}
    return [plane for name, plane in faces.items() if name not in b.scene.boundary.dirichlet]


def mirror_reflections(faces):
    """Every combination of free faces on distinct axes: for each axis none or one of its faces,
    not none on all three (faces, edges and corners).  Returns [(value or None per axis)]."""
    per_axis = [[None] + [value for axis, value in faces if axis == a] for a in range(3)]
    return [combo for combo in itertools.product(*per_axis) if any(v is not None for v in combo)]


def brute_force_G(b, treatment, laplacian, tangent=None):
    """Pair factors G[a, b] (n_solid, n): the real pair plus the ghosts of b that a sees."""
    F = pair_factor(laplacian, b.dx)
    xs, x = b.x[:b.n], b.x
    G = F(cdist(xs, x), b.h)
    if treatment == "mirror":
        for combo in mirror_reflections(cuboid_free_faces(b)):
            ghost = x.copy()
            for axis, value in enumerate(combo):
                if value is not None:
                    ghost[:, axis] = 2.0 * value - ghost[:, axis]
            # a ghost of every particle (solid or wall) carrying its temperature; a particle farther
            # than the support from a plane has no ghost within reach of a real particle, so making
            # ghosts of all of them changes nothing
            G += F(cdist(xs, ghost), b.h)
    elif treatment == "corrected":
        point, normal, has = tangent
        offset = np.einsum("ij,ij->i", point, normal)        # plane of p: y . n_p = offset_p
        # a particle's own image in its own plane, R_p x_p; a reflection is an isometry, so
        # |x_a - R_a x_b| = |R_a x_a - x_b|
        image = x - 2.0 * (np.einsum("ij,ij->i", x, normal) - offset)[:, None] * normal
        # a's ghost of b: b reflected in a's plane, if b is inside the body as seen from it
        b_in_a = normal[:b.n] @ x.T - offset[:b.n, None]                  # (a, b)
        t1 = np.where((b_in_a < 0) & has[:b.n, None], F(cdist(image[:b.n], x), b.h), 0.0)
        # b's ghost of a: a reflected in b's plane, if a is inside the body as seen from it
        a_in_b = xs @ normal.T - offset[None, :]                           # (a, b)
        t2 = np.where((a_in_b < 0) & has[None, :], F(cdist(xs, image), b.h), 0.0)
        # the pair weight: the mean of the two ghosts
        G += 0.5 * t1 + 0.5 * t2
    G[np.arange(b.n), np.arange(b.n)] = 0.0       # a particle's own image carries no flux
    return G


def brute_force_tangent_planes(b):
    """Every particle's tangent plane: at its nearest detected surface particle, half a cell beyond
    it along the (outward) normal.  Every particle gets one (no distance cut-off): the code's
    cut-off (no plane beyond 2h + dx) must not change the operator."""
    sid, normal = b.detection()
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0)       # detected normals are unit
    xs_surf = b.x[sid]
    d = cdist(b.x, xs_surf)
    nearest = d.min(axis=1)
    # On a lattice a particle is often exactly as far from two surface particles with different
    # planes (at edges); which one the code takes is cKDTree's tie-break.  The brute force takes the
    # same one, after checking it is a nearest.
    j = cKDTree(xs_surf).query(b.x, k=1)[1]
    assert np.allclose(d[np.arange(b.x.shape[0]), j], nearest, rtol=1e-12, atol=0)
    n = normal[j]
    return xs_surf[j] + 0.5 * b.dx * n, n, np.ones(b.x.shape[0], dtype=bool)


def brute_force(b, treatment, laplacian):
    tangent = brute_force_tangent_planes(b) if treatment == "corrected" else None
    G = brute_force_G(b, treatment, laplacian, tangent)
    p = b.p
    V, k = p.volume, p.k
    w = V[:b.n, None] * V[None, :] * (k[:b.n, None] + k[None, :]) * G      # arithmetic mean
    L = -w[:, :b.n].copy()
    L[np.diag_indices(b.n)] = w.sum(axis=1)
    return L, w[:, b.n:].sum(axis=1)


# ---------------------------------------------------------------------------------------------
# cases: a few hundred particles each

def _opts(per_side, h_ratio, *more):
    return (f"particles.per_side={per_side}", f"sph.h_ratio={h_ratio}", *more)


MIXED = ("static-cuboid", _opts(7, 1.5, "boundary.dirichlet=['xmin','ymax','zmin']"))   # walls + free faces
DIRICHLET = ("static-cuboid", _opts(5, 2.0))                    # walls on four sides and the bottom
NEUMANN = ("neumann-cuboid", _opts(7, 1.5))                    # every face free, 7 x 7 x 4
NEUMANN_WIDE = ("neumann-cuboid", _opts(7, 2.0))
HEMISPHERE = ("hemisphere", _opts(13, 1.5))                    # 812 particles, curved + flat faces

MODES = [
    ("mirror", "standard", MIXED), ("mirror", "standard", NEUMANN), ("mirror", "standard", NEUMANN_WIDE),
    ("corrected", "standard", NEUMANN), ("corrected", "standard", HEMISPHERE),
    ("corrected", "standard", MIXED),
    ("none", "fourth_order", DIRICHLET), ("none", "fourth_order", NEUMANN),
    ("mirror", "fourth_order", MIXED), ("mirror", "fourth_order", NEUMANN),
    ("corrected", "fourth_order", NEUMANN), ("corrected", "fourth_order", HEMISPHERE),
]
IDS = [f"{t}-{lap}-{case}-{'-'.join(o.split('=')[1] for o in ov[:2])}"
       + ("-mixed" if len(ov) > 2 else "") for t, lap, (case, ov) in MODES]


@pytest.mark.parametrize("treatment,laplacian,case", MODES, ids=IDS)
def test_operator_equals_brute_force(treatment, laplacian, case):
    b = body(*case)
    L, wall = assembled(*case, treatment, laplacian)
    ref_L, ref_wall = brute_force(b, treatment, laplacian)
    scale = np.abs(ref_L).max()
    assert np.abs(L - ref_L).max() <= RTOL * scale
    assert np.abs(wall - ref_wall).max() <= RTOL * scale
    # the treatment changed something (the comparison is not plain against plain)
    plain, _ = assembled(*case, "none", "standard")
    assert np.abs(L - plain).max() > 1e-3 * scale


@pytest.mark.parametrize("treatment,laplacian,case", MODES, ids=IDS)
def test_operator_structure(treatment, laplacian, case):
    """Symmetric, conservative (row sums = wall coupling, zero without walls), negative
    semi-definite; an M-matrix without the fourth-order combination."""
    b = body(*case)
    L, wall = assembled(*case, treatment, laplacian)
    scale = np.abs(L).max()
    assert np.abs(L - L.T).max() <= RTOL * scale
    assert np.abs(L.sum(axis=1) - wall).max() <= RTOL * scale
    if b.scene.boundary.dirichlet:
        assert wall.min() < 0
    else:
        assert np.all(wall == 0.0)
    # no growing mode, fourth order included: the largest eigenvalue is round-off without walls
    # (measured |lambda_max| <= 2.2e-15 |lambda_min|) and negative with them (-0.023 .. -0.13)
    ev = np.linalg.eigvalsh(0.5 * (L + L.T))
    assert ev.max() <= 1e-12 * abs(ev.min())
    off = L - np.diag(np.diag(L))
    if laplacian == "standard":
        assert off.min() >= 0.0 and np.all(wall <= 0.0)
    else:
        # negative weights exist (measured: min off-diagonal -1.1e-3 .. -5.6e-3 of the largest entry)
        assert off.min() < -5e-4 * scale


def test_fourth_order_sign_pattern():
    """Without ghosts an off-diagonal entry is -V^2 K F4(r): positive for the near neighbours,
    negative beyond the zero of F4, in particular for every pair beyond 2 h2 (only the subtracted
    wide kernel acts there)."""
    b = body(*DIRICHLET)
    L, _ = assembled(*DIRICHLET, "none", "fourth_order")
    r = cdist(b.x[:b.n], b.x[:b.n])
    pair = (r > 0) & (r < 2 * b.h)
    F4 = pair_factor("fourth_order", b.dx)(r, b.h)
    assert np.all(np.sign(L[pair]) == -np.sign(F4[pair]))
    beyond = pair & (r >= 2 * RATIO * b.h)
    assert beyond.any() and np.all(L[beyond] < 0)
    nearest = pair & (r < 1.01 * b.dx)
    assert np.all(L[nearest] > 0)


# ---------------------------------------------------------------------------------------------
# consistency: the mirror and fourth-order claims in physical form

def test_lattice_second_moment_near_one():
    """The continuous Wendland kernel has -int F x^2 dV = 1; the lattice sum deviates by under 2 %
    (measured: 0.98231 at h/dx = 1, 0.98193 at 4/3, 1.00062 at 1.5, 0.99941 at 2, 1.000035 at 2.5)."""
    for h_ratio, measured in ((1.0, 0.98231), (4 / 3, 0.98193), (1.5, 1.00062), (2.0, 0.99941)):
        assert lattice_second_moment(h_ratio) == pytest.approx(measured, abs=1e-5)


@pytest.mark.parametrize("case", [NEUMANN, NEUMANN_WIDE], ids=["h1.5", "h2.0"])
@pytest.mark.parametrize("laplacian", ["standard", "fourth_order"])
def test_mirror_reproduces_quadratic_at_faces(case, laplacian):
    """T = (x_axis - face)^2 is even about that face and constant along the other axes, so with
    mirror ghosts every row whose support does not reach the opposite face sees the complete
    lattice, faces, edges and corners included: (L T)_a / (V k) = lap(T) * m = 2 m(h/dx) exactly
    (standard), 2 exactly (fourth order, normalised by the lattice moments)."""
    b = body(*case)
    L, _ = assembled(*case, "mirror", laplacian)
    V, k = b.p.volume[0], b.scene.material.k
    m = lattice_second_moment(b.h / b.dx) if laplacian == "standard" else 1.0
    xs = b.x[:b.n]
    checked = 0
    faces = cuboid_free_faces(b)
    for axis, value in faces:
        T = (xs[:, axis] - value) ** 2
        opposite = [v for a, v in faces if a == axis and v != value]
        far = np.ones(b.n, dtype=bool)
        for v in opposite:
            far &= np.abs(xs[:, axis] - v) >= 2 * b.h
        if not far.any():          # the body is thinner than the support on this axis
            continue
        lap = L @ T / (V * k)
        assert np.allclose(lap[far], 2.0 * m, rtol=1e-10, atol=0)
        checked += far.sum()
    assert checked > b.n / 2


def test_fourth_order_interior_reproduces_quadratic():
    """Deep inside the lattice the fourth-order Laplacian of x^2 + y^2 + z^2 is 6 exactly (its
    two kernels are normalised by their lattice second moments); the standard one gives 6 m."""
    case = ("neumann-cuboid", _opts(9, 1.5, "geometry.size=[1e-4,1e-4,1e-4]"))
    b = body(*case)
    xs = b.x[:b.n]
    T = (xs ** 2).sum(axis=1)
    lo, hi = xs.min(axis=0), xs.max(axis=0)
    interior = np.all((xs - lo >= 2 * b.h - 0.5 * b.dx) & (hi - xs >= 2 * b.h - 0.5 * b.dx), axis=1)
    assert interior.sum() == 27
    V, k = b.p.volume[0], b.scene.material.k
    for laplacian, want in (("fourth_order", 6.0), ("standard", 6.0 * lattice_second_moment(1.5))):
        L, _ = assembled(*case, "none", laplacian)
        assert np.allclose((L @ T)[interior] / (V * k), want, rtol=1e-10, atol=0)


def test_corrected_is_mirror_on_flat_faces_away_from_edges():
    """treatments.py: "on a flat face it is the mirror treatment".  On an 11^3 cube (every face
    free, h = 1.5 dx) the rows whose ghosts matter (within 2h - dx/2 of one face) agree with mirror
    to round-off where every other face is at least 2h + 1.5 dx away (measured: 7e-16 of the largest
    entry there; 1.6e-3 at 2h + 0.5 dx, where the Marrone normals of the neighbours' nearest
    surface particles tilt towards the edge).  At edges and corners only the nearest face is
    mirrored (measured difference 0.27 of the largest entry)."""
    case = ("neumann-cuboid", _opts(11, 1.5, "geometry.size=[1e-4,1e-4,1e-4]"))
    b = body(*case)
    C, _ = assembled(*case, "corrected", "standard")
    M, _ = assembled(*case, "mirror", "standard")
    P, _ = assembled(*case, "none", "standard")
    xs = b.x[:b.n]
    lo, hi = xs.min(axis=0) - 0.5 * b.dx, xs.max(axis=0) + 0.5 * b.dx        # the faces
    dist = np.sort(np.hstack([xs - lo, hi - xs]), axis=1)                    # (n, 6), nearest first
    rows = (dist[:, 0] < 2 * b.h - 0.5 * b.dx) & (dist[:, 1] >= 2 * b.h + 1.5 * b.dx - 1e-9 * b.dx)
    assert rows.sum() == 6 * 2 * 9
    scale = np.abs(M).max()
    assert np.abs(M[rows] - P[rows]).max(axis=1).min() > 1e-2 * scale      # the ghosts matter there
    assert np.abs(C[rows] - M[rows]).max() <= RTOL * scale
    edge = dist[:, 1] < 0.5 * b.dx * (1 + 1e-9)
    assert np.abs(C[edge] - M[edge]).max() > 0.1 * scale
