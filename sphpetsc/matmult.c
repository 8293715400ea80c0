/* The explicit step's sparse product over PETSc's own AIJ arrays (sphpetsc/matmult.py builds and
 * loads this file at run time; never committed as a binary).
 *
 *     y  = A x     (add == 0: the diagonal block, the rows' own columns)
 *     y += A x     (add == 1: the off-diagonal block, over the ghost values)
 *
 * and, in a row's last pass (``fin`` not NULL, see sph_finish), y += q (the explicit step's source,
 * so that y = (A x) + q rounds as the product followed by PETSc's VecAXPY does, one pass over y
 * fewer), and for the fused explicit Euler step y = u + dt ((A u) + q) (as VecAYPX would round it),
 * with the largest |y| (the step's guard) gathered on the way: the step reads its state and writes
 * the next one in the product's own pass, where PETSc's TSEULER adds an AYPX and a VecCopy.
 *
 * for a CSR block with int32 row offsets ia, column indices ja and double values a.  Each row's sum
 * is accumulated in double, in the order of its stored entries.
 *
 * Why not PETSc's MatMult_SeqAIJ: PETSc's AVX-512 kernel gathers x eight entries at a time, like the
 * gather loop below, but it leaves the value and index streams to the hardware prefetcher.  On the
 * machine of session 7 and 8 (one core reading 18 GB/s), prefetching them PREFETCH entries ahead in
 * software gave the 1e6 product 1.28 times its read bound against PETSc's 1.44.  (Reading the rows as
 * two interleaved halves, two streams in flight, gave 1.27; but in cache it read faster than every
 * reader of the bound, intermittently, so it was reverted.)  On a core that reads 42 GB/s (Zen 5,
 * benchmarks/results/step_bound.md) the gathers themselves set the pace (1.8 times the bound), hence
 * the pattern loops.
 *
 * Two loops: AVX-512 gathers (__AVX512F__ and __AVX512VL__, for the masked tail) with two
 * accumulators, and a portable scalar loop (prefetching too), for a compiler or CPU without them.
 * Rows of the frequent patterns (sph_row_patterns below) take the loops that sphpetsc/row_patterns.py
 * generates and appends to this file: masked vector loads of x instead of gathers. */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define PREFETCH 256
#define ROWS_AHEAD 16     /* the off-diagonal row pass: the rows whose ia, y and q it prefetches ahead */

#if defined(__AVX512F__) && defined(__AVX512VL__)
#include <immintrin.h>
#define HAVE_AVX512 1
#else
#define HAVE_AVX512 0
#endif

int sph_matmult_have_avx512(void) { return HAVE_AVX512; }

/* How a row's last pass ends it (a pass given NULL is not the row's last: y holds the partial sum).
 * Layout shared with sphpetsc/matmult.py (_Finish). */
typedef struct {
    const double *q;      /* the source added to the row (NULL: none) */
    const double *u;      /* the fused Euler step's state (NULL: a plain product) */
    double dt;            /* its time step */
    const int32_t *wall_rows;   /* the fused step: the rows this pass ends whose new y the wall power */
    const double *wall_w;       /* weighs (the energy audit's sum w . T), ascending, and the weights */
    int64_t wall_n;
    double max_abs;       /* out: the largest |y| of the rows ended */
    double nonfinite;     /* out: 0 while every ended y is finite (a sum of y - y) */
    double wall_sum;      /* out: sum of wall_w y over wall_rows, in row order */
} sph_finish;

/* The per-pass accumulators of the fused step, kept in registers. */
typedef struct {
    double mx, bad, wall;
    int64_t k;
} sph_acc;

static inline void store(double *restrict y, int64_t r, double s, const sph_finish *fin, sph_acc *acc)
{
    if (!fin) {
        y[r] = s;
        return;
    }
    double v = fin->q ? s + fin->q[r] : s;
    if (fin->u) {
        v = fin->u[r] + fin->dt * v;
        double m = fabs(v);
        acc->mx = m > acc->mx ? m : acc->mx;
        acc->bad += v - v;
        if (acc->k < fin->wall_n && fin->wall_rows[acc->k] == r)
            acc->wall += fin->wall_w[acc->k++] * v;
    }
    y[r] = v;
}

static inline void gathered(sph_finish *fin, const sph_acc *acc)
{
    if (fin && fin->u) {
        fin->max_abs = acc->mx;
        fin->nonfinite = acc->bad;
        fin->wall_sum = acc->wall;
    }
}

void sph_matmult_scalar(int64_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                        const double *restrict a, const double *restrict x, double *restrict y, int add,
                        sph_finish *fin)
{
    sph_acc acc = {0.0, 0.0, 0.0, 0};
    for (int64_t i = 0; i < n; i++) {
        double s = 0.0;
        int32_t k = ia[i], end = ia[i + 1];
        for (; k + 8 <= end; k += 8) {
            __builtin_prefetch(a + k + PREFETCH, 0, 3);
            __builtin_prefetch(ja + k + PREFETCH, 0, 3);
            for (int j = 0; j < 8; j++)
                s += a[k + j] * x[ja[k + j]];
        }
        for (; k < end; k++)
            s += a[k] * x[ja[k]];
        store(y, i, add ? y[i] + s : s, fin, &acc);
    }
    gathered(fin, &acc);
}

#if HAVE_AVX512
static inline double row_avx512(int64_t i, const int32_t *restrict ia, const int32_t *restrict ja,
                                const double *restrict a, const double *restrict x)
{
    int32_t k = ia[i], end = ia[i + 1];
    __m512d s0 = _mm512_setzero_pd(), s1 = _mm512_setzero_pd();
    for (; k + 16 <= end; k += 16) {
        _mm_prefetch((const char *)(a + k + PREFETCH), _MM_HINT_T0);
        _mm_prefetch((const char *)(a + k + PREFETCH + 8), _MM_HINT_T0);
        _mm_prefetch((const char *)(ja + k + PREFETCH), _MM_HINT_T0);
        __m256i i0 = _mm256_loadu_si256((const __m256i *)(ja + k));
        __m256i i1 = _mm256_loadu_si256((const __m256i *)(ja + k + 8));
        s0 = _mm512_fmadd_pd(_mm512_loadu_pd(a + k), _mm512_i32gather_pd(i0, x, 8), s0);
        s1 = _mm512_fmadd_pd(_mm512_loadu_pd(a + k + 8), _mm512_i32gather_pd(i1, x, 8), s1);
    }
    for (; k < end; k += 8) {
        int r = end - k;
        __mmask8 m = (__mmask8)(r >= 8 ? 0xffu : (0xffu >> (8 - r)));
        __m256i idx = _mm256_maskz_loadu_epi32(m, ja + k);
        __m512d v = _mm512_maskz_loadu_pd(m, a + k);
        s0 = _mm512_fmadd_pd(v, _mm512_mask_i32gather_pd(_mm512_setzero_pd(), m, idx, x, 8), s0);
    }
    return _mm512_reduce_add_pd(_mm512_add_pd(s0, s1));
}

/* y[r] = (y[r] + A x) + q[r] (or its Euler step) over the listed rows only (the off-diagonal block's non-empty rows,
 * after the pattern loop has left their source to this pass).  Those rows are scattered over the
 * rank's range, so their ia, y and q are cache misses after the diagonal pass streamed the block:
 * they are prefetched ROWS_AHEAD rows ahead.  Timed alone after evicting the cache (2 ranks, 1e6)
 * the pass took 0.86 of its time without (8 and 32 rows: 0.89, 0.88); inside the whole product the
 * gain is under 1 %, within the noise of step_bound. */
void sph_matmult_rows_avx512(int64_t m, const int32_t *restrict rows, const int32_t *restrict ia,
                             const int32_t *restrict ja, const double *restrict a, const double *restrict x,
                             double *restrict y, sph_finish *fin)
{
    const double *q = fin ? fin->q : NULL, *u = fin ? fin->u : NULL;
    sph_acc acc = {0.0, 0.0, 0.0, 0};
    for (int64_t t = 0; t < m; t++) {
        int32_t r = rows[t];
        if (t + ROWS_AHEAD < m) {             /* the listed rows are scattered: their ia, y, q miss */
            int32_t f = rows[t + ROWS_AHEAD];
            _mm_prefetch((const char *)(ia + f), _MM_HINT_T0);
            _mm_prefetch((const char *)(y + f), _MM_HINT_T0);
            if (q)
                _mm_prefetch((const char *)(q + f), _MM_HINT_T0);
            if (u)
                _mm_prefetch((const char *)(u + f), _MM_HINT_T0);
        }
        store(y, r, y[r] + row_avx512(r, ia, ja, a, x), fin, &acc);
    }
    gathered(fin, &acc);
}

void sph_matmult_avx512(int64_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                        const double *restrict a, const double *restrict x, double *restrict y, int add,
                        sph_finish *fin)
{
    sph_acc acc = {0.0, 0.0, 0.0, 0};
    for (int64_t r = 0; r < n; r++) {
        double s = row_avx512(r, ia, ja, a, x);
        store(y, r, add ? y[r] + s : s, fin, &acc);
    }
    gathered(fin, &acc);
}
#endif

/* Row patterns (sphpetsc/row_patterns.py generates a loop for the most frequent ones).  A row's
 * pattern is its runs of consecutive columns, each cut at 8 entries: run j is (koff_j, len_j), the
 * row's entries koff_j .. koff_j + len_j - 1 have columns ja[koff_j] + 0 .. len_j - 1.  Two rows
 * with the same pattern have the same length and differ only in where their runs start, so one
 * straight-line loop (a masked vector load of x per run instead of a gather) serves both.
 *
 * pattern[i] = the pattern id of row i, ids in order of first appearance, at most cap of them (-1:
 * a row whose pattern did not fit the table, or longer than 65535 entries); start[p] .. start[p + 1]
 * are its runs in runs[], each koff | len << 16; count[p] the rows with it.  Returns the number of
 * patterns, or -1 when a work array cannot be allocated. */
static uint64_t pattern_hash(const uint32_t *r, int64_t m)
{
    uint64_t h = 1469598103934665603ull ^ (uint64_t)m;
    for (int64_t t = 0; t < m; t++)
        h = (h ^ r[t]) * 1099511628211ull;
    return h | 1u;                                       /* 0 marks an empty slot */
}

int64_t sph_row_patterns(int64_t n, const int32_t *restrict ia, const int32_t *restrict ja, int32_t *restrict pattern,
                         int32_t cap, int32_t *restrict start, uint32_t *restrict runs, int64_t cap_runs,
                         int64_t *restrict count)
{
    int64_t slots = 1;
    while (slots < 4 * (int64_t)cap)
        slots <<= 1;
    uint64_t *hkey = calloc((size_t)slots, sizeof *hkey);
    int32_t *hval = malloc((size_t)slots * sizeof *hval);
    uint32_t *row = malloc(65536 * sizeof *row);
    if (!hkey || !hval || !row) {
        free(hkey); free(hval); free(row);
        return -1;
    }
    int32_t np = 0;
    int64_t nr = 0;
    start[0] = 0;
    for (int64_t i = 0; i < n; i++) {
        int32_t k0 = ia[i], end = ia[i + 1];
        pattern[i] = -1;
        if (end - k0 > 65535)
            continue;
        int64_t m = 0;
        for (int32_t k = k0; k < end;) {
            int32_t len = 1;
            while (k + len < end && len < 8 && ja[k + len] == ja[k] + len)
                len++;
            row[m++] = (uint32_t)(k - k0) | ((uint32_t)len << 16);
            k += len;
        }
        uint64_t h = pattern_hash(row, m);
        int64_t slot = (int64_t)(h & (uint64_t)(slots - 1));
        int32_t found = -1;
        while (hkey[slot]) {
            if (hkey[slot] == h) {
                int32_t p = hval[slot];
                if (start[p + 1] - start[p] == m && !memcmp(runs + start[p], row, (size_t)m * sizeof *row)) {
                    found = p;
                    break;
                }
            }
            slot = (slot + 1) & (slots - 1);
        }
        if (found < 0) {
            if (np >= cap || nr + m > cap_runs)
                continue;
            found = np++;
            memcpy(runs + nr, row, (size_t)m * sizeof *row);
            nr += m;
            start[found + 1] = (int32_t)nr;
            count[found] = 0;
            hkey[slot] = h;
            hval[slot] = found;
        }
        pattern[i] = found;
        count[found]++;
    }
    free(hkey); free(hval); free(row);
    return np;
}
