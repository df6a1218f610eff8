"""Swing-up and catch supervision: the energy-based swing-up and the switch to balance.

The supervisor decides the mode each sample; the balancing itself is the IHMPC's.  Swing-up is
Astrom and Furuta's energy law (Automatica 36, 2000) applied to seed Eq. 1: with the pendulum
energy ``E = c alpha_dot^2 / 2 + d (cos(alpha) - 1)`` (0 upright at rest, -2d hanging),
Eq. 1 gives ``dE/dt = b cos(alpha) alpha_dot theta_ddot``, so the arm acceleration

    theta_ddot = sat_{acc_max}( mu (E_ref - E) / (2 d) sign(alpha_dot cos(alpha)) )
                 - k_theta theta - k_theta_dot theta_dot

pumps energy towards ``E_ref`` (the energy error is normalized by the hanging deficit 2d so
that ``mu`` is in rad/s^2 for every rig); the last two terms keep the arm near its origin.
The target is raised by what a passage fell short of upright when it turned just outside the catch
window (:class:`EnergyTarget`): a proportional pump settles short of its target by what the loop
drains (a delay, a heavier pendulum: ``docs/controller.md``, "Swing-up in both orders").
The voltage that produces that arm acceleration is Eq. 1 solved for Vm
(:func:`voltage_for_arm_acceleration`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from plant_fmu.parameters import PendulumParameters

from . import snapshot_check as check
from .measurement import bad_sample_limit, leaky_count, too_many_bad
from .outputs import BALANCE, FAULT, MODE_NAMES, SWING_UP


def wrap_angle(angle: float) -> float:
    """Angle in [-pi, pi): the pendulum's angle from upright however often it went round."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class SwingUpSettings:
    """Gains and thresholds of swing-up, catch and fall detection (SI: rad, rad/s, V, J).

    ``mu``: energy gain, rad/s^2 per hanging deficit.  ``acc_max``: its limit, rad/s^2.
    ``k_theta``, ``k_theta_dot``: arm centering, 1/s^2 and 1/s.
    ``v_max``: voltage limit while swinging, V.  ``E_ref``: target energy, J (0 = upright at
    rest).  ``E_raise_max``: the most the target is raised after passages that turned short of
    the catch window, J (0 = never; :class:`EnergyTarget`).
    ``catch_angle``: |alpha| below which balance takes over, rad.  ``catch_rate``: and
    |alpha_dot| below this, rad/s.  ``fall_angle``: |alpha| beyond which balance gives up and
    swing-up resumes, rad.  ``velocity_cutoff``: bandwidth of the velocity estimate, rad/s.
    ``max_bad_samples``: bad measurements in a row tolerated (input held) before the controller
    latches into fault and ramps the voltage to 0 (the count is leaky: more than one bad sample in
    five faults too, ``ihmpc_fmu.measurement``).
    """

    mu: float = 200.0
    acc_max: float = 20.0
    k_theta: float = 10.0
    k_theta_dot: float = 2.0
    v_max: float = 8.0
    E_ref: float = 0.01
    catch_angle: float = math.radians(20.0)
    catch_rate: float = 8.0
    fall_angle: float = math.radians(45.0)
    velocity_cutoff: float = 2 * math.pi * 25.0
    max_bad_samples: int = 5
    E_raise_max: float = 0.063

    def __post_init__(self):
        positive = ("mu", "acc_max", "v_max", "catch_angle", "catch_rate", "fall_angle", "velocity_cutoff")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"swing-up setting {name!r} = {v!r} must be a finite number > 0")
        for name in ("k_theta", "k_theta_dot"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"swing-up setting {name!r} = {v!r} must be a finite number >= 0")
        if not math.isfinite(self.E_ref):
            raise ValueError(f"swing-up setting 'E_ref' = {self.E_ref!r} must be finite")
        if not (isinstance(self.E_raise_max, int | float) and math.isfinite(self.E_raise_max)
                and self.E_raise_max >= 0):
            raise ValueError(f"swing-up setting 'E_raise_max' = {self.E_raise_max!r} must be a finite number >= 0")
        if self.fall_angle <= self.catch_angle:
            raise ValueError(
                f"swing-up setting 'fall_angle' ({self.fall_angle:g} rad) must exceed "
                f"'catch_angle' ({self.catch_angle:g} rad)"
            )
        if self.catch_angle >= math.pi / 2:
            raise ValueError(f"swing-up setting 'catch_angle' = {self.catch_angle:g} rad must be below pi/2")
        bad_sample_limit(self.max_bad_samples, "swing-up setting 'max_bad_samples'")

    @classmethod
    def preset(cls, name: str = "srv02-rotpen") -> SwingUpSettings:
        """Documented defaults per rig (tuned on the nonlinear model of :mod:`plant_fmu`)."""
        if name == "srv02-rotpen":
            return cls()
        if name == "qube-servo2":
            # Light, direct-drive pendulum: a faster, gentler pump and the QUBE's +-10 V; E_ref and
            # E_raise_max are 0.05 d and 0.3 d, as on the SRV02.  v_max 8 V (of its 10): 1e-2 N.m of
            # Coulomb friction takes 2 V of its motor, and with 6 V the pump stalled 72 deg short on
            # such a rig in Jacobi order (docs/studies/robust.md)
            return cls(mu=1000.0, acc_max=50.0, k_theta=20.0, k_theta_dot=3.0, v_max=8.0, E_ref=7.6e-4,
                       E_raise_max=4.6e-3)
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PendulumParameters.PRESETS)}")

    def replace(self, **changes) -> SwingUpSettings:
        return dataclasses.replace(self, **changes)


def pendulum_energy(alpha: float, alpha_dot: float, p: PendulumParameters) -> float:
    """Pendulum energy about its pivot, J: 0 upright at rest, -2 d hanging at rest."""
    return 0.5 * p.c * alpha_dot**2 + p.d * (math.cos(alpha) - 1.0)


def voltage_for_arm_acceleration(acc: float, alpha: float, theta_dot: float, alpha_dot: float,
                                 p: PendulumParameters) -> float:
    """Vm (V) for which seed Eq. 1 gives theta_ddot = ``acc`` (rad/s^2) in the present state."""
    sa, ca = math.sin(alpha), math.cos(alpha)
    det = p.a * p.c - (p.b * ca) ** 2
    # Eq. 1, first line, solved for Vm.
    return (acc * det / p.c + p.e * theta_dot + p.b * sa * alpha_dot**2 - p.b * p.d * ca * sa / p.c) / p.f


def predict_state(z, voltages, p: PendulumParameters, dt: float) -> tuple[float, float, float, float]:
    """The state ``z = (theta, alpha, theta_dot, alpha_dot)`` (rad, rad/s; alpha about upright)
    after the ``voltages`` (V, one per sample, oldest first) still on their way to the plant:
    seed Eq. 1 on the controller's model, one explicit Euler step per sample."""
    theta, alpha, theta_dot, alpha_dot = z
    for v in voltages:
        sa, ca = math.sin(alpha), math.cos(alpha)
        h1 = p.f * v - p.e * theta_dot - p.b * sa * alpha_dot**2
        h2 = p.d * sa
        det = p.a * p.c - (p.b * ca) ** 2
        theta_ddot = (p.c * h1 + p.b * ca * h2) / det
        alpha_ddot = (p.b * ca * h1 + p.a * h2) / det
        theta, alpha = theta + dt * theta_dot, alpha + dt * alpha_dot
        theta_dot, alpha_dot = theta_dot + dt * theta_ddot, alpha_dot + dt * alpha_ddot
    return theta, alpha, theta_dot, alpha_dot


def swing_up_voltage(theta: float, alpha: float, theta_dot: float, alpha_dot: float,
                     p: PendulumParameters, s: SwingUpSettings, E_target: float | None = None) -> float:
    """Energy-based swing-up command, V (saturated to ``s.v_max``), towards ``E_target`` J
    (default ``s.E_ref``)."""
    E_target = s.E_ref if E_target is None else E_target
    E = pendulum_energy(alpha, alpha_dot, p)
    pump = alpha_dot * math.cos(alpha)
    direction = 1.0 if pump >= 0.0 else -1.0  # sign(0) = +1 kicks a pendulum hanging at rest
    acc = max(-s.acc_max, min(s.acc_max, s.mu * (E_target - E) / (2.0 * p.d) * direction))
    acc -= s.k_theta * theta + s.k_theta_dot * theta_dot
    v = voltage_for_arm_acceleration(acc, alpha, theta_dot, alpha_dot, p)
    return max(-s.v_max, min(s.v_max, v))


#: a passage whose deficit is at least this fraction of the previous one's: the pump has stalled
STALL_RATIO = 0.9


class EnergyTarget:
    """The pump's target energy, J: ``E_ref`` plus what passages that stopped short fell short by.

    A passage is armed once the pendulum is in the lower half (|alpha| > pi/2); it turns where
    alpha_dot changes sign.  When it turns in the upper half, its potential deficit
    ``d (1 - cos(alpha))`` (free of the model's c) is added to the target, up to ``E_raise_max``,
    if the passage was a near miss (within twice the catch angle) or the pump has stalled (the
    deficit at least ``STALL_RATIO`` of the previous passage's): the next passage then aims that
    much higher.  A pump still building up (each passage well above the last) is left alone.
    ``update`` is called once per swing-up sample with the angle about upright and its rate (the
    pump's own inputs)."""

    def __init__(self, settings: SwingUpSettings):
        self.s = settings
        self.reset()

    def reset(self, raised: float = 0.0, armed: bool = False, last_rate: float = 0.0, last_deficit: float = 0.0):
        self.raised, self.armed, self.last_rate, self.last_deficit = raised, armed, last_rate, last_deficit

    def checked(self, snap) -> tuple[float, bool, float, float]:
        """``snap`` = (raised J, armed, last rate rad/s, last deficit J) after checking it, for :meth:`reset`;
        ValueError naming the field."""
        try:
            raised, armed, last_rate, last_deficit = snap
        except (TypeError, ValueError):
            raise ValueError(f"'energy' = {snap!r} must be (raised, armed, last_rate, last_deficit)") from None
        raised = check.number(raised, "energy.raised", what=" J (energy target raise)")
        last_rate = check.number(last_rate, "energy.last_rate", what=" rad/s")
        last_deficit = check.number(last_deficit, "energy.last_deficit", what=" J")
        if not 0.0 <= raised <= self.s.E_raise_max or last_deficit < 0.0:
            raise ValueError(f"'energy.raised' = {raised!r} J must be in [0, E_raise_max = {self.s.E_raise_max:g}] "
                             f"and 'energy.last_deficit' = {last_deficit!r} J >= 0")
        return raised, check.flag(armed, "energy.armed"), last_rate, last_deficit

    def update(self, alpha: float, alpha_dot: float, p: PendulumParameters) -> float:
        s = self.s
        if abs(alpha) > math.pi / 2:
            self.armed = True
        elif self.armed and alpha_dot * self.last_rate < 0.0:
            self.armed = False
            deficit = p.d * (1.0 - math.cos(alpha))
            if abs(alpha) < 2.0 * s.catch_angle or deficit >= STALL_RATIO * self.last_deficit > 0.0:
                self.raised = min(self.raised + deficit, s.E_raise_max)
            self.last_deficit = deficit
        self.last_rate = alpha_dot
        return s.E_ref + self.raised


class VelocityEstimator:
    """Filtered backward difference of an angle: the derivative seen through a first-order
    low-pass of bandwidth ``cutoff`` rad/s (Quanser's 50 s / (s + 50) in discrete form), the
    low-pass discretized exactly for a held input (zero-order hold):
    ``v(k) = v(k-1) + (1 - exp(-cutoff dt)) ((y(k) - y(k-1)) / dt - v(k-1))``; ``v`` starts at
    rest, and the first ``update`` after a ``reset`` without an angle only stores the angle; an
    angle ``samples`` sample times after the last one (bad samples between) is differenced over
    that time.  The velocity estimator of every controller block (supervisor and ``LQRBalance``)."""

    def __init__(self, dt: float, cutoff: float):
        self.dt = dt
        self.k = 1.0 - math.exp(-cutoff * dt)
        self.reset()

    def reset(self, angle: float | None = None, rate: float = 0.0):
        self.last = angle
        self.rate = rate

    def update(self, angle: float, samples: int = 1) -> float:
        if self.last is not None:
            raw = (angle - self.last) / (self.dt * samples)
            self.rate += self.k * (raw - self.rate)
        self.last = angle
        return self.rate


class Supervisor:
    """Chooses the mode from the measurements: swing-up until the catch window, balance until
    the pendulum falls past ``fall_angle``, fault after too many bad measurements: ``bad_samples``
    is the leaky count of ``ihmpc_fmu.measurement.leaky_count``."""

    def __init__(self, settings: SwingUpSettings, start_mode: int = SWING_UP):
        if start_mode not in (SWING_UP, BALANCE):
            raise ValueError(f"start_mode must be {SWING_UP} ({MODE_NAMES[SWING_UP]}) or {BALANCE} "
                             f"({MODE_NAMES[BALANCE]}), got {start_mode!r}")
        self.s = settings
        self.start_mode = start_mode
        self.reset()

    def reset(self):
        self.mode = self.start_mode
        self.bad_samples = 0
        self.catches = 0
        self.falls = 0

    def next_mode(self, alpha: float, alpha_dot: float, finite: bool) -> int:
        """Mode for this sample; ``alpha`` wrapped about upright (rad)."""
        if self.mode == FAULT:
            return FAULT
        self.bad_samples = leaky_count(self.bad_samples, not finite)
        if not finite:
            if too_many_bad(self.bad_samples, self.s.max_bad_samples):
                self.mode = FAULT
            return self.mode
        if self.mode == SWING_UP and abs(alpha) < self.s.catch_angle and abs(alpha_dot) < self.s.catch_rate:
            self.mode = BALANCE
            self.catches += 1
        elif self.mode == BALANCE and abs(alpha) > self.s.fall_angle:
            self.mode = SWING_UP
            self.falls += 1
        return self.mode
