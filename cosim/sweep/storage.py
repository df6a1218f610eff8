"""The files of a sweep folder: ``sweep.csv`` (one row per point), ``points/<id>.json`` (one
record per finished point: what a rerun skips) and ``sweep.json`` (the settings and counts)."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

from .. import scenario as scenario_mod
from ..errors import UserError
from ..metrics import INTEGER_METRICS, METRICS, TIMING
from .spec import Point


def columns(param_names: list[str], has_sample: bool) -> list[str]:
    return ["point", *param_names, *(["sample"] if has_sample else []), *METRICS, *TIMING, "error"]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v + 0.0) if math.isfinite(v) else ""  # the shortest round trip; + 0.0: never -0
    return str(v)


def _row(point: Point, rec: dict, names: list[str], has_sample: bool) -> list[str]:
    m = rec.get("metrics", {})
    cells = [str(point.index), *[_cell(point.params[n]) for n in names]]
    if has_sample:
        cells.append(_cell(point.sample))
    cells += [_cell(m.get(c)) for c in (*METRICS, *TIMING)]
    cells.append(rec.get("error") or "")
    return cells


def _named(e: OSError, path: Path) -> OSError:
    """``e`` naming ``path`` (a failed write names no file): what the CLI's one error line shows."""
    return e if e.filename else OSError(e.errno, e.strerror or str(e), str(path))


def _atomic_write(path: Path, write) -> None:
    """``write(file)`` into ``path``'s ``.part``, then in its place; on a failure (a full disk) the ``.part``
    is removed, the old ``path`` kept, and the OSError names ``path``."""
    part = path.with_name(path.name + f".{os.getpid()}.part")
    try:
        with open(part, "w", newline="") as f:
            write(f)
        os.replace(part, path)
    except OSError as e:
        part.unlink(missing_ok=True)
        raise _named(e, path) from None


def write_json(path: Path, data) -> None:
    """Atomic (a complete file or the old one), safe for several processes writing at once."""
    text = json.dumps(data, indent=1, allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text))


MAX_RECORD_BYTES = 16 << 20  # a point's record is a few kB: a larger file is not one


def _read_json(path: Path):
    """The JSON value of ``path``, or raise :class:`ValueError` saying why it is not readable."""
    try:
        if not path.is_file():  # a FIFO would block the read
            raise ValueError("not a regular file")
        if path.stat().st_size > MAX_RECORD_BYTES:
            raise ValueError(f"larger than {MAX_RECORD_BYTES >> 20} MB")
        return json.loads(path.read_bytes())
    except OSError as e:
        raise ValueError(e.strerror or str(e)) from None
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"not complete JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None


def json_kind(value) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number")


def check_same_settings(manifest_path: Path, identity: dict) -> None:
    """A folder holding a sweep of other settings is refused (UserError); so is one whose
    ``sweep.json`` cannot say which settings its finished points ran with."""
    if not manifest_path.exists() and not manifest_path.is_symlink():
        return
    try:
        if manifest_path.is_dir():
            raise ValueError("a folder")
        manifest = _read_json(manifest_path)
        if not isinstance(manifest, dict):
            raise ValueError(f"{json_kind(manifest)}, not an object")
        old = manifest.get("identity")
        if not isinstance(old, dict):
            raise ValueError(f"its 'identity' is {json_kind(old)}, not an object" if "identity" in manifest
                             else "it has no 'identity'")
    except ValueError as e:
        points = manifest_path.parent / "points"
        if manifest_path.is_dir() or (points.is_dir() and any(points.glob("*.json"))):
            raise UserError(f"{manifest_path} is not a sweep's settings file ({e}), so the settings of the points "
                            f"recorded in {points}/ are unknown: use another --out folder, or delete that "
                            "one") from None
        print(f"cosim sweep: note: {manifest_path} is not a sweep's settings file ({e}) and no point is recorded "
              "beside it; it is rewritten", file=sys.stderr)
        return
    if old != identity:
        diff = sorted(k for k in identity if old.get(k) != identity[k])
        raise UserError(f"{manifest_path.parent} holds a sweep with other settings ({', '.join(diff) or 'identity'} "
                        "differ); use another --out folder or delete that one")


def _is_metric(v) -> bool:
    """A metric as a sweep writes it: a finite number (flags such as ``completed`` are 0/1), or null
    (none: ``fall_time`` of a run that did not fall).  JSON's ``true``, ``NaN`` and ``1e999`` are not."""
    return v is None or (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v))


def _json_text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else json_kind(v)


def point_record_problem(id_: str, rec: dict) -> str | None:
    """Why ``rec`` (the object of ``points/<id_>.json``) is not a sweep point's record, or None."""
    m = rec.get("metrics")
    if not isinstance(m, dict):
        return f"its 'metrics' is {json_kind(m)}, not an object"
    bad = [c for c in (*METRICS, *TIMING) if not _is_metric(m.get(c))]
    if bad:
        return f"its metric '{bad[0]}' is {_json_text(m[bad[0]])}, not a finite number"
    if not isinstance(rec.get("error"), str | None):
        return f"its 'error' is {json_kind(rec['error'])}, not a string"
    return None


MAX_NOTES = 10  # one line per bad record, then one for the rest


def load_finished(folder: Path, keys: dict[str, str], retry_failed: bool = False, *,
                  check: Callable[[str, dict], str | None] = point_record_problem,
                  label: str = "cosim sweep", what: str = "point") -> dict[str, dict]:
    """id -> record of ``folder/<id>.json`` for the ids of ``keys`` (id -> key) whose record has that
    key (same settings) and ran: not one that could not run (``infra``), and with ``retry_failed``
    not one recorded with an ``error``.  A file that is not such a record (unreadable, not complete
    JSON, not an object, or an object of the wrong shape: ``check(id, record)`` says why) is not
    done: one line on stderr names it, and its ``what`` is rerun (the new record replaces it).  A
    folder in its place is refused (UserError)."""
    records: dict[str, dict] = {}
    notes: list[str] = []
    for id_, key in keys.items():
        f = folder / f"{id_}.json"
        if f.is_dir() and not f.is_symlink():
            raise UserError(f"{f} is a folder, not a {what}'s record: remove it (its {what} is then rerun)")
        if not f.exists():
            continue
        try:
            rec = _read_json(f)
            problem = check(id_, rec) if isinstance(rec, dict) else f"{json_kind(rec)}, not an object"
            if problem is not None:
                raise ValueError(problem)
        except ValueError as e:
            notes.append(f"{f} is not a {what}'s record ({e})")
            continue
        # another key: a record of other settings (the domain study's ids do not change with them)
        if rec.get("key") == key and not rec.get("infra") and not (retry_failed and rec.get("error")):
            records[id_] = rec
    for n in notes[:MAX_NOTES]:
        print(f"{label}: note: {n}; its {what} is rerun", file=sys.stderr)
    if len(notes) > MAX_NOTES:
        print(f"{label}: note: {len(notes) - MAX_NOTES} more files in {folder}/ are not {what} records: their "
              f"{what}s are rerun", file=sys.stderr)
    return records


def finished_records(out: Path, points: list[Point], retry_failed: bool = False) -> dict[str, dict]:
    """point id -> record of the points already done in ``out`` (resume): :func:`load_finished` of
    ``out/points``."""
    return load_finished(out / "points", {p.id: p.key for p in points}, retry_failed)


class SweepTable:
    """``sweep.csv`` of ``points`` (parameters ``names``): appended to as points finish, rewritten
    in point order (atomically) by :meth:`write_all`."""

    def __init__(self, path: Path, points: list[Point], names: list[str], has_sample: bool):
        self.path, self.points, self.names, self.has_sample = path, points, names, has_sample
        self.header = columns(names, has_sample)

    def write_all(self, records: dict[str, dict]) -> None:
        def write(f):
            w = csv.writer(f)
            w.writerow(self.header)
            for p in self.points:
                if p.id in records:
                    w.writerow(_row(p, records[p.id], self.names, self.has_sample))
        _atomic_write(self.path, write)

    def append(self, point: Point, rec: dict) -> None:
        try:
            with open(self.path, "a", newline="") as f:
                csv.writer(f).writerow(_row(point, rec, self.names, self.has_sample))
        except OSError as e:  # the rewrite at the end (write_all) replaces a partial row
            raise _named(e, self.path) from None


def read_sweep_csv(path: str | Path) -> list[dict]:
    """``sweep.csv`` as a list of dicts; numbers parsed (empty cells are None)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out = {}
            for k, v in r.items():
                if k == "error":
                    out[k] = v or None
                elif v == "":
                    out[k] = None
                else:
                    pv = scenario_mod.parse_value(v)
                    out[k] = int(pv) if k in INTEGER_METRICS and isinstance(pv, float) else pv
            rows.append(out)
    return rows
