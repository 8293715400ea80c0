"""Marrone surface detection (SPEC section 5) as an effect: only where a scene needs the surface
(a curved or unknown entry surface, the "corrected" surface treatment, or any other effect that
declares it needs "surface": the normals of a surface loss on a detected area, surface_loss.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import surface
from .base import REGISTERED, Effect


@dataclass(frozen=True, eq=False)
class SurfaceSet:
    """The detected free-surface particles: all of them on every rank (a set of the surface's size,
    in global-id order, so the result does not depend on the rank count), and this rank's rows'
    flags and normals."""
    ids: np.ndarray            # (n_surface,) global ids (layout.owned_ids), sorted
    x: np.ndarray              # (n_surface, 3) positions
    normals: np.ndarray        # (n_surface, 3) outward unit normals
    flag_rows: np.ndarray      # (n_local,) bool
    normal_rows: np.ndarray    # (n_local, 3), zero where not surface


def detects_depth(scene) -> bool:
    """The beam-entry depth comes from the detected surface (not from a declared flat top)."""
    return scene.has_laser and (scene.laser.depth == "detect" or
                                (scene.laser.depth == "auto" and scene.geometry.shape == "hemisphere"))


class SurfaceDetection(Effect):
    name = "surface_detection"

    @staticmethod
    def active(scene):
        """Also whenever another active effect declares it needs the surface (surface_loss with
        area = "detect" on a curved body), so a new consumer needs no edit here."""
        return (detects_depth(scene) or scene.sph.surface_treatment == "corrected"
                or any("surface" in E().needs(scene) for E in REGISTERED
                       if E is not SurfaceDetection and E.active(scene)))

    def provides(self, scene):
        return ("surface",)

    def build(self, ctx):
        s, parts, ids = ctx.scene, ctx.particles, ctx.local_ids
        sp = s.surface
        params = surface.SurfaceParameters(threshold=sp.threshold, scan_factor=sp.scan_factor,
                                           angle=np.radians(sp.scan_angle_deg), idw_radius=sp.idw_radius)
        rows = surface.detect(parts.x[ids], parts.volume[ids], ~parts.wall[ids], ctx.layout.n_local, h=s.h,
                              dx=parts.dx, kernel=s.sph.kernel, params=params)
        owned_x = parts.x[ctx.owned]
        gathered = ctx.comm.allgather((ctx.layout.owned_ids[rows.flag], owned_x[rows.flag], rows.normal[rows.flag]))
        sid = np.concatenate([g[0] for g in gathered])
        sx = np.concatenate([g[1] for g in gathered]).reshape(-1, 3)
        snormal = np.concatenate([g[2] for g in gathered]).reshape(-1, 3)
        order = np.argsort(sid)
        return {"surface": SurfaceSet(ids=sid[order], x=sx[order], normals=snormal[order], flag_rows=rows.flag,
                                      normal_rows=rows.normal)}
