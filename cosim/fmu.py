"""One FMI 2.0 co-simulation FMU instance on fmpy's low-level ``FMU2Slave`` API.

Value references are looked up once; inputs and outputs are exchanged through preallocated
ctypes arrays (``Port``) so a communication step costs one ``fmi2SetReal``/``fmi2GetReal`` call
per unit and direction, with no dict building.  Every failing FMI call raises
:class:`~cosim.errors.SimulationError` naming the instance, the call (and variable) and the
time, with the FMU's own last error message when it logged one.
"""

from __future__ import annotations

import ctypes
import functools
import math
import shutil
from collections import deque
from pathlib import Path

import numpy as np

from .errors import SimulationError, UserError, did_you_mean
from .fmu_file import _one_line, check_binaries, extract_for_run, read_fmu_description

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


def coerce(var, value, origin: str):
    """``value`` (from TOML or ``--set``) converted to the FMI type of ``var``; else a UserError."""
    t = var.type
    where = f"{origin}: " if origin else ""
    if isinstance(value, str) and t != "String":
        import tomllib

        try:
            value = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            low = value.strip().lower()
            if t == "Boolean" and low in ("true", "false", "1", "0"):
                value = low in ("true", "1")
            else:
                raise UserError(f"{where}{value!r} is not a valid {t} value for {var.name!r}") from None
    if t == "Real":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UserError(f"{where}{var.name!r} is Real; got {value!r}")
        return float(value)
    if t in ("Integer", "Enumeration"):
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where}{var.name!r} is {t}; got {value!r} (a whole number is needed)")
        if not -(2**31) <= value < 2**31:
            raise UserError(f"{where}{var.name!r} = {value} does not fit a 32-bit FMI Integer")
        return int(value)
    if t == "Boolean":
        if isinstance(value, bool):
            return value
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise UserError(f"{where}{var.name!r} is Boolean; got {value!r} (true or false)")
    if t == "String":
        if not isinstance(value, str):
            raise UserError(f"{where}{var.name!r} is String; got {value!r}")
        return value
    raise UserError(f"{where}{var.name!r} has the unsupported type {t}")


def is_built_value(var) -> bool:
    """A structural value: a ``calculatedParameter`` that carries its start (the value the FMU was
    built with; the project's native controller declares its structural tuning so)."""
    return var.causality == "calculatedParameter" and var.start is not None


def check_built_value(var, value, origin: str, label: str) -> None:
    """``value`` for the structural ``var`` must be the one it was built with (a variant carries its
    structural values: nothing is set then); another is a UserError saying how to build it."""
    v = coerce(var, value, origin)
    if v != coerce(var, var.start, f"{label}: start of {var.name!r}"):
        where = f"{origin}: " if origin else ""
        raise UserError(f"{where}{var.name!r} = {v!r} cannot be set: it is structural in {label}, built with "
                        f"{var.start!r} (another value is another build; its description says how)")


# fmpy's logger proxy (which formats the variadic message) keeps ONE Python logger per process:
# the last one registered with addLoggerProxy.  Our logger routes by instance name and lives for
# the whole process; it is registered again at every instantiation, so that another fmpy user in
# the same process (whose logger may since have been freed) can never leave the proxy pointing at
# a dead callback.
_ROUTES: dict[str, FMUComponent] = {}
_CALLBACKS: list = []  # every structure handed to an FMU stays alive as long as the process


def _dispatch(env, instance, status, category, message) -> None:
    name = instance.decode("utf-8", "replace") if instance else ""
    text = message.decode("utf-8", "replace") if message else ""
    cat = category.decode("utf-8", "replace") if category else ""
    comp = _ROUTES.get(name)
    if comp is None:  # an FMU that logs under another name: give it to the only candidate, if any
        if len(_ROUTES) != 1:
            return
        comp = next(iter(_ROUTES.values()))
    comp._log(int(status), cat, text)


_PY_LOGGER: list = []


def _shared_callbacks():
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    if not _PY_LOGGER:
        _PY_LOGGER.extend([fmi2CallbackLoggerTYPE(_dispatch), fmi2CallbackAllocateMemoryTYPE(calloc),
                           fmi2CallbackFreeMemoryTYPE(free)])
    cb = fmi2CallbackFunctions()
    cb.logger, cb.allocateMemory, cb.freeMemory = _PY_LOGGER
    try:
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(ctypes.byref(cb))  # points the proxy at _dispatch again, formats messages
    except Exception:  # noqa: BLE001 - without the proxy, messages arrive unformatted
        pass
    _CALLBACKS.append(cb)
    return cb


class Port:
    """A fixed list of variables read (``get``) or written (``set``) as one float64 vector.

    ``values`` is the numpy vector (for a get port: refreshed by ``get()``; for a set port: fill
    it, then call ``set()``).  Real variables go through one ``fmi2GetReal``/``fmi2SetReal`` call;
    Integer, Enumeration and Boolean ones through one call per type, converted to float.
    """

    def __init__(self, comp: FMUComponent, names: list[str], direction: str):
        self.comp, self.names, self.direction = comp, list(names), direction
        self.values = np.zeros(len(names))
        groups: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            t = comp.variable(n).type
            groups.setdefault("Real" if t == "Real" else "Integer" if t != "Boolean" else "Boolean", []).append(i)
        self.groups = []
        fmu = comp.fmu
        for t, idx in groups.items():
            ctype = ctypes.c_double if t == "Real" else ctypes.c_int
            vrs = (ctypes.c_uint * len(idx))(*(comp.variable(names[i]).valueReference for i in idx))
            buf = (ctype * len(idx))()
            fn = getattr(fmu, f"fmi2{'Get' if direction == 'get' else 'Set'}{t}")
            view = np.frombuffer(buf, dtype=np.float64 if t == "Real" else np.int32)
            self.groups.append((fn, vrs, len(idx), buf, view, np.array(idx), t, [names[i] for i in idx]))
        # fast path: a single Real group whose view *is* the value vector
        self._direct = len(self.groups) == 1 and self.groups[0][6] == "Real"
        if self._direct:
            self.values = self.groups[0][4]

    def get(self) -> np.ndarray:
        c = self.comp.component
        for fn, vrs, n, buf, view, idx, _t, names in self.groups:
            try:
                fn(c, vrs, n, buf)
            except Exception as e:  # noqa: BLE001
                raise self.comp.error(fn.__name__, e, ",".join(names)) from None
            if not self._direct:
                self.values[idx] = view
        return self.values

    def set(self) -> None:
        c = self.comp.component
        for fn, vrs, n, buf, view, idx, t, names in self.groups:
            if not self._direct:
                if t == "Real":
                    view[:] = self.values[idx]
                else:
                    v = self.values[idx]
                    if not np.all(np.isfinite(v)):
                        raise SimulationError(self.comp.name, f"fmi2Set{t}", self.comp.time,
                                              f"non-finite value {v} for an {t} input", ",".join(names))
                    view[:] = np.rint(v).astype(np.int32)
            try:
                fn(c, vrs, n, buf)
            except Exception as e:  # noqa: BLE001
                raise self.comp.error(fn.__name__, e, ",".join(names)) from None


@functools.cache
def _slave_class():
    """fmpy's ``FMU2Slave``, with its table of FMI functions (argument and result types, which fmpy
    reads from its methods' signatures for every instance) worked out once per process."""
    from fmpy.fmi2 import FMU2Slave

    class FMU2SlaveTypedOnce(FMU2Slave):  # fmpy picks the FMI version by the class name
        table: list = []

        def _loadFunctions(self) -> None:
            cls = FMU2SlaveTypedOnce
            if not cls.table or not isinstance(getattr(self, "_functions", None), dict):
                super()._loadFunctions()
                cls.table = [(n, f.argnames, f.argtypes, f.restype) for n, f in self._functions.items()]
                return
            for name, argnames, argtypes, restype in cls.table:
                f = getattr(self.dll, name)
                f.argnames, f.argtypes, f.restype = argnames, argtypes, restype
                self._functions[name] = f

    return FMU2SlaveTypedOnce


class FMUComponent:
    """One instance of an FMI 2.0 CS FMU: load, set start values, initialize, step, free."""

    def __init__(self, path: str | Path, name: str, log_to=None):
        self.path, self.name = Path(path), name
        self._unzip = extract_for_run(self.path, name)
        self.time = 0.0
        self.component = None
        self.failed = False
        self.fatal = False  # after fmi2Fatal no FMI function may be called, fmi2FreeInstance included
        self.stepping = False
        self.messages: deque = deque(maxlen=50)
        self._log_to = log_to
        try:
            self.md = read_fmu_description(self.path, name, self._unzip)
            self.variables = {v.name: v for v in self.md.modelVariables}
            check_binaries(self._unzip, self.path, name)
            self.fmu = _slave_class()(guid=self.md.guid, unzipDirectory=self._unzip,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        except UserError:
            shutil.rmtree(self._unzip, ignore_errors=True)
            raise
        except Exception as e:  # noqa: BLE001 - missing binary, unloadable library, missing symbols
            shutil.rmtree(self._unzip, ignore_errors=True)
            raise UserError(f"{name}: cannot load {self.path}: {_one_line(e)}") from None
        self._callbacks = self._make_callbacks()

    # ---------------------------------------------------------------- variables
    @property
    def label(self) -> str:
        return f"{self.name} ({self.path.name})"

    def variable(self, name: str):
        try:
            return self.variables[name]
        except KeyError:
            raise UserError(f"{self.label} has no variable {name!r}{did_you_mean(name, self.variables)}") from None

    def check(self, name: str, causalities: tuple[str, ...], what: str):
        v = self.variable(name)
        if v.causality not in causalities:
            art = "an" if v.causality[0] in "aeiou" else "a"
            raise UserError(f"{self.label}: {name!r} is {art} {v.causality}, not {what}")
        return v

    # ---------------------------------------------------------------- logging
    def _make_callbacks(self):
        _ROUTES[self.name] = self
        return _shared_callbacks()

    def _log(self, status: int, category: str, text: str) -> None:
        self.messages.append((status, category, text))
        if self._log_to is not None:
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            print(f"[{self.name}] {label}: {text}", file=self._log_to)

    def last_error_message(self) -> str:
        """The first error logged since the last failure: the cause, not the wrappers' echoes of it."""
        for status, _cat, text in self.messages:
            if status >= 3:
                return text
        return self.messages[-1][2] if self.messages else ""

    def error(self, call: str, exc: BaseException | None = None, variable: str | None = None) -> SimulationError:
        detail = self.last_error_message()
        if exc is not None:
            status = getattr(exc, "status", None)
            base = f"status {_STATUS[status]}" if isinstance(status, int) and 0 <= status < 6 else _one_line(exc)
            detail = f"{base}; {detail}" if detail else base
        self.messages.clear()
        self.failed = True
        if exc is not None and getattr(exc, "status", None) == 4:
            self.fatal = True
        return SimulationError(self.name, call, self.time, detail, variable)

    # ---------------------------------------------------------------- life cycle
    def _call(self, call: str, fn, *args, variable: str | None = None):
        try:
            return fn(*args)
        except SimulationError:
            raise
        except Exception as e:  # noqa: BLE001
            raise self.error(call, e, variable) from None

    def instantiate(self, logging_on: bool = False) -> None:
        def inst():
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        self._call("fmi2Instantiate", inst)
        self.component = self.fmu.component

    def setup_experiment(self, start: float, stop: float | None = None) -> None:
        self.time = start
        self._call("fmi2SetupExperiment", self.fmu.setupExperiment, None, start, stop)

    def set_value(self, name: str, value, origin: str = "") -> None:
        """Set a start value / parameter / input (converted to the variable's type); a structural value
        is checked against the one the FMU was built with, not set."""
        var = self.variable(name)
        if is_built_value(var):
            check_built_value(var, value, origin, self.label)
            return
        var = self.check(name, ("parameter", "input"), "a parameter or an input")
        v = coerce(var, value, origin)
        vr = [var.valueReference]
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger, "Enumeration": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[var.type]
        self._call(f"fmi2Set{var.type if var.type != 'Enumeration' else 'Integer'}", setter, vr, [v], variable=name)

    def get_value(self, name: str):
        var = self.variable(name)
        getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger, "Enumeration": self.fmu.getInteger,
                  "Boolean": self.fmu.getBoolean, "String": self.fmu.getString}[var.type]
        return self._call(f"fmi2Get{var.type}", getter, [var.valueReference], variable=name)[0]

    def reset(self) -> None:
        """``fmi2Reset``: the instance as after ``fmi2Instantiate`` (every start value at its default)."""
        self._call("fmi2Reset", self.fmu.reset)
        self.stepping = False

    def enter_initialization_mode(self) -> None:
        self._call("fmi2EnterInitializationMode", self.fmu.enterInitializationMode)

    def exit_initialization_mode(self) -> None:
        self._call("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)
        self.stepping = True

    def port(self, names: list[str], direction: str) -> Port:
        return Port(self, names, direction)

    def make_stepper(self):
        """``step(t, h)``: ``fmi2DoStep`` through the raw function (the hot path)."""
        do_step = self.fmu.fmi2DoStep
        comp = self.component

        def step(t: float, h: float) -> None:
            self.time = t
            try:
                do_step(comp, t, h, 1)
            except Exception as e:  # noqa: BLE001
                raise self.error("fmi2DoStep", e) from None

        return step

    def close(self) -> None:
        """Terminate and free (errors ignored: this runs after failures too).

        After fmi2Fatal the instance is left alone (FMI 2.0: no further call is allowed; pythonfmu
        FMUs corrupt the heap when freed after a fatal error): it leaks, the process stays sound."""
        if self.fatal:
            self.component = None
        elif self.component is not None:
            if self.stepping and not self.failed:  # fmi2Terminate: only after initialization, not after an error
                try:
                    self.fmu.terminate()
                except Exception:  # noqa: BLE001
                    pass
            try:
                self.fmu.freeInstance()
            except Exception:  # noqa: BLE001
                pass
            self.component = None
        elif not self.fatal:
            try:
                self.fmu.freeLibrary()
            except Exception:  # noqa: BLE001
                pass
        if _ROUTES.get(self.name) is self:
            del _ROUTES[self.name]
        shutil.rmtree(self._unzip, ignore_errors=True)
