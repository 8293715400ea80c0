"""The two kinds of term an effect can add to the right-hand side of M dT/dt = L T + terms, every
step (the stepper sees only these protocols, never which physics a term is):

* ``SourceTerm``: independent of the temperature, averaged over each step (the laser: the energy of
  a step is exact whatever dt and whatever the scheme, since every stage sees the step's average);
  ``moving`` False means it is evaluated once for the whole run; ``lit(t0, t1)`` False means it is
  zero over the step, which then does no source work at all.
* ``StateTerm``: depends on the temperature (surface losses; later k(T), latent heat): evaluated at
  each stage's state, with its Jacobian's diagonal for the implicit schemes, and its power for the
  energy audit.

Arrays are this rank's rows (owned particles in row order), powers in W.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class SourceTerm(Protocol):
    name: str
    moving: bool

    def fill(self, t0: float, t1: float, out: np.ndarray) -> float:
        """Write the power per row [W], averaged over [t0, t1], into ``out``; return its sum."""

    def lit(self, t0: float, t1: float) -> bool:
        """Whether the term is non-zero anywhere in [t0, t1)."""


@runtime_checkable
class StateTerm(Protocol):
    name: str

    def add(self, t: float, T: np.ndarray, out: np.ndarray) -> None:
        """Add the power per row [W] at temperature T to ``out``."""

    def add_jacobian(self, t: float, T: np.ndarray, diag: np.ndarray) -> None:
        """Add d(power)/dT per row [W/K] to ``diag`` (the term's Jacobian is diagonal)."""

    def power(self, t: float, T: np.ndarray) -> float:
        """This rank's total power [W] at temperature T (positive: into the body)."""

    def rate_bound(self, heat_capacity: np.ndarray) -> float:
        """An upper bound of |d(power_a)/dT_a| / (m_a c_a) over this rank's rows [1/s]: what the term
        adds to the explicit stability limit's |lambda_max| (stability.with_rate)."""
