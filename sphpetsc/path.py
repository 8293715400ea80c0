"""The laser spot's path over the top of the body: where the beam axis is at time t.

One definition, used by the deposition, the diagnostics, the plots, the FEM reference and the
cross-checks.  Today a straight line at constant speed along +x (SPEC section 2: the centre moves
from (x0, y0) at t = 0 along +x at ``velocity``); scan-path files will provide other paths with the
same ``centre(t)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LinearPath:
    x0: float          # spot centre at t = 0, m
    y0: float
    velocity: float    # m/s along +x

    def centre(self, t):
        """(x, y) of the spot centre at time(s) t; x has the shape of t, y is a float."""
        return self.x0 + self.velocity * np.asarray(t, dtype=float), self.y0

    @property
    def moving(self) -> bool:
        return self.velocity != 0.0

    def x_range(self, t_end: float) -> tuple:
        """The extent in x the spot centre covers over [0, t_end]."""
        x1 = float(self.centre(t_end)[0])
        return min(self.x0, x1), max(self.x0, x1)
