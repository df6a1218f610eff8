"""Compile a native FMU's C sources with the generic glue and pack the FMU (binaries, complete
``sources/`` with ``buildDescription.xml``, ``resources/``, ``modelDescription.xml``).

Binaries are built for this machine's platform and, on request, cross-compiled for ``win64`` with
MinGW-w64 (:data:`WIN64`); each lands in ``binaries/<platform>/`` (FMI 2.0 section 2.3)."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from xml.etree import ElementTree as ET

KIT_DIR = pathlib.Path(__file__).with_name("c")
FMI2_DIR = KIT_DIR / "fmi2"  # the FMI 2.0 standard headers, vendored with their license
GLUE_SOURCES = ("fmi2_glue.c",)
GLUE_HEADERS = ("fmukit.h",)
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
CFLAGS = ("-O2", "-ffp-contract=off", "-Wall", "-Wextra")
LANG_FLAGS = {".c": ("-std=c99",), ".cpp": ("-std=c++17",)}


class BuildError(RuntimeError):
    """The FMU could not be built (no compiler, compiler error, missing headers)."""


@dataclass
class NativeFMU:
    """What goes into one native FMU.

    ``sources``/``headers``: the model's files (paths); ``generated``: file name -> text written into
    ``sources/`` (the variable table); ``resources``: file name -> bytes for ``resources/``;
    ``libs``: libraries to link (``m``)."""

    identifier: str
    model_description: str
    sources: list[pathlib.Path]
    headers: list[pathlib.Path] = field(default_factory=list)
    generated: dict[str, str] = field(default_factory=dict)
    resources: dict[str, bytes] = field(default_factory=dict)
    extra_sources: dict[str, bytes] = field(default_factory=dict)  # e.g. licenses, shipped in sources/
    libs: tuple[str, ...] = ("m",)
    flags: dict[str, tuple[str, ...]] = field(default_factory=dict)  # file name -> its own extra flags

    def all_sources(self) -> list[str]:
        """Compiled file names, in sources/ (the glue first)."""
        return [*GLUE_SOURCES, *(p.name for p in self.sources), *(n for n in self.generated if not n.endswith(".h"))]


def fmi_header_dir() -> pathlib.Path:
    """The FMI 2.0 headers vendored in ``c/fmi2/`` (with their 2-clause BSD license)."""
    missing = [h for h in FMI_HEADERS if not (FMI2_DIR / h).is_file()]
    if missing:
        raise BuildError(f"FMI 2.0 headers {missing} not found in {FMI2_DIR} (an incomplete installation)")
    return FMI2_DIR


def platform() -> tuple[str, str]:
    """(FMI platform folder, shared-library suffix) of this machine."""
    if sys.platform.startswith("linux"):
        return "linux64", ".so"
    if sys.platform == "darwin":
        return "darwin64", ".dylib"
    raise BuildError(f"building native FMUs is supported on Linux and macOS, not {sys.platform}")


@dataclass(frozen=True)
class Target:
    """A platform a binary is built for: its ``binaries/`` folder, library suffix, compiler and flags."""

    name: str
    suffix: str
    compiler: str | None = None  # None: this machine's (find_compiler)
    cflags: tuple[str, ...] = ()
    ldflags: tuple[str, ...] = ()
    libs: tuple[str, ...] = ()  # linked after the FMU's own
    packages: str = ""  # what provides the compiler, for the error message

    def find_compiler(self) -> str:
        if self.compiler is None:
            return find_compiler()
        path = shutil.which(self.compiler)
        if not path:
            raise BuildError(f"no {self.compiler} found to build {self.name} binaries; install {self.packages}")
        return path

    def available(self) -> bool:
        try:
            self.find_compiler()
        except BuildError:
            return False
        return True


# MinGW-w64 runs msvcrt's printf unless told otherwise (no %zu/%llu); -static links libgcc and
# winpthread (clock_gettime) into the DLL, which then imports Windows' own DLLs only.
WIN64 = Target("win64", ".dll", "x86_64-w64-mingw32-gcc", cflags=("-D__USE_MINGW_ANSI_STDIO=1",),
               ldflags=("-static", "-static-libgcc", "-static-libstdc++"), libs=("winpthread",),
               packages="Debian's gcc-mingw-w64-x86-64 and g++-mingw-w64-x86-64")


def host_target() -> Target:
    name, suffix = platform()
    return Target(name, suffix, cflags=("-fPIC",))


def targets(names=None) -> list[Target]:
    """The targets of platform ``names`` (this machine's and/or ``win64``; None: this machine's)."""
    host = host_target()
    known = {host.name: host, WIN64.name: WIN64}
    out = []
    for name in dict.fromkeys(names or (host.name,)):
        if name not in known:
            raise BuildError(f"unknown platform {name!r} (known here: {', '.join(known)})")
        out.append(known[name])
    return out


def find_compiler(cxx: bool = False) -> str:
    """The C (or C++) compiler: ``$CC``/``$CXX``, else cc/gcc/clang (c++/g++/clang++) on PATH."""
    env = os.environ.get("CXX" if cxx else "CC")
    candidates = [env] if env else (["c++", "g++", "clang++"] if cxx else ["cc", "gcc", "clang"])
    for c in candidates:
        path = shutil.which(c)
        if path:
            return path
    raise BuildError(f"no {'C++' if cxx else 'C'} compiler found (tried {', '.join(candidates)}); install gcc "
                     f"or set {'CXX' if cxx else 'CC'}")


# FMI 2.0.4's fmi2Functions.h: the function names carry FMI2_FUNCTION_PREFIX when it is defined
# (section 2.1.1), so several source FMUs link into one binary.  Some copies (fmpy's) always use bare
# names; the vendored one has the standard definition, and this restores it in one that lacks it.
_FULL_NAME_FMPY = "#define fmi2FullName(name) name\n"
_FULL_NAME_STANDARD = """#if defined(FMI2_FUNCTION_PREFIX)
  #define fmi2Paste(a,b)     a ## b
  #define fmi2PasteB(a,b)    fmi2Paste(a,b)
  #define fmi2FullName(name) fmi2PasteB(FMI2_FUNCTION_PREFIX, name)
#else
  #define fmi2FullName(name) name
#endif
"""


def standard_function_names(header: str) -> str:
    if _FULL_NAME_STANDARD in header:
        return header
    if header.count(_FULL_NAME_FMPY) != 1:
        raise BuildError("fmi2Functions.h: cannot find its fmi2FullName definition to restore FMI2_FUNCTION_PREFIX")
    return header.replace(_FULL_NAME_FMPY, _FULL_NAME_STANDARD)


def build_description(fmu: NativeFMU) -> str:
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": fmu.identifier})
    sets: dict[tuple[str, ...], list[str]] = {}
    for src in fmu.all_sources():
        sets.setdefault(fmu.flags.get(src, ()), []).append(src)
    for extra, names in sets.items():
        options = " ".join(["-ffp-contract=off", *extra])
        fs = ET.SubElement(bc, "SourceFileSet", {"language": "C99", "compilerOptions": options})
        for src in names:
            ET.SubElement(fs, "SourceFile", {"name": src})
    for lib in fmu.libs:
        ET.SubElement(bc, "Library", {"name": lib})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _stage(fmu: NativeFMU, stage: pathlib.Path) -> pathlib.Path:
    """Write ``fmu``'s files (all but binaries) into ``stage``; returns its ``sources/`` folder."""
    headers = fmi_header_dir()
    src = stage / "sources"
    src.mkdir()
    for name in (*GLUE_SOURCES, *GLUE_HEADERS):
        shutil.copy2(KIT_DIR / name, src / name)
    for path in (*fmu.sources, *fmu.headers):
        shutil.copy2(path, src / path.name)
    for name in FMI_HEADERS:
        text = (headers / name).read_text()
        if name == "fmi2Functions.h":
            text = standard_function_names(text)
        (src / name).write_text(text)
    shutil.copy2(FMI2_DIR / "LICENSE.txt", src / "FMI2_LICENSE.txt")
    for name, text in fmu.generated.items():
        (src / name).write_text(text)
    (src / "fk_model.h").write_text(f"/* Generated by fmukit: the model the glue serves. */\n"
                                    f"#define FK_MODEL {fmu.identifier}_model\n")
    for name, data in fmu.extra_sources.items():
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_bytes(data)
    (src / "buildDescription.xml").write_text(build_description(fmu))
    (stage / "modelDescription.xml").write_text(fmu.model_description)
    if fmu.resources:
        res = stage / "resources"
        res.mkdir()
        for name, data in fmu.resources.items():
            (res / name).write_bytes(data)
    return src


def _compile(fmu: NativeFMU, stage: pathlib.Path, src: pathlib.Path, platforms) -> None:
    """Compile the staged sources into ``stage/binaries/<platform>/``."""
    chosen = [(t, t.find_compiler()) for t in targets(platforms)]
    obj_dir = stage / "obj"
    obj_dir.mkdir()
    jobs = [_commands(fmu, target, cc, src, stage, obj_dir) for target, cc in chosen]
    _run_all([cmd for compile_cmds, _link in jobs for cmd in compile_cmds], fmu.identifier)
    _run_all([link for _compile_cmds, link in jobs], fmu.identifier)
    shutil.rmtree(obj_dir)


def compile_binaries(fmu: NativeFMU, platforms=None) -> dict[str, bytes]:
    """``fmu``'s shared library for each of ``platforms`` (names, default this machine's): platform -> bytes."""
    targets(platforms)  # an unknown name fails before anything is staged
    with tempfile.TemporaryDirectory(prefix=f"{fmu.identifier}-bin-") as tmp:
        stage = pathlib.Path(tmp)
        _compile(fmu, stage, _stage(fmu, stage), platforms)
        return {t.name: (stage / "binaries" / t.name / f"{fmu.identifier}{t.suffix}").read_bytes()
                for t in targets(platforms)}


def build_native(fmu: NativeFMU, out_dir: str | os.PathLike, platforms=None,
                 binaries: dict[str, bytes] | None = None) -> pathlib.Path:
    """Pack ``fmu`` into ``out_dir/<identifier>.fmu`` (written whole or not at all), its binaries
    compiled for ``platforms`` (names, default this machine's; see :func:`targets`), or, given
    ``binaries`` (platform -> library bytes, from :func:`compile_binaries`), those as they are: then
    nothing is compiled (a model whose GUID and start values are data, ``FKModel.start_file``)."""
    out = pathlib.Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BuildError(f"cannot create the output folder {out}: {e.strerror}") from None
    chosen = targets(platforms if binaries is None else list(binaries))
    if binaries is None:
        for target in chosen:
            target.find_compiler()  # a missing compiler fails before anything is staged
    with tempfile.TemporaryDirectory(prefix=f"{fmu.identifier}-fmu-") as tmp:
        stage = pathlib.Path(tmp)
        src = _stage(fmu, stage)
        if binaries is None:
            _compile(fmu, stage, src, platforms)
        else:
            for target in chosen:
                lib = stage / "binaries" / target.name / f"{fmu.identifier}{target.suffix}"
                lib.parent.mkdir(parents=True)
                lib.write_bytes(binaries[target.name])
        path = out / f"{fmu.identifier}.fmu"
        part = path.with_suffix(".fmu.part")
        try:
            with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
                for p in sorted(stage.rglob("*")):
                    if p.is_file():
                        name = p.relative_to(stage).as_posix()
                        info = zipfile.ZipInfo.from_file(p, name)
                        info.compress_type = zipfile.ZIP_DEFLATED
                        mode = 0o755 if name.startswith("binaries/") else 0o644  # a host runs the binaries
                        info.external_attr = (0o100000 | mode) << 16
                        zf.writestr(info, p.read_bytes())
            part.replace(path)
        except OSError as e:
            part.unlink(missing_ok=True)
            raise BuildError(f"cannot write {path}: {e.strerror}") from None
    return path


def _commands(fmu: NativeFMU, target: Target, cc: str, src: pathlib.Path, stage: pathlib.Path,
              obj_dir: pathlib.Path) -> tuple[list[list[str]], list[str]]:
    """(compile commands, link command) of ``fmu``'s staged sources ``src`` into
    ``stage/binaries/<target>/<identifier><suffix>``."""
    (stage / "binaries" / target.name).mkdir(parents=True, exist_ok=True)
    compile_cmds, objs = [], []
    for name in fmu.all_sources():
        obj = obj_dir / f"{name}.{target.name}.o"
        lang = LANG_FLAGS.get(pathlib.Path(name).suffix, ("-std=c99",))
        compile_cmds.append([cc, *lang, *CFLAGS, *target.cflags, *fmu.flags.get(name, ()), "-I", str(src), "-c",
                             str(src / name), "-o", str(obj)])
        objs.append(str(obj))
    lib = stage / "binaries" / target.name / f"{fmu.identifier}{target.suffix}"
    link = [cc, "-shared", *target.ldflags, "-o", str(lib), *objs, *(f"-l{x}" for x in (*fmu.libs, *target.libs))]
    return compile_cmds, link


def _run_all(cmds: list[list[str]], what: str) -> None:
    """Run compiler commands on every core; the first failure (in order) raises its BuildError."""
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        list(pool.map(lambda cmd: _run(cmd, what), cmds))


def _run(cmd: list[str], what: str) -> None:
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except OSError as e:
        raise BuildError(f"could not run the compiler {cmd[0]}: {e}") from e
    if res.returncode != 0:
        raise BuildError(f"compiling {what} failed ({' '.join(cmd)}):\n{res.stderr}")
