#include "ihmpc_arith.h" /* first: it defines _POSIX_C_SOURCE */
#include "ihmpc_runtime.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "balance_laws.h"
#include "ihmpc_qp.h"

#define INF_BOUND 1e30       /* an infinite input limit in the QP (DAQP_INF), as ihmpc_fmu.ihmpc._BIG */
#define PI 3.141592653589793 /* Python's math.pi */
#define STALL_RATIO 0.9      /* ihmpc_fmu.supervisor.STALL_RATIO */

struct ihmpc_runtime {
    int nx, horizon, io_delay;
    double dt;
    double *kf_correct, *kf_predict; /* Kalman: x(k|k) = [IKC K] [x; y], x(k+1|k) = [A B] [x; du] */
    double *kf_correct_t, *kf_predict_t; /* their transposes, as rowsum_t reads them */
    double *Ad, *Bd, *hmap;          /* catch-time estimator: linear model and least-squares map */
    double *scratch;
    double pa, pb, pc, pd, pe, pf; /* the chapter's constants a..f of the controller's model */
    double gate[6]; /* MeasurementBounds: theta_max alpha_max theta_move alpha_move theta_quantum alpha_quantum */
    ihmpc_settings s;
    double k_vel;
    double move_time, move_acc_min, move_acc_max, move_rate; /* the set point's moves; move_time 0: none */
    ihmpc_qp q;
    ihmpc_law* law;  /* a baseline balance law, NULL: the IHMPC's (balance_laws.h) */
    ihmpc_state* st; /* &own, or the caller's (ihmpc_attach_state) */
    ihmpc_state own;
    double* block; /* one allocation for every array */
};

/* Python's (angle + pi) % (2 pi) - pi: the pendulum angle from upright in [-pi, pi) */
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

static double velocity_update(double angle, int* has_last, double* last, double* rate, double k, double dt,
                              int samples) {
    if (*has_last) {
        double raw = (angle - *last) / (dt * (double)samples); /* over the time since the last good angle */
        *rate += k * (raw - *rate);
    }
    *has_last = 1;
    *last = angle;
    return *rate;
}

/* ihmpc_fmu.supervisor.EnergyTarget.update: E_ref raised by the near misses' deficits */
static double energy_target(ihmpc_runtime* rt, double alpha, double alpha_dot) {
    ihmpc_state* st = rt->st;
    const ihmpc_settings* s = &rt->s;
    if (fabs(alpha) > PI / 2) {
        st->E_armed = 1;
    } else if (st->E_armed && alpha_dot * st->E_last_rate < 0.0) {
        st->E_armed = 0;
        double deficit = rt->pd * (1.0 - cos(alpha));
        double stalled = STALL_RATIO * st->E_last_deficit;
        if (fabs(alpha) < 2.0 * s->catch_angle || (deficit >= stalled && stalled > 0.0)) {
            double raised = st->E_raised + deficit;
            st->E_raised = raised < s->E_raise_max ? raised : s->E_raise_max; /* Python's min(raised, max) */
        }
        st->E_last_deficit = deficit;
    }
    st->E_last_rate = alpha_dot;
    return s->E_ref + st->E_raised;
}

/* ihmpc_fmu.supervisor.swing_up_voltage: Astrom-Furuta energy law on seed Eq. 1, towards E_target */
static double swing_up_voltage(const ihmpc_runtime* rt, double theta, double alpha, double theta_dot,
                               double alpha_dot, double E_target) {
    const ihmpc_settings* s = &rt->s;
    double E = 0.5 * rt->pc * pow(alpha_dot, 2.0) + rt->pd * (cos(alpha) - 1.0);
    double pump = alpha_dot * cos(alpha);
    double direction = pump >= 0.0 ? 1.0 : -1.0;
    double acc = clamp(s->mu * (E_target - E) / (2.0 * rt->pd) * direction, -s->acc_max, s->acc_max);
    acc -= s->k_theta * theta + s->k_theta_dot * theta_dot;
    /* seed Eq. 1, first line, solved for Vm (voltage_for_arm_acceleration) */
    double sa = sin(alpha), ca = cos(alpha);
    double det = rt->pa * rt->pc - pow(rt->pb * ca, 2.0);
    double v = (acc * det / rt->pc + rt->pe * theta_dot + rt->pb * sa * pow(alpha_dot, 2.0) -
                rt->pb * rt->pd * ca * sa / rt->pc) / rt->pf;
    return clamp(v, -s->v_max, s->v_max);
}

/* ihmpc_fmu.supervisor.predict_state: z after the n voltages v (seed Eq. 1, explicit Euler) */
static void predict_state(const ihmpc_runtime* rt, double z[4], const double* v, int n) {
    double theta = z[0], alpha = z[1], theta_dot = z[2], alpha_dot = z[3];
    for (int j = 0; j < n; j++) {
        double sa = sin(alpha), ca = cos(alpha);
        double h1 = rt->pf * v[j] - rt->pe * theta_dot - rt->pb * sa * pow(alpha_dot, 2.0);
        double h2 = rt->pd * sa;
        double det = rt->pa * rt->pc - pow(rt->pb * ca, 2.0);
        double theta_ddot = (rt->pc * h1 + rt->pb * ca * h2) / det;
        double alpha_ddot = (rt->pb * ca * h1 + rt->pa * h2) / det;
        double theta_next = theta + rt->dt * theta_dot, alpha_next = alpha + rt->dt * alpha_dot;
        theta_dot = theta_dot + rt->dt * theta_ddot;
        alpha_dot = alpha_dot + rt->dt * alpha_ddot;
        theta = theta_next;
        alpha = alpha_next;
    }
    z[0] = theta, z[1] = alpha, z[2] = theta_dot, z[3] = alpha_dot;
}

/* PendulumController.opom_state: OPOM state whose free response is the linear pendulum's from z
 * with u held (least-squares map over `horizon` samples) */
static void opom_state(ihmpc_runtime* rt, const double z0[4], double u, double* x) {
    double z[4], forced[4] = {0, 0, 0, 0}, t[4], bu[4];
    double* ys = rt->scratch;
    memcpy(z, z0, sizeof z);
    for (int i = 0; i < 4; i++) bu[i] = rt->Bd[i] * u;
    for (int k = 0; k < rt->horizon; k++) {
        ys[2 * k] = z[0] + forced[0];
        ys[2 * k + 1] = z[1] + forced[1];
        rowsum(rt->Ad, z, t, 4, 4);
        memcpy(z, t, sizeof z);
        rowsum(rt->Ad, forced, t, 4, 4);
        for (int i = 0; i < 4; i++) forced[i] = t[i] + bu[i];
    }
    rowsum(rt->hmap, ys, x, rt->nx, 2 * rt->horizon);
}

static void kalman_correct(ihmpc_runtime* rt, double theta, double alpha) {
    double xy[IHMPC_MAX_NX + 2];
    memcpy(xy, rt->st->x, (size_t)rt->nx * sizeof(double));
    xy[rt->nx] = theta;
    xy[rt->nx + 1] = alpha;
    rowsum_t(rt->kf_correct_t, rt->nx, xy, rt->st->x, rt->nx, rt->nx + 2);
}

/* x(k+1) = [A B] [x; du], into out (may be x) */
static void opom_predict(const ihmpc_runtime* rt, const double* x, double du, double* out) {
    double xu[IHMPC_MAX_NX + 1];
    memcpy(xu, x, (size_t)rt->nx * sizeof(double));
    xu[rt->nx] = du;
    rowsum_t(rt->kf_predict_t, rt->nx, xu, out, rt->nx, rt->nx + 1);
}

static void kalman_predict(ihmpc_runtime* rt, double du) { opom_predict(rt, rt->st->x, du, rt->st->x); }

/* IHMPCBalance._apply: send move du; the move the plant gets now */
static double apply_move(ihmpc_runtime* rt, double du) {
    int n = rt->io_delay;
    if (n == 0) return du;
    double* p = rt->st->pending;
    double now = p[0];
    memmove(p, p + 1, (size_t)(n - 1) * sizeof(double));
    p[n - 1] = du;
    return now;
}

/* MeasurementGate.check: IHMPC_FAULT_NONE for a good sample (it becomes the reference), else why it is
 * bad (and it is counted).  Every comparison is written so that NaN fails it. */
static int gate_check(ihmpc_runtime* rt, double theta, double alpha, double theta_ref) {
    ihmpc_state* st = rt->st;
    const double* b = rt->gate;
    int reason = IHMPC_FAULT_NONE;
    if (!(isfinite(theta) && isfinite(alpha) && isfinite(theta_ref))) {
        reason = IHMPC_FAULT_HELD;
    } else if (!(fabs(theta) <= b[0]) || !(fabs(alpha) <= b[1]) || !(fabs(theta_ref) <= b[0])) {
        reason = IHMPC_FAULT_IMPLAUSIBLE;
    } else if (st->gate_has_good) {
        double samples = (double)(st->gate_bad + 1);
        if (!(fabs(theta - st->gate_theta) <= samples * b[2] + b[4]) ||
            !(fabs(alpha - st->gate_alpha) <= samples * b[3] + b[5]))
            reason = IHMPC_FAULT_IMPLAUSIBLE;
    }
    if (reason != IHMPC_FAULT_NONE) {
        if (st->gate_bad < GATE_BAD_MAX) st->gate_bad++;
    } else {
        st->gate_has_good = 1;
        st->gate_theta = theta;
        st->gate_alpha = alpha;
        st->gate_bad = 0;
    }
    return reason;
}

#define MOVE_JUMP (PI / 180.0) /* ihmpc_fmu.reference.JUMP */

static void shaper_reset(ihmpc_runtime* rt) {
    ihmpc_state* st = rt->st;
    st->move_started = 0;
    st->move_r = st->move_v = st->move_goal = 0.0;
    st->move_a = rt->move_acc_max;
}

/* ihmpc_fmu.reference.MoveShaper.step: the reference for this sample given the set point `target` */
static double shaper_step(ihmpc_runtime* rt, double target) {
    ihmpc_state* st = rt->st;
    if (rt->move_time <= 0.0 || !st->move_started) {
        st->move_started = 1;
        st->move_r = st->move_goal = target;
        st->move_v = 0.0;
        return st->move_r;
    }
    if (target != st->move_goal) {
        double jump = fabs(target - st->move_goal);
        if (st->move_r == st->move_goal && st->move_v == 0.0 && jump <= MOVE_JUMP) {
            st->move_r = st->move_goal = target; /* a slow change from rest passes */
            return st->move_r;
        }
        if (jump > MOVE_JUMP) { /* a new move: its acceleration makes it take move_time */
            double d = fabs(target - st->move_r), a = 4.0 * d / (rt->move_time * rt->move_time);
            a = a > rt->move_acc_min ? a : rt->move_acc_min;
            st->move_a = a < rt->move_acc_max ? a : rt->move_acc_max;
        }
        st->move_goal = target;
    }
    if (st->move_r == st->move_goal && st->move_v == 0.0) return st->move_r;
    double d = st->move_goal - st->move_r;
    double stop = copysign(sqrt(2.0 * st->move_a * fabs(d)), d); /* the fastest speed that still stops there */
    double want = stop > -rt->move_rate ? stop : -rt->move_rate;
    want = want < rt->move_rate ? want : rt->move_rate;
    double dv = st->move_a * rt->dt, step = want - st->move_v;
    step = step > -dv ? step : -dv;
    step = step < dv ? step : dv;
    st->move_v = st->move_v + step;
    double r = st->move_r + st->move_v * rt->dt;
    if ((st->move_goal - r) * d <= 0.0) { /* arrived or passed: on the set point, at rest */
        st->move_r = st->move_goal;
        st->move_v = 0.0;
    } else {
        st->move_r = r;
    }
    return st->move_r;
}

const ihmpc_output* ihmpc_step(ihmpc_runtime* rt, double theta, double alpha, double theta_ref) {
    double t0 = ihmpc_now(), tq = -1.0;
    ihmpc_state* st = rt->st;
    const ihmpc_settings* s = &rt->s;
    const double du_max = s->du_max;
    int elapsed = st->gate_bad + 1; /* sample times since the last good sample */
    int reason = gate_check(rt, theta, alpha, theta_ref); /* non-finite, out of range or an impossible jump */
    int finite = reason == IHMPC_FAULT_NONE;
    double alpha_w = finite ? wrap_angle(alpha) : NAN, theta_dot = NAN, alpha_dot = NAN;
    if (finite) {
        theta_dot = velocity_update(theta, &st->theta_has_last, &st->theta_last, &st->theta_rate, rt->k_vel, rt->dt,
                                    elapsed);
        alpha_dot = velocity_update(alpha, &st->alpha_has_last, &st->alpha_last, &st->alpha_rate, rt->k_vel, rt->dt,
                                    elapsed);
    }
    /* the catch test and the pump see the state predicted over the voltages still on their way */
    int before = st->mode;
    const int n = rt->io_delay;
    double zs[4] = {theta, alpha_w, theta_dot, alpha_dot};
    if (finite && n && before == IHMPC_SWING_UP) {
        predict_state(rt, zs, st->sent + 1, n);
        zs[1] = wrap_angle(zs[1]);
    }
    /* Supervisor.next_mode */
    if (st->mode != IHMPC_FAULT) {
        if (!finite) { /* the leaky count: a bad sample adds GATE_BAD_WEIGHT, a good one takes 1 off */
            st->bad_samples = st->bad_samples < GATE_BAD_MAX - GATE_BAD_WEIGHT ? st->bad_samples + GATE_BAD_WEIGHT
                                                                                : GATE_BAD_MAX;
            if (st->bad_samples > GATE_BAD_WEIGHT * s->max_bad_samples) st->mode = IHMPC_FAULT;
        } else {
            if (st->bad_samples > 0) st->bad_samples--;
            if (st->mode == IHMPC_SWING_UP && fabs(zs[1]) < s->catch_angle && fabs(zs[3]) < s->catch_rate) {
                st->mode = IHMPC_BALANCE;
                st->catches++;
            } else if (st->mode == IHMPC_BALANCE && fabs(zs[1]) > s->fall_angle) {
                st->mode = IHMPC_SWING_UP;
                st->falls++;
            }
        }
    }
    ihmpc_output out;
    memset(&out, 0, sizeof out);
    out.mode = st->mode;
    out.qp_status = IHMPC_QP_NOT_RUN;
    if (st->mode == IHMPC_FAULT) {
        st->u -= clamp(st->u, -du_max, du_max); /* ramp to 0 V within the rate limit */
        out.fault = (!finite || before != IHMPC_FAULT) ? IHMPC_FAULT_LATCHED : st->last.fault;
    } else if (!finite) {
        out.fault = reason;
        if (before == IHMPC_BALANCE && rt->law) rt->law->coast(rt->law, st);
        else if (before == IHMPC_BALANCE) kalman_predict(rt, apply_move(rt, 0.0)); /* open loop, input held */
    } else if (st->mode == IHMPC_SWING_UP) {
        double E_target = energy_target(rt, zs[1], zs[3]);
        double target = swing_up_voltage(rt, zs[0] - theta_ref, zs[1], zs[2], zs[3], E_target);
        if (!isfinite(target)) target = st->u; /* not with gated samples; never let a clamp turn NaN into a bound */
        target = clamp(target, s->u_min, s->u_max);
        st->u += clamp(target - st->u, -du_max, du_max);
    } else if (rt->law) { /* a baseline balance law, handed the state at the first balance sample */
        if (before != IHMPC_BALANCE || !st->started_balance) {
            double z[4] = {theta, alpha_w, theta_dot, alpha_dot};
            rt->law->hand_over(rt->law, st, z);
            st->started_balance = 1;
            elapsed = 1; /* the law's gate starts at this sample */
        }
        tq = ihmpc_now();
        rt->law->step(rt->law, st, theta, alpha_w, theta_ref, elapsed, &out);
    } else {
        if (before != IHMPC_BALANCE || !st->started_balance) {
            double z[4] = {theta, alpha_w, theta_dot, alpha_dot};
            /* bumpless catch (IHMPCBalance.hand_over): the input the plant got, the pending moves */
            opom_state(rt, z, n ? st->sent[0] : st->u, st->x);
            for (int i = 0; i < n; i++) st->pending[i] = st->sent[i + 1] - st->sent[i];
            st->started_balance = 1;
            shaper_reset(rt); /* the first set point after the catch is taken as it is */
        }
        double ref = theta_ref;
        if (fabs(ref) > rt->q.theta_max) { /* beyond the arm's travel: the limit instead (IHMPCBalance.step) */
            ref = copysign(rt->q.theta_max, ref);
            out.fault = IHMPC_FAULT_CLAMPED;
        }
        ref = shaper_step(rt, ref); /* a step of it as a move */
        kalman_correct(rt, theta, alpha_w);
        tq = ihmpc_now();
        double xs[IHMPC_MAX_NX]; /* IHMPCBalance.predicted_state: x after the pending moves */
        memcpy(xs, st->x, (size_t)rt->nx * sizeof(double));
        for (int i = 0; i < n; i++) opom_predict(rt, xs, st->pending[i], xs);
        ihmpc_qp_solve(&rt->q, xs, st->u, ref, st->sense, &out);
        double du = rt->q.dv[0];
        st->u += du;
        kalman_predict(rt, apply_move(rt, du));
    }
    out.Vm = st->u;
    if (n) {
        memmove(st->sent, st->sent + 1, (size_t)n * sizeof(double));
        st->sent[n] = st->u;
    } else {
        st->sent[0] = st->u;
    }
    double t1 = ihmpc_now(); /* one clock read ends both */
    out.step_time = t1 - t0;
    if (tq >= 0.0) out.solve_time = t1 - tq;
    st->last = out;
    return &st->last;
}

static int check_settings(const ihmpc_settings* s, char* err, size_t errlen) {
    const struct { const char* name; double v; } positive[] = {
        {"mu", s->mu}, {"acc_max", s->acc_max}, {"v_max", s->v_max}, {"catch_angle", s->catch_angle},
        {"catch_rate", s->catch_rate}, {"fall_angle", s->fall_angle}, {"velocity_cutoff", s->velocity_cutoff},
        {"du_max", s->du_max}};
    for (size_t i = 0; i < sizeof positive / sizeof positive[0]; i++) {
        if (!(isfinite(positive[i].v) && positive[i].v > 0)) {
            snprintf(err, errlen, "setting '%s' = %g must be a finite number > 0", positive[i].name, positive[i].v);
            return -1;
        }
    }
    if (!(isfinite(s->k_theta) && s->k_theta >= 0) || !(isfinite(s->k_theta_dot) && s->k_theta_dot >= 0)) {
        snprintf(err, errlen, "settings 'k_theta' = %g and 'k_theta_dot' = %g must be finite numbers >= 0",
                 s->k_theta, s->k_theta_dot);
        return -1;
    }
    if (!isfinite(s->E_ref)) {
        snprintf(err, errlen, "setting 'E_ref' = %g must be finite", s->E_ref);
        return -1;
    }
    if (!(isfinite(s->E_raise_max) && s->E_raise_max >= 0)) {
        snprintf(err, errlen, "setting 'E_raise_max' = %g must be a finite number >= 0", s->E_raise_max);
        return -1;
    }
    if (!(s->fall_angle > s->catch_angle) || !(s->catch_angle < PI / 2)) {
        snprintf(err, errlen, "settings need catch_angle (%g rad) < fall_angle (%g rad) and catch_angle < pi/2",
                 s->catch_angle, s->fall_angle);
        return -1;
    }
    if (s->max_bad_samples < 0 || s->max_bad_samples > IHMPC_MAX_BAD_SAMPLES) {
        snprintf(err, errlen, "setting 'max_bad_samples' = %d must be >= 0 (at most %d)", s->max_bad_samples,
                 IHMPC_MAX_BAD_SAMPLES);
        return -1;
    }
    if (s->start_mode != IHMPC_SWING_UP && s->start_mode != IHMPC_BALANCE) {
        snprintf(err, errlen, "setting 'start_mode' = %d must be 0 (swing-up) or 1 (balance)", s->start_mode);
        return -1;
    }
    if (isnan(s->u_min) || isnan(s->u_max) || !(s->u_min < s->u_max)) {
        snprintf(err, errlen, "settings need u_min (%g V) < u_max (%g V)", s->u_min, s->u_max);
        return -1;
    }
    return 0;
}

static const double* entry(const ihmpc_data* d, const char* name, int rows, int cols, char* err, size_t errlen) {
    int r = 0, c = 0;
    const double* v = ihmpc_data_get(d, name, &r, &c);
    if (!v) {
        snprintf(err, errlen, "design data has no entry '%s'", name);
        return NULL;
    }
    if (r != rows || c != cols) {
        snprintf(err, errlen, "design entry '%s' is %dx%d, expected %dx%d", name, r, c, rows, cols);
        return NULL;
    }
    return v;
}

int ihmpc_default_settings(const ihmpc_data* d, ihmpc_settings* s, char* err, size_t errlen) {
    const double *lim = entry(d, "limits", 1, 3, err, errlen), *sw = lim ? entry(d, "swing", 1, 12, err, errlen) : NULL;
    const double* sm = sw ? entry(d, "start_mode", 1, 1, err, errlen) : NULL;
    if (!sm) return -1;
    s->u_min = lim[0];
    s->u_max = lim[1];
    s->du_max = lim[2];
    s->mu = sw[0];
    s->acc_max = sw[1];
    s->k_theta = sw[2];
    s->k_theta_dot = sw[3];
    s->v_max = sw[4];
    s->E_ref = sw[5];
    s->catch_angle = sw[6];
    s->catch_rate = sw[7];
    s->fall_angle = sw[8];
    s->velocity_cutoff = sw[9];
    s->max_bad_samples = (int)sw[10];
    s->E_raise_max = sw[11];
    s->start_mode = (int)sm[0];
    return 0;
}

ihmpc_runtime* ihmpc_create(const ihmpc_data* d, const ihmpc_settings* settings, char* err, size_t errlen) {
    const double* dims = entry(d, "dims", 1, 9, err, errlen);
    if (!dims) return NULL;
    int nx = (int)dims[0], ny = (int)dims[1], nu = (int)dims[2], m = (int)dims[3], nst = (int)dims[4];
    int nun = (int)dims[5], ni = (int)dims[6], nc = (int)dims[7], horizon = (int)dims[8];
    /* the arm-travel constraint (optional entry): [theta_max, travel points]; none: INFINITY, 0 */
    int tr_rows = 0, tr_cols = 0;
    const double* travel = ihmpc_data_get(d, "travel", &tr_rows, &tr_cols);
    if (travel && (tr_rows != 1 || tr_cols != 2 || !(travel[0] > 0) || travel[1] < 1 || travel[1] > IHMPC_MAX_NC)) {
        snprintf(err, errlen, "design entry 'travel' must be 1x2 [theta_max > 0, points >= 1]");
        return NULL;
    }
    int nt = travel ? (int)travel[1] : 0, ne = nt > 0;
    /* the set point's moves (optional entry): [move_time, acc_min, acc_max, rate_max]; none: steps as they are */
    int mv_rows = 0, mv_cols = 0;
    const double* move = ihmpc_data_get(d, "move", &mv_rows, &mv_cols);
    if (move && (mv_rows != 1 || mv_cols != 4 || !(move[0] > 0 && isfinite(move[0])) || !(move[1] > 0) ||
                 !(move[2] >= move[1] && isfinite(move[2])) || !(move[3] > 0 && isfinite(move[3])))) {
        snprintf(err, errlen, "design entry 'move' must be 1x4 [move_time > 0, 0 < acc_min <= acc_max, rate > 0]");
        return NULL;
    }
    int nv = m + ne, nz = nx + ny, ns = ny + nun + ni, nr = m * ny + nst + nv + ns;
    if (nu != 1 || ny != 2 || nun != 2 || ni != 1 || nx < 1 || nx > IHMPC_MAX_NX || m < 1 ||
        nc != 2 * m - 1 + ne + 2 * nt || nc > IHMPC_MAX_NC || horizon < 1 || 2 * horizon > 256 ||
        nv + ns + nr + nv + nc + nt > IHMPC_MAX_MZ || ns + nr > IHMPC_MAX_SR) {
        snprintf(err, errlen, "design dims nx %d ny %d nu %d m %d nun %d ni %d nc %d (travel points %d) are not a "
                 "pendulum design (nu 1, ny 2, nun 2, ni 1, nx <= %d, nc = 2 m - 1 (+ 1 + 2 points) <= %d)", nx, ny,
                 nu, m, nun, ni, nc, nt, IHMPC_MAX_NX, IHMPC_MAX_NC);
        return NULL;
    }
    ihmpc_settings s;
    if (settings) {
        s = *settings;
    } else if (ihmpc_default_settings(d, &s, err, errlen) < 0) {
        return NULL;
    }
    if (check_settings(&s, err, errlen) < 0) return NULL;
    const double* dt = entry(d, "dt", 1, 1, err, errlen);
    const double* model = dt ? entry(d, "model", 1, 6, err, errlen) : NULL;
    const double* dq = model ? entry(d, "daqp", 1, 2, err, errlen) : NULL;
    const double* gate = dq ? entry(d, "gate", 1, 6, err, errlen) : NULL;
    if (!gate) return NULL;
    for (int i = 0; i < 6; i++) {
        if (isnan(gate[i]) || gate[i] < 0 || (i < 4 && !(gate[i] > 0)) || (i >= 4 && isinf(gate[i]))) {
            snprintf(err, errlen, "design entry 'gate' value %d = %g is not a measurement bound", i, gate[i]);
            return NULL;
        }
    }
    const double* delay = entry(d, "io_delay", 1, 1, err, errlen);
    if (!delay) return NULL;
    if (!(delay[0] >= 0 && delay[0] <= IHMPC_MAX_DELAY && delay[0] == (int)delay[0])) {
        snprintf(err, errlen, "design data: io_delay = %g must be a whole number of samples in 0..%d", delay[0],
                 IHMPC_MAX_DELAY);
        return NULL;
    }
    const int io_delay = (int)delay[0];
    if (!(dt[0] > 0) || !(model[3] != 0 && model[2] != 0 && model[5] != 0)) {
        snprintf(err, errlen, "design data: dt and the model constants c, d, f must be nonzero");
        return NULL;
    }
    struct { const char* name; int rows, cols; } want[] = {
        {"kf_correct", nx, nx + ny}, {"kf_predict", nx, nx + 1}, {"qp_H", nv, nv}, {"qp_A", nc - nv, nv},
        {"qp_Mz", nv + ns + nr + nv + nc + nt, nz}, {"qp_Mdu", ns + nr, nv}, {"qp_G", nc, nv},
        {"qp_PG", nv, nc}, {"qp_GPG", nc, nc}, {"ho_Ad", 4, 4}, {"ho_Bd", 4, 1},
        {"ho_map", nx, ny * horizon}};
    enum { N_WANT = sizeof want / sizeof want[0] };
    const double* src[N_WANT];
    size_t total = 0;
    for (int k = 0; k < N_WANT; k++) {
        if (!(src[k] = entry(d, want[k].name, want[k].rows, want[k].cols, err, errlen))) return NULL;
        total += (size_t)want[k].rows * want[k].cols;
    }
    /* work arrays: f lo hi xsol lam z dv S L Sinv W, the Kalman transposes, the QP's, then the estimator's ys */
    size_t qp_work = ihmpc_qp_work_size(nz, nv, ns, nr, nc, nt);
    size_t extra = (size_t)nv + nc + nc + nv + nc + nz + nv + 4 * (size_t)nv * nv + (size_t)(2 * nx + 3) * nx +
                   qp_work + (size_t)ny * horizon;
    ihmpc_runtime* rt = calloc(1, sizeof *rt);
    if (!rt || !(rt->block = malloc((total + extra) * sizeof(double))) || !(rt->q.qsense = calloc(nc, sizeof(int)))) {
        if (rt) free(rt->block);
        free(rt);
        snprintf(err, errlen, "out of memory");
        return NULL;
    }
    ihmpc_qp* q = &rt->q;
    double* p = rt->block;
    double** dst[N_WANT] = {&rt->kf_correct, &rt->kf_predict, &q->H, &q->Agen, &q->Mz, &q->Mdu, &q->G,
                            &q->PG, &q->GPG, &rt->Ad, &rt->Bd, &rt->hmap};
    for (int k = 0; k < N_WANT; k++) {
        size_t n = (size_t)want[k].rows * want[k].cols;
        memcpy(p, src[k], n * sizeof(double));
        *dst[k] = p;
        p += n;
    }
    q->f = p, p += nv;
    q->lo = p, p += nc;
    q->hi = p, p += nc;
    q->xsol = p, p += nv;
    q->lam = p, p += nc;
    q->z = p, p += nz;
    q->dv = p, p += nv;
    q->S = p, p += nv * nv;
    q->L = p, p += nv * nv;
    q->Sinv = p, p += nv * nv;
    q->W = p, p += nv * nv;
    rt->kf_correct_t = p, p += (nx + 2) * nx;
    rt->kf_predict_t = p, p += (nx + 1) * nx;
    transpose(rt->kf_correct, nx, nx + 2, rt->kf_correct_t, nx);
    transpose(rt->kf_predict, nx, nx + 1, rt->kf_predict_t, nx);
    double* qp_block = p;
    p += qp_work;
    rt->scratch = p;
    q->nx = nx, q->nv = nv, q->nc = nc, q->nz = nz, q->nr = nr, q->ns = ns;
    q->nm = m, q->nt = nt, q->theta_max = travel ? travel[0] : INFINITY;
    rt->move_time = move ? move[0] : 0.0;
    rt->move_acc_min = move ? move[1] : 1.0;
    rt->move_acc_max = move ? move[2] : 1.0;
    rt->move_rate = move ? move[3] : 1.0;
    q->du_max = s.du_max, q->u_min = s.u_min, q->u_max = s.u_max;
    q->umin_qp = isfinite(s.u_min) ? s.u_min : -INF_BOUND;
    q->umax_qp = isfinite(s.u_max) ? s.u_max : INF_BOUND;
    rt->nx = nx;
    rt->horizon = horizon;
    rt->io_delay = io_delay;
    rt->dt = dt[0];
    rt->pa = model[0], rt->pb = model[1], rt->pc = model[2], rt->pd = model[3], rt->pe = model[4], rt->pf = model[5];
    memcpy(rt->gate, gate, sizeof rt->gate);
    rt->s = s;
    rt->k_vel = 1.0 - exp(-s.velocity_cutoff * rt->dt); /* VelocityEstimator.k */
    if (ihmpc_qp_setup(q, qp_block, dq[0], (int)dq[1], err, errlen) < 0) {
        free(rt->block);
        free(q->qsense);
        free(rt);
        return NULL;
    }
    if (ihmpc_law_create(d, &s, rt->dt, io_delay, &rt->law, err, errlen) < 0) {
        ihmpc_free(rt);
        return NULL;
    }
    rt->st = &rt->own;
    ihmpc_reset(rt);
    return rt;
}

void ihmpc_free(ihmpc_runtime* rt) {
    if (!rt) return;
    if (rt->law) rt->law->free(rt->law);
    ihmpc_qp_free(&rt->q);
    free(rt->block);
    free(rt);
}

void ihmpc_reset(ihmpc_runtime* rt) {
    memset(rt->st, 0, sizeof *rt->st);
    shaper_reset(rt);
    rt->st->mode = rt->s.start_mode;
    rt->st->last.mode = rt->s.start_mode;
    rt->st->last.qp_status = IHMPC_QP_NOT_RUN;
}

void ihmpc_get_state(const ihmpc_runtime* rt, ihmpc_state* state) { *state = *rt->st; }

void ihmpc_set_state(ihmpc_runtime* rt, const ihmpc_state* state) { *rt->st = *state; }

void ihmpc_attach_state(ihmpc_runtime* rt, ihmpc_state* state) { rt->st = state ? state : &rt->own; }

const ihmpc_settings* ihmpc_get_settings(const ihmpc_runtime* rt) { return &rt->s; }

int ihmpc_check_settings(const ihmpc_settings* settings, char* err, size_t errlen) {
    return check_settings(settings, err, errlen);
}

const char* ihmpc_fault_message(int fault) {
    switch (fault) {
        case IHMPC_FAULT_HELD: return "non-finite measurement or set point: input held";
        case IHMPC_FAULT_LATCHED: return "too many bad measurements";
        case IHMPC_FAULT_IMPLAUSIBLE:
            return "implausible measurement (out of range, or a jump no pendulum makes in one sample): input held";
        case IHMPC_FAULT_CLAMPED: return "set point beyond theta_max (the arm's travel): clamped to it";
        default: return "";
    }
}
