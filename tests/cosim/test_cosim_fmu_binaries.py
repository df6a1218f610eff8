"""cosim.fmu checks an FMU's shared libraries before loading them: a truncated one is a one-line
error naming the file, never SIGBUS in the master, `cosim emulate` or a sweep worker."""

from __future__ import annotations

import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

LOAD = """
import sys
from cosim.errors import UserError
from cosim.fmu import FMUComponent
try:
    FMUComponent(sys.argv[1], "unit")
except UserError as e:
    print(f"error: {e}")
    sys.exit(2)
print("loaded")
"""


def _cut(data: bytes, keep) -> int:
    """Bytes kept: a fraction of the file, or into a header table wherever the linker put it ("phdr":
    the program headers, after the ELF header; "shdr": the section headers, after every segment)."""
    if keep in ("phdr", "shdr"):
        return struct.unpack_from("<Q", data, 0x20 if keep == "phdr" else 0x28)[0] + 1
    return int(len(data) * keep)


def _with_truncated(fmu: Path, member: str, keep, out: Path) -> Path:
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for name in src.namelist():
            data = src.read(name)
            dst.writestr(name, data[: _cut(data, keep)] if name == member else data)
    return out


def _load(fmu: Path):
    return subprocess.run([sys.executable, "-c", LOAD, str(fmu)], capture_output=True, text=True, timeout=120)


def test_complete_and_non_elf_files_pass(plant_fmu, tmp_path):
    from cosim.fmu_file import truncated_elf

    with zipfile.ZipFile(plant_fmu) as z:
        z.extractall(tmp_path)
    assert truncated_elf(tmp_path / "binaries" / "linux64" / "RotaryPendulum.so") == ""
    assert truncated_elf(tmp_path / "modelDescription.xml") == ""


@pytest.mark.parametrize("keep, words", [(0.6, "its loadable segment 2 ends at byte"),
                                          ("shdr", "its section header table ends at byte"),
                                          ("phdr", "its program header table ends at byte"),
                                          (0.0005, "its ELF header is incomplete")])
def test_truncated_library_is_named_in_one_line(plant_fmu, tmp_path, keep, words):
    member = "binaries/linux64/RotaryPendulum.so"
    bad = _with_truncated(plant_fmu, member, keep, tmp_path / "RotaryPendulum.fmu")
    res = _load(bad)
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])  # not -7 (SIGBUS)
    (line,) = res.stdout.splitlines()
    assert line.startswith(f"error: unit: cannot load {bad}: {member} is truncated or damaged: "), line
    assert words in line, line


def test_truncated_library_behind_the_controller_shim_is_named(controller_fmu, tmp_path):
    member = "binaries/linux64/IHMPCControllerPy_pythonfmu.so"
    bad = _with_truncated(controller_fmu, member, 0.5, tmp_path / "IHMPCControllerPy.fmu")
    res = _load(bad)
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert f"{member} is truncated or damaged: its " in res.stdout, res.stdout


def test_the_complete_fmu_loads(plant_fmu, tmp_path):
    res = _load(shutil.copy(plant_fmu, tmp_path / "RotaryPendulum.fmu"))
    assert (res.returncode, res.stdout.strip()) == (0, "loaded"), res.stderr[-2000:]
