"""Heat conduction: the SPH operator's rows (conduction.py) with the scene's surface treatment
(treatments.py).  The problem builder streams the rows into the PETSc matrix."""

from __future__ import annotations

import numpy as np

from ..conduction import row_blocks
from ..geometry import LatticeOccupancy, free_planes, lattice_origin
from ..kernels import SUPPORT
from ..treatments import MirrorPlanes, NoTreatment, TangentPlanes
from .base import Effect


class Conduction(Effect):
    name = "conduction"

    def needs(self, scene):
        return ("surface",) if scene.sph.surface_treatment == "corrected" else ()

    def provides(self, scene):
        return ("conduction_rows",)

    def label(self, scene):
        t = scene.sph.surface_treatment
        return "conduction" + ("" if t == "none" else f"+{t}") + (
            "+fourth_order" if scene.sph.laplacian == "fourth_order" else "") + (
            "+line_of_sight" if scene.sph.gap_pairs == "cut" else "")

    def build(self, ctx):
        s, parts = ctx.scene, ctx.particles
        conductivity = wall_values = None
        if s.material.nonlinear:
            # k(T): the geometric operator (unit conductivity) acts on the Kirchhoff variable u
            # (material_state.py); held walls hold u(T0 + T_wall)
            conductivity = np.ones(parts.n)
            wall_values = np.where(parts.wall, s.material.model.kirchhoff(s.material.T0 + parts.wall_temperature), 0.0)
        occupancy = (LatticeOccupancy(parts.cell, parts.dx, origin=lattice_origin(s)) if s.sph.gap_pairs == "cut"
                     else None)
        rows = row_blocks(parts, ctx.layout, ctx.local_ids, h=s.h, kernel=s.sph.kernel,
                          mean=s.sph.conductivity_mean, laplacian=s.sph.laplacian,
                          treatment=self.treatment(ctx), conductivity=conductivity, wall_values=wall_values,
                          occupancy=occupancy)
        return {"conduction_rows": rows}

    @staticmethod
    def treatment(ctx):
        s, parts = ctx.scene, ctx.particles
        if s.sph.surface_treatment == "mirror":
            return MirrorPlanes(tuple(free_planes(s)))
        if s.sph.surface_treatment == "corrected":
            found = ctx["surface"]
            return TangentPlanes.at_nearest(parts.x[ctx.local_ids], found.x, found.normals,
                                            parts.dx, SUPPORT * s.h)
        return NoTreatment()
