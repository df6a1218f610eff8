"""The arm's set point as a move: a step becomes a trapezoid the IHMPC can follow (not in the chapter).

Problem 1 takes the set point as constant; a large step of it makes the first moves saturate and the
pendulum lean as far as the move limits let it, whatever the size of the step.  ``MoveShaper`` turns
each step of ``theta_ref`` (a change of more than ``JUMP`` in one sample) into a reference that
accelerates at ``a``, cruises at no more than ``rate_max`` and brakes to stop on the new set point;
``a`` is chosen at the step so that the move takes ``move_time`` (a bang-bang profile, ``a = 4 d /
move_time^2`` for a distance d), within ``acc_min`` .. ``acc_max``.  Small moves therefore lean the
pendulum little (the acceleration of the arm is what tilts it), large ones use the acceleration
the rig has.  Slow set-point changes (at most ``JUMP`` a sample) from rest pass unchanged.

The arithmetic is the native runtime's (``native/c/ihmpc_runtime.c``, ``shaper_step``), operation
for operation.
"""

from __future__ import annotations

import math

from . import snapshot_check as check

__all__ = ["MoveShaper", "JUMP"]

#: a set-point change of more than this in one sample is a step (a new move), rad (1 deg)
JUMP = math.pi / 180.0


class MoveShaper:
    """Trapezoidal moves of the set point; ``move_time`` 0 turns it off (the set point passes)."""

    def __init__(self, dt: float, move_time: float, acc_min: float, acc_max: float, rate_max: float):
        self.dt, self.move_time = float(dt), float(move_time)
        self.acc_min, self.acc_max, self.rate_max = float(acc_min), float(acc_max), float(rate_max)
        self.reset()

    def reset(self):
        """The next set point is taken as it is (no move under way)."""
        self.started = False
        self.r = self.v = self.goal = 0.0
        self.a = self.acc_max

    def state(self) -> list[float]:
        return [float(self.started), self.r, self.v, self.goal, self.a]

    def checked(self, s) -> list[float]:
        """``s`` (a :meth:`state`) after checking it, for :meth:`set_state`; ValueError naming the field."""
        if not (isinstance(s, list | tuple) and len(s) == 5):
            raise ValueError(f"'move' = {s!r} (the set point's move) must be [started, r, v, goal, a]")
        started, r, v, goal, a = (check.number(x, f"move.{name}", what=" (the set point's move)")
                                  for name, x in zip(("started", "r", "v", "goal", "a"), s, strict=True))
        if started not in (0.0, 1.0):
            raise ValueError(f"snapshot field 'move.started' = {started!r} (the set point's move) is not 0 or 1")
        if not a >= 0.0:
            raise ValueError(f"snapshot field 'move.a' = {a!r} rad/s^2 (the move's acceleration) must be >= 0")
        return [started, r, v, goal, a]

    def set_state(self, s) -> None:
        s = self.checked(s)
        self.started, self.r, self.v, self.goal, self.a = bool(s[0]), s[1], s[2], s[3], s[4]

    def step(self, target: float) -> float:
        """The reference for this sample, rad, given the set point ``target`` (finite), rad."""
        if self.move_time <= 0.0 or not self.started:
            self.started = True
            self.r = self.goal = target
            self.v = 0.0
            return self.r
        if target != self.goal:
            jump = abs(target - self.goal)
            if self.r == self.goal and self.v == 0.0 and jump <= JUMP:
                self.r = self.goal = target  # a slow change from rest passes
                return self.r
            if jump > JUMP:  # a new move: its acceleration makes it take move_time
                d = abs(target - self.r)
                self.a = min(self.acc_max, max(self.acc_min, 4.0 * d / (self.move_time * self.move_time)))
            self.goal = target
        if self.r == self.goal and self.v == 0.0:
            return self.r
        d = self.goal - self.r
        stop = math.copysign(math.sqrt(2.0 * self.a * abs(d)), d)  # the fastest speed that still stops there
        want = min(self.rate_max, max(-self.rate_max, stop))
        dv = self.a * self.dt
        self.v = self.v + min(dv, max(-dv, want - self.v))
        r = self.r + self.v * self.dt
        if (self.goal - r) * d <= 0.0:  # arrived or passed: on the set point, at rest
            self.r, self.v = self.goal, 0.0
        else:
            self.r = r
        return self.r
