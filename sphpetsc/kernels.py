"""SPH kernels: value and the pair factor F of grad_a W_ab = r_ab F_ab.

Only Wendland C2 in 3-D is offered (SPEC section 4):
    W(q) = 21 / (16 pi h^3) (1 - q/2)^4 (2 q + 1),  q = r / h in [0, 2].
dW/dr = -5 sigma q (1 - q/2)^3 / h, so F = (dW/dr) / r = -5 sigma (1 - q/2)^3 / h^2, which is
finite at r = 0 and negative inside the support.
"""

from __future__ import annotations

import math

import numpy as np

SUPPORT = 2.0     # kernel support radius in units of h


def wendland_c2(r, h):
    q = np.asarray(r) / h
    sigma = 21.0 / (16.0 * np.pi * h ** 3)
    return np.where(q < SUPPORT, sigma * (1.0 - 0.5 * q) ** 4 * (2.0 * q + 1.0), 0.0)


def wendland_c2_F(r, h):
    """F_ab = (dW/dr) / r, so that grad_a W_ab = (r_a - r_b) F_ab."""
    q = np.asarray(r) / h
    sigma = 21.0 / (16.0 * np.pi * h ** 3)
    return np.where(q < SUPPORT, -5.0 * sigma * (1.0 - 0.5 * q) ** 3 / h ** 2, 0.0)


KERNELS = {"wendland_c2": (wendland_c2, wendland_c2_F)}


def lattice_second_moment(F, h_ratio: float) -> float:
    """-sum_b F(r_b) x_b^2 over the infinite cubic lattice of unit spacing (with h = h_ratio):
    1 for the continuous kernel; the lattice sum deviates by up to 2 % for h_ratio < 1.5."""
    n = int(math.ceil(SUPPORT * h_ratio)) + 1
    g = np.arange(-n, n + 1, dtype=float)
    X = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(X, axis=1)
    m = r > 0
    return float(-(F(r[m], h_ratio) * X[m, 0] ** 2).sum())


FOURTH_ORDER_RATIO = 2.0 / 3.0


def fourth_order_F(F, h_ratio: float, ratio: float = FOURTH_ORDER_RATIO):
    """Pair factor of a Laplacian whose O(h^2) kernel-smoothing error is cancelled.

    The SPH Laplacian with smoothing length h behaves as lap + C h^2 lap^2 + O(h^4); combining the
    kernel at h and at h2 = ratio * h as (h^2 L_h2 - h2^2 L_h) / (h^2 - h2^2) removes the h^2 term
    (Richardson extrapolation in h).  Each kernel is first normalised by its lattice second moment
    so the combination stays consistent on the lattice.  The support is that of h (no extra
    neighbours); pairs beyond 2 h2 get negative weights, so the operator is symmetric and
    conservative but not an M-matrix (no discrete maximum principle)."""
    h2r = ratio * h_ratio
    m_h = lattice_second_moment(F, h_ratio)
    m_h2 = lattice_second_moment(F, h2r)
    a = 1.0 / (1.0 - ratio ** 2)

    def F4(r, h):
        h2 = ratio * h
        return a * F(r, h2) / m_h2 - a * ratio ** 2 * F(r, h) / m_h
    return F4
