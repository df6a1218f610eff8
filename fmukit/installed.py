"""The compiled parts, built once when the project is installed (``pip install``, ``pip wheel``: the
CMake build of ``CMakeLists.txt``) into the package :data:`PACKAGE` beside the others: each native
FMU's binary per platform (``<platform>/<modelIdentifier>.<so|dll>``) and the shared libraries the
tools load with ctypes.  Nothing is compiled at run time; what is missing, or was built from other
sources than the ones here, is an install error naming the fix."""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

from .build import BuildError, targets

PACKAGE = "ihmpc_pendulum_native"
REINSTALL = "reinstall the project (pip install -e . in a checkout, or pip install ihmpc-pendulum), which compiles it"


def folder() -> Path:
    """The installed folder of the compiled parts."""
    spec = importlib.util.find_spec(PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise BuildError(f"the compiled parts of the project ({PACKAGE}) are not installed: {REINSTALL}")
    return Path(next(iter(spec.submodule_search_locations)))


@functools.cache
def _manifest() -> dict:
    path = folder() / "manifest.txt"
    try:
        lines = path.read_text().splitlines()
    except OSError:
        raise BuildError(f"{path} is missing: an incomplete install of the compiled parts; {REINSTALL}") from None
    return dict(line.split("=", 1) for line in lines if "=" in line)


def source_hash(root: Path, files: list[str]) -> str:
    """The hash the CMake build writes into the manifest: SHA-256 over ``<path>=<SHA-256 of the
    file>\\n`` for each of ``files`` (paths relative to ``root``, sorted)."""
    text = "".join(f"{f}={hashlib.sha256((root / f).read_bytes()).hexdigest()}\n" for f in sorted(files))
    return hashlib.sha256(text.encode()).hexdigest()


#: the folders whose C sources the build compiles (CMakeLists.txt globs the same, recursively)
SOURCE_DIRS = ("fmukit/c", "plant_fmu/c", "ihmpc_fmu/native/c", "ihmpc_fmu/fmu", "cosim/c", "cosim/bench/c")


def native_sources(root: Path) -> list[str]:
    return sorted({p.relative_to(root).as_posix() for d in SOURCE_DIRS for ext in ("*.c", "*.h")
                   for p in (root / d).rglob(ext)})


@functools.cache
def check_current() -> None:
    """The compiled parts were built from the C sources here (an edited source after an editable
    install is otherwise a silent use of the old code)."""
    root = Path(__file__).resolve().parents[1]
    if source_hash(root, native_sources(root)) != _manifest().get("hash"):
        raise BuildError(f"the compiled parts in {folder()} were built from other C sources than the ones in "
                         f"{root}: {REINSTALL}")


def path(name: str) -> Path:
    """The installed file ``name`` (e.g. ``master_loop.so``, ``linux64/RotaryPendulum.so``)."""
    check_current()
    p = folder() / name
    if not p.is_file():
        raise BuildError(f"{name} is not among the installed compiled parts ({folder()}): {REINSTALL}")
    return p


def platforms() -> list[str]:
    """The platforms the FMU binaries were built for (this machine's; win64 when MinGW-w64 was there)."""
    return [p for p in _manifest().get("platforms", "").split(";") if p]


def binaries(identifier: str, names=None) -> dict[str, bytes]:
    """Platform -> the installed binary of the FMU ``identifier``, for ``names`` (default this machine's)."""
    out = {}
    for target in targets(names):
        if target.name not in platforms():
            hint = f"install {target.packages} and " if target.packages else ""
            raise BuildError(f"no {target.name} binary of {identifier} was built at install (built: "
                             f"{', '.join(platforms()) or 'none'}); {hint}{REINSTALL}")
        out[target.name] = path(f"{target.name}/{identifier}{target.suffix}").read_bytes()
    return out
