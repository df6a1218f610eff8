"""Build IHMPCControllerPy.fmu with pythonfmu: ``python -m ihmpc_fmu.fmu.build [--out DIR]``.

The FMU carries the project's own packages (``ihmpc_fmu``, ``plant_fmu``) in its resources,
so it runs from any folder with only the third-party packages (numpy, scipy, piqp) installed.
On Linux, ``binaries/linux64/IHMPCControllerPy.so`` is a small C shim (``shim.c``) in front of
pythonfmu's binary (renamed ``IHMPCControllerPy_pythonfmu.so``): it turns pythonfmu's fmi2Fatal on
a Python exception into fmi2Error without crashing the host, and loads the build machine's
Python (``resources/python_runtime.txt``) into C/C++ hosts.  ``binaries/win64`` is pythonfmu's
binary as shipped, without the shim.
The build runs in a child process: pythonfmu imports the slave while building, and a process
that has built a Python FMU should not load it (DESIGN.md section 6).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PACKAGES = ("ihmpc_fmu", "plant_fmu")
FMU_NAME = "IHMPCControllerPy.fmu"
MODEL_IDENTIFIER = "IHMPCControllerPy"
SHIM_SOURCE = HERE / "shim.c"
INNER_LIBRARY = f"{MODEL_IDENTIFIER}_pythonfmu.so"  # pythonfmu's binary, behind the shim
SHIM_CFLAGS = ("-O2", "-fPIC", "-shared", "-pthread")
SOURCES_NOTE = f"""\
shim.c is the source of binaries/linux64/{MODEL_IDENTIFIER}.so, a forwarding shim in front of
pythonfmu's binary binaries/linux64/{INNER_LIBRARY} (see the comment at the top of shim.c).
It is not the model: the controller is Python code in resources/, run by pythonfmu.

Rebuild: cc {" ".join(SHIM_CFLAGS)} -I. -o {MODEL_IDENTIFIER}.so shim.c -ldl
(the FMI 2.0 headers and shim_guid.h, the GUID of modelDescription.xml, are in this folder).
binaries/win64 is pythonfmu's DLL without a shim.
"""


class BuildError(RuntimeError):
    """The FMU could not be built; the message says why."""


def _copy_package(src: Path, dst: Path):
    for f in src.rglob("*.py"):
        rel = f.relative_to(src)
        if "__pycache__" in rel.parts or f.name in ("build.py", "slave_template.py"):
            continue  # build tools are not needed at run time
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dst / rel)


def _source_hash(stage: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(stage.rglob("*.py")):
        h.update(str(f.relative_to(stage)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:10]


def _add_units(fmu: Path):
    """pythonfmu writes no units: add them (and UnitDefinitions) from the interface tables."""
    from ihmpc_fmu.fmu import interface

    units = {name: unit for name, unit, _ in interface.INPUTS}
    units.update({name: unit for name, _, unit, _ in interface.OUTPUTS})
    units.update({name: unit for name, _, _, unit, _ in interface.parameter_table()})
    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    root = ET.fromstring(members["modelDescription.xml"])
    used = set()
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        unit = units.get(sv.get("name"), "")
        if real is not None and unit not in ("", "-"):
            real.set("unit", unit)
            used.add(unit)
    defs = ET.Element("UnitDefinitions")
    for unit in sorted(used):
        ET.SubElement(defs, "Unit", name=unit)
    cs = root.find("CoSimulation")
    root.insert(list(root).index(cs) + 1, defs)
    ET.indent(root)
    members["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)


def _libpython() -> str:
    """Path of the running interpreter's shared libpython ("" if Python is linked statically)."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return ""
    names = [n for n in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")) if n]
    dirs = [sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LIBPL")]
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch and dirs[0]:
        dirs.insert(1, os.path.join(dirs[0], multiarch))
    for name in names:
        for d in filter(None, dirs):
            if os.path.isfile(os.path.join(d, name)):
                return os.path.realpath(os.path.join(d, name))
    return names[0] if names else ""  # let the dynamic loader search for it


def python_runtime() -> str:
    """``resources/python_runtime.txt``: the Python the shim loads into a host that has none."""
    paths = [p for p in site.getsitepackages() if os.path.isdir(p)]
    return (f"libpython={_libpython()}\n"
            f"home={sys.base_prefix}\n"
            f"path={os.pathsep.join(paths)}\n")


def _add_shim(fmu: Path):
    """Put the C shim in front of pythonfmu's linux64 binary (see shim.c)."""
    if not sys.platform.startswith("linux"):
        return  # the shim is an ELF library: built on Linux only
    from plant_fmu.build import FMI_HEADERS, _fmi_header_dir, find_compiler
    from plant_fmu.build import BuildError as PlantBuildError

    outer = f"binaries/linux64/{MODEL_IDENTIFIER}.so"
    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    if outer not in members:
        raise BuildError(f"pythonfmu wrote no {outer}")
    try:
        cc, headers = find_compiler(), _fmi_header_dir()
    except PlantBuildError as e:
        raise BuildError(f"cannot compile the FMU's shim: {e}") from e
    guid_header = f'#define SHIM_GUID "{ET.fromstring(members["modelDescription.xml"]).get("guid")}"\n'.encode()
    with tempfile.TemporaryDirectory(prefix="ihmpc_shim_") as tmp:
        lib = Path(tmp) / f"{MODEL_IDENTIFIER}.so"
        (Path(tmp) / "shim_guid.h").write_bytes(guid_header)
        cmd = [cc, *SHIM_CFLAGS, "-I", str(headers), "-I", tmp, "-o", str(lib), str(SHIM_SOURCE), "-ldl"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise BuildError(f"could not run the C compiler {cc}: {e}") from e
        if res.returncode != 0:
            err = " | ".join(res.stderr.strip().splitlines()[:5])
            raise BuildError(f"compiling shim.c failed ({' '.join(cmd)}): {err}")
        shim = lib.read_bytes()
    members[f"binaries/linux64/{INNER_LIBRARY}"] = members.pop(outer)
    members[outer] = shim
    members["resources/python_runtime.txt"] = python_runtime().encode()
    members["sources/shim.c"] = SHIM_SOURCE.read_bytes()
    members["sources/shim_guid.h"] = guid_header
    for name in FMI_HEADERS:
        members[f"sources/{name}"] = (headers / name).read_bytes()
    members["sources/README.txt"] = SOURCES_NOTE.encode()
    part = fmu.with_suffix(".fmu.part")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    part.replace(fmu)


def build_in_process(out_dir: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ihmpc_fmu_build_") as tmp:
        stage = Path(tmp) / "stage"
        for pkg in PACKAGES:
            _copy_package(ROOT / pkg, stage / pkg)
        script = Path(tmp) / f"ihmpc_slave_{_source_hash(stage)}.py"
        shutil.copy2(HERE / "slave_template.py", script)
        target = out_dir / FMU_NAME
        FmuBuilder.build_FMU(
            script, dest=target, project_files=[stage / pkg for pkg in PACKAGES],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=False,
        )
    _add_units(target)
    _add_shim(target)
    return target


def build_fmu(out_dir: str | Path = "build") -> Path:
    """Build ``OUT/IHMPCControllerPy.fmu`` in a child process and return its path."""
    out_dir = Path(out_dir).resolve()
    proc = subprocess.run(
        [sys.executable, "-m", "ihmpc_fmu.fmu.build", "--out", str(out_dir), "--in-process"],
        capture_output=True, text=True, cwd=str(ROOT),
    )
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        raise BuildError(f"building {FMU_NAME} failed: {tail[0]}")
    return out_dir / FMU_NAME


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ihmpc_fmu.fmu.build", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build", help="output folder (default build/)")
    ap.add_argument("--in-process", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    try:
        path = build_in_process(Path(args.out)) if args.in_process else build_fmu(args.out)
    except BuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
