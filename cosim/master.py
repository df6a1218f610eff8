"""The co-simulation master: fixed communication step, connections by name, two orders.

Data path (DESIGN.md section 2): scenario signals -> controller -> plant -> measurement ->
controller.  Every block is a :class:`Unit` with a small interface (start values, initialize,
write inputs, ``step(t, h)``, read outputs).  :class:`FMUUnit` wraps an FMI 2.0 CS FMU; a hardware
backend (the bridge) implements the same interface and steps on a wall clock, so real-time
operation is this same master with a :class:`WallClock`, not a second loop.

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
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SimulationError, UserError
from .fmu import FMUComponent, coerce
from .scenario import ORDERS, Parameter, steps_for
from .signals import Signal


# ---------------------------------------------------------------- units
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
        self._in = c.port(self._inputs, "set")
        self._out = c.port(self._outputs, "get")
        self.in_values, self.out_values = self._in.values, self._out.values
        self._step = c.make_stepper()
        self.write_inputs = self._in.set
        self.read_outputs = self._out.get

    def enter_initialization(self) -> None:
        self.comp.enter_initialization_mode()

    def exit_initialization(self) -> None:
        self.comp.exit_initialization_mode()

    def step(self, t: float, h: float) -> None:
        self._step(t, h)

    def close(self) -> None:
        self.comp.close()


# ---------------------------------------------------------------- clocks
class WallClock:
    """Paces the loop on the wall clock: step k starts no earlier than ``(t_k - t0) / speed``.

    Counts the steps that started late (``overruns``) and the largest lateness (``max_late`` s).
    """

    def __init__(self, speed: float = 1.0):
        if not (math.isfinite(speed) and speed > 0):
            raise UserError(f"real-time speed must be > 0, got {speed!r}")
        self.speed = speed
        self.overruns, self.max_late = 0, 0.0

    def start(self) -> None:
        self._t0 = _time.perf_counter()

    def wait(self, t_rel: float) -> None:
        target = self._t0 + t_rel / self.speed
        now = _time.perf_counter()
        if now < target:
            _time.sleep(target - now)
        else:
            late = now - target
            if late > 1e-4:
                self.overruns += 1
            self.max_late = max(self.max_late, late)


# ---------------------------------------------------------------- result
@dataclass
class Result:
    """What a run recorded (``data[:n_rows]`` are valid), plus timing and the error if any."""

    columns: list[str]
    refs: list[str]
    time: np.ndarray
    data: np.ndarray
    n_rows: int = 0
    step: float = 0.002
    order: str = "gauss-seidel"
    error: SimulationError | None = None
    interrupted: bool = False
    step_times: dict[str, np.ndarray] = field(default_factory=dict)
    wall_time: float = 0.0
    setup_time: float = 0.0
    loop_time: float = 0.0
    clock: WallClock | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time[: self.n_rows]
        return self.data[: self.n_rows, self.columns.index(name)]

    def __contains__(self, name: str) -> bool:
        return name == "time" or name in self.columns

    @property
    def sim_time(self) -> float:
        """Simulated seconds completed."""
        return self.n_rows * self.step

    def as_dict(self) -> dict[str, np.ndarray]:
        return {"time": self["time"], **{c: self[c] for c in self.columns}}


# ---------------------------------------------------------------- master
def communication_points(t0: float, h: float, n: int) -> np.ndarray:
    """t_k = t0 + k h, k = 0 .. n-1, computed in integer nanoseconds when t0 and h are whole
    nanoseconds (as libcosim does), so each t_k is the double nearest to the exact decimal time
    and no round-off accumulates; else t0 + k * h."""
    h_ns, t0_ns = round(h * 1e9), round(t0 * 1e9)
    if h_ns > 0 and abs(h_ns * 1e-9 - h) <= 1e-12 * h and abs(t0_ns * 1e-9 - t0) <= 1e-12 * max(1.0, abs(t0)):
        return (t0_ns + h_ns * np.arange(n, dtype=np.int64)) / 1e9
    return t0 + h * np.arange(n)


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
                 start: float = 0.0, clock: WallClock | None = None):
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
            stop: Callable[[], bool] | None = None) -> Result:
        """Initialize and step for ``duration`` s.  FMU failures end the run early; the result
        then holds the rows recorded so far and ``error``.  A :class:`UserError` propagates.
        ``stop``: polled before each unit's setup and once per step; when it returns True the run
        ends as interrupted after the last whole step (how SIGINT/SIGTERM reach the loop without
        raising inside an FMU).  Every unit is closed on every exit path."""
        t_start_wall = _time.perf_counter()
        h, t0 = self.step, self.start
        units = [self.units[name] for name in self.sequence]
        opened: list[Unit] = []
        res = None
        stopped = False
        try:
            n = steps_for(duration, self.step)
            self._layout(n, t0)
            cols = list(self.record)
            res = Result(columns=cols, refs=[self.record[c] for c in cols], time=self._times.copy(),
                         data=np.full((n, len(cols)), np.nan), step=h, order=self.order, clock=self.clock)
            res.step_times = {name: np.zeros(n) for name in self.units}
            names = list(self.sequence)
            ins = [self._in_src[nm] for nm in names]
            outs = [self._out_slices[nm] for nm in names]
            bus, sig_values, sig_slice, rec_idx = self.bus, self._sig_values, self._sig_slice, self._rec_idx
            data = res.data
            try:
                t_stop = t0 + n * h
                for u in units:
                    if stop is not None and stop():
                        raise _Stopped
                    opened.append(u)
                    u.setup(t0, t_stop, self.parameters.get(u.name, {}))
                if n:
                    bus[sig_slice] = sig_values[0]
                for u in units:
                    u.enter_initialization()
                for u, sl in zip(units, outs, strict=True):
                    bus[sl] = u.read_outputs()
                for u, src in zip(units, ins, strict=True):
                    u.in_values[:] = bus[src]
                    u.write_inputs()
                for u in units:
                    u.exit_initialization()
                for u, sl in zip(units, outs, strict=True):
                    bus[sl] = u.read_outputs()
                res.setup_time = _time.perf_counter() - t_start_wall
                t_loop = _time.perf_counter()
                clock = self.clock
                if clock is not None:
                    clock.start()
                every = max(1, n // 200)
                perf = _time.perf_counter_ns
                steps = [res.step_times[nm] for nm in names]
                last = len(units) - 1
                seq = list(zip(units, ins, outs, steps, strict=True))
                gauss = self.order == "gauss-seidel"
                samplers = [(u, sl) for u, sl in zip(units, outs, strict=True)
                            if getattr(type(u), "sample", Unit.sample) is not Unit.sample]
                tk, hk = self._times.tolist(), self._steps.tolist()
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
                                data[k] = bus[rec_idx]
                                res.n_rows = k + 1
                            a = perf()
                            u.step(t, h)
                            st[k] = (perf() - a) * 1e-9
                            bus[sl] = u.read_outputs()
                    else:
                        for u, src, _sl, _st in seq:
                            u.in_values[:] = bus[src]
                            u.write_inputs()
                        data[k] = bus[rec_idx]
                        res.n_rows = k + 1
                        for u, _src, _sl, st in seq:
                            a = perf()
                            u.step(t, h)
                            st[k] = (perf() - a) * 1e-9
                        for u, _src, sl, _st in seq:
                            bus[sl] = u.read_outputs()
                    if progress is not None and (k % every == 0 or k == n - 1):
                        progress(k + 1, n)
                res.loop_time = _time.perf_counter() - t_loop
            except SimulationError as e:
                res.error = e
            except _Stopped:
                res.interrupted = stopped = True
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
                whole = res.error is None and (stopped or not res.interrupted)
                done = res.n_rows if whole else max(0, res.n_rows - 1)
                for name in res.step_times:
                    res.step_times[name] = res.step_times[name][:done]
                res.wall_time = _time.perf_counter() - t_start_wall
                if not res.loop_time:
                    res.loop_time = max(0.0, res.wall_time - res.setup_time)
        return res


def build_master(scn, fmu_paths: dict[str, Path], *, order: str | None = None, clock: WallClock | None = None,
                 plant: Unit | None = None, log_to=None) -> Master:
    """A :class:`Master` for a :class:`~cosim.scenario.Scenario`.

    ``fmu_paths``: instance -> FMU file.  ``plant``: a unit to use for the instance ``plant``
    instead of its FMU (the bridge's hardware backend).
    """
    units: dict[str, Unit] = {}
    try:
        for name in scn.instances:
            if name == "plant" and plant is not None:
                units[name] = plant
            else:
                units[name] = FMUUnit(name, fmu_paths[name], log_to=log_to, logging_on=log_to is not None)
        params = {name: inst.parameters for name, inst in scn.instances.items()}
        return Master(units, connections=scn.connections, signals=scn.signals, record=scn.record,
                      parameters=params, step=scn.step, order=order or scn.order, sequence=scn.sequence,
                      start=scn.start, clock=clock)
    except BaseException:
        for u in units.values():
            u.close()
        raise
