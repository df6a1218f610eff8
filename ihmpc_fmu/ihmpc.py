"""The chapter's stabilizing IHMPC (Problem 1) as a dense QP solved with piqp.

Decision variables of Problem 1 are the moves ``du(k..k+m-1)`` and the slacks
``delta_y, delta_un, delta_i``.  The terminal equalities (8)-(10) fix the slacks as affine
functions of the moves,

    delta_y = x_s(k+m) - y_sp,    delta_un = x_un(k+m),    delta_i = x_i(k+m),

so they are eliminated and the QP is in the ``m nu`` moves only (the same problem).  With
``terminal="hard"`` there are no slacks: (8)-(10) with delta = 0 are equality constraints.

Everything that does not depend on ``(x, u_prev, y_sp)`` is built in ``__init__``; a solve
forms two matrix-vector products, tries the unconstrained optimum (exact when it meets every
constraint: the problem is convex), then a warm-started dual active-set method (Goldfarb-Idnani)
with cached working-set factors and a KKT certificate, and only when that fails a piqp dense
solver set up once (its answer polished by the same certified active-set method).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import piqp
import scipy.linalg

from .opom import OPOM
from .tuning import Tuning

__all__ = ["IHMPC", "Solution", "SOLVED", "MAX_ITER", "INFEASIBLE", "NUMERICS", "FALLBACK",
           "terminal_weight"]

SOLVED = 0  #: optimum found (status 0)
MAX_ITER = 1  #: piqp hit its iteration limit
INFEASIBLE = 2  #: piqp reports primal (or dual) infeasibility (hard terminal constraints)
NUMERICS = 3  #: piqp failed for numerical reasons / other
FALLBACK = 16  #: flag OR-ed into the status when ``du`` is the safe fallback move

_PIQP_STATUS = {
    piqp.PIQP_SOLVED: SOLVED,
    piqp.PIQP_MAX_ITER_REACHED: MAX_ITER,
    piqp.PIQP_PRIMAL_INFEASIBLE: INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: INFEASIBLE,
}

_BIG = 1e30  # stands for an infinite input bound in piqp


@dataclass
class Solution:
    """Result of :meth:`IHMPC.solve`.

    du : (m, nu) moves du(k+j|k), V;  delta_y (ny,), delta_un (nun,), delta_i (ni,) slacks;
    cost : J_k of Problem 1 (all terms, >= 0);  status : SOLVED (0) or MAX_ITER / INFEASIBLE /
    NUMERICS, with the FALLBACK flag (16) OR-ed in when ``du`` is the safe fallback move;
    iterations : piqp iterations, or active-set iterations on the fast path (0 when the
    unconstrained optimum is feasible);  solve_time : s (wall clock inside ``solve``);
    u_prev : (nu,) the input the moves start from;  fast_path : True if piqp was not needed;
    method : ``"unconstrained"``, ``"active-set"``, ``"piqp"`` or ``"fallback"``.

    Unpacks as ``du, delta_y, delta_un, delta_i, cost, status = sol``.
    """

    du: np.ndarray
    delta_y: np.ndarray
    delta_un: np.ndarray
    delta_i: np.ndarray
    cost: float
    status: int
    iterations: int = 0
    solve_time: float = 0.0
    u_prev: np.ndarray | None = None
    fast_path: bool = False
    method: str = "piqp"

    @property
    def u(self) -> np.ndarray:
        """The input to apply now, ``u_prev + du[0]`` (nu,), V."""
        return self.u_prev + self.du[0]

    @property
    def solved(self) -> bool:
        return self.status == SOLVED

    def __iter__(self):
        return iter((self.du, self.delta_y, self.delta_un, self.delta_i, self.cost, self.status))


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


def _fit(name, M, n):
    """Tuning matrix ``M`` as (n, n): a 1x1 is broadcast to ``M[0,0] I``; else shape must match."""
    M = np.asarray(M, dtype=float)
    if M.shape == (n, n):
        return M
    if M.shape == (1, 1):
        return M[0, 0] * np.eye(n)
    raise ValueError(f"tuning field {name!r} has shape {M.shape}; the model needs ({n}, {n})")


def _fitv(name, v, n):
    v = np.asarray(v, dtype=float).ravel()
    if v.shape == (n,):
        return v
    if v.size == 1:
        return np.full(n, float(v[0]))
    raise ValueError(f"tuning field {name!r} has length {v.size}; the model needs ({n},)")


class IHMPC:
    """Problem 1 of the chapter for an :class:`OPOM` ``model`` and a :class:`Tuning`.

    Parameters
    ----------
    model : OPOM
    tuning : Tuning
        Its matrices must match the model (1x1 weights and length-1 limits are broadcast);
        ``tuning.dt`` must equal ``model.dt``.
    terminal : {"slacked", "hard"}
        ``"slacked"``: Problem 1 (always feasible).  ``"hard"``: (8)-(10) with zero slacks.
    fast_path : bool
        Slacked variant only.  Before calling piqp, (1) return the unconstrained optimum if it
        satisfies every constraint, else (2) run the dual active-set method warm-started with
        the previous sample's active set, returning its point only if it satisfies the KKT
        conditions of the QP (primal feasible to 1e-10 V, multipliers >= 0): the same optimum
        as piqp + polish (the QP is strictly convex; bit-identical in the tests), faster.

    Attributes: ``Qbar`` (nst, nst) terminal weight of Eq. 12, ``m``, ``model``, ``tuning``.
    """

    def __init__(self, model: OPOM, tuning: Tuning | None = None, terminal: str = "slacked",
                 fast_path: bool = True):
        if not isinstance(model, OPOM):
            raise ValueError(f"model must be an OPOM, got {type(model).__name__}")
        if tuning is None:
            tuning = Tuning()
        if not isinstance(tuning, Tuning):
            raise ValueError(f"tuning must be a Tuning, got {type(tuning).__name__}")
        if terminal not in ("slacked", "hard"):
            raise ValueError(f"terminal must be 'slacked' or 'hard', got {terminal!r}")
        if abs(tuning.dt - model.dt) > 1e-12 * model.dt:
            raise ValueError(f"tuning field 'dt' = {tuning.dt} s differs from the model's dt = {model.dt} s")
        self.model, self.terminal, self.fast_path = model, terminal, bool(fast_path)
        ny, nu, nx = model.ny, model.nu, model.nx
        nst, nun, ni = model.nst, model.nun, model.ni
        m = self.m = tuning.m
        self.Qy = _fit("Qy", tuning.Qy, ny)
        self.R = _fit("R", tuning.R, nu)
        self.Sy = _fit("Sy", tuning.Sy, ny)
        self.Sun = _fit("Sun", tuning.Sun, nun)
        self.Si = _fit("Si", tuning.Si, ni)
        _fit("Qk", tuning.Qk, nx)
        _fit("Rk", tuning.Rk, ny)
        self.du_max = _fitv("du_max", tuning.du_max, nu)
        self.u_min = _fitv("u_min", tuning.u_min, nu)
        self.u_max = _fitv("u_max", tuning.u_max, nu)
        self.tuning = tuning
        self.Qbar = terminal_weight(model, self.Qy)  # Eq. 12

        A, B, C = model.A, model.B, model.C
        bl = model.blocks
        nv = m * nu
        # Predictions x(k+j) = Phi[j] x + Gam[j] du_vec, j = 0..m
        Phi = [np.eye(nx)]
        for _ in range(m):
            Phi.append(A @ Phi[-1])
        Gam = [np.zeros((nx, nv))]
        for j in range(1, m + 1):
            G = A @ Gam[-1]
            G[:, (j - 1) * nu:j * nu] += B
            Gam.append(G)
        self._Phi_m, self._Gam_m = Phi[m], Gam[m]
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
                add(C @ Gam[j] - M @ Gam[m], C @ Phi[j] - M @ Phi[m], zero_y, self.Qy)
            else:
                add(C @ Gam[j], C @ Phi[j], -np.eye(ny), self.Qy)
        # terminal cost ||x_st(k+m)||^2_Qbar, Eq. 11-12
        add(Sst @ Gam[m], Sst @ Phi[m], np.zeros((nst, ny)), self.Qbar)
        # move weights
        add(np.eye(nv), np.zeros((nv, nx)), np.zeros((nv, ny)), np.kron(np.eye(m), self.R))
        if terminal == "slacked":
            add(Ss @ Gam[m], Ss @ Phi[m], -np.eye(ny), self.Sy)  # delta_y, Eq. 8
            add(Sun_ @ Gam[m], Sun_ @ Phi[m], np.zeros((nun, ny)), self.Sun)  # delta_un, Eq. 9
            add(Si_ @ Gam[m], Si_ @ Phi[m], np.zeros((ni, ny)), self.Si)  # delta_i, Eq. 10
        U = scipy.linalg.block_diag(*[_sqrt_weight(W) for W in weights])
        self._Lw = U @ np.vstack(rows_L)
        self._Kxw = U @ np.vstack(rows_Kx)
        self._Kyw = U @ np.vstack(rows_Ky)
        # J = || Lw du + Kxw x + Kyw y_sp ||^2 ; QP: 1/2 du' P du + c' du
        self._P = 2.0 * self._Lw.T @ self._Lw
        self._P = 0.5 * (self._P + self._P.T)
        # unconstrained optimum du* = Gx x + Gy y_sp (least squares, via the pseudo-inverse)
        pinv = np.linalg.pinv(self._Lw, rcond=1e-15)
        self._Gx = -pinv @ self._Kxw
        self._Gy = -pinv @ self._Kyw
        # terminal maps for the slacks
        self._Es = Ss @ self._Gam_m, Ss @ self._Phi_m
        self._Eun = Sun_ @ self._Gam_m, Sun_ @ self._Phi_m
        self._Ei = Si_ @ self._Gam_m, Si_ @ self._Phi_m
        # input constraints (14): u_min <= u_prev + T du <= u_max, |du| <= du_max
        self._T = np.kron(np.tril(np.ones((m, m))), np.eye(nu))
        self._xl = -np.tile(self.du_max, m)
        self._xu = np.tile(self.du_max, m)
        umin = np.where(np.isfinite(self.u_min), self.u_min, -_BIG)
        umax = np.where(np.isfinite(self.u_max), self.u_max, _BIG)
        self._umin_t, self._umax_t = np.tile(umin, m), np.tile(umax, m)

        # ---- constant data of the hot path (contiguous arrays, built once) ----
        # All inequalities (14) as one two-sided stack G2 = [I; T without its first block row]
        # (the first block row of T is the identity: the bounds on u(k) = u_prev + du(k) are folded
        # into the box of du(k), so no constraint is duplicated), written one-sided as
        # N du >= b with N = [G2; -G2] and b = [h_l; -h_u] affine in u_prev:
        #   h_l = [max(-du_max, u_min - u_prev), -du_max ..; u_min - u_prev ..], h_u likewise.
        self._G2 = np.vstack([np.eye(nv), self._T[nu:]])
        nc = self._nc = self._G2.shape[0]
        self._N = np.ascontiguousarray(np.vstack([self._G2, -self._G2]))
        # P^-1 from the triangular factor of Lw (P = 2 R'R): better conditioned than inv(P)
        Rl = np.linalg.qr(self._Lw, mode="r")
        Rinv = scipy.linalg.solve_triangular(Rl, np.eye(nv))
        self._Pinv = 0.5 * (Rinv @ Rinv.T)
        self._PN = np.ascontiguousarray(self._Pinv @ self._N.T)  # P^-1 N'   (nv, 2 nc)
        NPN = self._N @ self._PN
        self._NPN = np.ascontiguousarray(0.5 * (NPN + NPN.T))  # N P^-1 N'  (2 nc, 2 nc)
        ns = ny + nun + ni
        self._ns = (ny, ny + nun, ns)
        self._SD = np.vstack([self._Es[0], self._Eun[0], self._Ei[0]])  # slacks = SD du + SZ z
        self._SZ = np.vstack([np.hstack([self._Es[1], -np.eye(ny)]),
                              np.hstack([self._Eun[1], np.zeros((nun, ny))]),
                              np.hstack([self._Ei[1], np.zeros((ni, ny))])])
        KZ = np.hstack([self._Kxw, self._Kyw])  # residual constant = KZ z, z = [x; y_sp]
        GZ = np.hstack([self._Gx, self._Gy])  # unconstrained optimum = GZ z
        nr = KZ.shape[0]
        # one product M1 @ [x; y_sp; u_prev] + c1 gives: unconstrained optimum d (nv), residual
        # constant kz (nr), slack constant sz (ns), b (2 nc) and the folded u(k) bounds (2 nu)
        nz = nx + ny
        Bu = np.zeros((2 * nc, nu))
        Bu[nv:nc] = -np.kron(np.ones((m - 1, 1)), np.eye(nu))
        Bu[nc + nv:] = np.kron(np.ones((m - 1, 1)), np.eye(nu))
        b0 = np.concatenate([self._xl, self._umin_t[nu:], -self._xu, -self._umax_t[nu:]])
        M1 = np.zeros((nv + nr + ns + 2 * nc + 2 * nu, nz + nu))
        M1[:nv, :nz] = GZ
        M1[nv:nv + nr, :nz] = KZ
        M1[nv + nr:nv + nr + ns, :nz] = self._SZ
        M1[nv + nr + ns:nv + nr + ns + 2 * nc, nz:] = Bu
        M1[nv + nr + ns + 2 * nc:, nz:] = np.vstack([-np.eye(nu), np.eye(nu)])
        self._M1 = np.ascontiguousarray(M1)
        self._c1 = np.concatenate([np.zeros(nv + nr + ns), b0, umin, -umax])
        o = nv + nr + ns
        self._sl = (slice(0, nv), slice(nv, nv + nr), slice(nv + nr, o), slice(o, o + 2 * nc),
                    slice(o + 2 * nc, o + 2 * nc + 2 * nu))
        self._LwT2 = np.ascontiguousarray(2.0 * self._Lw.T)
        self._M2 = np.ascontiguousarray(np.vstack([self._SD, self._Lw]))  # [slacks; residual] = M2 du + ..
        self._nz = nz
        self._mask = np.zeros(2 * nc, dtype=bool)  # active set of the last solve (warm start)
        self._sets = {}  # factors of working sets, by mask bytes
        self._tol_p = 1e-10  # primal feasibility tolerance of the certificate, V
        self._max_adds = 3 * nv + 3

        self._solver = piqp.DenseSolver()
        s = self._solver.settings
        s.max_iter = 200
        s.eps_abs = 1e-9
        s.eps_rel = 1e-10
        s.compute_timings = False
        c0 = np.zeros(nv)
        P = np.asfortranarray(self._P)
        G = np.asfortranarray(self._G2)
        hl0 = np.concatenate([self._xl, self._umin_t[nu:]])
        hu0 = np.concatenate([self._xu, self._umax_t[nu:]])
        if terminal == "hard":
            self._Eeq = np.asfortranarray(self._SD)
            self._solver.setup(P, c0, self._Eeq, np.zeros(self._SD.shape[0]), G, hl0, hu0)
        else:
            self._solver.setup(P, c0, None, None, G, hl0, hu0)

    # ------------------------------------------------------------------ solve
    def reset(self) -> None:
        """Forget the active-set warm start (e.g. when the controller is re-engaged)."""
        self._mask[:] = False

    def _check(self, name, v, n):
        a = np.asarray(v, dtype=float)
        if a.ndim > 1:
            a = a.ravel()
        if a.shape != (n,):
            a = np.atleast_1d(a)
            if a.shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {np.shape(v)}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite, got {a}")
        return a

    def _args(self, x, u_prev, y_sp):
        """[x; y_sp; u_prev] as one float vector; cheap when the arguments are right."""
        md = self.model
        if (type(x) is np.ndarray and type(u_prev) is np.ndarray and type(y_sp) is np.ndarray
                and x.shape == (md.nx,) and u_prev.shape == (md.nu,) and y_sp.shape == (md.ny,)):
            w = np.concatenate((x, y_sp, u_prev))
            if w.dtype != np.float64:
                w = w.astype(float)
            if np.isfinite(w).all():
                return w
        return np.concatenate((self._check("x", x, md.nx), self._check("y_sp", y_sp, md.ny),
                               self._check("u_prev", u_prev, md.nu)))

    def slacks(self, du_vec, x, y_sp):
        """(delta_y, delta_un, delta_i) implied by Eqs. 8-10 for the stacked moves ``du_vec``."""
        return (self._Es[0] @ du_vec + self._Es[1] @ x - y_sp,
                self._Eun[0] @ du_vec + self._Eun[1] @ x,
                self._Ei[0] @ du_vec + self._Ei[1] @ x)

    def objective(self, du_vec, x, y_sp) -> float:
        """J_k of Problem 1 (Eq. 3 finite form) at the stacked moves ``du_vec`` (m nu,)."""
        r = self._Lw @ du_vec + self._Kxw @ x + self._Kyw @ y_sp
        return float(r @ r)

    def fallback(self, u_prev) -> np.ndarray:
        """A move sequence (m, nu) meeting every input constraint: hold u, or walk back into the box."""
        du = np.zeros((self.m, self.model.nu))
        u = np.array(u_prev, dtype=float)
        for j in range(self.m):
            target = np.clip(u, self.u_min, self.u_max)
            du[j] = np.clip(target - u, -self.du_max, self.du_max)
            u = u + du[j]
        return du

    def _set(self, mask):
        """Cached factors of the working set ``mask`` (rows of N held as equalities):
        (idx, N_A, K = P^-1 N_A' S^-1, S^-1, N_A P^-1 N', {p: GI step data}) with
        S = N_A P^-1 N_A', or False if its rows are (numerically) dependent."""
        key = mask.tobytes()
        ent = self._sets.get(key)
        if ent is None:
            idx = np.flatnonzero(mask)
            S = self._NPN[idx][:, idx]
            try:
                Lc = np.linalg.cholesky(S)
                ok = np.diag(Lc).min() ** 2 > 1e-12 * np.diag(S).max()
            except np.linalg.LinAlgError:
                ok = False
            if ok:
                Li = np.linalg.inv(Lc)
                Si = Li.T @ Li
                ent = (idx, np.ascontiguousarray(self._N[idx]), np.ascontiguousarray(self._PN[:, idx] @ Si),
                       np.ascontiguousarray(Si), np.ascontiguousarray(self._NPN[idx].T), {})
            else:
                ent = False
            if len(self._sets) >= 4096:
                self._sets.clear()
            self._sets[key] = ent
        return ent

    @staticmethod
    def _eqp(ent, x0, b):
        """Minimizer of the QP with the working set ``ent`` held as equalities, from the
        unconstrained optimum ``x0`` (range-space / Schur complement, one refinement step:
        P is ill-conditioned).  Returns (x, multipliers; >= 0 at a KKT point)."""
        idx, NA, K, Si = ent[0], ent[1], ent[2], ent[3]
        bA = b[idx]
        r = bA - NA @ x0
        x = x0 + K @ r
        r2 = bA - NA @ x
        x += K @ r2
        r += r2
        return x, Si @ r

    def _try(self, mask, x0, b):
        """(ok, x, u, ent, s): the equality-constrained optimum on the working set ``mask``, its
        constraint slacks ``s = N x - b`` and whether it is optimal (KKT certificate)."""
        ent = self._set(mask)
        if ent is False:
            return False, None, None, False, None
        x, u = self._eqp(ent, x0, b)
        s = self._N @ x - b
        return u.min() >= 0.0 and s.min() >= -self._tol_p, x, u, ent, s

    def _dual_active_set(self, x0, b, mask=None):
        """Optimal active set of ``min 1/2 du'P du + c'du, N du >= b`` from the unconstrained optimum ``x0``.

        First the previous sample's active set is tried (one equality-constrained solve,
        accepted with a KKT certificate: about 60 % of the constrained samples).  Otherwise the
        Goldfarb-Idnani dual active-set method runs, started from the previous set without its
        multipliers of the wrong sign: every iterate is dual feasible and the most violated
        constraint is added until the point is primal feasible.  The result is recomputed on
        the final active set (the same :meth:`_eqp` as the piqp polish) and returned only with a
        KKT certificate (primal feasible to 1e-10 V, multipliers >= 0), else None.
        Returns (x, mask, iterations)."""
        N, PN, NPN = self._N, self._PN, self._NPN
        if mask is None:
            mask = self._mask
        it = 0
        if mask.any():
            ok, x, u, ent, s = self._try(mask, x0, b)
            it = 1
            if ok:
                return x, mask, it
            mask = mask.copy()
            # dual-feasible start: drop the wrong-sign multipliers of the previous set
            while ent is not False and u.min() < 0.0:
                mask[ent[0][u < 0.0]] = False
                if not mask.any():
                    break
                ent = self._set(mask)
                if ent is not False:
                    x, u = self._eqp(ent, x0, b)
                    s = None
                    it += 1
            if ent is False or not mask.any():
                mask[:] = False
        else:
            mask = mask.copy()
        if not mask.any():
            s = None
        if mask.any():
            U = np.zeros(mask.size)
            U[ent[0]] = u
        else:
            x, ent, U = x0, None, np.zeros(mask.size)
        tol = self._tol_p
        adds = 0
        inf = np.inf
        while True:
            if s is None:
                s = N @ x - b
            p = int(s.argmin())
            sp = s[p]
            if sp >= -tol:
                break
            if adds >= self._max_adds:
                return None
            adds += 1
            up = 0.0
            npp = NPN[p, p]
            while True:
                t1, l = inf, -1
                if ent is not None:
                    idx, steps = ent[0], ent[5]
                    stp = steps.get(p)
                    if stp is None:  # constant for (working set, p): cached with the set
                        v = ent[4][p]
                        wv = ent[3] @ v  # dual step direction r = N_A* n_p
                        pos = wv > 1e-10
                        stp = steps[p] = (wv, npp - v @ wv, idx[pos], wv[pos], PN[:, p] - ent[2] @ v)
                    wv, zn, ipos, wpos, z = stp
                    if ipos.size:
                        ratio = U[ipos] / wpos
                        k = int(ratio.argmin())
                        t1, l = max(ratio[k], 0.0), int(ipos[k])
                else:
                    zn, z = npp, PN[:, p]
                full = zn > 1e-11 * npp
                t2 = -sp / zn if full else inf
                if t2 == inf and t1 == inf:
                    return None  # infeasible (or numerically so): piqp decides
                t = min(t1, t2)
                if full:
                    x = x + t * z  # primal step direction z = H n_p
                if ent is not None:
                    U[idx] -= t * wv
                up += t
                if full and t2 <= t1:  # full step: p joins the active set
                    U[p] = up
                    mask[p] = True
                    ent = self._set(mask)
                    if ent is False:
                        return None
                    break
                U[l] = 0.0  # partial step: l leaves the active set
                mask[l] = False
                ent = self._set(mask) if mask.any() else None
                if ent is False:
                    return None
                sp = N[p] @ x - b[p]
            s = None
        it += adds
        if ent is None:
            return x0, mask, it
        if adds:  # recompute on the final set (round-off of the updates; P is ill-conditioned)
            x, u = self._eqp(ent, x0, b)
            if u.min() < -1e-9 * (1.0 + np.abs(u).max()) or (N @ x - b).min() < -tol:
                return None
        return x, mask, it

    def _polish(self, dv, x0, b, res):
        """Exact optimum from an interior-point solution ``dv``: the dual active-set method
        warm-started with the constraints piqp reports active (dual > slack).  piqp stops at
        1e-9 residuals, which along the flat directions of the ill-conditioned P leaves the
        moves up to about 0.1 V off the optimum; the polished point carries the KKT certificate.
        Returns (x, mask); (dv, None) if the polish fails."""
        mask = np.concatenate((res.z_l > res.s_l, res.z_u > res.s_u))
        r = self._dual_active_set(x0, b, mask)
        if r is None:
            return dv, None
        return r[0], r[1]

    def solve(self, x, u_prev, y_sp) -> Solution:
        """Solve Problem 1 at OPOM state ``x`` (nx,), last input ``u_prev`` (nu,) V, set point ``y_sp`` (ny,).

        Returns a :class:`Solution`; never NaN.  Non-finite or mis-shaped arguments raise
        ``ValueError`` naming the argument.
        """
        t0 = time.perf_counter()
        nu, nc = self.model.nu, self._nc
        w = self._args(x, u_prev, y_sp)
        o = self._M1 @ w
        o += self._c1
        sd, skz, ssz, sb, salt = self._sl
        d, kz, sz, b, alt = o[sd], o[skz], o[ssz], o[sb], o[salt]
        # fold the bounds on u(k) into the box of du(k)
        for j in range(nu):
            if alt[j] > b[j]:
                b[j] = alt[j]
            if alt[nu + j] > b[nc + j]:
                b[nc + j] = alt[nu + j]
        status, iters, fast, method = SOLVED, 0, False, "piqp"
        dv = None
        slacked = self.terminal == "slacked"
        if slacked and self.fast_path:
            if (self._N @ d - b).min() >= 0.0:  # unconstrained optimum is feasible: optimal
                dv, fast, method = d.copy(), True, "unconstrained"
                self._mask[:] = False
            else:
                r = self._dual_active_set(d, b)
                if r is not None:
                    dv, self._mask, iters = r
                    fast, method = True, "active-set"
        if dv is None:
            hl, hu = b[:nc], -b[nc:]
            c = self._LwT2 @ kz
            if slacked:
                self._solver.update(c=c, h_l=hl, h_u=hu)
            else:
                self._solver.update(c=c, b=-sz, h_l=hl, h_u=hu)
            st = self._solver.solve()
            res = self._solver.result
            iters = int(res.info.iter)
            status = _PIQP_STATUS.get(st, NUMERICS)
            dv = res.x
            if status == SOLVED and np.isfinite(dv).all():
                if slacked:
                    dv, mask = self._polish(dv, d, b, res)
                    # warm start of the next active-set solve: what piqp found active
                    self._mask = mask if mask is not None else np.zeros(2 * nc, dtype=bool)
                dv = dv.copy()
            else:
                if status == SOLVED:
                    status = NUMERICS
                dv = self.fallback(w[self._nz:]).ravel()
                status |= FALLBACK
                method = "fallback"
        if status == SOLVED and method != "unconstrained":
            # clip round-off outside the move box; the sum constraints hold to 1e-10
            np.clip(dv, b[:dv.size], -b[nc:nc + dv.size], out=dv)
        q = self._M2 @ dv
        a, bb, ns = self._ns
        sl = q[:ns] + sz
        r = q[ns:] + kz
        return Solution(du=dv.reshape(self.m, nu), delta_y=sl[:a], delta_un=sl[a:bb], delta_i=sl[bb:],
                        cost=float(r @ r), status=int(status), iterations=iters,
                        solve_time=time.perf_counter() - t0, u_prev=w[self._nz:], fast_path=fast,
                        method=method)
