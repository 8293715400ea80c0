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
# A chunk's temporaries cost about 110 bytes per pair (the pair arrays, the weights, the COO -> CSR
# conversion), against 12 per stored entry: a fixed 2e6-pair chunk was 220 MiB on every rank, the
# whole operator of a rank with 1.3e5 rows (benchmarks/results/scaling.md).  So a chunk is also at
# most 1/CHUNKS_PER_RANK of the rank's pairs (a tenth of its operator's size in temporaries), and
# memory per rank falls as 1/P.
CHUNKS_PER_RANK = 64
MIN_PAIRS_PER_CHUNK = 50_000
# Pairs are kept strictly inside the support: |x_a - x_b| < radius (1 - SUPPORT_EDGE).  On the
# lattice many neighbours sit at exactly 2h (offsets (3,0,0), (2,2,1) dx at h_ratio 1.5); their
# computed distance falls either side of 2h by round-off and their weight is round-off (the
# kernel's (1 - q/2)^3 factor), so storing them only cost 14 % of the matrix.  The distance is
# symmetric in a and b (IEEE subtraction), so the rule keeps a pair from both ends or neither and
# the operator stays conservative; a pair dropped within 1e-9 of the edge has a weight below 1e-27
# of the largest.
SUPPORT_EDGE = 1e-9


def rows_per_chunk(tree: cKDTree, x_rows: np.ndarray, radius: float, pairs: int = PAIRS_PER_CHUNK,
                   sample: int = 512) -> int:
    """How many rows give about ``pairs`` neighbour pairs (and at most 1/CHUNKS_PER_RANK of all the
    rows' pairs), from the densest of a sample of rows."""
    if x_rows.shape[0] == 0:
        return 1
    probe = x_rows[np.linspace(0, x_rows.shape[0] - 1, min(sample, x_rows.shape[0])).astype(np.int64)]
    densest = int(tree.query_ball_point(probe, radius, return_length=True).max())
    share = max(MIN_PAIRS_PER_CHUNK, densest * x_rows.shape[0] // CHUNKS_PER_RANK)
    return int(np.clip(min(pairs, share) // max(densest, 1), 256, 100_000))


def pair_chunks(x_local: np.ndarray, n_rows: int, radius: float, pairs: int = PAIRS_PER_CHUNK):
    """Yield (start, stop, i, j, r) for rows i in [0, n_rows) of x_local (the owned particles come first) and
    every j != i of x_local with |x_i - x_j| < radius (1 - SUPPORT_EDGE); i and j index x_local."""
    tree = cKDTree(x_local)
    chunk = rows_per_chunk(tree, x_local[:n_rows], radius, pairs)
    for start in range(0, n_rows, chunk):
        stop = min(start + chunk, n_rows)
        sub = cKDTree(x_local[start:stop])
        m = sub.sparse_distance_matrix(tree, radius, output_type="ndarray")
        i = m["i"].astype(np.int64) + start
        j = m["j"].astype(np.int64)
        r = m["v"]
        keep = (i != j) & (r < radius * (1.0 - SUPPORT_EDGE))
        yield start, stop, i[keep], j[keep], r[keep]
