"""The ranges of the bridge's and the emulator's settings, in one table, checked before anything runs.

Each entry: (low, high, unit, what).  A value outside ``[low, high]``, NaN, inf or not a number is
bad input (:class:`~cosim.errors.UserError`, exit 2) with a one-line message naming the option.
"""

from __future__ import annotations

import math

from ..errors import UserError
from . import protocol as P

MAX_VOLTAGE = 12.0  # V: the largest amplifier output of the supported rigs (SRV02 + VoltPAQ, QUBE: 10 V)

BOUNDS: dict[str, tuple[float, float, str]] = {
    "duration": (0.0, 3600.0, "s"),  # bridge: per-sample timing arrays are kept in memory
    "emulate_duration": (0.0, 7 * 86400.0, "s"),
    "step": (1e-4, 0.01, "s"),
    "timeout": (1e-3, 1.0, "s"),
    "watchdog": (*P.WATCHDOG_RANGE, "s"),  # what a rig accepts at ENABLE
    "max_age": (1e-3, 1.0, "s"),
    "spin": (0.0, 2000.0, "us"),
    "v_max": (0.0, MAX_VOLTAGE, "V"),
    "theta_limit": (0.0, 360.0, "deg"),
    "alpha_limit": (0.0, 180.0, "deg"),
    "theta_ref": (-math.pi, math.pi, "rad"),
    "encoder": (4, 1 << 22, "counts/rev"),
    "priority": (1, 99, ""),
    "session_timeout": (0.1, 60.0, "s"),
}

# the bounds that exclude their lower end (a zero step, duration, voltage limit means nothing)
_OPEN_LOW = {"duration", "emulate_duration", "v_max"}


def check(option: str, value, key: str | None = None, *, integer: bool = False) -> float:
    """``value`` if it is a number inside the bounds of ``key`` (default: ``option`` without
    dashes), else :class:`UserError` naming ``option``."""
    key = key or option.lstrip("-").replace("-", "_")
    lo, hi, unit = BOUNDS[key]
    u = f" {unit}" if unit else ""
    low = "(" if key in _OPEN_LOW else "["
    span = f"{low}{lo:g}, {hi:g}]{u}"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UserError(f"{option} must be a number in {span}, got {value!r}")
    if integer and value != int(value):
        raise UserError(f"{option} must be a whole number in {span}, got {value!r}")
    if not math.isfinite(value) or value > hi or value < lo or (key in _OPEN_LOW and value <= lo):
        raise UserError(f"{option} must be in {span}, got {value!r}")
    return value
