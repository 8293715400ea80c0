"""Neighbour pairs within the kernel support, for the rows a rank owns.

scipy's cKDTree over the rank's owned + halo particles; the rows are processed in chunks so the
pair arrays of one chunk are all that is ever alive (no pairs x 3 array is kept).  A chunk holds
about PAIRS_PER_CHUNK pairs whatever the kernel width: at h_ratio 2.5 a particle has ~520
neighbours, at 1.5 ~110, so a fixed number of rows would make the wide kernel's temporaries
five times larger.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

PAIRS_PER_CHUNK = 2_000_000


def rows_per_chunk(tree: cKDTree, x_rows: np.ndarray, radius: float, pairs: int = PAIRS_PER_CHUNK,
                   sample: int = 512) -> int:
    """How many rows give about ``pairs`` neighbour pairs, from the densest of a sample of rows."""
    if x_rows.shape[0] == 0:
        return 1
    probe = x_rows[np.linspace(0, x_rows.shape[0] - 1, min(sample, x_rows.shape[0])).astype(np.int64)]
    densest = int(tree.query_ball_point(probe, radius, return_length=True).max())
    return int(np.clip(pairs // max(densest, 1), 256, 100_000))


def pair_chunks(x_local: np.ndarray, n_rows: int, radius: float, pairs: int = PAIRS_PER_CHUNK):
    """Yield (start, stop, i, j, r) for rows i in [0, n_rows) of x_local (the owned particles come first) and
    every j != i of x_local with |x_i - x_j| < radius; i and j index x_local."""
    tree = cKDTree(x_local)
    chunk = rows_per_chunk(tree, x_local[:n_rows], radius, pairs)
    for start in range(0, n_rows, chunk):
        stop = min(start + chunk, n_rows)
        sub = cKDTree(x_local[start:stop])
        m = sub.sparse_distance_matrix(tree, radius, output_type="ndarray")
        i = m["i"].astype(np.int64) + start
        j = m["j"].astype(np.int64)
        r = m["v"]
        keep = (i != j) & (r < radius)
        yield start, stop, i[keep], j[keep], r[keep]
