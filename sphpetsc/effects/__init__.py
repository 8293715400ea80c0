"""The effects a scene can call for (base.py says what an effect is).  Each module below holds one
effect, which registers itself when imported; the problem builder orders them by what they need and
provide (registration order among independent ones).  Registering an effect: one import line."""

from . import surface_detection  # noqa: F401  (each import registers its effect)
from . import heat_conduction  # noqa: F401
from . import walls  # noqa: F401
from . import plane_depth  # noqa: F401
from . import detected_depth  # noqa: F401
from . import column_depth  # noqa: F401
from . import laser_source  # noqa: F401
from . import surface_loss  # noqa: F401
from .base import REGISTERED, BuildContext, Effect

EFFECTS = tuple(REGISTERED)


def effect_tables() -> dict:
    """The scene tables the effects bring: {table: schema}."""
    return {e.table: e.schema for e in EFFECTS if e.table}


__all__ = ["EFFECTS", "BuildContext", "Effect", "effect_tables"]
