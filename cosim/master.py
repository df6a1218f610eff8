"""The co-simulation master: fixed communication step, connections by name, two orders.

Data path (docs/architecture.md): scenario signals -> controller -> plant -> measurement ->
controller.  Every block is a :class:`~cosim.units.Unit` (start values, initialize, write inputs,
``step(t, h)``, read outputs).  A hardware backend (the bridge) implements the same interface and the
loop is paced by a clock, so real-time operation is this same master, not a second loop.

Orders (``order=``):

``gauss-seidel`` (default, the rig's case)
    Units step in ``sequence`` (controller, then plant).  Each reads its inputs just before its
    own step, so the controller sees the plant's outputs at t_k and the plant integrates
    [t_k, t_k + h] with the voltage the controller has just computed from them.
``jacobi``
    All units read their inputs from the outputs at the previous communication point, then all
    step (what parallel engines such as libcosim do): the voltage reaches the plant one step later.

Recording: row k of the result is communication point t_k = t0 + k h (k = 0 .. N-1), taken
after the last input transfer of step k and before the last unit steps: the plant's outputs at
t_k, the controller's outputs that drive [t_k, t_k + h], and the signals at t_k.

Loops: a run of FMUs with no clock and no observers steps in C (:mod:`cosim.fastloop`: the same
transfers through the FMUs' own FMI functions, the same numbers bit for bit); any other run steps in
Python, calling each observer once per sample.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from . import fastloop
from .errors import SimulationError, UserError
from .result import Result, communication_points
from .scenario import ORDERS, Parameter, steps_for
from .signals import Signal
from .units import FMUUnit, Unit

__all__ = ["FMUUnit", "Master", "Observer", "Result", "RunStopped", "Unit", "build_master",
           "communication_points"]

LOOPS = ("auto", "c", "python")


class Observer:
    """Watches a run: :meth:`Master.run` calls ``start`` after initialization, ``sample`` once per
    step k right after row k is recorded (``result.data[k]`` at ``result.time[k]``; the doStep times
    of step k-1 in ``result.step_times``), and ``finish`` on every exit path, after the units are
    closed.  Raising :class:`RunStopped` from ``sample`` ends the run at once."""

    def start(self, result: Result) -> None:
        pass

    def sample(self, k: int, result: Result) -> None:
        pass

    def finish(self, result: Result) -> None:
        pass


class RunStopped(Exception):
    """Raised by a unit or an observer to end a run at once (no further unit steps).
    :meth:`Master.run` returns the result with ``result.stopped`` set to it."""


class _Stopped(Exception):
    """The ``stop`` callback of :meth:`Master.run` asked to end the run."""


def _split(ref: str) -> tuple[str, str]:
    inst, var = ref.split(".", 1)
    return inst, var


class Master:
    """Steps ``units`` at a fixed communication step ``step`` (s).

    ``connections``: (``"inst.output"``, ``"inst.input"``) pairs.  ``signals``: scenario signals,
    each driving one ``inst.input``.  ``record``: result column -> ``"inst.variable"`` (an output,
    or a driven input, which records its source).  ``parameters``: inst -> {name: Parameter}.
    ``timed``: the units whose doStep wall time is measured each step (default: all).
    """

    def __init__(self, units: dict[str, Unit], *, connections=(), signals: dict[str, Signal] | None = None,
                 record: dict[str, str] | None = None, parameters: dict[str, dict[str, Parameter]] | None = None,
                 step: float = 0.002, order: str = "gauss-seidel", sequence: list[str] | None = None,
                 start: float = 0.0, clock=None):
        if order not in ORDERS:
            raise UserError(f"unknown order {order!r}; choose {' or '.join(ORDERS)}")
        if not (math.isfinite(step) and step > 0):
            raise UserError(f"communication step must be > 0, got {step!r}")
        self.units, self.step, self.order, self.start, self.clock = units, float(step), order, float(start), clock
        self.sequence = list(sequence or units)
        if sorted(self.sequence) != sorted(units):
            raise UserError(f"sequence {self.sequence} must list each unit once ({', '.join(units)})")
        self.signals = dict(signals or {})
        self.record = dict(record or {})
        self.connections = list(connections)
        self._validate_wiring()
        self.parameters = self._validate_parameters(parameters or {})

    # ---- validation (nothing runs yet)
    def _unit(self, ref: str, where: str) -> tuple[Unit, str]:
        inst, var = _split(ref)
        if inst not in self.units:
            raise UserError(f"{where}: unknown instance {inst!r} in {ref!r}")
        return self.units[inst], var

    def _validate_wiring(self) -> None:
        self.driver: dict[str, tuple[str, str]] = {}  # "inst.input" -> ("conn", "inst.output") | ("signal", name)
        for src, dst in self.connections:
            u, v = self._unit(src, f"connection {src} -> {dst}")
            try:
                u.check_output(v)
            except UserError as e:
                raise UserError(f"connection {src} -> {dst}: {e}") from None
            u, v = self._unit(dst, f"connection {src} -> {dst}")
            try:
                u.check_input(v)
            except UserError as e:
                raise UserError(f"connection {src} -> {dst}: {e}") from None
            if dst in self.driver:
                raise UserError(f"{dst} is driven twice (connection from {src} and {self.driver[dst][1]})")
            self.driver[dst] = ("conn", src)
        for name, sig in self.signals.items():
            u, v = self._unit(sig.target, f"signal {name!r}")
            try:
                u.check_input(v)
            except UserError as e:
                raise UserError(f"signal {name!r}: {e}") from None
            if sig.target in self.driver:
                raise UserError(f"{sig.target} is driven twice (signal {name!r} and {self.driver[sig.target][1]})")
            self.driver[sig.target] = ("signal", name)
        self.record_src: dict[str, tuple[str, str]] = {}
        for col, ref in self.record.items():
            u, v = self._unit(ref, f"record {col}")
            if ref in self.driver:
                self.record_src[col] = self.driver[ref]
                continue
            try:
                u.check_output(v)
            except UserError as e:
                raise UserError(f"record {col} = {ref!r}: {e} (record outputs, or inputs that are driven)") from None
            self.record_src[col] = ("conn", ref)

    def _validate_parameters(self, parameters) -> dict[str, dict[str, object]]:
        out: dict[str, dict[str, object]] = {}
        for inst, params in parameters.items():
            if inst not in self.units:
                raise UserError(f"parameters for an unknown instance {inst!r}")
            u = self.units[inst]
            out[inst] = {}
            for name, p in params.items():
                try:
                    out[inst][name] = u.check_parameter(name, p.value, p.origin)
                except UserError as e:
                    msg = str(e)
                    raise UserError(msg if msg.startswith(p.origin) else f"{p.origin}: {msg}") from None
                ref = f"{inst}.{name}"
                if ref in self.driver:
                    kind, src = self.driver[ref]
                    hint = f"signal {src!r} (use --set signal.{src}.FIELD=...)" if kind == "signal" else src
                    raise UserError(f"{p.origin}: {ref} is an input driven by {hint}; its start value has no effect")
        return out

    # ---- layout
    def _layout(self, n: int, t0: float) -> None:
        slots: dict[tuple[str, str], int] = {}
        self._out_slices: dict[str, slice] = {}
        needed: dict[str, list[str]] = {name: [] for name in self.units}
        for kind, src in [*self.driver.values(), *self.record_src.values()]:
            if kind == "conn":
                inst, var = _split(src)
                if var not in needed[inst]:
                    needed[inst].append(var)
        i = 0
        for inst, outs in needed.items():
            self._out_slices[inst] = slice(i, i + len(outs))
            for v in outs:
                slots[("conn", f"{inst}.{v}")] = i
                i += 1
        sig_names = list(self.signals)
        self._sig_slice = slice(i, i + len(sig_names))
        for s in sig_names:
            slots[("signal", s)] = i
            i += 1
        self.bus = np.zeros(i)
        grid = communication_points(t0, self.step, n + 1)
        self._times = times = grid[:n]
        # the step passed to doStep is t_{k+1} - t_k in floating point (libcosim's to_double_duration),
        # so the FMUs' own clocks land exactly on the next communication point
        self._steps = np.diff(grid)
        self._sig_values = np.empty((n, len(sig_names)))
        for j, s in enumerate(sig_names):
            self._sig_values[:, j] = self.signals[s].evaluate(times)
        self._in_src: dict[str, np.ndarray] = {}
        for inst, u in self.units.items():
            inputs = [ref.split(".", 1)[1] for ref in self.driver if ref.split(".", 1)[0] == inst]
            self._in_src[inst] = np.array([slots[self.driver[f"{inst}.{v}"]] for v in inputs], dtype=int)
            u.bind(inputs, needed[inst])
        self._rec_idx = np.array([slots[self.record_src[c]] for c in self.record], dtype=int)

    # ---- run
    def run(self, duration: float, progress: Callable[[int, int], None] | None = None,
            stop: Callable[[], bool] | None = None, observers: Sequence[Observer] = (),
            loop: str = "auto") -> Result:
        """Initialize and step for ``duration`` s.  FMU failures end the run early; the result
        then holds the rows recorded so far and ``error``.  A :class:`UserError` propagates.
        ``stop``: polled before each unit's setup and between steps (between chunks of steps in the
        C loop, at most :data:`cosim.fastloop.CHUNK` steps apart); when it returns True the run ends as
        interrupted after the last whole step (how SIGINT/SIGTERM reach the loop without raising inside
        an FMU).  ``observers``: see :class:`Observer`.  ``loop``: ``"auto"`` (C when it can serve the
        run), ``"c"`` (C or a UserError saying why not) or ``"python"``.  Every unit is closed on every
        exit path."""
        t_start_wall = _time.perf_counter()
        units = [self.units[name] for name in self.sequence]
        observers = list(observers)
        opened: list[Unit] = []
        res = None
        stopped = False
        try:
            if loop not in LOOPS:
                raise UserError(f"unknown loop {loop!r}; choose {', '.join(LOOPS)}")
            n = steps_for(duration, self.step)
            self._layout(n, self.start)
            cols = list(self.record)
            res = Result(columns=cols, refs=[self.record[c] for c in cols], time=self._times.copy(),
                         data=np.full((n, len(cols)), np.nan), step=self.step, order=self.order, clock=self.clock)
            res.step_times = {name: np.zeros(n) for name in self.units}
            try:
                self._initialize(units, opened, n, stop)
                res.setup_time = _time.perf_counter() - t_start_wall
                why_not = fastloop.unavailable(units, self.clock, observers) if loop != "python" else "asked"
                if loop == "c" and why_not:
                    raise UserError(f"the C loop cannot run this: {why_not}")
                t_loop = _time.perf_counter()
                for ob in observers:
                    ob.start(res)
                if why_not:
                    self._loop_python(units, res, n, progress, stop, observers)
                else:
                    res.loop = "c"
                    if not fastloop.run(self, units, res, n, progress, stop):
                        raise _Stopped
                res.loop_time = _time.perf_counter() - t_loop
            except SimulationError as e:
                res.error = e
            except _Stopped:
                res.interrupted = stopped = True
            except RunStopped as e:
                res.stopped = e
            except KeyboardInterrupt:
                res.interrupted = True
        finally:
            # in reverse order: the last unit of the sequence (the plant: on a rig, the hardware, which
            # must go to 0 V at once) first; units never set up are closed too (an FMU is extracted
            # when it is loaded)
            for u in reversed(units):
                if u in opened or isinstance(u, FMUUnit):
                    u.close()
            if res is not None:
                whole = res.error is None and res.stopped is None and (stopped or not res.interrupted)
                done = res.n_rows if whole else max(0, res.n_rows - 1)
                for name in res.step_times:
                    res.step_times[name] = res.step_times[name][:done]
                res.wall_time = _time.perf_counter() - t_start_wall
                if not res.loop_time:
                    res.loop_time = max(0.0, res.wall_time - res.setup_time)
                for ob in observers:
                    ob.finish(res)
        return res

    def _initialize(self, units: list[Unit], opened: list[Unit], n: int, stop) -> None:
        """Set up every unit, then the initial exchange of FMI 2.0's initialization mode."""
        t0, bus = self.start, self.bus
        for u in units:
            if stop is not None and stop():
                raise _Stopped
            opened.append(u)
            u.setup(t0, t0 + n * self.step, self.parameters.get(u.name, {}))
        if n:
            bus[self._sig_slice] = self._sig_values[0]
        for u in units:
            u.enter_initialization()
        self._read_all(units)
        for u in units:
            u.in_values[:] = bus[self._in_src[u.name]]
            u.write_inputs()
        for u in units:
            u.exit_initialization()
        self._read_all(units)

    def _read_all(self, units: list[Unit]) -> None:
        for u in units:
            self.bus[self._out_slices[u.name]] = u.read_outputs()

    def _loop_python(self, units: list[Unit], res: Result, n: int, progress, stop, observers) -> None:
        bus, sig_values, sig_slice, rec_idx, data = self.bus, self._sig_values, self._sig_slice, self._rec_idx, res.data
        clock, t0 = self.clock, self.start
        if clock is not None:
            clock.start()
        every = max(1, n // 200)
        perf = _time.perf_counter_ns
        last = len(units) - 1
        seq = [(u, self._in_src[u.name], self._out_slices[u.name], res.step_times[u.name]) for u in units]
        gauss = self.order == "gauss-seidel"
        samplers = [(u, self._out_slices[u.name]) for u in units
                    if getattr(type(u), "sample", Unit.sample) is not Unit.sample]
        tk, hk = self._times.tolist(), self._steps.tolist()

        def record(k: int) -> None:
            data[k] = bus[rec_idx]
            res.n_rows = k + 1
            for ob in observers:
                ob.sample(k, res)

        for k in range(n):
            if stop is not None and stop():
                raise _Stopped
            t, h = tk[k], hk[k]
            if clock is not None:
                clock.wait(t - t0)
            for u, sl in samplers:
                bus[sl] = u.sample(k, t)
            bus[sig_slice] = sig_values[k]
            if gauss:
                for j, (u, src, sl, st) in enumerate(seq):
                    u.in_values[:] = bus[src]
                    u.write_inputs()
                    if j == last:
                        record(k)
                    a = perf()
                    u.step(t, h)
                    st[k] = (perf() - a) * 1e-9
                    bus[sl] = u.read_outputs()
            else:
                for u, src, _sl, _st in seq:
                    u.in_values[:] = bus[src]
                    u.write_inputs()
                record(k)
                for u, _src, _sl, st in seq:
                    a = perf()
                    u.step(t, h)
                    st[k] = (perf() - a) * 1e-9
                for u, _src, sl, _st in seq:
                    bus[sl] = u.read_outputs()
            if progress is not None and (k % every == 0 or k == n - 1):
                progress(k + 1, n)


def build_master(scn, fmu_paths: dict[str, Path], *, order: str | None = None, clock=None,
                 plant: Unit | None = None, log_to=None, units: dict[str, Unit] | None = None) -> Master:
    """A :class:`Master` for a :class:`~cosim.scenario.Scenario`.

    ``fmu_paths``: instance -> FMU file.  ``plant``: a unit to use for the instance ``plant``
    instead of its FMU (the bridge's hardware backend).  ``units``: instance -> a unit to use
    instead of loading its FMU (a sweep worker's kept instances).
    """
    given = dict(units or {})
    units = {}
    try:
        for name in scn.instances:
            if name == "plant" and plant is not None:
                units[name] = plant
            elif name in given:
                units[name] = given[name]
            else:
                units[name] = FMUUnit(name, fmu_paths[name], log_to=log_to, logging_on=log_to is not None)
        params = {name: inst.parameters for name, inst in scn.instances.items()}
        return Master(units, connections=scn.connections, signals=scn.signals, record=scn.record,
                      parameters=params, step=scn.step, order=order or scn.order, sequence=scn.sequence,
                      start=scn.start, clock=clock)
    except BaseException:
        for name, u in units.items():
            if name not in given:
                u.close()
        raise
