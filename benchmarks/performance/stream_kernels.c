/* Read-dominated bandwidth kernels for the performance suite's bound (benchmarks.performance.bandwidth).
 *
 * Compiled at run time with the venv's mpicc (-O3 -march=native); never committed as a binary.
 * Each kernel makes one pass over its arrays.  Bytes moved per element (counted by the caller):
 *   sum    read a                                   8
 *   dot    read a, b                                16
 *   sum4   read a, b, c, d (four streams at once)   32
 *   sum2pf read a, b, prefetched 256 ahead          16
 *   sum4pf read a, b, c, d, prefetched 256 ahead    32
 *   copy   read b, write a (+ its write-allocate)   24
 *   triad  read b, c, write a (+ write-allocate)    32
 * The write-allocate read is counted because these loops use ordinary stores: the build step
 * scans the compiler's assembly for non-temporal (streaming) stores and, if it finds any, counts
 * no write-allocate.  The reductions keep 32 independent partial sums (4 AVX-512 or 8 AVX2
 * registers), so that the add latency, not memory, cannot be what limits them in cache. */

#include <stddef.h>

#define LANES 32

double bench_sum(const double *restrict a, size_t n)
{
    double s[LANES] = {0};
    size_t i = 0;
    for (; i + LANES <= n; i += LANES)
        for (int j = 0; j < LANES; j++)
            s[j] += a[i + j];
    double t = 0.0;
    for (; i < n; i++)
        t += a[i];
    for (int j = 0; j < LANES; j++)
        t += s[j];
    return t;
}

double bench_dot(const double *restrict a, const double *restrict b, size_t n)
{
    double s[LANES] = {0};
    size_t i = 0;
    for (; i + LANES <= n; i += LANES)
        for (int j = 0; j < LANES; j++)
            s[j] += a[i + j] * b[i + j];
    double t = 0.0;
    for (; i < n; i++)
        t += a[i] * b[i];
    for (int j = 0; j < LANES; j++)
        t += s[j];
    return t;
}

void bench_copy(double *restrict a, const double *restrict b, size_t n)
{
    for (size_t i = 0; i < n; i++)
        a[i] = b[i];
}

void bench_triad(double *restrict a, const double *restrict b, const double *restrict c, double s,
                 size_t n)
{
    for (size_t i = 0; i < n; i++)
        a[i] = b[i] + s * c[i];
}

/* Streams prefetched in software PF elements ahead, as sphpetsc/matmult.c reads the operator: in the
 * last-level cache a core reads faster so (the solver's two-stream product read its bytes faster
 * than sum, dot and sum4 at a working set that fits the cache: a bound below the product, so wrong). */
#define PF 256

double bench_sum2pf(const double *restrict a, const double *restrict b, size_t n)
{
    double s[LANES] = {0};
    size_t i = 0;
    for (; i + LANES / 2 <= n; i += LANES / 2) {
        __builtin_prefetch(a + i + PF, 0, 3);
        __builtin_prefetch(a + i + PF + 8, 0, 3);
        __builtin_prefetch(b + i + PF, 0, 3);
        __builtin_prefetch(b + i + PF + 8, 0, 3);
        for (int j = 0; j < LANES / 2; j++) {
            s[j] += a[i + j];
            s[j + 16] += b[i + j];
        }
    }
    double t = 0.0;
    for (; i < n; i++)
        t += a[i] + b[i];
    for (int j = 0; j < LANES; j++)
        t += s[j];
    return t;
}

/* Four read streams at once: one core's read rate grows with the streams in flight (a dot
 * reads faster than a sum), and a MatMult reads three (values, column indices, x).  ``prefetch`` is a
 * constant at each call, so each kernel compiles without the other's branch. */
static inline double sum4(const double *restrict a, const double *restrict b, const double *restrict c,
                          const double *restrict d, size_t n, const int prefetch)
{
    double s[LANES] = {0};
    size_t i = 0;
    for (; i + LANES / 4 <= n; i += LANES / 4) {
        if (prefetch) {
            __builtin_prefetch(a + i + PF, 0, 3);
            __builtin_prefetch(b + i + PF, 0, 3);
            __builtin_prefetch(c + i + PF, 0, 3);
            __builtin_prefetch(d + i + PF, 0, 3);
        }
        for (int j = 0; j < LANES / 4; j++) {
            s[j] += a[i + j];
            s[j + 8] += b[i + j];
            s[j + 16] += c[i + j];
            s[j + 24] += d[i + j];
        }
    }
    double t = 0.0;
    for (; i < n; i++)
        t += a[i] + b[i] + c[i] + d[i];
    for (int j = 0; j < LANES; j++)
        t += s[j];
    return t;
}

double bench_sum4(const double *restrict a, const double *restrict b, const double *restrict c,
                  const double *restrict d, size_t n)
{
    return sum4(a, b, c, d, n, 0);
}

double bench_sum4pf(const double *restrict a, const double *restrict b, const double *restrict c,
                    const double *restrict d, size_t n)
{
    return sum4(a, b, c, d, n, 1);
}
