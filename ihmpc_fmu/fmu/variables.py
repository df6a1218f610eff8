"""The one variable table of both controller FMUs, ``IHMPCController.fmu`` (native) and
``IHMPCControllerPy.fmu`` (pythonfmu): names, types, causality, variability, units, descriptions,
start values, in value-reference order.  It generates both FMUs' ``modelDescription.xml`` (and the
native one's C table) through :mod:`fmukit`; the pythonfmu slave registers the same rows from
:mod:`.interface`, in the same order, so its value references are the table's indices."""

from __future__ import annotations

from fmukit import Var

from ..blocks import BALANCE_LAWS
from . import interface as I

#: the Python FMU's one variable the native one has not: where its code was loaded from
BUNDLE_PATH = Var("bundle_path", "String", "local", None, None, "folder the controller's Python code is loaded from")

#: the largest voltage limit an FMU takes, V (the table's, interface.V_LIMIT)
V_LIMIT = I.V_LIMIT


def _field(name: str) -> str:
    return name.replace("[", "_").replace("]", "")


def _unit(unit: str, typ: str = "Real") -> str | None:
    if typ != "Real":
        return None  # FMI 2.0 gives Integer and String no unit
    return "1" if unit in ("", "-") else unit


#: the units that differ in the residue realization, where x_st, x_un and x_i are in units of the input
#: (V; ihmpc_fmu.opom): the slacks of Eqs. 9-10, their weights and the Kalman entries of those states
RESIDUE_UNITS = {"delta_un_1": "V", "delta_un_2": "V", "delta_i": "V", "Sun_1": "1/V2", "Sun_2": "1/V2",
                 "Si": "1/V2", **{f"Qk[{i}]": "V2" for i in range(3, I.N_STATES + 1)}}

#: what each balance law is, for the ``balance`` parameter's description
LAW_TEXT = {"ihmpc": "ihmpc (Problem 1)", "lqmpc": "lqmpc (LQ-MPC + Kalman)", "lqr": "lqr"}

#: held between samples: every controller output (a sampled controller's outputs change only at doStep)
HELD = {name for name, *_ in I.OUTPUTS}

def initial_dependencies(table) -> dict[str, list[str]]:
    """What the controllers' initial unknowns depend on: the outputs start idle (Vm 0 V, no QP, the
    slacks 0), ``mode`` is ``start_mode``; a structural value is a constant.  No input: no loop
    through the plant at initialization."""
    return {v.name: (["start_mode"] if v.name == "mode" else []) for v in table
            if v.causality in ("output", "calculatedParameter")}


#: appended to a structural value's description (the native FMU's): how another value is had
VARIANT_NOTE = "; another value is another build: cosim build --set controller.{name}=VALUE"


def default_values() -> dict:
    """Every parameter's shipped default (the start values of the Python FMU)."""
    return {name: start for name, _type, start, _unit, _desc in I.parameter_table()}


def _describe(name: str, desc: str, balance_laws, residue_known: bool) -> str:
    if name == "balance":
        laws = [LAW_TEXT.get(law, law) for law in balance_laws]
        return "balance law after the catch: " + (laws[0] if len(laws) == 1 else
                                                  ", ".join(laws[:-1]) + " or " + laws[-1])
    if name in RESIDUE_UNITS and not residue_known:
        return f"{desc} (unit {RESIDUE_UNITS[name]} with realization = residue)"
    return desc


def variables(built: dict | None = None, structural=(), balance_laws=BALANCE_LAWS) -> list[Var]:
    """Inputs, outputs, then the parameters (start values ``built``, default the shipped ones);
    the parameters named in ``structural`` are fixed by the build (the native FMU's): declared
    ``calculatedParameter`` with their built value, so tools show them read-only.  ``balance_laws``:
    the values of ``balance`` this FMU runs.  With a structural ``realization`` the units are its own."""
    built = default_values() if built is None else built
    structural = set(structural)
    residue_known = "realization" in structural
    units = RESIDUE_UNITS if residue_known and built["realization"] == "residue" else {}
    rows: list[Var] = []
    for name, unit, desc in I.INPUTS:
        rows.append(Var(name, "Real", "input", 0.0, _unit(unit), desc))
    for name, typ, unit, desc in I.OUTPUTS:
        rows.append(Var(name, typ, "output", None, _unit(units.get(name, unit), typ),
                        _describe(name, desc, balance_laws, residue_known), discrete=name in HELD))
    for name, typ, _start, unit, desc in I.parameter_table():
        value = {"Integer": int, "Real": float, "String": str}[typ](built[name])
        lo, hi, lo_in, hi_in = I.RANGES.get(name, I.NO_RANGE)
        fixed = name in structural
        rows.append(Var(name, typ, "calculatedParameter" if fixed else "parameter", value,
                        _unit(units.get(name, unit), typ), _describe(name, desc, balance_laws, residue_known),
                        lo, hi, lo_in, hi_in, structural=fixed, field=_field(name)))
    return rows
