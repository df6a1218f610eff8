/* The LQ-MPC + steady-state Kalman filter balance law, ihmpc_fmu.lqmpc.LQMPCBalance, bit for bit: the
 * filter (correct, predict), the condensed QP in fixed-order arithmetic (the unconstrained optimum when it
 * meets every row, else DAQP for the active set and the optimum on it, one refinement step; the fallback
 * move when DAQP fails) and the cost as a sum of squares.  ihmpc_state.law_z = z(k+1|k), the filter's
 * prediction [theta, alpha, theta_dot, alpha_dot]. */
#include "ihmpc_arith.h" /* first: it defines _POSIX_C_SOURCE */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "api.h"
#include "balance_laws.h"
#include "utils.h"

#define LAM_ZERO 1e-12 /* ihmpc_fmu.ihmpc.LAM_ZERO */
#define PI 3.141592653589793

typedef struct {
    ihmpc_law base;
    int N;
    double du_max, u_max;
    /* design data (copied): model, filter gain, [f; d0; G d0] = Mz xi0, P^-1 G', G P^-1 G', rows G, DAQP's
     * Hessian 2 H and general rows, the cost's factor [Lr Kr] */
    double *Ad, *Bd, *C, *L, *Mz, *PG, *GPG, *G, *H2, *sums, *cost;
    /* work */
    double *cz, *f2, *lo, *hi, *xsol, *lam, *dv, *xv, *r, *bA, *corr, *S, *Lc, *Sinv, *W, *y, *GA, *scratch;
    int *idx, *qsense;
    double* block;
    DAQPProblem qp;
    DAQPWorkspace work;
} lqmpc_law;

/* the same as ihmpc_runtime.c's: Python's (angle + pi) % (2 pi) - pi */
static double wrap_angle(double angle) {
    const double w = 2.0 * PI;
    double r = fmod(angle + PI, w);
    if (r != 0.0) {
        if (r < 0.0) r += w;
    } else {
        r = 0.0;
    }
    return r - PI;
}

/* ihmpc_fmu.fixed_order.rowsum for any number of columns (scratch holds them) */
static void mv(const double* M, const double* x, double* y, int rows, int cols, double* scratch) {
    for (int i = 0; i < rows; i++) {
        for (int j = 0; j < cols; j++) scratch[j] = M[(size_t)i * cols + j] * x[j];
        y[i] = pairwise_sum(scratch, cols);
    }
}

/* ihmpc_fmu.fixed_order.active_set_gain: W (N x k) = P^-1 G_A' (G_A P^-1 G_A')^-1; -1 when the rows are dependent */
static int active_set_gain(lqmpc_law* q, int k) {
    const int nc = 2 * q->N;
    double *S = q->S, *L = q->Lc, *Sinv = q->Sinv, *y = q->y;
    const int* idx = q->idx;
    for (int i = 0; i < k; i++)
        for (int j = 0; j < k; j++) {
            S[i * k + j] = q->GPG[idx[i] * nc + idx[j]];
            L[i * k + j] = 0.0;
            Sinv[i * k + j] = 0.0;
        }
    for (int j = 0; j < k; j++) {
        double d = S[j * k + j];
        for (int p = 0; p < j; p++) d -= L[j * k + p] * L[j * k + p];
        if (!(d > 1e-12 * S[j * k + j])) return -1;
        L[j * k + j] = sqrt(d);
        for (int i = j + 1; i < k; i++) {
            double v = S[i * k + j];
            for (int p = 0; p < j; p++) v -= L[i * k + p] * L[j * k + p];
            L[i * k + j] = v / L[j * k + j];
        }
    }
    for (int c = 0; c < k; c++) {
        for (int i = 0; i < k; i++) {
            double v = i == c ? 1.0 : 0.0;
            for (int p = 0; p < i; p++) v -= L[i * k + p] * y[p];
            y[i] = v / L[i * k + i];
        }
        for (int i = k - 1; i >= 0; i--) {
            double v = y[i];
            for (int p = i + 1; p < k; p++) v -= L[p * k + i] * Sinv[p * k + c];
            Sinv[i * k + c] = v / L[i * k + i];
        }
    }
    for (int r = 0; r < q->N; r++)
        for (int c = 0; c < k; c++) {
            double acc = 0.0;
            for (int p = 0; p < k; p++) acc += q->PG[r * nc + idx[p]] * Sinv[p * k + c];
            q->W[r * k + c] = acc;
        }
    return 0;
}

/* LQMPCBalance._on_active_set: the moves on DAQP's active set from d0 (DAQP's own if the rows are dependent) */
static void on_active_set(lqmpc_law* q, const double* d0) {
    const int N = q->N, nc = 2 * N;
    int k = 0;
    for (int i = 0; i < nc; i++)
        if (q->lam[i] > LAM_ZERO || q->lam[i] < -LAM_ZERO) q->idx[k++] = i;
    memcpy(q->dv, d0, (size_t)N * sizeof(double));
    if (k > 0) {
        if (active_set_gain(q, k) < 0) {
            memcpy(q->dv, q->xsol, (size_t)N * sizeof(double));
        } else {
            for (int p = 0; p < k; p++) {
                memcpy(q->GA + (size_t)p * N, q->G + (size_t)q->idx[p] * N, (size_t)N * sizeof(double));
                q->bA[p] = q->lam[q->idx[p]] > 0 ? q->hi[q->idx[p]] : q->lo[q->idx[p]];
            }
            for (int pass = 0; pass < 2; pass++) {
                mv(q->GA, q->dv, q->r, k, N, q->scratch);
                for (int p = 0; p < k; p++) q->r[p] = q->bA[p] - q->r[p];
                mv(q->W, q->r, q->corr, N, k, q->scratch);
                for (int i = 0; i < N; i++) q->dv[i] = q->dv[i] + q->corr[i]; /* dv = d0 at pass 0 */
            }
        }
    }
    for (int i = 0; i < N; i++) q->dv[i] = clamp(q->dv[i], q->lo[i], q->hi[i]);
}

static int daqp_status(int flag) {
    if (flag == DAQP_EXIT_INFEASIBLE) return IHMPC_QP_INFEASIBLE;
    if (flag == DAQP_EXIT_ITERLIMIT) return IHMPC_QP_MAX_ITER;
    return IHMPC_QP_NUMERICS;
}

/* LQMPCBalance.moves at the extended state xi0 (5): q->dv, the cost, status and iterations into out */
static void moves(lqmpc_law* q, const double xi0[5], ihmpc_output* out) {
    const int N = q->N, nc = 2 * N;
    const double u_prev = xi0[4];
    mv(q->Mz, xi0, q->cz, 4 * N, 5, q->scratch);
    const double *f = q->cz, *d0 = q->cz + N, *g0 = q->cz + 2 * N;
    const double lo_u = -q->u_max - u_prev, hi_u = q->u_max - u_prev;
    const double lo_box = py_max(-q->du_max, lo_u), hi_box = py_min(q->du_max, hi_u);
    int feasible = 1;
    for (int i = 0; i < nc; i++) {
        q->lo[i] = i < N ? lo_box : lo_u;
        q->hi[i] = i < N ? hi_box : hi_u;
        feasible = feasible && g0[i] >= q->lo[i] && g0[i] <= q->hi[i];
    }
    out->qp_status = IHMPC_QP_SOLVED;
    out->qp_iterations = 0;
    if (feasible) {
        memcpy(q->dv, d0, (size_t)N * sizeof(double));
    } else {
        for (int i = 0; i < N; i++) q->f2[i] = 2.0 * f[i];
        memset(q->qsense, 0, (size_t)nc * sizeof(int)); /* a cold start, every solve */
        int flag = daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d | DAQP_UPDATE_sense, &q->work, &q->qp);
        int solved = 0;
        if (flag >= 0) {
            DAQPResult res;
            memset(&res, 0, sizeof res);
            res.x = q->xsol;
            res.lam = q->lam;
            daqp_solve(&res, &q->work);
            flag = res.exitflag;
            out->qp_iterations = res.iter;
            int finite = 1;
            for (int i = 0; i < N; i++) finite = finite && isfinite(q->xsol[i]);
            solved = (flag == DAQP_EXIT_OPTIMAL || flag == DAQP_EXIT_OPTIMAL_INEXACT) && finite;
        }
        if (solved) {
            on_active_set(q, d0);
        } else { /* hold the input, or walk back into |u| <= u_max within du_max */
            memset(q->dv, 0, (size_t)N * sizeof(double));
            double target = py_min(q->u_max, py_max(-q->u_max, u_prev));
            q->dv[0] = py_min(q->du_max, py_max(-q->du_max, target - u_prev));
            out->qp_status = (flag >= 0 ? IHMPC_QP_NUMERICS : daqp_status(flag)) | IHMPC_QP_FALLBACK;
        }
    }
    memcpy(q->xv, q->dv, (size_t)N * sizeof(double)); /* J = |[Lr Kr] [dv; xi0]|^2 */
    memcpy(q->xv + N, xi0, 5 * sizeof(double));
    const int nr = 3 * N + 3;
    mv(q->cost, q->xv, q->r, nr, N + 5, q->scratch);
    for (int i = 0; i < nr; i++) q->r[i] = q->r[i] * q->r[i];
    out->cost = pairwise_sum(q->r, nr);
}

/* z <- Ad z + Bd u */
static void predict(const lqmpc_law* q, const double* z, double u, double* out) {
    double t[4];
    rowsum(q->Ad, z, t, 4, 4);
    for (int i = 0; i < 4; i++) out[i] = t[i] + q->Bd[i] * u;
}

static void lq_hand_over(ihmpc_law* law, ihmpc_state* st, const double z[4]) {
    (void)law;
    memcpy(st->law_z, z, 4 * sizeof(double));
}

static void lq_coast(ihmpc_law* law, ihmpc_state* st) {
    if (st->started_balance) predict((const lqmpc_law*)law, st->law_z, st->u, st->law_z); /* z None before */
}

static void lq_step(ihmpc_law* law, ihmpc_state* st, double theta, double alpha, double theta_ref, int elapsed,
                    ihmpc_output* out) {
    (void)elapsed;
    lqmpc_law* q = (lqmpc_law*)law;
    double y[2] = {theta, wrap_angle(alpha)}, cz[2], e[2], corr[4], z[4];
    rowsum(q->C, st->law_z, cz, 2, 4);
    e[0] = y[0] - cz[0], e[1] = y[1] - cz[1];
    rowsum(q->L, e, corr, 4, 2);
    for (int i = 0; i < 4; i++) z[i] = st->law_z[i] + corr[i];
    double xi0[5] = {z[0] - theta_ref, z[1] - 0.0, z[2] - 0.0, z[3] - 0.0, st->u};
    moves(q, xi0, out);
    st->u += q->dv[0];
    predict(q, z, st->u, st->law_z);
}

static void lq_free(ihmpc_law* law) {
    lqmpc_law* q = (lqmpc_law*)law;
    if (!q) return;
    free_daqp_workspace(&q->work);
    free_daqp_ldp(&q->work);
    free(q->idx);
    free(q->qsense);
    free(q->block);
    free(q);
}

ihmpc_law* lqmpc_law_create(const ihmpc_data* d, double du_max, double u_max, char* err, size_t errlen) {
    int r = 0, c = 0;
    const double* dims = ihmpc_data_get(d, "lq_dims", &r, &c);
    if (!dims || r != 1 || c != 1 || !(dims[0] >= 1 && dims[0] <= LQMPC_MAX_N && dims[0] == (int)dims[0])) {
        snprintf(err, errlen, "design entry 'lq_dims' must be the LQ-MPC's horizon N, a whole number in 1..%d",
                 LQMPC_MAX_N);
        return NULL;
    }
    const int N = (int)dims[0], nc = 2 * N;
    const double* dq = ihmpc_data_get(d, "daqp", &r, &c);
    if (!dq || r != 1 || c != 2) {
        snprintf(err, errlen, "design data has no entry 'daqp' (1x2: primal_tol, iter_limit)");
        return NULL;
    }
    struct { const char* name; int rows, cols; } want[] = {
        {"lq_Ad", 4, 4}, {"lq_Bd", 4, 1}, {"lq_C", 2, 4}, {"lq_L", 4, 2}, {"lq_Mz", 4 * N, 5}, {"lq_PG", N, nc},
        {"lq_GPG", nc, nc}, {"lq_G", nc, N}, {"lq_H2", N, N}, {"lq_sums", N, N}, {"lq_cost", 3 * N + 3, N + 5}};
    enum { N_WANT = sizeof want / sizeof want[0] };
    const double* src[N_WANT];
    size_t total = 0;
    for (int k = 0; k < N_WANT; k++) {
        src[k] = ihmpc_data_get(d, want[k].name, &r, &c);
        if (!src[k] || r != want[k].rows || c != want[k].cols) {
            snprintf(err, errlen, "design entry '%s' of the LQ-MPC is %s, expected %dx%d", want[k].name,
                     src[k] ? "of another shape" : "missing", want[k].rows, want[k].cols);
            return NULL;
        }
        total += (size_t)r * c;
    }
    /* work: cz f2 lo hi xsol lam dv xv r bA corr S Lc Sinv W y GA scratch */
    const size_t n = (size_t)N, nr = 3 * n + 3, kmax = nc, ncol = n + 5, big = nr > ncol ? nr : ncol;
    const size_t len[] = {4 * n, n, kmax, kmax, n, kmax, n, ncol, nr > kmax ? nr : kmax, kmax, n, kmax * kmax,
                          kmax * kmax, kmax * kmax, n * kmax, kmax, kmax * n, big + kmax};
    size_t work = 0;
    for (size_t k = 0; k < sizeof len / sizeof len[0]; k++) work += len[k];
    lqmpc_law* q = calloc(1, sizeof *q);
    if (!q || !(q->block = malloc((total + work) * sizeof(double))) || !(q->idx = calloc(nc, sizeof(int))) ||
        !(q->qsense = calloc(nc, sizeof(int)))) {
        if (q) free(q->block), free(q->idx);
        free(q);
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    double* p = q->block;
    double** dst[N_WANT] = {&q->Ad, &q->Bd, &q->C, &q->L, &q->Mz, &q->PG, &q->GPG, &q->G, &q->H2, &q->sums, &q->cost};
    for (int k = 0; k < N_WANT; k++) {
        size_t count = (size_t)want[k].rows * want[k].cols;
        memcpy(p, src[k], count * sizeof(double));
        *dst[k] = p;
        p += count;
    }
    double** arr[] = {&q->cz, &q->f2, &q->lo, &q->hi, &q->xsol, &q->lam, &q->dv, &q->xv, &q->r, &q->bA, &q->corr,
                      &q->S, &q->Lc, &q->Sinv, &q->W, &q->y, &q->GA, &q->scratch};
    for (size_t k = 0; k < sizeof arr / sizeof arr[0]; k++) {
        *arr[k] = p;
        p += len[k];
    }
    q->N = N, q->du_max = du_max, q->u_max = u_max;
    /* DAQP set up once as LQMPCBalance does: Hessian 2 H, the move box then the sums, a cold start */
    for (int i = 0; i < nc; i++) {
        q->hi[i] = i < N ? du_max : 1e30;
        q->lo[i] = i < N ? -du_max : -1e30;
    }
    memset(q->f2, 0, (size_t)N * sizeof(double));
    q->qp.n = N;
    q->qp.m = nc;
    q->qp.ms = N;
    q->qp.H = q->H2;
    q->qp.f = q->f2;
    q->qp.A = q->sums;
    q->qp.bupper = q->hi;
    q->qp.blower = q->lo;
    q->qp.sense = q->qsense;
    q->qp.break_points = NULL;
    q->qp.nh = 0;
    q->qp.problem_type = 0;
    allocate_daqp_settings(&q->work);
    q->work.settings->primal_tol = dq[0]; /* ihmpc_fmu.ihmpc.DAQP_SETTINGS, as the IHMPC's */
    q->work.settings->iter_limit = (int)dq[1];
    c_float setup_time = 0;
    if (setup_daqp_main(&q->qp, &q->work, &setup_time, 0) < 0) {
        snprintf(err, errlen, "DAQP refused the LQ-MPC's QP: lq_H2 is not positive definite");
        free(q->idx), free(q->qsense), free(q->block), free(q); /* as the IHMPC's: DAQP's own left to it */
        return NULL;
    }
    q->base.hand_over = lq_hand_over;
    q->base.coast = lq_coast;
    q->base.step = lq_step;
    q->base.free = lq_free;
    return &q->base;
}
