"""The native runtime's sources and flags: ``c/*.c`` (the runtime, and the controller FMU's own
:data:`MODEL_SOURCES`) and the vendored DAQP.  CMakeLists.txt compiles them once, at install, into the
controller FMU's binary and into the shared library that :mod:`.runtime` loads with ctypes
(:func:`runtime_library`); the flags here are the ones it uses and the FMU's buildDescription.xml states.

A new runtime file only needs to be dropped into ``c/`` (both builds glob it); an FMI-side file of
the controller FMU joins :data:`MODEL_SOURCES` (and ``IHMPC_MODEL_SOURCES`` in CMakeLists.txt)."""

from __future__ import annotations

from pathlib import Path

C_DIR = Path(__file__).parent / "c"
DAQP_DIR = C_DIR / "daqp"
#: the controller FMU's own files (the FMI side, over fmukit's glue); every other c/*.c is the runtime
MODEL_SOURCES = ("ihmpc_fmu_model.c", "ihmpc_state_check.c")
#: DAQP's flags as the daqp 0.11.0 wheel builds it (its setup.py), so that both solve alike
DAQP_FLAGS = ("-O3", "-DPROFILING", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math")
#: the runtime's: -O3 vectorizes rowsum_t's loops over rows (no sum reordered: no -ffast-math); no fused
#: multiply-add, and -fno-builtin keeps pow(x, 2.0) a call to libm as Python's x**2 is
RUNTIME_FLAGS = ("-O3", "-std=c99", "-ffp-contract=off", "-fno-builtin", "-Wall", "-Wextra")
#: RUNTIME_FLAGS plus this times daqp_solve alone (ihmpc_output.daqp_time): two clock reads more per QP
TIME_DAQP = "-DIHMPC_TIME_DAQP"


def runtime_sources() -> tuple[str, ...]:
    """The runtime's C files (names in ``c/``), sorted: every ``c/*.c`` but :data:`MODEL_SOURCES`."""
    return tuple(sorted(p.name for p in C_DIR.glob("*.c") if p.name not in MODEL_SOURCES))


RUNTIME_SOURCES = runtime_sources()  # as of import (the name older callers use)


def daqp_sources() -> list[Path]:
    return sorted((DAQP_DIR / "src").glob("*.c"))


def runtime_library(timed: bool = False) -> Path:
    """The installed shared library of the runtime (``timed``: built with :data:`TIME_DAQP`)."""
    from fmukit import installed

    return installed.path(f"libihmpc_runtime{'_timed' if timed else ''}.so")
