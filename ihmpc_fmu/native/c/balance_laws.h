/* The baseline balance laws of the native runtime, under the IHMPC's supervisor (swing-up, catch, measurement
 * gate, faults): the LQ-MPC + steady-state Kalman filter (ihmpc_fmu.lqmpc.LQMPCBalance, lqmpc_law.c) and the
 * LQR (ihmpc_fmu.baseline.LQRBalance, lqr_law.c), bit for bit with the Python laws.  Their state is
 * ihmpc_state.law_z; the held input is ihmpc_state.u.  No FMI here. */
#ifndef BALANCE_LAWS_H
#define BALANCE_LAWS_H

#include <stddef.h>

#include "ihmpc_data.h"
#include "ihmpc_runtime.h"

#define LQMPC_MAX_N 200 /* the LQ-MPC's longest horizon (LQMPCBalance's own bound) */

typedef struct ihmpc_law ihmpc_law;

/* a balance law's hooks, as ihmpc_fmu.blocks.BalanceLaw's (the supervisor calls them) */
struct ihmpc_law {
    /* take over at z = [theta, alpha, theta_dot, alpha_dot] (rad, rad/s) with st->u held */
    void (*hand_over)(ihmpc_law* law, ihmpc_state* st, const double z[4]);
    /* a sample without a (good) measurement, in balance */
    void (*coast)(ihmpc_law* law, ihmpc_state* st);
    /* one balance sample: measured theta, alpha (rad, wrapped), set point; `elapsed` sample times since the last
     * good sample; st->u and out (cost, qp_status, qp_iterations) updated */
    void (*step)(ihmpc_law* law, ihmpc_state* st, double theta, double alpha, double theta_ref, int elapsed,
                 ihmpc_output* out);
    void (*free)(ihmpc_law* law);
};

/* The law of design data `d` (entry 'law': IHMPC_LAW_LQMPC or IHMPC_LAW_LQR) in *law, with the limits of
 * `s` (ihmpc_fmu.blocks.law_limits: |u| <= min(-u_min, u_max)); *law = NULL for the IHMPC (no entry, or 0).
 * -1 with a message in err on bad data or settings. */
int ihmpc_law_create(const ihmpc_data* d, const ihmpc_settings* s, double dt, int io_delay, ihmpc_law** law,
                     char* err, size_t errlen);

/* the laws' constructors (lqmpc_law.c, lqr_law.c) */
ihmpc_law* lqmpc_law_create(const ihmpc_data* d, double du_max, double u_max, char* err, size_t errlen);
ihmpc_law* lqr_law_create(const ihmpc_data* d, double dt, double v_max, char* err, size_t errlen);

/* Python's max(a, b) and min(a, b): the first unless the second is larger (smaller) */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }

#endif
