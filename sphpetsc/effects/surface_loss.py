"""Surface losses: Newton cooling of the body's free flat faces to an ambient temperature,

    P_a = -h A_a (T_a - T_ambient),

with A_a the area of the cell faces of particle a that lie on the chosen faces (dx^2 each: a corner
cell of two chosen faces has 2 dx^2).  The particle's temperature sits half a cell inside the face,
so the heat crosses half a cell of conduction and the film in series: the conductance of a face is
h dx^2 / (1 + h dx / (2 k_a)) (without the half cell the loss is first-order in dx: 1.7 % of the
ambient too warm at 15 per side on the Robin slab of tests/test_surface_loss.py).  A term that acts at every step and depends on the temperature
(terms.StateTerm), with its Jacobian -h A_a for the implicit schemes and its power for the energy
audit; the explicit limit is tightened by h A_a / (m_a c_a) (stability.with_rate).

Scene table ``[surface_loss]``: ``h`` [W/(m^2 K)] (0: no losses), ``temperature`` [K, a rise above
ambient like every temperature here], ``faces`` (default the top face, zmax).  Flat faces of the
cuboid only; curved (detected) surfaces are not supported yet.
"""

from __future__ import annotations

import numpy as np

from ..errors import SceneError
from .base import Effect

_FACE_AXES = {"xmin": (0, -1), "xmax": (0, 1), "ymin": (1, -1), "ymax": (1, 1), "zmin": (2, -1), "zmax": (2, 1)}


class NewtonCooling:
    """The state term: rows with exposed area only (most particles have none)."""

    def __init__(self, rows, conductance, ambient):
        self.name = "surface_loss"
        self.rows, self.g, self.ambient = rows, conductance, ambient     # g = h A, W/K

    def add(self, t, T, out):
        out[self.rows] -= self.g * (T[self.rows] - self.ambient)

    def add_jacobian(self, t, T, diag):
        diag[self.rows] -= self.g

    def power(self, t, T) -> float:
        return float(-self.g @ (T[self.rows] - self.ambient))

    def rate_bound(self, heat_capacity) -> float:
        return float((self.g / heat_capacity[self.rows]).max(initial=0.0))


class SurfaceLoss(Effect):
    name = "surface_loss"
    table = "surface_loss"
    schema = {
        "h": ("float", 0.0, (lambda v: v >= 0, "must be >= 0")),      # heat transfer coefficient
        "temperature": ("float", 0.0, None),                           # ambient, K
        "faces": ("faces", ("zmax",), (lambda v: len(v) > 0, "must name at least one face")),
    }

    @staticmethod
    def active(scene):
        return scene.surface_loss.h > 0

    def provides(self, scene):
        return ("term:surface_loss",)

    def build(self, ctx):
        s, parts = ctx.scene, ctx.particles
        faces = s.surface_loss.faces
        if s.geometry.shape != "cuboid":
            raise SceneError(f"surface_loss: flat faces of a cuboid only (geometry.shape = {s.geometry.shape!r})")
        walls = set(faces) & set(s.boundary.dirichlet)
        if walls:
            raise SceneError(f"surface_loss.faces: {', '.join(sorted(walls))} held by boundary.dirichlet")
        cell, dx = parts.cell[ctx.owned], parts.dx
        half = 0.5 * np.asarray(s.body_size)
        top = np.array([half[0], half[1], 0.0])          # the body spans [-L/2, L/2]^2 x [-Lz, 0]
        exposed = np.zeros(cell.shape[0])
        for face in faces:
            axis, side = _FACE_AXES[face]
            plane = top[axis] if side > 0 else top[axis] - 2 * half[axis]
            exposed += np.abs(cell[:, axis] - plane) < 0.5 * dx * (1 + 1e-9)
        rows = np.flatnonzero(exposed)
        h = s.surface_loss.h
        g = h * dx * dx * exposed[rows] / (1.0 + h * dx / (2.0 * parts.k[ctx.owned][rows]))
        return {"term:surface_loss": NewtonCooling(rows, g, s.surface_loss.temperature)}
