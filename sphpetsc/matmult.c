/* The explicit step's sparse product over PETSc's own AIJ arrays (sphpetsc/matmult.py builds and
 * loads this file at run time; never committed as a binary).
 *
 *     y  = A x     (add == 0: the diagonal block, the rows' own columns)
 *     y += A x     (add == 1: the off-diagonal block, over the ghost values)
 *
 * and, when q is not NULL, then y += q (the explicit step's source, added in the last pass so that
 * y = (A x) + q rounds as the product followed by PETSc's VecAXPY does, one pass over y fewer).
 *
 * for a CSR block with int32 row offsets ia, column indices ja and double values a.  Each row's sum
 * is accumulated in double, in the order of its stored entries.
 *
 * Why not PETSc's MatMult_SeqAIJ: PETSc's AVX-512 kernel gathers x eight entries at a time, like the
 * loop below, but it leaves the value and index streams to the hardware prefetcher; the gathers keep
 * that prefetcher from running far enough ahead, and the product reads its 12 bytes per entry at
 * about two thirds of the rate a plain read reaches.  Prefetching the values and indices PREFETCH
 * entries ahead in software (256, 512 and 1024 entries ahead measured the same): the 1e6 product at
 * 1.28 times its read bound against PETSc's 1.44 in session 7's rounds.  (Reading the rows as two
 * interleaved halves, two streams in flight, gave 1.27 against 1.50 in benchmarks/results/step_bound.md,
 * but in cache it read faster than every reader of the bound, intermittently: reverted until the bound
 * has a reader that fast.)
 *
 * Two loops: AVX-512 gathers (__AVX512F__ and __AVX512VL__, for the masked tail) with two
 * accumulators, and a portable scalar loop (prefetching too), for a compiler or CPU without them. */

#include <stddef.h>
#include <stdint.h>

#define PREFETCH 256

#if defined(__AVX512F__) && defined(__AVX512VL__)
#include <immintrin.h>
#define HAVE_AVX512 1
#else
#define HAVE_AVX512 0
#endif

int sph_matmult_have_avx512(void) { return HAVE_AVX512; }

void sph_matmult_scalar(int64_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                        const double *restrict a, const double *restrict x, double *restrict y, int add,
                        const double *restrict q)
{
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
        s = add ? y[i] + s : s;
        y[i] = q ? s + q[i] : s;
    }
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

void sph_matmult_avx512(int64_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                        const double *restrict a, const double *restrict x, double *restrict y, int add,
                        const double *restrict q)
{
    for (int64_t r = 0; r < n; r++) {
        double s = row_avx512(r, ia, ja, a, x);
        s = add ? y[r] + s : s;
        y[r] = q ? s + q[r] : s;
    }
}
#endif
