"""The rig as a unit of the co-simulation master (in place of the plant FMU).

:class:`HardwareUnit` wraps a :class:`~cosim.bridge.backends.Backend`.  Per step of the master
(sequence controller, plant; Gauss-Seidel):

1. at the deadline t_k the bridge's clock calls :meth:`HardwareUnit.sample`: encoders are read
   and the angles put on the master's bus, so the controller steps on the sample of t_k;
2. the controller FMU steps (Vm, mode, slacks for [t_k, t_k + h]);
3. :meth:`HardwareUnit.step` runs the safety supervisor, writes the voltage, and logs the sample
   (one CSV row per sample, flushed every ``flush_rows`` rows).

Inputs it accepts: ``Vm`` and, for logging and the balance-mode pendulum limit, the controller's
``mode``, ``qp_status`` and slacks.  Outputs: ``theta``, ``alpha`` (rad, 0 upright).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from ..errors import SimulationError, UserError
from ..master import Unit
from .backends import Backend, BackendError
from .safety import FAULT_MODE, SafetyLimits

LOG_INPUTS = ("mode", "qp_status", "delta_y_theta", "delta_y_alpha", "delta_un_1", "delta_un_2", "delta_i")
OUTPUTS = ("theta", "alpha")
CSV_COLUMNS = ("time", "theta", "alpha", "Vm", "Vm_cmd", "mode", "qp_status", "delta_y_theta", "delta_y_alpha",
               "delta_un_1", "delta_un_2", "delta_i", "counts_theta", "counts_alpha", "fault", "wall_time",
               "read_latency_us", "controller_us", "lateness_us", "latency_us")
_ROW = ("%.6f,%.9g,%.9g,%.6g,%.6g,%d,%d,%.6g,%.6g,%.6g,%.6g,%.6g,%d,%d,%d,%.6f,%.1f,%.1f,%.1f,%.1f\n")


class StopRequested(KeyboardInterrupt):
    """SIGINT/SIGTERM arrived: raised at a safe point of the loop (0 V already written)."""


class SafetyTrip(SimulationError):
    def __init__(self, time_: float, reason: str):
        super().__init__("plant", "safety supervisor", time_, reason)
        self.reason = reason


class LogWriteError(SimulationError):
    """The sample log could not be written (disk full, I/O error): the run stops at 0 V."""

    def __init__(self, time_: float, path, strerror: str):
        super().__init__("plant", "log", time_, f"cannot write {path}: {strerror}")
        self.reason = f"cannot write {path}: {strerror}"


class HardwareFault(SimulationError):
    def __init__(self, call: str, time_: float, reason: str):
        super().__init__("plant", call, time_, reason)
        self.reason = reason


class HardwareUnit(Unit):
    """The rig behind ``backend`` as the master's ``plant``.  ``n``: number of samples (sizes
    the timing arrays); ``log_path``: the CSV written as the run goes."""

    def __init__(self, backend: Backend, safety: SafetyLimits, *, n: int, step: float = 0.002,
                 log_path=None, flush_rows: int = 50, name: str = "plant"):
        self.name = name
        self.backend, self.safety, self.n, self.h = backend, safety, int(n), float(step)
        self.log_path, self.flush_rows = log_path, int(flush_rows)
        self.stop_signal: str | None = None
        self.fault: str | None = None
        self.opened = False
        self.in_values = np.zeros(0)
        self.out_values = np.zeros(len(OUTPUTS))
        self.clock = None  # RealtimeClock: gives the deadline and wake time of each cycle
        # per-cycle timing (s, relative to the clock's t0)
        self.read_start = np.zeros(self.n)
        self.read_lat = np.zeros(self.n)
        self.ctrl = np.zeros(self.n)
        self.done = np.zeros(self.n)
        self.cycles = 0
        self._k = -1
        self._t_sampled = 0.0
        self._log = None
        self._rows: list[str] = []
        self.rows_written = 0
        self._good_size = 0  # bytes of the log that hold whole rows
        self.stop_report = None  # backends.StopReport, set by close()
        self.log_error: LogWriteError | None = None  # a failure to write the last rows, found in close()

    # ---- validation
    def describe(self) -> str:
        return f"{self.name} ({self.backend.uri})"

    def check_input(self, var: str) -> None:
        if var != "Vm" and var not in LOG_INPUTS:
            raise UserError(f"{self.describe()}: the rig has no input {var!r} (inputs: Vm, {', '.join(LOG_INPUTS)})")

    def check_output(self, var: str) -> None:
        if var not in OUTPUTS:
            raise UserError(f"{self.describe()}: the rig has no output {var!r} (outputs: theta, alpha)")

    def check_parameter(self, var: str, value, origin: str):
        raise UserError(f"{origin}: the rig ({self.backend.uri}) has no parameter {var!r}; set the emulator's "
                        "plant parameters with `cosim emulate --set NAME=VALUE`")

    def bind(self, inputs: list[str], outputs: list[str]) -> None:
        self._inputs = list(inputs)
        if "Vm" not in self._inputs:
            raise UserError(f"{self.describe()}: Vm is not connected")
        self._i_vm = self._inputs.index("Vm")
        self._i_log = [self._inputs.index(v) if v in self._inputs else -1 for v in LOG_INPUTS]
        self._outputs = list(outputs)
        self._o_idx = [OUTPUTS.index(v) for v in self._outputs]
        self.in_values = np.zeros(len(self._inputs))
        self.out_values = np.zeros(len(self._outputs))
        self._angles = np.zeros(len(OUTPUTS))

    # ---- life cycle
    def setup(self, start: float, stop: float, parameters: dict[str, object]) -> None:
        if self.log_path is not None:
            try:  # before the rig is enabled: a log that cannot be written stops the run here
                self._log = open(self.log_path, "w", buffering=1 << 16)  # noqa: SIM115 - closed in close()
                self._log.write(",".join(CSV_COLUMNS) + "\n")
                self._log.flush()
                self._good_size = self._log.tell()
            except OSError as e:
                if self._log is not None:
                    try:
                        self._log.close()
                    except OSError:
                        pass
                    self._log = None
                raise LogWriteError(start, self.log_path, e.strerror or str(e)) from None
        self._start = start

    def exit_initialization(self) -> None:
        """The rig is acquired last, once every other unit (the controller) is initialized: a
        controller that fails to initialize never gets to enable the amplifier."""
        b = self.backend
        try:
            b.open()
            self.opened = True
            b.enable(should_stop=lambda: self.stop_signal is not None)
            self._read(self._start)
        except BackendError as e:
            raise HardwareFault("open/enable", self._start, str(e)) from None

    def _read(self, t: float) -> None:
        try:
            a = self.backend.read()
        except BackendError as e:
            self._zero()
            self.fault = str(e)
            raise HardwareFault("read", t, str(e)) from None
        self._angles[0], self._angles[1] = a
        self.out_values[:] = self._angles[self._o_idx]

    def write_inputs(self) -> None:
        pass

    def read_outputs(self) -> np.ndarray:
        return self.out_values

    def sample(self, k: int, t: float) -> np.ndarray:
        """Read the encoders at the deadline of cycle ``k`` (the master calls it as the clock releases the step)."""
        clock = self.clock
        a = time.perf_counter()
        self._read(t)
        b = time.perf_counter()
        self._k = k
        if k < self.n:
            self.read_start[k] = a - clock.t0
            self.read_lat[k] = b - a
        self._t_sampled = b
        return self.out_values

    def step(self, t: float, h: float) -> None:
        iv = self.in_values
        v_cmd = float(iv[self._i_vm])
        logv = [float(iv[i]) if i >= 0 else math.nan for i in self._i_log]
        mode = logv[0]
        theta, alpha = float(self._angles[0]), float(self._angles[1])
        t_ctrl = time.perf_counter()
        if self.stop_signal is not None:
            v, reason = 0.0, None
        else:
            v, reason = self.safety.check(v_cmd, theta, alpha, mode)
        try:
            self.backend.write(v)
        except BackendError as e:
            self.fault = str(e)
            self._zero()
            raise HardwareFault("write", t, str(e)) from None
        done = time.perf_counter()
        k = self._k
        clock = self.clock
        if 0 <= k < self.n:
            self.ctrl[k] = t_ctrl - self._t_sampled
            self.done[k] = done - clock.t0
            self.cycles = k + 1
            lateness = clock.woke[k] - clock.deadline[k]
            latency = self.done[k] - clock.deadline[k]
        else:
            lateness = latency = math.nan
        if reason is not None:
            mode = FAULT_MODE
        if self._log is not None:
            c0, c1 = self.backend.counts
            self._rows.append(_ROW % (
                t, theta, alpha, v, v_cmd, _int(mode), _int(logv[1]), logv[2], logv[3], logv[4], logv[5], logv[6],
                c0, c1, 1 if reason else 0, done - clock.t0 if clock else 0.0, self.read_lat[k] * 1e6 if k >= 0 else 0,
                self.ctrl[k] * 1e6 if k >= 0 else 0, lateness * 1e6, latency * 1e6))
            if len(self._rows) >= self.flush_rows or reason is not None:
                self.flush(t)
        if reason is not None:
            self.fault = reason
            self._zero()
            raise SafetyTrip(t, reason)
        if self.stop_signal is not None:
            self.flush(t)
            raise StopRequested(self.stop_signal)

    def flush(self, t: float = math.nan) -> None:
        """Write the pending rows; a write failure zeroes the rig and raises :class:`LogWriteError`."""
        if self._log is not None and self._rows:
            try:
                self._log.write("".join(self._rows))
                self._log.flush()
            except OSError as e:
                self._zero()
                self._rows.clear()
                self._abandon_log()
                self.fault = f"cannot write {self.log_path}: {e.strerror}"
                raise LogWriteError(t, self.log_path, e.strerror or str(e)) from None
            self.rows_written += len(self._rows)
            self._rows.clear()
            self._good_size = self._log.tell()

    def _abandon_log(self) -> None:
        """Close the log after a failed write, cut back to its last whole row (a reader never sees a
        half-written line)."""
        log, self._log = self._log, None
        try:
            log.close()
        except OSError:
            pass
        try:
            os.truncate(self.log_path, self._good_size)
        except OSError:
            pass

    def _zero(self) -> None:
        try:
            self.backend.write(0.0)
        except Exception:  # noqa: BLE001 - the caller reports the original failure
            pass

    def close(self) -> None:
        """0 V (confirmed where the rig can say so), amplifier off, the log flushed and closed."""
        if self.opened:
            self.stop_report = self.backend.safe_stop()
        self.opened = False
        try:
            self.flush()
        except LogWriteError as e:
            self.log_error = e
        finally:
            if self._log is not None:
                try:
                    self._log.close()
                    self._log = None
                except OSError as e:
                    self._abandon_log()
                    self.log_error = LogWriteError(math.nan, self.log_path, e.strerror or str(e))


def _int(x: float) -> int:
    return int(x) if math.isfinite(x) else -1
