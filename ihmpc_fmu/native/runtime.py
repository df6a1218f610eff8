"""ctypes binding of the native runtime (``c/ihmpc_runtime.h``), for tests and benchmarks."""

from __future__ import annotations

import ctypes as ct
from pathlib import Path

MAX_NX, MAX_NC, MAX_DELAY = 32, 256, 32  # IHMPC_MAX_NX, IHMPC_MAX_NC, IHMPC_MAX_DELAY of ihmpc_runtime.h

SETTING_FIELDS = ("u_min", "u_max", "du_max", "mu", "acc_max", "k_theta", "k_theta_dot", "v_max", "E_ref",
                  "E_raise_max", "catch_angle", "catch_rate", "fall_angle", "velocity_cutoff")


class Settings(ct.Structure):
    _fields_ = [(n, ct.c_double) for n in SETTING_FIELDS] + [("max_bad_samples", ct.c_int),
                                                              ("start_mode", ct.c_int)]


class Output(ct.Structure):
    _fields_ = [("Vm", ct.c_double), ("mode", ct.c_int), ("delta_y", ct.c_double * 2),
                ("delta_un", ct.c_double * 2), ("delta_i", ct.c_double * 1), ("cost", ct.c_double),
                ("qp_status", ct.c_int), ("qp_iterations", ct.c_int), ("solve_time", ct.c_double),
                ("fault", ct.c_int), ("step_time", ct.c_double), ("daqp_time", ct.c_double)]


class State(ct.Structure):
    _fields_ = [("u", ct.c_double), ("x", ct.c_double * MAX_NX), ("mode", ct.c_int), ("bad_samples", ct.c_int),
                ("catches", ct.c_int), ("falls", ct.c_int), ("theta_has_last", ct.c_int),
                ("alpha_has_last", ct.c_int), ("theta_last", ct.c_double), ("theta_rate", ct.c_double),
                ("alpha_last", ct.c_double), ("alpha_rate", ct.c_double), ("started_balance", ct.c_int),
                ("sense", ct.c_int * MAX_NC), ("sent", ct.c_double * (MAX_DELAY + 1)),
                ("pending", ct.c_double * MAX_DELAY), ("E_raised", ct.c_double), ("E_last_rate", ct.c_double),
                ("E_last_deficit", ct.c_double), ("E_armed", ct.c_int), ("last", Output), ("gate_has_good", ct.c_int),
                ("gate_bad", ct.c_int), ("gate_theta", ct.c_double), ("gate_alpha", ct.c_double),
                ("move_started", ct.c_int), ("move_r", ct.c_double), ("move_v", ct.c_double),
                ("move_goal", ct.c_double), ("move_a", ct.c_double), ("law_z", ct.c_double * 4)]


class NativeError(RuntimeError):
    """The runtime refused its design data or settings (the message is the C reader's or runtime's)."""


def load_library(path) -> ct.CDLL:
    lib = ct.CDLL(str(path))
    vp, cp, sz = ct.c_void_p, ct.c_char_p, ct.c_size_t
    lib.ihmpc_data_load.restype = vp
    lib.ihmpc_data_load.argtypes = [cp, cp, sz]
    lib.ihmpc_data_parse.restype = vp
    lib.ihmpc_data_parse.argtypes = [cp, sz, cp, sz]
    lib.ihmpc_data_free.argtypes = [vp]
    lib.ihmpc_default_settings.argtypes = [vp, ct.POINTER(Settings), cp, sz]
    lib.ihmpc_create.restype = vp
    lib.ihmpc_create.argtypes = [vp, ct.POINTER(Settings), cp, sz]
    lib.ihmpc_free.argtypes = [vp]
    lib.ihmpc_reset.argtypes = [vp]
    lib.ihmpc_step.restype = ct.POINTER(Output)
    lib.ihmpc_step.argtypes = [vp, ct.c_double, ct.c_double, ct.c_double]
    lib.ihmpc_get_state.argtypes = [vp, ct.POINTER(State)]
    lib.ihmpc_set_state.argtypes = [vp, ct.POINTER(State)]
    lib.ihmpc_fault_message.restype = cp
    lib.ihmpc_fault_message.argtypes = [ct.c_int]
    return lib


def load_data(lib, path=None, image: bytes | None = None):
    """Handle of parsed design data (from a file or an in-memory image); NativeError with the reader's message."""
    err = ct.create_string_buffer(512)
    if image is not None:
        h = lib.ihmpc_data_parse(image, len(image), err, len(err))
    else:
        h = lib.ihmpc_data_load(str(path).encode(), err, len(err))
    if not h:
        raise NativeError(err.value.decode())
    return h


class NativeController:
    """The C runtime behind ``step(theta, alpha, theta_ref) -> Output``, like ``PendulumController.step``.

    ``overrides`` set per-sample values (names of ``Settings``) over the design data's defaults.
    """

    def __init__(self, lib: ct.CDLL, design_path, **overrides):
        self.lib = lib
        data = load_data(lib, Path(design_path))
        err = ct.create_string_buffer(512)
        try:
            s = Settings()
            if lib.ihmpc_default_settings(data, ct.byref(s), err, len(err)) < 0:
                raise NativeError(err.value.decode())
            for k, v in overrides.items():
                if not hasattr(s, k):
                    raise ValueError(f"unknown setting {k!r}")
                setattr(s, k, v)
            self.settings = s
            self._rt = lib.ihmpc_create(data, ct.byref(s), err, len(err))
            if not self._rt:
                raise NativeError(err.value.decode())
        finally:
            lib.ihmpc_data_free(data)
        self._step = lib.ihmpc_step
        self._rt_arg = ct.c_void_p(self._rt)

    def step(self, theta: float, alpha: float, theta_ref: float) -> Output:
        """One sample; a copy of the runtime's output (its own struct is overwritten by the next step)."""
        return Output.from_buffer_copy(self._step(self._rt_arg, theta, alpha, theta_ref).contents)

    def reset(self):
        self.lib.ihmpc_reset(self._rt_arg)

    def get_state(self) -> State:
        st = State()
        self.lib.ihmpc_get_state(self._rt_arg, ct.byref(st))
        return st

    def set_state(self, st: State):
        self.lib.ihmpc_set_state(self._rt_arg, ct.byref(st))

    def fault_message(self, code: int) -> str:
        return self.lib.ihmpc_fault_message(code).decode()

    def close(self):
        if self._rt:
            self.lib.ihmpc_free(self._rt_arg)
            self._rt = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
