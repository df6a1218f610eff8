#include "ihmpc_arith.h" /* first: it defines _POSIX_C_SOURCE */
#include "ihmpc_qp.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "utils.h"

#define INF_BOUND 1e30 /* DAQP_INF */
#define LAM_ZERO 1e-12 /* |lambda| above which a row counts as active (DAQP's daqp_dual_init_active) */

/* IHMPC.fallback: hold u, or walk back into [u_min, u_max] within the rate limit */
static void fallback(const ihmpc_qp* q, double u, double* dv) {
    for (int j = 0; j < q->nm; j++) { /* nu = 1: one move per sample of the horizon */
        double target = clamp(u, q->u_min, q->u_max);
        dv[j] = clamp(target - u, -q->du_max, q->du_max);
        u = u + dv[j];
    }
    for (int j = q->nm; j < q->nv; j++) dv[j] = 0.0; /* the travel slack */
}

/* ihmpc_fmu.ihmpc.active_set_gain: W = P^-1 G_A' (G_A P^-1 G_A')^-1 (nv x k) in the same scalar order;
 * -1 when the rows are dependent */
static int active_set_gain(ihmpc_qp* q, const int* idx, int k, double* W) {
    double *S = q->S, *L = q->L, *Sinv = q->Sinv, y[256];
    for (int i = 0; i < k; i++)
        for (int j = 0; j < k; j++) {
            S[i * k + j] = q->GPG[idx[i] * q->nc + idx[j]];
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
    for (int c = 0; c < k; c++) { /* column c of S^-1: L y = e_c, L' x = y */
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
    for (int r = 0; r < q->nv; r++)
        for (int c = 0; c < k; c++) {
            double acc = 0.0;
            for (int p = 0; p < k; p++) acc += q->PG[r * q->nc + idx[p]] * Sinv[p * k + c];
            W[r * k + c] = acc;
        }
    return 0;
}

static uint64_t mix(uint64_t h) { /* splitmix64's finalizer */
    h = (h ^ (h >> 30)) * 0xbf58476d1ce4e5b9u;
    h = (h ^ (h >> 27)) * 0x94d049bb133111ebu;
    return h ^ (h >> 31);
}

/* the cached gain of the active rows idx (k of them, bits `mask`), computed on the first sample with them */
static const ihmpc_gain* gain_of(ihmpc_qp* q, const int* idx, int k, const uint64_t mask[IHMPC_MASK_WORDS]) {
    const int nv = q->nv;
    uint64_t h = 0;
    for (int w = 0; w < IHMPC_MASK_WORDS; w++) h = mix(h ^ mask[w]);
    ihmpc_gain* g = &q->gains[h % IHMPC_GAIN_SLOTS];
    if (g->k == k && memcmp(g->mask, mask, sizeof g->mask) == 0) return g;
    g->k = k;
    memcpy(g->mask, mask, sizeof g->mask);
    g->dependent = k > nv || active_set_gain(q, idx, k, q->W) < 0;
    if (g->dependent) return g;
    transpose(q->W, nv, k, g->Wt, nv);
    for (int p = 0; p < k; p++)
        for (int j = 0; j < nv; j++) g->GAt[j * k + p] = q->G[idx[p] * nv + j];
    return g;
}

/* the optimum on the active set from the unconstrained optimum q->dv, one refinement step (IHMPC._solve_daqp) */
static void active_set_moves(ihmpc_qp* q, const int* sense) {
    const int nv = q->nv;
    int idx[IHMPC_MAX_NC], k = 0;
    uint64_t mask[IHMPC_MASK_WORDS] = {0};
    for (int i = 0; i < q->nc; i++)
        if (sense[i]) {
            idx[k++] = i;
            mask[i >> 6] |= (uint64_t)1 << (i & 63);
        }
    if (k == 0) return;
    const ihmpc_gain* g = gain_of(q, idx, k, mask);
    if (g->dependent) {
        memcpy(q->dv, q->xsol, (size_t)nv * sizeof(double)); /* dependent rows: DAQP's own answer */
        return;
    }
    double bA[IHMPC_MAX_NC], r[IHMPC_MAX_NC], corr[IHMPC_MAX_NC];
    for (int p = 0; p < k; p++) bA[p] = sense[idx[p]] == 1 ? q->hi[idx[p]] : q->lo[idx[p]];
    for (int pass = 0; pass < 2; pass++) {
        rowsum_t(g->GAt, k, q->dv, r, k, nv);
        for (int p = 0; p < k; p++) r[p] = bA[p] - r[p];
        rowsum_t(g->Wt, nv, r, corr, nv, k);
        for (int i = 0; i < nv; i++) q->dv[i] = q->dv[i] + corr[i];
    }
}

static int daqp_status(int flag) {
    if (flag == DAQP_EXIT_INFEASIBLE) return IHMPC_QP_INFEASIBLE;
    if (flag == DAQP_EXIT_ITERLIMIT) return IHMPC_QP_MAX_ITER;
    return IHMPC_QP_NUMERICS;
}

/* slacks (Eqs. 8-10) = SD du + SZ z and cost J = |Lw du + KZ z|^2 at the moves q->dv, as IHMPC.solve */
static void slacks_and_cost(ihmpc_qp* q, const double* cz, ihmpc_output* out) {
    const int nv = q->nv;
    double sr[IHMPC_MAX_SR]; /* [SD du; Lw du] */
    const double *sz = cz + nv, *kz = cz + nv + q->ns;
    rowsum_t(q->Mdut, q->ns + q->nr, q->dv, sr, q->ns + q->nr, nv);
    double sl[5];
    for (int i = 0; i < 5; i++) sl[i] = sr[i] + sz[i];
    out->delta_y[0] = sl[0];
    out->delta_y[1] = sl[1];
    out->delta_un[0] = sl[2];
    out->delta_un[1] = sl[3];
    out->delta_i[0] = sl[4];
    double rr[IHMPC_MAX_SR];
    for (int i = 0; i < q->nr; i++) {
        double r = sr[q->ns + i] + kz[i];
        rr[i] = r * r;
    }
    double cost = pairwise_sum(rr, q->nr);
    out->cost = cost;
}

/* IHMPC.solve at the estimate x, input u, set point (theta_ref, 0): moves in q->dv, warm start `sense` updated */
void ihmpc_qp_solve(ihmpc_qp* q, const double* x, double u, double theta_ref, int* sense, ihmpc_output* out) {
    const int nv = q->nv, nc = q->nc, nz = q->nz;
    double* z = q->z;
    memcpy(z, x, (size_t)q->nx * sizeof(double));
    z[q->nx] = theta_ref;
    z[q->nx + 1] = 0.0;
    const int nmz = nv + q->ns + q->nr + nv + nc + q->nt; /* rows of Mz: [c; slacks; residual; d0; G d0; travel] */
    double cz[IHMPC_MAX_MZ];
    rowsum_t(q->Mzt + nv, nmz, z, cz + nv, nmz - nv, nz); /* c only when DAQP runs */
    /* rows (14): the moves' box, u(k) folded into the box of du(k), then u(k+j) - u_prev */
    double du_max = q->du_max, lo_u = q->umin_qp - u, hi_u = q->umax_qp - u;
    const int nm = q->nm, nt = q->nt, a = nc - 2 * nt; /* a: the first travel row */
    for (int i = 0; i < nm; i++) {
        q->lo[i] = -du_max;
        q->hi[i] = du_max;
    }
    for (int i = nm; i < nv; i++) { /* the travel slack, >= 0 */
        q->lo[i] = 0.0;
        q->hi[i] = INF_BOUND;
    }
    q->lo[0] = q->lo[0] >= lo_u ? q->lo[0] : lo_u;
    q->hi[0] = q->hi[0] <= hi_u ? q->hi[0] : hi_u;
    for (int i = nv; i < a; i++) {
        q->lo[i] = lo_u;
        q->hi[i] = hi_u;
    }
    /* travel rows: theta(k+j) - eps <= theta_max, theta(k+j) + eps >= -theta_max, less theta's free response */
    const double* free_theta = cz + 2 * nv + q->ns + q->nr + nc;
    for (int i = 0; i < nt; i++) {
        q->lo[a + i] = -INF_BOUND;
        q->hi[a + i] = q->theta_max - free_theta[i];
        q->lo[a + nt + i] = -q->theta_max - free_theta[i];
        q->hi[a + nt + i] = INF_BOUND;
    }
    /* the unconstrained optimum is the answer when it meets every row: DAQP not called */
    const double* g0 = cz + 2 * nv + q->ns + q->nr; /* the rows of the unconstrained optimum d0 */
    memcpy(q->dv, cz + nv + q->ns + q->nr, (size_t)nv * sizeof(double));
    int feasible = 1;
    for (int i = 0; i < nc; i++) feasible = feasible && g0[i] >= q->lo[i] && g0[i] <= q->hi[i];
    DAQPResult res;
    memset(&res, 0, sizeof res);
    res.x = q->xsol;
    res.lam = q->lam;
    if (feasible) {
        memset(sense, 0, (size_t)nc * sizeof(int));
        out->qp_status = IHMPC_QP_SOLVED;
        out->qp_iterations = 0;
        slacks_and_cost(q, cz, out);
        return;
    }
    rowsum_t(q->Mzt, nmz, z, q->f, nv, nz);
    memcpy(q->qsense, sense, (size_t)nc * sizeof(int));
    int flag = daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d | DAQP_UPDATE_sense, &q->work, &q->qp);
    if (flag >= 0) {
#ifdef IHMPC_TIME_DAQP /* benchmarks only: two clock reads */
        double td = ihmpc_now();
        daqp_solve(&res, &q->work);
        out->daqp_time = ihmpc_now() - td;
#else
        daqp_solve(&res, &q->work);
#endif
        flag = res.exitflag;
    }
    int finite = 1;
    for (int i = 0; i < nv; i++) finite = finite && isfinite(q->xsol[i]);
    if ((flag == DAQP_EXIT_OPTIMAL || flag == DAQP_EXIT_OPTIMAL_INEXACT) && finite) {
        for (int i = 0; i < nc; i++)
            sense[i] = q->lam[i] > LAM_ZERO ? 1 : (q->lam[i] < -LAM_ZERO ? 3 : 0);
        active_set_moves(q, sense);
        for (int i = 0; i < nv; i++) q->dv[i] = clamp(q->dv[i], q->lo[i], q->hi[i]);
        out->qp_status = IHMPC_QP_SOLVED;
    } else {
        memset(sense, 0, (size_t)nc * sizeof(int));
        fallback(q, u, q->dv);
        out->qp_status = (flag >= 0 ? IHMPC_QP_NUMERICS : daqp_status(flag)) | IHMPC_QP_FALLBACK;
    }
    out->qp_iterations = res.iter;
    slacks_and_cost(q, cz, out);
}


size_t ihmpc_qp_work_size(int nz, int nv, int ns, int nr, int nc, int nt) {
    size_t nmz = (size_t)nv + ns + nr + nv + nc + nt;
    return nmz * nz + (size_t)(ns + nr) * nv + (size_t)IHMPC_GAIN_SLOTS * 2 * nv * nv;
}

int ihmpc_qp_setup(ihmpc_qp* q, double* work, double primal_tol, int iter_limit, char* err, size_t errlen) {
    const int nv = q->nv, nc = q->nc, nmz = nv + q->ns + q->nr + nv + nc + q->nt;
    q->Mzt = work;
    q->Mdut = q->Mzt + (size_t)nmz * q->nz;
    q->gain_values = q->Mdut + (size_t)(q->ns + q->nr) * nv;
    transpose(q->Mz, nmz, q->nz, q->Mzt, nmz);
    transpose(q->Mdu, q->ns + q->nr, nv, q->Mdut, q->ns + q->nr);
    for (int s = 0; s < IHMPC_GAIN_SLOTS; s++) {
        q->gains[s].k = -1;
        q->gains[s].Wt = q->gain_values + (size_t)s * 2 * nv * nv;
        q->gains[s].GAt = q->gains[s].Wt + (size_t)nv * nv;
    }
    /* as ihmpc_fmu.ihmpc.IHMPC does with daqp.Model: H and the rows fixed, f and the bounds updated per sample */
    memset(q->f, 0, (size_t)nv * sizeof(double));
    for (int i = 0; i < nc; i++) { /* bounds that always hold (the moves' box, free rows): each solve sets its own */
        q->lo[i] = i < q->nm ? -q->du_max : (i < nv ? 0.0 : -INF_BOUND);
        q->hi[i] = i < q->nm ? q->du_max : INF_BOUND;
    }
    q->qp.n = nv;
    q->qp.m = nc;
    q->qp.ms = nv;
    q->qp.H = q->H;
    q->qp.f = q->f;
    q->qp.A = q->Agen;
    q->qp.bupper = q->hi;
    q->qp.blower = q->lo;
    q->qp.sense = q->qsense;
    q->qp.break_points = NULL;
    q->qp.nh = 0;
    q->qp.problem_type = 0;
    allocate_daqp_settings(&q->work);
    q->work.settings->primal_tol = primal_tol;
    q->work.settings->iter_limit = iter_limit;
    c_float setup_time = 0;
    int flag = setup_daqp_main(&q->qp, &q->work, &setup_time, 0);
    if (flag < 0) {
        snprintf(err, errlen, "DAQP refused the QP (exit flag %d): qp_H is not positive definite", flag);
        return -1;
    }
    return 0;
}

void ihmpc_qp_free(ihmpc_qp* q) {
    free_daqp_workspace(&q->work);
    free_daqp_ldp(&q->work);
    free(q->qsense);
}
