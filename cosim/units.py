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


class FMUUnit(Unit):
    """An FMI 2.0 co-simulation FMU as a unit of the loop."""

    def __init__(self, name: str, path: str | Path, log_to=None, logging_on: bool = False):
        self.name = name
        self.comp = FMUComponent(path, name, log_to=log_to)
        self.logging_on = logging_on
        self._inputs: list[str] = []
        self._outputs: list[str] = []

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
        c.instantiate(logging_on=self.logging_on)
        c.setup_experiment(start, stop)
        for name, value in parameters.items():
            c.set_value(name, value)
        self.in_port = c.port(self._inputs, "set")
        self.out_port = c.port(self._outputs, "get")
        self.in_values, self.out_values = self.in_port.values, self.out_port.values
        self._step = c.make_stepper()
        self.write_inputs = self.in_port.set
        self.read_outputs = self.out_port.get

    def enter_initialization(self) -> None:
        self.comp.enter_initialization_mode()

    def exit_initialization(self) -> None:
        self.comp.exit_initialization_mode()

    def step(self, t: float, h: float) -> None:
        self._step(t, h)

    def close(self) -> None:
        self.comp.close()
