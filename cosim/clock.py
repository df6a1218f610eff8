"""The real-time clock of the master: ``cosim run --realtime SPEED`` and ``cosim bridge``.

The master calls ``start()`` as its loop starts and ``wait(t_k - t0)`` at the top of every step.
:class:`RealtimeClock` sleeps until ``spin`` seconds before the deadline ``(t_k - t0) / speed``
and spins on the monotonic ``perf_counter`` up to it.  Real-time hygiene (``strict``, the bridge's),
applied by ``start`` for the loop only (not while the FMUs load) and undone by ``restore``: the
garbage collector frozen and disabled, BLAS limited to one thread, SCHED_FIFO and CPU affinity when
asked for (failures are notes, never errors).
"""

from __future__ import annotations

import gc
import math
import os
import time

from .errors import UserError

LATE = 1e-4  # s: a step released later than this after its deadline started late


SPEED_RANGE = (1e-3, 1e6)  #: slower than 1/1000 of real time or faster than 1e6x is no pacing


class RealtimeClock:
    """Paces the loop at ``speed`` x real time.

    ``step``: the communication step (s).  Given, a cycle that cannot start before the deadline
    after its own (a stall: the process was preempted, a step was slow) is never replayed in a burst:
    every deadline that has passed is skipped and counted (``skipped`` deadlines in ``skip_events``
    stalls), and the cycle runs at the next deadline of the wall clock.  Without it, late steps run
    at once until the loop has caught up.  ``idle()``: called in each wait before sleeping, for work
    that must stay off the deadline-to-output path (the bridge writes its log there).  ``strict``: a
    hard real-time loop (the bridge): the garbage collector frozen and BLAS limited to one thread
    while it runs, so neither a collection nor a BLAS worker thread competes with the loop.

    After each ``wait``: ``deadline`` and ``woke`` (s after ``t0``) of the step it released;
    ``overruns`` (steps released more than 100 us late) and ``max_late`` (s).
    """

    def __init__(self, speed: float = 1.0, *, step: float | None = None, spin: float = 0.0, idle=None,
                 strict: bool = False, priority: int | None = None, cpus: list[int] | None = None):
        if not (math.isfinite(speed) and SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]):
            raise UserError(f"real-time speed must be within [{SPEED_RANGE[0]:g}, {SPEED_RANGE[1]:g}] "
                            f"(1 = real time), got {speed!r}")
        self.speed, self.spin, self.idle = float(speed), float(spin), idle
        self.period = None if step is None else float(step) / self.speed
        self.strict, self.priority, self.cpus = strict, priority, cpus
        self.overruns, self.max_late = 0, 0.0
        self.skipped = self.skip_events = 0
        self.deadline = self.woke = 0.0
        self.notes: list[str] = []  # what start() applied (or could not)
        self._t0 = 0.0
        self._gc_was_enabled = gc.isenabled()
        self._gc_frozen = self._scheduled = False

    @property
    def t0(self) -> float:
        """``perf_counter`` at the start of the loop."""
        return self._t0

    def start(self) -> None:
        if self.strict:
            note = limit_blas_threads(1)
            if note:
                self.notes.append(note)
        if self.priority or self.cpus:
            self.notes.extend(apply_priority(self.priority, self.cpus))
            self._scheduled = True
        if self.strict:
            gc.collect()
            gc.freeze()  # everything allocated so far is never scanned again
            gc.disable()
            self._gc_frozen = True
        self._t0 = time.perf_counter()

    def wait(self, t_rel: float) -> None:
        """Release the step of sample time ``t0 + t_rel`` at its deadline."""
        if self.idle is not None:
            self.idle()
        period = self.period
        target = self._t0 + t_rel / self.speed + (self.skipped * period if period else 0.0)
        now = time.perf_counter()
        stalled = False
        while True:
            if period is not None and now >= target + period:  # the next deadline has passed too
                missed = int((now - target) // period) + 1
                self.skipped += missed
                stalled = True
                target += missed * period
            if now < target - self.spin:
                time.sleep(target - self.spin - now)
            now = time.perf_counter()
            while now < target:
                now = time.perf_counter()
            if period is None or now < target + period:  # else preempted while waiting: check again
                break
        if stalled:
            self.skip_events += 1
        late = now - target
        if late > LATE:
            self.overruns += 1
        if late > self.max_late:
            self.max_late = late
        self.deadline, self.woke = target - self._t0, now - self._t0

    def restore(self) -> None:
        """Undo :meth:`start`'s changes (call once the loop is over)."""
        if self._gc_frozen:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            self._gc_frozen = False
        if self._scheduled:
            restore_priority()
            self._scheduled = False


def apply_priority(priority: int | None = None, cpus: list[int] | None = None) -> list[str]:
    """Try SCHED_FIFO at ``priority`` and CPU affinity ``cpus``; return one note per request
    saying what happened (failures are notes, not errors)."""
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
    return notes


def restore_priority() -> None:
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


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
