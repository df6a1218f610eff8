/* The runtime's QP: ihmpc_fmu.ihmpc.IHMPC.solve for the slacked Problem 1 with DAQP, in the same order of
 * operations (unconstrained optimum when it meets every row; else DAQP for the active set, the moves recomputed
 * on it; the fallback move when DAQP fails). */
#ifndef IHMPC_QP_H
#define IHMPC_QP_H

#include <stdint.h>

#include "api.h"
#include "ihmpc_runtime.h"

#define IHMPC_MASK_WORDS (IHMPC_MAX_NC / 64)

/* active_set_gain of one active set, kept for the next samples with the same set (a pure function of the
 * set: caching changes no result) */
typedef struct {
    uint64_t mask[IHMPC_MASK_WORDS]; /* the active rows as bits (nc <= IHMPC_MAX_NC) */
    int k;            /* number of active rows; -1: empty slot */
    int dependent;    /* the rows are dependent: DAQP's own answer is taken */
    double *Wt, *GAt; /* W' (k x nv) and G_A' (nv x k), as rowsum_t reads them */
} ihmpc_gain;

#define IHMPC_GAIN_SLOTS 64

typedef struct {
    int nx, nv, nc, nz, nr, ns;
    int nm, nt; /* moves (m); travel points: the variables are the nm moves and, with nt > 0, the travel slack */
    double du_max, u_min, u_max, umin_qp, umax_qp; /* umin_qp, umax_qp: +-1e30 for an infinite limit */
    double theta_max; /* arm travel limit, rad (INFINITY: none, nt = 0) */
    /* design data (not owned): H; general rows Agen; [c; slacks; residual; d0; G d0] = Mz [x; y_sp];
     * [slacks; residual] += Mdu du; rows G = [I; Agen]; P^-1 G'; G P^-1 G'; with travel points, Mz's last nt rows
     * are theta's free response at them, and Agen ends with their upper then lower rows */
    double *H, *Agen, *Mz, *Mdu, *G, *PG, *GPG;
    double *Mzt, *Mdut; /* Mz' and Mdu' (owned by the runtime's block), as rowsum_t reads them */
    /* work arrays (not owned) */
    double *f, *lo, *hi, *xsol, *lam, *z, *dv, *S, *L, *Sinv, *W;
    int* qsense;
    ihmpc_gain gains[IHMPC_GAIN_SLOTS]; /* their Wt, GAt: 2 nv^2 doubles each, in gain_values */
    double* gain_values;
    DAQPProblem qp;
    DAQPWorkspace work;
} ihmpc_qp;

/* doubles of memory ihmpc_qp_setup lays the transposes and the gain cache out in */
size_t ihmpc_qp_work_size(int nz, int nv, int ns, int nr, int nc, int nt);
/* DAQP set up once (H and the rows fixed), the transposes and the gain cache in `work` (not owned,
 * ihmpc_qp_work_size doubles); -1 with a message when DAQP refuses the QP */
int ihmpc_qp_setup(ihmpc_qp* q, double* work, double primal_tol, int iter_limit, char* err, size_t errlen);
void ihmpc_qp_solve(ihmpc_qp* q, const double* x, double u, double theta_ref, int* sense, ihmpc_output* out);
void ihmpc_qp_free(ihmpc_qp* q);

#endif
