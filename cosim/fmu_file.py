"""An FMU file before it runs: its model description, its extraction for a run, its binaries checked."""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
import zipfile
from pathlib import Path

from .errors import UserError


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text or type(e).__name__


def check_fmu_file(path: Path, who: str) -> None:
    """A UserError (``who`` its prefix) unless ``path`` is a file and a zip archive."""
    if not path.is_file():
        raise UserError(f"{who}FMU not found: {path}")
    if not zipfile.is_zipfile(path):
        raise UserError(f"{who}{path} is not an FMU (not a zip archive)")


def read_fmu_description(path: str | Path, instance: str = "", unzipped: str | Path | None = None):
    """fmpy's ModelDescription of ``path`` (read from its extracted folder ``unzipped`` if given); a
    missing or corrupt file is a :class:`UserError`."""
    from fmpy import read_model_description

    path = Path(path)
    who = f"{instance}: " if instance else ""
    if unzipped is None:  # extract_for_run checked the file
        check_fmu_file(path, who)
    try:
        md = read_model_description(str(unzipped or path), validate=False)
    except Exception as e:  # noqa: BLE001 - fmpy raises many kinds; all mean "bad FMU"
        raise UserError(f"{who}{path} is not a valid FMU: {_one_line(e)}") from None
    if md.fmiVersion != "2.0":
        raise UserError(f"{who}{path} is an FMI {md.fmiVersion} FMU; only FMI 2.0 is supported")
    if md.coSimulation is None:
        raise UserError(f"{who}{path} does not support co-simulation")
    return md


def scratch_dir() -> str | None:
    """Where runs extract their FMUs: ``$COSIM_TMPDIR``, else ``/dev/shm`` when it is a writable RAM
    file system that may hold programs (creating and removing a folder there costs microseconds, on
    a disk's file system milliseconds), else the system's temporary folder (None)."""
    env = os.environ.get("COSIM_TMPDIR")
    if env:
        return env
    shm = "/dev/shm"
    try:
        ok = os.path.isdir(shm) and os.access(shm, os.W_OK | os.X_OK) and not (
            os.statvfs(shm).f_flag & getattr(os, "ST_NOEXEC", 0))
    except OSError:
        ok = False
    return shm if ok else None


def extract_for_run(path: Path, instance: str) -> str:
    """A temporary folder (in :func:`scratch_dir`) with what running ``path`` needs: modelDescription.xml,
    this platform's binaries and the resources (not the sources or documentation)."""
    from fmpy import extract, platform

    check_fmu_file(path, f"{instance}: ")
    wanted = ("modelDescription.xml", f"binaries/{platform}/", "resources/")
    try:
        folder = tempfile.mkdtemp(prefix="cosim-fmu-", dir=scratch_dir())
    except OSError as e:
        raise UserError(f"{instance}: cannot create a folder to extract {path} into: {e.strerror or e}") from None
    try:
        return extract(str(path), unzipdir=folder, include=lambda name: name.startswith(wanted))
    except Exception as e:  # noqa: BLE001
        shutil.rmtree(folder, ignore_errors=True)
        raise UserError(f"{instance}: cannot extract {path}: {_one_line(e)}") from None


def truncated_elf(path: Path) -> str:
    """Why the ELF file ``path`` is incomplete ("" if it is complete or not ELF).

    The loader maps each PT_LOAD segment from the file; a segment that reaches past the end of a
    truncated file is mapped all the same and the first access to it is SIGBUS, so the headers,
    the program header table and every loaded segment must lie within the file."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(64)
        if head[:4] != b"\x7fELF":
            return ""
        if len(head) < 52 or head[4] not in (1, 2) or head[5] not in (1, 2):
            return f"its ELF header is incomplete or invalid ({size} bytes)"
        wide, order = head[4] == 2, "<" if head[5] == 1 else ">"
        if wide and len(head) < 64:
            return f"its ELF header is incomplete ({size} bytes)"
        fields = struct.unpack_from(order + ("QQQIHHHHHH" if wide else "IIIIHHHHHH"), head, 24)
        phoff, shoff, phentsize, phnum, shentsize, shnum = (fields[1], fields[2], *fields[5:9])
        if phoff + phnum * phentsize > size:
            return f"its program header table ends at byte {phoff + phnum * phentsize}, the file has {size} bytes"
        f.seek(phoff)
        table = f.read(phnum * phentsize)
    for i in range(phnum):
        if wide:
            p_type, _flags, p_offset, _va, _pa, p_filesz = struct.unpack_from(order + "IIQQQQ", table, i * phentsize)
        else:
            p_type, p_offset, _va, _pa, p_filesz = struct.unpack_from(order + "IIIII", table, i * phentsize)
        if p_type == 1 and p_offset + p_filesz > size:  # PT_LOAD
            return f"its loadable segment {i} ends at byte {p_offset + p_filesz}, the file has {size} bytes"
    if shoff + shnum * shentsize > size:
        return f"its section header table ends at byte {shoff + shnum * shentsize}, the file has {size} bytes"
    return ""


def check_binaries(unzipped: str | Path, fmu: Path, instance: str) -> None:
    """UserError naming a truncated shared library among the FMU's binaries for this platform."""
    from fmpy import platform

    folder = Path(unzipped) / "binaries" / platform
    for lib in sorted(folder.glob("*")) if folder.is_dir() else ():
        reason = truncated_elf(lib) if lib.is_file() else ""
        if reason:
            rel = lib.relative_to(unzipped).as_posix()
            raise UserError(f"{instance}: cannot load {fmu}: {rel} is truncated or damaged: {reason}")
