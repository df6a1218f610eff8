"""The controller block of the loop: supervision around a balance law, one call a sample.

``PendulumController.step(theta, alpha, theta_ref)`` takes the measured angles (rad) and the arm
set point (rad) at a sampling instant and returns the voltage to hold until the next one, with
the solver's report (``ihmpc_fmu.outputs.ControllerOutput``).  The supervisor (swing-up, catch,
fall, fault) is the same for every balance law; the law is the IHMPC (``IHMPCBalance``: Kalman
filter and Problem 1) unless another is given (``ihmpc_fmu.blocks``).  This is what the
controller FMU wraps; it knows nothing of FMI.
"""

from __future__ import annotations

import math
from time import perf_counter

import numpy as np

from plant_fmu.parameters import PendulumParameters

from .estimator import KalmanFilter
from .ihmpc import IHMPC, rowsum
from .opom import OPOM
from .outputs import BALANCE, FAULT, SETPOINT_CLAMPED, SWING_UP, ControllerOutput
from .reference import MoveShaper
from .supervisor import Supervisor, SwingUpSettings, VelocityEstimator, swing_up_voltage, wrap_angle
from .tuning import Tuning


class IHMPCBalance:
    """The IHMPC balance law: the Kalman filter on the OPOM and Problem 1, a balance controller block.

    Built from the controller's model ``params``, ``tuning`` and ``terminal`` (as
    :class:`PendulumController`).  The hooks the supervisor calls: :meth:`hand_over` starts the
    estimator from the physical state with the input held (the linear free response,
    :meth:`opom_state`: the switch is bumpless), :meth:`coast` predicts over a sample without a
    measurement, :meth:`step` is one balance sample (``alpha`` about upright, not wrapped here).
    Alone, the first ``step`` after ``reset`` hands over from the measured angles at rest.
    """

    def __init__(self, params: PendulumParameters, tuning: Tuning, terminal: str = "slacked"):
        self.params, self.tuning = params, tuning
        dt = tuning.dt
        self.model = OPOM.from_parameters(params, dt, tuning.realization)
        self.mpc = IHMPC(self.model, tuning, terminal=terminal)
        self.kf = KalmanFilter(self.model, tuning.Qk, tuning.Rk, Qd=tuning.Qd)
        self._Ad, self._Bd = params.discretization(dt)
        self._handover = self._handover_map(horizon=4 * self.model.nx)
        self.shaper = MoveShaper(dt, tuning.move_time, *tuning.move_acc, tuning.move_rate)
        self.reset()

    @property
    def dt(self) -> float:
        """Sample time, s."""
        return self.tuning.dt

    def reset(self):
        """Input 0 V, estimator and warm start reset; the next ``step`` hands over first."""
        self.u = 0.0
        self.kf.reset()
        self.mpc.reset()
        self.shaper.reset()
        self.engaged = False

    def snapshot(self) -> dict:
        return {"u": self.u, "kf_x": self.kf.x.copy(), "qp_sense": self.mpc._sense.tolist(), "engaged": self.engaged,
                "move": self.shaper.state()}

    def restore(self, snap: dict):
        self.u = float(snap["u"])
        self.kf.x = np.array(snap["kf_x"], dtype=float)
        self.engaged = bool(snap.get("engaged", True))
        if "qp_sense" in snap:  # the QP's warm start: a restored state then repeats a run bit for bit
            self.mpc._sense[:] = snap["qp_sense"]
        if "move" in snap:
            self.shaper.set_state(snap["move"])

    # ------------------------------------------------------------ handover
    def _handover_map(self, horizon: int) -> np.ndarray:
        """Least-squares map from the linear free response to the OPOM state.

        The OPOM's free response (du = 0, input held) is ``y(k) = C A^k x``; the physical
        linear model's with the input held is ``C (Ad^k z + sum Ad^j Bd u)``.  Both span the
        same modes (1, t, exp(p t)), so the fit is exact and the estimator starts from the
        state the pendulum is really in: the first IHMPC move stays within du_max.
        """
        m = self.model
        O = np.vstack([m.C @ np.linalg.matrix_power(m.A, k) for k in range(horizon)])
        return np.linalg.pinv(O)

    def opom_state(self, z, u: float) -> np.ndarray:
        """OPOM state whose free response equals the linear pendulum's from ``z`` with ``u`` held.

        ``z = [theta, alpha, theta_dot, alpha_dot]`` (rad, rad/s), ``u`` in V.
        """
        z = np.asarray(z, dtype=float)
        horizon = self._handover.shape[1] // self.model.ny
        Ad, bu = self._Ad, self._Bd[:, 0] * u
        ys = np.empty(2 * horizon)
        forced = np.zeros(4)
        for k in range(horizon):  # products by rowsum: the native runtime repeats them bit for bit
            ys[2 * k:2 * k + 2] = (z + forced)[:2]
            z = rowsum(Ad, z)
            forced = rowsum(Ad, forced) + bu
        return rowsum(self._handover, ys)

    def hand_over(self, z, u: float):
        """Take over from state ``z = [theta, alpha, theta_dot, alpha_dot]`` (rad, rad/s) with ``u`` V held."""
        self.kf.x = self.opom_state(z, u)
        self.u = u
        self.engaged = True
        self.shaper.reset()  # the first set point after the catch is taken as it is

    def coast(self):
        """A sample without a measurement: open-loop prediction, input held."""
        self.kf.predict(np.zeros(1))

    # ---------------------------------------------------------------- step
    def step(self, theta: float, alpha: float, theta_ref: float, timings: dict | None = None) -> ControllerOutput:
        """One balance sample: measured ``theta``, ``alpha`` (rad, about upright), set point ``theta_ref``
        (rad); ``timings`` as :meth:`PendulumController.step`.  Non-finite input holds the input."""
        if not all(math.isfinite(v) for v in (theta, alpha, theta_ref)):
            self.coast()
            return ControllerOutput(Vm=self.u, mode=BALANCE, fault="non-finite measurement or set point: input held")
        if not self.engaged:
            self.hand_over([theta, alpha, 0.0, 0.0], self.u)
        out = ControllerOutput(mode=BALANCE)
        if abs(theta_ref) > self.tuning.theta_max:  # beyond the arm's travel: the limit instead
            theta_ref = math.copysign(self.tuning.theta_max, theta_ref)
            out.fault = SETPOINT_CLAMPED
        theta_ref = self.shaper.step(theta_ref)  # a step of it as a move
        t0 = perf_counter()
        x = self.kf.correct(np.array([theta, alpha]))
        t1 = perf_counter()
        sol = self.mpc.solve(x, np.array([self.u]), np.array([theta_ref, 0.0]))
        t2 = perf_counter()
        du = float(sol.du[0, 0])
        self.u += du
        self.kf.predict(np.array([du]))
        if timings is not None:
            timings["estimator"], timings["qp"] = (t1 - t0) + (perf_counter() - t2), t2 - t1
        out.delta_y, out.delta_un, out.delta_i = sol.delta_y, sol.delta_un, sol.delta_i
        out.cost, out.qp_status, out.qp_iterations = float(sol.cost), int(sol.status), int(sol.iterations)
        out.solve_time = float(sol.solve_time)
        out.Vm = self.u
        return out


class PendulumController:
    """Swing-up, catch and balance of a rotary pendulum: the supervisor around a balance law.

    Parameters
    ----------
    params : PendulumParameters
        The controller's model of the rig (the OPOM is built from it).
    tuning : Tuning, optional
        IHMPC and Kalman tuning; default ``Tuning.preset(params.name)`` for a preset rig (its
        amplifier limit), else ``Tuning()``.  Its ``dt`` and input limits (``u_min``,
        ``u_max``, ``du_max``) are also the supervisor's (swing-up, fault ramp).
    swing : SwingUpSettings, optional
        Swing-up, catch and fall settings; default the preset of ``params.name`` if known.
    start_mode : int
        ``SWING_UP`` (0, default) or ``BALANCE`` (1, pendulum assumed near upright).
    terminal : str
        ``"slacked"`` (Problem 1) or ``"hard"`` (no slacks).
    balance : balance law, optional
        The law in balance mode, default ``IHMPCBalance(params, tuning, terminal)``; by name
        (``"ihmpc"``, ``"lqmpc"``, ``"lqr"``): ``ihmpc_fmu.blocks.balance_law``.  Any block with
        ``dt`` (= ``tuning.dt``), ``u``, ``reset()``, ``hand_over(z, u)``, ``coast()``,
        ``step(theta, alpha, theta_ref, timings=None)``, ``snapshot()``, ``restore(snap)``
        (``ihmpc_fmu.blocks.BalanceLaw``): ``LQMPCBalance``, ``LQRBalance``.
    """

    def __init__(self, params: PendulumParameters, tuning: Tuning | None = None,
                 swing: SwingUpSettings | None = None, start_mode: int = SWING_UP,
                 terminal: str = "slacked", balance=None):
        if not isinstance(params, PendulumParameters):
            raise ValueError(f"params must be a PendulumParameters, got {type(params).__name__}")
        if tuning is not None and not isinstance(tuning, Tuning):
            raise ValueError(f"tuning must be a Tuning (e.g. Tuning() or Tuning.paper()), got {tuning!r}")
        self.params = params
        if tuning is None:  # the rig's own (its amplifier limit), for a known rig
            tuning = Tuning.preset(params.name) if params.name in params.PRESETS else Tuning()
        self.tuning = tuning
        if swing is None:
            swing = SwingUpSettings.preset(params.name if params.name in params.PRESETS else "srv02-rotpen")
        self.swing = swing
        dt = self.tuning.dt
        self.law = balance if balance is not None else IHMPCBalance(params, self.tuning, terminal)
        if not callable(getattr(self.law, "hand_over", None)):
            raise ValueError(f"balance must be a balance law (ihmpc_fmu.blocks.BalanceLaw), got {balance!r}; "
                             "by name: ihmpc_fmu.blocks.balance_law(name, params, tuning)")
        if not math.isclose(self.law.dt, dt, rel_tol=1e-12):
            raise ValueError(f"balance law's dt = {self.law.dt!r} s differs from the tuning's dt = {dt!r} s")
        self.supervisor = Supervisor(swing, start_mode)
        self.vel_theta = VelocityEstimator(dt, swing.velocity_cutoff)
        self.vel_alpha = VelocityEstimator(dt, swing.velocity_cutoff)
        self.reset()

    @property
    def dt(self) -> float:
        """Sample time, s."""
        return self.tuning.dt

    # the IHMPC law's parts (the native design data and the tests read them)
    @property
    def model(self) -> OPOM:
        return self.law.model

    @property
    def mpc(self) -> IHMPC:
        return self.law.mpc

    @mpc.setter
    def mpc(self, value):
        self.law.mpc = value

    @property
    def kf(self) -> KalmanFilter:
        return self.law.kf

    @property
    def _Ad(self):
        return self.law._Ad

    @property
    def _Bd(self):
        return self.law._Bd

    @property
    def _handover(self):
        return self.law._handover

    def opom_state(self, z, u: float) -> np.ndarray:
        """:meth:`IHMPCBalance.opom_state` of the IHMPC law."""
        return self.law.opom_state(z, u)

    # ---------------------------------------------------------------- state
    def reset(self):
        """Back to the start: input 0, balance law and supervisor reset."""
        self.u = 0.0
        self.law.reset()
        self.supervisor.reset()
        self.vel_theta.reset()
        self.vel_alpha.reset()
        self.last = ControllerOutput(mode=self.supervisor.mode)
        self._started_balance = False  # the law is handed the state at the first balance sample

    def snapshot(self) -> dict:
        """Everything that evolves between samples (for FMU get/set state)."""
        return {
            **self.law.snapshot(),
            "u": self.u,
            "mode": self.supervisor.mode,
            "bad": self.supervisor.bad_samples,
            "catches": self.supervisor.catches,
            "falls": self.supervisor.falls,
            "vel": (self.vel_theta.last, self.vel_theta.rate, self.vel_alpha.last, self.vel_alpha.rate),
            "started": self._started_balance,
        }

    def restore(self, snap: dict):
        self.u = float(snap["u"])
        self.law.restore(snap)
        self.law.u = self.u
        s = self.supervisor
        s.mode, s.bad_samples, s.catches, s.falls = snap["mode"], snap["bad"], snap["catches"], snap["falls"]
        vt_last, vt_rate, va_last, va_rate = snap["vel"]
        self.vel_theta.reset(vt_last, vt_rate)
        self.vel_alpha.reset(va_last, va_rate)
        self._started_balance = snap["started"]

    # ---------------------------------------------------------------- step
    def step(self, theta: float, alpha: float, theta_ref: float, timings: dict | None = None) -> ControllerOutput:
        """One sample: measured ``theta``, ``alpha`` (rad), set point ``theta_ref`` (rad).

        ``timings``: a dict to receive this sample's wall times in s, ``"estimator"`` (Kalman correct
        and predict) and ``"qp"`` (``IHMPC.solve``), both 0.0 on a sample without a QP."""
        if timings is not None:
            timings["estimator"] = timings["qp"] = 0.0
        t = self.tuning
        du_max = float(t.du_max[0])
        u_min, u_max = float(t.u_min[0]), float(t.u_max[0])
        finite = all(math.isfinite(v) for v in (theta, alpha, theta_ref))
        alpha_w = wrap_angle(alpha) if finite else math.nan
        if finite:
            theta_dot = self.vel_theta.update(theta)
            alpha_dot = self.vel_alpha.update(alpha)
        else:
            theta_dot = alpha_dot = math.nan
        before = self.supervisor.mode
        mode = self.supervisor.next_mode(alpha_w, alpha_dot, finite)
        out = ControllerOutput(mode=mode)

        if mode == FAULT:
            self.u -= max(-du_max, min(du_max, self.u))  # ramp to 0 V within the rate limit
            out.fault = "too many non-finite measurements" if not finite or before != FAULT else self.last.fault
        elif not finite:
            out.fault = "non-finite measurement or set point: input held"
            if before == BALANCE:
                self.law.coast()  # open-loop prediction over the missing sample
        elif mode == SWING_UP:
            target = swing_up_voltage(theta - theta_ref, alpha_w, theta_dot, alpha_dot, self.params, self.swing)
            target = max(u_min, min(u_max, target))
            self.u += max(-du_max, min(du_max, target - self.u))
        else:  # BALANCE: the law, handed the state at the first balance sample
            if before != BALANCE or not self._started_balance:
                self.law.hand_over([theta, alpha_w, theta_dot, alpha_dot], self.u)
                self._started_balance = True
            out = self.law.step(theta, alpha_w, theta_ref, timings=timings)
            out.mode = mode
            self.u = out.Vm
        out.Vm = self.u
        self.last = out
        return out
