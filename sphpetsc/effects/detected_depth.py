"""The beam-entry depth on a curved or unknown surface: from the detected surface particles
(surface.py, SPEC 5.4), for every owned particle along the beam."""

from __future__ import annotations

import numpy as np

from .. import surface
from ..gathers import gather_owned, lattice_nodes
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
        s, parts, found, lay = ctx.scene, ctx.particles, ctx["surface"], ctx.layout
        # a beam column crosses the ranks: the shadowing test and the column normalisation see the
        # whole body's positions (gathered, row order; an N-sized view on the curved bodies only)
        x_all = gather_owned(ctx.comm, lay, parts.x[ctx.owned])
        entries = surface.entry_points(found.x, found.normals, x_all, s.laser.direction, parts.dx)
        del x_all
        depth = surface.entry_depth(parts.x[ctx.owned], entries, s.laser.direction, parts.dx,
                                    idw_radius=s.surface.idw_radius)
        _, e1, e2 = surface.beam_frame(s.laser.direction)
        cell = parts.cell[ctx.owned]
        lateral = np.column_stack([cell @ e1, cell @ e2])
        lateral_all = gather_owned(ctx.comm, lay, lateral)
        reached = gather_owned(ctx.comm, lay, np.isfinite(depth))
        nodes = tuple(lattice_nodes(lateral[:, a], parts.dx, ctx.comm) for a in (0, 1))
        return {"entry": BeamEntry(depth=depth, lateral=lateral, nodes=nodes, lateral_all=lateral_all,
                                   reached_all=reached)}
