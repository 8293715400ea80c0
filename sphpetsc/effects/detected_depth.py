"""The beam-entry depth on a curved or unknown surface: from the detected surface particles
(surface.py, SPEC 5.4), for every owned particle along the beam."""

from __future__ import annotations

import numpy as np

from .. import surface
from ..laser import BeamEntry
from .base import Effect
from .surface_detection import detects_depth


class DetectedDepth(Effect):
    name = "depth_detect"

    @staticmethod
    def active(scene):
        return detects_depth(scene)

    def needs(self, scene):
        return ("surface",)

    def provides(self, scene):
        return ("entry",)

    def build(self, ctx):
        s, parts, found = ctx.scene, ctx.particles, ctx["surface"]
        n_solid = parts.n_solid
        entries = surface.entry_points(parts.x[found.ids], found.normals, parts.x[:n_solid],
                                       s.laser.direction, parts.dx)
        depth = surface.entry_depth(parts.x[ctx.owned], entries, s.laser.direction, parts.dx,
                                    idw_radius=s.surface.idw_radius)
        _, e1, e2 = surface.beam_frame(s.laser.direction)
        cell = parts.cell[:n_solid]
        lateral_all = np.column_stack([cell @ e1, cell @ e2])
        reached = np.zeros(n_solid, dtype=bool)
        for ids_r, ok in ctx.comm.allgather((ctx.owned, np.isfinite(depth))):
            reached[ids_r] = ok
        return {"entry": BeamEntry(depth=depth, lateral=lateral_all[ctx.owned], lateral_all=lateral_all,
                                   reached_all=reached)}
