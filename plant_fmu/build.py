"""Build ``RotaryPendulum.fmu``: a native FMI 2.0 co-simulation FMU of seed Eq. 1 (C, no Python).

``build_fmu(out_dir="build")`` writes ``modelDescription.xml`` and the start-value table
(``resources/rp_starts.bin``: GUID and start values, :mod:`fmukit.starts`) from :data:`VARIABLES`
and packs them with the binary compiled at install (``binaries/<platform>/RotaryPendulum.<so|dll>``:
the model ``plant_fmu/c/pendulum.c``, the generic FMI 2.0 glue of :mod:`fmukit` and the C table
``c/generated/rp_variables.c``, generated from the same :data:`VARIABLES` by ``python -m cosim.generate``),
the sources (with a ``buildDescription.xml``) into ``OUT/RotaryPendulum.fmu``.  Nothing is compiled.

Command line: ``python -m plant_fmu.build [--out DIR] [--platform linux64|win64 ...]``.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import pathlib
import sys
import uuid

import fmukit
from fmukit import BuildError, Var
from fmukit.build import FMI_HEADERS, KIT_DIR, find_compiler
from fmukit.build import fmi_header_dir as _fmi_header_dir
from fmukit.variables import c_double

from .parameters import PHYSICAL, PendulumParameters

__all__ = ["BuildError", "CFLAGS", "DEFAULT_SUBSTEPS", "FMI_HEADERS", "VARIABLES", "VR", "_fmi_header_dir",
           "build_fmu", "find_compiler", "model_description"]

MODEL_IDENTIFIER = "RotaryPendulum"
STEP_SIZE = 0.002  # s, DefaultExperiment stepSize (the controller's sample time)
# RK4 steps per communication step (each h / substeps long).  At 2 ms, 4 substeps keep the angle
# error against DOP853 at 1e-11..3e-11 rad over 3 s (1 substep: 7e-9 rad); benchmarks/bench_plant.py.
# It is also PendulumSimulator's default, so the FMU and the Python reference agree bitwise.
DEFAULT_SUBSTEPS = 4
C_DIR = pathlib.Path(__file__).with_name("c")
C_SOURCES = ("pendulum.c",)
C_HEADERS = ("pendulum.h",)
GENERATED_SOURCE = "rp_variables.c"
GENERATED_HEADER = "rp_variables.h"
GENERATED_DIR = C_DIR / "generated"  # the C table, checked in (python -m cosim.generate writes it)
START_FILE = "rp_starts.bin"  # resources/: the GUID and start values (fmukit.starts)
BINARY_GUID = "{see resources/rp_starts.bin}"  # the compiled table's: the FMU's GUID is data
# how the shipped sources/*.c build on their own (buildDescription.xml says the same)
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-Wall", "-Wextra")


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
        unit = "1" if unit == "-" else unit  # dimensionless: every Real has a unit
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
        v.append(Var(f"{name}_scale", "Real", "parameter", 1.0, "1",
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

# ---------------------------------------------------------------- generated files
def _generated_c(guid: str) -> str:
    """The variable table for the generic glue, and the table of physical parameters (whose
    effective values, nominal x scale, pendulum.c checks)."""
    lines = [fmukit.variables_c(VARIABLES, prefix="rp", struct="PendulumModel", header="pendulum.h", guid=guid)]
    lines += ["const RPPhysical rp_physical[] = {"]
    for name, (lo, hi, lo_in, hi_in, unit, _meaning) in PHYSICAL.items():
        lines.append(
            f'    {{"{name}", offsetof(PendulumModel, {name}), offsetof(PendulumModel, {name}_scale), '
            f'{c_double(lo)}, {c_double(hi)}, {int(lo_in)}, {int(hi_in)}, '
            f'"{unit}"}},'
        )
    lines += ["};", f"const unsigned rp_n_physical = {len(PHYSICAL)};", ""]
    return "\n".join(lines)


def model_description(guid: str) -> str:
    """modelDescription.xml text for :data:`VARIABLES`."""
    return fmukit.model_description(
        VARIABLES, identifier=MODEL_IDENTIFIER, guid=guid, generation_tool="plant_fmu.build", step_size=STEP_SIZE,
        description="Nonlinear Quanser rotary inverted pendulum (seed Eq. 1) with rig mismatch: Coulomb friction, "
                    "voltage dead zone, encoder quantization, measurement noise, parameter scales",
        sources=["fmi2_glue.c", *C_SOURCES, GENERATED_SOURCE])


def _guid() -> str:
    h = hashlib.sha256()
    for path in (*(C_DIR / n for n in (*C_SOURCES, *C_HEADERS)), KIT_DIR / "fmi2_glue.c",
                 KIT_DIR / "fmukit.h"):
        h.update(path.read_bytes())
    h.update(model_description("{}").encode())
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "RotaryPendulum:" + h.hexdigest())) + "}"


def generated_sources() -> dict[str, str]:
    """The generated C files the binary is compiled with (``c/generated/``; GUID and start values
    are read from resources/ at instantiation, so these change only with the table's layout)."""
    return {GENERATED_SOURCE: _generated_c(BINARY_GUID),
            GENERATED_HEADER: fmukit.variables_h(VARIABLES, prefix="rp", defines={"RP_START_FILE": f'"{START_FILE}"'})}


def build_fmu(out_dir: str | os.PathLike = "build", platforms=None) -> pathlib.Path:
    """Pack ``RotaryPendulum.fmu`` into ``out_dir`` with the binaries built at install for ``platforms``
    (default this machine's; ``win64``: built when MinGW-w64 was installed); returns the FMU's path."""
    from fmukit import installed
    from fmukit.starts import start_data

    guid = _guid()
    fmu = fmukit.NativeFMU(
        identifier=MODEL_IDENTIFIER, model_description=model_description(guid),
        sources=[C_DIR / n for n in C_SOURCES], headers=[C_DIR / n for n in C_HEADERS],
        generated=generated_sources(), resources={START_FILE: start_data(list(VARIABLES), guid)})
    return fmukit.build_native(fmu, out_dir, binaries=installed.binaries(MODEL_IDENTIFIER, platforms))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m plant_fmu.build", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build", help="output directory (default: build)")
    ap.add_argument("--platform", action="append", help="a platform to build for (linux64, win64; repeatable; "
                                                        "default: this machine's)")
    args = ap.parse_args(argv)
    try:
        fmu = build_fmu(args.out, args.platform)
    except BuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(fmu)
    return 0


if __name__ == "__main__":
    sys.exit(main())
