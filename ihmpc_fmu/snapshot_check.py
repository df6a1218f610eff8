"""Checks of a controller snapshot before it is restored (FMU get/set state): every field present, of
its type, finite and within its range.  Each check returns the value to take and raises ValueError
naming the field otherwise, so a ``restore`` checks everything before it changes anything."""

from __future__ import annotations

import math

import numpy as np

#: |value| bound of a restored angle (rad), rate (rad/s) or estimator state, as the native FMU's
STATE_MAX = 1e9
#: V (relative to max(1, |limit|)): the round-off of u + du at a limit
INPUT_TOL = 1e-9
#: DAQP's constraint states a warm start may hold: inactive, upper bound active, lower bound active
WARM_START_CODES = (0, 1, 3)


def field(snap, key: str):
    if not isinstance(snap, dict) or key not in snap:
        raise ValueError(f"snapshot field {key!r} is missing")
    return snap[key]


def number(value, name: str, bound: float = STATE_MAX, what: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"snapshot field {name!r} = {value!r} is not a number")
    v = float(value)
    if not (math.isfinite(v) and abs(v) <= bound):
        raise ValueError(f"snapshot field {name!r} = {v!r}{what} is not finite within {bound:g}")
    return v


def integer(value, name: str, lo: int, hi: int, what: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not lo <= value <= hi:
        raise ValueError(f"snapshot field {name!r} = {value!r}{what} is not an integer in [{lo}, {hi}]")
    return int(value)


def flag(value, name: str) -> bool:
    if not isinstance(value, bool | int | np.integer) or value not in (0, 1):
        raise ValueError(f"snapshot field {name!r} = {value!r} is not a boolean")
    return bool(value)


def held_input(value, name: str, u_min: float, u_max: float) -> float:
    """The held input: finite, within [u_min, u_max] (0 V, where a controller starts, included)."""
    u = number(value, name, math.inf, " V")
    lo, hi = min(u_min, 0.0), max(u_max, 0.0)
    tol = INPUT_TOL * max(1.0, *(abs(v) for v in (lo, hi) if math.isfinite(v)))
    if not lo - tol <= u <= hi + tol:
        raise ValueError(f"snapshot field {name!r} = {u!r} V (the held input) is outside the limits "
                         f"[{u_min:g}, {u_max:g}] V")
    return u


def pending_moves(value, name: str, n: int, u_min: float, u_max: float) -> list[float]:
    """The ``n`` moves on their way (a declared delay): a list of finite numbers, each within the limits'
    span (an empty list without a delay), as the native FMU's state check."""
    if not isinstance(value, list | tuple):
        raise ValueError(f"snapshot field {name!r} = {value!r} is not a list of {n} moves")
    x = vector(value, name, n, " V (moves on their way)") if n else np.zeros(0)
    if len(value) != n:
        raise ValueError(f"snapshot field {name!r} has {len(value)} moves, expected {n} (io_delay)")
    lo, hi = min(u_min, 0.0), max(u_max, 0.0)
    tol = INPUT_TOL * max(1.0, *(abs(v) for v in (lo, hi) if math.isfinite(v)))
    for i, du in enumerate(x):
        if not abs(du) <= (hi - lo) + tol:
            raise ValueError(f"snapshot field {name}[{i}] = {float(du)!r} V (a move on its way) is not within the "
                             f"limits' span {hi - lo:g} V")
    return x.tolist()


def vector(value, name: str, n: int, what: str = "") -> np.ndarray:
    try:
        x = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"snapshot field {name!r}{what} is not a vector of numbers") from None
    if x.shape != (n,):
        raise ValueError(f"snapshot field {name!r}{what} has shape {x.shape}, expected ({n},)")
    bad = ~(np.isfinite(x) & (np.abs(x) <= STATE_MAX))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"snapshot field {name}[{i}] = {float(x[i])!r}{what} is not finite within {STATE_MAX:g}")
    return x


def velocities(value, name: str) -> tuple:
    """(theta_last, theta_rate, alpha_last, alpha_rate) of two VelocityEstimators: a last angle (None
    before the first sample, the rate then 0) and a rate."""
    if not isinstance(value, list | tuple) or len(value) != 4:
        raise ValueError(f"snapshot field {name!r} = {value!r} is not (theta_last, theta_rate, alpha_last, "
                         "alpha_rate)")
    out = []
    for i, (part, v) in enumerate(zip(("theta_last", "theta_rate", "alpha_last", "alpha_rate"), value, strict=True)):
        if i % 2 == 0 and v is None:
            out.append(None)
            continue
        out.append(number(v, f"{name}.{part}", what=" (velocity estimator)"))
        if i % 2 == 1 and out[-2] is None and out[-1] != 0.0:
            raise ValueError(f"snapshot field {name}.{part} = {v!r} before any sample (its last angle is None)")
    return tuple(out)


def warm_start(value, name: str, rows: int, moves: int) -> np.ndarray:
    """A DAQP warm start: one constraint state per row, at most ``moves`` rows active."""
    try:
        s = np.array(value)
    except (TypeError, ValueError):
        s = None
    if s is None or s.shape != (rows,) or not (s.size == 0 or np.issubdtype(s.dtype, np.integer)):
        raise ValueError(f"snapshot field {name!r} (QP warm start) is not {rows} integer codes")
    bad = ~np.isin(s, WARM_START_CODES)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"snapshot field {name}[{i}] = {int(s[i])} (QP warm start) is not a constraint state of "
                         f"row {i} (0 inactive, 1 upper bound active, 3 lower bound active)")
    if np.count_nonzero(s) > moves:
        raise ValueError(f"snapshot field {name!r} (QP warm start): {np.count_nonzero(s)} active rows, more than "
                         f"the {moves} moves")
    return s.astype(np.intc)
