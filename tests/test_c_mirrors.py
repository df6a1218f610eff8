"""The C code's mirrors of Python definitions, checked against them (no compiler needed): the
controller's reporting constants (mode codes, the no-QP status, the slacks) in ihmpc_runtime.h
against ihmpc_fmu.outputs, and the struct layouts the ctypes bindings declare (the runtime's in
ihmpc_fmu/native/runtime.py, the master's step loop's in cosim/fastloop.py) against the C structs,
field by field: name, type and array length, in order."""

from __future__ import annotations

import ctypes as ct
import re
from pathlib import Path

import pytest

from cosim import fastloop
from ihmpc_fmu import outputs
from ihmpc_fmu.native import runtime

ROOT = Path(__file__).resolve().parents[1]
RUNTIME_H = ROOT / "ihmpc_fmu" / "native" / "c" / "ihmpc_runtime.h"
MASTER_LOOP_C = ROOT / "cosim" / "c" / "master_loop.c"

C_KINDS = {"double": "double", "int": "int", "int64_t": "int64", "unsigned int": "uint"}
CT_KINDS = {ct.c_double: "double", ct.c_int: "int", ct.c_int64: "int64", ct.c_uint: "uint"}


def _code(path: Path) -> str:
    text = re.sub(r"/\*.*?\*/", " ", path.read_text(), flags=re.S)
    return re.sub(r"//[^\n]*", " ", text)


def defines(path: Path) -> dict[str, int]:
    """The integer ``#define NAME value`` lines of a C file (parenthesized negatives included)."""
    found = {}
    for name, value in re.findall(r"^\s*#define\s+(\w+)\s+\(?(-?\d+)\)?\s*$", _code(path), flags=re.M):
        found[name] = int(value)
    return found


def c_structs(path: Path) -> dict[str, list[tuple[str, str, int]]]:
    """``typedef struct {...} name;`` of a C file -> [(field, kind, count)]: kind a C_KINDS value,
    "ptr" for any pointer (or function-pointer typedef), or a struct's name."""
    code = _code(path)
    consts = defines(path)
    fn_types = set(re.findall(r"typedef\s+\w[\w\s]*\(\s*\*\s*(\w+)\s*\)", code))
    structs: dict[str, list[tuple[str, str, int]]] = {}
    for body, name in re.findall(r"typedef\s+struct\s*\w*\s*\{(.*?)\}\s*(\w+)\s*;", code, flags=re.S):
        fields = []
        body = "\n".join(ln for ln in body.splitlines() if not ln.strip().startswith("#"))
        for decl in filter(None, (d.strip() for d in body.split(";"))):
            decl = re.sub(r"\b(const|volatile)\b", " ", decl).strip()
            m = re.match(r"((?:unsigned\s+)?\w+)\s*(.*)$", decl, flags=re.S)
            base, rest = " ".join(m.group(1).split()), m.group(2)
            for d in rest.split(","):
                dm = re.match(r"\s*(\**)\s*(\w+)\s*(?:\[(.+)\])?\s*$", d)
                assert dm, f"{path.name}: cannot read {decl!r} in {name}"
                star, field, size = dm.groups()
                count = eval(size, {}, dict(consts)) if size else 1  # e.g. IHMPC_MAX_DELAY + 1
                kind = "ptr" if star or base in fn_types or base == "void" else C_KINDS.get(base, base)
                fields.append((field, kind, count))
        structs[name] = fields
    return structs


def ctypes_fields(cls) -> list[tuple[str, str, int]]:
    out = []
    for name, typ in cls._fields_:
        count = 1
        if issubclass(typ, ct.Array):
            typ, count = typ._type_, typ._length_
        if typ in CT_KINDS:
            kind = CT_KINDS[typ]
        elif issubclass(typ, ct.Structure):
            kind = typ.__name__
        else:
            assert typ is ct.c_void_p or issubclass(typ, ct._Pointer), f"{cls.__name__}.{name}: {typ}"
            kind = "ptr"
        out.append((name.rstrip("_"), kind, count))  # in_: `in` is a Python keyword
    return out


@pytest.mark.parametrize("c_name, binding, renames", [
    ("ihmpc_settings", runtime.Settings, {}),
    ("ihmpc_output", runtime.Output, {}),
    ("ihmpc_state", runtime.State, {"ihmpc_output": "Output"}),
])
def test_the_runtime_binding_mirrors_the_c_structs(c_name, binding, renames):
    c = [(f, renames.get(k, k), n) for f, k, n in c_structs(RUNTIME_H)[c_name]]
    assert ctypes_fields(binding) == c


@pytest.mark.parametrize("c_name, binding", [("ml_group", fastloop._Group), ("ml_unit", fastloop._Unit),
                                             ("ml_plan", fastloop._Plan)])
def test_the_step_loop_binding_mirrors_the_c_structs(c_name, binding):
    assert ctypes_fields(binding) == c_structs(MASTER_LOOP_C)[c_name]


def test_the_runtime_sizes_and_loop_codes_match():
    d = defines(RUNTIME_H)
    assert (runtime.MAX_NX, runtime.MAX_NC, runtime.MAX_DELAY) == (d["IHMPC_MAX_NX"], d["IHMPC_MAX_NC"],
                                                                   d["IHMPC_MAX_DELAY"])
    enums = dict((k, int(v)) for k, v in re.findall(r"\b(ML_\w+)\s*=\s*(\d+)", _code(MASTER_LOOP_C)))
    assert enums == {k: getattr(fastloop, k) for k in enums} and len(enums) == 7


def test_the_reporting_constants_match_the_python_definition():
    d = defines(RUNTIME_H)
    assert (d["IHMPC_SWING_UP"], d["IHMPC_BALANCE"], d["IHMPC_FAULT"]) == (outputs.SWING_UP, outputs.BALANCE,
                                                                           outputs.FAULT)
    assert d["IHMPC_QP_NOT_RUN"] == outputs.QP_NOT_RUN
    slacks = {f: n for f, _k, n in c_structs(RUNTIME_H)["ihmpc_output"] if f.startswith("delta_")}
    groups = [f for f, n in slacks.items() for _ in range(n)]  # delta_y, delta_y, delta_un, delta_un, delta_i
    assert len(groups) == len(outputs.SLACK_NAMES) == 5
    assert all(name.startswith(g) for name, g in zip(outputs.SLACK_NAMES, groups, strict=True))


def test_the_reader_sees_what_it_must():
    """The parser on a sample: pointers, arrays sized by expressions, comma lists, qualifiers."""
    structs = c_structs(MASTER_LOOP_C)
    assert ("stop", "ptr", 1) in structs["ml_plan"] and ("do_step", "ptr", 1) in structs["ml_unit"]
    state = c_structs(RUNTIME_H)["ihmpc_state"]
    assert ("sent", "double", defines(RUNTIME_H)["IHMPC_MAX_DELAY"] + 1) in state
    assert ("catches", "int", 1) in state and ("last", "ihmpc_output", 1) in state
