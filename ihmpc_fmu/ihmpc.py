"""The chapter's stabilizing IHMPC (Problem 1) as a dense QP solved with DAQP (piqp as the second solver).

Decision variables of Problem 1 are the moves ``du(k..k+m-1)`` and the slacks
``delta_y, delta_un, delta_i``.  The terminal equalities (8)-(10) fix the slacks as affine
functions of the moves,

    delta_y = x_s(k+m) - y_sp,    delta_un = x_un(k+m),    delta_i = x_i(k+m),

so they are eliminated and the QP is in the ``m nu`` moves only (the same problem).  With
``terminal="hard"`` there are no slacks: (8)-(10) with delta = 0 are equality constraints.

Everything that does not depend on ``(x, u_prev, y_sp)`` is built in ``__init__``; a solve
forms the linear cost term and the bounds, then runs DAQP (a dual active-set method, the same C
code as the native runtime in :mod:`ihmpc_fmu.native`), warm-started from the previous sample's
active set.  piqp (dense, set up once) solves the hard-terminal variant, and the slacked one when
DAQP fails; when that fails too, a safe fallback move is returned.  The condensing is in
:mod:`ihmpc_fmu.condensing`; :meth:`IHMPC.qp_data` hands one sample's QP to any other solver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import daqp
import numpy as np
import piqp
import scipy.linalg

from .condensing import QPData, condense, terminal_weight, travel_rows
from .condensing import fit_matrix as _fit
from .condensing import fit_vector as _fitv
from .fixed_order import active_set_gain, rowsum
from .opom import OPOM
from .tuning import Tuning

__all__ = ["IHMPC", "Solution", "QPData", "SOLVED", "MAX_ITER", "INFEASIBLE", "NUMERICS", "FALLBACK",
           "DAQP_SETTINGS", "PIQP_SETTINGS", "terminal_weight", "rowsum", "active_set_gain"]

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

_BIG = 1e30  # stands for an infinite input bound (DAQP's DAQP_INF)

LAM_ZERO = 1e-12  #: |multiplier| above which a row counts as active (DAQP's daqp_dual_init_active)
DAQP_OPTIMAL = (1, 4)  #: DAQP exit flags accepted as the optimum (optimal; optimal to round-off)
_DAQP_STATUS = {-1: INFEASIBLE, -4: MAX_ITER}
#: DAQP settings shared with the native runtime (ihmpc_fmu/native): primal feasibility to 1e-10 V
DAQP_SETTINGS = {"primal_tol": 1e-10, "iter_limit": 1000}
#: piqp's settings: 1e-9 residuals leave the cost up to about 1e-5 above the optimum, 2e-3 on small
#: costs (cond(P) = 3.7e8); tighter settings stall on small cases
PIQP_SETTINGS = {"max_iter": 200, "eps_abs": 1e-9, "eps_rel": 1e-10, "compute_timings": False}


@dataclass
class Solution:
    """Result of :meth:`IHMPC.solve`.

    du : (m, nu) moves du(k+j|k), V;  delta_y (ny,), delta_un (nun,), delta_i (ni,) slacks;
    cost : J_k of Problem 1 (all terms, >= 0);  status : SOLVED (0) or MAX_ITER / INFEASIBLE /
    NUMERICS, with the FALLBACK flag (16) OR-ed in when ``du`` is the safe fallback move;
    iterations : DAQP's or piqp's iterations;  solve_time : s (wall clock inside ``solve``);
    u_prev : (nu,) the input the moves start from;  fast_path : True if DAQP solved it;
    method : ``"unconstrained"`` (DAQP, no constraint active), ``"active-set"`` (DAQP, some
    active), ``"piqp"`` or ``"fallback"``;  travel_slack : eps of the arm-travel constraint, rad (0
    without one: ``Tuning.theta_max`` inf).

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
    travel_slack: float = 0.0

    @property
    def u(self) -> np.ndarray:
        """The input to apply now, ``u_prev + du[0]`` (nu,), V."""
        return self.u_prev + self.du[0]

    @property
    def solved(self) -> bool:
        return self.status == SOLVED

    def __iter__(self):
        return iter((self.du, self.delta_y, self.delta_un, self.delta_i, self.cost, self.status))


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
        Slacked variant only.  Solve with DAQP (warm-started from the previous sample's active
        set), piqp only when DAQP fails.  ``False``: piqp every sample (the independent check).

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
        if tuning.realization != model.realization:  # S_un, S_i would be read in the other states' units
            raise ValueError(f"tuning field 'realization' = {tuning.realization!r} differs from the model's "
                             f"{model.realization!r}: the slack weights are in the units of its states")
        self.model, self.terminal, self.fast_path = model, terminal, bool(fast_path)
        ny, nu, nx = model.ny, model.nu, model.nx
        nun, ni = model.nun, model.ni
        m = self.m = tuning.m
        self.Qy = _fit("Qy", tuning.Qy, ny)
        self.R = _fit("R", tuning.R, nu)
        self.Sy = _fit("Sy", tuning.Sy, ny)
        self.Sun = _fit("Sun", tuning.Sun, nun)
        self.Si = _fit("Si", tuning.Si, ni)
        _fit("Qk", tuning.Qk, nx)
        _fit("Rk", tuning.Rk, ny)
        _fit("Qd", tuning.Qd, nu)
        self.du_max = _fitv("du_max", tuning.du_max, nu)
        self.u_min = _fitv("u_min", tuning.u_min, nu)
        self.u_max = _fitv("u_max", tuning.u_max, nu)
        self.tuning = tuning
        self.Qbar = terminal_weight(model, self.Qy)  # Eq. 12

        nm = m * nu
        cd = condense(model, m, terminal, self.Qy, self.R, self.Sy, self.Sun, self.Si, self.Qbar)
        self._Phi_m, self._Gam_m = cd.Phi_m, cd.Gam_m
        self._Lw, self._Kxw, self._Kyw = cd.Lw, cd.Kxw, cd.Kyw
        # arm travel (not in the chapter): |theta(k+j)| <= theta_max + eps at the travel points, eps >= 0 one
        # more variable with the cost S_theta eps^2 (one more residual row), so the QP stays feasible
        self.theta_max = float(tuning.theta_max)
        pts = tuning.travel_points
        self._ne, self._nt = (1, len(pts)) if pts else (0, 0)
        nv = self._nv = nm + self._ne
        if self._ne:
            self._Lw = np.block([[self._Lw, np.zeros((self._Lw.shape[0], 1))],
                                 [np.zeros((1, nm)), np.full((1, 1), np.sqrt(tuning.S_theta))]])
            self._Kxw = np.vstack([self._Kxw, np.zeros((1, nx))])
            self._Kyw = np.vstack([self._Kyw, np.zeros((1, ny))])
        # J = || Lw du + Kxw x + Kyw y_sp ||^2 ; QP: 1/2 du' P du + c' du
        self._P = 2.0 * self._Lw.T @ self._Lw
        self._P = 0.5 * (self._P + self._P.T)
        # unconstrained optimum du* = Gx x + Gy y_sp (least squares, via the pseudo-inverse)
        pinv = np.linalg.pinv(self._Lw, rcond=1e-15)
        self._Gx = -pinv @ self._Kxw
        self._Gy = -pinv @ self._Kyw
        Th_du, Th_x, Th_y = travel_rows(model, m, pts, self._Gx[:nu], self._Gy[:nu])
        self._Es, self._Eun, self._Ei = ((np.hstack([E[0], np.zeros((E[0].shape[0], self._ne))]), E[1])
                                         for E in (cd.Es, cd.Eun, cd.Ei))  # terminal maps for the slacks
        # input constraints (14): u_min <= u_prev + T du <= u_max, |du| <= du_max
        self._T = np.hstack([np.kron(np.tril(np.ones((m, m))), np.eye(nu)), np.zeros((nm, self._ne))])
        umin = np.where(np.isfinite(self.u_min), self.u_min, -_BIG)
        umax = np.where(np.isfinite(self.u_max), self.u_max, _BIG)

        # ---- constant data of the hot path (contiguous arrays, built once) ----
        # Inequalities (14) as DAQP's two-sided rows: the nv moves are simple bounds (the bounds on
        # u(k) = u_prev + du(k) folded into the box of du(k), so no row is duplicated) and the
        # m - 1 later inputs u(k+j) = u_prev + sum du are the general rows A_gen = T without its
        # first block row.
        # then the travel rows: theta(k+j) - eps <= theta_max, theta(k+j) + eps >= -theta_max (free response
        # Th_x x moved to the bounds)
        e = np.ones((self._nt, self._ne))
        self._G2 = np.vstack([np.eye(nv), self._T[nu:], np.hstack([Th_du, -e]), np.hstack([Th_du, e])])
        self._nsum = (m - 1) * nu
        self._nc = self._G2.shape[0]
        self._A_gen = np.ascontiguousarray(self._G2[nv:])
        ns = ny + nun + ni
        self._ns = (ny, ny + nun, ns)
        self._SD = np.vstack([self._Es[0], self._Eun[0], self._Ei[0]])  # slacks = SD du + SZ z
        self._SZ = np.ascontiguousarray(np.vstack([np.hstack([self._Es[1], -np.eye(ny)]),
                                                   np.hstack([self._Eun[1], np.zeros((nun, ny))]),
                                                   np.hstack([self._Ei[1], np.zeros((ni, ny))])]))
        self._KZ = np.ascontiguousarray(np.hstack([self._Kxw, self._Kyw]))  # residual = Lw du + KZ z
        self._Fz = np.ascontiguousarray(2.0 * self._Lw.T @ self._KZ)  # linear cost term c = Fz z
        self._M2 = np.ascontiguousarray(np.vstack([self._SD, self._Lw]))  # [slacks; residual] = M2 du + ..
        self._nz = nx + ny
        self._umin, self._umax = umin, umax
        self._du_box = np.concatenate([np.tile(self.du_max, m), np.full(self._ne, _BIG)])
        nt, tm = self._nt, self.theta_max
        self._lo0 = np.concatenate([-self._du_box[:nm], np.zeros(self._ne), np.tile(umin, m - 1),
                                    np.full(nt, -_BIG), np.full(nt, -tm)])
        self._hi0 = np.concatenate([self._du_box, np.tile(umax, m - 1), np.full(nt, tm), np.full(nt, _BIG)])

        # The answer is recomputed on DAQP's active set by fixed-order arithmetic (rowsum, active_set_gain), so
        # that it does not depend on how DAQP was compiled: the native runtime repeats it bit for bit.
        Rl = np.linalg.qr(self._Lw, mode="r")
        Rinv = scipy.linalg.solve_triangular(Rl, np.eye(nv))
        Pinv = 0.5 * (Rinv @ Rinv.T)  # P^-1 from the triangular factor of Lw: cond(P) = 3.7e8
        self._Gz = np.ascontiguousarray(np.hstack([self._Gx, self._Gy]))  # unconstrained optimum = Gz z
        # [c; slacks; residual; unconstrained optimum d0; its rows G d0] = Mz z + [0; SD du; Lw du; 0; 0]:
        # one product a sample
        # then the free response of theta at the travel points
        self._Mz = np.ascontiguousarray(np.vstack([self._Fz, self._SZ, self._KZ, self._Gz, self._G2 @ self._Gz,
                                                   np.hstack([Th_x, Th_y])]))
        self._PG = np.ascontiguousarray(Pinv @ self._G2.T)  # P^-1 G'
        GPG = self._G2 @ self._PG
        self._GPG = np.ascontiguousarray(0.5 * (GPG + GPG.T))  # G P^-1 G'
        self._G2 = np.ascontiguousarray(self._G2)
        self._gains = {}  # active_set_gain by active rows

        self._daqp = daqp.Model()
        self._daqp.settings = DAQP_SETTINGS
        # set up with bounds that always hold (the box of the moves, free sums): each solve sets the real ones
        free = np.full(self._nc - nv, _BIG)
        flag, _ = self._daqp.setup(np.ascontiguousarray(self._P), np.zeros(nv), self._A_gen,
                                   np.concatenate([self._du_box, free]), np.concatenate([self._lo0[:nv], -free]),
                                   np.zeros(self._nc, dtype=np.intc))
        if flag < 0:
            raise ValueError(f"DAQP refused the QP (exit flag {flag}): the Hessian is not positive definite")
        self._sense = np.zeros(self._nc, dtype=np.intc)  # warm start: the last solve's active set

        self._solver = piqp.DenseSolver()
        for k, v in PIQP_SETTINGS.items():
            setattr(self._solver.settings, k, v)
        c0 = np.zeros(nv)
        P = np.asfortranarray(self._P)
        G = np.asfortranarray(self._G2)
        hl0, hu0 = self._lo0, self._hi0  # the rows (14) at u_prev = 0
        if terminal == "hard":
            self._Eeq = np.asfortranarray(self._SD)
            self._solver.setup(P, c0, self._Eeq, np.zeros(self._SD.shape[0]), G, hl0, hu0)
        else:
            self._solver.setup(P, c0, None, None, G, hl0, hu0)

    # ------------------------------------------------------------------ solve
    def reset(self) -> None:
        """Forget the active-set warm start (e.g. when the controller is re-engaged)."""
        self._sense[:] = 0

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

    def bounds(self, u_prev):
        """(lower, upper) of the QP's rows (14) at ``u_prev`` (nu,): the m nu moves, then u(k+1..k+m-1) - u_prev.

        The bound on u(k) is folded into the box of du(k); an infinite input limit is 1e30 (DAQP's infinity).
        """
        nu, nv, ns = self.model.nu, self._nv, self._nsum
        shift = u_prev if nu == 1 else np.tile(u_prev, self.m - 1)
        lo, hi = self._lo0.copy(), self._hi0.copy()  # [-du_max ..; u_min ..], [du_max ..; u_max ..]
        lo[nv:nv + ns] -= shift
        hi[nv:nv + ns] -= shift
        lo[:nu] = np.maximum(lo[:nu], lo[nv:nv + nu] if self.m > 1 else self._umin - u_prev)
        hi[:nu] = np.minimum(hi[:nu], hi[nv:nv + nu] if self.m > 1 else self._umax - u_prev)
        return lo, hi

    def slacks(self, du_vec, x, y_sp):
        """(delta_y, delta_un, delta_i) implied by Eqs. 8-10 for the stacked moves ``du_vec``."""
        du_vec = self._full(du_vec)
        return (self._Es[0] @ du_vec + self._Es[1] @ x - y_sp,
                self._Eun[0] @ du_vec + self._Eun[1] @ x,
                self._Ei[0] @ du_vec + self._Ei[1] @ x)

    def objective(self, du_vec, x, y_sp) -> float:
        """J_k of Problem 1 (Eq. 3 finite form) at the stacked moves ``du_vec`` (m nu,; or with the travel slack)."""
        du_vec = self._full(du_vec)
        r = self._Lw @ du_vec + self._Kxw @ x + self._Kyw @ y_sp
        return float(r @ r)

    def _full(self, du_vec):
        """The QP's variables from the moves (m nu,) or the variables themselves: the travel slack 0 if absent."""
        du_vec = np.asarray(du_vec, dtype=float)
        return np.concatenate([du_vec, np.zeros(self._ne)]) if du_vec.size == self.m * self.model.nu else du_vec

    def _sample(self, x, u_prev, y_sp):
        """This sample's vectors: u_prev, the linear cost c, the slacks' offsets sz, the residual's offset
        kz, the unconstrained optimum d0 and its rows g0, the rows' bounds lo, hi (one product: Mz z)."""
        nz = self._nz
        w = self._args(x, u_prev, y_sp)
        z, up = w[:nz], w[nz:]
        nv, ns, nc, nt = self._nv, self._ns[2], self._nc, self._nt
        cz = rowsum(self._Mz, z)
        nr = self._KZ.shape[0]
        c, sz, kz = cz[:nv], cz[nv:nv + ns], cz[nv + ns:nv + ns + nr]
        d0, g0 = cz[nv + ns + nr:2 * nv + ns + nr], cz[2 * nv + ns + nr:2 * nv + ns + nr + nc]
        lo, hi = self.bounds(up)
        if nt:  # the travel rows' bounds less theta's free response
            free = cz[2 * nv + ns + nr + nc:]
            a = nc - 2 * nt
            hi[a:a + nt] -= free
            lo[a + nt:] -= free
        return up, c, sz, kz, d0, g0, lo, hi

    def qp_data(self, x, u_prev, y_sp) -> QPData:
        """The QP that :meth:`solve` solves at ``(x, u_prev, y_sp)`` (same arguments), as a :class:`QPData`:
        any QP solver given it finds the same optimum (moves and cost)."""
        up, c, sz, kz, *_, lo, hi = self._sample(x, u_prev, y_sp)
        inf = np.abs(np.concatenate([lo, hi])) >= _BIG
        lo, hi = np.where(inf[:lo.size], -np.inf, lo), np.where(inf[lo.size:], np.inf, hi)
        hard = self.terminal == "hard"
        return QPData(P=self._P.copy(), q=c.copy(), G=self._G2.copy(), lower=lo, upper=hi,
                      A=self._SD.copy() if hard else None, b=-sz if hard else None, constant=float(kz @ kz))

    def fallback(self, u_prev) -> np.ndarray:
        """A move sequence (m, nu) meeting every input constraint: hold u, or walk back into the box."""
        du = np.zeros((self.m, self.model.nu))
        u = np.array(u_prev, dtype=float)
        for j in range(self.m):
            target = np.clip(u, self.u_min, self.u_max)
            du[j] = np.clip(target - u, -self.du_max, self.du_max)
            u = u + du[j]
        return du

    def _gain(self, idx):
        """Cached :func:`active_set_gain` of the active rows ``idx`` (None if they are dependent)."""
        key = idx.tobytes()
        if key not in self._gains:
            if len(self._gains) >= 4096:
                self._gains.clear()
            W = active_set_gain(self._PG, self._GPG, idx)
            self._gains[key] = None if W is None else (W, np.ascontiguousarray(self._G2[idx]))
        return self._gains[key]

    def _solve_daqp(self, c, lo, hi, d0, g0):
        """DAQP warm-started from the last solve's active set: (du or None, status, iterations, active rows).

        The unconstrained optimum is the answer when it meets every row (DAQP not called); otherwise DAQP
        finds the active set and the moves are the optimum on that set from the unconstrained optimum, with
        one refinement step (P is ill-conditioned), by fixed-order arithmetic."""
        if (g0 >= lo).all() and (g0 <= hi).all():  # d0 = unconstrained optimum, g0 = its rows
            self._sense[:] = 0
            return d0, SOLVED, 0, 0
        d = self._daqp
        flag = d.update(f=c, bupper=hi, blower=lo, sense=self._sense)
        if flag < 0:  # inconsistent bounds (u_prev outside [u_min, u_max] by more than du_max)
            self._sense[:] = 0
            return None, _DAQP_STATUS.get(flag, NUMERICS), 0, 0
        dv, _, flag, info = d.solve()
        lam = info["lam"]
        if flag not in DAQP_OPTIMAL or not np.isfinite(dv).all():
            self._sense[:] = 0
            return None, _DAQP_STATUS.get(flag, NUMERICS), int(info["iterations"]), 0
        # the next solve starts from this active set (DAQP's daqp_dual_init_active: lam < 0 = lower bound)
        sense = self._sense
        np.add(lam > LAM_ZERO, 3 * (lam < -LAM_ZERO), out=sense, casting="unsafe")
        idx = np.flatnonzero(sense)
        gain = self._gain(idx) if idx.size else None
        if idx.size == 0:
            dv = d0
        elif gain is not None:
            W, GA = gain
            bA = np.where(sense[idx] == 1, hi[idx], lo[idx])
            dv = d0 + rowsum(W, bA - rowsum(GA, d0))
            dv = dv + rowsum(W, bA - rowsum(GA, dv))
        nv = dv.size
        np.clip(dv, lo[:nv], hi[:nv], out=dv)  # round-off outside the move box
        return dv, SOLVED, int(info["iterations"]), idx.size

    def _solve_piqp(self, c, lo, hi, sz):
        if self.terminal == "slacked":
            self._solver.update(c=c, h_l=lo, h_u=hi)
        else:
            self._solver.update(c=c, b=-sz, h_l=lo, h_u=hi)
        st = self._solver.solve()
        res = self._solver.result
        status = _PIQP_STATUS.get(st, NUMERICS)
        dv = res.x.copy()
        if status == SOLVED and not np.isfinite(dv).all():
            status = NUMERICS
        return (dv if status == SOLVED else None), status, int(res.info.iter)

    def solve(self, x, u_prev, y_sp) -> Solution:
        """Solve Problem 1 at OPOM state ``x`` (nx,), last input ``u_prev`` (nu,) V, set point ``y_sp`` (ny,).

        Returns a :class:`Solution`; never NaN.  Non-finite or mis-shaped arguments raise
        ``ValueError`` naming the argument.
        """
        t0 = time.perf_counter()
        up, c, sz, kz, d0, g0, lo, hi = self._sample(x, u_prev, y_sp)
        nv, (a, bb, ns) = self._nv, self._ns
        dv, fast, method = None, False, "piqp"
        if self.terminal == "slacked" and self.fast_path:
            dv, status, iters, active = self._solve_daqp(c, lo, hi, d0, g0)
            if dv is not None:
                fast, method = True, "active-set" if active else "unconstrained"
        if dv is None:
            dv, status, iters = self._solve_piqp(c, lo, hi, sz)
        if dv is None:
            dv = np.concatenate([self.fallback(up).ravel(), np.zeros(self._ne)])
            status |= FALLBACK
            method = "fallback"
        elif method == "piqp":
            np.clip(dv, lo[:nv], hi[:nv], out=dv)  # round-off outside the move box
        q = rowsum(self._M2, dv)
        sl = q[:ns] + sz
        r = q[ns:] + kz
        nm = self.m * self.model.nu
        return Solution(du=dv[:nm].reshape(self.m, self.model.nu), delta_y=sl[:a], delta_un=sl[a:bb],
                        delta_i=sl[bb:], cost=float((r * r).sum()), status=int(status), iterations=iters,
                        solve_time=time.perf_counter() - t0, u_prev=up, fast_path=fast, method=method,
                        travel_slack=float(dv[nm]) if self._ne else 0.0)
