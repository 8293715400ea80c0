"""The explicit product's rows by pattern: a straight-line AVX-512 loop for each frequent row pattern.

On a lattice numbered x-fastest inside the rank (distribute.py), a row's columns are a few runs of
consecutive columns (the stencil's lines along x: 25 runs of 1 to 5 for an interior row at h_ratio
1.5), and most rows share one pattern: the same length and the same runs, shifted (matmult.c,
``sph_row_patterns``, finds them).  For a pattern known when the loop is compiled, each 8-entry
chunk of the row's values is met by x assembled from one zero-masked vector load per run it
overlaps (OR-ed: the masked-off lanes are +0.0), with constant masks and offsets, instead of a
gather: on the machine of benchmarks/results/step_bound.md a gather of 8 doubles costs more than
the memory time of the 96 bytes it serves, the loads do not.

The loop is generated here as C for the patterns of at least ``MIN_SHARE`` of the rows (at most
``MAX_PATTERNS``; the other rows take matmult.c's gather loop), appended to matmult.c and compiled
like it (matmult.pattern_loop: cached by the source, so a problem's patterns compile once).
Each row is still summed in a fixed order (per lane over its chunks, four accumulators, then across
lanes); the set-up check against PETSc's MatMult (matmult.AGREEMENT) covers the generated loop too.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

MAX_PATTERNS = 16           # the generated loops: one switch case each (kind & PATTERN_BITS; GATHER: gather)
MIN_SHARE = 0.002           # a pattern gets its own loop when at least this share of the rows has it
MIN_ROWS = 64
TABLE = 4096                # patterns the detector keeps (the rest of the rows: gather)
PATTERN_BITS = 0x7F
GATHER = 0x7F
DEFER_SOURCE = 0x80         # the row has off-diagonal entries: its source is added in that block's pass


@dataclass(frozen=True)
class RowPatterns:
    """The rows' kinds (uint8: the low bits index ``patterns``, GATHER for the gather loop; the
    DEFER_SOURCE bit set by matmult.CompiledProduct on rows with off-diagonal entries) and the
    patterns, each a tuple of (koff, len) runs."""
    kind: np.ndarray
    patterns: tuple
    x_stride: tuple = ()      # per pattern: the lattice line its runs prefetch x by (0: none), see _x_stride

    @property
    def specialised_share(self) -> float:
        return float(np.count_nonzero((self.kind & PATTERN_BITS) != GATHER)) / max(1, self.kind.size)


def detect(dll, ia: np.ndarray, ja: np.ndarray) -> RowPatterns:
    """The frequent patterns of a CSR block (int32 ia, ja) and each row's kind."""
    n = ia.size - 1
    pattern = np.empty(n, dtype=np.int32)
    start = np.zeros(TABLE + 1, dtype=np.int32)
    count = np.zeros(TABLE, dtype=np.int64)
    cap_runs = 64 * TABLE
    runs = np.zeros(cap_runs, dtype=np.uint32)
    fn = dll.sph_row_patterns
    fn.restype = ctypes.c_int64
    fn.argtypes = [ctypes.c_int64] + [ctypes.c_void_p] * 3 + [ctypes.c_int32, ctypes.c_void_p, ctypes.c_void_p,
                                                               ctypes.c_int64, ctypes.c_void_p]
    found = fn(n, ia.ctypes.data, ja.ctypes.data, pattern.ctypes.data, TABLE, start.ctypes.data,
               runs.ctypes.data, cap_runs, count.ctypes.data)
    kind = np.full(n, GATHER, dtype=np.uint8)
    if found <= 0:
        return RowPatterns(kind, ())
    threshold = max(MIN_ROWS, MIN_SHARE * n)
    chosen = [p for p in np.argsort(-count[:found], kind="stable")[:MAX_PATTERNS] if count[p] >= threshold]
    lookup = np.full(found + 1, GATHER, dtype=np.uint8)     # pattern -1 (not in the table) -> the last slot
    patterns = []
    for index, p in enumerate(chosen):
        lookup[p] = index
        r = runs[start[p]:start[p + 1]]
        patterns.append(tuple((int(v & 0xFFFF), int(v >> 16)) for v in r))
    kind[:] = lookup[pattern]
    strides = tuple(_x_stride(ja[ia[row]:ia[row + 1]], runs)
                    for runs, row in zip(patterns, (int(np.argmax(pattern == p)) for p in chosen)))
    return RowPatterns(kind, tuple(patterns), strides)


def _x_stride(cols: np.ndarray, runs: tuple) -> int:
    """The stride a pattern's row prefetches x by, from one of its rows' columns.

    On rows numbered x fastest, a row's runs come in groups, one per plane of the stencil (a jump
    of about a plane between groups), the runs of a group one lattice line apart: the stride.  The
    loop prefetches x + ja[koff] + stride for every run: the x a row one lattice line later reads
    there.  Measured on the 1e6 cuboid (126 x 126 x 63): the product at 1.11 of the read rate
    against 1.20 without; prefetching only the last run of each group, whose lines alone are new
    to the cache, was slower than none (1.41), and so were a stride of 1/2 and 2 lines.  0 (no x
    prefetch) when the heads do not look like a lattice."""
    heads = cols[[koff for koff, _ in runs]].astype(np.int64)
    if heads.size < 3:
        return 0
    jumps = np.diff(heads)
    plane = jumps > 4 * np.median(jumps)
    within = jumps[~plane]
    if within.size == 0 or not plane.any():
        return 0
    return int(np.median(within))


PATTERN_PREFETCH = "4 * PREFETCH"   # values prefetched 1024 entries ahead (matmult.c's PREFETCH is 256)


def _row_function(index: int, runs: tuple, x_stride: int = 0) -> list[str]:
    """C of one pattern's row: chunk t of the values (entries 8t .. 8t+7) times x assembled from
    zero-masked loads, one per run overlapping the chunk (lane e - 8t of run j reads
    x[ja[koff_j] + e - koff_j]), OR-ed together (independent loads: no chain through a merge).
    The values are prefetched in software; the index stream is left to the hardware (measured:
    prefetching it too, or the values 256 or 512 entries ahead, was no faster)."""
    m = sum(length for _, length in runs)
    out = [f"static inline double row_p{index}(const int32_t *restrict jr, const double *restrict ar, "
           "const double *restrict x)", "{",
           "    __m512d s0 = _mm512_setzero_pd(), s1 = s0, s2 = s0, s3 = s0;"]
    out += [f"    _mm_prefetch((const char *)(ar + {PATTERN_PREFETCH} + {o}), _MM_HINT_T0);" for o in range(0, m, 8)]
    if x_stride:
        out += [f"    _mm_prefetch((const char *)(x + jr[{koff}] + {x_stride}), _MM_HINT_T0);" for koff, _ in runs]
    for t in range((m + 7) // 8):
        lo, hi = 8 * t, min(8 * t + 8, m)
        loads = []
        for koff, length in runs:
            a, b = max(koff, lo), min(koff + length, hi)
            if a < b:
                mask = sum(1 << (e - lo) for e in range(a, b))
                loads.append(f"_mm512_castpd_si512(_mm512_maskz_loadu_pd(0x{mask:02x}, x + jr[{koff}] - ({koff - lo})))")
        xv = loads[0]
        for more in loads[1:]:
            xv = f"_mm512_or_si512({xv}, {more})"
        full = (1 << (hi - lo)) - 1
        values = f"_mm512_loadu_pd(ar + {lo})" if full == 0xFF else f"_mm512_maskz_loadu_pd(0x{full:02x}, ar + {lo})"
        out.append(f"    s{t % 4} = _mm512_fmadd_pd({values}, _mm512_castsi512_pd({xv}), s{t % 4});")
    out += ["    return _mm512_reduce_add_pd(_mm512_add_pd(_mm512_add_pd(s0, s1), _mm512_add_pd(s2, s3)));", "}"]
    return out


def source(patterns: tuple, x_stride: tuple = ()) -> str:
    """C appended to matmult.c: the pattern rows and ``sph_matmult_patterns`` (matmult.c's
    sph_matmult_avx512 with a kind per row; the rows marked DEFER_SOURCE are finished (the source q,
    the fused Euler step) by the off-diagonal block's pass, so that every row rounds as
    (A_d x + A_o x) + q)."""
    out = ["", "/* generated by sphpetsc/row_patterns.py for this operator's frequent row patterns */",
           "#if HAVE_AVX512"]
    for index, runs in enumerate(patterns):
        out += _row_function(index, runs, x_stride[index] if index < len(x_stride) else 0)
    out += ["void sph_matmult_patterns(int64_t n, const int32_t *restrict ia, const int32_t *restrict ja,",
            "                          const double *restrict a, const double *restrict x, double *restrict y, int add,",
            "                          sph_finish *fin, const uint8_t *restrict kind)",
            "{",
            "    sph_acc acc = {0.0, 0.0, 0.0, 0};",
            "    for (int64_t r = 0; r < n; r++) {",
            "        const int32_t kb = ia[r];",
            "        double s;",
            f"        switch (kind[r] & {PATTERN_BITS}) {{"]
    out += [f"        case {i}: s = row_p{i}(ja + kb, a + kb, x); break;" for i in range(len(patterns))]
    out += ["        default: s = row_avx512(r, ia, ja, a, x);",
            "        }",
            f"        store(y, r, add ? y[r] + s : s, (kind[r] & {DEFER_SOURCE}) ? NULL : fin, &acc);",
            "    }",
            "    gathered(fin, &acc);",
            "}",
            "#endif", ""]
    return "\n".join(out)
