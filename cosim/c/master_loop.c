/* The master's step loop in C (cosim/fastloop.py): the same transfers, order and recording as the
 * Python loop of cosim/master.py, through the FMUs' own FMI 2.0 functions (fmi2SetReal/Integer/Boolean,
 * fmi2DoStep, fmi2GetReal/Integer/Boolean), so a run gives the same numbers bit for bit. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <time.h>

typedef int (*set_real_fn)(void*, const unsigned int*, size_t, const double*);
typedef int (*get_real_fn)(void*, const unsigned int*, size_t, double*);
typedef int (*set_int_fn)(void*, const unsigned int*, size_t, const int*);
typedef int (*get_int_fn)(void*, const unsigned int*, size_t, int*);
typedef int (*do_step_fn)(void*, double, double, int);

enum { ML_REAL = 0, ML_INT = 1 };                                    /* fmi2Boolean is an int */
enum { ML_OK = 0, ML_SET = 1, ML_STEP = 2, ML_GET = 3, ML_NONFINITE = 4 };  /* where a step failed */

typedef struct {
    void* fn;                 /* the FMU's fmi2Set* (inputs) or fmi2Get* (outputs) */
    int type;                 /* ML_REAL or ML_INT */
    int n;
    const unsigned int* vr;
    const int64_t* bus;         /* the bus slot of each value */
    double* real_buf;         /* n doubles (ML_REAL) */
    int* int_buf;             /* n ints (ML_INT) */
} ml_group;

typedef struct {
    void* component;
    do_step_fn do_step;
    int n_in, n_out;
    ml_group* in;
    ml_group* out;
    double* step_times;       /* seconds, one per step */
} ml_unit;

typedef struct {
    int n_units;
    ml_unit* units;           /* in the master's sequence */
    int gauss_seidel;
    double* bus;
    int n_signals;
    const int64_t* signal_bus;
    const double* signal_values;  /* steps x n_signals */
    int n_record;
    const int64_t* record_bus;
    double* data;                 /* steps x n_record */
    const double* t;
    const double* h;
    int64_t n_rows;                 /* rows recorded so far */
    const volatile int* stop;       /* a stop request's flag (NULL: none), read before each step */
    int fail_unit, fail_where, fail_group, fail_status;
} ml_plan;

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int fail(ml_plan* p, int unit, int where, int group, int status) {
    p->fail_unit = unit;
    p->fail_where = where;
    p->fail_group = group;
    p->fail_status = status;
    return -1;
}

/* Port.set: inputs from the bus; Integer/Boolean values rounded half to even (numpy.rint) */
static int write_inputs(ml_plan* p, int j) {
    ml_unit* u = &p->units[j];
    for (int g = 0; g < u->n_in; g++) {
        ml_group* q = &u->in[g];
        int status;
        if (q->type == ML_REAL) {
            for (int i = 0; i < q->n; i++) q->real_buf[i] = p->bus[q->bus[i]];
            status = ((set_real_fn)q->fn)(u->component, q->vr, (size_t)q->n, q->real_buf);
        } else {
            for (int i = 0; i < q->n; i++) {
                double v = p->bus[q->bus[i]];
                if (!isfinite(v)) return fail(p, j, ML_NONFINITE, g, 0);
                q->int_buf[i] = (int)nearbyint(v);
            }
            status = ((set_int_fn)q->fn)(u->component, q->vr, (size_t)q->n, q->int_buf);
        }
        if (status > 1) return fail(p, j, ML_SET, g, status);  /* above fmi2Warning, as fmpy */
    }
    return 0;
}

/* Port.get: outputs onto the bus */
static int read_outputs(ml_plan* p, int j) {
    ml_unit* u = &p->units[j];
    for (int g = 0; g < u->n_out; g++) {
        ml_group* q = &u->out[g];
        int status;
        if (q->type == ML_REAL) {
            status = ((get_real_fn)q->fn)(u->component, q->vr, (size_t)q->n, q->real_buf);
            if (status > 1) return fail(p, j, ML_GET, g, status);
            for (int i = 0; i < q->n; i++) p->bus[q->bus[i]] = q->real_buf[i];
        } else {
            status = ((get_int_fn)q->fn)(u->component, q->vr, (size_t)q->n, q->int_buf);
            if (status > 1) return fail(p, j, ML_GET, g, status);
            for (int i = 0; i < q->n; i++) p->bus[q->bus[i]] = (double)q->int_buf[i];
        }
    }
    return 0;
}

static void record(ml_plan* p, int64_t k) {
    double* row = p->data + k * p->n_record;
    for (int i = 0; i < p->n_record; i++) row[i] = p->bus[p->record_bus[i]];
    p->n_rows = k + 1;
}

static int do_step(ml_plan* p, int j, int64_t k) {
    ml_unit* u = &p->units[j];
    double a = now();
    int status = u->do_step(u->component, p->t[k], p->h[k], 1);
    u->step_times[k] = now() - a;
    return status > 1 ? fail(p, j, ML_STEP, 0, status) : 0;
}

/* Steps k0 .. k1-1.  Returns the first step not completed (k1 when all were): a failure (in fail_*) or
 * a stop request (fail_where ML_OK). */
int64_t ml_run(ml_plan* p, int64_t k0, int64_t k1) {
    const int last = p->n_units - 1;
    p->fail_where = ML_OK;
    for (int64_t k = k0; k < k1; k++) {
        if (p->stop && *p->stop) return k;
        const double* sig = p->signal_values + k * p->n_signals;
        for (int i = 0; i < p->n_signals; i++) p->bus[p->signal_bus[i]] = sig[i];
        if (p->gauss_seidel) {
            for (int j = 0; j <= last; j++) {
                if (write_inputs(p, j)) return k;
                if (j == last) record(p, k);
                if (do_step(p, j, k) || read_outputs(p, j)) return k;
            }
        } else {
            for (int j = 0; j <= last; j++)
                if (write_inputs(p, j)) return k;
            record(p, k);
            for (int j = 0; j <= last; j++)
                if (do_step(p, j, k)) return k;
            for (int j = 0; j <= last; j++)
                if (read_outputs(p, j)) return k;
        }
    }
    return k1;
}
