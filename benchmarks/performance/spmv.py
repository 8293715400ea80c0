"""Compiled sparse products of the explicit operator A = M^-1 L for the step-bound benchmark
(spmv_kernels.c, built at run time like the bandwidth kernels, called through ctypes): a double
CSR product (what PETSc's SeqAIJ stores) and the single-precision-values product (8 instead of
12 bytes per stored entry, accumulated in double).  No PETSc here: the worker wraps these in a
MatShell when TS steps with them.

The single-precision operator (F32Operator): the off-diagonal entries l_ab of L = M A rounded to
float; L's diagonal kept in double as

    d_a = L_aa + sum_b (L_ab - float(L_ab))          (b != a, in double)

so that every row sum of the stored operator equals the double operator's (a zero-row-sum row stays
exactly conservative) and a symmetric L stays exactly symmetric (the same double rounds to the
same float on both sides); M^-1 in double.  y = M^-1 (d x + l x).  Bytes a product reads: 8 per
off-diagonal entry, 4 per row offset, 8 + 8 per row for d and M^-1, x once, y with its
write-allocate.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from .bandwidth import build

SOURCE = Path(__file__).with_name("spmv_kernels.c")


def library():
    path, info = build(SOURCE)
    lib = ctypes.CDLL(path)
    P, S = ctypes.c_void_p, ctypes.c_size_t
    lib.spmv_have_avx512.restype, lib.spmv_have_avx512.argtypes = ctypes.c_int, []
    names = {"f64": [S, P, P, P, P, P], "f32": [S, P, P, P, P, P, P, P]}
    variants = ["scalar"] + (["avx512"] if lib.spmv_have_avx512() else [])
    for form, args in names.items():
        for v in variants:
            fn = getattr(lib, f"spmv_{form}_{v}")
            fn.restype, fn.argtypes = None, args
    return lib, variants, info


def _ptr(a):
    return a.ctypes.data


class CSR64:
    """The double CSR of A (int32 indices), the plain C product over it."""

    def __init__(self, ia, ja, a, variant="avx512"):
        self.lib, variants, self.build_info = library()
        self.variant = variant if variant in variants else "scalar"
        self.ia = np.ascontiguousarray(ia, dtype=np.int32)
        self.ja = np.ascontiguousarray(ja, dtype=np.int32)
        self.a = np.ascontiguousarray(a, dtype=np.float64)
        self.n = self.ia.size - 1
        self._fn = getattr(self.lib, f"spmv_f64_{self.variant}")

    def mult(self, x: np.ndarray, y: np.ndarray):
        self._fn(self.n, _ptr(self.ia), _ptr(self.ja), _ptr(self.a), _ptr(x), _ptr(y))

    def read_bytes(self) -> dict:
        n = self.n
        return {"values": 8 * self.a.size, "column_indices": 4 * self.ja.size, "row_offsets": 4 * (n + 1),
                "x_read": 8 * n, "y_write_allocate": 8 * n}


class F32Operator:
    """The single-precision-values operator built from the double CSR of A = M^-1 L and M."""

    def __init__(self, ia, ja, a, heat_capacity, variant="avx512"):
        self.lib, variants, self.build_info = library()
        self.variant = variant if variant in variants else "scalar"
        ia = np.asarray(ia, dtype=np.int64)
        n = ia.size - 1
        m = np.asarray(heat_capacity, dtype=np.float64)
        row = np.repeat(np.arange(n), np.diff(ia))
        on_diag = np.asarray(ja) == row
        if np.bincount(row[on_diag], minlength=n).max(initial=0) > 1:
            raise ValueError("duplicate diagonal entries")
        L = np.asarray(a, dtype=np.float64) * m[row]          # L = M A, row by row, in double
        off = ~on_diag
        self.l = L[off].astype(np.float32)
        residual = np.bincount(row[off], weights=L[off] - self.l.astype(np.float64), minlength=n)
        self.d = np.bincount(row[on_diag], weights=L[on_diag], minlength=n) + residual
        self.minv = 1.0 / m
        self.ja = np.asarray(ja)[off].astype(np.int32)
        self.ia = np.concatenate([[0], np.cumsum(np.bincount(row[off], minlength=n))]).astype(np.int32)
        self.n = n
        self.row_sum_error = float(np.max(np.abs(
            (self.d + np.bincount(row[off], weights=self.l.astype(np.float64), minlength=n))
            - np.bincount(row, weights=L, minlength=n)), initial=0.0))
        self._fn = getattr(self.lib, f"spmv_f32_{self.variant}")

    def mult(self, x: np.ndarray, y: np.ndarray):
        self._fn(self.n, _ptr(self.ia), _ptr(self.ja), _ptr(self.l), _ptr(self.d), _ptr(self.minv),
                 _ptr(x), _ptr(y))

    def read_bytes(self) -> dict:
        n = self.n
        return {"values": 4 * self.l.size, "column_indices": 4 * self.ja.size, "row_offsets": 4 * (n + 1),
                "diagonal_and_minv": 16 * n, "x_read": 8 * n, "y_write_allocate": 8 * n}
