"""The bridge's log: one CSV row per sample, written as the run goes, and the timing of each cycle.

:class:`BridgeLog` is an observer of the master (:class:`cosim.master.Observer`).  A row is whole
once the rig has written the sample's voltage: it joins what the master recorded (angles, the
controller's outputs), what the rig did (voltage written, trip, raw counts, I/O times), the clock's
deadline and wake-up time, and the controller's doStep time.  Rows are completed in the clock's
``idle`` time before each deadline (off the deadline-to-voltage path) and in ``finish``; they are
written every ``flush_rows`` rows (at once on a trip), so an abort keeps all but the last few.  A
failed write (disk full) cuts the file back to its last whole row and ends the run
(:class:`LogWriteError`; the master then stops the rig).
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..errors import SimulationError
from ..master import Observer
from .safety import FAULT_MODE
from .stats import deadline_stats

CSV_COLUMNS = ("time", "theta", "alpha", "Vm", "Vm_cmd", "mode", "qp_status", "delta_y_theta", "delta_y_alpha",
               "delta_un_1", "delta_un_2", "delta_i", "counts_theta", "counts_alpha", "fault", "wall_time",
               "read_latency_us", "controller_us", "lateness_us", "latency_us")
_ROW = "%.6f,%.9g,%.9g,%.6g,%.6g,%d,%d,%.6g,%.6g,%.6g,%.6g,%.6g,%d,%d,%d,%.6f,%.1f,%.1f,%.1f,%.1f\n"
RECORDED = ("theta", "alpha", "Vm", "mode", "qp_status", "delta_y_theta", "delta_y_alpha", "delta_un_1",
            "delta_un_2", "delta_i")  # the scenario's record columns a row takes (NaN if not recorded)
DEADLINE, WOKE, READ_START, READ, CONTROLLER, DONE = range(6)  # columns of BridgeLog.timing (s)
WARN_FIRST, WARN_EVERY, WARN_UNTIL = 0.5, 0.5, 10.0  # s of loop time: when the misses are looked at
WARN_FRACTION = 0.02  # of the deadlines so far, missed or skipped: the run is warned (a busy machine)


class LogWriteError(SimulationError):
    """The sample log could not be written (disk full, I/O error): the run stops at 0 V."""

    def __init__(self, time_: float, path, strerror: str):
        super().__init__("plant", "log", time_, f"cannot write {path}: {strerror}")
        self.reason = f"cannot write {path}: {strerror}"


class BridgeLog(Observer):
    """The log of the rig ``hardware`` (a :class:`~cosim.bridge.hardware.HardwareUnit`) at
    ``path``, for up to ``n`` samples.  ``timed``: the unit whose doStep time is the controller's.

    ``rows``: rows written; ``timing``: (``cycles``, 6) seconds per completed cycle (columns
    DEADLINE .. DONE, relative to the clock's t0); ``error``: a :class:`LogWriteError` found at
    ``finish`` (a failure mid-run raises instead)."""

    def __init__(self, path, hardware, n: int, *, flush_rows: int = 50, timed: str = "controller",
                 step: float = 0.002, warn=None):
        self.path, self.hw, self.flush_rows, self.timed = path, hardware, int(flush_rows), timed
        self.step = step
        self.warn = warn  # warn(missed, deadlines, seconds): called once, when the first seconds miss deadlines
        self._next_check = WARN_FIRST
        self.timing = np.zeros((int(n), 6))
        self.cycles = self.rows = 0
        self.error: LogWriteError | None = None
        self._file = None
        self._pending: list[str] = []
        self._good_size = 0  # bytes of the file that hold whole rows
        self._result = None

    def open(self) -> None:
        """Create the file with its header (before the rig is enabled: a log that cannot be written
        stops the bridge there)."""
        try:
            self._file = open(self.path, "w", buffering=1 << 16)  # noqa: SIM115 - closed in finish()
            self._file.write(",".join(CSV_COLUMNS) + "\n")
            self._file.flush()
            self._good_size = self._file.tell()
        except OSError as e:
            self._abandon()
            raise LogWriteError(0.0, self.path, e.strerror or str(e)) from None

    # ---- the master's observer
    def start(self, result) -> None:
        self._result, self._clock = result, result.clock
        self._ctrl = result.step_times[self.timed]  # the whole array: kept when the master trims it
        self._cols = [result.columns.index(c) if c in result.columns else -1 for c in RECORDED]

    def idle(self) -> None:
        """Complete the row of the sample whose voltage was written since the last call; write
        the pending rows every ``flush_rows`` (the clock's ``idle`` hook)."""
        if self._result is not None and self.hw.completed > self.cycles:
            self._complete()
            if len(self._pending) >= self.flush_rows or self.hw.trip is not None:
                self.flush()

    def finish(self, result) -> None:
        try:
            self.idle()  # the last sample: a trip, a stop, the end
            self.flush()
        except LogWriteError as e:
            self.error = e
        if self._file is not None:
            try:
                self._file.close()
                self._file = None
            except OSError as e:
                self._abandon()
                self.error = LogWriteError(math.nan, self.path, e.strerror or str(e))

    def stats(self, step: float) -> dict:
        """:func:`~cosim.bridge.stats.deadline_stats` of the completed cycles."""
        c = self._clock if self._result is not None else None
        return deadline_stats(step, self.timing[:self.cycles], c.skipped if c else 0, c.skip_events if c else 0)

    # ---- rows
    def _complete(self) -> None:
        hw, clock, k = self.hw, self._clock, self.cycles
        d = self._result.data[k]
        v = [float(d[j]) + 0.0 if j >= 0 else math.nan for j in self._cols]  # + 0.0: never -0 in the CSV
        t0 = clock.t0
        row = self.timing[k]
        row[:] = (clock.deadline, clock.woke, hw.read_started - t0, hw.read_done - hw.read_started,
                  self._ctrl[k], hw.written_at - t0)
        fault = hw.trip is not None
        c0, c1 = hw.counts
        self._pending.append(_ROW % (
            self._result.time[k], v[0], v[1], hw.volts + 0.0, v[2], FAULT_MODE if fault else _int(v[3]), _int(v[4]),
            *v[5:], c0, c1, fault, row[DONE], row[READ] * 1e6, row[CONTROLLER] * 1e6,
            (row[WOKE] - row[DEADLINE]) * 1e6, (row[DONE] - row[DEADLINE]) * 1e6))
        self.cycles = k + 1
        if self.warn is not None and row[DEADLINE] >= self._next_check:
            self._check_misses(row[DEADLINE])

    def _check_misses(self, now: float) -> None:
        """At 0.5 s of loop time, then every 0.5 s up to 10 s: when more than 2 % of the deadlines so
        far were missed (the voltage written after the next deadline) or skipped (a stall), ``warn``
        once, while the run goes on (the end of the run may be a trip by then)."""
        self._next_check = now + WARN_EVERY if now + WARN_EVERY <= WARN_UNTIL else math.inf
        t = self.timing[:self.cycles]
        skipped = self._clock.skipped
        missed = int(np.count_nonzero(t[:, DONE] - t[:, DEADLINE] > self.step)) + skipped
        deadlines = self.cycles + skipped
        if missed > WARN_FRACTION * deadlines:
            warn, self.warn = self.warn, None
            warn(missed, deadlines, now)

    def flush(self) -> None:
        """Write the pending rows; a failure cuts the file back to its last whole row and raises
        :class:`LogWriteError`."""
        if self._file is None or not self._pending:
            return
        try:
            self._file.write("".join(self._pending))
            self._file.flush()
        except OSError as e:
            self._pending.clear()
            self._abandon()
            raise LogWriteError(self._result.time[self.cycles - 1], self.path, e.strerror or str(e)) from None
        self.rows += len(self._pending)
        self._pending.clear()
        self._good_size = self._file.tell()

    def _abandon(self) -> None:
        """Close the file after a failed write, cut back to its last whole row (a reader never
        sees a half-written line)."""
        f, self._file = self._file, None
        if f is None:
            return
        try:
            f.close()
        except OSError:
            pass
        try:
            os.truncate(self.path, self._good_size)
        except OSError:
            pass


def _int(x: float) -> int:
    return int(x) if math.isfinite(x) else -1
