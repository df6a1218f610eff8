"""The rig as a unit of the co-simulation master (in place of the plant FMU): I/O and safety.

:class:`HardwareUnit` wraps a :class:`~cosim.bridge.backends.Backend`.  Per step k of the master
(sequence controller, plant; Gauss-Seidel):

1. as the clock releases the step at its deadline, the master calls :meth:`HardwareUnit.sample`:
   the encoders are read and the angles put on the master's bus, so the controller steps on the
   sample of t_k;
2. the controller FMU steps (Vm and mode for [t_k, t_k + h]);
3. :meth:`HardwareUnit.step` runs the safety supervisor and writes the voltage.

Inputs: ``Vm`` and the controller's ``mode`` (the pendulum limit holds in balance mode).  Outputs:
``theta``, ``alpha`` (rad, 0 upright).  What the rig did in the last sample is public (see
:class:`HardwareUnit`), for the bridge's log.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import SimulationError, UserError
from ..master import RunStopped, Unit
from .backends import Backend, BackendError
from .safety import SafetyLimits

INPUTS = ("Vm", "mode")
OUTPUTS = ("theta", "alpha")


class StopRequested(RunStopped):
    """SIGINT/SIGTERM/SIGHUP arrived: raised at a safe point of the loop (0 V already written)."""


class SafetyTrip(SimulationError):
    def __init__(self, time_: float, reason: str):
        super().__init__("plant", "safety supervisor", time_, reason)
        self.reason = reason


class HardwareFault(SimulationError):
    def __init__(self, call: str, time_: float, reason: str):
        super().__init__("plant", call, time_, reason)
        self.reason = reason


class HardwareUnit(Unit):
    """The rig behind ``backend`` as the master's ``plant``, under the supervisor ``safety``.
    ``stop()``: True once a stop is requested (its ``.signal`` names it); the next step then writes
    0 V and ends the run.

    After :meth:`sample` of sample ``k``: ``k``, ``counts`` (raw encoder counts), ``read_started``
    and ``read_done`` (``time.perf_counter``).  After :meth:`step`: ``completed`` (samples whose
    voltage was written, k + 1), ``volts`` (written), ``trip`` (the supervisor's reason, or None) and
    ``written_at``.  ``stop_report``: how the rig was stopped (set by :meth:`close`)."""

    def __init__(self, backend: Backend, safety: SafetyLimits, *, stop=None, name: str = "plant"):
        self.name = name
        self.backend, self.safety, self.stop = backend, safety, stop or (lambda: False)
        self.opened = False
        self.in_values = np.zeros(0)
        self.out_values = np.zeros(len(OUTPUTS))
        self.k, self.completed = -1, 0
        self.counts = (0, 0)
        self.read_started = self.read_done = self.written_at = 0.0
        self.volts = 0.0
        self.trip: str | None = None
        self.stop_report = None  # backends.StopReport

    # ---- validation
    def describe(self) -> str:
        return f"{self.name} ({self.backend.uri})"

    def check_input(self, var: str) -> None:
        if var not in INPUTS:
            raise UserError(f"{self.describe()}: the rig has no input {var!r} (inputs: {', '.join(INPUTS)})")

    def check_output(self, var: str) -> None:
        if var not in OUTPUTS:
            raise UserError(f"{self.describe()}: the rig has no output {var!r} (outputs: {', '.join(OUTPUTS)})")

    def check_parameter(self, var: str, value, origin: str):
        raise UserError(f"{origin}: the rig ({self.backend.uri}) has no parameter {var!r}; set the emulator's "
                        "plant parameters with `cosim emulate --set NAME=VALUE`")

    def bind(self, inputs: list[str], outputs: list[str]) -> None:
        if "Vm" not in inputs:
            raise UserError(f"{self.describe()}: Vm is not connected")
        self._i_vm = inputs.index("Vm")
        self._i_mode = inputs.index("mode") if "mode" in inputs else -1
        self._o_idx = [OUTPUTS.index(v) for v in outputs]
        self.in_values = np.zeros(len(inputs))
        self.out_values = np.zeros(len(outputs))
        self._angles = np.zeros(len(OUTPUTS))

    # ---- life cycle
    def setup(self, start: float, stop: float, parameters: dict[str, object]) -> None:
        self._start = start

    def exit_initialization(self) -> None:
        """The rig is acquired last, once every other unit (the controller) is initialized: a
        controller that fails to initialize never gets to enable the amplifier."""
        b = self.backend
        try:
            b.open()
            self.opened = True
            b.enable(should_stop=self.stop)
            self._read(self._start)
        except BackendError as e:
            raise HardwareFault("open/enable", self._start, str(e)) from None

    def _read(self, t: float) -> None:
        try:
            self._angles[:] = self.backend.read()
        except BackendError as e:
            self._zero()
            raise HardwareFault("read", t, str(e)) from None
        self.counts = self.backend.counts
        self.out_values[:] = self._angles[self._o_idx]

    def write_inputs(self) -> None:
        pass

    def read_outputs(self) -> np.ndarray:
        return self.out_values

    def sample(self, k: int, t: float) -> np.ndarray:
        """Read the encoders at the deadline of sample ``k`` (the master calls it as the clock releases the step)."""
        self.read_started = time.perf_counter()
        self._read(t)
        self.read_done = time.perf_counter()
        self.k = k
        return self.out_values

    def step(self, t: float, h: float) -> None:
        iv = self.in_values
        mode = float(iv[self._i_mode]) if self._i_mode >= 0 else math.nan
        if self.stop():
            v, reason = 0.0, None
        else:
            v, reason = self.safety.check(float(iv[self._i_vm]), float(self._angles[0]), float(self._angles[1]), mode)
        try:
            self.backend.write(v)
        except BackendError as e:
            self._zero()
            raise HardwareFault("write", t, str(e)) from None
        self.written_at = time.perf_counter()
        self.volts, self.trip, self.completed = v, reason, self.k + 1
        if reason is not None:
            raise SafetyTrip(t, reason)
        if self.stop():
            raise StopRequested(getattr(self.stop, "signal", None) or "stop")

    def _zero(self) -> None:
        try:
            self.backend.write(0.0)
        except Exception:  # noqa: BLE001 - the caller reports the original failure
            pass

    def close(self) -> None:
        """0 V (confirmed where the rig can say so), amplifier off."""
        if self.opened:
            self.stop_report = self.backend.safe_stop()
        self.opened = False
