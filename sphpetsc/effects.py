"""Effects: the scene decides which exist; each builds its piece of the problem, timed.

An effect says whether a scene needs it (``active``) and contributes to the Problem being built
(``build``): the conduction operator, wall coupling, the beam-entry depth, the source.  The
solver runs the active ones in this order and the summary lists them with what each cost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .conduction import row_blocks
from .kernels import SUPPORT
from .laser import Beam, Deposition, absorbed_power_box, column_deposition
from .geometry import free_planes
from .partition import local_particles
from .petsc_operator import petsc_operator


@dataclass
class Problem:
    """What the stepper needs, for this rank's rows (arrays in row order)."""
    scene: object
    particles: object
    layout: object
    comm: object = None                   # mpi4py communicator
    local_ids: np.ndarray = None          # owned (row order) then halo particle ids
    scaled_operator: bool = True          # operator as M^-1 L (explicit steps) or L (implicit)
    operator: object = None               # petsc_operator.Operator: the PETSc matrix of this rank's rows
    wall_coupling: np.ndarray = None      # (n_local,) sum over wall neighbours (zero without walls)
    wall_diag: np.ndarray = None          # the same, set only when Dirichlet walls are active
    pairs: int = 0
    depth: np.ndarray = None              # (n_local,) beam-entry depth of owned particles
    lateral: np.ndarray = None            # (n_local, 2) lateral cell coordinates in the beam frame
    beam: Beam = None
    deposition: Deposition = None
    absorbed_power: object = None         # callable (t0, t1) -> W, independent of the cells
    surface_ids: np.ndarray = None        # ids of all surface particles (every rank), id order
    surface_normals: np.ndarray = None    # their outward normals
    surface_flag: np.ndarray = None       # (n_local,) Marrone surface particles (detection only)
    surface_normal: np.ndarray = None     # (n_local, 3)
    normalise_columns: bool = False       # detected depth: scale each beam column to its absorption
    lateral_all: np.ndarray = None        # (n_solid, 2) lateral cell coordinates of every particle
    reached_all: np.ndarray = None        # (n_solid,) the beam reaches the particle
    effects: list = field(default_factory=list)   # [(name, seconds)]

    @property
    def owned(self):
        return self.layout.owned


class Effect:
    name = "effect"

    @staticmethod
    def active(scene) -> bool:
        return True

    def build(self, problem: Problem) -> None:
        raise NotImplementedError


def _detects_depth(scene) -> bool:
    """The beam-entry depth comes from the detected surface (not from a declared flat top)."""
    return scene.has_laser and (scene.laser.depth == "detect" or
                                (scene.laser.depth == "auto" and scene.geometry.shape != "cuboid"))


def _needs_detection(scene) -> bool:
    return _detects_depth(scene) or scene.sph.surface_treatment == "corrected"


class SurfaceDetection(Effect):
    """Marrone detection on each rank's rows (owned + halo neighbours); the surface particles
    (only those) are gathered from all ranks, in id order so the result is rank-count independent."""
    name = "surface_detection"

    @staticmethod
    def active(scene):
        return _needs_detection(scene)

    def build(self, p):
        from . import surface
        s, parts = p.scene, p.particles
        p.local_ids = local_particles(parts, p.layout, SUPPORT * s.h)
        ids = p.local_ids
        sp = s.surface
        params = surface.SurfaceParameters(threshold=sp.threshold, scan_factor=sp.scan_factor,
                                           angle=np.radians(sp.scan_angle_deg), idw_radius=sp.idw_radius)
        rows = surface.detect(parts.x[ids], parts.volume[ids], ~parts.wall[ids], p.layout.n_local, h=s.h,
                              dx=parts.dx, kernel=s.sph.kernel, params=params)
        p.surface_flag, p.surface_normal = rows.flag, rows.normal
        gathered = p.comm.allgather((p.owned[rows.flag], rows.normal[rows.flag]))
        sid = np.concatenate([g[0] for g in gathered])
        snormal = np.concatenate([g[1] for g in gathered]) if sid.size else np.zeros((0, 3))
        order = np.argsort(sid)
        p.surface_ids, p.surface_normals = sid[order], snormal[order]


class Conduction(Effect):
    name = "conduction"

    def build(self, p):
        s = p.scene
        if p.local_ids is None:
            p.local_ids = local_particles(p.particles, p.layout, SUPPORT * s.h)
        planes = free_planes(s) if s.sph.surface_treatment == "mirror" else ()
        tangent = None
        if s.sph.surface_treatment == "corrected":
            from .surface import tangent_planes
            parts = p.particles
            tangent = tangent_planes(parts.x[p.local_ids], parts.x[p.surface_ids], p.surface_normals,
                                     parts.dx, SUPPORT * s.h)
        self.name = "conduction" + ("+mirror" if planes else "") + ("+corrected" if tangent else "") + (
            "+fourth_order" if s.sph.laplacian == "fourth_order" else "")
        blocks = row_blocks(p.particles, p.layout, p.local_ids, h=s.h, kernel=s.sph.kernel,
                            mean=s.sph.conductivity_mean, mirror_planes=planes,
                            laplacian=s.sph.laplacian, tangent_planes=tangent)
        heat_capacity = p.particles.heat_capacity[p.owned]
        p.operator = petsc_operator(p.comm, p.layout, blocks, heat_capacity, scaled=p.scaled_operator)
        p.pairs, p.wall_coupling = p.operator.pairs, p.operator.wall_diag


class DirichletWalls(Effect):
    """Wall particles on the Dirichlet faces couple to the diagonal (built with the conduction
    rows; this effect keeps the coupling so the solver can audit the heat leaving)."""
    name = "dirichlet_walls"

    @staticmethod
    def active(scene):
        return bool(scene.boundary.dirichlet)

    def build(self, p):
        p.wall_diag = p.wall_coupling


class PlaneDepth(Effect):
    """The entry surface is the cuboid's flat top: the depth is plain geometry (SPEC 5.5: the
    surface lies half a cell above the top particle layer, so the top layer is at depth dx/2)."""
    name = "depth_plane"

    @staticmethod
    def active(scene):
        return (scene.has_laser and scene.geometry.shape == "cuboid"
                and scene.laser.depth in ("auto", "plane"))

    def build(self, p):
        cell = p.particles.cell[p.owned]
        p.depth = -cell[:, 2]
        p.lateral = cell[:, :2].copy()


class DetectedDepth(Effect):
    """Curved or unknown entry surface: the depth of every owned particle along the beam from the
    detected surface particles (surface.py)."""
    name = "depth_detect"

    @staticmethod
    def active(scene):
        return _detects_depth(scene)

    def build(self, p):
        from . import surface
        s, parts = p.scene, p.particles
        comm = p.comm
        sid, snormal = p.surface_ids, p.surface_normals
        n_solid = parts.n_solid
        entries = surface.entry_points(parts.x[sid], snormal, parts.x[:n_solid],
                                       s.laser.direction, parts.dx)
        p.depth = surface.entry_depth(parts.x[p.owned], entries, s.laser.direction, parts.dx,
                                      idw_radius=s.surface.idw_radius)
        d, e1, e2 = surface.beam_frame(s.laser.direction)
        cell = parts.cell[:n_solid]
        p.lateral_all = np.column_stack([cell @ e1, cell @ e2])
        p.lateral = p.lateral_all[p.owned]
        reached = np.zeros(n_solid, dtype=bool)
        for ids_r, ok in comm.allgather((p.owned, np.isfinite(p.depth))):
            reached[ids_r] = ok
        p.reached_all = reached
        p.normalise_columns = True


class LaserSource(Effect):
    name = "laser"

    @staticmethod
    def active(scene):
        return scene.has_laser

    def build(self, p):
        s = p.scene
        p.beam = Beam.from_scene(s)
        nodes = None
        if s.laser.deposition == "point":
            # the distinct lateral cell-centre coordinates of the whole lattice, per axis
            lat_all = p.lateral_all if p.lateral_all is not None else p.particles.cell[:p.particles.n_solid, :2]
            dx = p.particles.dx
            nodes = tuple(np.unique(np.round(lat_all[:, a] / dx, 6)) * dx for a in (0, 1))
        p.deposition = Deposition(lateral=p.lateral, depth=p.depth, dx=p.particles.dx, nodes=nodes)
        if p.normalise_columns:
            dep = column_deposition(p.deposition, p.lateral_all, p.reached_all, p.comm, p.owned)
            p.deposition = dep
            p.absorbed_power = lambda t0, t1: dep.absorbed(p.beam, t0, t1)
        elif s.geometry.shape == "cuboid":
            size = s.body_size
            p.absorbed_power = lambda t0, t1: absorbed_power_box(p.beam, size, t0, t1)
        names = ["laser_moving" if p.beam.moving else "laser_static"]
        if p.beam.caustic:
            names.append("radius_caustic")
        self.name = "+".join(names)


EFFECTS = (SurfaceDetection, Conduction, DirichletWalls, PlaneDepth, DetectedDepth, LaserSource)


def build_problem(scene, particles, layout, comm, *, scaled_operator: bool = True) -> Problem:
    """``scaled_operator``: build the matrix as M^-1 L (explicit steps) rather than L."""
    problem = Problem(scene=scene, particles=particles, layout=layout, comm=comm,
                      scaled_operator=scaled_operator)
    for effect_type in EFFECTS:
        if effect_type.active(scene):
            effect = effect_type()
            t0 = time.perf_counter()
            effect.build(problem)
            problem.effects.append((effect.name, time.perf_counter() - t0))
    if scene.has_laser and problem.depth is None:
        raise NotImplementedError("this scene needs surface detection for the beam-entry depth "
                                  "(laser.depth = \"detect\"), which is not implemented yet")
    return problem
