"""Point evaluation of FE fields through a sparse probe matrix built once.

scikit-fem's ``basis.probes`` accepts a point only if its barycentric coordinates are >= -eps
in some element, and otherwise searches every element and raises.  Points on the top face
(z = 0 to round-off) and SPH particles just outside a faceted surface need a tolerant finder,
so this module locates points itself:

1. candidates: the ``k`` elements with the nearest centroids (a KD-tree), then 64 and 256 for points
   none of whose candidates contains them;
2. barycentric coordinates in the straight-sided tetrahedron of each candidate (vectorised);
   the candidate whose smallest coordinate is largest wins;
3. on a curved (quadratic-geometry) mesh, Newton steps of the isoparametric map from those
   coordinates (no exception if they fail); curving moves the elements next to the surface, so
   a point that lands outside its element is retried with Newton in every candidate;
4. coordinates outside the element are clipped to it, so a point outside the mesh takes the
   value at a nearby point of the mesh; ``info`` reports how many points moved and how far.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


def as_points(points) -> np.ndarray:
    """(3, n) float array from (3, n) or (n, 3) input ((3, 3) is read as (3, n))."""
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.size == 3:
        p = p.reshape(3, 1)
    if p.ndim != 2 or 3 not in p.shape:
        raise ValueError(f"probe points must have shape (3, n) or (n, 3), got {p.shape}")
    return np.ascontiguousarray(p if p.shape[0] == 3 else p.T)


class _Locator:
    def __init__(self, mesh):
        verts = mesh.p[:, mesh.t]                                  # (3, 4, nel): vertices only
        self.v0 = verts[:, 0]
        A = np.stack([verts[:, i] - verts[:, 0] for i in (1, 2, 3)], axis=-1)   # (3, nel, 3)
        self.invA = np.linalg.inv(A.transpose(1, 0, 2))           # (nel, 3, 3)
        self.tree = cKDTree(verts.mean(axis=1).T)
        self.nel = mesh.t.shape[1]

    def barycentric(self, x, cells):
        X = np.einsum("nij,jn->in", self.invA[cells], x - self.v0[:, cells])
        return np.vstack([1.0 - X.sum(axis=0), X])

    def locate(self, x, k, mapping=None):
        """Best of the k nearest candidates; with ``mapping`` (curved mesh) the coordinates of
        every candidate are refined by Newton first, since curving moves interior elements too."""
        k = min(k, self.nel)
        cand = self.tree.query(x.T, k)[1].reshape(x.shape[1], k)
        xr = np.repeat(x, k, axis=1)
        lam = self.barycentric(xr, cand.ravel())
        if mapping is not None:
            X = _newton(mapping, xr, lam[1:], cand.ravel())
            lam = np.vstack([1.0 - X.sum(axis=0), X])
        lam = lam.reshape(4, x.shape[1], k)
        score = lam.min(axis=0)
        best = score.argmax(axis=1)
        rows = np.arange(x.shape[1])
        return cand[rows, best], lam[1:, rows, best], score[rows, best]


def _newton(mapping, x, X, cells, iters=10):
    """Refine reference coordinates X of points x under a curved map (no exceptions)."""
    for _ in range(iters):
        F = mapping.F(X[:, :, None], tind=cells)[:, :, 0]
        J = mapping.invDF(X[:, :, None], tind=cells)[:, :, :, 0]   # (3, 3, n)
        dX = np.einsum("ijn,jn->in", J, x - F)
        if not np.all(np.isfinite(dX)):
            return X
        X = X + dX
        if np.abs(dX).max(initial=0.0) < 1e-13:
            break
    return X


def probe_matrix(basis, points, *, k: int = 16, chunk: int = 20000):
    """Sparse (n x N) matrix P with P @ u = u at the points, and an info dict.

    ``points``: (3, n) or (n, 3) in m.  info = {"projected": how many points were moved onto the
    mesh, "max_shift_m": the largest move}, so a caller can tell a projection by a round-off
    distance from a point that missed the body."""
    pts = as_points(points)
    mesh = basis.mesh
    loc = _Locator(mesh)
    curved = not getattr(mesh, "affine", True)
    n = pts.shape[1]
    cells = np.empty(n, dtype=np.int64)
    ref = np.empty((3, n))
    for s in range(0, n, chunk):
        sl = slice(s, min(s + chunk, n))
        x = pts[:, sl]
        c, X, score = loc.locate(x, k)
        if curved:
            X = _newton(basis.mapping, x, X, c)
            score = np.vstack([1.0 - X.sum(axis=0), X]).min(axis=0)
        mapping = basis.mapping if curved else None
        for kk in (k, 64, 256):
            bad = np.nonzero(score < -1e-10)[0]
            if bad.size == 0 or (kk == k and not curved):
                continue
            c2, X2, score2 = loc.locate(x[:, bad], kk, mapping)
            better = score2 > score[bad]
            c[bad[better]], X[:, bad[better]], score[bad[better]] = c2[better], X2[:, better], score2[better]
        lam = np.clip(np.vstack([1.0 - X.sum(axis=0), X]), 0.0, None)
        lam /= lam.sum(axis=0)
        cells[sl], ref[:, sl] = c, lam[1:]
    moved = basis.mapping.F(ref[:, :, None], tind=cells)[:, :, 0]
    shift = np.linalg.norm(moved - pts, axis=0)
    phis = np.array([np.asarray(basis.elem.gbasis(basis.mapping, ref[:, :, None], i, tind=cells)[0])[:, 0]
                     for i in range(basis.Nbfun)])
    rows = np.tile(np.arange(n), basis.Nbfun)
    P = sp.coo_matrix((phis.ravel(), (rows, basis.element_dofs[:, cells].ravel())),
                      shape=(n, basis.N)).tocsr()
    tol = 1e-9 * float(np.ptp(mesh.p, axis=1).max())
    return P, {"projected": int((shift > tol).sum()), "max_shift_m": float(shift.max(initial=0.0))}
