"""SPH kernels: value and the pair factor F of grad_a W_ab = r_ab F_ab.

Only Wendland C2 in 3-D is offered (SPEC section 4):
    W(q) = 21 / (16 pi h^3) (1 - q/2)^4 (2 q + 1),  q = r / h in [0, 2].
dW/dr = -5 sigma q (1 - q/2)^3 / h, so F = (dW/dr) / r = -5 sigma (1 - q/2)^3 / h^2, which is
finite at r = 0 and negative inside the support.
"""

from __future__ import annotations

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
