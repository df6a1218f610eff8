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

/* rowsum_t for 1 to 15 columns, in pairwise_sum's order: under 8, ((0 + p0) + p1) + ...; else the 8
 * accumulators are the first 8 products, then the rest added in order.  Called with a constant `cols`, so
 * that the compiler unrolls the loop over columns and vectorizes the one over rows. */
static inline void rowsum_t15(const double* restrict Mt, int ld, const double* restrict x, double* restrict y,
                              int rows, const int cols) {
    for (int i = 0; i < rows; i++) {
        const double* m = Mt + i;
        double s = 0.0;
        int j = 0;
        if (cols >= 8) {
            s = ((m[0] * x[0] + m[ld] * x[1]) + (m[2 * ld] * x[2] + m[3 * ld] * x[3])) +
                ((m[4 * ld] * x[4] + m[5 * ld] * x[5]) + (m[6 * ld] * x[6] + m[7 * ld] * x[7]));
            j = 8;
        }
        for (; j < cols; j++) s += m[j * ld] * x[j];
        y[i] = s;
    }
}

#define IHMPC_ROWSUM_CASE(n) \
    case n: rowsum_t15(Mt, ld, x, y, rows, n); return;

/* rowsum from the transpose: Mt[j * ld + i] = M[i][j] (cols <= 128, ld >= rows), the same sums in the same
 * order, evaluated for many rows at once (the loops over rows vectorize; no sum is reordered) */
static inline void rowsum_t(const double* restrict Mt, int ld, const double* restrict x, double* restrict y,
                            int rows, int cols) {
    switch (cols) {
        IHMPC_ROWSUM_CASE(1) IHMPC_ROWSUM_CASE(2) IHMPC_ROWSUM_CASE(3) IHMPC_ROWSUM_CASE(4) IHMPC_ROWSUM_CASE(5)
        IHMPC_ROWSUM_CASE(6) IHMPC_ROWSUM_CASE(7) IHMPC_ROWSUM_CASE(8) IHMPC_ROWSUM_CASE(9) IHMPC_ROWSUM_CASE(10)
        IHMPC_ROWSUM_CASE(11) IHMPC_ROWSUM_CASE(12) IHMPC_ROWSUM_CASE(13) IHMPC_ROWSUM_CASE(14)
        IHMPC_ROWSUM_CASE(15)
        default: break;
    }
    const int blocks = cols - cols % 8;
    enum { CHUNK = 16 };
    for (int i0 = 0; i0 < rows; i0 += CHUNK) {
        const int n = rows - i0 < CHUNK ? rows - i0 : CHUNK;
        const double* restrict m = Mt + i0;
        double r[8][CHUNK];
        for (int j = 0; j < 8; j++)
            for (int i = 0; i < n; i++) r[j][i] = m[j * ld + i] * x[j];
        for (int b = 8; b < blocks; b += 8)
            for (int j = 0; j < 8; j++)
                for (int i = 0; i < n; i++) r[j][i] += m[(b + j) * ld + i] * x[b + j];
        double* restrict out = y + i0;
        for (int i = 0; i < n; i++)
            out[i] = ((r[0][i] + r[1][i]) + (r[2][i] + r[3][i])) + ((r[4][i] + r[5][i]) + (r[6][i] + r[7][i]));
        for (int j = blocks; j < cols; j++)
            for (int i = 0; i < n; i++) out[i] += m[j * ld + i] * x[j];
    }
}

/* Mt (cols x rows, leading dimension ld) = the transpose of M (rows x cols, row-major) */
static inline void transpose(const double* M, int rows, int cols, double* Mt, int ld) {
    for (int i = 0; i < rows; i++)
        for (int j = 0; j < cols; j++) Mt[j * ld + i] = M[i * cols + j];
}

#endif
