"""Both controller FMUs hold a parameter to its declared range (the one variable table,
ihmpc_fmu.fmu.variables): fmi2ExitInitializationMode refuses a value outside it with fmi2Error naming
the parameter, its value and its range, and no doStep runs after."""

from __future__ import annotations

import pytest
from fmi_host import Instance, unzip
from fmpy.fmi1 import FMICallException

H = 0.002

CASES = [
    ({"u_max": 1e300, "u_min": -1e300}, "parameter 'u_min' = ", "outside its allowed range [-24, 0]"),
    ({"u_max": 100.0, "du_max": 100.0}, "parameter 'u_max' = 100", "outside its allowed range [0, 24]"),
    ({"u_min": 2.0}, "parameter 'u_min' = 2", "outside its allowed range [-24, 0]"),
    ({"u_min": 0.5}, "parameter 'u_min' = 0.5", "outside its allowed range [-24, 0]"),
    ({"u_max": 24.0000001}, "parameter 'u_max' = 24.000000", "outside its allowed range [0, 24]"),
    ({"max_bad_samples": 0}, "parameter 'max_bad_samples' = 0", "outside its allowed range [1, 1e+06]"),
    ({"fall_angle": 4.0}, "parameter 'fall_angle' = 4", "outside its allowed range (0, 3.14159)"),
]


@pytest.fixture(scope="module")
def both(controller_unzipped, native_fmu, tmp_path_factory):
    return {"python": controller_unzipped, "native": unzip(native_fmu, tmp_path_factory.mktemp("native_ranges"))}


@pytest.mark.parametrize("which", ["python", "native"])
@pytest.mark.parametrize("params, named, range_text", CASES)
def test_a_value_outside_its_range_is_refused(both, which, params, named, range_text):
    inst = Instance(both[which])
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(**params)
        with pytest.raises(FMICallException):
            inst.fmu.exitInitializationMode()
        line = next((x for x in inst.log if named in x), None)
        assert line is not None and range_text in line, inst.log
        with pytest.raises(FMICallException):
            inst.step(H)  # no controller runs on the refused values
    finally:
        inst.free()


@pytest.mark.parametrize("which", ["python", "native"])
def test_the_range_ends_are_taken(both, which):
    inst = Instance(both[which]).init(start_mode=1, u_min=-24.0, u_max=24.0, du_max=24.0, fall_angle=3.0)
    try:
        inst.set(theta=0.0, alpha=0.05, theta_ref=0.0)
        inst.step(H)
        (vm,) = inst.get("Vm")
        assert abs(vm) <= 24.0
    finally:
        inst.free()
