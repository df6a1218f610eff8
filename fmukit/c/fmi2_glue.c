/* Generic FMI 2.0 co-simulation glue over an FKModel (fmukit.h): life cycle, get/set by value
 * reference, FMU state, logging.  Nothing in here names a model.  Value reference = index in the
 * model's variable table.  The FMI life-cycle state (mode, time) lives here, not in the model.
 * SPDX-License-Identifier: MIT
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmukit.h"

#ifndef FK_MODEL
#include "fk_model.h" /* generated per FMU: #define FK_MODEL <modelIdentifier>_model */
#endif
extern const FKModel FK_MODEL;
/* FK_MODEL with the GUID and start values of its start_file, once read (load_starts) */
static FKModel loaded_model;
static int starts_loaded;
#define MODEL (starts_loaded ? &loaded_model : &FK_MODEL)

#define MSG_LEN 1024
#define STATE_MAGIC 0x464B5354u /* "FKST" */

/* Tolerance on currentCommunicationPoint: masters that advance time by repeated addition of the
 * step (fmpy.ssp) drift by round-off, so accept |t_host - t_fmu| <= max(1e-9 max(1, |t|), 1e-6 h):
 * relative to the time, so it holds at any start time.  A skipped or repeated step differs by a
 * whole step and is refused. */
#define TIME_REL_TOL 1e-9
#define TIME_STEP_TOL 1e-6

typedef struct {
    fmi2CallbackFunctions cb;
    char *instanceName;
    fmi2Boolean loggingOn, logEvents, logError;
    int mode; /* FKMode */
    double time;
    char *resource_dir;
    char *m; /* the model struct, MODEL->size bytes */
    int validated; /* the parameters passed validate() and none was set since (doStep checks them once) */
} Instance;

#define STATE_VERSION 2
#define STATE_GUID_MAX 64

/* A saved (and serialized) FMU state: this header, then the model's state bytes.  The checksum
 * (64-bit FNV-1a) covers every byte after it, so a truncated or altered blob, or a state pointer
 * whose memory was overwritten, is refused before any field is read as a value. */
typedef struct {
    uint32_t magic;
    uint32_t size;     /* bytes of the model's state */
    uint64_t checksum; /* FNV-1a 64 of the bytes from `version` to the end of the state */
    int32_t version;   /* STATE_VERSION */
    int32_t mode;      /* the FKMode it was saved in */
    double time;
    char guid[STATE_GUID_MAX]; /* the GUID of the FMU that saved it (a variant has its own) */
    /* followed by the state bytes */
} StateHeader;
#define CHECKED_FROM offsetof(StateHeader, version)

static const char *const CATEGORIES[] = {"logEvents", "logStatusError"};

#define FIELD(m, off, T) (*(T *)((char *)(m) + (off)))

/* ------------------------------------------------------------------ logging */
static void vlog(const Instance *inst, fmi2Status status, const char *category, const char *fmt, va_list ap)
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

static void log_event(const Instance *inst, const char *fmt, ...)
{
    if (!inst->loggingOn || !inst->logEvents) return;
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2OK, "logEvents", fmt, ap);
    va_end(ap);
}

/* A model's warning (a controller's fault): always reported, as errors are. */
static void warn(const Instance *inst, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2Warning, "logEvents", fmt, ap);
    va_end(ap);
}

/* Errors are always reported (the logger is the only channel a host has for the cause). */
static fmi2Status fail(Instance *inst, int enter_error_mode, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2Error, "logStatusError", fmt, ap);
    va_end(ap);
    if (enter_error_mode) inst->mode = FK_MODE_ERROR;
    return fmi2Error;
}

#define CHECK_INSTANCE(c)                                                                                    \
    Instance *inst = (Instance *)(c);                                                                        \
    if (!inst) return fmi2Error

static const char *mode_name(int mode)
{
    switch (mode) {
    case FK_MODE_INSTANTIATED: return "instantiated";
    case FK_MODE_INIT: return "initialization mode";
    case FK_MODE_STEP: return "step mode";
    case FK_MODE_TERMINATED: return "terminated";
    default: return "error (call fmi2Reset or fmi2SetFMUstate)";
    }
}

/* ------------------------------------------------------------------ memory */
static void *alloc_mem(const fmi2CallbackFunctions *cb, size_t n)
{
    void *p = cb && cb->allocateMemory ? cb->allocateMemory(1, n) : calloc(1, n);
    if (p) memset(p, 0, n);
    return p;
}

static void free_mem(const fmi2CallbackFunctions *cb, void *p)
{
    if (!p) return;
    if (cb && cb->freeMemory)
        cb->freeMemory(p);
    else
        free(p);
}

/* ------------------------------------------------------------------ start values, ranges */
static void set_start_values(char *m)
{
    for (unsigned i = 0; i < MODEL->n_variables; i++) {
        const FKVariable *v = &MODEL->variables[i];
        if (v->type == FK_REAL)
            FIELD(m, v->offset, double) = v->start;
        else if (v->type == FK_INTEGER)
            FIELD(m, v->offset, int) = (int)v->start;
        else
            snprintf(&FIELD(m, v->offset, char), FK_STRING_MAX, "%s", v->start_s ? v->start_s : "");
    }
    if (MODEL->reset) MODEL->reset(m);
}

/* 0 if every parameter is in its range and the model's own checks pass, else -1 and a message. */
static int validate(const char *m, char *msg, size_t n)
{
    char range[64];
    for (unsigned i = 0; i < MODEL->n_variables; i++) {
        const FKVariable *v = &MODEL->variables[i];
        if (v->causality != FK_PARAMETER || v->type == FK_STRING) continue;
        double value = v->type == FK_REAL ? FIELD(m, v->offset, double) : (double)FIELD(m, v->offset, int);
        if (!fk_in_range(value, v->lo, v->hi, v->lo_incl, v->hi_incl)) {
            fk_range_text(range, sizeof range, v->lo, v->hi, v->lo_incl, v->hi_incl);
            snprintf(msg, n, "parameter '%s' = %.17g %s is outside its allowed range %s", v->name, value,
                     v->unit, range);
            return -1;
        }
    }
    return MODEL->validate ? MODEL->validate(m, msg, n) : 0;
}

/* ------------------------------------------------------------------ resource location */
static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* fmuResourceLocation (a file: URI, RFC 8089) -> a local path with %XX decoded; NULL if not a file URI. */
static char *resource_path(const fmi2CallbackFunctions *cb, const char *uri)
{
    if (!uri || strncmp(uri, "file:", 5) != 0) return NULL;
    const char *p = uri + 5;
    if (strncmp(p, "///", 3) == 0)
        p += 2;
    else if (strncmp(p, "//localhost/", 12) == 0)
        p += 11;
    else if (p[0] == '/' && p[1] == '/')
        return NULL; /* a remote host */
    size_t len = strlen(p);
    char *out = (char *)alloc_mem(cb, len + 1);
    if (!out) return NULL;
    size_t j = 0;
    for (size_t i = 0; i < len; i++) {
        int hi, lo;
        if (p[i] == '%' && i + 2 < len + 1 && (hi = hexval(p[i + 1])) >= 0 && (lo = hexval(p[i + 2])) >= 0) {
            out[j++] = (char)(hi * 16 + lo);
            i += 2;
        } else {
            out[j++] = p[i];
        }
    }
    out[j] = 0;
#ifdef _WIN32
    /* file:///C:/dir is the path C:/dir (RFC 8089 appendix E.2) */
    if (j >= 3 && out[0] == '/' && out[2] == ':') {
        memmove(out, out + 1, j);
        j--;
    }
#endif
    while (j > 1 && out[j - 1] == '/') out[--j] = 0;
    return out;
}

/* resource_path's answer, kept in *out for the instance (NULL: none). */
static const char *resource_dir_of(const fmi2CallbackFunctions *cb, const char *uri, char **out)
{
    *out = resource_path(cb, uri);
    return *out;
}

/* ------------------------------------------------------------------ start values from resources/
 * A model with a start_file takes its GUID and start values from resources/<start_file> (written by
 * fmukit/starts.py), so one compiled binary serves every variant of its table.  Layout, little-endian:
 * "FKSTART1", u32 number of variables, u16 length + GUID, then per variable: u8 type (FKType), u16
 * length + name, and the start value (Real, Integer: 8-byte IEEE double; String: u16 length + bytes).
 * The names and types must be the compiled table's.  A binary image serves one GUID per process. */
typedef struct {
    const unsigned char *p, *end;
} Reader;

static int take(Reader *r, size_t n, const unsigned char **out)
{
    if ((size_t)(r->end - r->p) < n) return -1;
    *out = r->p;
    r->p += n;
    return 0;
}

static int take_uint(Reader *r, size_t n, uint64_t *v)
{
    const unsigned char *b;
    if (take(r, n, &b) != 0) return -1;
    *v = 0;
    for (size_t i = n; i-- > 0;) *v = (*v << 8) | b[i];
    return 0;
}

static int take_text(Reader *r, const unsigned char **s, size_t *len)
{
    uint64_t n;
    if (take_uint(r, 2, &n) != 0 || take(r, (size_t)n, s) != 0) return -1;
    *len = (size_t)n;
    return 0;
}

static unsigned char *read_file(const char *path, size_t *size)
{
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    unsigned char *buf = NULL;
    long n = -1;
    if (fseek(f, 0, SEEK_END) == 0 && (n = ftell(f)) >= 0 && n <= (1L << 24) && fseek(f, 0, SEEK_SET) == 0) {
        buf = (unsigned char *)malloc((size_t)n + 1);
        if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
            free(buf);
            buf = NULL;
        }
    }
    fclose(f);
    *size = n < 0 ? 0 : (size_t)n;
    return buf;
}

/* The table of `buf` (a start file) into vars (a copy of the compiled table) and *guid (both allocated
 * by the caller's free()), or -1 with the cause in msg. */
static int parse_starts(const unsigned char *buf, size_t size, FKVariable *vars, char **guid, char *msg, size_t n)
{
    const char *file = FK_MODEL.start_file;
    Reader r = {buf, buf + size};
    const unsigned char *b, *s;
    uint64_t count = 0, type = 0;
    size_t len;
    if (take(&r, 8, &b) != 0 || memcmp(b, "FKSTART1", 8) != 0) {
        snprintf(msg, n, "resources/%s is not a start-value table (no FKSTART1 header)", file);
        return -1;
    }
    if (take_uint(&r, 4, &count) != 0 || count != FK_MODEL.n_variables) {
        snprintf(msg, n, "resources/%s has %llu variables, this binary's table %u (another build of %s)", file,
                 (unsigned long long)count, FK_MODEL.n_variables, FK_MODEL.identifier);
        return -1;
    }
    if (take_text(&r, &s, &len) != 0 || len == 0 || len >= STATE_GUID_MAX) {
        snprintf(msg, n, "resources/%s: no GUID (or one longer than %d bytes)", file, STATE_GUID_MAX - 1);
        return -1;
    }
    *guid = (char *)malloc(len + 1);
    char *strings = NULL;
    if (!*guid) return snprintf(msg, n, "out of memory"), -1;
    memcpy(*guid, s, len);
    (*guid)[len] = 0;
    for (unsigned i = 0; i < FK_MODEL.n_variables; i++) {
        FKVariable *v = &vars[i];
        if (take_uint(&r, 1, &type) != 0 || take_text(&r, &s, &len) != 0) break;
        if ((int)type != (int)v->type || strlen(v->name) != len || memcmp(v->name, s, len) != 0) {
            snprintf(msg, n, "resources/%s: variable %u is '%.*s' (%s) there, '%s' in this binary (another "
                     "build of %s)", file, i, (int)len, (const char *)s, type == FK_REAL ? "Real" :
                     type == FK_INTEGER ? "Integer" : "String", v->name, FK_MODEL.identifier);
            return -1;
        }
        if (v->type == FK_STRING) {
            if (take_text(&r, &s, &len) != 0 || len >= FK_STRING_MAX || !(strings = (char *)malloc(len + 1))) break;
            memcpy(strings, s, len);
            strings[len] = 0;
            v->start_s = strings; /* kept for the process's life, as the table */
        } else {
            uint64_t bits;
            if (take_uint(&r, 8, &bits) != 0) break;
            memcpy(&v->start, &bits, sizeof v->start);
        }
        if (i + 1 == FK_MODEL.n_variables && r.p == r.end) return 0;
    }
    if (FK_MODEL.n_variables == 0 && r.p == r.end) return 0;
    snprintf(msg, n, "resources/%s is truncated or has trailing bytes", file);
    return -1;
}

/* Read the start file once per process (0, nothing to do without one); -1 with the cause in msg. */
static int load_starts(const char *resource_dir, char *msg, size_t n)
{
    if (!FK_MODEL.start_file) return 0;
    if (!resource_dir) {
        snprintf(msg, n, "fmuResourceLocation must be a file: URI of the FMU's resources folder (it holds %s)",
                 FK_MODEL.start_file);
        return -1;
    }
    size_t plen = strlen(resource_dir) + strlen(FK_MODEL.start_file) + 2, size = 0;
    char *path = (char *)malloc(plen);
    if (!path) return snprintf(msg, n, "out of memory"), -1;
    snprintf(path, plen, "%s/%s", resource_dir, FK_MODEL.start_file);
    unsigned char *buf = read_file(path, &size);
    free(path);
    if (!buf) {
        snprintf(msg, n, "cannot read resources/%s from %s", FK_MODEL.start_file, resource_dir);
        return -1;
    }
    FKVariable *vars = (FKVariable *)malloc(sizeof(FKVariable) * (FK_MODEL.n_variables ? FK_MODEL.n_variables : 1));
    char *guid = NULL;
    int rc = -1;
    if (!vars) {
        snprintf(msg, n, "out of memory");
    } else {
        memcpy(vars, FK_MODEL.variables, sizeof(FKVariable) * FK_MODEL.n_variables);
        rc = parse_starts(buf, size, vars, &guid, msg, n);
    }
    free(buf);
    if (rc == 0 && starts_loaded) {
        if (strcmp(guid, loaded_model.guid) != 0) {
            snprintf(msg, n, "resources/%s is of the FMU with GUID '%s', while this binary already serves the one "
                     "with GUID '%s' in this process (load each variant from its own folder)", FK_MODEL.start_file,
                     guid, loaded_model.guid);
            rc = -1;
        }
        rc = rc == 0 ? 1 : rc; /* the same table again: keep the loaded one */
    }
    if (rc != 0) { /* a discarded table (an error, or a reload): its own start strings freed with it */
        if (vars)
            for (unsigned i = 0; i < FK_MODEL.n_variables; i++)
                if (vars[i].start_s != FK_MODEL.variables[i].start_s) free((char *)vars[i].start_s);
        free(vars);
        free(guid);
        return rc < 0 ? -1 : 0;
    }
    loaded_model = FK_MODEL;
    loaded_model.guid = guid;
    loaded_model.variables = vars;
    starts_loaded = 1;
    return 0;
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

static void free_instance(Instance *inst)
{
    fmi2CallbackFunctions cb = inst->cb;
    if (inst->m && MODEL->free_instance) MODEL->free_instance(inst->m);
    free_mem(&cb, inst->m);
    free_mem(&cb, inst->resource_dir);
    free_mem(&cb, inst->instanceName);
    free_mem(&cb, inst);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)visible;
    Instance tmp;
    char msg[MSG_LEN];
    char *rdir = NULL;
    memset(&tmp, 0, sizeof tmp);
    if (functions) tmp.cb = *functions;
    tmp.instanceName = (char *)(instanceName && instanceName[0] ? instanceName : MODEL->identifier);
    if (!instanceName || !instanceName[0]) {
        fail(&tmp, 0, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        fail(&tmp, 0, "fmi2Instantiate: %s supports co-simulation only (fmuType %d)", MODEL->identifier,
             (int)fmuType);
        return NULL;
    }
    if (load_starts(resource_dir_of(functions, fmuResourceLocation, &rdir), msg, sizeof msg) != 0) {
        free_mem(functions, rdir);
        fail(&tmp, 0, "fmi2Instantiate: %s (fmuResourceLocation '%s')", msg,
             fmuResourceLocation ? fmuResourceLocation : "(null)");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL->guid) != 0) {
        free_mem(functions, rdir);
        fail(&tmp, 0, "fmi2Instantiate: GUID '%s' does not match this FMU's '%s'%s", fmuGUID ? fmuGUID : "(null)",
             MODEL->guid, FK_MODEL.start_file ? " (of its resources)" : " (of its binary)");
        return NULL;
    }
    Instance *inst = (Instance *)alloc_mem(functions, sizeof(Instance));
    if (!inst) {
        free_mem(functions, rdir);
        fail(&tmp, 0, "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->cb = tmp.cb;
    inst->resource_dir = rdir;
    size_t len = strlen(instanceName) + 1;
    inst->instanceName = (char *)alloc_mem(functions, len);
    inst->m = (char *)alloc_mem(functions, MODEL->size);
    if (!inst->instanceName || !inst->m) {
        free_instance(inst);
        fail(&tmp, 0, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memcpy(inst->instanceName, instanceName, len);
    inst->loggingOn = loggingOn;
    inst->logEvents = inst->logError = fmi2True;
    inst->mode = FK_MODE_INSTANTIATED;
    set_start_values(inst->m);
    if (MODEL->instantiate && MODEL->instantiate(inst->m, inst->resource_dir, msg, sizeof msg) != 0) {
        fail(inst, 0, "fmi2Instantiate: %s (fmuResourceLocation '%s')", msg,
             fmuResourceLocation ? fmuResourceLocation : "(null)");
        free_instance(inst);
        return NULL;
    }
    log_event(inst, "fmi2Instantiate: %u variables, GUID %s", MODEL->n_variables, MODEL->guid);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (c) free_instance((Instance *)c);
}

/* ------------------------------------------------------------------ initialization */
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CHECK_INSTANCE(c);
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (inst->mode != FK_MODE_INSTANTIATED)
        return fail(inst, 0, "fmi2SetupExperiment: not allowed in %s", mode_name(inst->mode));
    if (!isfinite(startTime)) return fail(inst, 0, "fmi2SetupExperiment: startTime %g is not finite", startTime);
    inst->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    if (inst->mode != FK_MODE_INSTANTIATED)
        return fail(inst, 0, "fmi2EnterInitializationMode: not allowed in %s", mode_name(inst->mode));
    inst->mode = FK_MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    CHECK_INSTANCE(c);
    char msg[MSG_LEN];
    if (inst->mode != FK_MODE_INIT)
        return fail(inst, 0, "fmi2ExitInitializationMode: not allowed in %s", mode_name(inst->mode));
    if (validate(inst->m, msg, sizeof msg) != 0) return fail(inst, 1, "fmi2ExitInitializationMode: %s", msg);
    if (MODEL->initialize && MODEL->initialize(inst->m, inst->time, msg, sizeof msg) != 0)
        return fail(inst, 1, "fmi2ExitInitializationMode: %s", msg);
    inst->validated = 1;
    inst->mode = FK_MODE_STEP;
    log_event(inst, "fmi2ExitInitializationMode: t = %g s", inst->time);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    CHECK_INSTANCE(c);
    if (inst->mode != FK_MODE_STEP)
        return fail(inst, 0, "fmi2Terminate: not allowed in %s", mode_name(inst->mode));
    inst->mode = FK_MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    CHECK_INSTANCE(c);
    set_start_values(inst->m);
    inst->validated = 0;
    inst->mode = FK_MODE_INSTANTIATED;
    inst->time = 0.0;
    log_event(inst, "fmi2Reset");
    return fmi2OK;
}

/* ------------------------------------------------------------------ get / set */
static const char *type_name(FKType t) { return t == FK_REAL ? "Real" : t == FK_INTEGER ? "Integer" : "String"; }

static const FKVariable *lookup(Instance *inst, const char *fn, fmi2ValueReference vr, FKType type)
{
    if (vr >= MODEL->n_variables) {
        fail(inst, 0, "%s: unknown value reference %u", fn, (unsigned)vr);
        return NULL;
    }
    const FKVariable *v = &MODEL->variables[vr];
    if (v->type != type) {
        fail(inst, 0, "%s: value reference %u ('%s') is not of this type (it is %s)", fn, (unsigned)vr, v->name,
             type_name(v->type));
        return NULL;
    }
    return v;
}

static void refresh(Instance *inst)
{
    if ((inst->mode == FK_MODE_INSTANTIATED || inst->mode == FK_MODE_INIT) && MODEL->preview) {
        char msg[MSG_LEN];
        if (validate(inst->m, msg, sizeof msg) == 0) MODEL->preview(inst->m);
    }
}

static fmi2Status check_set(Instance *inst, const char *fn, const FKVariable *v)
{
    int mode = inst->mode;
    /* a structural value is a calculatedParameter (tools show it read-only); setting the value it was
       built with is accepted (a master that sets every value of a variant), another one is refused by
       the setter with the variant command */
    if (v->causality == FK_OUTPUT || (v->causality == FK_CALCULATED && !v->structural))
        return fail(inst, 0, "%s: '%s' is %s and cannot be set", fn, v->name,
                    v->causality == FK_OUTPUT ? "an output" : "a calculated parameter");
    if (mode == FK_MODE_TERMINATED || mode == FK_MODE_ERROR)
        return fail(inst, 0, "%s: not allowed in %s", fn, mode_name(mode));
    if (v->causality == FK_PARAMETER && v->variability == FK_FIXED && mode != FK_MODE_INSTANTIATED &&
        mode != FK_MODE_INIT)
        return fail(inst, 0, "%s: parameter '%s' is fixed; it can be set only before "
                             "fmi2ExitInitializationMode (now %s)", fn, v->name, mode_name(mode));
    if (v->causality == FK_PARAMETER) inst->validated = 0; /* the next doStep validates again */
    return fmi2OK;
}

static fmi2Status structural(Instance *inst, const char *fn, const FKVariable *v, const char *value_text)
{
    return fail(inst, 0, "%s: '%s' is structural, fixed when this FMU was built (%s); setting it to %s would "
                         "change nothing: build a variant (cosim build --set controller.%s=...)",
                fn, v->name, v->start_s ? v->start_s : "see its start value", value_text, v->name);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2GetReal: NULL argument");
    refresh(inst);
    for (size_t i = 0; i < nvr; i++) {
        const FKVariable *v = lookup(inst, "fmi2GetReal", vr[i], FK_REAL);
        if (!v) return fmi2Error;
        value[i] = FIELD(inst->m, v->offset, double);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2GetInteger: NULL argument");
    refresh(inst);
    for (size_t i = 0; i < nvr; i++) {
        const FKVariable *v = lookup(inst, "fmi2GetInteger", vr[i], FK_INTEGER);
        if (!v) return fmi2Error;
        value[i] = FIELD(inst->m, v->offset, int);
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
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2GetString: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const FKVariable *v = lookup(inst, "fmi2GetString", vr[i], FK_STRING);
        if (!v) return fmi2Error;
        value[i] = &FIELD(inst->m, v->offset, char);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2SetReal: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const FKVariable *v = lookup(inst, "fmi2SetReal", vr[i], FK_REAL);
        if (!v || check_set(inst, "fmi2SetReal", v) != fmi2OK) return fmi2Error;
        if (v->structural && !(value[i] == v->start)) {
            char text[40];
            snprintf(text, sizeof text, "%.17g", value[i]);
            return structural(inst, "fmi2SetReal", v, text);
        }
        FIELD(inst->m, v->offset, double) = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2SetInteger: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const FKVariable *v = lookup(inst, "fmi2SetInteger", vr[i], FK_INTEGER);
        if (!v || check_set(inst, "fmi2SetInteger", v) != fmi2OK) return fmi2Error;
        if (v->structural && value[i] != (int)v->start) {
            char text[24];
            snprintf(text, sizeof text, "%d", (int)value[i]);
            return structural(inst, "fmi2SetInteger", v, text);
        }
        FIELD(inst->m, v->offset, int) = value[i];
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

/* RFC 3629 UTF-8, no overlong forms, no surrogates */
static int valid_utf8(const unsigned char *s)
{
    while (*s) {
        unsigned c = *s, n = c < 0x80 ? 0 : (c >> 5) == 6 ? 1 : (c >> 4) == 14 ? 2 : (c >> 3) == 30 ? 3 : 4;
        if (n == 4) return 0;
        unsigned cp = n == 0 ? c : n == 1 ? c & 0x1F : n == 2 ? c & 0x0F : c & 0x07;
        for (unsigned k = 1; k <= n; k++) {
            if ((s[k] & 0xC0) != 0x80) return 0;
            cp = (cp << 6) | (s[k] & 0x3F);
        }
        if ((n == 1 && cp < 0x80) || (n == 2 && cp < 0x800) || (n == 3 && cp < 0x10000) || cp > 0x10FFFF ||
            (cp >= 0xD800 && cp <= 0xDFFF))
            return 0;
        s += n + 1;
    }
    return 1;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    CHECK_INSTANCE(c);
    if (nvr > 0 && (!vr || !value)) return fail(inst, 0, "fmi2SetString: NULL argument");
    for (size_t i = 0; i < nvr; i++) {
        const FKVariable *v = lookup(inst, "fmi2SetString", vr[i], FK_STRING);
        if (!v || check_set(inst, "fmi2SetString", v) != fmi2OK) return fmi2Error;
        if (!value[i]) return fail(inst, 0, "fmi2SetString: '%s': NULL string", v->name);
        if (!valid_utf8((const unsigned char *)value[i]))
            return fail(inst, 0, "fmi2SetString: '%s': the value is not valid UTF-8", v->name);
        if (strlen(value[i]) >= FK_STRING_MAX)
            return fail(inst, 0, "fmi2SetString: '%s': longer than %d bytes", v->name, FK_STRING_MAX - 1);
        if (v->structural && strcmp(value[i], v->start_s ? v->start_s : "") != 0) {
            char text[FK_STRING_MAX + 2];
            snprintf(text, sizeof text, "'%s'", value[i]);
            return structural(inst, "fmi2SetString", v, text);
        }
        snprintf(&FIELD(inst->m, v->offset, char), FK_STRING_MAX, "%s", value[i]);
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU state */
static size_t state_bytes(void) { return MODEL->size - MODEL->state_offset; }
static size_t saved_size(void) { return sizeof(StateHeader) + state_bytes(); }

static uint64_t fnv1a64(const void *bytes, size_t n)
{
    const unsigned char *p = (const unsigned char *)bytes;
    uint64_t h = 0xcbf29ce484222325u;
    for (size_t i = 0; i < n; i++) h = (h ^ p[i]) * 0x100000001b3u;
    return h;
}

static uint64_t checksum_of(const StateHeader *s)
{
    return fnv1a64((const char *)s + CHECKED_FROM, saved_size() - CHECKED_FROM);
}

static void save(const Instance *inst, StateHeader *s)
{
    memset(s, 0, sizeof *s);
    s->magic = STATE_MAGIC;
    s->size = (uint32_t)state_bytes();
    s->version = STATE_VERSION;
    s->mode = inst->mode;
    s->time = inst->time;
    snprintf(s->guid, sizeof s->guid, "%s", MODEL->guid);
    memcpy((char *)(s + 1), inst->m + MODEL->state_offset, state_bytes());
    s->checksum = checksum_of(s);
}

/* The header and the generic fields: structural values as built, strings terminated UTF-8. */
static int check_header(const StateHeader *s, char *msg, size_t n)
{
    if (s->magic != STATE_MAGIC || s->size != state_bytes()) {
        snprintf(msg, n, "'size': not a state of this FMU build (%u bytes of model state, this build has %zu)",
                 s->magic == STATE_MAGIC ? (unsigned)s->size : 0u, state_bytes());
        return -1;
    }
    uint64_t sum = checksum_of(s);
    if (sum != s->checksum) {
        snprintf(msg, n, "'checksum' 0x%016llx does not match the bytes (0x%016llx): the state is truncated or "
                 "altered", (unsigned long long)s->checksum, (unsigned long long)sum);
        return -1;
    }
    if (s->version != STATE_VERSION) {
        snprintf(msg, n, "'version' %d: this build reads version %d", (int)s->version, STATE_VERSION);
        return -1;
    }
    if (strncmp(s->guid, MODEL->guid, sizeof s->guid) != 0) {
        snprintf(msg, n, "'guid': saved by the FMU with GUID '%.*s', this instance's is '%s' (another build or "
                 "variant)", (int)(sizeof s->guid - 1), s->guid, MODEL->guid);
        return -1;
    }
    if (s->mode < FK_MODE_INSTANTIATED || s->mode > FK_MODE_ERROR) {
        snprintf(msg, n, "'mode' %d is not an FMI life-cycle state", (int)s->mode);
        return -1;
    }
    if (!isfinite(s->time)) {
        snprintf(msg, n, "'time' = %g s is not finite", s->time);
        return -1;
    }
    return 0;
}

static int check_variables(const char *m, char *msg, size_t n)
{
    for (unsigned i = 0; i < MODEL->n_variables; i++) {
        const FKVariable *v = &MODEL->variables[i];
        const char *field = &FIELD(m, v->offset, char);
        if (v->type == FK_STRING) {
            if (!memchr(field, 0, FK_STRING_MAX) || !valid_utf8((const unsigned char *)field)) {
                snprintf(msg, n, "'%s': not a NUL-terminated UTF-8 string of at most %d bytes", v->name,
                         FK_STRING_MAX - 1);
                return -1;
            }
            if (v->structural && strcmp(field, v->start_s ? v->start_s : "") != 0) {
                snprintf(msg, n, "'%s' = '%s': structural, this build has '%s'", v->name, field,
                         v->start_s ? v->start_s : "");
                return -1;
            }
        } else if (v->structural) {
            double value = v->type == FK_REAL ? FIELD(m, v->offset, double) : (double)FIELD(m, v->offset, int);
            if (!(value == v->start)) {
                snprintf(msg, n, "'%s' = %.17g: structural, this build has %.17g", v->name, value, v->start);
                return -1;
            }
        }
    }
    return 0;
}

/* Is ``s`` a consistent state of this FMU?  The model checks its part on a scratch copy, so the
 * instance keeps its state whatever the answer. */
static int check_saved(Instance *inst, const StateHeader *s, char *msg, size_t n)
{
    if (check_header(s, msg, n) != 0) return -1;
    char *scratch = (char *)alloc_mem(&inst->cb, MODEL->size);
    if (!scratch) {
        snprintf(msg, n, "out of memory");
        return -1;
    }
    memcpy(scratch, inst->m, MODEL->state_offset);
    memcpy(scratch + MODEL->state_offset, (const char *)(s + 1), state_bytes());
    int ok = check_variables(scratch, msg, n);
    if (ok == 0 && (s->mode == FK_MODE_STEP || s->mode == FK_MODE_TERMINATED) && validate(scratch, msg, n) != 0)
        ok = -1;
    if (ok == 0 && MODEL->check_state && MODEL->check_state(scratch, s->mode, msg, n) != 0) ok = -1;
    free_mem(&inst->cb, scratch);
    return ok;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    if (!FMUstate) return fail(inst, 0, "fmi2GetFMUstate: NULL argument");
    StateHeader *s = (StateHeader *)*FMUstate;
    if (!s) {
        s = (StateHeader *)alloc_mem(&inst->cb, saved_size());
        if (!s) return fail(inst, 0, "fmi2GetFMUstate: out of memory");
    } else if (s->magic != STATE_MAGIC || s->size != state_bytes()) {
        return fail(inst, 0, "fmi2GetFMUstate: the state to overwrite was not made by this FMU");
    }
    save(inst, s);
    *FMUstate = s;
    return fmi2OK;
}

/* Allowed in every mode, the error mode included: FMI 2.0 recovers an instance through it. */
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    CHECK_INSTANCE(c);
    char msg[MSG_LEN];
    const StateHeader *s = (const StateHeader *)FMUstate;
    if (!s) return fail(inst, 0, "fmi2SetFMUstate: NULL state");
    if (check_saved(inst, s, msg, sizeof msg) != 0)
        return fail(inst, 0, "fmi2SetFMUstate: state refused: %s; the instance keeps its state", msg);
    memcpy(inst->m + MODEL->state_offset, (const char *)(s + 1), state_bytes());
    inst->validated = 0;
    inst->mode = s->mode;
    inst->time = s->time;
    if (MODEL->restored && MODEL->restored(inst->m, s->mode, msg, sizeof msg) != 0)
        return fail(inst, 1, "fmi2SetFMUstate: %s", msg);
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
    *size = saved_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    CHECK_INSTANCE(c);
    const StateHeader *s = (const StateHeader *)FMUstate;
    if (!s || s->magic != STATE_MAGIC || s->size != state_bytes())
        return fail(inst, 0, "fmi2SerializeFMUstate: not a state of this FMU");
    if (!serializedState || size < saved_size())
        return fail(inst, 0, "fmi2SerializeFMUstate: buffer of %zu bytes, %zu needed", size, saved_size());
    memcpy(serializedState, s, saved_size());
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    CHECK_INSTANCE(c);
    char msg[MSG_LEN];
    if (!serializedState || !FMUstate || size != saved_size())
        return fail(inst, 0, "fmi2DeSerializeFMUstate: state refused: 'size': expected %zu bytes, got %zu (truncated, "
                             "or another FMU's)", saved_size(), size);
    StateHeader *tmp = (StateHeader *)alloc_mem(&inst->cb, saved_size());
    if (!tmp) return fail(inst, 0, "fmi2DeSerializeFMUstate: out of memory");
    memcpy(tmp, serializedState, saved_size());
    if (check_saved(inst, tmp, msg, sizeof msg) != 0) {
        free_mem(&inst->cb, tmp);
        return fail(inst, 0, "fmi2DeSerializeFMUstate: state refused: %s", msg);
    }
    if (*FMUstate) {
        memcpy(*FMUstate, tmp, saved_size());
        free_mem(&inst->cb, tmp);
    } else {
        *FMUstate = tmp;
    }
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
#define NOT_ME(fn) return fail(inst, 0, fn ": %s is a co-simulation FMU only", MODEL->identifier)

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
    if (inst->mode != FK_MODE_STEP) return fail(inst, 0, "fmi2DoStep: not allowed in %s", mode_name(inst->mode));
    const double t = inst->time, h = communicationStepSize;
    if (!(isfinite(h) && h > 0.0))
        return fail(inst, 0, "fmi2DoStep: communicationStepSize = %g s must be finite and > 0", h);
    if (!isfinite(currentCommunicationPoint))
        return fail(inst, 0, "fmi2DoStep: currentCommunicationPoint = %g s is not finite", currentCommunicationPoint);
    double tol = TIME_REL_TOL * fmax(1.0, fabs(t));
    if (TIME_STEP_TOL * h > tol) tol = TIME_STEP_TOL * h;
    if (!(fabs(currentCommunicationPoint - t) <= tol))
        return fail(inst, 0, "fmi2DoStep: currentCommunicationPoint out of order: expected %.17g s (the FMU's "
                             "time), got %.17g s (tolerance %g s); steps must be consecutive",
                    t, currentCommunicationPoint, tol);
    if (!inst->validated) {
        if (validate(inst->m, msg, sizeof msg) != 0) return fail(inst, 1, "fmi2DoStep: %s", msg);
        inst->validated = 1;
    }
    msg[0] = 0;
    if (MODEL->step(inst->m, currentCommunicationPoint, h, msg, sizeof msg) != 0)
        return fail(inst, 1, "fmi2DoStep: %s", msg);
    if (msg[0]) warn(inst, "fmi2DoStep: %s", msg);
    inst->time = currentCommunicationPoint + h;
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
        *value = inst->time;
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
