/* Fixed-order arithmetic shared by the runtime's parts: the products of ihmpc_fmu.ihmpc.rowsum, bit for bit. */
#ifndef IHMPC_ARITH_H
#define IHMPC_ARITH_H

#define _POSIX_C_SOURCE 199309L
#include <time.h>

static inline double ihmpc_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* Python's max(lo, min(hi, v)) for finite values */
static inline double clamp(double v, double lo, double hi) {
    v = v < hi ? v : hi;
    return lo > v ? lo : v;
}

/* numpy's pairwise summation of n values (pairwise_sum in numpy/_core/src/umath/loops_utils.h.src) */
static inline double pairwise_sum(const double* a, int n) {
    if (n < 8) {
        double res = 0.;
        for (int i = 0; i < n; i++) res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8];
        int i;
        for (int j = 0; j < 8; j++) r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++) r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) res += a[i];
        return res;
    }
    int n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
}

/* y = M x (M rows x cols, row-major) as ihmpc_fmu.ihmpc.rowsum: (M * x).sum(axis=1), bit for bit */
static inline void rowsum(const double* M, const double* x, double* y, int rows, int cols) {
    double p[256];
    for (int i = 0; i < rows; i++) {
        for (int j = 0; j < cols; j++) p[j] = M[i * cols + j] * x[j];
        y[i] = pairwise_sum(p, cols);
    }
}

#endif
