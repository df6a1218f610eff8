"""Which measurements a rig can produce: the gate every controller block puts before its estimator.

A sample is *bad* when ``theta``, ``alpha`` or the set point ``theta_ref`` is non-finite, out of its
plausible range, or when an angle moved further since the last good sample than the pendulum can
move in that time.  A bad sample is never shown to an estimator or a control law: the block holds
its input and predicts over the sample as for a missing one.

The fault count is leaky (:func:`leaky_count`): a bad sample adds ``BAD_WEIGHT`` = 4, a good one takes
1 off (never below 0), and the fault latches when the count exceeds ``4 max_bad_samples``
(:func:`too_many_bad`).  A run of bad samples from a clean count therefore faults at its
``max_bad_samples + 1``-th sample, as a count of bad samples in a row would; bad samples that keep
coming between good ones fault too when they are more than one sample in five (each bad one adds
4, the 4 good ones after it take them off again): with every other sample bad and the default 5,
at the 13th sample.

The bounds (:meth:`MeasurementBounds.from_parameters`, derivation in ``docs/controller.md``):

* range: ``|theta| <= theta_max`` and ``|theta_ref| <= theta_max`` (default 10 turns), ``|alpha| <=
  alpha_max`` (default 1000 turns; the angles are the encoders' continuous counts, not wrapped);
* jump: ``|y(k) - y_good| <= (n + 1) * move + quantum`` for each angle, ``y_good`` the last good
  sample and ``n`` the bad samples since it: ``move`` is the furthest the angle goes in one sample,
  ``margin`` times the fastest the pendulum can plausibly turn (``sqrt(4 d / c)`` rad/s, the
  pendulum falling from upright at rest, and the arm's no-load speed ``f V / e`` at the largest
  voltage ``V`` it can get) times ``dt``; ``quantum`` two encoder counts.  After a glitch the next
  good reading is within one more ``move`` of ``y_good`` and passes; a genuine reading after a
  held period is never rejected for long, the bound grows by ``move`` a sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant_fmu.parameters import PendulumParameters

from . import snapshot_check as check

__all__ = ["MeasurementBounds", "MeasurementGate", "SPEED_MARGIN", "THETA_TURNS", "ALPHA_TURNS",
           "NON_FINITE", "MAX_BAD_SAMPLES", "MAX_BAD_SAMPLES_LIMIT", "BAD_WEIGHT", "bad_sample_limit",
           "leaky_count", "too_many_bad", "fault_count_bound", "ramp_to_zero"]

#: the plausible speeds are this many times the nominal ones (disturbances, model mismatch)
SPEED_MARGIN = 4.0
#: default ranges, turns
THETA_TURNS, ALPHA_TURNS = 10.0, 1000.0
#: the reason of a non-finite sample (as the native runtime's ``ihmpc_fault_message(1)``)
NON_FINITE = "non-finite measurement or set point"

#: the counts of bad samples saturate here (the native runtime's are C ints)
BAD_COUNT_MAX = 1_000_000_000
#: bad samples in a row a standalone balance law tolerates (the supervisor's: ``SwingUpSettings``)
MAX_BAD_SAMPLES = 5
#: the largest ``max_bad_samples`` (the FMUs' range): the fault count's bound 4 (max + 1) stays a C int
MAX_BAD_SAMPLES_LIMIT = 1_000_000
#: what a bad sample adds to the leaky fault count (a good one takes 1 off)
BAD_WEIGHT = 4

TWO_PI = 2.0 * math.pi


def bad_sample_limit(value, name: str = "max_bad_samples") -> int:
    """``max_bad_samples`` of a balance law, checked: an integer >= 0, at most ``MAX_BAD_SAMPLES_LIMIT``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_BAD_SAMPLES_LIMIT:
        raise ValueError(f"{name} = {value!r} must be an integer >= 0 (at most {MAX_BAD_SAMPLES_LIMIT})")
    return value


def leaky_count(count: int, bad: bool) -> int:
    """The fault count after one more sample: ``BAD_WEIGHT`` more for a bad one (saturating at
    ``BAD_COUNT_MAX``), 1 less for a good one (floor 0)."""
    return min(count + BAD_WEIGHT, BAD_COUNT_MAX) if bad else max(count - 1, 0)


def too_many_bad(count: int, max_bad_samples: int) -> bool:
    """Whether the fault count ``count`` latches the fault of a block tolerating ``max_bad_samples``."""
    return count > BAD_WEIGHT * max_bad_samples


def fault_count_bound(max_bad_samples: int, faulted: bool) -> int:
    """The largest fault count a block tolerating ``max_bad_samples`` holds: ``4 max_bad_samples``
    before its fault, one bad sample more once latched (the count stops there)."""
    return BAD_WEIGHT * (max_bad_samples + 1 if faulted else max_bad_samples)


def ramp_to_zero(u: float, du_max: float) -> float:
    """One step of the fault ramp: ``u`` (V, finite) towards 0 V by at most ``du_max`` V."""
    return u - max(-du_max, min(du_max, u))


@dataclass(frozen=True)
class MeasurementBounds:
    """What a plausible sample is (rad): ``theta_max``, ``alpha_max`` the ranges of ``|theta|``
    (also of ``|theta_ref|``) and ``|alpha|``; ``theta_move``, ``alpha_move`` the furthest each
    angle goes in one sample; ``theta_quantum``, ``alpha_quantum`` the encoders' share of a jump."""

    theta_max: float
    alpha_max: float
    theta_move: float
    alpha_move: float
    theta_quantum: float = 0.0
    alpha_quantum: float = 0.0

    def __post_init__(self):
        for name in ("theta_max", "alpha_max", "theta_move", "alpha_move"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0) or math.isnan(v):
                raise ValueError(f"measurement bound {name!r} = {v!r} rad must be > 0")
        for name in ("theta_quantum", "alpha_quantum"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"measurement bound {name!r} = {v!r} rad must be a finite number >= 0")

    @classmethod
    def from_parameters(cls, p: PendulumParameters, dt: float, u_limit: float, margin: float = SPEED_MARGIN,
                        theta_turns: float = THETA_TURNS, alpha_turns: float = ALPHA_TURNS) -> MeasurementBounds:
        """The bounds of a rig ``p`` sampled every ``dt`` s whose motor gets at most ``u_limit`` V
        (capped at the amplifier's ``p.v_max``): see the module docstring."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} s must be finite and > 0")
        if not (math.isfinite(margin) and margin >= 1):
            raise ValueError(f"speed margin = {margin!r} must be a finite number >= 1")
        volts = min(abs(float(u_limit)), float(p.v_max))
        alpha_speed = margin * math.sqrt(4.0 * p.d / p.c)  # falling from upright at rest: c w^2 / 2 = 2 d
        theta_speed = margin * p.f * volts / p.e  # the motor's no-load speed at that voltage
        return cls(theta_max=theta_turns * TWO_PI, alpha_max=alpha_turns * TWO_PI,
                   theta_move=theta_speed * dt, alpha_move=alpha_speed * dt,
                   theta_quantum=_counts(2, p.encoder_theta), alpha_quantum=_counts(2, p.encoder_alpha))

    @classmethod
    def for_controller(cls, p: PendulumParameters, dt: float, u_min: float, u_max: float) -> MeasurementBounds:
        """:meth:`from_parameters` for a controller with the input limits ``u_min``, ``u_max`` V."""
        return cls.from_parameters(p, dt, max(abs(u_min), abs(u_max)))

    def as_list(self) -> list[float]:
        """In the order of the native design data's ``gate`` entry."""
        return [self.theta_max, self.alpha_max, self.theta_move, self.alpha_move, self.theta_quantum,
                self.alpha_quantum]


def _counts(n: int, per_rev: int) -> float:
    return n * TWO_PI / per_rev if per_rev > 0 else 0.0


class MeasurementGate:
    """Decides per sample whether ``(theta, alpha, theta_ref)`` is good (:meth:`check`), remembering the
    last good angles and how many bad samples followed them.  ``bad`` counts the bad samples in a
    row (the jump bound and the velocity estimates use it); ``fault_count`` is the leaky count a
    block latches its fault on (:func:`leaky_count`, :meth:`too_many`).  The native runtime repeats
    :meth:`check` operation for operation."""

    def __init__(self, bounds: MeasurementBounds):
        if not isinstance(bounds, MeasurementBounds):
            raise ValueError(f"bounds must be a MeasurementBounds, got {bounds!r}")
        self.bounds = bounds
        self.reset()

    def reset(self, theta: float | None = None, alpha: float | None = None):
        """Forget the history; with ``theta``, ``alpha`` (rad) they are the last good sample."""
        self.good = None if theta is None or alpha is None else (float(theta), float(alpha))
        self.bad = 0
        self.fault_count = 0

    def miss(self):
        """A sample judged bad elsewhere (the block's caller): counted like one of ours."""
        self.bad = min(self.bad + 1, BAD_COUNT_MAX)
        self.fault_count = leaky_count(self.fault_count, True)

    def too_many(self, max_bad_samples: int) -> bool:
        """Whether the bad samples so far latch the fault of a block tolerating ``max_bad_samples``."""
        return too_many_bad(self.fault_count, max_bad_samples)

    def check(self, theta: float, alpha: float, theta_ref: float) -> str:
        """``""`` for a good sample (it becomes the reference), else why it is bad (and it is counted)."""
        reason = self._reason(theta, alpha, theta_ref)
        if reason:
            self.miss()
        else:
            self.good = (theta, alpha)
            self.bad = 0
            self.fault_count = leaky_count(self.fault_count, False)
        return reason

    def _reason(self, theta: float, alpha: float, theta_ref: float) -> str:
        b, good = self.bounds, self.good
        isfinite = math.isfinite
        if (isfinite(theta) and isfinite(alpha) and isfinite(theta_ref) and abs(theta) <= b.theta_max
                and abs(alpha) <= b.alpha_max and abs(theta_ref) <= b.theta_max):
            if good is None:
                return ""
            samples = self.bad + 1
            if (abs(theta - good[0]) <= samples * b.theta_move + b.theta_quantum
                    and abs(alpha - good[1]) <= samples * b.alpha_move + b.alpha_quantum):
                return ""
        return self._explain(theta, alpha, theta_ref)

    def _explain(self, theta: float, alpha: float, theta_ref: float) -> str:
        """Why a sample :meth:`_reason` refused is bad (the same tests, in the same order)."""
        if not (math.isfinite(theta) and math.isfinite(alpha) and math.isfinite(theta_ref)):
            return NON_FINITE
        b = self.bounds
        for name, v, limit in (("theta", theta, b.theta_max), ("alpha", alpha, b.alpha_max),
                               ("theta_ref", theta_ref, b.theta_max)):
            if not abs(v) <= limit:
                return f"implausible measurement: {name} = {v:g} rad, beyond +-{limit:g} rad"
        samples = self.bad + 1
        for name, v, last, move, quantum in (("theta", theta, self.good[0], b.theta_move, b.theta_quantum),
                                             ("alpha", alpha, self.good[1], b.alpha_move, b.alpha_quantum)):
            bound = samples * move + quantum
            if not abs(v - last) <= bound:  # NaN-safe: a corrupt reference rejects
                return (f"implausible measurement: {name} moved {v - last:+g} rad in {samples} sample(s), "
                        f"more than {bound:g} rad")
        return "implausible measurement"  # not reached: _reason refused it for one of the above

    def snapshot(self) -> tuple:
        return (self.good, self.bad, self.fault_count)

    def checked(self, snap) -> tuple:
        """``snap`` (a :meth:`snapshot`) after checking it, for :meth:`restore`; ValueError naming the field."""
        try:
            good, bad, fault_count = snap
        except (TypeError, ValueError):
            raise ValueError(f"measurement gate state {snap!r} must be (last good sample, bad samples in a row, "
                             "fault count)") from None
        if good is not None and not (isinstance(good, list | tuple) and len(good) == 2):
            raise ValueError(f"measurement gate state: last good sample {good!r} must be 2 finite angles or None")
        if good is not None:
            good = tuple(check.number(v, f"gate.good[{i}]", math.inf, " rad (the gate's last good sample)")
                         for i, v in enumerate(good))
            if not (abs(good[0]) <= self.bounds.theta_max and abs(good[1]) <= self.bounds.alpha_max):
                raise ValueError(f"measurement gate state: last good sample {list(good)!r} rad is beyond the "
                                 f"plausible range (|theta| <= {self.bounds.theta_max:g}, "
                                 f"|alpha| <= {self.bounds.alpha_max:g})")
        bad = check.integer(bad, "gate.bad", 0, BAD_COUNT_MAX, " (bad samples in a row)")
        fault_count = check.integer(fault_count, "gate.fault_count", min(BAD_WEIGHT * bad, BAD_COUNT_MAX),
                                    BAD_COUNT_MAX, f" (leaky fault count: at least {BAD_WEIGHT} x the bad samples "
                                    "in a row)")
        return good, bad, fault_count

    def restore(self, snap):
        """Back to a :meth:`snapshot`; ValueError naming the field if it is not one (nothing changed then)."""
        self.good, self.bad, self.fault_count = self.checked(snap)
