"""Where the project's FMUs come from: their builders, run in a subprocess.

Three FMUs: the plant, the native controller (the default, C with DAQP, no Python at run time)
and the Python controller (pythonfmu: the reference, for users who change the algorithm).
Building the Python one imports its slave script, and loading it later in the same process would
bind to that already-imported module.  So every build runs in a fresh ``python`` subprocess, and
the master process never imports a slave script.  A native controller with other structural
values (m, weights, model) is a *variant*, assembled on demand from the one controller binary and
its design data (no compiler) and cached by its design's hash (:func:`controller_variant`).  The
native FMUs carry the binaries built at install: this machine's and, from ``cosim build``, the
win64 DLL when MinGW-w64 was there (:func:`build_platforms`); variants only this machine's.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

from .errors import BuildError, UserError
from .progress import current, report

PLANT_FMU = "RotaryPendulum.fmu"
CONTROLLER_FMU = "IHMPCController.fmu"  # native
CONTROLLER_PY_FMU = "IHMPCControllerPy.fmu"  # pythonfmu
CONTROLLERS = {"native": CONTROLLER_FMU, "python": CONTROLLER_PY_FMU}
# FMU file name -> (module whose build_fmu(out_dir) builds it, other modules that go into it)
BUILDERS = {
    PLANT_FMU: ("plant_fmu.build", ()),
    CONTROLLER_FMU: ("ihmpc_fmu.native.fmu", ()),
    CONTROLLER_PY_FMU: ("ihmpc_fmu.fmu.build", ("ihmpc_fmu.fmu.slave_template",)),
}
NATIVE_FMUS = (PLANT_FMU, CONTROLLER_FMU)  # compiled for each platform; the Python one is pythonfmu's


def controller_variant(fmu_dir: str | Path, structural: dict) -> Path | None:
    """The native controller FMU built for ``structural`` parameter values (cached in
    ``fmu_dir/variants/`` by the design's hash, built when missing), or None when they make the
    shipped design.  Bad values raise the library's ValueError naming them."""
    from ihmpc_fmu.native import fmu as native

    if native.is_default_design(structural):
        return None
    values = ", ".join(f"{k}={v}" for k, v in sorted(structural.items()))
    try:  # already built: no report (a sweep asks once per point)
        built = (Path(fmu_dir) / "variants" / f"{native.MODEL_IDENTIFIER}-{native.design_key(structural)[:16]}.fmu"
                 ).is_file()
    except (AttributeError, ValueError):
        built = False
    if not built:
        report("native controller variant", 0, 1, "FMUs", f"{values}, into {fmu_dir}/variants/")
    path = native.variant(fmu_dir, structural)
    if not built:
        report("native controller variant", 1, 1, "FMUs", f"{values}: {path.name}")
    return path
_BUILD_CODE = """import sys
from fmukit import BuildError
from {module} import build_fmu
try:
    print(build_fmu(sys.argv[1]{platforms}))
except BuildError as e:
    sys.exit(f"BuildError: {{e}}")
"""


def build_platforms(requested: list[str] | None) -> list[str]:
    """The platforms ``cosim build`` packs the native FMUs for: ``requested`` (each one's binary must
    have been built at install), else every platform built at install (this machine's, and win64
    when MinGW-w64 was there; a note when not)."""
    from fmukit import build as kit
    from fmukit import installed

    try:
        wanted = kit.targets(requested or installed.platforms() or None)
        built = installed.platforms()
        for target in wanted:
            if target.name not in built:
                installed.binaries("RotaryPendulum", [target.name])  # raises, naming the fix
    except kit.BuildError as e:
        raise UserError(f"--platform: {e}") from None
    if not requested and kit.WIN64.name not in built:
        print(f"cosim build: note: the install built no win64 binaries (no {kit.WIN64.compiler} then), so the "
              f"FMUs carry {wanted[0].name} only (install {kit.WIN64.packages}, then reinstall)", file=sys.stderr)
    return [t.name for t in wanted]


def _run_builder(cmd: list[str], fmu_name: str, timeout: float) -> subprocess.CompletedProcess:
    """The builder in its own process group: when this process is interrupted (or the build times
    out) the whole group, the builder and its compilers, gets SIGINT, so the builder removes its
    temporary folders; what is still running after 10 s is killed.  The builder takes SIGINT even
    when this process was started with it ignored (a shell's ``&`` job, a test run): it is how it is
    stopped."""
    import signal

    def take_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=take_sigint)
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException as e:
        for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(proc.pid, sig)
                proc.communicate(timeout=wait)
                break
            except subprocess.TimeoutExpired:
                continue
            except (ProcessLookupError, PermissionError):
                break
        if isinstance(e, subprocess.TimeoutExpired):
            raise BuildError(f"building {fmu_name} took longer than {timeout:g} s") from None
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def build(fmu_name: str, out_dir: str | Path, timeout: float = 600.0, platforms: list[str] | None = None) -> Path:
    """Build ``fmu_name`` into ``out_dir`` in a subprocess, a native one for ``platforms`` (default
    this machine's); returns the FMU's path.  A compiler (or builder) failure is a
    :class:`BuildError` with its message; a bad folder a :class:`UserError`."""
    if fmu_name not in BUILDERS:
        raise UserError(f"no builder for {fmu_name!r} (buildable: {', '.join(BUILDERS)})")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create the output folder {out}: {e.strerror or e}") from None
    if not os.access(out, os.W_OK):
        raise UserError(f"cannot write into the output folder {out} (read-only or no permission)")
    platforms = list(platforms or []) if fmu_name in NATIVE_FMUS else []
    if fmu_name == CONTROLLER_PY_FMU:  # the one long build (pythonfmu packs an interpreter's runtime): say so
        print(f"cosim build: building {fmu_name} (pythonfmu, tens of seconds) ...", file=sys.stderr, flush=True)
    code = _BUILD_CODE.format(module=BUILDERS[fmu_name][0], platforms=", sys.argv[2:]" if platforms else "")
    r = _run_builder([sys.executable, "-c", code, str(out), *platforms], fmu_name, timeout)
    if r.returncode != 0:
        text = (r.stderr or r.stdout).strip()
        if "BuildError: " in text:  # the builder's own message (the compiler's, for a compile error)
            raise BuildError(text.rpartition("BuildError: ")[2])
        lines = [ln for ln in text.splitlines() if ln.strip()]
        raise BuildError(f"building {fmu_name} failed: {lines[-1] if lines else f'exit code {r.returncode}'}")
    path = out / fmu_name
    printed = r.stdout.strip().splitlines()
    if printed and Path(printed[-1]).is_file():
        path = Path(printed[-1])
    if not path.is_file():
        raise UserError(f"building {fmu_name}: the builder did not write {path}")
    return path


@functools.cache
def sources_of(fmu_name: str) -> tuple[Path, ...]:
    """Every project file that goes into ``fmu_name``: its builder, the modules it imports (and
    what those import, :mod:`ihmpc_fmu.fmu.bundle`) and the C sources beside them (``*.c``, ``*.h``,
    and a ``c/`` folder)."""
    from ihmpc_fmu.fmu import bundle

    module, extra = BUILDERS[fmu_name]
    files = set()
    for name in bundle.closure([module, *extra]):
        path = bundle.module_file(name)
        files.add(path)
        for pattern in ("*.c", "*.h", "c/**/*.c", "c/**/*.h"):
            files.update(path.parent.glob(pattern))
    return tuple(sorted(files))


def _fmu_code() -> list[Path]:
    """Every file that may go into one of the project's FMUs (a superset of each sources_of)."""
    here = Path(__file__).parent
    dirs = (here.parent / "fmukit", here.parent / "ihmpc_fmu", here.parent / "plant_fmu")
    return [here / "__init__.py", *(f for d in dirs for f in d.rglob("*") if f.suffix in (".py", ".c", ".h"))]


_WARNED_STALE: set[Path] = set()


def _warn_if_stale(fmu_name: str, path: Path) -> None:
    """A note on stderr, once per process and file, when a source of ``fmu_name`` is newer than ``path``."""
    if fmu_name not in BUILDERS or path in _WARNED_STALE:
        return
    try:
        built = path.stat().st_mtime
        if all(f.stat().st_mtime <= built for f in _fmu_code()):
            return  # nothing that can go into an FMU is newer: no need to find out what goes into this one
        newest = max(sources_of(fmu_name), key=lambda f: f.stat().st_mtime)
        if newest.stat().st_mtime > built:
            print(f"cosim: note: {path} is older than {newest}; `cosim build --out {path.parent}` rebuilds it",
                  file=sys.stderr)
            _WARNED_STALE.add(path)
    except OSError:
        pass


def resolve(fmu: str, fmu_dir: str | Path, auto_build: bool = True) -> Path:
    """The file of a scenario's ``fmu = "..."``: a path as given, else in ``fmu_dir``; a missing
    project FMU is built there (in a subprocess) when ``auto_build``."""
    p = Path(fmu).expanduser()
    if p.is_absolute() or len(p.parts) > 1:
        if not p.is_file():
            raise UserError(f"FMU not found: {p}")
        return p
    path = Path(fmu_dir) / p
    if path.is_file():
        _warn_if_stale(fmu, path)
        return path
    if auto_build and fmu in BUILDERS:
        if current() is None:
            print(f"cosim: building {fmu} into {fmu_dir}/ ...", file=sys.stderr)
        else:
            report(f"building {fmu}", 0, 1, "FMUs", f"missing in {fmu_dir}/")
        return build(fmu, fmu_dir)
    raise UserError(f"FMU not found: {path}")
