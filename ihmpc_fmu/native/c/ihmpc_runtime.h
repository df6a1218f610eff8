/* The IHMPC pendulum controller at run time: what ihmpc_fmu.controller.PendulumController.step does
 * per sample (supervisor, velocity filters, Kalman filter, QP update and DAQP solve, input update),
 * from the design data written by ihmpc_fmu/native/design.py.  No FMI here. */
#ifndef IHMPC_RUNTIME_H
#define IHMPC_RUNTIME_H

#include <stddef.h>

#include "ihmpc_data.h"

#ifdef __cplusplus
extern "C" {
#endif

#define IHMPC_SWING_UP 0
#define IHMPC_BALANCE 1
#define IHMPC_FAULT 2

#define IHMPC_QP_NOT_RUN (-1) /* qp_status while no QP is solved */
#define IHMPC_QP_SOLVED 0
#define IHMPC_QP_MAX_ITER 1
#define IHMPC_QP_INFEASIBLE 2
#define IHMPC_QP_NUMERICS 3
#define IHMPC_QP_FALLBACK 16 /* OR-ed in when Vm comes from the safe fallback move */

#define IHMPC_FAULT_NONE 0
#define IHMPC_FAULT_HELD 1        /* non-finite measurement or set point: input held */
#define IHMPC_FAULT_LATCHED 2     /* too many bad measurements (the leaky count): ramp to 0 V */
#define IHMPC_FAULT_IMPLAUSIBLE 3 /* out of range, or a jump no pendulum makes: input held */
#define IHMPC_FAULT_CLAMPED 4     /* set point beyond theta_max: clamped to it (the input is not held) */

#define IHMPC_LAW_IHMPC 0 /* the balance law (design entry 'law'): Problem 1 (default) */
#define IHMPC_LAW_LQMPC 1 /* the LQ-MPC + Kalman filter (balance_laws.h) */
#define IHMPC_LAW_LQR 2   /* the LQR (balance_laws.h) */

/* sizes of the copyable state: the runtime refuses design data larger than these */
#define IHMPC_MAX_NX 32
#define IHMPC_MAX_NC 256   /* QP rows: nc = 2 m - 1 (+ 1 + 2 travel points): m = 100 (Tuning's M_MAX) takes 212 */
#define IHMPC_MAX_MZ 1024  /* rows of the per-sample product qp_Mz: 735 at m = 100 */
#define IHMPC_MAX_SR 512   /* slacks + cost residual rows (ns + nr): 315 at m = 100 */
#define IHMPC_MAX_DELAY 32 /* io_delay, samples (ihmpc_fmu.tuning.IO_DELAY_MAX) */
#define IHMPC_MAX_BAD_SAMPLES 1000000 /* max_bad_samples (ihmpc_fmu.measurement.MAX_BAD_SAMPLES_LIMIT) */
#define GATE_BAD_WEIGHT 4 /* a bad sample adds this to the fault count (ihmpc_fmu.measurement.BAD_WEIGHT) */

/* Per-sample values: defaults from the design data, overridable at initialization (SI units). */
typedef struct {
    double u_min, u_max, du_max;
    double mu, acc_max, k_theta, k_theta_dot, v_max, E_ref, E_raise_max;
    double catch_angle, catch_rate, fall_angle, velocity_cutoff;
    int max_bad_samples;
    int start_mode;
} ihmpc_settings;

typedef struct {
    double Vm;
    int mode;
    double delta_y[2], delta_un[2], delta_i[1];
    double cost;
    int qp_status, qp_iterations;
    double solve_time; /* s, the QP (vector update, DAQP, moves on its active set, slacks, cost) and the
                          estimator's prediction with its move, CLOCK_MONOTONIC */
    int fault;         /* IHMPC_FAULT_* */
    double step_time;  /* s, the whole step (for benchmarks) */
    double daqp_time;  /* s, daqp_solve alone (benchmarks: only when built with IHMPC_TIME_DAQP, else 0) */
} ihmpc_output;

/* Everything that evolves between samples: plain data, copy it with memcpy (FMU get/set state). */
typedef struct {
    double u;
    double x[IHMPC_MAX_NX];
    int mode, bad_samples, catches, falls; /* bad_samples: the leaky fault count (GATE_BAD_WEIGHT a bad
                                              sample, -1 a good one, ihmpc_fmu.measurement.leaky_count) */
    int theta_has_last, alpha_has_last;
    double theta_last, theta_rate, alpha_last, alpha_rate;
    int started_balance;
    int sense[IHMPC_MAX_NC]; /* the QP's warm start: DAQP constraint states of the last solve */
    double sent[IHMPC_MAX_DELAY + 1]; /* the last io_delay + 1 voltages sent, oldest first */
    double pending[IHMPC_MAX_DELAY];  /* the balance moves sent, not yet applied, oldest first */
    double E_raised, E_last_rate;     /* the pump's target raise (J) and the rate it saw last */
    double E_last_deficit;            /* the last passage's deficit, J (0: none yet) */
    int E_armed;                      /* a passage through the lower half, not yet turned */
    ihmpc_output last;
#define GATE_BAD_MAX 1000000000 /* the bad-sample count saturates (ihmpc_fmu.measurement.BAD_COUNT_MAX) */
    int gate_has_good, gate_bad;   /* MeasurementGate: a last good sample?  bad samples since it */
    double gate_theta, gate_alpha; /* the last good sample, rad */
    int move_started; /* the set point's move (ihmpc_fmu.reference.MoveShaper): reference, its rate, goal, acceleration */
    double move_r, move_v, move_goal, move_a;
    double law_z[4]; /* a baseline law's state (balance_laws.h): the LQ-MPC's Kalman prediction, the LQR's filters */
} ihmpc_state;

typedef struct ihmpc_runtime ihmpc_runtime;

/* Defaults of `data`; 0, or -1 with a message in err when the data is not a pendulum design. */
int ihmpc_default_settings(const ihmpc_data* data, ihmpc_settings* settings, char* err, size_t errlen);
/* A runtime from `data` (copied; may be freed afterwards) and `settings` (NULL = the defaults);
 * NULL with a message in err on bad data or settings. */
ihmpc_runtime* ihmpc_create(const ihmpc_data* data, const ihmpc_settings* settings, char* err, size_t errlen);
void ihmpc_free(ihmpc_runtime* rt);
/* Back to the start: input 0, estimator, supervisor, filters and warm start reset. */
void ihmpc_reset(ihmpc_runtime* rt);
/* One sample: measured theta, alpha (rad) and the arm set point (rad).  Never NaN outputs. */
const ihmpc_output* ihmpc_step(ihmpc_runtime* rt, double theta, double alpha, double theta_ref);
void ihmpc_get_state(const ihmpc_runtime* rt, ihmpc_state* state);
void ihmpc_set_state(ihmpc_runtime* rt, const ihmpc_state* state);
/* The runtime's state lives in *state from now on, as it is (not copied: a state of this runtime, e.g. from
 * ihmpc_get_state), so that the caller saves and restores it in place; NULL: back to the runtime's own. */
void ihmpc_attach_state(ihmpc_runtime* rt, ihmpc_state* state);
const ihmpc_settings* ihmpc_get_settings(const ihmpc_runtime* rt);
/* 0 if ihmpc_create would take `settings`, else -1 with the cause in err. */
int ihmpc_check_settings(const ihmpc_settings* settings, char* err, size_t errlen);
const char* ihmpc_fault_message(int fault);

#ifdef __cplusplus
}
#endif
#endif
