"""Build IHMPCControllerPy.fmu with pythonfmu: ``python -m ihmpc_fmu.fmu.build [--out DIR]``.

The FMU carries the project's modules the slave imports (``ihmpc_fmu.fmu.interface`` and what it
imports, :mod:`.bundle`) in its resources, so it runs from any folder with only the third-party
packages (numpy, scipy, piqp, daqp) installed.  Its ``modelDescription.xml`` is generated from the
controllers' variable table (:mod:`.variables`), as the native FMU's is; pythonfmu's own is replaced.
On Linux, ``binaries/linux64/IHMPCControllerPy.so`` is a small C shim (``shim.c``) in front of
pythonfmu's binary (renamed ``IHMPCControllerPy_pythonfmu.so``): it turns pythonfmu's fmi2Fatal on
a Python exception into fmi2Error without crashing the host, and loads the build machine's
Python (``resources/python_runtime.txt``) into C/C++ hosts.  ``binaries/win64`` is pythonfmu's
binary as shipped, without the shim.
The build runs in a child process: pythonfmu imports the slave while building, and a process
that has built a Python FMU should not load it (it would bind to the slave module already imported).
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
import time
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmukit
from fmukit import BuildError
from fmukit.build import FMI_HEADERS, fmi_header_dir

from . import bundle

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
(the FMI 2.0 headers are in this folder; the shim reads the GUID of modelDescription.xml from
resources/shim_guid.txt, so the binary is the same for every build).
binaries/win64 is pythonfmu's DLL without a shim.
"""


SLAVE_IMPORTS = "ihmpc_fmu.fmu.interface"  # what the slave imports from the FMU's resources


def bundled_files() -> list[Path]:
    """The project's source files the FMU carries: the slave's imports and what they import."""
    return sorted(bundle.module_file(m) for m in bundle.closure([SLAVE_IMPORTS], packages=PACKAGES))


def _copy_bundle(stage: Path):
    for f in bundled_files():
        rel = f.relative_to(ROOT)
        (stage / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, stage / rel)


def _source_hash(stage: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(stage.rglob("*.py")):
        h.update(str(f.relative_to(stage)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:10]


def _model_description(fmu: Path, stage: Path):
    """Replace pythonfmu's modelDescription.xml by the one of the controllers' variable table (the
    slave registered the same variables in the same order: checked here, value reference by value
    reference); the GUID is a hash of the bundled code and the description."""
    from pythonfmu.fmi2slave import Fmi2Slave

    from .variables import BUNDLE_PATH, initial_dependencies, variables

    table = [*variables(), BUNDLE_PATH]
    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    registered = [(sv.get("name"), int(sv.get("valueReference")))
                  for sv in ET.fromstring(members["modelDescription.xml"]).iter("ScalarVariable")]
    if registered != [(v.name, i) for i, v in enumerate(table)]:
        raise BuildError("the slave's variables differ from the variable table (ihmpc_fmu/fmu/variables.py)")

    def text(guid: str) -> str:
        return fmukit.model_description(
            table, identifier=MODEL_IDENTIFIER, guid=guid, sources=[], generation_tool="ihmpc_fmu.fmu.build",
            description="Stabilizing infinite-horizon MPC (IHMPC) with swing-up for a rotary inverted pendulum "
                        "(pythonfmu)", step_size=0.002, log_categories=Fmi2Slave.log_categories,
            initial_dependencies=initial_dependencies(table),
            co_simulation={"needsExecutionTool": "true", "canHandleVariableCommunicationStepSize": "false",
                           "canNotUseMemoryManagementFunctions": "true"})

    key = hashlib.sha256((_source_hash(stage) + text("{}")).encode()).hexdigest()
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"{MODEL_IDENTIFIER}:{key}")) + "}"
    members["modelDescription.xml"] = text(guid).encode()
    write_members(fmu, members)


def write_members(path: Path, members: dict[str, bytes]) -> None:
    """The zip ``path`` of ``members`` (name -> bytes): the binaries with mode 0755 (a host that
    unpacks with modes, or runs a helper program, needs the run bit), the rest 0644."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, date_time=time.localtime()[:6])
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # Unix: the mode below is read
            mode = 0o755 if name.startswith("binaries/") and not name.endswith("/") else 0o644
            info.external_attr = (0o100000 | mode) << 16
            z.writestr(info, data)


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
    outer = f"binaries/linux64/{MODEL_IDENTIFIER}.so"
    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    if outer not in members:
        raise BuildError(f"pythonfmu wrote no {outer}")
    from fmukit import installed

    headers = fmi_header_dir()
    shim = installed.path(f"{MODEL_IDENTIFIER}_shim.so").read_bytes()  # compiled at install (CMakeLists.txt)
    guid = ET.fromstring(members["modelDescription.xml"]).get("guid")
    members[f"binaries/linux64/{INNER_LIBRARY}"] = members.pop(outer)
    members[outer] = shim
    members["resources/python_runtime.txt"] = python_runtime().encode()
    members["sources/shim.c"] = SHIM_SOURCE.read_bytes()
    members["resources/shim_guid.txt"] = f"{guid}\n".encode()
    for name in FMI_HEADERS:
        members[f"sources/{name}"] = (headers / name).read_bytes()
    members["sources/FMI2_LICENSE.txt"] = (headers / "LICENSE.txt").read_bytes()
    members["sources/README.txt"] = SOURCES_NOTE.encode()
    part = fmu.with_suffix(".fmu.part")
    write_members(part, members)
    part.replace(fmu)


def build_in_process(out_dir: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ihmpc_fmu_build_") as tmp:
        stage = Path(tmp) / "stage"
        _copy_bundle(stage)
        script = Path(tmp) / f"ihmpc_slave_{_source_hash(stage)}.py"
        shutil.copy2(HERE / "slave_template.py", script)
        target = out_dir / FMU_NAME
        built = Path(tmp) / FMU_NAME  # completed here, then moved whole: a failed build leaves no FMU behind
        FmuBuilder.build_FMU(
            script, dest=built, project_files=[stage / pkg for pkg in PACKAGES],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=False,
        )
        _model_description(built, stage)
        _add_shim(built)
        part = target.with_suffix(".fmu.part")
        shutil.copyfile(built, part)
        os.replace(part, target)
    return target


def build_fmu(out_dir: str | Path = "build") -> Path:
    """Build ``OUT/IHMPCControllerPy.fmu`` in a child process and return its path."""
    out_dir = Path(out_dir).resolve()
    proc = subprocess.run(
        [sys.executable, "-m", "ihmpc_fmu.fmu.build", "--out", str(out_dir), "--in-process"],
        capture_output=True, text=True, cwd=str(ROOT),
    )
    if proc.returncode != 0:
        text = (proc.stderr or proc.stdout).strip()
        said = text.rpartition("\nerror: ")[2] if "\nerror: " in text else text.removeprefix("error: ")
        raise BuildError(f"building {FMU_NAME} failed: {said or 'no output'}")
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
        return 1
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
