"""Problem 1 condensed into the moves: the cost J_k as one weighted least-squares residual.

Predictions over the horizon, ``x(k+j) = Phi_j x + Gam_j du_vec`` (j = 0..m), turn every term of
J_k (Eq. 3 in its finite form, with the slacks eliminated through Eqs. 8-10, the terminal weight of
Eq. 12 and the move weights) into rows of

    J_k = || Lw du_vec + Kxw x + Kyw y_sp ||^2,

built once per model and tuning; :class:`ihmpc_fmu.ihmpc.IHMPC` forms its QP from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .opom import OPOM

__all__ = ["Condensed", "QPData", "condense", "terminal_weight", "travel_rows", "fit_matrix", "fit_vector"]


def terminal_weight(model: OPOM, Qy) -> np.ndarray:
    """Qbar of Eq. 12: Qbar = F_st' Psi_st' Qy Psi_st F_st + F_st' Qbar F_st, (nst, nst)."""
    F, Psi = model.F_st, model.Psi_st
    if F.shape[0] == 0:
        return np.zeros((0, 0))
    q = F.T @ Psi.T @ Qy @ Psi @ F
    Qbar = scipy.linalg.solve_discrete_lyapunov(F.T, q)
    return 0.5 * (Qbar + Qbar.T)


def _sqrt_weight(W):
    """Upper factor U with U'U = W (W symmetric PSD)."""
    if W.shape[0] == 0:
        return W
    try:
        return np.linalg.cholesky(W).T
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(W)
        return (V * np.sqrt(np.clip(w, 0.0, None))).T


def fit_matrix(name, M, n):
    """Tuning matrix ``M`` as (n, n): a 1x1 is broadcast to ``M[0,0] I``; else shape must match."""
    M = np.asarray(M, dtype=float)
    if M.shape == (n, n):
        return M
    if M.shape == (1, 1):
        return M[0, 0] * np.eye(n)
    raise ValueError(f"tuning field {name!r} has shape {M.shape}; the model needs ({n}, {n})")


def fit_vector(name, v, n):
    """Tuning vector ``v`` as (n,): a single value is broadcast; else the length must match."""
    v = np.asarray(v, dtype=float).ravel()
    if v.shape == (n,):
        return v
    if v.size == 1:
        return np.full(n, float(v[0]))
    raise ValueError(f"tuning field {name!r} has length {v.size}; the model needs ({n},)")


@dataclass
class Condensed:
    """The condensed cost and the terminal maps (nv = m nu moves, nr residual rows).

    Lw (nr, nv), Kxw (nr, nx), Kyw (nr, ny): J_k = ||Lw du_vec + Kxw x + Kyw y_sp||^2.
    Phi_m (nx, nx), Gam_m (nx, nv): x(k+m) = Phi_m x + Gam_m du_vec.
    Es, Eun, Ei: (on du_vec, on x) of x_s(k+m), x_un(k+m), x_i(k+m), the slacks' terms of Eqs. 8-10.
    """

    Lw: np.ndarray
    Kxw: np.ndarray
    Kyw: np.ndarray
    Phi_m: np.ndarray
    Gam_m: np.ndarray
    Es: tuple[np.ndarray, np.ndarray]
    Eun: tuple[np.ndarray, np.ndarray]
    Ei: tuple[np.ndarray, np.ndarray]


def condense(model: OPOM, m: int, terminal: str, Qy, R, Sy, Sun, Si, Qbar) -> Condensed:
    """Problem 1 (``terminal="slacked"``) or its hard-terminal variant (no slack terms) for ``m`` moves."""
    A, B, C = model.A, model.B, model.C
    ny, nu, nx = model.ny, model.nu, model.nx
    nst, nun, ni = model.nst, model.nun, model.ni
    bl = model.blocks
    nv = m * nu
    Phi = [np.eye(nx)]
    for _ in range(m):
        Phi.append(A @ Phi[-1])
    Gam = [np.zeros((nx, nv))]
    for j in range(1, m + 1):
        G = A @ Gam[-1]
        G[:, (j - 1) * nu:j * nu] += B
        Gam.append(G)
    I_nx = np.eye(nx)
    Ss, Sst, Sun_, Si_ = (I_nx[bl[k]] for k in ("s", "st", "un", "i"))
    Fun_inv = np.linalg.inv(model.F_un) if nun else np.zeros((0, 0))

    rows_L, rows_Kx, rows_Ky, weights = [], [], [], []

    def add(L, Kx, Ky, W):
        rows_L.append(L)
        rows_Kx.append(Kx)
        rows_Ky.append(Ky)
        weights.append(W)

    zero_y = np.zeros((ny, ny))
    for j in range(1, m + 1):
        if terminal == "slacked":
            # e_j = y(k+j) - y_sp - delta_y - Psi_un F_un^(j-m) delta_un - (j-m) dt Psi_i delta_i
            #     = C x(k+j) - M_j x(k+m)   (y_sp cancels with delta_y from Eq. 8)
            Fpow = np.linalg.matrix_power(Fun_inv, m - j) if nun else np.zeros((0, 0))
            M = Ss + model.Psi_un @ Fpow @ Sun_ + (j - m) * model.dt * model.Psi_i @ Si_
            add(C @ Gam[j] - M @ Gam[m], C @ Phi[j] - M @ Phi[m], zero_y, Qy)
        else:
            add(C @ Gam[j], C @ Phi[j], -np.eye(ny), Qy)
    # terminal cost ||x_st(k+m)||^2_Qbar, Eq. 11-12
    add(Sst @ Gam[m], Sst @ Phi[m], np.zeros((nst, ny)), Qbar)
    # move weights
    add(np.eye(nv), np.zeros((nv, nx)), np.zeros((nv, ny)), np.kron(np.eye(m), R))
    if terminal == "slacked":
        add(Ss @ Gam[m], Ss @ Phi[m], -np.eye(ny), Sy)  # delta_y, Eq. 8
        add(Sun_ @ Gam[m], Sun_ @ Phi[m], np.zeros((nun, ny)), Sun)  # delta_un, Eq. 9
        add(Si_ @ Gam[m], Si_ @ Phi[m], np.zeros((ni, ny)), Si)  # delta_i, Eq. 10
    U = scipy.linalg.block_diag(*[_sqrt_weight(W) for W in weights])
    return Condensed(Lw=U @ np.vstack(rows_L), Kxw=U @ np.vstack(rows_Kx), Kyw=U @ np.vstack(rows_Ky),
                     Phi_m=Phi[m], Gam_m=Gam[m], Es=(Ss @ Gam[m], Ss @ Phi[m]),
                     Eun=(Sun_ @ Gam[m], Sun_ @ Phi[m]), Ei=(Si_ @ Gam[m], Si_ @ Phi[m]))


@dataclass
class QPData:
    """The QP of Problem 1 at one sample (:meth:`IHMPC.qp_data`), in the stacked moves ``du`` (nv = m nu,), V:

        minimize   1/2 du' P du + q' du + constant      (= J_k of Problem 1, the Solution's ``cost``)
        subject to lower <= G du <= upper,   and A du = b for ``terminal="hard"`` only.

    P (nv, nv) 1/V^2, symmetric positive definite;  q (nv,) 1/V;  constant: the cost of du = 0.
    G (nc, nv), nc = nv + (m - 1) nu: the nv moves (|du| <= du_max, the bound on u(k) folded into
    du(k)'s box), then the inputs u(k+1..k+m-1) - u_prev as sums of moves;  lower, upper (nc,) V,
    -inf / inf for an infinite input limit.  A (ns, nv), b (ns,): Eqs. 8-10 with zero slacks
    (``terminal="hard"``; None for Problem 1, whose slacks are eliminated).
    """

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    A: np.ndarray | None
    b: np.ndarray | None
    constant: float


def travel_rows(model: OPOM, m: int, points, Kx: np.ndarray, Ky: np.ndarray):
    """theta at the samples ahead ``points`` as Th_du du_vec + Th_x x + Th_y y_sp: (Th_du (nt, m nu),
    Th_x (nt, nx), Th_y (nt, ny)), the rows of the arm-travel constraint.  Up to m the prediction
    C x(k+j) of the moves; beyond it the OPOM under the unconstrained controller du = Kx x + Ky y_sp (the
    first move of Problem 1's unconstrained optimum) from x(k+m): a dual-mode prediction, which sees the
    arm's excursion after the horizon.  The OPOM carries the pendulum's unstable pole once per output and
    no feedback moves the copy in their difference: an estimate that has it (the filter explaining a
    torque on the pendulum) predicts a growing excursion, so the constraint acts on the disturbance
    early; the points stop at 0.2 s (``Tuning.travel_points``), where that copy has grown 4.6-fold."""
    A, B, C = model.A, model.B, model.C
    nu, nx, ny = model.nu, model.nx, model.ny
    nv = m * nu
    rows_du, rows_x, rows_y = [], [], []
    Phi, Gam = np.eye(nx), np.zeros((nx, nv))
    for j in range(1, m + 1):
        Phi, Gam = A @ Phi, A @ Gam
        Gam[:, (j - 1) * nu:j * nu] += B
        if j in points:
            rows_du.append(C[0] @ Gam)
            rows_x.append(C[0] @ Phi)
            rows_y.append(np.zeros(ny))
    Acl, Bcl = A + B @ Kx, B @ Ky
    Fi, Hi = np.eye(nx), np.zeros((nx, ny))  # x(k+m+i) = Fi x(k+m) + Hi y_sp
    for i in range(1, max(points, default=0) - m + 1):
        Fi, Hi = Acl @ Fi, Acl @ Hi + Bcl
        if m + i in points:
            rows_du.append(C[0] @ Fi @ Gam)
            rows_x.append(C[0] @ Fi @ Phi)
            rows_y.append(C[0] @ Hi)
    return (np.array(rows_du).reshape(-1, nv), np.array(rows_x).reshape(-1, nx),
            np.array(rows_y).reshape(-1, ny))
