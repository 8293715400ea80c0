"""The laser as a source term that acts at every step: built once for a static spot, integrated
over each step for one on a path, summed over the beams (laser.py: Beam, Deposition,
ColumnNormalised, BeamSource)."""

from __future__ import annotations

import numpy as np

from ..laser import Beam, BeamSource, Deposition, column_deposition
from .base import Effect


class LaserSource(Effect):
    name = "laser"

    @staticmethod
    def active(scene):
        return scene.has_laser

    def needs(self, scene):
        return ("entry",)

    def provides(self, scene):
        return ("term:laser",)

    def label(self, scene):
        kind = "path" if scene.scan_path else ("moving" if scene.velocity else "static")
        return (f"laser_{kind}" + (f"x{len(scene.lasers)}" if len(scene.lasers) > 1 else "")
                + ("+radius_caustic" if scene.laser.radius == "caustic" else ""))

    def build(self, ctx):
        s, entry, dx = ctx.scene, ctx["entry"], ctx.particles.dx
        nodes = None
        if s.laser.deposition == "point":
            nodes = entry.nodes
        deposition = Deposition(lateral=entry.lateral, depth=entry.depth, dx=dx, nodes=nodes)
        if entry.reached_all is not None:       # a detected depth: normalise each beam column
            # the gathered arrays are in global row order (gathers.gather_owned): this rank's rows
            # are rstart..rend-1 there (not its ids, which are the Morton order)
            lay = ctx.layout
            deposition = column_deposition(deposition, entry.lateral_all, entry.reached_all, ctx.comm,
                                           np.arange(lay.rstart, lay.rend))
        return {"term:laser": BeamSource(deposition, Beam.all_from_scene(s), s.end_time)}
