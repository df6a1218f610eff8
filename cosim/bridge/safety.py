"""The bridge's safety supervisor: voltage clip, arm and pendulum angle limits.

Each sample, before the voltage reaches the amplifier:

* a non-finite voltage command trips;
* ``|theta| > theta_limit`` trips (the arm is heading for its stops);
* in balance mode (controller ``mode`` 1), ``|wrap(alpha)| > alpha_limit`` trips (the pendulum
  fell while the IHMPC was balancing: on a rig the arm then whips at full voltage);
* otherwise the command is clipped to ``+-v_max``.

A trip writes 0 V, marks the sample as fault mode (2) and ends the run with a one-line reason;
the amplifier is then disabled.  A limit of 0 disables that check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FAULT_MODE = 2
BALANCE_MODE = 1


def wrap(angle: float) -> float:
    """``angle`` in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class SafetyLimits:
    v_max: float = 12.0  # V
    theta_limit: float = math.radians(90.0)  # rad, 0 = off
    alpha_limit: float = math.radians(40.0)  # rad in balance mode, 0 = off

    def __post_init__(self):
        for name in ("v_max", "theta_limit", "alpha_limit"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"safety limit {name} must be a finite number >= 0, got {v!r}")
        if self.v_max <= 0:
            raise ValueError(f"v_max must be > 0, got {self.v_max!r}")

    def check(self, v_cmd: float, theta: float, alpha: float, mode: float) -> tuple[float, str | None]:
        """(voltage to write, trip reason or None)."""
        if not math.isfinite(v_cmd):
            return 0.0, f"non-finite voltage command {v_cmd!r}"
        if not (math.isfinite(theta) and math.isfinite(alpha)):
            return 0.0, f"non-finite angles (theta {theta!r}, alpha {alpha!r})"
        if self.theta_limit and abs(theta) > self.theta_limit:
            return 0.0, (f"arm angle |theta| = {math.degrees(abs(theta)):.1f} deg beyond the limit of "
                         f"{math.degrees(self.theta_limit):.1f} deg")
        if self.alpha_limit and mode == BALANCE_MODE:
            a = wrap(alpha)
            if abs(a) > self.alpha_limit:
                return 0.0, (f"pendulum |alpha| = {math.degrees(abs(a)):.1f} deg from upright in balance mode, "
                             f"beyond the limit of {math.degrees(self.alpha_limit):.1f} deg")
        vm = self.v_max
        return (vm if v_cmd > vm else -vm if v_cmd < -vm else v_cmd), None
