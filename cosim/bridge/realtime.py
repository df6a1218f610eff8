"""Real-time hygiene for the bridge: a sleep-then-spin wall clock, frozen garbage collector,
optional SCHED_FIFO and CPU affinity (applied when permitted, reported, never required), and
deadline statistics.

:class:`RealtimeClock` is a :class:`cosim.master.WallClock`: the master calls ``wait(t_k - t0)``
at the top of every step.  It sleeps until ``spin`` seconds before the deadline, spins on the
monotonic ``perf_counter`` until the deadline and records when it woke; the master then calls
the hardware unit's ``sample`` (the encoders are read at the deadline).
"""

from __future__ import annotations

import gc
import os
import time

import numpy as np

from ..master import WallClock


class RealtimeClock(WallClock):
    """Paces the master at real time (speed 1) on ``time.perf_counter`` (CLOCK_MONOTONIC).

    ``n``: number of steps (sizes the timing arrays).  ``spin``: seconds spun before each deadline.
    ``on_start()``: called as the loop starts.  ``stop_check()``: called before sleeping; it may
    raise (the bridge raises KeyboardInterrupt there after SIGINT/SIGTERM).
    """

    def __init__(self, step: float, n: int, spin: float = 3e-4, stop_check=None,
                 freeze_gc: bool = True, on_start=None):
        super().__init__(1.0)
        self.step, self.n, self.spin = float(step), int(n), float(spin)
        self.stop_check, self.freeze_gc = stop_check, freeze_gc
        self.on_start = on_start
        self.deadline = np.zeros(self.n)  # s after t0
        self.woke = np.zeros(self.n)  # s after t0
        self.k = -1
        self.skipped = 0  # deadlines at which no cycle started (after stalls)
        self.skip_events = 0
        self._gc_was_enabled = gc.isenabled()
        self._gc_frozen = False

    def start(self) -> None:
        if self.on_start is not None:  # e.g. SCHED_FIFO: only for the loop, not for loading the FMUs
            self.on_start()
        if self.freeze_gc:
            gc.collect()
            gc.freeze()  # everything allocated so far is never scanned again
            gc.disable()
            self._gc_frozen = True
        self._t0 = time.perf_counter()

    @property
    def t0(self) -> float:
        return self._t0

    def wait(self, t_rel: float) -> None:
        """Release cycle ``k`` (``t_rel`` = its sample time after the start) at its deadline.

        A cycle that cannot start before the deadline after its own (a stall: the process was
        preempted, the controller or the rig was slow) is never replayed in a burst: every deadline
        that has passed is skipped and counted (``skipped``), and the cycle runs at the next
        deadline of the wall clock, with a fresh measurement.  Sample times seen by the controller
        stay k * step; the deadlines move on by the skipped periods."""
        if self.stop_check is not None:
            self.stop_check()
        step = self.step
        target = self._t0 + t_rel + self.skipped * step
        now = time.perf_counter()
        stalled = False
        while True:
            if now >= target + step:  # the next deadline has passed too: skip to the one ahead
                missed = int((now - target) // step) + 1
                self.skipped += missed
                stalled = True
                target += missed * step
            if now < target - self.spin:
                time.sleep(target - self.spin - now)
            now = time.perf_counter()
            while now < target:
                now = time.perf_counter()
            if now < target + step:  # else preempted while waiting: check again
                break
        if stalled:
            self.skip_events += 1
        late = now - target
        if late > 1e-4:
            self.overruns += 1
        if late > self.max_late:
            self.max_late = late
        k = self.k = self.k + 1
        if k < self.n:
            self.deadline[k] = target - self._t0
            self.woke[k] = now - self._t0

    def restore(self) -> None:
        """Undo :meth:`start`'s garbage-collector changes (call once the loop is over)."""
        if self._gc_frozen:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            self._gc_frozen = False


def apply_priority(priority: int | None = None, cpus: list[int] | None = None, lock_memory: bool = False) -> list[str]:
    """Try SCHED_FIFO at ``priority``, CPU affinity ``cpus`` and mlockall; return one note per
    request saying what happened (failures are notes, not errors)."""
    notes: list[str] = []
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
            notes.append(f"CPU affinity {sorted(os.sched_getaffinity(0))}")
        except (OSError, ValueError, AttributeError) as e:
            notes.append(f"CPU affinity {cpus} not applied ({e})")
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
            notes.append(f"SCHED_FIFO priority {priority}")
        except (OSError, ValueError, AttributeError) as e:
            notes.append(f"SCHED_FIFO priority {priority} not applied ({getattr(e, 'strerror', None) or e})")
    if lock_memory:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            notes.append("memory locked (mlockall)")
        except (OSError, AttributeError) as e:
            notes.append(f"mlockall not applied ({e})")
    return notes


def limit_blas_threads(n: int = 1) -> str | None:
    """Limit every loaded OpenBLAS (numpy's, scipy's) to ``n`` threads: a BLAS call of the
    controller then never wakes worker threads that compete with the loop.  Returns a note."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and ln.split()[-1].startswith("/")})
    except OSError:
        return None
    done = 0
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for sym in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads",
                    "openblas_set_num_threads64_"):
            fn = getattr(lib, sym, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done += 1
                break
    return f"BLAS limited to {n} thread ({done} OpenBLAS librar{'y' if done == 1 else 'ies'})" if done else None


def restore_priority() -> None:
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def percentile(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def deadline_stats(step: float, woke: np.ndarray, deadline: np.ndarray, read_start: np.ndarray,
                   read_lat: np.ndarray, ctrl: np.ndarray, done: np.ndarray, skipped: int = 0,
                   skip_events: int = 0) -> dict:
    """Statistics of ``n`` completed cycles (all arrays in s; ``woke``, ``deadline``,
    ``read_start``, ``done`` relative to t0).

    * latency: deadline -> voltage written (``done - deadline``);
    * miss: the voltage of cycle k was written after the deadline of cycle k+1 (latency > step);
    * late start: woke more than 100 us after the deadline;
    * skipped: deadlines passed during stalls, at which no cycle ran (``skip_events`` stalls);
    * sampling jitter: |(s_k - s_{k-1}) - (d_k - d_{k-1})|, s_k = the time the encoder read of cycle
      k began, d_k its deadline (one step apart, or more across skipped deadlines).
    """
    n = len(done)
    lat = done - deadline[:n]
    late = woke[:n] - deadline[:n]
    period = np.diff(read_start[:n])
    jit = np.abs(period - np.diff(deadline[:n])) if n > 1 else np.zeros(0)
    us = 1e6
    return {
        "cycles": int(n),
        "misses": int(np.count_nonzero(lat > step)),
        "skipped_deadlines": int(skipped),
        "skip_events": int(skip_events),
        "late_starts": int(np.count_nonzero(late > 1e-4)),
        "latency_p50_us": percentile(lat, 50) * us,
        "latency_p99_us": percentile(lat, 99) * us,
        "latency_max_us": float(lat.max() * us) if n else float("nan"),
        "wake_late_p50_us": percentile(late, 50) * us,
        "wake_late_p99_us": percentile(late, 99) * us,
        "wake_late_max_us": float(late.max() * us) if n else float("nan"),
        "read_p50_us": percentile(read_lat[:n], 50) * us,
        "read_p99_us": percentile(read_lat[:n], 99) * us,
        "read_max_us": float(read_lat[:n].max() * us) if n else float("nan"),
        "controller_p50_us": percentile(ctrl[:n], 50) * us,
        "controller_p99_us": percentile(ctrl[:n], 99) * us,
        "controller_max_us": float(ctrl[:n].max() * us) if n else float("nan"),
        "jitter_p99_us": percentile(jit, 99) * us,
        "jitter_max_us": float(jit.max() * us) if len(jit) else float("nan"),
    }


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
            f"controller step p50 {s['controller_p50_us']:.0f} us, p99 {s['controller_p99_us']:.0f} us; "
            f"sampling jitter p99 {s['jitter_p99_us']:.1f} us, max {s['jitter_max_us']:.0f} us")
