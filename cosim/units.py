"""The blocks of the loop as the master sees them: :class:`Unit`, and :class:`FMUUnit` for an FMI 2.0 CS FMU.

A hardware backend (the bridge's) implements the same interface and steps on a wall clock.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .fmu import FMUComponent, check_built_value, coerce, is_built_value


class Unit:
    """A block of the loop (an FMU, or a hardware backend).

    The master calls, in this order: ``check_*`` (validation, before anything runs), ``bind``,
    ``setup``, ``enter_initialization``, ``read_outputs``/``write_inputs`` (initial exchange),
    ``exit_initialization``, then per step ``write_inputs`` (after filling ``in_values``),
    ``step(t, h)``, ``read_outputs`` (refreshes ``out_values``), and finally ``close``.
    """

    name: str
    in_values: np.ndarray
    out_values: np.ndarray

    def describe(self) -> str:
        return self.name

    def check_input(self, var: str) -> None:
        raise NotImplementedError

    def check_output(self, var: str) -> None:
        raise NotImplementedError

    def check_parameter(self, var: str, value, origin: str):
        """Validate (and return, converted) a start value."""
        raise NotImplementedError

    def bind(self, inputs: list[str], outputs: list[str]) -> None:
        raise NotImplementedError

    def setup(self, start: float, stop: float, parameters: dict[str, object]) -> None:
        raise NotImplementedError

    def enter_initialization(self) -> None:
        pass

    def exit_initialization(self) -> None:
        pass

    def write_inputs(self) -> None:
        raise NotImplementedError

    def sample(self, k: int, t: float) -> np.ndarray:
        """Outputs measured at communication point ``k`` (time ``t``), for a unit that samples a
        real process (the bridge's hardware): the master calls it at the top of each step, right
        after the clock releases it.  Units that compute their outputs in ``step`` (FMUs) do not
        override it and are not called."""
        raise NotImplementedError

    def step(self, t: float, h: float) -> None:
        raise NotImplementedError

    def read_outputs(self) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:
        pass


_KEPT_UNITS: list = []  # every kept unit of this process, released when it exits


def release_at_exit(unit) -> None:
    """Free ``unit`` (a kept :class:`FMUUnit`, or anything with ``release()``) when the process ends: at
    interpreter exit, and in a worker of a ``multiprocessing`` pool (which skips ``atexit``) at its exit, so
    that no extracted FMU is left in the scratch folder."""
    if not _KEPT_UNITS:
        import atexit
        from multiprocessing import util

        atexit.register(_release_all)
        util.Finalize(None, _release_all, exitpriority=10)
    _KEPT_UNITS.append(unit)


def _release_all() -> None:
    while _KEPT_UNITS:
        try:
            _KEPT_UNITS.pop().release()
        except Exception:  # noqa: BLE001 - at exit: free what can be freed
            pass


class FMUUnit(Unit):
    """An FMI 2.0 co-simulation FMU as a unit of the loop."""

    def __init__(self, name: str, path: str | Path, log_to=None, logging_on: bool = False, keep: bool = False):
        """``keep``: the instance outlives a run, for a worker that runs many (a sweep's, a study's):
        instantiated at the first ``setup``, ``fmi2Reset`` at the next ones (FMI 2.0: back to the
        state after ``fmi2Instantiate``, every start value at its default, then the run's are set);
        ``close`` after a run keeps it unless it failed, :meth:`release` frees it."""
        self.name = name
        self.comp = FMUComponent(path, name, log_to=log_to)
        self.logging_on = logging_on
        self.keep = keep
        self._inputs: list[str] = []
        self._outputs: list[str] = []
        self._ports: tuple | None = None

    def describe(self) -> str:
        return self.comp.label

    def check_input(self, var: str) -> None:
        self.comp.check(var, ("input",), "an input")

    def check_output(self, var: str) -> None:
        self.comp.check(var, ("output",), "an output")

    def check_parameter(self, var: str, value, origin: str):
        v = self.comp.variable(var)
        if is_built_value(v):  # a variant's structural value: the one it was built with
            check_built_value(v, value, origin, self.comp.label)
        else:
            v = self.comp.check(var, ("parameter", "input"), "a parameter (or an input start value)")
        return coerce(v, value, origin)

    def bind(self, inputs: list[str], outputs: list[str]) -> None:
        self._inputs, self._outputs = list(inputs), list(outputs)

    def setup(self, start: float, stop: float, parameters: dict[str, object]) -> None:
        c = self.comp
        if c.component is None:
            c.instantiate(logging_on=self.logging_on)
        else:  # a kept instance, after a run
            c.reset()
        c.setup_experiment(start, stop)
        for name, value in parameters.items():
            c.set_value(name, value)
        key = (tuple(self._inputs), tuple(self._outputs), c.component)
        if self._ports is None or self._ports[0] != key:
            self._ports = (key, c.port(self._inputs, "set"), c.port(self._outputs, "get"), c.make_stepper())
        _key, self.in_port, self.out_port, self._step = self._ports
        self.in_values, self.out_values = self.in_port.values, self.out_port.values
        self.write_inputs = self.in_port.set
        self.read_outputs = self.out_port.get

    def enter_initialization(self) -> None:
        self.comp.enter_initialization_mode()

    def exit_initialization(self) -> None:
        self.comp.exit_initialization_mode()

    def step(self, t: float, h: float) -> None:
        self._step(t, h)

    def close(self) -> None:
        if not self.keep:
            self.comp.close()
        elif self.comp.failed or self.comp.fatal:  # a failed instance is not reused: the next run loads a fresh one
            self.release()
            self.comp = FMUComponent(self.comp.path, self.name, log_to=self.comp._log_to)

    def release(self) -> None:
        """Free the instance (and the extracted FMU) of a kept unit; nothing to do for another."""
        self._ports = None
        self.comp.close()
