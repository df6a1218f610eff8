/* IHMPCController.fmu, native: the controller runtime (ihmpc_runtime.h) as a model of the generic
 * FMI 2.0 glue (fmukit).  The design (OPOM, condensed QP, Kalman gain, ...) is data, read from
 * resources/ihmpc_design.bin at instantiation; the variables are the table generated into
 * ihmpc_variables.h by ihmpc_fmu/native/fmu.py.  Structural values (m, weights, model, preset,
 * tuning, terminal) are fixed in a given build; limits, swing-up and catch settings, start_mode
 * and the fault threshold are set before initialization.
 * SPDX-License-Identifier: MIT
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "ihmpc_fmu_model.h"

static void settings_of(const IHMPCVariables *v, ihmpc_settings *s)
{
    s->u_min = v->u_min;
    s->u_max = v->u_max;
    s->du_max = v->du_max;
    s->mu = v->mu;
    s->acc_max = v->acc_max;
    s->k_theta = v->k_theta;
    s->k_theta_dot = v->k_theta_dot;
    s->v_max = v->v_swing;
    s->E_ref = v->E_ref;
    s->E_raise_max = v->E_raise_max;
    s->catch_angle = v->catch_angle;
    s->catch_rate = v->catch_rate;
    s->fall_angle = v->fall_angle;
    s->velocity_cutoff = v->velocity_cutoff;
    s->max_bad_samples = v->max_bad_samples;
    s->start_mode = v->start_mode;
}

static void outputs_of(IHMPCVariables *v, const ihmpc_output *o)
{
    v->Vm = o->Vm;
    v->mode = o->mode;
    v->delta_y_theta = o->delta_y[0];
    v->delta_y_alpha = o->delta_y[1];
    v->delta_un_1 = o->delta_un[0];
    v->delta_un_2 = o->delta_un[1];
    v->delta_i = o->delta_i[0];
    v->cost = o->cost;
    v->qp_status = o->qp_status;
    v->qp_iterations = o->qp_iterations;
    v->solve_time = o->solve_time;
}

static void idle_outputs(IHMPCVariables *v)
{
    v->Vm = 0.0;
    v->mode = v->start_mode;
    v->delta_y_theta = v->delta_y_alpha = v->delta_un_1 = v->delta_un_2 = v->delta_i = 0.0;
    v->cost = 0.0;
    v->qp_status = IHMPC_QP_NOT_RUN;
    v->qp_iterations = 0;
    v->solve_time = 0.0;
}

static int instantiate(void *mm, const char *resource_dir, char *msg, size_t n)
{
    IHMPCModel *m = (IHMPCModel *)mm;
    char path[4096];
    if (!resource_dir) {
        snprintf(msg, n, "fmuResourceLocation must be a file: URI of the FMU's resources folder (it holds %s)",
                 IHMPC_DESIGN_FILE);
        return -1;
    }
    if (snprintf(path, sizeof path, "%s/%s", resource_dir, IHMPC_DESIGN_FILE) >= (int)sizeof path) {
        snprintf(msg, n, "the resource path is too long");
        return -1;
    }
    m->data = ihmpc_data_load(path, msg, n);
    if (!m->data) return -1;
    ihmpc_settings s;
    if (ihmpc_default_settings(m->data, &s, msg, n) != 0) return -1;
    idle_outputs(&m->v);
    return 0;
}

static void free_instance(void *mm)
{
    IHMPCModel *m = (IHMPCModel *)mm;
    ihmpc_free(m->rt);
    ihmpc_data_free(m->data);
    m->rt = NULL;
    m->data = NULL;
}

static void reset(void *mm)
{
    IHMPCModel *m = (IHMPCModel *)mm;
    memset(&m->rs, 0, sizeof m->rs);
    idle_outputs(&m->v);
}

static void preview(void *mm) { idle_outputs(&((IHMPCModel *)mm)->v); }

static int make_runtime(IHMPCModel *m, char *msg, size_t n)
{
    ihmpc_settings s;
    settings_of(&m->v, &s);
    ihmpc_runtime *rt = ihmpc_create(m->data, &s, msg, n);
    if (!rt) return -1;
    ihmpc_free(m->rt);
    m->rt = rt;
    return 0;
}

static int initialize(void *mm, double start_time, char *msg, size_t n)
{
    (void)start_time;
    IHMPCModel *m = (IHMPCModel *)mm;
    if (make_runtime(m, msg, n) != 0) return -1;
    ihmpc_get_state(m->rt, &m->rs);
    ihmpc_attach_state(m->rt, &m->rs); /* each step updates the saved bytes in place */
    idle_outputs(&m->v);
    return 0;
}

#define IHMPC_SLIVER 1e-6 /* of Ts: the longest leftover step taken as no sample */

static int step(void *mm, double t, double h, char *msg, size_t n)
{
    IHMPCModel *m = (IHMPCModel *)mm;
    /* a sliver far shorter than a sample (a master's leftover step before its stop time, ~1e-13 s in
       OMSimulator) reaches no sample: the outputs are held */
    if (h <= IHMPC_SLIVER * m->v.Ts) return 0;
    if (!(fabs(h - m->v.Ts) <= 1e-6 * m->v.Ts)) {
        snprintf(msg, n, "communicationStepSize = %.17g s: each doStep is one sample of Ts = %g s (or a leftover "
                 "of at most %g s, held)", h, m->v.Ts, IHMPC_SLIVER * m->v.Ts);
        return -1;
    }
    const int before = m->rs.mode, before_fault = m->rs.last.fault;
    const ihmpc_output *o = ihmpc_step(m->rt, m->v.theta, m->v.alpha, m->v.theta_ref);
    outputs_of(&m->v, o);
    if (o->mode == IHMPC_FAULT && before != IHMPC_FAULT) { /* the fault's reason, once, as a warning */
        int finite = isfinite(m->v.theta) && isfinite(m->v.alpha) && isfinite(m->v.theta_ref);
        snprintf(msg, n, "fault at t = %g s: %s, the last %s (theta %g, alpha %g, theta_ref %g rad); Vm ramps to 0 V",
                 t, ihmpc_fault_message(o->fault), finite ? "implausible" : "non-finite", m->v.theta, m->v.alpha,
                 m->v.theta_ref);
    } else if (o->fault == IHMPC_FAULT_CLAMPED && before_fault != IHMPC_FAULT_CLAMPED) { /* once an episode */
        snprintf(msg, n, "t = %g s: theta_ref = %g rad is beyond the arm's travel theta_max: clamped to it", t,
                 m->v.theta_ref);
    }
    return 0;
}

static int check_state(const void *mm, int mode, char *msg, size_t n)
{
    const IHMPCModel *m = (const IHMPCModel *)mm;
    ihmpc_settings s;
    settings_of(&m->v, &s);
    return ihmpc_check_fmu_state(m, &s, mode, msg, n);
}

static int same_settings(const ihmpc_settings *a, const ihmpc_settings *b)
{
    return a->u_min == b->u_min && a->u_max == b->u_max && a->du_max == b->du_max && a->mu == b->mu &&
           a->acc_max == b->acc_max && a->k_theta == b->k_theta && a->k_theta_dot == b->k_theta_dot &&
           a->v_max == b->v_max && a->E_ref == b->E_ref && a->catch_angle == b->catch_angle &&
           a->catch_rate == b->catch_rate && a->fall_angle == b->fall_angle &&
           a->velocity_cutoff == b->velocity_cutoff && a->max_bad_samples == b->max_bad_samples &&
           a->E_raise_max == b->E_raise_max && a->start_mode == b->start_mode;
}

static int restored(void *mm, int mode, char *msg, size_t n)
{
    IHMPCModel *m = (IHMPCModel *)mm;
    if (mode != FK_MODE_STEP && mode != FK_MODE_TERMINATED) return 0; /* initialization makes the runtime */
    ihmpc_settings s;
    settings_of(&m->v, &s);
    /* a state saved with other settings (limits, swing-up, ...) runs with them, not with this instance's */
    if ((!m->rt || !same_settings(ihmpc_get_settings(m->rt), &s)) && make_runtime(m, msg, n) != 0) return -1;
    ihmpc_attach_state(m->rt, &m->rs); /* the restored bytes are the runtime's state */
    return 0;
}

const FKModel IHMPCController_model = {
    .identifier = "IHMPCController",
    .guid = ihmpc_guid,
    .variables = ihmpc_variables,
    .n_variables = IHMPC_N_VARIABLES,
    .size = sizeof(IHMPCModel),
    .state_offset = offsetof(IHMPCModel, v),
    .instantiate = instantiate,
    .reset = reset,
    .preview = preview,
    .initialize = initialize,
    .step = step,
    .check_state = check_state,
    .restored = restored,
    .free_instance = free_instance,
    .start_file = IHMPC_START_FILE, /* the GUID and start values: one binary serves every design */
};
