"""Scenario time signals (inputs not driven by an FMU): constant, square wave, pulses, steps.

A signal is defined in a scenario's ``[signals.NAME]`` table with a ``target`` (``instance.input``),
a ``type`` and its fields (SI units, times in s).  The master evaluates each signal once on the
whole time grid (vectorized), so a step only copies a number.  ``square_wave`` makes the square
wave of the loops without FMUs and the studies (``cosim.closed_loop``); a ``Signal`` is also a
function of one time, ``signal(t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import UserError

_EPS = 1e-9  # s: communication points k*h carry round-off; a switch at t0 applies from k*h ~ t0


def _num(sig: str, key: str, value, *, positive=False, allow_inf=False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UserError(f"signal {sig!r}: {key} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise UserError(f"signal {sig!r}: {key} = {value!r} must be finite")
    if positive and not v > 0:
        raise UserError(f"signal {sig!r}: {key} = {value!r} must be > 0")
    return v


def _nums(sig: str, key: str, value) -> list[float]:
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, list):
        raise UserError(f"signal {sig!r}: {key} must be a list of numbers, got {value!r}")
    return [_num(sig, key, v) for v in value]


FIELDS = {
    "constant": {"value"},
    "square": {"amplitude", "period", "start", "stop", "offset"},
    "pulses": {"amplitude", "times", "width", "offset"},
    "steps": {"times", "values", "initial"},
}


@dataclass
class Signal:
    """One scenario signal; ``evaluate(t)`` is vectorized over a numpy array of times."""

    name: str
    target: str
    type: str
    fields: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.type not in FIELDS:
            raise UserError(f"signal {self.name!r}: unknown type {self.type!r}; choose one of {', '.join(FIELDS)}")
        unknown = set(self.fields) - FIELDS[self.type]
        if unknown:
            raise UserError(f"signal {self.name!r}: unknown field(s) {', '.join(sorted(unknown))} for a "
                            f"{self.type} signal (fields: {', '.join(sorted(FIELDS[self.type]))})")
        f, n = self.fields, self.name
        if self.type == "constant":
            self.value = _num(n, "value", f.get("value", 0.0), allow_inf=False)
        elif self.type == "square":
            self.amplitude = _num(n, "amplitude", f.get("amplitude", 1.0))
            self.period = _num(n, "period", f.get("period", 1.0), positive=True)
            self.start = _num(n, "start", f.get("start", 0.0))
            self.stop = _num(n, "stop", f.get("stop", math.inf), allow_inf=True)
            self.offset = _num(n, "offset", f.get("offset", 0.0))
        elif self.type == "pulses":
            self.times = _nums(n, "times", f.get("times", []))
            amp = f.get("amplitude", 1.0)
            self.amplitudes = _nums(n, "amplitude", amp)
            if len(self.amplitudes) == 1:
                self.amplitudes = self.amplitudes * len(self.times)
            if len(self.amplitudes) != len(self.times):
                raise UserError(f"signal {n!r}: {len(self.amplitudes)} amplitudes for {len(self.times)} times")
            self.width = _num(n, "width", f.get("width", 0.01), positive=True)
            self.offset = _num(n, "offset", f.get("offset", 0.0))
        elif self.type == "steps":
            self.times = _nums(n, "times", f.get("times", []))
            self.values = _nums(n, "values", f.get("values", []))
            if len(self.values) != len(self.times):
                raise UserError(f"signal {n!r}: {len(self.values)} values for {len(self.times)} times")
            if self.times != sorted(self.times):
                raise UserError(f"signal {n!r}: times must be increasing")
            self.initial = _num(n, "initial", f.get("initial", 0.0))

    def __call__(self, t: float) -> float:
        """The value at one time ``t`` (s)."""
        return float(self.evaluate(np.asarray(t, dtype=float)))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.type == "constant":
            return np.full(t.shape, self.value)
        if self.type == "square":
            half = self.period / 2.0
            k = np.floor((t - self.start) / half + _EPS / half)
            on = (t + _EPS >= self.start) & (t + _EPS < self.stop)
            wave = np.where(np.mod(k, 2) == 0, self.amplitude, -self.amplitude)
            return self.offset + np.where(on, wave, 0.0)
        if self.type == "pulses":
            out = np.full(t.shape, self.offset)
            for t0, a in zip(self.times, self.amplitudes, strict=True):
                out += np.where((t + _EPS >= t0) & (t + _EPS < t0 + self.width), a, 0.0)
            return out
        # steps
        out = np.full(t.shape, self.initial)
        for t0, v in zip(self.times, self.values, strict=True):
            out = np.where(t + _EPS >= t0, v, out)
        return out

    def events(self, t_end: float) -> list[float]:
        """Times (< t_end) at which the signal changes value (set-point changes, pulse starts)."""
        if self.type == "square":
            out, t = [], self.start
            half = self.period / 2.0
            stop = min(self.stop, t_end)
            while t < stop - _EPS:
                out.append(t)
                t = self.start + half * (len(out))
            if self.stop < t_end:
                out.append(self.stop)
            return out
        if self.type in ("pulses", "steps"):
            return [t for t in self.times if t < t_end]
        return []

    def active_window(self, t_end: float) -> tuple[float, float] | None:
        """(first, last) change time window of the signal (square: [start, stop))."""
        if self.type == "square":
            return (self.start, min(self.stop, t_end))
        ev = self.events(t_end)
        return (ev[0], ev[-1]) if ev else None


def square_wave(amplitude: float, period: float, start: float = 0.0, offset: float = 0.0,
                stop: float = math.inf, target: str = "") -> Signal:
    """``offset`` until ``start``, then ``offset + amplitude``, ``offset - amplitude``, ... each half
    ``period`` until ``stop``, then ``offset`` again (units of ``amplitude``; times in s)."""
    fields = dict(amplitude=amplitude, period=period, start=start, offset=offset, stop=stop)
    return Signal("square", target, "square", fields)
