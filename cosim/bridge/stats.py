"""Deadline statistics of the bridge's cycles (what ``cosim bridge`` prints and its summary holds)."""

from __future__ import annotations

import numpy as np

from ..clock import LATE


def percentile(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def _largest(x: np.ndarray) -> float:
    return float(x.max()) if len(x) else float("nan")


def deadline_stats(step: float, timing: np.ndarray, skipped: int = 0, skip_events: int = 0) -> dict:
    """Statistics of the completed cycles; ``timing``: one row per cycle, in s, the columns of
    :data:`cosim.bridge.log.DEADLINE` .. ``DONE`` (deadline, wake-up, encoder read start, read
    duration, controller doStep, voltage written; times relative to the clock's t0).

    * latency: deadline -> voltage written (``done - deadline``);
    * miss: the voltage of cycle k was written after the deadline of cycle k+1 (latency > step);
    * late start: woke more than 100 us after the deadline;
    * skipped: deadlines passed during stalls, at which no cycle ran (``skip_events`` stalls);
    * sampling jitter: |(s_k - s_{k-1}) - (d_k - d_{k-1})|, s_k = the time the encoder read of cycle
      k began, d_k its deadline (one step apart, or more across skipped deadlines);
    * ``io_delay_fit``: the controller's ``io_delay`` that fits this link, the median latency in whole
      samples (rounded: 0 while the voltage is written within half a sample of its deadline).
    """
    deadline, woke, read_start, read, ctrl, done = np.asarray(timing, dtype=float).reshape(-1, 6).T
    n = len(done)
    lat = done - deadline
    late = woke - deadline
    jit = np.abs(np.diff(read_start) - np.diff(deadline))
    us = 1e6
    out = {"cycles": int(n), "misses": int(np.count_nonzero(lat > step)), "skipped_deadlines": int(skipped),
           "skip_events": int(skip_events), "late_starts": int(np.count_nonzero(late > LATE))}
    for name, x in (("latency", lat), ("wake_late", late), ("read", read), ("controller", ctrl)):
        out[f"{name}_p50_us"] = percentile(x, 50) * us
        out[f"{name}_p99_us"] = percentile(x, 99) * us
        out[f"{name}_max_us"] = _largest(x) * us
    out["jitter_p99_us"] = percentile(jit, 99) * us
    out["jitter_max_us"] = _largest(jit) * us
    out["io_delay_fit"] = int(round(percentile(lat, 50) / step)) if n else None
    return out


def format_stats(s: dict) -> str:
    if not s.get("cycles"):
        return "deadline statistics: no cycles completed"
    rate = s["misses"] / s["cycles"]
    return (f"deadline statistics: {s['cycles']} cycles, {s['misses']} misses ({rate:.2e}; latency > one step), "
            f"{s['late_starts']} late starts (> 100 us), {s.get('skipped_deadlines', 0)} deadlines skipped in "
            f"{s.get('skip_events', 0)} stalls; "
            f"latency (deadline -> voltage written) p50 {s['latency_p50_us']:.0f} us, "
            f"p99 {s['latency_p99_us']:.0f} us, max {s['latency_max_us']:.0f} us; "
            f"read p50 {s['read_p50_us']:.0f} us, p99 {s['read_p99_us']:.0f} us; "
            f"controller doStep p50 {s['controller_p50_us']:.0f} us, p99 {s['controller_p99_us']:.0f} us, "
            f"max {s['controller_max_us']:.0f} us; "
            f"sampling jitter p99 {s['jitter_p99_us']:.1f} us, max {s['jitter_max_us']:.0f} us; "
            f"controller io_delay that fits: {s.get('io_delay_fit')}")
