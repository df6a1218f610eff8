"""The stock balance controller the chapter replaces: a discrete LQR on the 4-state linearization."""

from __future__ import annotations

import math

import numpy as np

from . import snapshot_check as check
from .fixed_order import rowsum
from .measurement import MAX_BAD_SAMPLES, MeasurementBounds, MeasurementGate, bad_sample_limit
from .outputs import BALANCE, FAULT, ControllerOutput
from .supervisor import VelocityEstimator

__all__ = ["LQRBalance"]


class LQRBalance:
    """Quanser-style LQR balance controller, ``u = sat(-K (x - x_ref))``.

    ``x = [theta, alpha, theta_dot, alpha_dot]`` (rad, rad/s); ``K`` (1, 4) is the discrete
    LQR (``control.dlqr``) of ``p.linearization()`` discretized with a zero-order hold at
    ``dt`` s; ``Q`` (4, 4, or its diagonal), ``R`` (1/V^2) its weights; ``v_max`` the
    saturation, V (default ``p.v_max``).

    Velocities are estimated as Quanser does, with the filtered derivative ``wc s / (s + wc)``
    (``wc`` = 50 rad/s default) of each measured angle, by the same ``VelocityEstimator`` as the
    IHMPC controller's supervisor (its discretization is documented there).

    ``step`` returns a ``ControllerOutput`` like every controller block: ``mode`` always
    ``BALANCE``, ``qp_status`` ``QP_NOT_RUN`` (no QP), slacks, cost and iterations 0.  There is no
    supervisor: a fallen pendulum is not detected; a bad sample (non-finite, implausible:
    ``ihmpc_fmu.measurement``) holds the input and says so in ``fault`` (as the LQ-MPC's); more
    than ``max_bad_samples`` in a row (or more than one in five: the leaky count) latch ``FAULT``
    at 0 V (the LQR has no move limit to ramp with).  As the balance law
    of ``PendulumController`` (which handles non-finite input itself) the hooks ``hand_over(z, u)``
    (the filters start at the supervisor's angles and velocities), ``coast()``, ``snapshot()`` and
    ``restore()`` serve; ``u`` is the last voltage.
    """

    def __init__(self, p, dt: float = 0.002, Q=(5.0, 1.0, 1.0, 1.0), R=1.0, v_max=None, wc: float = 50.0,
                 max_bad_samples: int = MAX_BAD_SAMPLES):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} s must be finite and > 0")
        Q = np.asarray(Q, dtype=float)
        Q = np.diag(Q) if Q.ndim == 1 else Q
        if Q.shape != (4, 4) or not np.isfinite(Q).all() or np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < 0:
            raise ValueError(f"Q must be a (4, 4) positive semi-definite matrix or 4 diagonal values, got {Q!r}")
        R = np.atleast_2d(np.asarray(R, dtype=float))
        if R.shape != (1, 1) or not (np.isfinite(R).all() and R[0, 0] > 0):
            raise ValueError(f"R must be a positive number, got {R!r}")
        self.v_max = float(p.v_max if v_max is None else v_max)
        if not (self.v_max > 0):
            raise ValueError(f"v_max = {v_max!r} V must be > 0")
        if not (math.isfinite(wc) and wc > 0):
            raise ValueError(f"wc = {wc!r} rad/s must be > 0")
        self.dt, self.wc = float(dt), float(wc)
        import control  # python-control is slow to import: only the baseline needs it

        Ad, Bd = p.discretization(dt)
        K, _, _ = control.dlqr(Ad, Bd, Q, R)
        self.K = np.asarray(K, dtype=float).reshape(1, 4)
        self.Ad, self.Bd = Ad, Bd
        self.vel_theta = VelocityEstimator(self.dt, self.wc)
        self.vel_alpha = VelocityEstimator(self.dt, self.wc)
        self.max_bad_samples = bad_sample_limit(max_bad_samples)
        self.gate = MeasurementGate(MeasurementBounds.from_parameters(p, self.dt, self.v_max))
        self.reset()

    def reset(self, theta: float | None = None, alpha: float | None = None) -> None:
        """Forget the derivative filters; with ``theta``, ``alpha`` (rad) they start there at rest,
        else the next ``step`` starts them at rest."""
        self.vel_theta.reset(None if theta is None else float(theta))
        self.vel_alpha.reset(None if alpha is None else float(alpha))
        self.u = 0.0
        self.gate.reset(theta, alpha if theta is not None else None)
        self.faulted = False

    def hand_over(self, z, u: float) -> None:
        """Take over at state ``z = [theta, alpha, theta_dot, alpha_dot]`` (rad, rad/s); ``u`` V is held now."""
        self.vel_theta.reset(float(z[0]), float(z[2]))
        self.vel_alpha.reset(float(z[1]), float(z[3]))
        self.u = float(u)
        self.gate.reset(z[0], z[1])

    def coast(self) -> None:
        """A sample without a (good) measurement: nothing to predict (the filters wait for the next angle)."""
        self.gate.miss()

    def snapshot(self) -> dict:
        return {"u": self.u, "lqr_vel": (self.vel_theta.last, self.vel_theta.rate,
                                         self.vel_alpha.last, self.vel_alpha.rate),
                "law_gate": self.gate.snapshot(), "law_faulted": self.faulted}

    def restore(self, snap: dict) -> None:
        """Take ``snap`` after checking it (ValueError naming the field; nothing changed then)."""
        u = check.number(check.field(snap, "u"), "u", math.inf, " V")  # its limits: the controller's check
        vt_last, vt_rate, va_last, va_rate = check.velocities(check.field(snap, "lqr_vel"), "lqr_vel")
        faulted, gate = self.faulted, None
        if "law_gate" in snap:
            faulted = check.flag(check.field(snap, "law_faulted"), "law_faulted")
            gate = self.gate.checked(snap["law_gate"])
        if gate is not None:
            self.gate.restore(gate)
        self.u, self.faulted = u, faulted
        self.vel_theta.reset(vt_last, vt_rate)
        self.vel_alpha.reset(va_last, va_rate)

    def step(self, theta: float, alpha: float, theta_ref: float = 0.0, timings: dict | None = None) -> ControllerOutput:
        """Voltage (``.Vm``, V) for measured ``theta``, ``alpha`` (rad) and arm set point ``theta_ref`` (rad);
        ``timings`` (a dict) gets ``"estimator"`` and ``"qp"`` 0.0: the law has neither."""
        if timings is not None:
            timings["estimator"] = timings["qp"] = 0.0
        elapsed = self.gate.bad + 1  # sample times since the last good sample
        reason = self.gate.check(theta, alpha, theta_ref)
        if reason or self.faulted:
            if self.gate.too_many(self.max_bad_samples):
                self.faulted = True
            if self.faulted:
                self.u = 0.0
                return ControllerOutput(Vm=0.0, mode=FAULT, fault=f"too many bad measurements ({reason})"
                                        if reason else "latched fault: 0 V")
            return ControllerOutput(Vm=self.u, mode=BALANCE, fault=f"{reason}: input held")
        e = np.array([theta - theta_ref, alpha, self.vel_theta.update(theta, elapsed),
                      self.vel_alpha.update(alpha, elapsed)])
        self.u = float(np.clip(-float(rowsum(self.K, e)[0]), -self.v_max, self.v_max))  # fixed order: as lqr_law.c
        return ControllerOutput(Vm=self.u, mode=BALANCE)
