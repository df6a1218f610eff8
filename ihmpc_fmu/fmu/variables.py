"""The one variable table of both controller FMUs, ``IHMPCController.fmu`` (native) and
``IHMPCControllerPy.fmu`` (pythonfmu): names, types, causality, variability, units, descriptions,
start values, in value-reference order.  It generates both FMUs' ``modelDescription.xml`` (and the
native one's C table) through :mod:`fmukit`; the pythonfmu slave registers the same rows from
:mod:`.interface`, in the same order, so its value references are the table's indices."""

from __future__ import annotations

import math

from fmukit import Var

from ..tuning import IO_DELAY_MAX
from . import interface as I

#: the Python FMU's one variable the native one has not: where its code was loaded from
BUNDLE_PATH = Var("bundle_path", "String", "local", None, None, "folder the controller's Python code is loaded from")

#: the largest voltage limit an FMU takes, V: beyond any bench amplifier of these rigs (the presets' own
#: limits are 12 V and 10 V), so that no setting, and no restored state, can command more
V_LIMIT = 24.0

#: the ranges the FMUs check at initialization (and in a restored state), beyond what the library checks
_RANGES = {"start_mode": (0, 1, True, True), "max_bad_samples": (1, 1000000, True, True),
           "io_delay": (0, IO_DELAY_MAX, True, True),
           "u_min": (-V_LIMIT, 0.0, True, True), "u_max": (0.0, V_LIMIT, True, True),
           "du_max": (0.0, V_LIMIT, False, True), "v_swing": (0.0, V_LIMIT, False, True)}


def _field(name: str) -> str:
    return name.replace("[", "_").replace("]", "")


def _unit(unit: str) -> str | None:
    return None if unit in ("", "-") else unit


def default_values() -> dict:
    """Every parameter's shipped default (the start values of the Python FMU)."""
    return {name: start for name, _type, start, _unit, _desc in I.parameter_table()}


def variables(built: dict | None = None, structural=()) -> list[Var]:
    """Inputs, outputs, then the parameters (start values ``built``, default the shipped ones);
    the parameters named in ``structural`` are fixed by the build (the native FMU's)."""
    built = default_values() if built is None else built
    structural = set(structural)
    rows: list[Var] = []
    for name, unit, desc in I.INPUTS:
        rows.append(Var(name, "Real", "input", 0.0, _unit(unit), desc))
    for name, typ, unit, desc in I.OUTPUTS:
        rows.append(Var(name, typ, "output", None, _unit(unit), desc))
    for name, typ, _start, unit, desc in I.parameter_table():
        value = {"Integer": int, "Real": float, "String": str}[typ](built[name])
        lo, hi, lo_in, hi_in = _RANGES.get(name, (-math.inf, math.inf, False, False))
        rows.append(Var(name, typ, "parameter", value, _unit(unit), desc, lo, hi, lo_in, hi_in,
                        structural=name in structural, field=_field(name)))
    return rows
