/* The LQR balance law, ihmpc_fmu.baseline.LQRBalance: u = sat(-K [theta - theta_ref, alpha, theta_dot,
 * alpha_dot]), the velocities by the filtered derivative of each angle (VelocityEstimator), bit for bit.
 * ihmpc_state.law_z = [theta_last, theta_rate, alpha_last, alpha_rate] of its two filters. */
#include "ihmpc_arith.h" /* first: it defines _POSIX_C_SOURCE */

#include <math.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "balance_laws.h"

typedef struct {
    ihmpc_law base;
    double K[4], k_vel, dt, v_max;
} lqr_law;

/* VelocityEstimator.update after a hand-over (a last angle is always there) */
static double velocity(double angle, double* last, double* rate, double k, double dt, int samples) {
    double raw = (angle - *last) / (dt * (double)samples);
    *rate += k * (raw - *rate);
    *last = angle;
    return *rate;
}

static void lqr_hand_over(ihmpc_law* law, ihmpc_state* st, const double z[4]) {
    (void)law;
    st->law_z[0] = z[0], st->law_z[1] = z[2]; /* LQRBalance.hand_over: the filters start at the state */
    st->law_z[2] = z[1], st->law_z[3] = z[3];
}

static void lqr_coast(ihmpc_law* law, ihmpc_state* st) { (void)law, (void)st; } /* nothing to predict */

static void lqr_step(ihmpc_law* law, ihmpc_state* st, double theta, double alpha, double theta_ref, int elapsed,
                     ihmpc_output* out) {
    const lqr_law* q = (const lqr_law*)law;
    double* v = st->law_z;
    double e[4] = {theta - theta_ref, alpha, velocity(theta, &v[0], &v[1], q->k_vel, q->dt, elapsed),
                   velocity(alpha, &v[2], &v[3], q->k_vel, q->dt, elapsed)};
    double Ke;
    rowsum(q->K, e, &Ke, 1, 4);
    st->u = clamp(-Ke, -q->v_max, q->v_max);
    out->qp_status = IHMPC_QP_NOT_RUN; /* no QP; slacks, cost, iterations 0 */
}

static void lqr_free(ihmpc_law* law) { free(law); }

ihmpc_law* lqr_law_create(const ihmpc_data* d, double dt, double v_max, char* err, size_t errlen) {
    int kr = 0, kc = 0, vr = 0, vc = 0;
    const double* K = ihmpc_data_get(d, "lqr_K", &kr, &kc);
    const double* k = ihmpc_data_get(d, "lqr_vel", &vr, &vc);
    if (!K || kr != 1 || kc != 4 || !k || vr != 1 || vc != 1) {
        snprintf(err, errlen, "design data for the LQR needs 'lqr_K' (1x4) and 'lqr_vel' (1x1)");
        return NULL;
    }
    for (int i = 0; i < 4; i++) {
        if (!isfinite(K[i])) {
            snprintf(err, errlen, "design entry 'lqr_K' value %d = %g is not finite", i, K[i]);
            return NULL;
        }
    }
    if (!(k[0] > 0 && k[0] <= 1)) {
        snprintf(err, errlen, "design entry 'lqr_vel' = %g must be a filter coefficient in (0, 1]", k[0]);
        return NULL;
    }
    lqr_law* q = calloc(1, sizeof *q);
    if (!q) {
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    memcpy(q->K, K, sizeof q->K);
    q->k_vel = k[0], q->dt = dt, q->v_max = v_max;
    q->base.hand_over = lqr_hand_over;
    q->base.coast = lqr_coast;
    q->base.step = lqr_step;
    q->base.free = lqr_free;
    return &q->base;
}
