"""The start-value table a native FMU reads from ``resources/`` at instantiation (``FKModel.start_file``
of ``c/fmukit.h``): its GUID and the start value of every variable, in table order, with each name and
type so the binary can tell a table that is not its own.  One compiled binary then serves every
variant of a variable table that differs in start values only (a structural parameter's value is its
start value).

Layout (little-endian): ``FKSTART1``, u32 number of variables, u16 length + GUID (UTF-8), then per
variable u8 type (0 Real, 1 Integer, 2 String), u16 length + name and the start value: an 8-byte IEEE
double (Real, Integer) or u16 length + UTF-8 bytes (String)."""

from __future__ import annotations

import struct

from .variables import TYPES, Var, check_table

MAGIC = b"FKSTART1"
STRING_MAX = 64  # FK_STRING_MAX of c/fmukit.h: a String's bytes, NUL included
GUID_MAX = 64  # STATE_GUID_MAX of c/fmi2_glue.c, NUL included


def _text(s: str, what: str, limit: int = 0xFFFF) -> bytes:
    b = s.encode()
    if len(b) >= limit:
        raise ValueError(f"{what} {s!r} is {len(b)} bytes; at most {limit - 1} fit")
    return struct.pack("<H", len(b)) + b


def start_data(variables: list[Var], guid: str) -> bytes:
    """The start file of ``variables`` for the FMU with ``guid``."""
    check_table(variables)
    out = [MAGIC, struct.pack("<I", len(variables)), _text(guid, "GUID", GUID_MAX)]
    for v in variables:
        out += [struct.pack("<B", TYPES.index(v.type)), _text(v.name, "variable name")]
        if v.type == "String":
            out.append(_text(str(v.start or ""), f"start value of {v.name!r}", STRING_MAX))
        else:
            out.append(struct.pack("<d", float(v.start) if v.start is not None else 0.0))
    return b"".join(out)


def read_start_data(data: bytes) -> tuple[str, list[tuple[str, str, float | str]]]:
    """(GUID, [(name, type, start)]) of a start file; ValueError if it is not one."""
    if data[:8] != MAGIC:
        raise ValueError("not a start-value table (no FKSTART1 header)")
    pos = 8

    def take(fmt):
        nonlocal pos
        vals = struct.unpack_from(fmt, data, pos)
        pos += struct.calcsize(fmt)
        return vals[0]

    def text():
        nonlocal pos
        n = take("<H")
        pos += n
        return data[pos - n:pos].decode()

    n = take("<I")
    guid = text()
    rows = []
    for _ in range(n):
        typ = TYPES[take("<B")]
        name = text()
        rows.append((name, typ, text() if typ == "String" else take("<d")))
    if pos != len(data):
        raise ValueError("trailing bytes after the table")
    return guid, rows


def same_but_starts(a: list[Var], b: list[Var]) -> str:
    """"" when tables ``a`` and ``b`` differ in start values only (one binary serves both), else the
    first difference."""
    if len(a) != len(b):
        return f"{len(a)} variables against {len(b)}"
    for x, y in zip(a, b, strict=True):
        fields = ("name", "type", "causality", "variability", "c_field", "lo", "hi", "lo_incl", "hi_incl",
                  "structural", "unit")
        for f in fields:
            if getattr(x, f) != getattr(y, f):
                return f"variable {x.name!r}: {f} {getattr(x, f)!r} against {getattr(y, f)!r}"
    return ""
