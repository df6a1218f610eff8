/* Rotary inverted pendulum, seed Eq. 1, written to match plant_fmu/model.py operation for
 * operation (compile with -ffp-contract=off so no fused multiply-add changes a rounding).
 * SPDX-License-Identifier: MIT
 */
#include "pendulum.h"
#include "rp_variables.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define FIELD(m, off, T) (*(T *)((char *)(m) + (off)))
#define CFIELD(m, off, T) (*(const T *)((const char *)(m) + (off)))

void pendulum_reset(PendulumModel *m)
{
    m->time = 0.0;
    memset(m->x, 0, sizeof m->x);
    m->rng = 0;
    m->have_spare = 0;
    m->spare = 0.0;
}

int pendulum_validate_parameters(const PendulumModel *m, char *msg, size_t n)
{
    char range[64];
    for (unsigned i = 0; i < rp_n_physical; i++) {
        const RPPhysical *p = &rp_physical[i];
        double nominal = CFIELD(m, p->nominal, double), scale = CFIELD(m, p->scale, double);
        double value = nominal * scale;
        if (!fk_in_range(value, p->lo, p->hi, p->lo_incl, p->hi_incl)) {
            fk_range_text(range, sizeof range, p->lo, p->hi, p->lo_incl, p->hi_incl);
            snprintf(msg, n,
                     "effective parameter '%s' = %s * %s_scale = %.17g * %.17g = %.17g %s is outside its "
                     "allowed range %s", p->name, p->name, p->name, nominal, scale, value, p->unit, range);
            return -1;
        }
    }
    return 0;
}

/* |value| bound of a restored state's angles (rad) and rates (rad/s), and Box-Muller's largest deviate:
 * sqrt(-2 ln 2^-53) = 8.57 */
#define STATE_MAX 1e12
#define NORMAL_MAX 8.6

int pendulum_check_state(const PendulumModel *m, int mode, char *msg, size_t n)
{
    for (unsigned i = 0; i < rp_n_variables; i++) {
        const FKVariable *v = &rp_variables[i];
        if (v->type != FK_REAL || v->causality == FK_PARAMETER) continue; /* parameters: the glue's ranges */
        double value = CFIELD(m, v->offset, double);
        if (!isfinite(value)) {
            snprintf(msg, n, "'%s' = %g %s is not finite", v->name, value, v->unit);
            return -1;
        }
    }
    static const char *const state_names[4] = {"x[0] (theta)", "x[1] (alpha)", "x[2] (theta_dot)",
                                               "x[3] (alpha_dot)"};
    for (int i = 0; i < 4; i++) {
        if (!isfinite(m->x[i]) || fabs(m->x[i]) > STATE_MAX) {
            snprintf(msg, n, "'%s' = %g is not finite within %g", state_names[i], m->x[i], STATE_MAX);
            return -1;
        }
    }
    if (!isfinite(m->time)) {
        snprintf(msg, n, "'time' = %g s is not finite", m->time);
        return -1;
    }
    if (m->have_spare != 0 && m->have_spare != 1) {
        snprintf(msg, n, "'have_spare' = %d (noise generator) is not 0 or 1", m->have_spare);
        return -1;
    }
    if (!isfinite(m->spare) || fabs(m->spare) > NORMAL_MAX) {
        snprintf(msg, n, "'spare' = %g (noise generator) is not a normal deviate (|z| <= %g)", m->spare, NORMAL_MAX);
        return -1;
    }
    if (mode != FK_MODE_STEP && mode != FK_MODE_TERMINATED) return 0;
    /* initialized: the calculated constants are those of the parameters, the outputs those of the state */
    PendulumModel calc = *m;
    pendulum_calculate(&calc);
    const struct { const char *name; double saved, want; } same[] = {
        {"a", m->a, calc.a}, {"b", m->b, calc.b}, {"c", m->c, calc.c}, {"d", m->d, calc.d}, {"e", m->e, calc.e},
        {"f", m->f, calc.f}, {"theta_true", m->theta_true, m->x[0]}, {"alpha_true", m->alpha_true, m->x[1]},
        {"theta_dot", m->theta_dot, m->x[2]}, {"alpha_dot", m->alpha_dot, m->x[3]}};
    for (size_t i = 0; i < sizeof same / sizeof same[0]; i++) {
        if (!(same[i].saved == same[i].want)) {
            snprintf(msg, n, "'%s' = %.17g is not the value of the state's parameters and states (%.17g)",
                     same[i].name, same[i].saved, same[i].want);
            return -1;
        }
    }
    /* a measurement is the true angle, its noise (at most NORMAL_MAX deviations) and half a count away */
    const struct { const char *name; double measured, truth, noise; int counts; } meas[] = {
        {"theta", m->theta, m->x[0], m->noise_theta, m->counts_theta},
        {"alpha", m->alpha, m->x[1], m->noise_alpha, m->counts_alpha}};
    for (int i = 0; i < 2; i++) {
        double q = meas[i].counts > 0 ? 2.0 * M_PI / meas[i].counts : 0.0;
        double room = NORMAL_MAX * meas[i].noise + q + 1e-9 * fmax(1.0, fabs(meas[i].truth));
        if (!(fabs(meas[i].measured - meas[i].truth) <= room)) {
            snprintf(msg, n, "'%s' = %.17g rad is not a measurement of the state's %.17g rad (noise and "
                     "quantization allow %g rad)", meas[i].name, meas[i].measured, meas[i].truth, room);
            return -1;
        }
    }
    return 0;
}

void pendulum_calculate(PendulumModel *m)
{
    /* effective parameters (plant_fmu.model.effective); x * 1.0 == x exactly */
    double Rm = m->Rm * m->Rm_scale, kt = m->kt * m->kt_scale, km = m->km * m->km_scale;
    double Kg = m->Kg * m->Kg_scale, eta_g = m->eta_g * m->eta_g_scale, eta_m = m->eta_m * m->eta_m_scale;
    double Jeq = m->Jeq * m->Jeq_scale, Beq = m->Beq * m->Beq_scale, mp = m->mp * m->mp_scale;
    double Lp = m->Lp * m->Lp_scale, r = m->r * m->r_scale, g = m->g * m->g_scale;
    double L = Lp / 2.0;
    m->a = Jeq + mp * pow(r, 2.0);
    m->b = mp * L * r;
    m->c = 4.0 / 3.0 * mp * pow(L, 2.0);
    m->d = mp * g * L;
    m->e = Beq + eta_m * eta_g * kt * km * pow(Kg, 2.0) / Rm;
    m->f = eta_m * eta_g * kt * Kg / Rm;
}

static double dead_zone(double Vm, double width)
{
    if (fabs(Vm) <= width) return 0.0;
    return Vm - copysign(width, Vm);
}

void pendulum_derivatives(const PendulumModel *m, const double x[4], double Vm, double tau_d, double dx[4])
{
    const double a = m->a, b = m->b, c = m->c, d = m->d, e = m->e, f = m->f;
    const double theta_dot = x[2], alpha = x[1], alpha_dot = x[3];
    const double tau_c = m->tau_coulomb;
    double sa = sin(alpha), ca = cos(alpha);
    double h1 = f * Vm - (e + m->B_arm) * theta_dot - b * sa * pow(alpha_dot, 2.0);
    double h2 = d * sa + tau_d;
    if (tau_c > 0.0) {
        if (fabs(theta_dot) > PENDULUM_V_STICK) {
            h1 -= copysign(tau_c, theta_dot);
        } else {
            /* Karnopp: friction takes whatever holds theta_ddot = 0, up to tau_c */
            double need = h1 + b * ca * h2 / c;
            double held = need < tau_c ? need : tau_c;
            h1 -= (held > -tau_c ? held : -tau_c);
        }
    }
    double det = a * c - pow(b * ca, 2.0);
    dx[0] = theta_dot;
    dx[1] = alpha_dot;
    dx[2] = (c * h1 + b * ca * h2) / det;
    dx[3] = (b * ca * h1 + a * h2) / det;
}

/* ---------------------------------------------------------------- measurement */
static uint64_t splitmix64(uint64_t *s)
{
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static double standard_normal(PendulumModel *m)
{
    if (m->have_spare) {
        m->have_spare = 0;
        return m->spare;
    }
    double u1 = 1.0 - (double)(splitmix64(&m->rng) >> 11) * 0x1.0p-53; /* (0, 1] */
    double u2 = (double)(splitmix64(&m->rng) >> 11) * 0x1.0p-53;       /* [0, 1) */
    double rad = sqrt(-2.0 * log(u1));
    m->spare = rad * sin(2.0 * M_PI * u2);
    m->have_spare = 1;
    return rad * cos(2.0 * M_PI * u2);
}

static double quantize(double angle, int counts)
{
    if (counts <= 0) return angle;
    double q = 2.0 * M_PI / counts;
    return nearbyint(angle / q) * q; /* ties to even, like Python's round() */
}

static void measure(PendulumModel *m, int with_noise)
{
    double theta = m->x[0], alpha = m->x[1];
    m->theta_true = theta;
    m->alpha_true = alpha;
    m->theta_dot = m->x[2];
    m->alpha_dot = m->x[3];
    if (with_noise && m->noise_theta > 0) theta += m->noise_theta * standard_normal(m);
    if (with_noise && m->noise_alpha > 0) alpha += m->noise_alpha * standard_normal(m);
    m->theta = quantize(theta, m->counts_theta);
    m->alpha = quantize(alpha, m->counts_alpha);
}

void pendulum_preview(PendulumModel *m)
{
    pendulum_calculate(m);
    m->x[0] = m->theta0;
    m->x[1] = m->alpha0;
    m->x[2] = m->theta_dot0;
    m->x[3] = m->alpha_dot0;
    measure(m, 0);
}

void pendulum_initialize(PendulumModel *m, double start_time)
{
    pendulum_calculate(m);
    m->time = start_time;
    m->x[0] = m->theta0;
    m->x[1] = m->alpha0;
    m->x[2] = m->theta_dot0;
    m->x[3] = m->alpha_dot0;
    m->rng = (uint64_t)(uint32_t)m->noise_seed ^ 0x5DEECE66DULL;
    m->have_spare = 0;
    m->spare = 0.0;
    measure(m, 1);
}

/* ---------------------------------------------------------------- integration */
int pendulum_step(PendulumModel *m, double h, char *msg, size_t n)
{
    if (!isfinite(m->Vm)) {
        snprintf(msg, n, "input 'Vm' = %g V is not finite; the state is kept at t = %.17g s", m->Vm, m->time);
        return -1;
    }
    if (!isfinite(m->tau_d)) {
        snprintf(msg, n, "input 'tau_d' = %g N.m is not finite; the state is kept at t = %.17g s", m->tau_d,
                 m->time);
        return -1;
    }
    const double Vm = dead_zone(m->Vm, m->V_deadzone), tau_d = m->tau_d;
    const int ns = m->substeps;
    const double hs = h / ns, half = 0.5 * hs, sixth = hs / 6.0;
    double x[4], k1[4], k2[4], k3[4], k4[4], y[4];
    memcpy(x, m->x, sizeof x);
    for (int s = 0; s < ns; s++) {
        pendulum_derivatives(m, x, Vm, tau_d, k1);
        for (int i = 0; i < 4; i++) y[i] = x[i] + half * k1[i];
        pendulum_derivatives(m, y, Vm, tau_d, k2);
        for (int i = 0; i < 4; i++) y[i] = x[i] + half * k2[i];
        pendulum_derivatives(m, y, Vm, tau_d, k3);
        for (int i = 0; i < 4; i++) y[i] = x[i] + hs * k3[i];
        pendulum_derivatives(m, y, Vm, tau_d, k4);
        for (int i = 0; i < 4; i++) x[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (int i = 0; i < 4; i++) {
        if (!isfinite(x[i])) {
            snprintf(msg, n,
                     "the state became non-finite stepping from t = %.17g s by %g s (Vm = %g V, tau_d = %g N.m); "
                     "the last finite state is kept", m->time, h, m->Vm, m->tau_d);
            return -1;
        }
    }
    memcpy(m->x, x, sizeof x);
    measure(m, 1);
    m->time += h;
    return 0;
}

/* ---------------------------------------------------------------- the model for the generic glue */
static void hook_reset(void *m) { pendulum_reset((PendulumModel *)m); }
static int hook_validate(const void *m, char *msg, size_t n)
{
    return pendulum_validate_parameters((const PendulumModel *)m, msg, n);
}
static void hook_preview(void *m) { pendulum_preview((PendulumModel *)m); }
static int hook_initialize(void *m, double start_time, char *msg, size_t n)
{
    (void)msg, (void)n;
    pendulum_initialize((PendulumModel *)m, start_time);
    return 0;
}
static int hook_step(void *m, double t, double h, char *msg, size_t n)
{
    PendulumModel *pm = (PendulumModel *)m;
    pm->time = t;
    return pendulum_step(pm, h, msg, n);
}
static int hook_check_state(const void *m, int mode, char *msg, size_t n)
{
    return pendulum_check_state((const PendulumModel *)m, mode, msg, n);
}

const FKModel RotaryPendulum_model = {
    .identifier = "RotaryPendulum",
    .guid = rp_guid,
    .variables = rp_variables,
    .n_variables = RP_N_VARIABLES,
    .size = sizeof(PendulumModel),
    .state_offset = 0,
    .reset = hook_reset,
    .validate = hook_validate,
    .preview = hook_preview,
    .initialize = hook_initialize,
    .step = hook_step,
    .check_state = hook_check_state,
    .start_file = RP_START_FILE, /* the GUID and start values, from resources/ */
};
