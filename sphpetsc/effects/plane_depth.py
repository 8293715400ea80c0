"""The beam-entry depth on a declared flat top: plain geometry.  The surface lies half a cell above
the top particle layer (SPEC 5.5), so the top layer is at depth dx/2."""

from __future__ import annotations

from ..gathers import lattice_nodes
from ..laser import BeamEntry
from .base import Effect


class PlaneDepth(Effect):
    name = "depth_plane"

    @staticmethod
    def active(scene):
        return (scene.has_laser and scene.geometry.shape == "cuboid"
                and scene.laser.depth in ("auto", "plane"))

    def provides(self, scene):
        return ("entry",)

    def build(self, ctx):
        parts = ctx.particles
        cell = parts.cell[ctx.owned]
        nodes = tuple(lattice_nodes(cell[:, a], parts.dx, ctx.comm) for a in (0, 1))
        return {"entry": BeamEntry(depth=-cell[:, 2], lateral=cell[:, :2].copy(), nodes=nodes)}
