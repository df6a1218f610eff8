"""``IHMPCController.fmu``, native: the controller designed here in Python and run in C.

``build_native_fmu(out_dir, overrides)`` makes the controller the Python FMU would make for the same
parameters (:func:`ihmpc_fmu.fmu.interface.make_controller`), writes its design data
(:mod:`.design`) into ``resources/`` with its GUID and start values (:mod:`fmukit.starts`; structural
values shown as built) and packs them with the one controller binary per platform (the runtime, DAQP
and the generic FMI 2.0 glue of :mod:`fmukit`), which serves every design: a variant (another m,
weights, model, preset, tuning) is data, assembled without a compiler.  The FMU needs nothing at
run time beyond libc and libm.  Its GUID and :func:`design_key` are a hash of the design, so
variants can be cached by it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import tempfile
import uuid
from pathlib import Path

import fmukit
from fmukit.build import KIT_DIR

from ..blocks import BALANCE_LAWS
from ..fmu import interface as I
from ..fmu.variables import VARIANT_NOTE, initial_dependencies, variables
from . import NATIVE_BALANCE_LAWS, design
from . import build as runtime_build

MODEL_IDENTIFIER = "IHMPCController"
FMU_NAME = f"{MODEL_IDENTIFIER}.fmu"
DESIGN_FILE = "ihmpc_design.bin"
START_FILE = "ihmpc_starts.bin"  # the GUID and start values (fmukit.starts): one binary, every design
BINARY_GUID = "{see resources/ihmpc_starts.bin}"  # the compiled table's: a design's GUID is data
C_DIR = Path(__file__).with_name("c")
GENERATED_DIR = C_DIR / "generated"  # the C table, checked in (python -m cosim.generate writes it)

from .settable import SETTABLE  # noqa: E402 - what a host may set before initialization (the rest is structural)


def split_overrides(values: dict) -> tuple[dict, dict]:
    """(structural, settable) parts of FMU parameter ``values``; an unknown name is a ValueError."""
    known = {row[0] for row in I.parameter_table()}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"IHMPCController has no parameter {unknown[0]!r}")
    structural = {k: v for k, v in values.items() if k not in SETTABLE}
    return structural, {k: v for k, v in values.items() if k in SETTABLE}


def _controller(structural: dict):
    table = {row[0]: row[2] for row in I.parameter_table()}
    values = {**table, **structural}
    if values["balance"] not in BALANCE_LAWS:
        raise ValueError(f"parameter 'balance' = {values['balance']!r} must be one of {', '.join(BALANCE_LAWS)}")
    if values["balance"] not in NATIVE_BALANCE_LAWS:
        raise ValueError(f"parameter 'balance' = {values['balance']!r}: the native {FMU_NAME} runs "
                         f"{', '.join(NATIVE_BALANCE_LAWS)} only, in every variant; the others run in "
                         "IHMPCControllerPy.fmu (cosim run, sweep, bridge: --controller python)")
    return I.make_controller(values, set(structural)), values


def _built_values(controller, values: dict) -> dict:
    """Every parameter's value in this build (what the controller really uses)."""
    out = {**{k: values[k] for k in I.STRING_PARAMETERS}, "start_mode": controller.supervisor.start_mode}
    out.update(I.tuning_scalars(controller.tuning))
    out.update(I.swing_scalars(controller.swing))
    for name in (row[0] for row in I.parameter_table()):
        if name not in out:
            out[name] = getattr(controller.params, name)
    return out


_KEYS: dict[str, str] = {}  # design keys already computed in this process (a sweep asks once per point)


def design_key(structural: dict) -> str:
    memo = repr(sorted(dict(structural).items()))
    if memo not in _KEYS:
        _KEYS[memo] = _design_key(structural)
    return _KEYS[memo]


def _design_key(structural: dict) -> str:
    """A hash of the design ``structural`` values make (and of the runtime's sources): equal keys,
    equal FMUs.  Cheap: the controller is designed, not compiled.  Settable values are not part of it."""
    structural, _settable = split_overrides(dict(structural))
    built, data = _design(structural)
    return _key(data, built)


def _design(structural: dict) -> tuple[dict, bytes]:
    """(every parameter's value in the build, the design data file's bytes) for ``structural`` values."""
    controller, values = _controller(structural)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / DESIGN_FILE
        design.write_design(path, controller)
        data = path.read_bytes()
    return _built_values(controller, values), data


def _key(data: bytes, built: dict) -> str:
    h = hashlib.sha256(data)
    h.update(repr(sorted(built.items())).encode())
    for path in _all_sources():
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _all_sources() -> list[Path]:
    files = [C_DIR / n for n in (*runtime_build.MODEL_SOURCES, *runtime_build.runtime_sources())]
    files += sorted(C_DIR.glob("*.h"))  # the model's header and the runtime's
    files += runtime_build.daqp_sources() + sorted((runtime_build.DAQP_DIR / "include").glob("*.h"))
    files += [KIT_DIR / n for n in ("fmi2_glue.c", "fmukit.h")]
    return files


def _neutral(v):
    return dataclasses.replace(v, start="" if v.type == "String" else (None if v.start is None else 0))


def generated_sources() -> dict[str, str]:
    """The generated C files the binary is compiled with (``c/generated/``): the variable table with
    neutral start values and GUID, since a design's come from resources/ (fmukit.starts), so these
    change only with the table's layout."""
    table = [_neutral(v) for v in _binary_table()]
    return {
        "ihmpc_variables.c": fmukit.variables_c(table, prefix="ihmpc", struct="IHMPCModel", header="ihmpc_fmu_model.h",
                                                guid=BINARY_GUID, member="v."),
        "ihmpc_variables.h": fmukit.variables_h(table, prefix="ihmpc", struct="IHMPCVariables",
                                                defines={"IHMPC_DESIGN_FILE": f'"{DESIGN_FILE}"',
                                                         "IHMPC_START_FILE": f'"{START_FILE}"'}),
    }


def _binary_fmu() -> fmukit.NativeFMU:
    """The controller FMU as its binary is compiled (sources, flags; CMakeLists.txt builds it)."""
    from fmukit import build as kit

    daqp = runtime_build.daqp_sources()
    sources = [C_DIR / n for n in (*runtime_build.MODEL_SOURCES, *runtime_build.runtime_sources())] + daqp
    headers = sorted(C_DIR.glob("*.h")) + sorted((runtime_build.DAQP_DIR / "include").glob("*.h"))
    flags = {p.name: (*runtime_build.DAQP_FLAGS, "-D_POSIX_C_SOURCE=200809L") for p in daqp}  # C99 + clock_gettime
    # the runtime repeats the Python controller bit for bit only with its own flags (no fused
    # multiply-add, no builtin pow): ihmpc_fmu/native/build.py
    flags.update({n: tuple(f for f in runtime_build.RUNTIME_FLAGS if f not in ("-Wall", "-Wextra"))
                  for n in runtime_build.runtime_sources()})
    return kit.NativeFMU(identifier=MODEL_IDENTIFIER, model_description="", sources=sources, headers=headers,
                         generated=generated_sources(), flags=flags,
                         extra_sources={"DAQP_LICENSE": (runtime_build.DAQP_DIR / "LICENSE").read_bytes()})


@functools.cache
def _binary_table():
    built, _data = _design({})
    return variables(built, structural=[n for n in built if n not in SETTABLE], balance_laws=NATIVE_BALANCE_LAWS)


def binaries(platforms=None) -> dict[str, bytes]:
    """The one controller binary per platform (names, default this machine's), built at install,
    that serves every design: platform -> the shared library's bytes."""
    from fmukit import installed

    return installed.binaries(MODEL_IDENTIFIER, platforms)


def build_native_fmu(out_dir: str | Path = "build", overrides: dict | None = None,
                     name: str | None = None, platforms=None) -> Path:
    """The native controller FMU for parameter ``overrides`` (structural ones make a variant;
    settable ones become its start values) in ``out_dir/name`` (default IHMPCController.fmu), for
    ``platforms`` (default this machine's; ``win64``: the MinGW-w64 DLL).  Assembled, not compiled:
    the one binary per platform (:func:`binaries`), this design's data and its start values."""
    from fmukit import build as kit
    from fmukit.starts import same_but_starts, start_data

    structural, settable = split_overrides(dict(overrides or {}))
    built, data = _design(structural)
    built.update(settable)
    key = _key(data, built)
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"{MODEL_IDENTIFIER}:{key}")) + "}"
    table = variables(built, structural=[n for n in built if n not in SETTABLE], balance_laws=NATIVE_BALANCE_LAWS)
    binary_fmu = _binary_fmu()
    differs = same_but_starts(table, _binary_table())
    if differs:  # the table's layout is the same for every design; a change here needs a new binary
        raise kit.BuildError(f"{FMU_NAME}: this design's variable table is not the binary's ({differs})")
    sources = [*binary_fmu.sources]
    desc = (f"Stabilizing infinite-horizon MPC (IHMPC, the chapter's Problem 1) for the rotary pendulum, native: "
            f"m = {built['m']}, tuning {built['tuning']}, preset {built['preset']}; design key {key[:16]}")
    md = fmukit.model_description(table, identifier=MODEL_IDENTIFIER, guid=guid, description=desc,
                                  sources=["fmi2_glue.c", *(p.name for p in sources), "ihmpc_variables.c"],
                                  generation_tool="ihmpc_fmu.native.fmu", step_size=float(built["Ts"]),
                                  structural_note=VARIANT_NOTE, initial_dependencies=initial_dependencies(table),
                                  # one doStep is one sample of Ts (a leftover sliver at the end is held)
                                  co_simulation={"canHandleVariableCommunicationStepSize": "false"})
    binary_fmu.model_description = md
    binary_fmu.resources = {DESIGN_FILE: data, START_FILE: start_data(table, guid)}
    path = kit.build_native(binary_fmu, out_dir, binaries=binaries(platforms))
    if name and name != path.name:
        target = path.with_name(name)
        path.replace(target)
        path = target
    return path


def build_fmu(out_dir: str | Path = "build", platforms=None) -> Path:
    """The shipped build: ``out_dir/IHMPCController.fmu`` with the default design (what ``cosim build`` runs)."""
    return build_native_fmu(out_dir, platforms=platforms)


def is_default_design(structural: dict) -> bool:
    """Do ``structural`` values make the shipped design (e.g. a scenario that sets the default preset)?"""
    return design_key(structural) == design_key({})


def variant(fmu_dir: str | Path, structural: dict) -> Path:
    """The native FMU for ``structural`` values (m, weights, model, preset, tuning, terminal),
    built once into ``fmu_dir/variants/`` and found there again by its design key."""
    key = design_key(structural)
    path = Path(fmu_dir) / "variants" / f"{MODEL_IDENTIFIER}-{key[:16]}.fmu"
    if not path.is_file():
        build_native_fmu(path.parent, structural, name=path.name)
    return path
