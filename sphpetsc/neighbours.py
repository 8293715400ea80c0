"""Neighbour pairs within the kernel support, for the rows a rank owns.

scipy's cKDTree over the rank's owned + halo particles; the rows are processed in chunks so the
pair arrays of one chunk are all that is ever alive (no pairs x 3 array is kept).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

CHUNK_ROWS = 20000


def pair_chunks(x_local: np.ndarray, n_rows: int, radius: float, chunk: int = CHUNK_ROWS):
    """Yield (start, stop, i, j, r) for rows i in [0, n_rows) of x_local (the owned particles come first) and
    every j != i of x_local with |x_i - x_j| < radius; i and j index x_local."""
    tree = cKDTree(x_local)
    for start in range(0, n_rows, chunk):
        stop = min(start + chunk, n_rows)
        sub = cKDTree(x_local[start:stop])
        m = sub.sparse_distance_matrix(tree, radius, output_type="ndarray")
        i = m["i"].astype(np.int64) + start
        j = m["j"].astype(np.int64)
        r = m["v"]
        keep = (i != j) & (r < radius)
        yield start, stop, i[keep], j[keep], r[keep]
