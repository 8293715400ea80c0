"""gmsh meshes of the scene's body, read into scikit-fem.

The body is built with gmsh's OpenCASCADE kernel: the cuboid [-Lx/2, Lx/2] x [-Ly/2, Ly/2] x
[-Lz, 0], or the hemisphere (centre (0, 0, -R), radius R, apex at the origin) fused with its base
[-Lx/2, Lx/2] x [-Ly/2, Ly/2] x [-R - Lz, -R] into one conforming volume (SPEC section 4).
[Lx, Ly, Lz] is ``scene.body_size``, the box the SPH cells tile, so both methods see one body.

Why the element sizes are what they are (all lengths in units of the spot radius w0):

* the source varies over the absorption length 1/alpha (0.5 w0 for the paper's data) and the
  spot radius w0, and eq. 10 measures relative errors on the top surface within 3 w0 of the
  spot, where the temperature is small at the edge; so a plateau of size ``h_spot`` (w0/4 by
  default) covers the top layer (depth < 1 w0, or 2/alpha if that is deeper) out to a lateral
  distance of 3.2 w0 from the spot's lit track (every beam's, along its scan path: the minimum
  over the path's lit segments of the distance to each);
* outside the plateau the size grows linearly with the distance from it (``grading`` 0.6 per
  unit distance) up to ``h_max`` = 1.5 w0: the far field only carries heat away.  Measured on the
  static cuboid (P2, tau = 1, plateau 3.5 w0): grading 0.35 -> 1.0 moves the eq. 10 error only
  from 0.118 % to 0.117 % while the plateau size moves it from 0.12 % (w0/4) to 0.26 % (w0/3).

The size field is a gmsh MathEval expression (no Python callback, so meshing stays in C++).
gmsh works in micrometres, not metres: OCC's absolute tolerances (1e-7) would be coarser than
the details of a 1e-4 m body.  ``level`` refines everything uniformly by 2**(-level/2) in size
(about 2.5x the elements per level), so three levels stay affordable in 3-D; negative levels
coarsen (tests).  The default static cuboid has 15.5e3 tetrahedra (22.5e3 P2 dofs), the
default hemisphere 21.2e3 (31.1e3 P2 dofs).  The meshes are deterministic (1 thread, Delaunay).

The hemisphere's mesh is curved (quadratic geometry, ``MeshTet2``) by default, see
:func:`curve_sphere`; the element order of the solution is independent of it.

Named boundaries (physical groups, carried into ``MeshTet.boundaries``): the box/base faces
xmin, xmax, ymin, ymax, zmin, zmax (for the hemisphere zmax is the base's top annulus), "sphere"
(the curved surface) and "top" (every surface the beam enters: zmax for the cuboid, sphere +
annulus for the hemisphere).  Triangles are matched to scikit-fem facets by their sorted node
triples, so no file round trip through meshio is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import gmsh
import numpy as np
from skfem import Basis, ElementTetP1, MeshTet, MeshTet2

UNIT = 1.0e-6                     # gmsh model unit, m
FACE_NAMES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


@dataclass(frozen=True)
class MeshParams:
    """Element sizes in units of w0 (see the module docstring for why)."""
    h_spot: float = 0.25          # plateau size near the spot and the top surface
    plateau_radius: float = 3.2   # lateral extent of the plateau around the spot track
    plateau_depth: float = 1.0    # depth of the plateau (at least 2/alpha)
    grading: float = 0.6          # size growth per unit distance outside the plateau
    h_max: float = 1.5            # coarsest element


@dataclass
class FemMesh:
    """A scikit-fem mesh plus what the report needs to say about it."""
    mesh: MeshTet
    shape: str
    level: int
    h_min: float                  # shortest / longest element edge, m
    h_max: float
    volume: float                 # of the faceted mesh, m^3
    exact_volume: float
    info: dict = field(default_factory=dict)


def _track_segments(scene):
    """Per enabled beam lit during the run: (laser, [(a, b), ...]) its lit track's segments up to
    the run's end, (x, y) in micrometres, each once, a straight track split into several
    contiguous segments (path files do that) joined into one.  When no beam is lit in the run (or the
    scene has no laser): the first beam's whole path, lit or not, so the mesh is still refined
    where the spot sits (the straight pass: its segment, as it always was)."""
    tracks = [(las, path.lit_points(scene.end_time)) for las, path in zip(scene.lasers, scene.paths)
              if las.enabled]
    tracks = [(las, pts) for las, pts in tracks if pts.size]
    if not tracks:
        path = scene.paths[0]
        tracks = [(scene.laser, np.array([(s.x0[:2], s.x1[:2]) for s in path.segments],
                                         dtype=float).reshape(-1, 2))]
    out = []
    for las, pts in tracks:
        pts = pts / UNIT
        merged = []
        for a, b in zip(pts[0::2], pts[1::2]):
            if merged and _continues(merged[-1], a, b):
                merged[-1] = (merged[-1][0], b)
            else:
                merged.append((a, b))
        segs, seen = [], set()
        for a, b in merged:
            seg = (tuple(float(v) for v in a), tuple(float(v) for v in b))
            if seg not in seen and (seg[1], seg[0]) not in seen:
                seen.add(seg)
                segs.append(seg)
        out.append((las, segs))
    return out


def _continues(prev, a, b) -> bool:
    """Whether the segment a-b starts where ``prev`` ends and runs on in its direction (a track
    a path file splits into several rows): then the two are one segment of the polyline."""
    p0, p1 = prev
    u, v = p1 - p0, b - a
    scale = max(float(np.abs(np.concatenate([p0, p1, b])).max()), 1e-300)
    if np.abs(a - p1).max() > 1e-12 * scale or not (u @ u > 0 and v @ v > 0):
        return False
    return abs(u[0] * v[1] - u[1] * v[0]) <= 1e-12 * math.sqrt(u @ u) * math.sqrt(v @ v) and u @ v > 0


def _segment_distance(a, b, n) -> str:
    """MathEval: lateral distance (micrometres) from (x, y) to the segment a-b.  A segment along x
    (or a point) in the form the straight pass has always used; any other by the projection onto
    it, clamped to its ends."""
    (ax, ay), (bx, by) = a, b
    if ay == by:
        lo, hi = min(ax, bx), max(ax, bx)
        return f"Sqrt(Max(0, Max({n(lo)} - x, x - {n(hi)}))^2 + (y - {n(ay)})^2)"
    ex, ey = bx - ax, by - ay
    l2 = ex * ex + ey * ey
    s = f"Max(0, Min(1, (x - {n(ax)}) * {n(ex / l2)} + (y - {n(ay)}) * {n(ey / l2)}))"
    return f"Sqrt((x - {n(ax)} - {s} * {n(ex)})^2 + (y - {n(ay)} - {s} * {n(ey)})^2)"


def _min_of(terms) -> str:
    """MathEval Min of any number of expressions (Min takes two: a balanced tree of them)."""
    terms = list(terms)
    while len(terms) > 1:
        terms = [f"Min({terms[i]}, {terms[i + 1]})" if i + 1 < len(terms) else terms[i]
                 for i in range(0, len(terms), 2)]
    return terms[0]


def _size_expression(scene, params: MeshParams, factor: float) -> str:
    """gmsh MathEval size field (micrometres) for the beams' lit tracks and the top surface.

    Each beam's field is the plateau size (in its own w0) out to ``plateau_radius`` w0 from its
    lit track polyline (the minimum over the lit segments of the distance to each) and down to
    the plateau depth, growing by ``grading`` beyond, capped at ``h_max``; the size is the
    smallest of the beams' fields.  The expression grows with the number of lit segments (about
    200 characters each; gmsh evaluates it at every meshing point, so a path of thousands of
    distinct lit segments meshes slowly, but correctly).  Every number is wrapped in parentheses:
    gmsh's parser rejects "x - -50" and aborts the process (a C++ exception) instead of raising."""
    n = lambda v: f"({float(v):.12g})"                   # noqa: E731
    if scene.geometry.shape == "hemisphere":
        r = scene.geometry.radius / UNIT
        depth = f"Max(0, {n(r)} - Sqrt(x^2 + y^2 + (z + {n(r)})^2))"
    else:
        depth = "Max(0, -z)"
    fields = []
    for las, segs in _track_segments(scene):
        w0 = las.w0 / UNIT
        h0 = params.h_spot * w0 * factor
        hmax = params.h_max * w0 * factor
        rho1 = params.plateau_radius * w0
        d1 = max(params.plateau_depth * w0, 2.0 / las.alpha / UNIT)
        rho = _min_of(_segment_distance(a, b, n) for a, b in segs)
        dist = f"Sqrt(Max(0, {rho} - {n(rho1)})^2 + Max(0, {depth} - {n(d1)})^2)"
        fields.append(f"Min({n(hmax)}, {n(h0)} + {n(params.grading)} * {dist})")
    return _min_of(fields)


def _build_geometry(scene):
    """Create the OCC body; return {name: [surface tags]} and the exact volume (m^3)."""
    occ = gmsh.model.occ
    lx, ly, lz = (v / UNIT for v in scene.body_size)
    if scene.geometry.shape == "hemisphere":
        r = scene.geometry.radius / UNIT
        base = occ.addBox(-lx / 2, -ly / 2, -r - lz, lx, ly, lz)
        # angle1 = 0: the upper half of the sphere only (latitudes 0 .. pi/2)
        hemi = occ.addSphere(0.0, 0.0, -r, r, angle1=0.0, angle2=math.pi / 2)
        occ.fuse([(3, base)], [(3, hemi)])
        ztop = -r
        exact = (lx * ly * lz + 2.0 / 3.0 * math.pi * r ** 3) * UNIT ** 3
    else:
        occ.addBox(-lx / 2, -ly / 2, -lz, lx, ly, lz)
        ztop = 0.0
        exact = lx * ly * lz * UNIT ** 3
    occ.synchronize()
    vols = [tag for _, tag in gmsh.model.getEntities(3)]
    if len(vols) != 1:
        raise RuntimeError(f"gmsh produced {len(vols)} volumes, expected one fused body")
    planes = {"xmin": (0, -lx / 2), "xmax": (0, lx / 2), "ymin": (1, -ly / 2),
              "ymax": (1, ly / 2), "zmin": (2, ztop - lz), "zmax": (2, ztop)}
    groups = {name: [] for name in FACE_NAMES + ("sphere",)}
    tol = 1e-6 * max(lx, ly, lz)
    for _, tag in gmsh.model.getBoundary([(3, vols[0])], oriented=False):
        bb = gmsh.model.getBoundingBox(2, tag)
        lo, hi = np.array(bb[:3]), np.array(bb[3:])
        for name, (axis, value) in planes.items():
            if abs(lo[axis] - value) < tol and abs(hi[axis] - value) < tol:
                groups[name].append(tag)
                break
        else:
            groups["sphere"].append(tag)
    groups["top"] = groups["zmax"] + groups["sphere"]
    gmsh.model.addPhysicalGroup(3, vols, name="body")
    for name, tags in groups.items():
        if tags:
            gmsh.model.addPhysicalGroup(2, tags, name=name)
    return groups, exact


def _extract(groups):
    """Nodes, tets and named triangles from gmsh's in-memory mesh (node indices 0-based)."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    coords = coords.reshape(-1, 3) * UNIT
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(tags.size)
    etypes, _, enodes = gmsh.model.mesh.getElements(3)
    tets = [index[n.astype(np.int64)].reshape(-1, 4) for et, n in zip(etypes, enodes) if et == 4]
    if not tets:
        raise RuntimeError("gmsh produced no linear tetrahedra")
    t = np.vstack(tets)
    # drop nodes no tetrahedron uses (geometry points, if any) and renumber densely
    used = np.unique(t)
    renum = np.full(coords.shape[0], -1, dtype=np.int64)
    renum[used] = np.arange(used.size)
    p, t = coords[used], renum[t]
    tris = {}
    for name, surfaces in groups.items():
        blocks = []
        for s in surfaces:
            st, _, sn = gmsh.model.mesh.getElements(2, s)
            blocks += [renum[index[n.astype(np.int64)]].reshape(-1, 3) for et, n in zip(st, sn) if et == 2]
        tris[name] = np.vstack(blocks) if blocks else np.zeros((0, 3), dtype=np.int64)
    return p, t, tris


def _facet_indices(mesh: MeshTet, tris: np.ndarray) -> np.ndarray:
    """scikit-fem facet numbers of triangles given by node triples (sorted-key lookup)."""
    if tris.size == 0:
        return np.zeros(0, dtype=np.int64)
    n = np.int64(mesh.p.shape[1])

    def key(a):
        a = np.sort(a, axis=1).astype(np.int64)
        return (a[:, 0] * n + a[:, 1]) * n + a[:, 2]

    fkey = key(mesh.facets.T)
    order = np.argsort(fkey)
    wanted = key(tris)
    pos = np.searchsorted(fkey, wanted, sorter=order)
    pos = np.minimum(pos, fkey.size - 1)
    found = order[pos]
    if not np.array_equal(fkey[found], wanted):
        raise RuntimeError("a boundary triangle of the gmsh mesh is not a facet of the tetrahedra")
    return np.unique(found)


def edge_lengths(mesh: MeshTet) -> np.ndarray:
    e = mesh.p[:, mesh.edges]
    return np.linalg.norm(e[:, 1] - e[:, 0], axis=0)


def curve_sphere(mesh: MeshTet, radius: float) -> MeshTet2:
    """Quadratic-geometry copy of ``mesh`` whose "sphere" facets lie on the exact sphere.

    The edge midpoints of the facets on the sphere are pushed radially onto it (the rim edges
    stay in the base plane z = -R because the centre lies in it).  Without this, the chorded
    surface loses a sliver of about h^2 / (8 R) under the spot, i.e. alpha h^2 / (8 R) ~ 0.3 % of
    the absorbed energy on the default mesh; with it the deposited power matches the exact
    absorbed power to ~1e-6 and the volume to ~1e-5."""
    m2 = MeshTet2.from_mesh(mesh)
    if not np.array_equal(m2.facets, mesh.facets):
        raise RuntimeError("facet numbering changed in MeshTet2.from_mesh")
    m2 = m2.with_boundaries(dict(mesh.boundaries))
    dofs = m2.dofs.get_facet_dofs(m2.boundaries["sphere"]).flatten()
    centre = np.array([[0.0], [0.0], [-radius]])
    doflocs = m2.doflocs.copy()
    v = doflocs[:, dofs] - centre
    doflocs[:, dofs] = centre + radius * v / np.linalg.norm(v, axis=0)
    return replace(m2, doflocs=doflocs)


def build_mesh(scene, level: int = 0, params: MeshParams | None = None, *,
               threads: int = 1, curved: bool = True) -> FemMesh:
    """Mesh the scene's body with gmsh and return it as a scikit-fem mesh.

    A cuboid gives a ``MeshTet``; a hemisphere a ``MeshTet2`` with the sphere curved
    (:func:`curve_sphere`) unless ``curved`` is False.

    gmsh is initialised without its SIGINT handler (``interruptible=False``) and silently, and
    finalised afterwards; if the caller already has gmsh initialised, a separate model is used
    and removed instead, so the caller's session is left as it was.
    """
    if scene.geometry.shape not in ("cuboid", "hemisphere"):
        raise ValueError(f"geometry.shape {scene.geometry.shape!r} has no FEM mesh")
    params = params or MeshParams()
    factor = 2.0 ** (-level / 2.0)
    owner = not gmsh.isInitialized()
    if owner:
        gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", threads)
        gmsh.model.add(f"sphpetsc-fem-{id(scene)}")
        groups, exact = _build_geometry(scene)
        fid = gmsh.model.mesh.field.add("MathEval")
        gmsh.model.mesh.field.setString(fid, "F", _size_expression(scene, params, factor))
        gmsh.model.mesh.field.setAsBackgroundMesh(fid)
        for opt in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints",
                    "Mesh.MeshSizeFromCurvature"):
            gmsh.option.setNumber(opt, 0)
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)        # Delaunay: robust and deterministic
        gmsh.model.mesh.generate(3)
        p, t, tris = _extract(groups)
    finally:
        if owner:
            gmsh.finalize()
        else:
            gmsh.model.remove()
    mesh = MeshTet(p.T.copy(), t.T.copy())
    boundaries = {name: _facet_indices(mesh, tri) for name, tri in tris.items() if tri.size}
    mesh = mesh.with_boundaries(boundaries)
    h = edge_lengths(mesh)
    nodes = int(mesh.p.shape[1])
    curved = curved and scene.geometry.shape == "hemisphere"
    if curved:
        mesh = curve_sphere(mesh, scene.geometry.radius)
    vol = float(Basis(mesh, ElementTetP1(), intorder=2).dx.sum())
    return FemMesh(mesh=mesh, shape=scene.geometry.shape, level=level, h_min=float(h.min()),
                   h_max=float(h.max()), volume=vol, exact_volume=exact,
                   info={"nodes": nodes, "elements": int(mesh.t.shape[1]), "curved": curved,
                         "size_factor": factor, "params": params.__dict__.copy()})
