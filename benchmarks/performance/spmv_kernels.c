/* Sparse products for the step-bound benchmark (benchmarks.performance.step_bound), compiled at
 * run time with the venv's mpicc -O3 -march=native like stream_kernels.c; never committed as a binary.
 *
 * The operator is A = M^-1 L (explicit form).  Two stored forms:
 *
 *   f64  CSR of A: double values, int32 column indices and row offsets (what PETSc's SeqAIJ
 *        stores: 12 bytes per stored entry);
 *   f32  the off-diagonal entries of L in single precision (float values, int32 columns: 8 bytes
 *        per entry), L's diagonal and M^-1 in double, accumulated in double:
 *            y_a = minv_a (d_a x_a + sum_b (double) l_ab x_b).
 *        d_a is built in double from the rounded off-diagonals (step_bound.F32Operator), so every
 *        row sum of the stored operator is the double one: a zero-row-sum (conservative) row stays
 *        exactly conservative, and a symmetric L stays exactly symmetric (the same double value
 *        rounds to the same float on both sides).
 *
 * Each form has a scalar loop and, when the compiler targets AVX-512 (__AVX512F__ and
 * __AVX512VL__ for the masked tails), a gather + FMA loop over 8 entries at a time like PETSc's
 * own AVX-512 AIJ kernel.  The scalar loops keep the sums in order (no -ffast-math), so the
 * compiler does not vectorise them. */

#include <stddef.h>
#include <stdint.h>

#if defined(__AVX512F__) && defined(__AVX512VL__)
#include <immintrin.h>
#define HAVE_AVX512 1
#else
#define HAVE_AVX512 0
#endif

int spmv_have_avx512(void) { return HAVE_AVX512; }

void spmv_f64_scalar(size_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                     const double *restrict a, const double *restrict x, double *restrict y)
{
    for (size_t i = 0; i < n; i++) {
        double s = 0.0;
        for (int32_t k = ia[i]; k < ia[i + 1]; k++)
            s += a[k] * x[ja[k]];
        y[i] = s;
    }
}

void spmv_f32_scalar(size_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                     const float *restrict l, const double *restrict d, const double *restrict minv,
                     const double *restrict x, double *restrict y)
{
    for (size_t i = 0; i < n; i++) {
        double s = d[i] * x[i];
        for (int32_t k = ia[i]; k < ia[i + 1]; k++)
            s += (double)l[k] * x[ja[k]];
        y[i] = minv[i] * s;
    }
}

#if HAVE_AVX512
void spmv_f64_avx512(size_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                     const double *restrict a, const double *restrict x, double *restrict y)
{
    for (size_t i = 0; i < n; i++) {
        int32_t k = ia[i], end = ia[i + 1];
        __m512d s = _mm512_setzero_pd();
        for (; k + 8 <= end; k += 8) {
            __m256i idx = _mm256_loadu_si256((const __m256i *)(ja + k));
            s = _mm512_fmadd_pd(_mm512_loadu_pd(a + k), _mm512_i32gather_pd(idx, x, 8), s);
        }
        if (k < end) {
            __mmask8 m = (__mmask8)(0xffu >> (8 - (end - k)));
            __m256i idx = _mm256_maskz_loadu_epi32(m, ja + k);
            __m512d v = _mm512_maskz_loadu_pd(m, a + k);
            s = _mm512_fmadd_pd(v, _mm512_mask_i32gather_pd(_mm512_setzero_pd(), m, idx, x, 8), s);
        }
        y[i] = _mm512_reduce_add_pd(s);
    }
}

void spmv_f32_avx512(size_t n, const int32_t *restrict ia, const int32_t *restrict ja,
                     const float *restrict l, const double *restrict d, const double *restrict minv,
                     const double *restrict x, double *restrict y)
{
    for (size_t i = 0; i < n; i++) {
        int32_t k = ia[i], end = ia[i + 1];
        __m512d s = _mm512_setzero_pd();
        for (; k + 8 <= end; k += 8) {
            __m256i idx = _mm256_loadu_si256((const __m256i *)(ja + k));
            __m512d v = _mm512_cvtps_pd(_mm256_loadu_ps(l + k));
            s = _mm512_fmadd_pd(v, _mm512_i32gather_pd(idx, x, 8), s);
        }
        if (k < end) {
            __mmask8 m = (__mmask8)(0xffu >> (8 - (end - k)));
            __m256i idx = _mm256_maskz_loadu_epi32(m, ja + k);
            __m512d v = _mm512_cvtps_pd(_mm256_maskz_loadu_ps(m, l + k));
            s = _mm512_fmadd_pd(v, _mm512_mask_i32gather_pd(_mm512_setzero_pd(), m, idx, x, 8), s);
        }
        y[i] = minv[i] * (d[i] * x[i] + _mm512_reduce_add_pd(s));
    }
}
#endif
