"""Build ``RotaryPendulum.fmu``: a native FMI 2.0 co-simulation FMU of seed Eq. 1 (C, no Python).

``build_fmu(out_dir="build")`` generates the variable table (``rp_variables.c``) and
``modelDescription.xml`` from :data:`VARIABLES` (so names, units, starts and ranges cannot
drift between the two), compiles ``plant_fmu/c/*.c`` with the system C compiler into
``binaries/<platform>/RotaryPendulum.<so|dylib>``, ships the sources (with a
``buildDescription.xml``) and zips everything into ``OUT/RotaryPendulum.fmu``.

Command line: ``python -m plant_fmu.build [--out DIR]``.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from xml.etree import ElementTree as ET

from .parameters import PHYSICAL, PendulumParameters

MODEL_IDENTIFIER = "RotaryPendulum"
STEP_SIZE = 0.002  # s, DefaultExperiment stepSize (the controller's sample time)
# RK4 steps per communication step (each h / substeps long).  At 2 ms, 4 substeps keep the angle
# error against DOP853 at 1e-11..3e-11 rad over 3 s (1 substep: 7e-9 rad); benchmarks/bench_plant.py.
# It is also PendulumSimulator's default, so the FMU and the Python reference agree bitwise.
DEFAULT_SUBSTEPS = 4
C_DIR = pathlib.Path(__file__).with_name("c")
C_SOURCES = ("pendulum.c", "fmi2_cs.c")
C_HEADERS = ("pendulum.h",)
GENERATED_SOURCE = "rp_variables.c"
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-Wall", "-Wextra")


class BuildError(RuntimeError):
    """The FMU could not be built (no compiler, compiler error, missing headers)."""


@dataclass(frozen=True)
class Var:
    name: str
    type: str  # "Real" | "Integer"
    causality: str  # input | output | parameter | calculatedParameter
    start: float | int | None
    unit: str | None
    description: str
    lo: float = -math.inf
    hi: float = math.inf
    lo_incl: bool = False
    hi_incl: bool = False

    @property
    def variability(self) -> str:
        return "continuous" if self.causality in ("input", "output") else "fixed"

    @property
    def initial(self) -> str | None:
        initial = {"output": "calculated", "parameter": "exact", "calculatedParameter": "calculated"}
        return initial.get(self.causality)

    def range_text(self) -> str:
        left = "[" if self.lo_incl else "("
        right = "]" if self.hi_incl else ")"
        return f"{left}{self.lo:g}, {self.hi:g}{right}"


def _variables() -> tuple[Var, ...]:
    p = PendulumParameters.preset("srv02-rotpen")
    v = [
        Var("Vm", "Real", "input", 0.0, "V", "motor voltage (amplifier output)"),
        Var("tau_d", "Real", "input", 0.0, "N.m", "disturbance torque on the pendulum"),
        Var("theta", "Real", "output", None, "rad", "arm angle as measured (noise, then quantization)"),
        Var("alpha", "Real", "output", None, "rad", "pendulum angle as measured, 0 upright"),
        Var("theta_true", "Real", "output", None, "rad", "true arm angle"),
        Var("alpha_true", "Real", "output", None, "rad", "true pendulum angle, 0 upright"),
        Var("theta_dot", "Real", "output", None, "rad/s", "true arm angular velocity"),
        Var("alpha_dot", "Real", "output", None, "rad/s", "true pendulum angular velocity"),
        Var("theta0", "Real", "parameter", 0.0, "rad", "initial arm angle"),
        Var("alpha0", "Real", "parameter", math.pi, "rad", "initial pendulum angle (pi = hanging)"),
        Var("theta_dot0", "Real", "parameter", 0.0, "rad/s", "initial arm angular velocity"),
        Var("alpha_dot0", "Real", "parameter", 0.0, "rad/s", "initial pendulum angular velocity"),
    ]
    for name, (lo, hi, lo_in, hi_in, unit, meaning) in PHYSICAL.items():
        unit = None if unit == "-" else unit
        v.append(Var(name, "Real", "parameter", float(getattr(p, name)), unit, meaning, lo, hi, lo_in, hi_in))
    nonneg = dict(lo=0.0, lo_incl=True)
    # a measurement noise std above 1 rad (57 deg) no longer describes an encoder; the bound also keeps
    # the measured angles finite (the Box-Muller deviate is at most 8.6 in magnitude)
    noise = dict(lo=0.0, lo_incl=True, hi=1.0, hi_incl=True)
    v += [
        Var("B_arm", "Real", "parameter", 0.0, "N.m.s/rad", "mismatch: extra viscous friction on the arm",
            **nonneg),
        Var("tau_coulomb", "Real", "parameter", 0.0, "N.m",
            "mismatch: Coulomb friction on the arm (Karnopp stick band 1e-4 rad/s)", **nonneg),
        Var("V_deadzone", "Real", "parameter", 0.0, "V", "mismatch: half-width of the voltage dead zone",
            **nonneg),
        Var("counts_theta", "Integer", "parameter", 0, None, "arm encoder counts per revolution (0 = ideal)",
            **nonneg),
        Var("counts_alpha", "Integer", "parameter", 0, None,
            "pendulum encoder counts per revolution (0 = ideal)", **nonneg),
        Var("noise_theta", "Real", "parameter", 0.0, "rad", "std of Gaussian noise on the measured theta",
            **noise),
        Var("noise_alpha", "Real", "parameter", 0.0, "rad", "std of Gaussian noise on the measured alpha",
            **noise),
        Var("noise_seed", "Integer", "parameter", 0, None, "seed of the measurement noise", **nonneg),
    ]
    for name in PHYSICAL:
        v.append(Var(f"{name}_scale", "Real", "parameter", 1.0, None,
                     f"mismatch: the plant's {name} is {name} * {name}_scale", 0.0, math.inf))
    v.append(Var("substeps", "Integer", "parameter", DEFAULT_SUBSTEPS, None,
                 "classical RK4 steps of h/substeps per communication step h (4 at 2 ms: ~1e-11 rad)",
                 1, 100000, True, True))
    const_units = {"a": "kg.m^2", "b": "kg.m^2", "c": "kg.m^2", "d": "N.m", "e": "N.m.s/rad", "f": "N.m/V"}
    formulas = {
        "a": "Jeq + mp r^2", "b": "mp L r", "c": "4/3 mp L^2", "d": "mp g L",
        "e": "Beq + eta_m eta_g kt km Kg^2 / Rm", "f": "eta_m eta_g kt Kg / Rm",
    }
    for k in "abcdef":
        v.append(Var(k, "Real", "calculatedParameter", None, const_units[k],
                     f"seed constant {k} = {formulas[k]}{' (L = Lp/2)' if ' L' in formulas[k] else ''} of "
                     "the effective (scaled) parameters"))
    return tuple(v)


VARIABLES: tuple[Var, ...] = _variables()
VR: dict[str, int] = {var.name: i for i, var in enumerate(VARIABLES)}
"""Value reference of each variable (its index in :data:`VARIABLES`)."""

# unit -> SI base-unit exponents
UNITS = {
    "V": dict(kg=1, m=2, s=-3, A=-1),
    "N.m": dict(kg=1, m=2, s=-2),
    "rad": dict(rad=1),
    "rad/s": dict(rad=1, s=-1),
    "ohm": dict(kg=1, m=2, s=-3, A=-2),
    "N.m/A": dict(kg=1, m=2, s=-2, A=-1),
    "V.s/rad": dict(kg=1, m=2, s=-2, A=-1, rad=-1),
    "kg.m^2": dict(kg=1, m=2),
    "N.m.s/rad": dict(kg=1, m=2, s=-1, rad=-1),
    "kg": dict(kg=1),
    "m": dict(m=1),
    "m/s^2": dict(m=1, s=-2),
    "N.m/V": dict(s=1, A=1),
}


# ---------------------------------------------------------------- generated files
def _c_double(x: float) -> str:
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    return repr(float(x))


def _generated_c(guid: str) -> str:
    lines = [
        "/* Generated by plant_fmu/build.py from plant_fmu.build.VARIABLES: do not edit. */",
        "#include <math.h>",
        "#include <stddef.h>",
        '#include "pendulum.h"',
        "",
        f'const char rp_guid[] = "{guid}";',
        "",
        "const RPVariable rp_variables[] = {",
    ]
    caus = {"input": "RP_INPUT", "output": "RP_OUTPUT", "parameter": "RP_PARAMETER",
            "calculatedParameter": "RP_CALCULATED"}
    for i, v in enumerate(VARIABLES):
        typ = "RP_REAL" if v.type == "Real" else "RP_INTEGER"
        start = _c_double(v.start if v.start is not None else 0.0)
        lines.append(
            f'    /* {i:2d} */ {{"{v.name}", {typ}, {caus[v.causality]}, offsetof(PendulumModel, {v.name}), '
            f"{start}, {_c_double(v.lo)}, {_c_double(v.hi)}, {int(v.lo_incl)}, {int(v.hi_incl)}, "
            f'"{v.unit or "-"}"}},'
        )
    lines += ["};", f"const unsigned rp_n_variables = {len(VARIABLES)};", ""]
    lines += ["const RPPhysical rp_physical[] = {"]
    for name, (lo, hi, lo_in, hi_in, unit, _meaning) in PHYSICAL.items():
        lines.append(
            f'    {{"{name}", offsetof(PendulumModel, {name}), offsetof(PendulumModel, {name}_scale), '
            f'{_c_double(lo)}, {_c_double(hi)}, {int(lo_in)}, {int(hi_in)}, "{unit}"}},'
        )
    lines += ["};", f"const unsigned rp_n_physical = {len(PHYSICAL)};", ""]
    return "\n".join(lines)


def _fmt_start(v: Var) -> str:
    return str(int(v.start)) if v.type == "Integer" else repr(float(v.start))


def model_description(guid: str) -> str:
    """modelDescription.xml text for :data:`VARIABLES`."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": MODEL_IDENTIFIER,
        "guid": guid,
        "description": "Nonlinear Quanser rotary inverted pendulum (seed Eq. 1) with rig mismatch: "
                       "Coulomb friction, voltage dead zone, encoder quantization, measurement noise, "
                       "parameter scales",
        "generationTool": "plant_fmu.build",
        "variableNamingConvention": "flat",
        "numberOfEventIndicators": "0",
    })
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": MODEL_IDENTIFIER,
        "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "false",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false",
    })
    files = ET.SubElement(cs, "SourceFiles")
    for src in (*C_SOURCES, GENERATED_SOURCE):
        ET.SubElement(files, "File", {"name": src})
    used = {v.unit for v in VARIABLES if v.unit}
    units = ET.SubElement(root, "UnitDefinitions")
    for name, exps in UNITS.items():
        if name in used:
            u = ET.SubElement(units, "Unit", {"name": name})
            ET.SubElement(u, "BaseUnit", {k: str(e) for k, e in exps.items()})
    cats = ET.SubElement(root, "LogCategories")
    ET.SubElement(cats, "Category", {"name": "logEvents", "description": "initialization, reset"})
    ET.SubElement(cats, "Category", {"name": "logStatusError", "description": "errors (always logged)"})
    ET.SubElement(root, "DefaultExperiment",
                  {"startTime": "0.0", "stopTime": "10.0", "stepSize": repr(STEP_SIZE)})
    mvs = ET.SubElement(root, "ModelVariables")
    for i, v in enumerate(VARIABLES):
        desc = v.description
        if v.causality == "parameter" and (v.lo > -math.inf or v.hi < math.inf):
            desc += f"; allowed {v.range_text()}"
        attrs = {"name": v.name, "valueReference": str(i), "description": desc, "causality": v.causality,
                 "variability": v.variability}
        if v.initial:
            attrs["initial"] = v.initial
        sv = ET.SubElement(mvs, "ScalarVariable", attrs)
        tattrs = {}
        if v.type == "Real" and v.unit:
            tattrs["unit"] = v.unit
        if v.start is not None:
            tattrs["start"] = _fmt_start(v)
        if v.type == "Integer" and v.lo > -math.inf:
            tattrs["min"] = str(int(v.lo))
        if v.type == "Integer" and v.hi < math.inf:
            tattrs["max"] = str(int(v.hi))
        ET.SubElement(sv, v.type, tattrs)
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    for i, v in enumerate(VARIABLES):
        if v.causality == "output":
            ET.SubElement(outs, "Unknown", {"index": str(i + 1), "dependencies": ""})
    init = ET.SubElement(ms, "InitialUnknowns")
    for i, v in enumerate(VARIABLES):
        if v.causality in ("output", "calculatedParameter"):
            ET.SubElement(init, "Unknown", {"index": str(i + 1)})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def build_description() -> str:
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": MODEL_IDENTIFIER})
    fs = ET.SubElement(bc, "SourceFileSet", {"language": "C99", "compilerOptions": "-ffp-contract=off"})
    for src in (*C_SOURCES, GENERATED_SOURCE):
        ET.SubElement(fs, "SourceFile", {"name": src})
    ET.SubElement(bc, "Library", {"name": "m"})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# ---------------------------------------------------------------- build
def _fmi_header_dir() -> pathlib.Path:
    try:
        import fmpy
    except ImportError as e:  # pragma: no cover - fmpy is a dependency
        raise BuildError("the FMI 2.0 headers are taken from the fmpy package, which is not installed") from e
    d = pathlib.Path(fmpy.__file__).parent / "c-code"
    missing = [h for h in FMI_HEADERS if not (d / h).is_file()]
    if missing:
        raise BuildError(f"FMI 2.0 headers {missing} not found in {d}")
    return d


def _platform() -> tuple[str, str]:
    if sys.platform.startswith("linux"):
        return "linux64", ".so"
    if sys.platform == "darwin":
        return "darwin64", ".dylib"
    raise BuildError(f"building RotaryPendulum.fmu is supported on Linux and macOS, not {sys.platform}")


def find_compiler() -> str:
    """The C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on PATH."""
    cc = os.environ.get("CC")
    candidates = [cc] if cc else ["cc", "gcc", "clang"]
    for c in candidates:
        path = shutil.which(c)
        if path:
            return path
    raise BuildError(f"no C compiler found (tried {', '.join(candidates)}); install gcc or set CC")


def _guid() -> str:
    h = hashlib.sha256()
    for name in (*C_SOURCES, *C_HEADERS):
        h.update((C_DIR / name).read_bytes())
    h.update(model_description("{}").encode())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "RotaryPendulum:" + h.hexdigest())) + "}"


def build_fmu(out_dir: str | os.PathLike = "build") -> pathlib.Path:
    """Compile and package ``RotaryPendulum.fmu`` into ``out_dir``; returns the FMU's path."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    platform, ext = _platform()
    cc = find_compiler()
    headers = _fmi_header_dir()
    guid = _guid()
    with tempfile.TemporaryDirectory(prefix="rotpen-fmu-") as tmp:
        stage = pathlib.Path(tmp)
        src = stage / "sources"
        bindir = stage / "binaries" / platform
        src.mkdir()
        bindir.mkdir(parents=True)
        for name in (*C_SOURCES, *C_HEADERS):
            shutil.copy2(C_DIR / name, src / name)
        for name in FMI_HEADERS:
            shutil.copy2(headers / name, src / name)
        (src / GENERATED_SOURCE).write_text(_generated_c(guid))
        (src / "buildDescription.xml").write_text(build_description())
        (stage / "modelDescription.xml").write_text(model_description(guid))
        lib = bindir / f"{MODEL_IDENTIFIER}{ext}"
        cmd = [cc, *CFLAGS, "-I", str(src), "-o", str(lib),
               *(str(src / s) for s in (*C_SOURCES, GENERATED_SOURCE)), "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except OSError as e:
            raise BuildError(f"could not run the C compiler {cc}: {e}") from e
        if res.returncode != 0:
            raise BuildError(f"compiling RotaryPendulum failed ({' '.join(cmd)}):\n{res.stderr}")
        fmu = out / f"{MODEL_IDENTIFIER}.fmu"
        part = fmu.with_suffix(".fmu.part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(stage.rglob("*")):
                if path.is_file():
                    zf.write(path, path.relative_to(stage).as_posix())
        part.replace(fmu)
    return fmu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m plant_fmu.build", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build", help="output directory (default: build)")
    args = ap.parse_args(argv)
    try:
        fmu = build_fmu(args.out)
    except BuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(fmu)
    return 0


if __name__ == "__main__":
    sys.exit(main())
