"""Collectives over per-row arrays that some effects need beyond a rank's share: the distinct
lattice coordinates (a set of the lattice's side, not of its volume), and, where a beam column
crosses the ranks, the whole body's rows (an N-sized view: the detected depth on a curved body and
the powder layer's column depth only; distribute.py)."""

from __future__ import annotations

import numpy as np


def lattice_nodes(values: np.ndarray, dx: float, comm) -> np.ndarray:
    """The distinct values (cell-centre coordinates along one axis) over all ranks, sorted."""
    mine = np.unique(np.round(values / dx, 6))
    return np.unique(np.concatenate(comm.allgather(mine))) * dx


def gather_owned(comm, layout, local: np.ndarray) -> np.ndarray:
    """Every rank gets the per-row array of all rows in global row order (an N-sized view: only
    where an effect needs the whole body, see the module docstring)."""
    parts = comm.allgather(np.ascontiguousarray(local))
    return np.concatenate(parts) if parts else local
