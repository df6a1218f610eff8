/* The runtime's QP: ihmpc_fmu.ihmpc.IHMPC.solve for the slacked Problem 1 with DAQP, in the same order of
 * operations (unconstrained optimum when it meets every row; else DAQP for the active set, the moves recomputed
 * on it; the fallback move when DAQP fails). */
#ifndef IHMPC_QP_H
#define IHMPC_QP_H

#include "api.h"
#include "ihmpc_runtime.h"

typedef struct {
    int nx, nv, nc, nz, nr, ns;
    double du_max, u_min, u_max, umin_qp, umax_qp; /* umin_qp, umax_qp: +-1e30 for an infinite limit */
    /* design data (not owned): H; general rows Agen; [c; slacks; residual; d0; G d0] = Mz [x; y_sp];
     * [slacks; residual] += Mdu du; rows G = [I; Agen]; P^-1 G'; G P^-1 G' */
    double *H, *Agen, *Mz, *Mdu, *G, *PG, *GPG;
    /* work arrays (not owned) */
    double *f, *lo, *hi, *xsol, *lam, *z, *dv, *S, *L, *Sinv, *W;
    int* qsense;
    DAQPProblem qp;
    DAQPWorkspace work;
} ihmpc_qp;

/* DAQP set up once (H and the rows fixed); -1 with a message when DAQP refuses the QP */
int ihmpc_qp_setup(ihmpc_qp* q, double primal_tol, int iter_limit, char* err, size_t errlen);
void ihmpc_qp_solve(ihmpc_qp* q, const double* x, double u, double theta_ref, int* sense, ihmpc_output* out);
void ihmpc_qp_free(ihmpc_qp* q);

#endif
