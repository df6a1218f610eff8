"""The master's step loop in C (``cosim/c/master_loop.c``), for runs of FMUs with no clock and no observers.

:class:`~cosim.master.Master` lays out the bus, the signals and the recording as for its Python loop;
this module hands the same arrays and the FMUs' own FMI functions (``fmi2SetReal`` ... ``fmi2DoStep`` ...
``fmi2GetInteger``, taken from the shared library fmpy loaded) to C, which steps chunks of
:data:`CHUNK` steps.  Between chunks Python polls the stop request and reports progress.  A failing
call is reported by the FMU's instance as in the Python loop (same call name, variable and time).

The library is compiled once, when the project is installed (CMakeLists.txt); a missing one is an
install error (:mod:`fmukit.installed`), not a silent fall back to the Python loop.
"""

from __future__ import annotations

import ctypes as ct
import functools

import numpy as np

from .errors import SimulationError
from .units import FMUUnit

CHUNK = 256  #: steps per call into C; the stop request is polled between calls
ML_REAL, ML_INT = 0, 1
ML_OK, ML_SET, ML_STEP, ML_GET, ML_NONFINITE = 0, 1, 2, 3, 4

_i64p = ct.POINTER(ct.c_int64)
_f64p = ct.POINTER(ct.c_double)


class _Group(ct.Structure):
    _fields_ = [("fn", ct.c_void_p), ("type", ct.c_int), ("n", ct.c_int), ("vr", ct.POINTER(ct.c_uint)),
                ("bus", _i64p), ("real_buf", _f64p), ("int_buf", ct.POINTER(ct.c_int))]


class _Unit(ct.Structure):
    _fields_ = [("component", ct.c_void_p), ("do_step", ct.c_void_p), ("n_in", ct.c_int), ("n_out", ct.c_int),
                ("in_", ct.POINTER(_Group)), ("out", ct.POINTER(_Group)), ("step_times", _f64p)]


class _Plan(ct.Structure):
    _fields_ = [("n_units", ct.c_int), ("units", ct.POINTER(_Unit)), ("gauss_seidel", ct.c_int),
                ("bus", _f64p), ("n_signals", ct.c_int), ("signal_bus", _i64p), ("signal_values", _f64p),
                ("n_record", ct.c_int), ("record_bus", _i64p), ("data", _f64p), ("t", _f64p), ("h", _f64p),
                ("n_rows", ct.c_int64), ("stop", ct.POINTER(ct.c_int)), ("fail_unit", ct.c_int),
                ("fail_where", ct.c_int), ("fail_group", ct.c_int), ("fail_status", ct.c_int)]


class _Status(Exception):
    """An FMI call's status, as fmpy's FMICallException carries it (for FMUComponent.error)."""

    def __init__(self, status: int):
        super().__init__(f"status {status}")
        self.status = status


def _load() -> ct.CDLL:
    from fmukit import installed

    lib = installed.path("master_loop.so")
    try:
        dll = ct.CDLL(str(lib))
    except OSError as e:
        raise installed.BuildError(f"cannot load {lib}: {e}; {installed.REINSTALL}") from None
    dll.ml_run.argtypes = [ct.POINTER(_Plan), ct.c_int64, ct.c_int64]
    dll.ml_run.restype = ct.c_int64
    return dll


@functools.cache
def library() -> ct.CDLL:
    """The compiled loop (loaded once per process); a BuildError naming the fix when it is not installed."""
    return _load()


def unavailable(units, clock, observers) -> str:
    """Why the C loop cannot run these units ("" when it can)."""
    if clock is not None:
        return "a clock paces the run"
    if observers:
        return "observers watch each sample"
    for u in units:
        if type(u) is not FMUUnit:
            return f"{u.name} is not an FMU"
    library()  # not installed: an install error, never a silent run of the Python loop
    return ""


def _ptr(a: np.ndarray, ctype):
    return a.ctypes.data_as(ct.POINTER(ctype))


def _groups(u: FMUUnit, port, slots: np.ndarray, direction: str, keep: list):
    arr = (_Group * max(1, len(port.groups)))()
    dll = u.comp.fmu.dll
    for g, (_fn, vrs, n, buf, _view, idx, t, _names) in zip(arr, port.groups, strict=False):
        bus = np.ascontiguousarray(slots[idx], dtype=np.int64)
        keep.append(bus)
        g.fn = ct.cast(getattr(dll, f"fmi2{direction}{t}"), ct.c_void_p).value
        g.type, g.n, g.vr, g.bus = (ML_REAL if t == "Real" else ML_INT), n, ct.cast(vrs, ct.POINTER(ct.c_uint)), \
            _ptr(bus, ct.c_int64)
        if t == "Real":
            g.real_buf = ct.cast(buf, _f64p)
        else:
            g.int_buf = ct.cast(buf, ct.POINTER(ct.c_int))
    return arr


def _plan(master, units: list[FMUUnit], res, keep: list) -> _Plan:
    cunits = (_Unit * len(units))()
    for cu, u in zip(cunits, units, strict=True):
        out_slice = master._out_slices[u.name]
        out_slots = np.arange(out_slice.start, out_slice.stop, dtype=np.int64)
        cu.in_ = _groups(u, u.in_port, master._in_src[u.name], "Set", keep)
        cu.out = _groups(u, u.out_port, out_slots, "Get", keep)
        keep.extend([cu.in_, cu.out])
        cu.n_in, cu.n_out = len(u.in_port.groups), len(u.out_port.groups)
        cu.component = u.comp.component
        cu.do_step = ct.cast(u.comp.fmu.dll.fmi2DoStep, ct.c_void_p).value
        cu.step_times = _ptr(res.step_times[u.name], ct.c_double)
    sig = np.arange(master._sig_slice.start, master._sig_slice.stop, dtype=np.int64)
    rec = np.ascontiguousarray(master._rec_idx, dtype=np.int64)
    sig_values = np.ascontiguousarray(master._sig_values)
    t, h = np.ascontiguousarray(master._times), np.ascontiguousarray(master._steps)
    keep.extend([cunits, sig, rec, sig_values, t, h])
    return _Plan(n_units=len(units), units=cunits, gauss_seidel=int(master.order == "gauss-seidel"),
                 bus=_ptr(master.bus, ct.c_double), n_signals=len(sig), signal_bus=_ptr(sig, ct.c_int64),
                 signal_values=_ptr(sig_values, ct.c_double), n_record=len(rec), record_bus=_ptr(rec, ct.c_int64),
                 data=_ptr(res.data, ct.c_double), t=_ptr(t, ct.c_double), h=_ptr(h, ct.c_double), n_rows=0)


def _failure(master, units: list[FMUUnit], plan: _Plan, k: int) -> SimulationError:
    u = units[plan.fail_unit]
    comp, where = u.comp, plan.fail_where
    comp.time = master._times[k] if where in (ML_STEP, ML_GET) else (master._times[k - 1] if k else master.start)
    if where == ML_STEP:
        return comp.error("fmi2DoStep", _Status(plan.fail_status))
    port = u.in_port if where in (ML_SET, ML_NONFINITE) else u.out_port
    _fn, _vrs, _n, _buf, _view, idx, t, names = port.groups[plan.fail_group]
    if where == ML_NONFINITE:
        v = master.bus[master._in_src[u.name][idx]]
        return SimulationError(comp.name, f"fmi2Set{t}", comp.time, f"non-finite value {v} for an {t} input",
                               ",".join(names))
    call = f"fmi2{'Set' if where == ML_SET else 'Get'}{t}"
    return comp.error(call, _Status(plan.fail_status), ",".join(names))


def run(master, units: list[FMUUnit], res, n: int, progress, stop) -> bool:
    """Steps 0 .. n-1 in C.  Returns False when ``stop`` asked to end the run; raises the failing FMU's
    :class:`SimulationError`.  ``stop`` is polled between chunks; a ``stop.flag`` (a ``ctypes.c_int``,
    as :class:`cosim.stopping.StopRequest` has) is read by C before each step as well, so a signal
    whose handler ran inside a step (a Python FMU's) stops the run after that step."""
    lib = library()
    keep: list = []
    plan = _plan(master, units, res, keep)
    flag = getattr(stop, "flag", None)
    if isinstance(flag, ct.c_int):
        plan.stop = ct.pointer(flag)
        keep.append(plan.stop)
    chunk = min(CHUNK, max(1, n // 200))
    k = 0
    while k < n:
        if stop is not None and stop():
            return False
        k1 = min(n, k + chunk)
        done = lib.ml_run(ct.byref(plan), k, k1)
        res.n_rows = int(plan.n_rows)
        if done < k1 and plan.fail_where == ML_OK:
            return False
        if done < k1:
            raise _failure(master, units, plan, int(done))
        k = k1
        if progress is not None:
            progress(k, n)
    for u in units:
        u.comp.time = float(master._times[n - 1]) if n else master.start
    return True
