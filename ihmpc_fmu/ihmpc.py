"""The chapter's stabilizing IHMPC (Problem 1) as a dense QP solved with piqp.

Decision variables of Problem 1 are the moves ``du(k..k+m-1)`` and the slacks
``delta_y, delta_un, delta_i``.  The terminal equalities (8)-(10) fix the slacks as affine
functions of the moves,

    delta_y = x_s(k+m) - y_sp,    delta_un = x_un(k+m),    delta_i = x_i(k+m),

so they are eliminated and the QP is in the ``m nu`` moves only (the same problem).  With
``terminal="hard"`` there are no slacks: (8)-(10) with delta = 0 are equality constraints.

Everything that does not depend on ``(x, u_prev, y_sp)`` is built in ``__init__``; a solve
forms a few matrix-vector products, tries the unconstrained optimum (exact when it meets
every constraint: the problem is convex) and otherwise calls a piqp dense solver set up once.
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
        satisfies every constraint, else (2) run a few iterations of a primal-dual active-set
        method warm-started with the previous sample's active set, returning its point only
        if it satisfies the KKT conditions of the QP (primal feasible to 1e-10, multipliers of
        the right sign): the same optimum as piqp (the QP is strictly convex), faster.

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

        # stacked maps for the hot path: z = [x; y_sp]
        self._KZ = np.hstack([self._Kxw, self._Kyw])  # residual constant = KZ @ z
        self._GZ = np.hstack([self._Gx, self._Gy])  # unconstrained optimum = GZ @ z
        self._LwT2 = 2.0 * self._Lw.T
        ns = ny + nun + ni
        self._ns = (ny, ny + nun, ns)
        self._SD = np.vstack([self._Es[0], self._Eun[0], self._Ei[0]])  # slacks = SD du + SZ z
        self._SZ = np.vstack([np.hstack([self._Es[1], -np.eye(ny)]),
                              np.hstack([self._Eun[1], np.zeros((nun, ny))]),
                              np.hstack([self._Ei[1], np.zeros((ni, ny))])])
        self._uidx = np.tile(np.arange(nu), m)
        self._Ibox = np.eye(nv)
        self._ws = np.zeros(2 * nv - nu, dtype=np.int8)  # active-set warm start: -1 lower, +1 upper
        self._ws_cache = {}
        self._solver = piqp.DenseSolver()
        s = self._solver.settings
        s.max_iter = 200
        s.eps_abs = 1e-9
        s.eps_rel = 1e-10
        s.compute_timings = False
        c0 = np.zeros(nv)
        P = np.asfortranarray(self._P)
        # all inequalities (14) as one stack G2 = [I; T without its first block row] (the first
        # block row of T is the identity: u(k) = u_prev + du(k) bounds are folded into the box
        # of du(k), so no constraint is duplicated):
        #   h_l = [max(-du_max, u_min - u_prev), -du_max ..; u_min - u_prev ..], h_u likewise
        self._G2 = np.vstack([np.eye(nv), self._T[nu:]])
        self._Pinv = np.linalg.inv(self._P)
        G = np.asfortranarray(self._G2)
        hl0 = np.concatenate([self._xl, self._umin_t[nu:]])
        hu0 = np.concatenate([self._xu, self._umax_t[nu:]])
        if terminal == "hard":
            E = np.vstack([self._Es[0], self._Eun[0], self._Ei[0]])
            self._Eeq = np.asfortranarray(E)
            self._solver.setup(P, c0, self._Eeq, np.zeros(E.shape[0]), G, hl0, hu0)
        else:
            self._solver.setup(P, c0, None, None, G, hl0, hu0)

    # ------------------------------------------------------------------ solve
    def reset(self) -> None:
        """Forget the active-set warm start (e.g. when the controller is re-engaged)."""
        self._ws[:] = 0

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

    def _polish(self, dv, x0, c, hl, hu, res):
        """Active-set polish of an interior-point solution ``dv``: solve the equality-constrained
        QP with the constraints piqp reports active (dual > slack), from the unconstrained
        optimum ``x0`` by a Schur complement; keep it only if feasible and no worse.  Makes
        bound-touching moves exact instead of about 1e-7 inside."""
        lo_act = res.z_l > res.s_l
        mask = lo_act | (res.z_u > res.s_u)
        na = np.count_nonzero(mask)
        if na > dv.size:
            return dv
        if na == 0:
            xp = x0
        else:
            Aa = self._G2[mask]
            rhs = np.where(lo_act, hl, hu)[mask]
            AP = Aa @ self._Pinv
            S = AP @ Aa.T
            try:
                xp = x0 + AP.T @ np.linalg.solve(S, rhs - Aa @ x0)
                xp += AP.T @ np.linalg.solve(S, rhs - Aa @ xp)  # one refinement step (P is ill-conditioned)
            except np.linalg.LinAlgError:
                return dv
        g = self._G2 @ xp
        tol = 1e-10
        if (g < hl - tol).any() or (g > hu + tol).any():
            return dv
        P = self._P
        qp = 0.5 * (xp @ P @ xp) + c @ xp
        qd = 0.5 * (dv @ P @ dv) + c @ dv
        return xp if qp <= qd + 1e-12 * (1.0 + abs(qd)) else dv

    def _working_set(self, state):
        """Cached factors of a working set: (idx, sign, rows into [hl; hu], Aa, AP, S^-1)."""
        key = state.tobytes()
        ent = self._ws_cache.get(key)
        if ent is None:
            idx = np.flatnonzero(state)
            sg = state[idx].astype(float)
            sel = idx + (sg > 0) * self._G2.shape[0]
            Aa = self._G2[idx]
            AP = Aa @ self._Pinv
            S = AP @ Aa.T
            try:
                Lc = np.linalg.cholesky(S)
                dg = np.diag(Lc)
                ok = dg.min() ** 2 > 1e-12 * np.diag(S).max()
            except np.linalg.LinAlgError:
                ok = False
            ent = (idx, sg, sel, Aa, AP, np.linalg.inv(S)) if ok else False  # False: dependent rows
            if len(self._ws_cache) > 256:
                self._ws_cache.clear()
            self._ws_cache[key] = ent
        return ent

    def _active_set(self, x0, hl, hu, max_iter=6):
        """Warm-started active-set solve of the slacked QP from the unconstrained optimum ``x0``.

        Each iteration solves the equality QP of the working set (Schur complement with one
        refinement step), then adds the most violated constraint or drops the multiplier of
        the wrong sign.  Returns (x, iterations) only when x satisfies the KKT conditions,
        else None (the caller then uses piqp)."""
        state = self._ws
        G2 = self._G2
        h = np.concatenate((hl, hu))
        tol_p = 1e-10
        for it in range(1, max_iter + 1):
            if state.any():
                ent = self._working_set(state)
                if ent is False:
                    return None
                idx, sg, sel, Aa, AP, Si = ent
                rhs = h[sel]
                lam = Si @ (rhs - Aa @ x0)
                x = x0 + AP.T @ lam
                r = rhs - Aa @ x
                dl = Si @ r  # one refinement step (P is ill-conditioned)
                lam += dl
                x += AP.T @ dl
                if np.abs(rhs - Aa @ x).max() > 1e-9:
                    return None
                bad = lam * sg  # > 0: multiplier of the wrong sign
                worst = int(bad.argmax())
                dual_ok = bad[worst] <= 1e-9 * (1.0 + np.abs(lam).max())
            else:
                x, dual_ok = x0, True
            g = G2 @ x
            vl, vu = hl - g, g - hu
            il, iu = int(vl.argmax()), int(vu.argmax())
            if vl[il] > tol_p or vu[iu] > tol_p:
                if vl[il] >= vu[iu]:
                    if state[il] != 0:
                        return None
                    state[il] = -1
                else:
                    if state[iu] != 0:
                        return None
                    state[iu] = 1
                continue
            if dual_ok:
                return x, it
            state[idx[worst]] = 0
        return None

    def solve(self, x, u_prev, y_sp) -> Solution:
        """Solve Problem 1 at OPOM state ``x`` (nx,), last input ``u_prev`` (nu,) V, set point ``y_sp`` (ny,).

        Returns a :class:`Solution`; never NaN.  Non-finite or mis-shaped arguments raise
        ``ValueError`` naming the argument.
        """
        t0 = time.perf_counter()
        md = self.model
        x = self._check("x", x, md.nx)
        u_prev = self._check("u_prev", u_prev, md.nu)
        y_sp = self._check("y_sp", y_sp, md.ny)
        z = np.concatenate((x, y_sp))
        kz = self._KZ @ z
        up = u_prev[self._uidx]
        nu = md.nu
        hl = np.concatenate((self._xl, self._umin_t[nu:] - up[nu:]))
        hu = np.concatenate((self._xu, self._umax_t[nu:] - up[nu:]))
        hl[:nu] = np.maximum(hl[:nu], self._umin_t[:nu] - u_prev)
        hu[:nu] = np.minimum(hu[:nu], self._umax_t[:nu] - u_prev)
        status, iters, fast, method = SOLVED, 0, False, "piqp"
        dv = None
        slacked = self.terminal == "slacked"
        if slacked:
            d = self._GZ @ z  # unconstrained optimum
            if self.fast_path:
                g = self._G2 @ d
                if (g >= hl).all() and (g <= hu).all():
                    dv, fast, method = d, True, "unconstrained"
                    self._ws[:] = 0
                else:
                    ws_prev = self._ws.copy()
                    r = self._active_set(d, hl, hu)
                    if r is not None:
                        dv, iters = r
                        fast, method = True, "active-set"
                    else:
                        self._ws = ws_prev
        if dv is None:
            method = "piqp"
            c = self._LwT2 @ kz
            if slacked:
                self._solver.update(c=c, h_l=hl, h_u=hu)
            else:
                self._solver.update(c=c, b=-(self._SZ @ z), h_l=hl, h_u=hu)
            st = self._solver.solve()
            res = self._solver.result
            iters = int(res.info.iter)
            status = _PIQP_STATUS.get(st, NUMERICS)
            dv = res.x
            if status == SOLVED and np.isfinite(dv).all():
                if slacked:
                    dv = self._polish(dv, d, c, hl, hu, res)
                    # warm start of the next active-set solve: what piqp found active
                    self._ws = np.where(res.z_l > res.s_l, -1, np.where(res.z_u > res.s_u, 1, 0)).astype(np.int8)
                # clip round-off outside the move box; the sum constraints hold to solver tolerance
                dv = np.clip(dv, hl[:dv.size], hu[:dv.size])
            else:
                if status == SOLVED:
                    status = NUMERICS
                dv = self.fallback(u_prev).ravel()
                status |= FALLBACK
                method = "fallback"
        sl = self._SD @ dv + self._SZ @ z
        a, b, _ = self._ns
        dy, dun, di = sl[:a], sl[a:b], sl[b:]
        r = self._Lw @ dv + kz
        cost = float(r @ r)
        return Solution(du=dv.reshape(self.m, md.nu), delta_y=dy, delta_un=dun, delta_i=di, cost=cost,
                        status=int(status), iterations=iters, solve_time=time.perf_counter() - t0,
                        u_prev=u_prev, fast_path=fast, method=method)
