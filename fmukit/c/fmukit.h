/* fmukit: a generic FMI 2.0 co-simulation glue (fmi2_glue.c) over a model described by a variable
 * table and a few hooks, in the manner of the Modelica Reference-FMUs.  A model is one C file that
 * defines its struct, its hooks and an FKModel; its variable table is generated from the Python
 * table (fmukit/variables.py), which also writes modelDescription.xml, so the two cannot drift.
 *
 * Compile the glue once per model with -DFK_MODEL=<the model's FKModel> and, to link several FMUs
 * into one binary, -DFMI2_FUNCTION_PREFIX=<modelIdentifier>_ (FMI 2.0 standard, section 2.1.1).
 * SPDX-License-Identifier: MIT
 */
#ifndef FMUKIT_H
#define FMUKIT_H

#include <math.h>
#include <stddef.h>
#include <stdio.h>

typedef enum { FK_REAL, FK_INTEGER, FK_STRING } FKType;
typedef enum { FK_INPUT, FK_OUTPUT, FK_PARAMETER, FK_CALCULATED } FKCausality;
typedef enum { FK_CONTINUOUS, FK_DISCRETE, FK_FIXED, FK_TUNABLE } FKVariability;
typedef enum { FK_MODE_INSTANTIATED, FK_MODE_INIT, FK_MODE_STEP, FK_MODE_TERMINATED, FK_MODE_ERROR } FKMode;

#define FK_STRING_MAX 64 /* bytes of a String variable's field (char[FK_STRING_MAX]), NUL included */

typedef struct {
    const char *name;
    FKType type;
    FKCausality causality;
    FKVariability variability;
    size_t offset;        /* offsetof(<model struct>, name): double, int or char[FK_STRING_MAX] */
    double start;         /* Real and Integer */
    const char *start_s;  /* String */
    double lo, hi;        /* allowed range of a Real/Integer parameter */
    int lo_incl, hi_incl; /* bound included? */
    int structural;       /* fixed when the FMU was built: only its start value can be set */
    const char *unit;
} FKVariable;

/* Hooks return 0 on success, else -1 with the cause written to msg (n bytes). */
typedef struct {
    const char *identifier;          /* modelIdentifier */
    const char *guid;
    const FKVariable *variables;     /* value reference = index */
    unsigned n_variables;
    size_t size;                     /* bytes of the model struct */
    size_t state_offset;             /* bytes [state_offset, size) are the FMU state; the prefix is the
                                        instance's own (e.g. a pointer to data read from resources/) */
    /* after the start values are set: load resources (resource_dir: a local path, or NULL) */
    int (*instantiate)(void *m, const char *resource_dir, char *msg, size_t n);
    void (*reset)(void *m);          /* internal fields after the start values are set again */
    int (*validate)(const void *m, char *msg, size_t n); /* beyond each parameter's own range */
    void (*preview)(void *m);        /* outputs and calculated parameters before initialization ends */
    int (*initialize)(void *m, double start_time, char *msg, size_t n);
    /* the state is unchanged on error; on success a message left in msg is logged as a warning */
    int (*step)(void *m, double t, double h, char *msg, size_t n);
    /* a restored or deserialized state, field by field (mode: the FKMode it was saved in); the glue has
       checked its checksum, GUID, structural values and strings, and (saved in step mode) the parameters'
       ranges.  Refuse with the field's name in msg. */
    int (*check_state)(const void *m, int mode, char *msg, size_t n);
    /* after fmi2SetFMUstate copied a state in (mode: the FKMode it was saved in) */
    int (*restored)(void *m, int mode, char *msg, size_t n);
    void (*free_instance)(void *m);  /* release what instantiate took (NULL: nothing) */
    /* a file in resources/ with the FMU's GUID and start values (fmukit/starts.py), read at instantiation,
       so that one binary serves every variant of the table; NULL: the compiled GUID and start values */
    const char *start_file;
} FKModel;

/* Is v in the range (lo_incl: [lo, else (lo; hi_incl likewise)?  NaN and inf never are. */
static inline int fk_in_range(double v, double lo, double hi, int lo_incl, int hi_incl)
{
    if (!isfinite(v)) return 0;
    if (lo_incl ? v < lo : v <= lo) return 0;
    if (hi_incl ? v > hi : v >= hi) return 0;
    return 1;
}

/* The range as text, "[0, 1]" or "(0, inf)", for messages. */
static inline void fk_range_text(char *buf, size_t n, double lo, double hi, int lo_incl, int hi_incl)
{
    if (isinf(hi))
        snprintf(buf, n, "%s%g, inf)", lo_incl ? "[" : "(", lo);
    else
        snprintf(buf, n, "%s%g, %g%s", lo_incl ? "[" : "(", lo, hi, hi_incl ? "]" : ")");
}

#endif
