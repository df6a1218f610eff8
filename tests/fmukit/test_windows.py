"""The native FMUs on Windows, tested here without a Windows machine: both carry
``binaries/win64/<modelIdentifier>.dll`` cross-compiled with MinGW-w64 beside their linux64 binary,
the DLLs import Windows' own libraries only, and the C host of the closed loop
(tests/c_host/loop_host.c), cross-compiled the same way, runs them under Wine to the same trajectory
as its linux64 build on the linux64 binaries.

Skipped, naming what is missing, where MinGW-w64 or Wine is not installed (.ci/run installs them)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path, PureWindowsPath

import numpy as np
import pytest
from fmi_host import unzip
from fmpy import read_model_description
from support import C_HOST

from fmukit import build as kit
from ihmpc_fmu.native.fmu import build_native_fmu
from plant_fmu.build import VR as PVR
from plant_fmu.build import build_fmu as build_plant

pytestmark = [pytest.mark.wine, pytest.mark.fmu]  # builds the FMUs for win64 and runs them under Wine

HOST_SRC = C_HOST / "loop_host.c"
OBJDUMP = "x86_64-w64-mingw32-objdump"
STEPS = 5000  # 10 s at the 2 ms step
# what a DLL may import: Windows' own libraries (msvcrt.dll is the system C runtime MinGW-w64 targets)
WINDOWS_DLLS = {"kernel32.dll", "msvcrt.dll", "ntdll.dll", "user32.dll", "advapi32.dll", "ws2_32.dll"}
FMI_EXPORTS = {"fmi2Instantiate", "fmi2DoStep", "fmi2GetReal", "fmi2SetReal", "fmi2FreeInstance"}


def _wine() -> str | None:
    for name in ("/usr/lib/wine/wine64", "wine64", "wine"):
        if found := shutil.which(name):
            return found
    return None


def _missing() -> list[str]:
    need = [(f"{kit.WIN64.compiler} (gcc-mingw-w64-x86-64)", kit.WIN64.available()),
            (f"{OBJDUMP} (binutils-mingw-w64-x86-64)", shutil.which(OBJDUMP) is not None),
            ("wine64 (Debian's wine64)", _wine() is not None)]
    return [what for what, found in need if not found]


MISSING = _missing() if sys.platform.startswith("linux") else ["a Linux machine"]
REQUIRED = os.environ.get("COSIM_REQUIRE_WIN64") == "1"  # .ci/run, where it could install the tools
needs_windows_tools = pytest.mark.skipif(bool(MISSING) and not REQUIRED,
                                         reason=f"the Windows test needs {', '.join(MISSING)}; README: Platforms")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """name -> (FMU file, unzipped folder) of both native FMUs built for linux64 and win64."""
    assert not MISSING, f"COSIM_REQUIRE_WIN64=1, but {', '.join(MISSING)} missing"
    out = tmp_path_factory.mktemp("win64_fmus")
    platforms = ["linux64", "win64"]
    paths = {"plant": build_plant(out, platforms), "controller": build_native_fmu(out, platforms=platforms)}
    return {name: (path, unzip(path, out / name)) for name, path in paths.items()}


def _host_args(fmus, library, uri) -> list[str]:
    """loop_host's arguments: each FMU's library and resources (as ``library``/``uri`` of its folder
    give them), the value references, 10 s, alpha0 = 0.05 rad and the controller in balance mode."""
    pdir, cdir = fmus["plant"][1], fmus["controller"][1]
    pmd, cmd = read_model_description(str(pdir)), read_model_description(str(cdir))
    cvr = {v.name: v.valueReference for v in cmd.modelVariables}
    vrs = [PVR["Vm"], PVR["theta"], PVR["alpha"], cvr["theta"], cvr["alpha"], cvr["theta_ref"], cvr["Vm"],
           cvr["mode"]]
    return [library(pdir, "RotaryPendulum"), pmd.guid, uri(pdir / "resources"),
            library(cdir, "IHMPCController"), cmd.guid, uri(cdir / "resources"), ",".join(map(str, vrs)),
            str(STEPS), f"P:{PVR['alpha0']}=0.05", f"CI:{cvr['start_mode']}=1"]


def _windows_path(path: Path) -> str:
    """Wine's name of a path of this machine (its drive Z: is the root folder)."""
    return str(PureWindowsPath("Z:/", *path.resolve().parts[1:]))


def _compile_host(cc: str, exe: Path, *extra: str) -> None:
    r = subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", *extra, "-I",
                        str(kit.fmi_header_dir()), "-o", str(exe), str(HOST_SRC)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def _rows(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()] for line in stdout.splitlines() if line.strip()])


@pytest.fixture(scope="module")
def loops(fmus, tmp_path_factory):
    """(linux64 rows, win64-under-Wine rows) of loop_host: "t theta alpha Vm mode" per step."""
    d = tmp_path_factory.mktemp("win64_host")
    _compile_host(kit.find_compiler(), d / "loop_host", "-D_POSIX_C_SOURCE=200809L", "-ldl")
    _compile_host(kit.WIN64.find_compiler(), d / "loop_host.exe", "-static")
    linux = subprocess.run([str(d / "loop_host"), *_host_args(
        fmus, lambda folder, ident: str(folder / "binaries" / "linux64" / f"{ident}.so"), Path.as_uri)],
        capture_output=True, text=True, timeout=60)
    assert linux.returncode == 0, linux.stdout[-500:] + linux.stderr
    # headless, quiet, in a prefix of its own; no Mono or Gecko is offered when it is created
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(WINEPREFIX=str(d / "wineprefix"), WINEDEBUG="-all", WINEDLLOVERRIDES="mscoree,mshtml=")
    args = _host_args(fmus, lambda folder, ident: _windows_path(folder / "binaries" / "win64" / f"{ident}.dll"),
                      lambda folder: PureWindowsPath(_windows_path(folder)).as_uri())
    try:
        wine = subprocess.run([_wine(), str(d / "loop_host.exe"), *args], capture_output=True, text=True, env=env,
                              timeout=300)
    finally:
        server = shutil.which("wineserver") or shutil.which("/usr/lib/wine/wineserver64")
        if server:  # end the Wine server this prefix started
            subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60)
    assert wine.returncode == 0, wine.stdout[-500:] + wine.stderr[-2000:]
    return _rows(linux.stdout), _rows(wine.stdout)


@needs_windows_tools
def test_both_native_fmus_carry_linux64_and_win64_binaries_and_validate(fmus):
    from fmpy.validation import validate_fmu

    for path, _folder in fmus.values():
        ident = read_model_description(str(path)).coSimulation.modelIdentifier
        names = set(zipfile.ZipFile(path).namelist())
        assert {f"binaries/linux64/{ident}.so", f"binaries/win64/{ident}.dll"} <= names
        assert validate_fmu(str(path)) == []


@needs_windows_tools
def test_the_dlls_import_windows_system_libraries_only(fmus):
    """The compiler runtime (libgcc, winpthread) is linked in: no libgcc_s_seh-1.dll or
    libwinpthread-1.dll to ship beside the FMU."""
    for _path, folder in fmus.values():
        (dll,) = (folder / "binaries" / "win64").glob("*.dll")
        dump = subprocess.run([OBJDUMP, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
        imports = {line.split("DLL Name:")[1].strip().lower() for line in dump.splitlines() if "DLL Name:" in line}
        assert imports and imports <= WINDOWS_DLLS, imports
        exports = {line.split()[-1] for line in dump.splitlines() if line.strip().startswith("[")}
        assert FMI_EXPORTS <= exports


@needs_windows_tools
def test_closed_loop_under_wine_equals_the_linux64_run(loops):
    """10 s from alpha = 0.05 rad: the plant's angles within 1e-12 rad and the controller's Vm within
    1e-9 V of the linux64 run (both use -ffp-contract=off; only libm may differ), the same modes."""
    linux, wine = loops
    assert linux.shape == wine.shape == (STEPS, 5)
    assert np.array_equal(linux[:, 0], wine[:, 0])
    assert np.max(np.abs(wine[:, 1:3] - linux[:, 1:3])) <= 1e-12
    assert np.max(np.abs(wine[:, 3] - linux[:, 3])) <= 1e-9
    assert np.array_equal(wine[:, 4], linux[:, 4]) and set(wine[:, 4].astype(int).tolist()) == {1}
    assert np.max(np.abs(wine[STEPS // 2:, 2])) < np.radians(3)  # balanced after 5 s


def test_cosim_build_without_mingw_builds_this_machines_binary_and_says_so(monkeypatch, capsys):
    """An install that found no MinGW-w64 built this machine's binaries only: `cosim build` packs those
    and says so; asking for win64 is an error naming the packages and the reinstall."""
    from cosim import fmus
    from cosim.errors import UserError
    from fmukit import installed

    monkeypatch.setattr(installed, "platforms", lambda: [kit.host_target().name])
    assert fmus.build_platforms(None) == [kit.host_target().name]
    assert "the install built no win64 binaries" in capsys.readouterr().err
    with pytest.raises(UserError, match="--platform: no win64 binary of RotaryPendulum was built at install .*"
                                        "gcc-mingw-w64-x86-64"):
        fmus.build_platforms(["win64"])
    with pytest.raises(UserError, match="unknown platform 'win32'"):
        fmus.build_platforms(["win32"])
