"""Per-rank views of the particles: what the observers and the outputs read about this rank's own
rows (the owned solid particles, row order), each row keyed by its global id.

No rank holds an array over all N particles: an observer reduces over the ranks (allreduce) or
gathers a subset much smaller than N (``gather_subset``: the beam column, the surface line, the top
layer near the track).  ``gather_rows`` and ``gather_views`` bring the whole field to rank 0; they
are for the places a format demands it (a matplotlib figure, a caller that asks for one array) and
nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class LocalViews:
    """Per-row arrays of this rank's rows (row order); ``ids`` their global ids.  A gathered view
    (``gather_views``) is the same thing over every particle, ids 0..N-1 in order."""
    ids: np.ndarray        # (n,) global ids (layout.owned_ids)
    x: np.ndarray          # (n, 3) positions
    cell: np.ndarray       # (n, 3) undisturbed lattice cell centres
    depth: np.ndarray      # (n,) beam-entry depth, NaN where the beam does not reach
    surface: np.ndarray    # (n,) Marrone surface flag (False without detection)
    normal: np.ndarray     # (n, 3) surface normal (zero where not surface)
    n_global: int          # solid particles over all ranks

    @property
    def n(self) -> int:
        return int(self.ids.size)


def local_views(particles, layout, problem) -> LocalViews:
    """The views of this rank's rows: positions and cells of ``particles[layout.owned]``, the
    beam-entry depth and the surface flags and normals of the problem's products (row order)."""
    owned, n_local = layout.owned, layout.n_local
    entry, found = problem.get("entry"), problem.get("surface")
    depth = entry.depth if entry is not None else np.full(n_local, np.nan)
    flags = found.flag_rows if found is not None else np.zeros(n_local, dtype=bool)
    normals = found.normal_rows if found is not None else np.zeros((n_local, 3))
    return LocalViews(ids=np.asarray(layout.owned_ids, dtype=np.int64), x=np.array(particles.x[owned], dtype=float),
                      cell=np.array(particles.cell[owned], dtype=float), depth=np.asarray(depth, dtype=float),
                      surface=np.asarray(flags, dtype=bool), normal=np.asarray(normals, dtype=float),
                      n_global=int(layout.n_global))


def gather_subset(comm, ids, root=0, **arrays) -> dict | None:
    """Rows of a subset of the particles from every rank, concatenated and sorted by global id:
    {"id": ..., name: ...} on ``root`` (None elsewhere), on every rank with root=None.  For sets
    much smaller than N (collective)."""
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    mine = (ids, {k: np.asarray(v) for k, v in arrays.items()})
    parts = comm.allgather(mine) if root is None else comm.gather(mine, root=root)
    if parts is None:
        return None
    all_ids = np.concatenate([p[0] for p in parts])
    order = np.argsort(all_ids, kind="stable")
    out = {"id": all_ids[order]}
    for k in arrays:
        out[k] = np.concatenate([p[1][k] for p in parts])[order]
    return out


def gather_rows(comm, ids, local, n_global, fill=0.0, root=0):
    """The whole per-row array in id order on ``root`` (None elsewhere): size N on one rank, only
    where a format demands it (a figure, a merge a caller asked for)."""
    local = np.asarray(local)
    parts = comm.gather((np.asarray(ids, dtype=np.int64), local), root=root)
    if parts is None:
        return None
    out = np.full((int(n_global),) + local.shape[1:], fill, dtype=local.dtype)
    for i, vals in parts:
        out[i] = vals
    return out


def gather_views(comm, views: LocalViews, root=0) -> LocalViews | None:
    """Every rank's views on ``root``, in id order (ids 0..N-1): for figures and callers that ask
    for the whole body (the cross-check's FEM probes); None elsewhere."""
    n, ids = views.n_global, views.ids
    x = gather_rows(comm, ids, views.x, n, root=root)
    cell = gather_rows(comm, ids, views.cell, n, root=root)
    depth = gather_rows(comm, ids, views.depth, n, fill=np.nan, root=root)
    surface = gather_rows(comm, ids, views.surface, n, fill=False, root=root)
    normal = gather_rows(comm, ids, views.normal, n, root=root)
    if comm.rank != root:
        return None
    return LocalViews(ids=np.arange(n, dtype=np.int64), x=x, cell=cell, depth=depth, surface=surface,
                      normal=normal, n_global=n)
