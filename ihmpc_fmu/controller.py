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

from . import snapshot_check as check
from .estimator import KalmanFilter
from .ihmpc import IHMPC, rowsum
from .measurement import (
    BAD_WEIGHT,
    MAX_BAD_SAMPLES,
    MeasurementBounds,
    MeasurementGate,
    bad_sample_limit,
    fault_count_bound,
    ramp_to_zero,
)
from .opom import OPOM
from .outputs import BALANCE, FAULT, SETPOINT_CLAMPED, SWING_UP, ControllerOutput
from .reference import MoveShaper
from .supervisor import (
    EnergyTarget,
    Supervisor,
    SwingUpSettings,
    VelocityEstimator,
    predict_state,
    swing_up_voltage,
    wrap_angle,
)
from .tuning import Tuning


class IHMPCBalance:
    """The IHMPC balance law: the Kalman filter on the OPOM and Problem 1, a balance controller block.

    Built from the controller's model ``params``, ``tuning`` and ``terminal`` (as
    :class:`PendulumController`).  The hooks the supervisor calls: :meth:`hand_over` starts the
    estimator from the physical state with the input held (the linear free response,
    :meth:`opom_state`: the switch is bumpless), :meth:`coast` predicts over a sample without a
    measurement, :meth:`step` is one balance sample (``alpha`` about upright, not wrapped here).
    Alone, the first ``step`` after ``reset`` hands over from the measured angles at rest; a bad
    sample (``ihmpc_fmu.measurement``) holds the input, and more than ``max_bad_samples`` in a row
    (or more than one in five: the leaky count) latch ``FAULT`` and ramp the input to 0 V within ``du_max``.

    With ``tuning.io_delay`` = n > 0 each move reaches the plant n samples after it is computed:
    the filter's prediction uses the move of n samples ago, and Problem 1 is solved from the state
    predicted over the n moves still pending (``pending``, oldest first): a Smith predictor on the
    OPOM extended with the pending inputs (``docs/controller.md``, "A declared delay").
    """

    def __init__(self, params: PendulumParameters, tuning: Tuning, terminal: str = "slacked",
                 max_bad_samples: int = MAX_BAD_SAMPLES):
        self.params, self.tuning = params, tuning
        self.max_bad_samples = bad_sample_limit(max_bad_samples)
        dt = tuning.dt
        self.gate = MeasurementGate(MeasurementBounds.for_controller(params, dt, float(tuning.u_min[0]),
                                                                     float(tuning.u_max[0])))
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
        self.gate.reset()
        self.faulted = False
        self.pending = [0.0] * self.tuning.io_delay  # moves sent, not yet applied, oldest first

    def snapshot(self) -> dict:
        return {"u": self.u, "kf_x": self.kf.x.copy(), "qp_sense": self.mpc._sense.tolist(), "engaged": self.engaged,
                "law_gate": self.gate.snapshot(), "law_faulted": self.faulted, "pending": list(self.pending),
                "move": self.shaper.state()}

    def restore(self, snap: dict):
        """Take ``snap`` (:meth:`snapshot`) after checking every field (ValueError naming the first bad one;
        nothing is changed then)."""
        u = check.number(check.field(snap, "u"), "u", math.inf, " V")
        x = check.vector(check.field(snap, "kf_x"), "kf_x", self.model.nx, " (Kalman estimate)")
        engaged = check.flag(snap.get("engaged", True), "engaged")
        faulted, gate = self.faulted, None
        if "law_gate" in snap:
            faulted = check.flag(check.field(snap, "law_faulted"), "law_faulted")
            gate = self.gate.checked(snap["law_gate"])
        pending = self.pending
        if "pending" in snap:
            t = self.tuning
            pending = check.pending_moves(snap["pending"], "pending", t.io_delay, float(t.u_min[0]), float(t.u_max[0]))
        sense = None
        if "qp_sense" in snap:  # the QP's warm start: a restored state then repeats a run bit for bit
            sense = check.warm_start(snap["qp_sense"], "qp_sense", len(self.mpc._sense), self.mpc._P.shape[0])
        move = self.shaper.checked(snap["move"]) if "move" in snap else None
        if gate is not None:
            self.gate.restore(gate)
        self.u, self.kf.x, self.engaged, self.faulted, self.pending = u, x, engaged, faulted, pending
        if sense is not None:
            self.mpc._sense[:] = sense
        if move is not None:
            self.shaper.set_state(move)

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

    def hand_over(self, z, u: float, sent=None):
        """Take over from state ``z = [theta, alpha, theta_dot, alpha_dot]`` (rad, rad/s) with ``u`` V held.

        ``sent``: the last ``io_delay + 1`` voltages sent (V, oldest first, the last = ``u``): the
        plant got ``sent[0]`` over the last sample and the moves between the others are pending.
        Default: ``u`` held throughout."""
        n = self.tuning.io_delay
        sent = [u] * (n + 1) if sent is None else [float(v) for v in sent]
        if len(sent) != n + 1:
            raise ValueError(f"hand_over: sent has {len(sent)} voltages, io_delay + 1 = {n + 1} expected")
        self.kf.x = self.opom_state(z, sent[0])
        self.pending = [sent[i + 1] - sent[i] for i in range(n)]
        self.u = u
        self.engaged = True
        self.gate.reset(z[0], z[1])
        self.shaper.reset()  # the first set point after the catch is taken as it is

    def _apply(self, du: float) -> float:
        """Send move ``du``; returns the move the plant gets now (``du`` itself without a delay)."""
        if not self.pending:
            return du
        self.pending.append(du)
        return self.pending.pop(0)

    def predicted_state(self, x: np.ndarray) -> np.ndarray:
        """The OPOM state ``x`` after the pending moves: where the next move starts to act."""
        for du in self.pending:
            x = rowsum(self.kf.predict_matrix, np.array([*x, du]))
        return x

    def coast(self):
        """A sample without a (good) measurement: open-loop prediction, input held."""
        self.gate.miss()
        self.kf.predict(np.array([self._apply(0.0)]))

    # ---------------------------------------------------------------- step
    def step(self, theta: float, alpha: float, theta_ref: float, timings: dict | None = None) -> ControllerOutput:
        """One balance sample: measured ``theta``, ``alpha`` (rad, about upright), set point ``theta_ref``
        (rad); ``timings`` as :meth:`PendulumController.step`.  A bad sample holds the input."""
        reason = self.gate.check(theta, alpha, theta_ref)
        if reason or self.faulted:
            if reason:
                self.kf.predict(np.array([self._apply(0.0)]))
            if self.gate.too_many(self.max_bad_samples):
                self.faulted = True
            if self.faulted:
                self.u = ramp_to_zero(self.u, float(self.tuning.du_max[0]))
                return ControllerOutput(Vm=self.u, mode=FAULT, fault=f"too many bad measurements ({reason})"
                                        if reason else "latched fault: input ramped to 0 V")
            return ControllerOutput(Vm=self.u, mode=BALANCE, fault=f"{reason}: input held")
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
        sol = self.mpc.solve(self.predicted_state(x), np.array([self.u]), np.array([theta_ref, 0.0]))
        t2 = perf_counter()
        du = float(sol.du[0, 0])
        self.u += du
        self.kf.predict(np.array([self._apply(du)]))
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
    bounds : MeasurementBounds, optional
        What a plausible sample is (``ihmpc_fmu.measurement``); default derived from ``params``,
        ``tuning.dt`` and the input limits.  A bad sample (non-finite, out of range, or a jump no
        pendulum makes) holds the input; more than ``swing.max_bad_samples`` in a row (or more than
        one in five: the leaky count, ``ihmpc_fmu.measurement``) latch
        ``FAULT`` and ramp the voltage to 0 V.
    """

    def __init__(self, params: PendulumParameters, tuning: Tuning | None = None,
                 swing: SwingUpSettings | None = None, start_mode: int = SWING_UP,
                 terminal: str = "slacked", balance=None, bounds: MeasurementBounds | None = None):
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
        if self.tuning.io_delay and not isinstance(self.law, IHMPCBalance):
            raise ValueError(f"tuning io_delay = {self.tuning.io_delay}: only the IHMPC balance law accounts for "
                             f"a declared delay, not {type(self.law).__name__}")
        self.supervisor = Supervisor(swing, start_mode)
        if bounds is None:
            bounds = MeasurementBounds.for_controller(params, dt, float(self.tuning.u_min[0]),
                                                      float(self.tuning.u_max[0]))
        self.gate = MeasurementGate(bounds)
        if isinstance(getattr(self.law, "gate", None), MeasurementGate):
            self.law.gate = MeasurementGate(bounds)  # the law judges its samples as the controller does
        self.vel_theta = VelocityEstimator(dt, swing.velocity_cutoff)
        self.vel_alpha = VelocityEstimator(dt, swing.velocity_cutoff)
        self.energy = EnergyTarget(swing)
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
        self.gate.reset()
        self.energy.reset()
        self.last = ControllerOutput(mode=self.supervisor.mode)
        self._started_balance = False  # the law is handed the state at the first balance sample
        self.sent = [0.0] * (self.tuning.io_delay + 1)  # the last io_delay + 1 voltages sent, oldest first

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
            "gate": self.gate.snapshot(),
            "sent": list(self.sent),
            "energy": (self.energy.raised, self.energy.armed, self.energy.last_rate, self.energy.last_deficit),
        }

    def restore(self, snap: dict):
        """Take ``snap`` (:meth:`snapshot`) after checking every field: the held input within the limits,
        the supervisor's mode and counters valid, the velocity estimators' and the law's fields finite
        and bounded (ValueError naming the first bad one; nothing is changed then)."""
        t = self.tuning
        u = check.held_input(check.field(snap, "u"), "u", float(t.u_min[0]), float(t.u_max[0]))
        mode = check.integer(check.field(snap, "mode"), "mode", SWING_UP, FAULT, " (supervisor mode)")
        bad_max = fault_count_bound(self.swing.max_bad_samples, mode == FAULT)
        bad = check.integer(check.field(snap, "bad"), "bad", 0, bad_max, " (leaky count of bad samples)")
        catches = check.integer(check.field(snap, "catches"), "catches", 0, 2**31 - 1)
        falls = check.integer(check.field(snap, "falls"), "falls", 0, 2**31 - 1)
        vt_last, vt_rate, va_last, va_rate = check.velocities(check.field(snap, "vel"), "vel")
        started = check.flag(check.field(snap, "started"), "started")
        gate = self.gate.checked(snap["gate"]) if "gate" in snap else None
        if gate is not None and mode != FAULT and gate[1] > bad // BAD_WEIGHT:  # it stops counting in fault
            raise ValueError(f"snapshot field 'gate.bad' = {gate[1]!r} (bad samples in a row) exceeds the leaky "
                             f"count 'bad' = {bad!r} / {BAD_WEIGHT}")
        sent = self.sent
        if "sent" in snap:
            n = t.io_delay + 1
            sent = [check.held_input(v, f"sent[{i}]", float(t.u_min[0]), float(t.u_max[0]))
                    for i, v in enumerate(check.vector(snap["sent"], "sent", n, " V (voltages sent)"))]
        energy = None
        if "energy" in snap:
            energy = self.energy.checked(snap["energy"])
        self.law.restore(snap)  # checks its own fields before it takes any
        self.u = u
        self.law.u = self.u
        s = self.supervisor
        s.mode, s.bad_samples, s.catches, s.falls = mode, bad, catches, falls
        self.vel_theta.reset(vt_last, vt_rate)
        self.vel_alpha.reset(va_last, va_rate)
        self._started_balance = started
        if gate is not None:
            self.gate.restore(gate)
        self.sent = sent
        if energy is not None:
            self.energy.reset(*energy)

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
        elapsed = self.gate.bad + 1  # sample times since the last good sample
        reason = self.gate.check(theta, alpha, theta_ref)  # non-finite, out of range or an impossible jump
        good = not reason
        alpha_w = wrap_angle(alpha) if good else math.nan
        if good:
            theta_dot = self.vel_theta.update(theta, elapsed)
            alpha_dot = self.vel_alpha.update(alpha, elapsed)
        else:
            theta_dot = alpha_dot = math.nan
        before = self.supervisor.mode
        n = t.io_delay
        if good and n and before == SWING_UP:
            # the catch test and the pump see the state the plant will be in when this voltage arrives
            z = predict_state((theta, alpha_w, theta_dot, alpha_dot), self.sent[1:], self.params, t.dt)
            theta_s, alpha_s, theta_dot_s, alpha_dot_s = z[0], wrap_angle(z[1]), z[2], z[3]
        else:
            theta_s, alpha_s, theta_dot_s, alpha_dot_s = theta, alpha_w, theta_dot, alpha_dot
        mode = self.supervisor.next_mode(alpha_s, alpha_dot_s, good)
        out = ControllerOutput(mode=mode)

        if mode == FAULT:
            self.u = ramp_to_zero(self.u, du_max)
            if not good or before != FAULT:
                out.fault = f"too many bad measurements ({reason})"
            else:
                out.fault = self.last.fault
        elif not good:
            out.fault = f"{reason}: input held"
            if before == BALANCE:
                self.law.coast()  # open-loop prediction over the missing sample
        elif mode == SWING_UP:
            E_target = self.energy.update(alpha_s, alpha_dot_s, self.params)
            target = swing_up_voltage(theta_s - theta_ref, alpha_s, theta_dot_s, alpha_dot_s, self.params, self.swing,
                                      E_target)
            if not math.isfinite(target):  # not with gated samples; never let a clamp turn NaN into a bound
                target = self.u
            target = max(u_min, min(u_max, target))
            self.u += max(-du_max, min(du_max, target - self.u))
        else:  # BALANCE: the law, handed the state at the first balance sample
            if before != BALANCE or not self._started_balance:
                z = [theta, alpha_w, theta_dot, alpha_dot]
                if n:
                    self.law.hand_over(z, self.u, sent=self.sent)
                else:
                    self.law.hand_over(z, self.u)
                self._started_balance = True
            out = self.law.step(theta, alpha_w, theta_ref, timings=timings)
            out.mode = mode
            self.u = out.Vm
        out.Vm = self.u
        if n:
            self.sent.append(self.u)
            self.sent.pop(0)
        else:
            self.sent[0] = self.u
        self.last = out
        return out
