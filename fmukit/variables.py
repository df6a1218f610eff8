"""One variable table per native FMU: it generates both ``modelDescription.xml`` and the C table
(``FKVariable[]`` of ``c/fmukit.h``) that the generic glue ``c/fmi2_glue.c`` works from, so names,
value references, units, start values and ranges cannot drift between the two."""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.etree import ElementTree as ET

TYPES = ("Real", "Integer", "String")
CAUSALITIES = ("input", "output", "parameter", "calculatedParameter", "local")  # the C glue serves no local

# unit -> SI base-unit exponents (FMI 2.0 section 2.2.2)
UNITS = {
    "V": dict(kg=1, m=2, s=-3, A=-1),
    "N.m": dict(kg=1, m=2, s=-2),
    "rad": dict(rad=1),
    "rad/s": dict(rad=1, s=-1),
    "rad2": dict(rad=2),
    "rad/s2": dict(rad=1, s=-2),
    "s": dict(s=1),
    "ohm": dict(kg=1, m=2, s=-3, A=-2),
    "N.m/A": dict(kg=1, m=2, s=-2, A=-1),
    "V.s/rad": dict(kg=1, m=2, s=-2, A=-1, rad=-1),
    "kg.m^2": dict(kg=1, m=2),
    "N.m.s/rad": dict(kg=1, m=2, s=-1, rad=-1),
    "kg": dict(kg=1),
    "m": dict(m=1),
    "m/s^2": dict(m=1, s=-2),
    "N.m/V": dict(s=1, A=1),
    "J": dict(kg=1, m=2, s=-2),
    # the controller's spellings (ihmpc_fmu.fmu.interface) and weights
    "kg.m2": dict(kg=1, m=2),
    "m/s2": dict(m=1, s=-2),
    "1/s": dict(s=-1),
    "1/s2": dict(s=-2),
    "1/rad2": dict(rad=-2),
    "1/V2": dict(kg=-2, m=-4, s=6, A=2),
    "V2": dict(kg=2, m=4, s=-6, A=-2),
    "rad2/s2": dict(rad=2, s=-2),
    "s2/rad2": dict(rad=-2, s=2),
    "1": {},  # dimensionless (ratios, scale factors, the weighted cost)
}


@dataclass(frozen=True)
class Var:
    """A model variable.  ``field``: its member in the model's C struct (default: ``name``).

    ``tunable``: a parameter that may be set in step mode too.  ``structural``: fixed when the FMU
    was built (declare it a ``calculatedParameter``: tools show it read-only with its built value as
    start; setting another value is an error).  ``discrete``: an output held between samples."""

    name: str
    type: str  # Real | Integer | String
    causality: str  # input | output | parameter | calculatedParameter
    start: float | int | str | None
    unit: str | None
    description: str
    lo: float = -math.inf
    hi: float = math.inf
    lo_incl: bool = False
    hi_incl: bool = False
    tunable: bool = False
    structural: bool = False
    field: str | None = None
    discrete: bool = False

    def __post_init__(self):
        if self.type not in TYPES:
            raise ValueError(f"variable {self.name!r}: type {self.type!r} not in {TYPES}")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"variable {self.name!r}: causality {self.causality!r} not in {CAUSALITIES}")
        if self.unit is not None and self.unit not in UNITS:
            raise ValueError(f"variable {self.name!r}: unit {self.unit!r} has no definition in fmukit.UNITS")

    @property
    def c_field(self) -> str:
        return self.field or self.name

    @property
    def variability(self) -> str:
        if self.causality in ("input", "output"):
            return "continuous" if self.type == "Real" and not self.discrete else "discrete"
        return "tunable" if self.tunable else "fixed"

    @property
    def initial(self) -> str | None:
        if self.causality == "calculatedParameter":  # with a start value: the built one, shown by tools
            return "calculated" if self.start is None else "approx"
        return {"output": "calculated", "parameter": "exact", "local": "calculated"}.get(self.causality)

    def range_text(self) -> str:
        left = "[" if self.lo_incl else "("
        right = "]" if self.hi_incl else ")"
        return f"{left}{self.lo:g}, {self.hi:g}{right}"


def check_table(variables) -> None:
    names = [v.name for v in variables]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"variables declared twice: {sorted(dup)}")


# ---------------------------------------------------------------- C table
def c_double(x: float) -> str:
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    if math.isnan(x):
        return "NAN"
    return repr(float(x))


def c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _c_unit(unit: str | None) -> str:
    return "-" if unit in (None, "1") else unit  # for messages: "-" for a dimensionless value


def variables_c(variables, *, prefix: str, struct: str, header: str, guid: str, member: str = "") -> str:
    """C source defining ``<prefix>_guid``, ``<prefix>_variables[]`` and ``<prefix>_n_variables``;
    each variable is the field ``member + field`` of ``struct``."""
    check_table(variables)
    if any(v.causality == "local" for v in variables):
        raise ValueError("the fmukit glue serves no local variables")
    typ = {"Real": "FK_REAL", "Integer": "FK_INTEGER", "String": "FK_STRING"}
    caus = {"input": "FK_INPUT", "output": "FK_OUTPUT", "parameter": "FK_PARAMETER",
            "calculatedParameter": "FK_CALCULATED"}
    var = {"continuous": "FK_CONTINUOUS", "discrete": "FK_DISCRETE", "fixed": "FK_FIXED", "tunable": "FK_TUNABLE"}
    lines = [
        "/* Generated by fmukit from the model's variable table: do not edit. */",
        "#include <math.h>",
        "#include <stddef.h>",
        f'#include "{header}"',
        "",
        f"const char {prefix}_guid[] = {c_string(guid)};",
        "",
        f"const FKVariable {prefix}_variables[] = {{",
    ]
    for i, v in enumerate(variables):
        if v.type == "String":
            start, start_s = "0.0", c_string(str(v.start or ""))
        else:
            start, start_s = c_double(float(v.start) if v.start is not None else 0.0), "NULL"
        lines.append(
            f'    /* {i:3d} */ {{"{v.name}", {typ[v.type]}, {caus[v.causality]}, {var[v.variability]}, '
            f"offsetof({struct}, {member}{v.c_field}), {start}, {start_s}, {c_double(v.lo)}, {c_double(v.hi)}, "
            f'{int(v.lo_incl)}, {int(v.hi_incl)}, {int(v.structural)}, "{_c_unit(v.unit)}"}},'
        )
    lines += ["};", f"const unsigned {prefix}_n_variables = {len(variables)};", ""]
    return "\n".join(lines)


def variables_h(variables, *, prefix: str, struct: str | None = None, defines: dict | None = None) -> str:
    """A header with ``<PREFIX>_N_VARIABLES`` (a constant for the model's static FKModel), one
    ``<PREFIX>_VR_<name>`` per variable, ``defines`` and, with ``struct``, a struct of one field per
    variable (double, int or char[FK_STRING_MAX]) for models whose fields are the table itself."""
    up = prefix.upper()
    lines = ["/* Generated by fmukit from the model's variable table: do not edit. */",
             f"#ifndef {up}_VARIABLES_H", f"#define {up}_VARIABLES_H", "", '#include "fmukit.h"', "",
             f"#define {up}_N_VARIABLES {len(variables)}u"]
    for i, v in enumerate(variables):
        lines.append(f"#define {up}_VR_{v.c_field} {i}u")
    for k, val in (defines or {}).items():
        lines.append(f"#define {k} {val}")
    if struct:
        ctype = {"Real": "double {}", "Integer": "int {}", "String": "char {}[FK_STRING_MAX]"}
        lines += ["", "typedef struct {"]
        lines += [f"    {ctype[v.type].format(v.c_field)}; /* {v.name} */" for v in variables]
        lines += [f"}} {struct};"]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- modelDescription.xml
def _fmt_start(v: Var) -> str:
    if v.type == "Integer":
        return str(int(v.start))
    if v.type == "String":
        return str(v.start)
    return repr(float(v.start))


LOG_CATEGORIES = {"logEvents": "initialization, reset; the model's warnings (always logged)",
                  "logStatusError": "errors (always logged)"}


def model_description(variables, *, identifier: str, guid: str, description: str, sources,
                      generation_tool: str, step_size: float, stop_time: float = 10.0,
                      can_get_and_set_state: bool = True, co_simulation: dict | None = None,
                      log_categories: dict | None = None, structural_note: str = "",
                      initial_dependencies: dict | None = None) -> str:
    """modelDescription.xml (FMI 2.0 co-simulation) for ``variables`` (value reference = index).

    ``co_simulation``: attributes of ``<CoSimulation>`` other than the defaults of a native FMU
    built by fmukit; ``log_categories``: name -> description (default :data:`LOG_CATEGORIES`);
    no ``sources``: no ``<SourceFiles>``; ``structural_note``: appended to a structural value's
    description, ``{name}`` replaced by its name (how to build another value); ``initial_dependencies``:
    initial unknown -> the names of the variables it depends on (a name not in it: on every input
    and parameter, no ``dependencies`` attribute)."""
    check_table(variables)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": identifier,
        "guid": guid,
        "description": description,
        "generationTool": generation_tool,
        "variableNamingConvention": "structured" if any("[" in v.name for v in variables) else "flat",
        "numberOfEventIndicators": "0",
    })
    state = "true" if can_get_and_set_state else "false"
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": identifier,
        "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true",  # a sampled model says false (co_simulation)
        "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "false",
        "canGetAndSetFMUstate": state,
        "canSerializeFMUstate": state,
        "providesDirectionalDerivative": "false",
        **(co_simulation or {}),
    })
    if sources:
        files = ET.SubElement(cs, "SourceFiles")
        for src in sources:
            ET.SubElement(files, "File", {"name": src})
    used = {v.unit for v in variables if v.unit}
    units = ET.SubElement(root, "UnitDefinitions")
    for name, exps in UNITS.items():
        if name in used:
            u = ET.SubElement(units, "Unit", {"name": name})
            ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in exps.items()})
    cats = ET.SubElement(root, "LogCategories")
    for name, text in (LOG_CATEGORIES if log_categories is None else log_categories).items():
        ET.SubElement(cats, "Category", {"name": name, "description": text})
    ET.SubElement(root, "DefaultExperiment",
                  {"startTime": "0.0", "stopTime": repr(float(stop_time)), "stepSize": repr(float(step_size))})
    mvs = ET.SubElement(root, "ModelVariables")
    for i, v in enumerate(variables):
        desc = v.description
        ranged = v.lo > -math.inf or v.hi < math.inf
        if (v.causality == "parameter" or v.structural) and v.type != "String" and ranged:
            desc += f"; allowed {v.range_text()}"
        if v.structural:
            desc += f"; structural: fixed when this FMU was built{structural_note.format(name=v.name)}"
        attrs = {"name": v.name, "valueReference": str(i), "description": desc, "causality": v.causality,
                 "variability": v.variability}
        if v.initial:
            attrs["initial"] = v.initial
        sv = ET.SubElement(mvs, "ScalarVariable", attrs)
        tattrs = {}
        if v.type == "Real" and v.unit:
            tattrs["unit"] = v.unit
        if v.start is not None:
            tattrs["start"] = _fmt_start(v)
        if v.type == "Integer" and v.lo > -math.inf:
            tattrs["min"] = str(int(v.lo))
        if v.type == "Integer" and v.hi < math.inf:
            tattrs["max"] = str(int(v.hi))
        ET.SubElement(sv, v.type, tattrs)
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    for i, v in enumerate(variables):
        if v.causality == "output":
            ET.SubElement(outs, "Unknown", {"index": str(i + 1), "dependencies": ""})
    init = ET.SubElement(ms, "InitialUnknowns")
    index = {v.name: i for i, v in enumerate(variables)}
    for i, v in enumerate(variables):
        if v.causality in ("output", "calculatedParameter"):
            attrs = {"index": str(i + 1)}
            if initial_dependencies is not None and v.name in initial_dependencies:
                attrs["dependencies"] = " ".join(str(index[n] + 1) for n in initial_dependencies[v.name])
            ET.SubElement(init, "Unknown", attrs)
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
