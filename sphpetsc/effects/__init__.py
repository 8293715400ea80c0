"""The effects a scene can call for (base.py says what an effect is).  The problem builder orders
them by what they need and provide; this tuple is where an effect is registered."""

from .base import BuildContext, Effect
from .detected_depth import DetectedDepth
from .heat_conduction import Conduction
from .laser_source import LaserSource
from .plane_depth import PlaneDepth
from .surface_detection import SurfaceDetection, SurfaceSet
from .walls import DirichletWalls

EFFECTS = (SurfaceDetection, Conduction, DirichletWalls, PlaneDepth, DetectedDepth, LaserSource)


def effect_tables() -> dict:
    """The scene tables the effects bring: {table: schema}."""
    return {e.table: e.schema for e in EFFECTS if e.table}


__all__ = ["EFFECTS", "BuildContext", "Effect", "SurfaceSet", "effect_tables"]
