"""IHMPCControllerPy.fmu against FMI 2.0 rules a host relies on : instantiation
arguments, doStep arguments and times, what may be set when, recovery after fmi2Error, strings."""

from __future__ import annotations

import ctypes
import json
import math
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from fmi_host import Instance
from fmpy.fmi1 import FMICallException
from support import TESTS

H = 0.002
FMI_ERROR = 3


def _errors(inst):
    return [line for line in inst.log if line.startswith("logStatusError")]


def _steps(inst, n, alpha=0.02):
    vm = []
    for _ in range(n):
        inst.set(theta=0.0, alpha=alpha, theta_ref=0.0)
        inst.step(H)
        vm.append(inst.get("Vm")[0])
    return np.array(vm)


@pytest.fixture(scope="module")
def reference_vm(controller_unzipped):
    inst = Instance(controller_unzipped, "reference").init(start_mode=1)
    try:
        return _steps(inst, 20)
    finally:
        inst.free()


# ------------------------------------------------------------------ fmi2Instantiate
_BAD_LOCATIONS = """
import json, sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from fmi_host import Instance
unzipped, empty = Path(sys.argv[2]), Path(sys.argv[3])
cases = {"missing": (empty / "nowhere" / "resources").as_uri(), "no_slave": empty.as_uri(),
         "not_a_uri": "not a uri", "unzip_root": unzipped.as_uri()}
out = {}
for case, location in cases.items():
    try:
        Instance(unzipped, case, resource_location=location.encode())
        out[case] = "instantiated"
    except RuntimeError as e:
        out[case] = str(e)
print(json.dumps(out))
"""


def test_bad_resource_location_is_null_with_a_message(controller_unzipped, tmp_path):
    # in a child process: pythonfmu alone segfaults the host here
    res = subprocess.run([sys.executable, "-c", _BAD_LOCATIONS, str(TESTS), str(controller_unzipped), str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, (res.returncode, res.stderr[-2000:])
    out = json.loads(res.stdout.splitlines()[-1])
    assert "returned NULL" in out["missing"] and "does not exist" in out["missing"], out
    assert "holds no controller slave" in out["no_slave"], out
    assert "'not a uri' is not a file: URI" in out["not_a_uri"], out
    assert "is the FMU's unzip folder, not its resources folder" in out["unzip_root"], out
    assert f"pass {controller_unzipped}/resources" in out["unzip_root"], out


@pytest.mark.parametrize("kwargs, words", [
    ({"guid": "{00000000-0000-0000-0000-000000000000}"}, "GUID '{00000000-0000-0000-0000-000000000000}' does not "
                                                         "match"),
    ({"fmu_type": 0}, "fmuType 0 refused: this FMU supports co-simulation only"),
])
def test_wrong_guid_or_model_exchange_is_refused(controller_unzipped, kwargs, words):
    with pytest.raises(RuntimeError, match="returned NULL") as e:
        Instance(controller_unzipped, "wrong", **kwargs)
    assert words in str(e.value)


def test_a_missing_guid_file_is_refused_with_its_path(controller_unzipped, tmp_path):
    """The shim (one binary, compiled at install) takes the FMU's GUID from resources/shim_guid.txt."""
    copy = tmp_path / "no_guid"
    shutil.copytree(controller_unzipped, copy)
    (copy / "resources" / "shim_guid.txt").unlink()
    with pytest.raises(RuntimeError, match="returned NULL") as e:
        Instance(copy, "no-guid", resource_location=(copy / "resources").as_uri().encode())
    assert f"cannot read the FMU's GUID from {copy.resolve()}/resources/shim_guid.txt" in str(e.value)


def test_percent_encoded_resource_location_is_decoded(controller_unzipped, tmp_path, reference_vm):
    spaced = tmp_path / "with space"
    spaced.symlink_to(controller_unzipped, target_is_directory=True)
    inst = Instance(spaced, "spaced", resource_location=(spaced / "resources").as_uri().encode())
    try:
        assert "%20" in (spaced / "resources").as_uri()
        inst.init(start_mode=1)
        np.testing.assert_array_equal(_steps(inst, 20), reference_vm)
    finally:
        inst.free()


# ------------------------------------------------------------------ fmi2DoStep
@pytest.mark.parametrize("t, h", [(math.nan, H), (math.inf, H), (0.0, math.nan), (0.0, math.inf), (0.0, -H)])
def test_non_finite_step_arguments_are_an_error(controller_unzipped, reference_vm, t, h):
    inst = Instance(controller_unzipped, "nan").init(start_mode=1)
    try:
        with pytest.raises(FMICallException) as e:
            inst.fmu.doStep(t, h)
        assert e.value.status == FMI_ERROR
        assert "must be finite, the step > 0" in _errors(inst)[-1], inst.log
        np.testing.assert_array_equal(_steps(inst, 20), reference_vm)  # refused before Python: still usable
    finally:
        inst.free()


@pytest.mark.parametrize("t0", [math.nan, math.inf])
def test_non_finite_start_time_is_an_error(controller_unzipped, reference_vm, t0):
    inst = Instance(controller_unzipped, "nan-start")
    try:
        with pytest.raises(FMICallException) as e:
            inst.fmu.setupExperiment(startTime=t0)
        assert e.value.status == FMI_ERROR
        assert "fmi2SetupExperiment: startTime = " in _errors(inst)[-1] and "must be finite" in _errors(inst)[-1]
        inst.init(start_mode=1)  # refused before Python: still usable
        np.testing.assert_array_equal(_steps(inst, 20), reference_vm)
    finally:
        inst.free()


@pytest.mark.parametrize("t0", [1e5, 1e6, 1e8])
def test_large_start_times_with_steps_from_time_differences(controller_unzipped, reference_vm, t0):
    inst = Instance(controller_unzipped, "late").init(start_time=t0, start_mode=1)
    try:
        vm = []
        for k in range(20):  # a master that computes t_k = t0 + k h and h = t_(k+1) - t_k
            t, t_next = t0 + k * H, t0 + (k + 1) * H
            inst.set(theta=0.0, alpha=0.02, theta_ref=0.0)
            inst.fmu.doStep(t, t_next - t)
            vm.append(inst.get("Vm")[0])
        assert not _errors(inst), inst.log
        np.testing.assert_array_equal(vm, reference_vm)
    finally:
        inst.free()


@pytest.mark.parametrize("t, h, words", [
    (1e5, 0.0021, "doStep of 0.0021 s at t = 100000.0 s; the controller samples every Ts = 0.002 s"),
    (1e5 + 0.1, H, "doStep at t = 100000.1 s, expected t = 100000.0 s (the FMU's time; tolerance 0.0001 s)"),
])
def test_wrong_step_or_time_at_a_large_time_says_what_was_expected(controller_unzipped, t, h, words):
    inst = Instance(controller_unzipped, "wrong-time").init(start_time=1e5, start_mode=1)
    try:
        with pytest.raises(FMICallException):
            inst.fmu.doStep(t, h)
        assert any(words in line for line in _errors(inst)), inst.log
    finally:
        inst.free()


# ------------------------------------------------------------------ what may be set when
@pytest.mark.parametrize("name, value, words", [
    ("m", 5, "parameter 'm' is fixed; it can be set only before fmi2ExitInitializationMode (now step mode)"),
    ("R", 2.0, "parameter 'R' is fixed"),
    ("preset", "qube-servo2", "parameter 'preset' is fixed"),
    ("Vm", 1.0, "'Vm' is an output and cannot be set"),
    ("bundle_path", "/elsewhere", "'bundle_path' is a local variable and cannot be set"),
])
def test_setting_a_fixed_parameter_or_an_output_in_step_mode_is_an_error(controller_unzipped, reference_vm,
                                                                         name, value, words):
    inst = Instance(controller_unzipped, "late-set").init(start_mode=1)
    try:
        state = inst.fmu.getFMUstate()
        (held,) = inst.get(name)
        with pytest.raises(FMICallException) as e:
            inst.set(**{name: value})
        assert e.value.status == FMI_ERROR
        assert any(words in line for line in _errors(inst)), inst.log
        inst.fmu.setFMUstate(state)  # recovery; the value was never taken
        inst.fmu.freeFMUstate(state)
        assert inst.get(name) == [held]
        np.testing.assert_array_equal(_steps(inst, 20), reference_vm)
    finally:
        inst.free()


def test_parameters_can_be_set_before_and_during_initialization(controller_unzipped):
    inst = Instance(controller_unzipped, "early-set")
    try:
        inst.set(R=2.0)  # instantiated
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(m=5)  # initialization mode
        inst.fmu.exitInitializationMode()
        assert inst.get("R", "m") == [2.0, 5]
    finally:
        inst.free()


# ------------------------------------------------------------------ recovery after fmi2Error
def _unknown_value_reference(inst):
    inst.fmu.setReal([99999], [1.0])


def _bad_blob(inst):
    inst.fmu.deSerializeFMUstate(b"\x00 not a state")


def _bad_step(inst):
    inst.fmu.doStep(inst.t, 0.01)


@pytest.mark.parametrize("fault", [_unknown_value_reference, _bad_blob, _bad_step])
def test_reset_works_after_an_error(controller_unzipped, reference_vm, fault):
    inst = Instance(controller_unzipped, "reset").init(start_mode=1)
    try:
        _steps(inst, 5)
        with pytest.raises(FMICallException) as e:
            fault(inst)
        assert e.value.status == FMI_ERROR
        if fault is _bad_blob:  # a refused state: the instance keeps its own and goes on (as the native FMU)
            assert inst.get("Vm")[0] == reference_vm[4] and _steps(inst, 15)[-1] == reference_vm[19]
        else:
            with pytest.raises(FMICallException):
                inst.get("Vm")  # the error state until recovery
        inst.fmu.reset()
        inst.init(start_mode=1)
        np.testing.assert_array_equal(_steps(inst, 20), reference_vm)
    finally:
        inst.free()


@pytest.mark.parametrize("fault", [_unknown_value_reference, _bad_blob, _bad_step])
def test_set_fmu_state_works_after_an_error(controller_unzipped, fault):
    inst = Instance(controller_unzipped, "restore").init(start_mode=1, R=2.0)
    try:
        _steps(inst, 10)
        state, t_saved = inst.fmu.getFMUstate(), inst.t
        blob = inst.fmu.serializeFMUstate(state)
        want = _steps(inst, 20)
        with pytest.raises(FMICallException):
            fault(inst)
        inst.fmu.setFMUstate(state)
        inst.t = t_saved
        got = _steps(inst, 20)
        with pytest.raises(FMICallException):
            fault(inst)
        restored = inst.fmu.deSerializeFMUstate(blob)  # a serialized state recovers as well
        inst.fmu.freeFMUstate(state)
        inst.fmu.setFMUstate(restored)
        inst.fmu.freeFMUstate(restored)
        inst.t = t_saved
        again = _steps(inst, 20)
        assert inst.get("R") == [2.0]
    finally:
        inst.free()
    # piqp's warm start is outside the FMU state: equal to the solver's tolerance (as test_controller_fmu)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)
    np.testing.assert_allclose(again, want, rtol=0, atol=1e-8)


# ------------------------------------------------------------------ strings
def test_invalid_utf8_in_set_string_is_a_clear_error(controller_unzipped):
    inst = Instance(controller_unzipped, "utf8")
    try:
        vr = inst.vars["preset"].valueReference
        with pytest.raises(FMICallException) as e:
            inst.fmu.fmi2SetString(inst.fmu.component, (ctypes.c_uint * 1)(vr), 1,
                                   (ctypes.c_char_p * 1)(b"srv02\xff\xfe"))
        assert e.value.status == FMI_ERROR
        assert f"fmi2SetString: the value for value reference {vr} is not valid UTF-8" in _errors(inst)[-1]
        assert not any("AttributeError" in line for line in inst.log), inst.log
        inst.init(preset="qube-servo2", start_mode=1)  # refused before Python: the instance goes on
        assert inst.get("preset") == ["qube-servo2"]
    finally:
        inst.free()


# ------------------------------------------------------------------ bundle_path
def test_bundle_path_is_calculated_at_run_time_and_leaks_no_build_path(controller_unzipped):
    root = ET.parse(controller_unzipped / "modelDescription.xml").getroot()
    (sv,) = [v for v in root.iter("ScalarVariable") if v.get("name") == "bundle_path"]
    assert (sv.get("causality"), sv.get("variability"), sv.get("initial")) == ("local", "fixed", "calculated")
    assert sv.find("String").get("start") is None
    text = (controller_unzipped / "modelDescription.xml").read_text()
    assert "pythonfmu_" not in text and "/tmp" not in text
    inst = Instance(controller_unzipped, "bundle")
    try:
        before = inst.get("bundle_path")
        inst.init(start_mode=1)
        assert inst.get("bundle_path") == before == [str((controller_unzipped / "resources").resolve())]
    finally:
        inst.free()


# ------------------------------------------------------------------ a damaged FMU
_LOAD_TRUNCATED = """
import sys
sys.path.insert(0, sys.argv[1])
from fmi_host import Instance
try:
    Instance(sys.argv[2], "truncated", resource_location=("file://" + sys.argv[2] + "/resources").encode())
except RuntimeError as e:
    print(e)
"""


def test_truncated_pythonfmu_library_is_null_with_a_message(controller_unzipped, tmp_path):
    from ihmpc_fmu.fmu.build import INNER_LIBRARY

    copy = tmp_path / "fmu"
    shutil.copytree(controller_unzipped, copy, symlinks=True)
    inner = copy / "binaries" / "linux64" / INNER_LIBRARY
    inner.write_bytes(inner.read_bytes()[: inner.stat().st_size // 2])
    res = subprocess.run([sys.executable, "-c", _LOAD_TRUNCATED, str(TESTS), str(copy)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, (res.returncode, res.stderr[-2000:])  # not SIGBUS
    assert f"cannot load {inner}: the file is truncated or damaged" in res.stdout, res.stdout
