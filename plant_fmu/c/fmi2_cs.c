/* Generic FMI 2.0 co-simulation glue over a table of model variables (rp_variables.c) and the
 * model API of pendulum.h.  Value reference = index in the table.
 * SPDX-License-Identifier: MIT
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "pendulum.h"

#define MSG_LEN 1024
#define STATE_MAGIC 0x52505354u /* "RPST" */

/* Tolerance on currentCommunicationPoint: masters that advance time by repeated addition of
 * the step (fmpy.ssp) drift by round-off, so accept |t_host - t_fmu| <= max(1e-9 max(1, |t|),
 * 1e-6 h).  A skipped or repeated step differs by a whole step and is still refused. */
#define TIME_REL_TOL 1e-9
#define TIME_STEP_TOL 1e-6

typedef struct {
    PendulumModel m;
    fmi2CallbackFunctions cb;
    char *instanceName;
    fmi2Boolean loggingOn;
    fmi2Boolean logEvents, logError;
} Instance;

typedef struct {
    unsigned magic;
    unsigned size;
    PendulumModel m;
} SavedState;

static const char *const CATEGORIES[] = {"logEvents", "logStatusError"};

/* ------------------------------------------------------------------ logging */
static void vlog(Instance *inst, fmi2Status status, const char *category, const char *fmt, va_list ap)
{
    char buf[MSG_LEN], esc[2 * MSG_LEN];
    if (!inst || !inst->cb.logger) return;
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* the host treats the message as a printf format: escape '%' */
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof esc; i++) {
        if (buf[i] == '%') esc[j++] = '%';
        esc[j++] = buf[i];
    }
    esc[j] = 0;
    inst->cb.logger(inst->cb.componentEnvironment, inst->instanceName, status, category, esc);
}

static void log_event(Instance *inst, const char *fmt, ...)
{
    if (!inst->loggingOn || !inst->logEvents) return;
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2OK, "logEvents", fmt, ap);
    va_end(ap);
}

/* Errors are always reported (the logger is the only channel a host has for the cause). */
static fmi2Status fail(Instance *inst, int enter_error_mode, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2Error, "logStatusError", fmt, ap);
    va_end(ap);
    if (enter_error_mode) inst->m.mode = RP_MODE_ERROR;
    return fmi2Error;
}

#define CHECK_INSTANCE(c)                                                                                    \
    Instance *inst = (Instance *)(c);                                                                        \
    if (!inst) return fmi2Error

static const char *mode_name(int mode)
{
    switch (mode) {
    case RP_MODE_INSTANTIATED: return "instantiated";
    case RP_MODE_INIT: return "initialization mode";
    case RP_MODE_STEP: return "step mode";
    case RP_MODE_TERMINATED: return "terminated";
    default: return "error (call fmi2Reset or fmi2SetFMUstate)";
    }
}

/* ------------------------------------------------------------------ inquiry, creation */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    CHECK_INSTANCE(c);
    inst->loggingOn = loggingOn;
    if (nCategories == 0) {
        inst->logEvents = inst->logError = fmi2True;
        return fmi2OK;
    }
    inst->logEvents = inst->logError = fmi2False;
    for (size_t i = 0; i < nCategories; i++) {
        if (!categories || !categories[i]) return fail(inst, 0, "fmi2SetDebugLogging: category %zu is NULL", i);
        if (strcmp(categories[i], CATEGORIES[0]) == 0)
            inst->logEvents = fmi2True;
        else if (strcmp(categories[i], CATEGORIES[1]) == 0)
            inst->logError = fmi2True;
        else
            return fail(inst, 0, "fmi2SetDebugLogging: unknown log category '%s' (known: logEvents, "
                                 "logStatusError)", categories[i]);
    }
    return fmi2OK;
}

static void *alloc_mem(const fmi2CallbackFunctions *cb, size_t n)
{
    return cb && cb->allocateMemory ? cb->allocateMemory(1, n) : calloc(1, n);
}

static void free_mem(const fmi2CallbackFunctions *cb, void *p)
{
    if (!p) return;
    if (cb && cb->freeMemory)
        cb->freeMemory(p);
    else
        free(p);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)fmuResourceLocation;
    (void)visible;
    Instance tmp;
    memset(&tmp, 0, sizeof tmp);
    if (functions) tmp.cb = *functions;
    tmp.instanceName = (char *)(instanceName ? instanceName : "RotaryPendulum");
    if (!instanceName || !instanceName[0]) {
        fail(&tmp, 0, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        fail(&tmp, 0, "fmi2Instantiate: RotaryPendulum supports co-simulation only (fmuType %d)", (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, rp_guid) != 0) {
        fail(&tmp, 0, "fmi2Instantiate: GUID '%s' does not match this binary's '%s'", fmuGUID ? fmuGUID : "(null)",
             rp_guid);
        return NULL;
    }
    Instance *inst = (Instance *)alloc_mem(functions, sizeof(Instance));
    if (!inst) {
        fail(&tmp, 0, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(inst, 0, sizeof *inst);
    inst->cb = tmp.cb;
    size_t len = strlen(instanceName) + 1;
    inst->instanceName = (char *)alloc_mem(functions, len);
    if (!inst->instanceName) {
        free_mem(functions, inst);
        fail(&tmp, 0, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memcpy(inst->instanceName, instanceName, len);
    inst->loggingOn = loggingOn;
    inst->logEvents = inst->logError = fmi2True;
    pendulum_reset(&inst->m);
    log_event(inst, "fmi2Instantiate: %u variables, GUID %s", rp_n_variables, rp_guid);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    if (!inst) return;
    fmi2CallbackFunctions cb = inst->cb;
    free_mem(&cb, inst->instanceName);
    free_mem(&cb, inst);
}

/* ------------------------------------------------------------------ initialization */
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CHECK_INSTANCE(c);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (inst->m.mode != RP_MODE_INSTANTIATED)
        return fail(inst, 0, "fmi2SetupExperiment: not allowed in %s", mode_name(inst->m.mode));
    if (!isfinite(startTime)) return fail(inst, 0, "fmi2SetupExperiment: startTime %g is not finite", startTime);
    inst->m.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    if (inst->m.mode != RP_MODE_INSTANTIATED)
        return fail(inst, 0, "fmi2EnterInitializationMode: not allowed in %s", mode_name(inst->m.mode));
    inst->m.mode = RP_MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    char msg[MSG_LEN];
    if (inst->m.mode != RP_MODE_INIT)
        return fail(inst, 0, "fmi2ExitInitializationMode: not allowed in %s", mode_name(inst->m.mode));
    if (pendulum_validate_parameters(&inst->m, msg, sizeof msg) != 0)
        return fail(inst, 1, "fmi2ExitInitializationMode: %s", msg);
    pendulum_initialize(&inst->m, inst->m.time);
    inst->m.mode = RP_MODE_STEP;
    log_event(inst, "fmi2ExitInitializationMode: t = %g s, x0 = [%g, %g, %g, %g], a..f = %g %g %g %g %g %g",
              inst->m.time, inst->m.x[0], inst->m.x[1], inst->m.x[2], inst->m.x[3], inst->m.a, inst->m.b,
              inst->m.c, inst->m.d, inst->m.e, inst->m.f);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    CHECK_INSTANCE(c);
    if (inst->m.mode != RP_MODE_STEP)
        return fail(inst, 0, "fmi2Terminate: not allowed in %s", mode_name(inst->m.mode));
    inst->m.mode = RP_MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    CHECK_INSTANCE(c);
    pendulum_reset(&inst->m);
    log_event(inst, "fmi2Reset");
    return fmi2OK;
}

/* ------------------------------------------------------------------ get / set */
static const RPVariable *lookup(Instance *inst, const char *fn, fmi2ValueReference vr, RPType type)
{
    if (vr >= rp_n_variables) {
        fail(inst, 0, "%s: unknown value reference %u", fn, (unsigned)vr);
        return NULL;
    }
    const RPVariable *v = &rp_variables[vr];
    if (v->type != type) {
        fail(inst, 0, "%s: value reference %u ('%s') is not of this type", fn, (unsigned)vr, v->name);
        return NULL;
    }
    return v;
}

static void refresh(Instance *inst)
{
    if (inst->m.mode == RP_MODE_INSTANTIATED || inst->m.mode == RP_MODE_INIT) {
        char msg[MSG_LEN];
        if (pendulum_validate_parameters(&inst->m, msg, sizeof msg) == 0) pendulum_preview(&inst->m);
    }
}

static fmi2Status check_set(Instance *inst, const char *fn, const RPVariable *v)
{
    int mode = inst->m.mode;
    if (v->causality == RP_OUTPUT || v->causality == RP_CALCULATED)
        return fail(inst, 0, "%s: '%s' is %s and cannot be set", fn, v->name,
                    v->causality == RP_OUTPUT ? "an output" : "a calculated parameter");
    if (v->causality == RP_PARAMETER && mode != RP_MODE_INSTANTIATED && mode != RP_MODE_INIT)
        return fail(inst, 0, "%s: parameter '%s' is fixed; it can be set only before "
                             "fmi2ExitInitializationMode (now %s)", fn, v->name, mode_name(mode));
    if (mode == RP_MODE_TERMINATED || mode == RP_MODE_ERROR)
        return fail(inst, 0, "%s: not allowed in %s", fn, mode_name(mode));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2GetReal: NULL argument");
    refresh(inst);
    for (size_t i = 0; i < nvr; i++) {
        const RPVariable *v = lookup(inst, "fmi2GetReal", vr[i], RP_REAL);
        if (!v) return fmi2Error;
        value[i] = *(const double *)((const char *)&inst->m + v->offset);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2GetInteger: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const RPVariable *v = lookup(inst, "fmi2GetInteger", vr[i], RP_INTEGER);
        if (!v) return fmi2Error;
        value[i] = *(const int *)((const char *)&inst->m + v->offset);
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    CHECK_INSTANCE(c);
    (void)value;
    if (nvr == 0) return fmi2OK;
    return fail(inst, 0, "fmi2GetBoolean: the model has no Boolean variables (value reference %u)",
                vr ? (unsigned)vr[0] : 0u);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    CHECK_INSTANCE(c);
    (void)value;
    if (nvr == 0) return fmi2OK;
    return fail(inst, 0, "fmi2GetString: the model has no String variables (value reference %u)",
                vr ? (unsigned)vr[0] : 0u);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2SetReal: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const RPVariable *v = lookup(inst, "fmi2SetReal", vr[i], RP_REAL);
        if (!v || check_set(inst, "fmi2SetReal", v) != fmi2OK) return fmi2Error;
        *(double *)((char *)&inst->m + v->offset) = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2SetInteger: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const RPVariable *v = lookup(inst, "fmi2SetInteger", vr[i], RP_INTEGER);
        if (!v || check_set(inst, "fmi2SetInteger", v) != fmi2OK) return fmi2Error;
        *(int *)((char *)&inst->m + v->offset) = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    CHECK_INSTANCE(c);
    (void)value;
    if (nvr == 0) return fmi2OK;
    return fail(inst, 0, "fmi2SetBoolean: the model has no Boolean variables (value reference %u)",
                vr ? (unsigned)vr[0] : 0u);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    CHECK_INSTANCE(c);
    (void)value;
    if (nvr == 0) return fmi2OK;
    return fail(inst, 0, "fmi2SetString: the model has no String variables (value reference %u)",
                vr ? (unsigned)vr[0] : 0u);
}

/* ------------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    if (!FMUstate) return fail(inst, 0, "fmi2GetFMUstate: NULL argument");
    SavedState *s = (SavedState *)*FMUstate;
    if (!s) {
        s = (SavedState *)alloc_mem(&inst->cb, sizeof *s);
        if (!s) return fail(inst, 0, "fmi2GetFMUstate: out of memory");
    } else if (s->magic != STATE_MAGIC) {
        return fail(inst, 0, "fmi2GetFMUstate: the state to overwrite was not made by this FMU");
    }
    s->magic = STATE_MAGIC;
    s->size = (unsigned)sizeof(PendulumModel);
    s->m = inst->m;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    CHECK_INSTANCE(c);
    const SavedState *s = (const SavedState *)FMUstate;
    if (!s || s->magic != STATE_MAGIC || s->size != sizeof(PendulumModel))
        return fail(inst, 0, "fmi2SetFMUstate: not a state of this FMU");
    inst->m = s->m;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    if (!FMUstate || !*FMUstate) return fmi2OK;
    free_mem(&inst->cb, *FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    CHECK_INSTANCE(c);
    (void)FMUstate;
    if (!size) return fail(inst, 0, "fmi2SerializedFMUstateSize: NULL argument");
    *size = sizeof(SavedState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    CHECK_INSTANCE(c);
    const SavedState *s = (const SavedState *)FMUstate;
    if (!s || s->magic != STATE_MAGIC) return fail(inst, 0, "fmi2SerializeFMUstate: not a state of this FMU");
    if (!serializedState || size < sizeof *s)
        return fail(inst, 0, "fmi2SerializeFMUstate: buffer of %zu bytes, %zu needed", size, sizeof *s);
    memcpy(serializedState, s, sizeof *s);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    SavedState tmp;
    char msg[MSG_LEN];
    if (!serializedState || !FMUstate || size != sizeof tmp)
        return fail(inst, 0, "fmi2DeSerializeFMUstate: expected %zu bytes, got %zu", sizeof tmp, size);
    memcpy(&tmp, serializedState, sizeof tmp);
    if (tmp.magic != STATE_MAGIC || tmp.size != sizeof(PendulumModel))
        return fail(inst, 0, "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU build");
    if (tmp.m.mode < RP_MODE_INSTANTIATED || tmp.m.mode > RP_MODE_ERROR)
        return fail(inst, 0, "fmi2DeSerializeFMUstate: corrupt state (mode %d)", tmp.m.mode);
    if (pendulum_validate_state(&tmp.m, msg, sizeof msg) != 0)
        return fail(inst, 0, "fmi2DeSerializeFMUstate: the bytes are not a valid state: %s", msg);
    SavedState *s = (SavedState *)*FMUstate;
    if (!s) {
        s = (SavedState *)alloc_mem(&inst->cb, sizeof *s);
        if (!s) return fail(inst, 0, "fmi2DeSerializeFMUstate: out of memory");
    }
    *s = tmp;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    CHECK_INSTANCE(c);
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return fail(inst, 0, "fmi2GetDirectionalDerivative: not provided (providesDirectionalDerivative=false)");
}

/* ------------------------------------------------------------------ model exchange: not supported */
#define NOT_ME(fn) return fail((Instance *)c, 0, fn ": RotaryPendulum is a co-simulation FMU only")

fmi2Status fmi2EnterEventMode(fmi2Component c) { CHECK_INSTANCE(c); NOT_ME("fmi2EnterEventMode"); }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    CHECK_INSTANCE(c);
    (void)info;
    NOT_ME("fmi2NewDiscreteStates");
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { CHECK_INSTANCE(c); NOT_ME("fmi2EnterContinuousTimeMode"); }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    NOT_ME("fmi2CompletedIntegratorStep");
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    CHECK_INSTANCE(c);
    (void)time;
    NOT_ME("fmi2SetTime");
}
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    CHECK_INSTANCE(c);
    (void)x, (void)nx;
    NOT_ME("fmi2SetContinuousStates");
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    CHECK_INSTANCE(c);
    (void)derivatives, (void)nx;
    NOT_ME("fmi2GetDerivatives");
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    CHECK_INSTANCE(c);
    (void)eventIndicators, (void)ni;
    NOT_ME("fmi2GetEventIndicators");
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    CHECK_INSTANCE(c);
    (void)x, (void)nx;
    NOT_ME("fmi2GetContinuousStates");
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    CHECK_INSTANCE(c);
    (void)x_nominal, (void)nx;
    NOT_ME("fmi2GetNominalsOfContinuousStates");
}

/* ------------------------------------------------------------------ co-simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    CHECK_INSTANCE(c);
    (void)vr, (void)order, (void)value;
    if (nvr == 0) return fmi2OK;
    return fail(inst, 0, "fmi2SetRealInputDerivatives: inputs are held constant over a step "
                         "(canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    CHECK_INSTANCE(c);
    (void)vr, (void)order, (void)value;
    if (nvr == 0) return fmi2OK;
    return fail(inst, 0, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    char msg[MSG_LEN];
    PendulumModel *m = &inst->m;
    if (m->mode != RP_MODE_STEP) return fail(inst, 0, "fmi2DoStep: not allowed in %s", mode_name(m->mode));
    const double t = m->time, h = communicationStepSize;
    if (!(isfinite(h) && h > 0.0))
        return fail(inst, 0, "fmi2DoStep: communicationStepSize = %g s must be finite and > 0", h);
    double tol = TIME_REL_TOL * fmax(1.0, fabs(t));
    if (TIME_STEP_TOL * h > tol) tol = TIME_STEP_TOL * h;
    if (!(fabs(currentCommunicationPoint - t) <= tol))
        return fail(inst, 0, "fmi2DoStep: currentCommunicationPoint out of order: expected %.17g s (the FMU's "
                             "time), got %.17g s (tolerance %g s); steps must be consecutive",
                    t, currentCommunicationPoint, tol);
    if (pendulum_validate_parameters(m, msg, sizeof msg) != 0) return fail(inst, 1, "fmi2DoStep: %s", msg);
    if (pendulum_step(m, h, msg, sizeof msg) != 0) return fail(inst, 1, "fmi2DoStep: %s", msg);
    m->time = currentCommunicationPoint + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    CHECK_INSTANCE(c);
    return fail(inst, 0, "fmi2CancelStep: doStep never returns fmi2Pending");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    CHECK_INSTANCE(c);
    (void)value;
    return fail(inst, 0, "fmi2GetStatus: status kind %d not provided (doStep is synchronous)", (int)s);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    CHECK_INSTANCE(c);
    if (s == fmi2LastSuccessfulTime && value) {
        *value = inst->m.time;
        return fmi2OK;
    }
    return fail(inst, 0, "fmi2GetRealStatus: status kind %d not provided", (int)s);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    CHECK_INSTANCE(c);
    (void)value;
    return fail(inst, 0, "fmi2GetIntegerStatus: status kind %d not provided", (int)s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    CHECK_INSTANCE(c);
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fail(inst, 0, "fmi2GetBooleanStatus: status kind %d not provided", (int)s);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    CHECK_INSTANCE(c);
    (void)value;
    return fail(inst, 0, "fmi2GetStringStatus: status kind %d not provided", (int)s);
}
