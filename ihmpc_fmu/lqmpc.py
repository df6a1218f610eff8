"""The practitioner's peer of the IHMPC: a condensed LQ-MPC with a steady-state Kalman filter.

Written the way it is usually written for the rotary pendulum (the practitioner's baseline): the 4-state
linearization ``p.linearization()`` discretized with a zero-order hold at ``dt``, extended with the
last input so that the decision variable is the move ``du``; the output weight ``Qy`` on
``[theta - theta_ref, alpha]``, the move weight ``R``, a Riccati terminal cost (the DARE of the
extended model), ``|du| <= du_max`` and ``|u| <= u_max`` over the horizon, one dense QP a sample
solved by DAQP; a steady-state Kalman filter on the same linear model; no integral action.
"""

from __future__ import annotations

import math
import numbers
import time

import daqp
import numpy as np
import scipy.linalg

from . import snapshot_check as check
from .fixed_order import active_set_gain, rowsum
from .ihmpc import DAQP_OPTIMAL, DAQP_SETTINGS, FALLBACK, INFEASIBLE, LAM_ZERO, MAX_ITER, NUMERICS, SOLVED
from .measurement import MAX_BAD_SAMPLES, MeasurementBounds, MeasurementGate, bad_sample_limit, ramp_to_zero
from .outputs import BALANCE, FAULT, QP_NOT_RUN, ControllerOutput
from .supervisor import wrap_angle

__all__ = ["LQMPCBalance"]

#: Kalman process noise on [theta, alpha, theta_dot, alpha_dot] (rad^2, (rad/s)^2 per sample) when none is given
DEFAULT_QK = (1e-6, 1e-6, 1e-2, 1e-2)
#: Kalman measurement noise, rad^2: one count of a 4096-count encoder, squared (as ``Tuning().Rk``)
DEFAULT_RK = (2.4e-6, 2.4e-6)
_DAQP_FLAGS = {-1: INFEASIBLE, -4: MAX_ITER}


def _weight(name: str, value, n: int, definite: bool) -> np.ndarray:
    """``value`` as an (n, n) symmetric weight: n diagonal values or an (n, n) matrix, >= 0 (> 0 if ``definite``)."""
    M = np.asarray(value, dtype=float)
    M = np.diag(M) if M.ndim == 1 and M.size == n else M
    if M.shape != (n, n) or not np.isfinite(M).all() or not np.allclose(M, M.T):
        raise ValueError(f"{name} must be {n} diagonal values or a symmetric ({n}, {n}) matrix, got {value!r}")
    low = float(np.min(np.linalg.eigvalsh(M)))
    if low < 0 or (definite and low <= 0):
        raise ValueError(f"{name} must be positive {'definite' if definite else 'semi-definite'}, got {value!r}")
    return M


def _root(M: np.ndarray) -> np.ndarray:
    """A factor S of the symmetric positive semi-definite ``M``: ``S' S = M`` (to round-off)."""
    w, V = np.linalg.eigh(M)
    return np.sqrt(np.maximum(w, 0.0))[:, None] * V.T


def _positive(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r} {unit} must be a finite number > 0")
    return float(value)


class LQMPCBalance:
    """Condensed LQ-MPC with a steady-state Kalman filter, a balance controller block.

    Parameters (SI)
    ---------------
    params : PendulumParameters
        The controller's model; ``params.linearization()`` about upright.
    dt : float
        Sample time, s.
    horizon : int
        N, the prediction and control horizon (moves du(k..k+N-1)), 1..200.
    Qy : 2 values or (2, 2)
        Output weight on ``[theta - theta_ref, alpha]``, 1/rad^2 (positive semi-definite).
    R : float
        Move weight, 1/V^2 (> 0).
    du_max, u_max : float
        ``|du| <= du_max`` V a sample and ``|u| <= u_max`` V on every move of the horizon.
    Qk : 4 values or (4, 4), optional
        Kalman process noise on ``[theta, alpha, theta_dot, alpha_dot]`` (default ``DEFAULT_QK``).
    Rk : 2 values or (2, 2), optional
        Kalman measurement noise on ``[theta, alpha]``, rad^2 (default ``DEFAULT_RK``).

    The model: ``z(k+1) = Ad z(k) + Bd u(k)``, ``y = C z`` (``params.discretization(dt)`` and the C
    of ``params.linearization()``); extended with the last input, ``xi = [z - z_ref; u(k-1)]`` (5,),
    ``z_ref = [theta_ref, 0, 0, 0]`` (the arm is an
    integrator: every theta is an equilibrium at 0 V), ``xi(k+1) = Ae xi(k) + Be du(k)``.  Cost
    ``J = sum_{j=1}^{N-1} xi_j' Q xi_j + xi_N' P xi_N + R sum_{j=0}^{N-1} du_j^2`` with
    ``Q = Ce' Qy Ce`` and ``P`` the DARE solution of ``(Ae, Be, Q, R)`` (``self.P``, 5 x 5): without
    active constraints the first move is the infinite-horizon LQR's.  Condensed once:
    ``J = dv' H dv + 2 (F xi0)' dv + xi0' M xi0`` over ``dv`` (N,), with the rows
    ``-u_max <= u(k-1) + sum_{i<=j} du_i <= u_max``.  As the IHMPC's, the QP is solved in fixed-order
    arithmetic (``ihmpc_fmu.fixed_order``) so that the native runtime repeats it bit for bit: the
    unconstrained optimum when it meets every row, else the optimum on DAQP's active set; ``J`` is
    ``|Lr dv + Kr xi0|^2`` (``self.cost_map`` = ``[Lr Kr]``, a factor of the cost's matrix).

    The Kalman filter (current estimate): ``L = S C' (C S C' + Rk)^-1`` (``self.L``, 4 x 2) with
    ``S`` the filter DARE's solution (``self.S``); correct ``z(k|k) = z(k|k-1) + L (y - C z(k|k-1))``,
    predict ``z(k+1|k) = Ad z(k|k) + Bd u(k)``.  The first ``step`` after ``reset`` starts it at
    the measured angles at rest; :meth:`hand_over` starts it from a known state and input.

    ``step`` returns a ``ControllerOutput``: mode ``BALANCE``, slacks 0, ``cost`` J at the optimum,
    ``qp_status`` 0 solved, else the DAQP failure (``ihmpc.INFEASIBLE``, ``MAX_ITER``, ``NUMERICS``)
    with the ``FALLBACK`` flag: the move is then the safe one (hold the input, or walk back into
    ``|u| <= u_max`` within ``du_max``).  A bad sample (non-finite, implausible:
    ``ihmpc_fmu.measurement``) holds the input (the filter predicts over it) and says so in
    ``fault``; more than ``max_bad_samples`` in a row (or more than one in five: the leaky count)
    latch ``FAULT`` and ramp the input to 0 V.
    """

    def __init__(self, params, dt: float = 0.002, horizon: int = 20, Qy=(1.0, 600.0), R=0.098,
                 du_max: float = 1.0, u_max: float = 12.0, Qk=None, Rk=None,
                 max_bad_samples: int = MAX_BAD_SAMPLES):
        self.dt = _positive("dt", dt, "s")
        if isinstance(horizon, bool) or not isinstance(horizon, numbers.Integral) or not 1 <= horizon <= 200:
            raise ValueError(f"horizon = {horizon!r} must be an integer in 1..200 (moves)")
        self.horizon = N = int(horizon)
        self.Qy = _weight("Qy", Qy, 2, definite=False)
        self.R = _positive("R", R, "1/V^2")
        self.du_max = _positive("du_max", du_max, "V")
        self.u_max = _positive("u_max", u_max, "V")
        self.Qk = _weight("Qk", DEFAULT_QK if Qk is None else Qk, 4, definite=False)
        self.Rk = _weight("Rk", DEFAULT_RK if Rk is None else Rk, 2, definite=True)
        self.Ad, self.Bd = Ad, Bd = params.discretization(self.dt)
        self.max_bad_samples = bad_sample_limit(max_bad_samples)
        self.gate = MeasurementGate(MeasurementBounds.from_parameters(params, self.dt, self.u_max))
        self.C = C = params.linearization()[2]

        # the filter: a-priori covariance S from the DARE, gain L
        S = scipy.linalg.solve_discrete_are(Ad.T, C.T, self.Qk, self.Rk)
        self.S = 0.5 * (S + S.T)
        self.L = np.linalg.solve(C @ self.S @ C.T + self.Rk, C @ self.S).T

        # the extended model and its Riccati terminal cost
        Ae = np.block([[Ad, Bd], [np.zeros((1, 4)), np.ones((1, 1))]])
        Be = np.vstack([Bd, np.ones((1, 1))])
        Ce = np.hstack([C, np.zeros((2, 1))])
        Q = Ce.T @ self.Qy @ Ce
        P = scipy.linalg.solve_discrete_are(Ae, Be, Q, np.array([[self.R]]))
        self.Ae, self.Be, self.Q, self.P = Ae, Be, Q, 0.5 * (P + P.T)

        # condensing: xi_j = Ae^j xi0 + sum_{i<j} Ae^(j-1-i) Be du_i, j = 1..N
        powers = [np.eye(5)]
        for _ in range(N):
            powers.append(Ae @ powers[-1])
        Phi = np.vstack(powers[1:])  # (5N, 5)
        Gam = np.zeros((5 * N, N))
        for j in range(1, N + 1):
            for i in range(j):
                Gam[5 * (j - 1):5 * j, i] = (powers[j - 1 - i] @ Be)[:, 0]
        W = scipy.linalg.block_diag(*([Q] * (N - 1) + [self.P]))
        self.H = Gam.T @ W @ Gam + self.R * np.eye(N)
        self.H = 0.5 * (self.H + self.H.T)
        self.F = Gam.T @ W @ Phi  # (N, 5)
        self.M = Phi.T @ W @ Phi  # (5, 5)
        self._sums = np.tril(np.ones((N, N)))  # u(k+j) - u(k-1) = sum_{i<=j} du_i
        # fixed-order data: [f; d0; G d0] = Mz xi0 (f the linear term, d0 = -H^-1 f the unconstrained
        # optimum, G = [I; sums] the rows), P^-1 G' and G P^-1 G' for the active-set gains (P = H)
        G = np.vstack([np.eye(N), self._sums])
        Gz = -np.linalg.solve(self.H, self.F)
        self._Mz = np.ascontiguousarray(np.vstack([self.F, Gz, G @ Gz]))
        Hinv = np.linalg.inv(self.H)
        self._PG = np.ascontiguousarray(0.5 * (Hinv + Hinv.T) @ G.T)
        GPG = G @ self._PG
        self._GPG = np.ascontiguousarray(0.5 * (GPG + GPG.T))
        self._G = np.ascontiguousarray(G)
        self._gains = {}
        # the cost as a sum of squares: r = [Qy^1/2 Ce xi_j (j < N); P^1/2 xi_N; R^1/2 dv] = [Lr Kr] [dv; xi0]
        Wf = scipy.linalg.block_diag(*([_root(self.Qy) @ Ce] * (N - 1) + [_root(self.P)]))
        self.cost_map = np.ascontiguousarray(np.block([[Wf @ Gam, Wf @ Phi],
                                                       [math.sqrt(self.R) * np.eye(N), np.zeros((N, 5))]]))

        self._daqp = daqp.Model()
        self._daqp.settings = DAQP_SETTINGS
        box = np.full(N, self.du_max)
        flag, _ = self._daqp.setup(2.0 * self.H, np.zeros(N), self._sums, np.concatenate([box, np.full(N, 1e30)]),
                                   np.concatenate([-box, np.full(N, -1e30)]), np.zeros(2 * N, dtype=np.intc))
        if flag < 0:
            raise ValueError(f"DAQP refused the LQ-MPC's QP (exit flag {flag})")
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Back to the start: input 0 V, the filter starts at the next measurement."""
        self.u = 0.0
        self.z = None  # z(k|k-1), the filter's prediction
        self.gate.reset()
        self.faulted = False

    def hand_over(self, z, u: float) -> None:
        """Start from state ``z = [theta, alpha, theta_dot, alpha_dot]`` (rad, rad/s) with ``u`` V held."""
        self.z = np.array(z, dtype=float)
        self.u = float(u)
        self.gate.reset(self.z[0], self.z[1])

    def coast(self) -> None:
        """A sample without a (good) measurement: the filter predicts with the input held."""
        self.gate.miss()
        self._predict_held()

    def _predict_held(self) -> None:
        if self.z is not None:
            self.z = rowsum(self.Ad, self.z) + self.Bd[:, 0] * self.u

    def snapshot(self) -> dict:
        return {"u": self.u, "z": None if self.z is None else self.z.copy(), "law_gate": self.gate.snapshot(),
                "law_faulted": self.faulted}

    def restore(self, snap: dict) -> None:
        """Take ``snap`` after checking it (ValueError naming the field; nothing changed then)."""
        u = check.number(check.field(snap, "u"), "u", math.inf, " V")  # its limits: the controller's check
        z = check.field(snap, "z")
        z = None if z is None else check.vector(z, "z", len(self.Ad), " (Kalman prediction)")
        faulted, gate = self.faulted, None
        if "law_gate" in snap:
            faulted = check.flag(check.field(snap, "law_faulted"), "law_faulted")
            gate = self.gate.checked(snap["law_gate"])
        if gate is not None:
            self.gate.restore(gate)
        self.u, self.z, self.faulted = u, z, faulted

    # ---------------------------------------------------------------- step
    def moves(self, xi0: np.ndarray) -> tuple[np.ndarray, float, int, int]:
        """(dv (N,) V, cost J, qp_status, iterations) of the QP at extended state ``xi0`` (5,).

        Fixed-order arithmetic (the native runtime, ``native/c/lqmpc_law.c``, repeats it bit for bit):
        the unconstrained optimum when it meets every row (DAQP not called), else DAQP (cold) for the
        active set and the optimum on it from the unconstrained one, one refinement step."""
        N, u_prev = self.horizon, float(xi0[4])
        cz = rowsum(self._Mz, xi0)
        f, d0, g0 = cz[:N], cz[N:2 * N], cz[2 * N:]
        lo_u, hi_u = -self.u_max - u_prev, self.u_max - u_prev
        lo = np.concatenate([np.full(N, max(-self.du_max, lo_u)), np.full(N, lo_u)])
        hi = np.concatenate([np.full(N, min(self.du_max, hi_u)), np.full(N, hi_u)])
        dv, status, iterations = d0, SOLVED, 0
        if not ((g0 >= lo).all() and (g0 <= hi).all()):
            dv = None
            flag = self._daqp.update(f=2.0 * f, bupper=hi, blower=lo, sense=np.zeros(2 * N, dtype=np.intc))
            if flag >= 0:
                x, _, flag, info = self._daqp.solve()
                iterations = int(info["iterations"])
                if flag in DAQP_OPTIMAL and np.isfinite(x).all():
                    dv = self._on_active_set(info["lam"], x, d0, lo, hi)
            if dv is None:
                dv = np.zeros(N)
                target = min(self.u_max, max(-self.u_max, u_prev))
                dv[0] = min(self.du_max, max(-self.du_max, target - u_prev))
                status = _DAQP_FLAGS.get(flag, NUMERICS) | FALLBACK
        r = rowsum(self.cost_map, np.concatenate([dv, xi0]))
        return dv, float((r * r).sum()), status, iterations

    def _on_active_set(self, lam, x, d0, lo, hi) -> np.ndarray:
        """The optimum on DAQP's active set (multipliers ``lam``) from ``d0``, DAQP's ``x`` if the rows are
        dependent; clipped to the move box (round-off)."""
        idx = np.flatnonzero((lam > LAM_ZERO) | (lam < -LAM_ZERO))
        dv = d0.copy()
        if idx.size:
            key = idx.tobytes()
            if key not in self._gains:
                if len(self._gains) >= 4096:
                    self._gains.clear()
                W = active_set_gain(self._PG, self._GPG, idx)
                self._gains[key] = None if W is None else (W, np.ascontiguousarray(self._G[idx]))
            gain = self._gains[key]
            if gain is None:
                dv = x.copy()
            else:
                W, GA = gain
                bA = np.where(lam[idx] > 0, hi[idx], lo[idx])
                dv = d0 + rowsum(W, bA - rowsum(GA, d0))
                dv = dv + rowsum(W, bA - rowsum(GA, dv))
        N = self.horizon
        return np.clip(dv, lo[:N], hi[:N])

    def step(self, theta: float, alpha: float, theta_ref: float = 0.0, timings: dict | None = None) -> ControllerOutput:
        """Voltage (``.Vm``, V) for measured ``theta``, ``alpha`` (rad) and arm set point ``theta_ref`` (rad).

        ``timings``: a dict to receive ``"estimator"`` and ``"qp"`` wall times, s."""
        reason = self.gate.check(theta, alpha, theta_ref)
        if reason or self.faulted:
            if reason:
                self._predict_held()
            if self.gate.too_many(self.max_bad_samples):
                self.faulted = True
            if self.faulted:
                self.u = ramp_to_zero(self.u, self.du_max)
                return ControllerOutput(Vm=self.u, mode=FAULT, qp_status=QP_NOT_RUN,
                                        fault=f"too many bad measurements ({reason})" if reason
                                        else "latched fault: input ramped to 0 V")
            return ControllerOutput(Vm=self.u, mode=BALANCE, qp_status=QP_NOT_RUN, fault=f"{reason}: input held")
        t0 = time.perf_counter()
        y = np.array([theta, wrap_angle(alpha)])
        if self.z is None:
            self.z = np.array([y[0], y[1], 0.0, 0.0])
        z = self.z + rowsum(self.L, y - rowsum(self.C, self.z))  # fixed order: the native runtime repeats it
        xi0 = np.concatenate([z - np.array([theta_ref, 0.0, 0.0, 0.0]), [self.u]])
        t1 = time.perf_counter()
        dv, cost, status, iterations = self.moves(xi0)
        t2 = time.perf_counter()
        self.u += float(dv[0])
        self.z = rowsum(self.Ad, z) + self.Bd[:, 0] * self.u
        if timings is not None:
            timings["estimator"], timings["qp"] = (t1 - t0) + (time.perf_counter() - t2), t2 - t1
        return ControllerOutput(Vm=self.u, mode=BALANCE, cost=cost, qp_status=status, qp_iterations=iterations,
                                solve_time=t2 - t1)
