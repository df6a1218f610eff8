"""The generic FMI 2.0 glue and the variable table (fmukit), exercised through the plant FMU,
which is nothing but pendulum.c and its table over the glue."""

from __future__ import annotations

import ctypes
import math
import subprocess

import pytest
from fmi_host import Instance, fails, resign_state, unzip

from fmukit import Var, model_description, variables_c
from fmukit.build import find_compiler, fmi_header_dir


@pytest.fixture(scope="module")
def plant_dir(plant_fmu, tmp_path_factory):
    return unzip(plant_fmu, tmp_path_factory.mktemp("plant_unzipped"))


def test_table_errors_name_the_variable():
    with pytest.raises(ValueError, match="'x': unit 'furlong'"):
        Var("x", "Real", "parameter", 1.0, "furlong", "")
    with pytest.raises(ValueError, match="'x': causality 'independent'"):
        Var("x", "Real", "independent", 1.0, None, "")
    local = Var("x", "String", "local", None, None, "")  # in a modelDescription (the Python FMU's), not in C
    assert (local.variability, local.initial) == ("fixed", "calculated")
    with pytest.raises(ValueError, match="serves no local variables"):
        variables_c([local], prefix="p", struct="S", header="h.h", guid="{}")
    twice = [Var("x", "Real", "input", 0.0, None, ""), Var("x", "Real", "output", None, None, "")]
    with pytest.raises(ValueError, match=r"declared twice: \['x'\]"):
        variables_c(twice, prefix="p", struct="S", header="h.h", guid="{}")
    with pytest.raises(ValueError, match="declared twice"):
        model_description(twice, identifier="M", guid="{}", description="", sources=[], generation_tool="t",
                          step_size=0.002)


def test_function_prefix_links_under_the_models_name(plant_dir, tmp_path):
    """FMI2_FUNCTION_PREFIX (FMI 2.0 section 2.1.1): the shipped sources export RotaryPendulum_fmi2DoStep
    and no bare fmi2 names, so a tool can link several source FMUs into one binary."""
    src = plant_dir / "sources"
    lib = tmp_path / "prefixed.so"
    r = subprocess.run([find_compiler(), "-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off",
                        "-DFMI2_FUNCTION_PREFIX=RotaryPendulum_", "-I", str(src), "-o", str(lib),
                        *map(str, sorted(src.glob("*.c"))), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    syms = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True).stdout
    names = {line.split()[-1] for line in syms.splitlines()}
    assert "RotaryPendulum_fmi2DoStep" in names and "RotaryPendulum_fmi2Instantiate" in names
    assert not {n for n in names if n.startswith("fmi2")}
    assert fmi_header_dir().is_dir()


def test_time_tolerance_is_relative_at_large_start_times(plant_dir):
    p = Instance(plant_dir, "plant").init(start_time=1e6, alpha0=0.1)
    for _ in range(3):
        p.step(0.002)
    assert p.t == pytest.approx(1e6 + 0.006)
    msg = fails(p, p.fmu.doStep, p.t + 0.002, 0.002)  # a skipped step is still refused
    assert "out of order" in msg and "steps must be consecutive" in msg
    p.free()


@pytest.mark.parametrize("t, h, message", [(math.nan, 0.002, "currentCommunicationPoint = nan s is not finite"),
                                           (math.inf, 0.002, "is not finite"),
                                           (0.0, math.nan, "communicationStepSize = nan s must be finite"),
                                           (0.0, -0.002, "must be finite and > 0")])
def test_non_finite_times_are_refused(plant_dir, t, h, message):
    p = Instance(plant_dir, "plant").init(alpha0=0.1)
    assert message in fails(p, p.fmu.doStep, t, h)
    p.step(0.002)  # and the instance goes on
    p.free()


def test_fixed_parameters_outputs_and_modes(plant_dir):
    p = Instance(plant_dir, "plant").init(alpha0=0.1)
    vr = p.vars["mp"].valueReference
    assert "parameter 'mp' is fixed" in fails(p, p.fmu.setReal, [vr], [0.2])
    assert "'theta' is an output and cannot be set" in fails(p, p.fmu.setReal, [p.vars["theta"].valueReference],
                                                              [1.0])
    assert "unknown value reference 99999" in fails(p, p.fmu.getReal, [99999])
    assert "is not of this type (it is Integer)" in fails(p, p.fmu.getReal, [p.vars["substeps"].valueReference])
    p.free()


def test_state_with_non_finite_values_is_refused_and_errors_recover(plant_dir):
    p = Instance(plant_dir, "plant").init(alpha0=0.1)
    p.step(0.002)
    state = p.fmu.getFMUstate()
    blob = bytearray(p.fmu.serializeFMUstate(state))
    good = p.get("alpha_true")[0]
    # the model's x[1] (alpha) inside the serialized bytes: overwrite every copy of its value with NaN
    needle = ctypes.c_double(good).value.hex()
    raw = bytes(ctypes.c_double(good))
    assert raw in blob, needle
    bad = resign_state(bytes(blob).replace(raw, bytes(ctypes.c_double(math.nan))))
    msg = fails(p, p.fmu.deSerializeFMUstate, bad)
    assert "not finite" in msg
    assert p.get("alpha_true")[0] == good  # nothing changed
    # an error mode (a non-finite input makes doStep fail) is left through fmi2SetFMUstate ...
    p.set(Vm=math.nan)
    assert "input 'Vm' = nan V is not finite" in fails(p, p.fmu.doStep, p.t, 0.002)
    assert "not allowed in error" in fails(p, p.fmu.doStep, p.t, 0.002)
    p.fmu.setFMUstate(state)
    p.set(Vm=0.0)
    p.step(0.002)
    # ... and through fmi2Reset
    p.set(Vm=math.nan)
    fails(p, p.fmu.doStep, p.t, 0.002)
    p.fmu.reset()
    p.init(alpha0=0.2)
    assert p.get("alpha_true")[0] == 0.2
    p.fmu.freeFMUstate(state)
    p.free()
