"""Particle lattices: the body's cells, jitter, and the wall layers on Dirichlet faces.

Particles sit at the centres of the cubic cells (side dx) that tile the body (SPEC section 4),
so the body's surface is the outer faces of those cells.  Frame: origin at the top of the body
on the beam axis at t = 0 (the cuboid's top-face centre, the hemisphere's apex, the powder
layer's nominal top), z up.

Wall particles are the cells of the lattice continued beyond each Dirichlet face, as many layers
as the kernel support 2h covers; a cell beyond several faces (an edge or corner) is a wall cell
only if all of those faces are Dirichlet.  Walls are not unknowns: they hold T = T_wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .kernels import SUPPORT
from .errors import SceneError


@dataclass(frozen=True)
class Particles:
    """All particles, solid first (ids 0..n_solid-1), then walls (ids n_solid..)."""
    x: np.ndarray          # (n, 3) positions, m
    cell: np.ndarray       # (n, 3) centres of the undisturbed lattice cells (deposition, output)
    wall: np.ndarray       # (n,) bool
    volume: np.ndarray     # (n,) m^3
    rho: np.ndarray
    cp: np.ndarray
    k: np.ndarray
    dx: float
    warnings: tuple = ()   # what the build changed in the body (floating spheres dropped)
    wall_temperature: np.ndarray | None = None   # (n,) K, the held temperature of each wall (0 for solid)
    wall_mirror: np.ndarray | None = None   # (n,) id of an antisymmetric wall's mirror image in the body, else -1

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def n_solid(self) -> int:
        return int(np.count_nonzero(~self.wall))

    @property
    def heat_capacity(self) -> np.ndarray:
        """m c_p per particle, J/K."""
        return self.rho * self.volume * self.cp


def _cuboid_cells(scene):
    """Integer cell indices (i, j, k) of the solid cuboid or base."""
    nx, ny, nz = scene.lattice_shape
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    return np.column_stack([i.ravel(), j.ravel(), k.ravel()])


def _centres(ijk, scene, z_top: float):
    """Cell centres; k counts layers downwards from z_top (k = 0 is the top layer)."""
    nx, ny, _ = scene.lattice_shape
    dx = scene.dx
    x = -0.5 * nx * dx + (ijk[:, 0] + 0.5) * dx
    y = -0.5 * ny * dx + (ijk[:, 1] + 0.5) * dx
    z = z_top - (ijk[:, 2] + 0.5) * dx
    return np.column_stack([x, y, z])


def wall_layers(scene) -> int:
    """Layers of wall particles a Dirichlet face needs: the kernel support 2h in cells."""
    return int(math.ceil(SUPPORT * scene.sph.h_ratio - 1e-9))


def _wall_faces(scene, ijk) -> np.ndarray:
    """(n, 6) bool: which Dirichlet faces each wall cell lies beyond (FACE_ORDER)."""
    nx, ny, nz = scene.lattice_shape
    return np.column_stack([ijk[:, 0] < 0, ijk[:, 0] >= nx, ijk[:, 1] < 0, ijk[:, 1] >= ny,
                            ijk[:, 2] >= nz, ijk[:, 2] < 0])


FACE_ORDER = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


def _wall_temperatures(scene, ijk) -> np.ndarray:
    """Each wall cell's held temperature: its face's, or the mean over the faces it lies beyond
    (an edge or corner cell of faces held at different temperatures)."""
    b = scene.boundary
    beyond = _wall_faces(scene, ijk)
    temps = np.array([b.face_temperature(f) if f in b.dirichlet else 0.0 for f in FACE_ORDER])
    count = beyond.sum(axis=1)
    return (beyond @ temps) / np.maximum(count, 1)


def _wall_cells(scene):
    """All wall cells: the lattice extended beyond each Dirichlet face (_wall_box) minus the body's."""
    nx, ny, nz = scene.lattice_shape
    lo, hi = _wall_box(scene)
    i, j, k = np.meshgrid(*(np.arange(l, h) for l, h in zip(lo, hi)), indexing="ij")
    ijk = np.column_stack([i.ravel(), j.ravel(), k.ravel()])
    inside = ((ijk[:, 0] >= 0) & (ijk[:, 0] < nx) & (ijk[:, 1] >= 0) & (ijk[:, 1] < ny)
              & (ijk[:, 2] >= 0) & (ijk[:, 2] < nz))
    return ijk[~inside]


def base_top(scene) -> float:
    """z of the top face of the body's flat part: 0 for the cuboid; for the hemisphere the lattice
    is aligned with the apex (cell faces at z = 0, -dx, ...), so the base's top face is the cell face
    above the first layer centred below the sphere's equator z = -R: within half a cell of -R,
    above or below it (0.42 dx above at the default 37 per side).  For the powder layer the
    substrate's top (-layer_thickness) rounded to the nearest cell face."""
    dx = scene.dx
    if scene.geometry.shape == "cuboid":
        return 0.0
    if scene.geometry.shape == "powder_layer":
        anchor = lattice_anchor(scene)
        return anchor - round((anchor - scene.packing.substrate[3]) / dx) * dx
    k0 = math.floor(scene.geometry.radius / dx - 0.5) + 1      # first layer centred below -R
    return -k0 * dx


def lattice_anchor(scene) -> float:
    """z of a cell face of the powder layer's lattice: the top of the solid on the vertical through
    the first beam's start (as the hemisphere's lattice is aligned with its apex), so the surface the
    beam meets first is a cell face and not up to a cell lower (the staircase); the substrate's
    top, rounded to the nearest face of this lattice, when the beam starts over a gap."""
    packing = scene.packing
    x0, y0 = (float(v) for v in scene.path.centre(scene.path.t_start)) if scene.has_laser else (0.0, 0.0)
    rho2 = (packing.centres[:, 0] - x0) ** 2 + (packing.centres[:, 1] - y0) ** 2
    r = packing.solid_radii
    hit = rho2 < r * r
    tops = packing.centres[hit, 2] + np.sqrt(r[hit] ** 2 - rho2[hit])
    return float(tops.max()) if tops.size else float(packing.substrate[3])


def _cells_above_base(scene, z_top, height):
    """Centres of the lattice cells above the base's top face up to ``height`` above it."""
    dx = scene.dx
    nx, ny, _ = scene.lattice_shape
    n_up = max(0, int(math.ceil(height / dx - 1e-9)))
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(1, n_up + 1), indexing="ij")
    return _centres(np.column_stack([i.ravel(), j.ravel(), -k.ravel()]), scene, z_top)


def sphere_of(points, centres, radii) -> np.ndarray:
    """Index of a sphere containing each point (the lowest index where several do; -1: none)."""
    out = np.full(len(points), -1, dtype=np.int64)
    if len(radii) == 0 or len(points) == 0:
        return out
    tree = cKDTree(points)
    for j in range(len(radii) - 1, -1, -1):          # backwards: the lowest index is written last
        inside = tree.query_ball_point(centres[j], radii[j] * (1 + 1e-12))
        out[inside] = j
    return out


def _powder_cells(scene):
    """The substrate's cells and the cells above it whose centres lie in a sphere (solid radii),
    without the cells of bodies that touch nothing: a sphere (or cluster) whose cells share no face
    with the rest of the body conducts nowhere and is dropped, with a warning."""
    dx = scene.dx
    z_top = base_top(scene)
    base = _centres(_cuboid_cells(scene), scene, z_top)
    packing = scene.packing
    top = float(np.max(packing.centres[:, 2] + packing.solid_radii)) if len(packing.radii) else z_top
    above = _cells_above_base(scene, z_top, top - z_top)
    above = above[sphere_of(above, packing.centres, packing.solid_radii) >= 0]
    solid = np.vstack([base, above])
    ijk = np.round((solid - solid.min(axis=0)) / dx).astype(np.int64)
    grid = np.zeros(tuple(ijk.max(axis=0) + 1), dtype=bool)
    grid[tuple(ijk.T)] = True
    labels, n = ndimage.label(grid)           # face-connected components
    own = labels[tuple(ijk.T)]
    keep = own == own[0]                      # the substrate's component (the base is one block)
    warnings = ()
    if not keep.all():
        dropped = int(np.count_nonzero(~keep))
        spheres = set(sphere_of(solid[~keep], packing.centres, packing.solid_radii).tolist()) - {-1}
        warnings = (f"powder: {len(spheres)} sphere(s) touch neither the substrate nor a sphere that does "
                    f"({dropped} particles): dropped, since they would conduct nowhere",)
    return solid[keep], warnings


def _splitmix64(z: np.ndarray) -> np.ndarray:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def cell_jitter(q: np.ndarray, seed: int) -> np.ndarray:
    """(n, 3) uniform in [-1, 1): a hash of each cell's integer coordinates and the seed, so the
    displacement of a particle does not depend on which rank builds it."""
    with np.errstate(over="ignore"):
        base = ((q[:, 0].astype(np.uint64) << np.uint64(42)) | (q[:, 1].astype(np.uint64) << np.uint64(21))
                | q[:, 2].astype(np.uint64))
        base = _splitmix64(base ^ _splitmix64(np.full(1, seed, dtype=np.uint64)))
        out = np.empty((q.shape[0], 3))
        for a in range(3):
            z = _splitmix64(base + np.uint64(a + 1))
            out[:, a] = (z >> np.uint64(11)).astype(np.float64) * (2.0 ** -53)
    return 2.0 * out - 1.0


def cell_material(scene, x):
    """rho, cp, k per particle at positions x (a k contrast across x = material.contrast_x)."""
    m = scene.material
    n = x.shape[0]
    k = np.full(n, m.k)
    if m.k_contrast > 0:
        k[x[:, 0] > m.contrast_x] = m.k_contrast
    return np.full(n, m.rho), np.full(n, m.cp), k


def _share(n: int, rank: int, size: int) -> tuple:
    bounds = np.linspace(0, n, size + 1).round().astype(np.int64)
    return int(bounds[rank]), int(bounds[rank + 1])


def _grid_ijk(shape, k_first: int, a: int, b: int) -> np.ndarray:
    """Integer cells [a, b) of the grid ``shape`` in the order of np.meshgrid(..., indexing="ij"),
    k counted from k_first."""
    lin = np.arange(a, b, dtype=np.int64)
    i, rest = np.divmod(lin, shape[1] * shape[2])
    j, k = np.divmod(rest, shape[2])
    return np.column_stack([i, j, k + k_first])


def body_cells_share(scene, rank: int, size: int):
    """The ``rank``-th of ``size`` slices of the body's solid cell centres (the cuboid or base by
    linear cell index, the hemisphere's dome by the index of its bounding lattice), and the build's
    warnings.  The powder layer's cells come from the whole lattice on every rank (its connectivity
    is labelled there, _powder_cells), sliced."""
    nx, ny, nz = scene.lattice_shape
    if scene.geometry.shape == "powder_layer":
        solid, warnings = _powder_cells(scene)
        a, b = _share(solid.shape[0], rank, size)
        return solid[a:b].copy(), warnings
    z_top = base_top(scene)
    cells = [_centres(_grid_ijk((nx, ny, nz), 0, *_share(nx * ny * nz, rank, size)), scene, z_top)]
    if scene.geometry.shape == "hemisphere":
        radius = scene.geometry.radius
        n_up = max(0, int(math.ceil(-z_top / scene.dx - 1e-9)))
        ijk = _grid_ijk((nx, ny, n_up), 1, *_share(nx * ny * n_up, rank, size))
        dome = _centres(ijk * np.array([1, 1, -1]), scene, z_top)
        r2 = dome[:, 0] ** 2 + dome[:, 1] ** 2 + (dome[:, 2] + radius) ** 2
        cells.append(dome[r2 <= radius ** 2])
    return np.vstack(cells), ()


def cells_of_ijk(scene, ijk) -> np.ndarray:
    """Centres of lattice cells given by integer (i, j, k), k counted downwards from the base's top."""
    return _centres(ijk, scene, base_top(scene))


def _wall_box(scene):
    """The index ranges [lo, hi) of the lattice extended by the wall layers beyond each Dirichlet face.
    k counts downwards, so "zmin" (the bottom) extends k beyond nz; zmax (top) is never a wall when
    a laser enters there (checked by the scene), but is supported for sourceless scenes."""
    nx, ny, nz = scene.lattice_shape
    faces = set(scene.boundary.dirichlet)
    nl = wall_layers(scene)
    lo = np.array([-nl if "xmin" in faces else 0, -nl if "ymin" in faces else 0, -nl if "zmax" in faces else 0])
    hi = np.array([nx + (nl if "xmax" in faces else 0), ny + (nl if "ymax" in faces else 0),
                   nz + (nl if "zmin" in faces else 0)])
    return lo, hi


def lattice_origin(scene) -> np.ndarray:
    """The lowest corner cell centre of the lattice with its walls: the whole body's cells.min()."""
    lo, hi = _wall_box(scene)
    return cells_of_ijk(scene, np.array([[lo[0], lo[1], hi[2] - 1]]))[0]


def wall_count(scene) -> int:
    """The number of wall cells (the extended box minus the body's lattice)."""
    if not scene.boundary.dirichlet:
        return 0
    lo, hi = _wall_box(scene)
    nx, ny, nz = scene.lattice_shape
    return int(np.prod(hi - lo)) - nx * ny * nz


def wall_cells_in_box(scene, box_lo, box_hi) -> np.ndarray:
    """(n, 3) integer cells of the walls whose centres lie in the box [box_lo, box_hi] (m), face slab
    by face slab, so the work is the box's share of the walls and not the whole lattice."""
    if not scene.boundary.dirichlet:
        return np.zeros((0, 3), dtype=np.int64)
    nx, ny, nz = scene.lattice_shape
    dx, z_top = scene.dx, base_top(scene)
    lo, hi = _wall_box(scene)
    # the box in index space: i from x, j from y, k (downwards) from z
    ilo = np.floor((box_lo[0] + 0.5 * nx * dx) / dx - 0.5) - 1
    ihi = np.ceil((box_hi[0] + 0.5 * nx * dx) / dx - 0.5) + 2
    jlo = np.floor((box_lo[1] + 0.5 * ny * dx) / dx - 0.5) - 1
    jhi = np.ceil((box_hi[1] + 0.5 * ny * dx) / dx - 0.5) + 2
    klo = np.floor((z_top - box_hi[2]) / dx - 0.5) - 1
    khi = np.ceil((z_top - box_lo[2]) / dx - 0.5) + 2
    blo = np.maximum(lo, np.array([ilo, jlo, klo]).astype(np.int64))
    bhi = np.minimum(hi, np.array([ihi, jhi, khi]).astype(np.int64))
    inner = (np.zeros(3, np.int64), np.array([nx, ny, nz]))
    slabs = []
    for axis in range(3):
        for below in (True, False):
            a, b = blo.copy(), bhi.copy()
            if below:
                b[axis] = min(b[axis], inner[0][axis])
            else:
                a[axis] = max(a[axis], inner[1][axis])
            if np.any(b <= a):
                continue
            g = np.meshgrid(*(np.arange(u, v) for u, v in zip(a, b)), indexing="ij")
            slabs.append(np.column_stack([c.ravel() for c in g]))
    if not slabs:
        return np.zeros((0, 3), dtype=np.int64)
    ijk = np.unique(np.vstack(slabs), axis=0)
    centre = _centres(ijk, scene, z_top)
    inside = np.all((centre >= np.asarray(box_lo) - 1e-12) & (centre <= np.asarray(box_hi) + 1e-12), axis=1)
    return ijk[inside]


def wall_temperatures_of(scene, ijk) -> np.ndarray:
    return _wall_temperatures(scene, ijk)


NO_MIRROR = np.iinfo(np.int64).min


def wall_mirror_ijk(scene, ijk) -> np.ndarray:
    """(n, 3) the solid cell mirroring each antisymmetric wall cell across its face (rows of NO_MIRROR
    for the edge and corner cells, held, and for walls deeper than the body is thick)."""
    nx, ny, nz = scene.lattice_shape
    beyond = _wall_faces(scene, ijk)
    one = beyond.sum(axis=1) == 1
    m = ijk.copy()
    reflect = ((0, lambda v: -1 - v), (0, lambda v: 2 * nx - 1 - v), (1, lambda v: -1 - v),
               (1, lambda v: 2 * ny - 1 - v), (2, lambda v: 2 * nz - 1 - v), (2, lambda v: -1 - v))
    for f, (axis, fn) in enumerate(reflect):
        sel = one & beyond[:, f]
        m[sel, axis] = fn(ijk[sel, axis])
    ok = one & np.all((m >= 0) & (m < np.array([nx, ny, nz])), axis=1)
    m[~ok] = NO_MIRROR
    return m


def build_particles(scene) -> Particles:
    """The whole body on one process, ids: solid cells then walls (tests, studies and the
    benchmarks' global views; a run builds each rank's share only, distribute.build_local)."""
    dx = scene.dx
    solid, warnings = body_cells_share(scene, 0, 1)
    if solid.shape[0] < 2:
        raise SceneError("particles.per_side: the body has fewer than two particles")
    wall_ijk = _wall_cells(scene)
    walls = cells_of_ijk(scene, wall_ijk)
    cell = np.vstack([solid, walls])
    x = cell.copy()
    if scene.particles.jitter > 0:
        q = np.rint((solid - solid.min(axis=0)) / dx).astype(np.int64)
        x[:solid.shape[0]] += cell_jitter(q, scene.particles.seed) * scene.particles.jitter * dx
    wall = np.zeros(x.shape[0], dtype=bool)
    wall[solid.shape[0]:] = True
    rho, cp, k = cell_material(scene, cell)
    wall_temperature = np.concatenate([np.zeros(solid.shape[0]), _wall_temperatures(scene, wall_ijk)])
    mirror = None
    if scene.boundary.walls == "antisymmetric":
        m = wall_mirror_ijk(scene, wall_ijk)
        ok = m[:, 0] != NO_MIRROR
        ids = np.full(wall_ijk.shape[0], -1, dtype=np.int64)
        _, ny, nz = scene.lattice_shape          # antisymmetric walls: the cuboid, ids in _grid_ijk order
        ids[ok] = (m[ok, 0] * ny + m[ok, 1]) * nz + m[ok, 2]
        mirror = np.concatenate([np.full(solid.shape[0], -1), ids])
    return Particles(x=x, cell=cell, wall=wall, volume=np.full(x.shape[0], dx ** 3),
                     rho=rho, cp=cp, k=k, dx=dx, warnings=warnings, wall_temperature=wall_temperature,
                     wall_mirror=mirror)


class LatticeOccupancy:
    """Which lattice cells hold a particle (solid or wall), for line-of-sight tests between cells."""

    SAMPLES = np.arange(1, 6) / 6.0       # points along a segment: at most half a cell apart at 3 dx

    def __init__(self, cells, dx, origin=None):
        """``origin``: a cell centre of the lattice; a sample half-way between two cells rounds to
        the even index (np.rint), so the origin's parity decides which, and a rank's share must use
        the whole body's (lattice_origin), not the corner of its own cells."""
        self.dx = dx
        origin = cells.min(axis=0) if origin is None else np.asarray(origin, dtype=float)
        idx = np.rint((cells - origin) / dx).astype(np.int64)
        self.origin, self.low = origin, idx.min(axis=0)   # rounded from ``origin`` itself: the same ties
        idx -= self.low
        self.grid = np.zeros(idx.max(axis=0) + 1, dtype=bool)
        self.grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True

    def visible(self, a, b) -> np.ndarray:
        """(n,) bool: the segment from cell centre a to b stays in occupied cells at every sample."""
        ok = np.ones(a.shape[0], dtype=bool)
        shape = np.array(self.grid.shape)
        for t in self.SAMPLES:
            idx = np.rint((a + t * (b - a) - self.origin) / self.dx).astype(np.int64) - self.low
            inside = np.all((idx >= 0) & (idx < shape), axis=1)
            hit = np.zeros(a.shape[0], dtype=bool)
            hit[inside] = self.grid[idx[inside, 0], idx[inside, 1], idx[inside, 2]]
            ok &= hit
        return ok


def free_planes(scene):
    """The planar free faces of the body as (axis, value, zmax) for mirror ghosts: the cuboid's
    faces that are not Dirichlet; for the hemisphere and the powder layer, the base's sides and
    bottom (the ghosts restricted to the base, below the dome or the spheres)."""
    lx, ly, lz = scene.body_size
    faces = set(scene.boundary.dirichlet)
    if scene.geometry.shape == "cuboid":
        top, zmax = 0.0, None
    else:
        top = zmax = base_top(scene)
    planes = {"xmin": (0, -lx / 2, zmax), "xmax": (0, lx / 2, zmax), "ymin": (1, -ly / 2, zmax),
              "ymax": (1, ly / 2, zmax), "zmin": (2, top - lz, None)}
    if scene.geometry.shape == "cuboid":
        planes["zmax"] = (2, 0.0, None)
    return [plane for face, plane in planes.items() if face not in faces]
