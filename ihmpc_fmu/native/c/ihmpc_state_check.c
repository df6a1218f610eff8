/* Field-by-field check of a controller FMU state that fmi2SetFMUstate or fmi2DeSerializeFMUstate is
 * given, before it is accepted: the runtime's state (ihmpc_state) and the outputs the host reads.  The
 * glue has checked the checksum, the GUID, the structural values and (saved in step mode) every
 * parameter's range.  A refusal names the field.
 * SPDX-License-Identifier: MIT
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "ihmpc_fmu_model.h"

#define STATE_MAX 1e9      /* |value| bound of a restored angle (rad), rate (rad/s) or estimator state */
#define INPUT_TOL 1e-9     /* V (relative to max(1, |limit|)): the round-off of u + du at a limit */

static int bad(char *msg, size_t n, const char *field, const char *what, double value)
{
    snprintf(msg, n, "'%s' = %.17g %s", field, value, what);
    return -1;
}

static int bounded(double v) { return isfinite(v) && fabs(v) <= STATE_MAX; }

static int all_zero(const void *p, size_t size)
{
    const unsigned char *b = (const unsigned char *)p;
    for (size_t i = 0; i < size; i++)
        if (b[i]) return 0;
    return 1;
}

/* the outputs of a state before initialization (idle_outputs) */
static int check_idle(const IHMPCModel *m, char *msg, size_t n)
{
    const IHMPCVariables *v = &m->v;
    if (!all_zero(&m->rs, sizeof m->rs)) {
        snprintf(msg, n, "'runtime state': not the reset state a state saved before initialization has");
        return -1;
    }
    if (v->Vm != 0.0) return bad(msg, n, "Vm", "V: the output before initialization is 0 V", v->Vm);
    if (v->qp_status != IHMPC_QP_NOT_RUN) return bad(msg, n, "qp_status", "before initialization", v->qp_status);
    return 0;
}

static int valid_qp_status(int s)
{
    return s == IHMPC_QP_NOT_RUN || s == IHMPC_QP_SOLVED || s == IHMPC_QP_MAX_ITER || s == IHMPC_QP_INFEASIBLE ||
           s == IHMPC_QP_NUMERICS || s == (IHMPC_QP_MAX_ITER | IHMPC_QP_FALLBACK) ||
           s == (IHMPC_QP_INFEASIBLE | IHMPC_QP_FALLBACK) || s == (IHMPC_QP_NUMERICS | IHMPC_QP_FALLBACK);
}

/* the runtime's last output, and the output variables are a copy of it */
static int check_outputs(const IHMPCModel *m, char *msg, size_t n)
{
    const ihmpc_output *o = &m->rs.last;
    const IHMPCVariables *v = &m->v;
    const struct { const char *name; double value; int nonnegative; } reals[] = {
        {"last.delta_y[0]", o->delta_y[0], 0}, {"last.delta_y[1]", o->delta_y[1], 0},
        {"last.delta_un[0]", o->delta_un[0], 0}, {"last.delta_un[1]", o->delta_un[1], 0},
        {"last.delta_i[0]", o->delta_i[0], 0}, {"last.cost", o->cost, 1}, {"last.solve_time", o->solve_time, 1},
        {"last.step_time", o->step_time, 1}, {"last.daqp_time", o->daqp_time, 1}};
    for (size_t i = 0; i < sizeof reals / sizeof reals[0]; i++) {
        if (!isfinite(reals[i].value) || (reals[i].nonnegative && reals[i].value < 0.0))
            return bad(msg, n, reals[i].name, reals[i].nonnegative ? "is not finite and >= 0" : "is not finite",
                       reals[i].value);
    }
    if (!valid_qp_status(o->qp_status)) return bad(msg, n, "last.qp_status", "is not a QP status code", o->qp_status);
    if (o->qp_iterations < 0) return bad(msg, n, "last.qp_iterations", "is negative", o->qp_iterations);
    if (o->fault < IHMPC_FAULT_NONE || o->fault > IHMPC_FAULT_CLAMPED)
        return bad(msg, n, "last.fault", "is not a fault code (0 .. 4)", o->fault);
    if (o->mode != m->rs.mode) return bad(msg, n, "last.mode", "differs from the supervisor's mode", o->mode);
    if (o->Vm != m->rs.u) return bad(msg, n, "last.Vm", "V differs from the held input u", o->Vm);
    /* what fmi2GetReal/fmi2GetInteger return: exactly the runtime's last output */
    const struct { const char *name; double var, out; } same[] = {
        {"Vm", v->Vm, o->Vm}, {"mode", v->mode, o->mode}, {"delta_y_theta", v->delta_y_theta, o->delta_y[0]},
        {"delta_y_alpha", v->delta_y_alpha, o->delta_y[1]}, {"delta_un_1", v->delta_un_1, o->delta_un[0]},
        {"delta_un_2", v->delta_un_2, o->delta_un[1]}, {"delta_i", v->delta_i, o->delta_i[0]},
        {"cost", v->cost, o->cost}, {"qp_status", v->qp_status, o->qp_status},
        {"qp_iterations", v->qp_iterations, o->qp_iterations}, {"solve_time", v->solve_time, o->solve_time}};
    for (size_t i = 0; i < sizeof same / sizeof same[0]; i++) {
        if (!(same[i].var == same[i].out)) {
            snprintf(msg, n, "output '%s' = %.17g is not the controller's last output (%.17g)", same[i].name,
                     same[i].var, same[i].out);
            return -1;
        }
    }
    return 0;
}

static int check_velocity(const char *name, int has_last, double last, double rate, char *msg, size_t n)
{
    char field[48];
    if (has_last != 0 && has_last != 1) {
        snprintf(field, sizeof field, "%s_has_last", name);
        return bad(msg, n, field, "is not 0 or 1", has_last);
    }
    snprintf(field, sizeof field, "%s_last", name);
    if (!bounded(last) || (!has_last && last != 0.0)) return bad(msg, n, field, "rad (velocity estimator) is not "
                                                                  "finite within 1e9 (0 before a sample)", last);
    snprintf(field, sizeof field, "%s_rate", name);
    if (!bounded(rate) || (!has_last && rate != 0.0)) return bad(msg, n, field, "rad/s (velocity estimator) is not "
                                                                  "finite within 1e9 (0 before a sample)", rate);
    return 0;
}

int ihmpc_check_fmu_state(const IHMPCModel *m, const ihmpc_settings *s, int mode, char *msg, size_t n)
{
    const ihmpc_state *st = &m->rs;
    if (mode == FK_MODE_INSTANTIATED || mode == FK_MODE_INIT ||
        (mode == FK_MODE_ERROR && all_zero(st, sizeof *st)))
        return check_idle(m, msg, n);
    char why[256];
    if (ihmpc_check_settings(s, why, sizeof why) != 0) {
        snprintf(msg, n, "settings: %s", why);
        return -1;
    }
    int rows = 0, cols = 0;
    const double *dims = ihmpc_data_get(m->data, "dims", &rows, &cols);
    if (!dims || rows * cols < 8) {
        snprintf(msg, n, "the design data has no dims");
        return -1;
    }
    const int nx = (int)dims[0], nv = (int)dims[3], nc = (int)dims[7];
    /* the held input: within the limits (0 V, where an instance starts, included) */
    double lo = fmin(s->u_min, 0.0), hi = fmax(s->u_max, 0.0);
    double tol = INPUT_TOL * fmax(1.0, fmax(isfinite(lo) ? fabs(lo) : 0.0, isfinite(hi) ? fabs(hi) : 0.0));
    if (!isfinite(st->u) || st->u < lo - tol || st->u > hi + tol) {
        snprintf(msg, n, "'u' = %.17g V (the held input) is not finite within the limits [%g, %g] V", st->u,
                 s->u_min, s->u_max);
        return -1;
    }
    char field[48];
    for (int i = 0; i < IHMPC_MAX_NX; i++) {
        snprintf(field, sizeof field, "x[%d]", i);
        if (i < nx && !bounded(st->x[i])) return bad(msg, n, field, "(Kalman estimate) is not finite within 1e9",
                                                     st->x[i]);
        if (i >= nx && st->x[i] != 0.0) return bad(msg, n, field, "is beyond the estimator's order and not 0",
                                                   st->x[i]);
    }
    if (st->mode < IHMPC_SWING_UP || st->mode > IHMPC_FAULT)
        return bad(msg, n, "mode", "is not a supervisor mode (0 swing-up, 1 balance, 2 fault)", st->mode);
    /* the leaky fault count: at most 4 max_bad_samples before the fault, one bad sample more once latched
     * (ihmpc_fmu.measurement.fault_count_bound) */
    if (st->bad_samples < 0 ||
        st->bad_samples > GATE_BAD_WEIGHT * (s->max_bad_samples + (st->mode == IHMPC_FAULT ? 1 : 0)))
        return bad(msg, n, "bad_samples", st->mode == IHMPC_FAULT
                   ? "(leaky count of bad samples) is not in [0, 4 (max_bad_samples + 1)] in fault"
                   : "(leaky count of bad samples) is not in [0, 4 max_bad_samples] before a fault", st->bad_samples);
    if (st->catches < 0) return bad(msg, n, "catches", "is negative", st->catches);
    if (st->falls < 0) return bad(msg, n, "falls", "is negative", st->falls);
    if (st->started_balance != 0 && st->started_balance != 1)
        return bad(msg, n, "started_balance", "is not 0 or 1", st->started_balance);
    if (check_velocity("theta", st->theta_has_last, st->theta_last, st->theta_rate, msg, n) != 0 ||
        check_velocity("alpha", st->alpha_has_last, st->alpha_last, st->alpha_rate, msg, n) != 0)
        return -1;
    /* the declared delay's ring of voltages sent (within the limits) and balance moves pending */
    int drows = 0, dcols = 0;
    const double *delay = ihmpc_data_get(m->data, "io_delay", &drows, &dcols);
    const int nd = delay && drows * dcols == 1 ? (int)delay[0] : 0;
    for (int i = 0; i <= IHMPC_MAX_DELAY; i++) {
        snprintf(field, sizeof field, "sent[%d]", i);
        if (i <= nd && (!isfinite(st->sent[i]) || st->sent[i] < lo - tol || st->sent[i] > hi + tol))
            return bad(msg, n, field, "V (a voltage sent) is not finite within the limits", st->sent[i]);
        if (i > nd && st->sent[i] != 0.0) return bad(msg, n, field, "is beyond io_delay + 1 and not 0", st->sent[i]);
    }
    for (int i = 0; i < IHMPC_MAX_DELAY; i++) {
        snprintf(field, sizeof field, "pending[%d]", i);
        if (i < nd && !(fabs(st->pending[i]) <= (hi - lo) + tol))
            return bad(msg, n, field, "V (a move on its way) is not finite within the limits' span", st->pending[i]);
        if (i >= nd && st->pending[i] != 0.0) return bad(msg, n, field, "is beyond io_delay and not 0", st->pending[i]);
    }
    /* the pump's energy target (EnergyTarget) */
    if (!(st->E_raised >= 0.0 && st->E_raised <= s->E_raise_max))
        return bad(msg, n, "E_raised", "J (energy target raise) is not in [0, E_raise_max]", st->E_raised);
    if (!bounded(st->E_last_rate)) return bad(msg, n, "E_last_rate", "rad/s is not finite within 1e9", st->E_last_rate);
    if (!(st->E_last_deficit >= 0.0 && bounded(st->E_last_deficit)))
        return bad(msg, n, "E_last_deficit", "J is not finite and >= 0", st->E_last_deficit);
    if (st->E_armed != 0 && st->E_armed != 1) return bad(msg, n, "E_armed", "is not 0 or 1", st->E_armed);
    /* the set point's move (MoveShaper) */
    if (st->move_started != 0 && st->move_started != 1)
        return bad(msg, n, "move_started", "(set-point move) is not 0 or 1", st->move_started);
    if (!bounded(st->move_r) || !bounded(st->move_v) || !bounded(st->move_goal))
        return bad(msg, n, "move_r", "/ 'move_v' / 'move_goal' (set-point move) are not finite within 1e9", st->move_r);
    if (!(st->move_a >= 0.0 && bounded(st->move_a)))
        return bad(msg, n, "move_a", "rad/s^2 (set-point move) is not finite and >= 0", st->move_a);
    if (st->gate_has_good != 0 && st->gate_has_good != 1)
        return bad(msg, n, "gate_has_good", "(measurement gate) is not 0 or 1", st->gate_has_good);
    if (st->gate_bad < 0 || st->gate_bad > GATE_BAD_MAX)
        return bad(msg, n, "gate_bad", "(measurement gate) is not a count of bad samples", st->gate_bad);
    int grows = 0, gcols = 0;
    /* each bad sample in a row added GATE_BAD_WEIGHT to the supervisor's count (it stops counting in fault) */
    if (st->mode != IHMPC_FAULT && st->gate_bad > st->bad_samples / GATE_BAD_WEIGHT)
        return bad(msg, n, "gate_bad", "(bad samples in a row) exceeds the leaky count 'bad_samples' / 4",
                   st->gate_bad);
    const double *gate = ihmpc_data_get(m->data, "gate", &grows, &gcols);
    if (gate && grows * gcols == 6 && st->gate_has_good &&
        !(fabs(st->gate_theta) <= gate[0] && fabs(st->gate_alpha) <= gate[1]))
        return bad(msg, n, "gate_theta", "/ 'gate_alpha' rad (the gate's last good sample) are beyond the "
                   "plausible range", st->gate_theta);
    if (!bounded(st->gate_theta) || !bounded(st->gate_alpha) ||
        (!st->gate_has_good && (st->gate_theta != 0.0 || st->gate_alpha != 0.0)))
        return bad(msg, n, "gate_theta", "/ 'gate_alpha' rad (the gate's last good sample) are not finite "
                   "within 1e9, or not 0 without one", st->gate_theta);
    /* a baseline balance law's state (balance_laws.h): finite and bounded; 0 under the IHMPC */
    int lrows = 0, lcols = 0;
    const double *law = ihmpc_data_get(m->data, "law", &lrows, &lcols);
    const int baseline = law && lrows * lcols == 1 && law[0] != IHMPC_LAW_IHMPC;
    for (int i = 0; i < 4; i++) {
        snprintf(field, sizeof field, "law_z[%d]", i);
        if (baseline ? !bounded(st->law_z[i]) : st->law_z[i] != 0.0)
            return bad(msg, n, field, baseline ? "(the balance law's estimate) is not finite within 1e9"
                                               : "is not 0 (the IHMPC balance law has no such state)", st->law_z[i]);
    }
    /* DAQP's warm start: a constraint state of its row (DAQP_ACTIVE 1, | DAQP_LOWER 2), at most nv active */
    int active = 0;
    for (int i = 0; i < IHMPC_MAX_NC; i++) {
        int code = st->sense[i];
        if (i >= nc && code != 0) {
            snprintf(msg, n, "'sense[%d]' = %d (QP warm start): the QP has %d rows", i, code, nc);
            return -1;
        }
        if (code != 0 && code != 1 && code != 3) {
            snprintf(msg, n, "'sense[%d]' = %d (QP warm start) is not a constraint state of row %d (0 inactive, 1 "
                     "upper bound active, 3 lower bound active)", i, code, i);
            return -1;
        }
        active += code != 0;
    }
    if (active > nv) {
        snprintf(msg, n, "'sense' (QP warm start): %d active rows, more than the %d moves", active, nv);
        return -1;
    }
    return check_outputs(m, msg, n);
}
