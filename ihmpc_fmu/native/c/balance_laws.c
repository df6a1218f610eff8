/* The balance law of a design (entry 'law'): the IHMPC's own step in ihmpc_runtime.c, or a baseline's. */
#include "balance_laws.h"

#include <math.h>
#include <stdio.h>

static const char* const LAW_NAMES[] = {"ihmpc", "lqmpc", "lqr"};

int ihmpc_law_create(const ihmpc_data* d, const ihmpc_settings* s, double dt, int io_delay, ihmpc_law** law,
                     char* err, size_t errlen) {
    *law = NULL;
    int rows = 0, cols = 0;
    const double* code = ihmpc_data_get(d, "law", &rows, &cols);
    if (!code) return 0;
    if (rows != 1 || cols != 1 || !(code[0] == IHMPC_LAW_IHMPC || code[0] == IHMPC_LAW_LQMPC ||
                                    code[0] == IHMPC_LAW_LQR)) {
        snprintf(err, errlen, "design entry 'law' must be 1x1: 0 (ihmpc), 1 (lqmpc) or 2 (lqr)");
        return -1;
    }
    const int which = (int)code[0];
    if (which == IHMPC_LAW_IHMPC) return 0;
    if (io_delay != 0) {
        snprintf(err, errlen, "io_delay = %d: only the IHMPC balance law accounts for a declared delay, not %s",
                 io_delay, LAW_NAMES[which]);
        return -1;
    }
    /* ihmpc_fmu.blocks.law_limits: a symmetric voltage limit; the LQR has no move limit */
    const double lim = py_min(-s->u_min, s->u_max);
    if (!(lim > 0)) {
        snprintf(err, errlen, "balance law '%s' needs u_min < 0 < u_max (its limit is |u| <= min(-u_min, u_max)), "
                 "got u_min = %g V, u_max = %g V", LAW_NAMES[which], s->u_min, s->u_max);
        return -1;
    }
    *law = which == IHMPC_LAW_LQMPC ? lqmpc_law_create(d, s->du_max, lim, err, errlen)
                                    : lqr_law_create(d, dt, lim, err, errlen);
    return *law ? 0 : -1;
}
