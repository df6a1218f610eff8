"""IHMPCControllerPy.fmu's C shim (ihmpc_fmu/fmu/shim.c) in front of pythonfmu's binary.

- a Python exception is fmi2Error (pythonfmu says fmi2Fatal), the instance is refused afterwards
  and fmi2FreeInstance never crashes the host (pythonfmu's own free segfaults);
- a C host without Python and without LD_PRELOAD / PYTHONPATH / PYTHONHOME runs the controller and
  gets the same voltages as fmpy in this process;
- libcosim (libcosimpy, in this process) closes the loop with the native plant FMU.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_host import Instance
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from support import C_HOST

from ihmpc_fmu.fmu.build import INNER_LIBRARY

H = 0.002
N_HOST = 500
HOST_SRC = C_HOST / "ctrl_host.c"
FMI_ERROR = 3


@pytest.fixture(scope="module")
def md(controller_unzipped):
    return read_model_description(str(controller_unzipped))


@pytest.fixture(scope="module")
def vr(md):
    return {v.name: v.valueReference for v in md.modelVariables}


def _fresh_instance_steps(controller_unzipped, n=20, name="good"):
    inst = Instance(controller_unzipped, name).init(start_mode=1)
    try:
        vm = []
        for _ in range(n):
            inst.set(theta=0.0, alpha=0.02, theta_ref=0.0)
            inst.step(H)
            vm.append(inst.get("Vm")[0])
    finally:
        inst.free()
    return np.array(vm)


# ------------------------------------------------------------------ packaging
def test_fmu_layout(controller_fmu):
    with zipfile.ZipFile(controller_fmu) as z:
        names = set(z.namelist())
        runtime = dict(line.split("=", 1) for line in z.read("resources/python_runtime.txt").decode().splitlines())
    assert {"binaries/linux64/IHMPCControllerPy.so", f"binaries/linux64/{INNER_LIBRARY}",
            "binaries/win64/IHMPCControllerPy.dll", "sources/shim.c", "sources/README.txt",
            "sources/fmi2Functions.h"} <= names
    assert set(runtime) == {"libpython", "home", "path"}
    assert runtime["home"] == sys.base_prefix
    assert any(Path(p).name == "site-packages" for p in runtime["path"].split(os.pathsep))
    import sysconfig

    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        assert Path(runtime["libpython"]).is_file()


def test_shim_exports_every_fmi2_function(controller_unzipped):
    import ctypes

    lib = ctypes.CDLL(str(controller_unzipped / "binaries" / "linux64" / "IHMPCControllerPy.so"))
    names = """GetTypesPlatform GetVersion SetDebugLogging Instantiate FreeInstance SetupExperiment
        EnterInitializationMode ExitInitializationMode Terminate Reset GetReal GetInteger GetBoolean GetString
        SetReal SetInteger SetBoolean SetString GetFMUstate SetFMUstate FreeFMUstate SerializedFMUstateSize
        SerializeFMUstate DeSerializeFMUstate GetDirectionalDerivative EnterEventMode NewDiscreteStates
        EnterContinuousTimeMode CompletedIntegratorStep SetTime SetContinuousStates GetDerivatives
        GetEventIndicators GetContinuousStates GetNominalsOfContinuousStates SetRealInputDerivatives
        GetRealOutputDerivatives DoStep CancelStep GetStatus GetRealStatus GetIntegerStatus GetBooleanStatus
        GetStringStatus""".split()
    assert len(names) == 44
    for n in names:
        assert hasattr(lib, "fmi2" + n), n
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"


# ------------------------------------------------------------------ errors through fmpy
@pytest.mark.parametrize("params, words", [({"m": 0}, "'m'"), ({"mp": -0.1}, "'mp'")])
def test_bad_parameter_is_an_error_and_the_instance_frees(controller_unzipped, params, words):
    inst = Instance(controller_unzipped, "bad")
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(**params)
        with pytest.raises(FMICallException, match="fmi2ExitInitializationMode") as e:
            inst.fmu.exitInitializationMode()
        assert e.value.status == FMI_ERROR  # not fmi2Fatal
        assert any(words in line for line in inst.log), inst.log
        assert any("Python error in fmi2ExitInitializationMode; instance unusable until fmi2Reset or "
                   "fmi2SetFMUstate" in line for line in inst.log), inst.log
        for call in (lambda: inst.step(H), inst.fmu.terminate):
            with pytest.raises(FMICallException) as e:
                call()
            assert e.value.status == FMI_ERROR
        assert any("fmi2DoStep refused" in line for line in inst.log), inst.log
    finally:
        inst.free()  # pythonfmu's own free segfaults here
    vm = _fresh_instance_steps(controller_unzipped)  # the process and the FMU are still fine
    assert np.all(np.isfinite(vm)) and np.any(vm != 0.0)


def test_wrong_step_size_is_an_error_and_the_instance_frees(controller_unzipped):
    inst = Instance(controller_unzipped, "step").init(start_mode=1)
    try:
        with pytest.raises(FMICallException, match="fmi2DoStep") as e:
            inst.fmu.doStep(0.0, 0.01)
        assert e.value.status == FMI_ERROR
        assert any("Ts = 0.002" in line for line in inst.log), inst.log
        with pytest.raises(FMICallException) as e:
            inst.get("Vm")
        assert e.value.status == FMI_ERROR
    finally:
        inst.free()


def test_many_failed_instances_in_one_process(controller_unzipped):
    # forwarding fmi2FreeInstance after a fatal doStep corrupts the heap: a crash within a few rounds
    for k in range(8):
        inst = Instance(controller_unzipped, f"fail{k}").init(start_mode=1)
        with pytest.raises(FMICallException):
            inst.fmu.doStep(0.0, 0.01)
        inst.free()
        import gc

        gc.collect()
    assert np.all(np.isfinite(_fresh_instance_steps(controller_unzipped, 5)))


def test_errors_reach_the_host_with_debug_logging_off(controller_unzipped):
    inst = Instance(controller_unzipped, "quiet", logging_on=False)
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(m=0)
        with pytest.raises(FMICallException):
            inst.fmu.exitInitializationMode()
    finally:
        inst.free()
    assert any("'m'" in line for line in inst.log), inst.log
    good = Instance(controller_unzipped, "quiet-good", logging_on=False).init(start_mode=1)
    good.free()
    assert not any("controller code loaded" in line for line in good.log), good.log  # ok messages filtered


def test_percent_in_a_message_is_literal(controller_unzipped):
    inst = Instance(controller_unzipped, "pct")
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(preset="a%db%sc")
        with pytest.raises(FMICallException):
            inst.fmu.exitInitializationMode()
    finally:
        inst.free()
    assert any("unknown preset 'a%db%sc'" in line for line in inst.log), inst.log


# ------------------------------------------------------------------ a C host without Python
@pytest.fixture(scope="module")
def host(tmp_path_factory):
    from plant_fmu.build import _fmi_header_dir, find_compiler

    exe = tmp_path_factory.mktemp("ctrl_host") / "ctrl_host"
    res = subprocess.run([find_compiler(), "-std=c99", "-O2", "-D_POSIX_C_SOURCE=200809L", "-I",
                          str(_fmi_header_dir()), "-o", str(exe), str(HOST_SRC), "-ldl"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


def _bare_env():
    return {k: v for k, v in os.environ.items() if k != "LD_PRELOAD" and not k.startswith("PYTHON")}


def _host_args(host, controller_unzipped, md, vr, *params):
    lib = controller_unzipped / "binaries" / "linux64" / "IHMPCControllerPy.so"
    return [str(host), str(lib), md.guid, (controller_unzipped / "resources").resolve().as_uri(),
            f"{vr['theta']},{vr['alpha']},{vr['theta_ref']}", str(vr["Vm"]), *params]


def _host_input(n):
    return "".join(f"0 {0.02!r} 0\n" for _ in range(n))


def test_c_host_without_python_environment_equals_fmpy(host, controller_unzipped, md, vr):
    args = _host_args(host, controller_unzipped, md, vr, f"I:{vr['start_mode']}=1")
    res = subprocess.run(args, input=_host_input(N_HOST), capture_output=True, text=True, env=_bare_env(),
                         timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[-1] == "freed" and not any(line.startswith("FAILED") for line in lines), res.stdout[-2000:]
    got = np.array([float(s) for s in lines[:-1]])
    want = _fresh_instance_steps(controller_unzipped, N_HOST, "fmpy")
    assert got.shape == (N_HOST,)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.any(got != 0.0) and np.ptp(got) > 0.1


def test_c_host_bad_parameter_is_an_error_and_frees(host, controller_unzipped, md, vr):
    res = subprocess.run(_host_args(host, controller_unzipped, md, vr, f"I:{vr['start_mode']}=1", f"I:{vr['m']}=0"),
                         input=_host_input(5), capture_output=True, text=True, env=_bare_env(), timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ["FAILED fmi2ExitInitializationMode(c) 3", "freed"], res.stdout
    # the host turned debug logging off: the cause is logged all the same
    assert "'m'" in res.stderr and "instance unusable until fmi2Reset" in res.stderr, res.stderr


def test_c_host_exits_cleanly_every_time(host, controller_unzipped, md, vr):
    # pythonfmu finalizes the Python it started at exit and crashed ~1 run in 5: the shim starts it
    args = _host_args(host, controller_unzipped, md, vr, f"I:{vr['start_mode']}=1")
    procs = [subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=_bare_env())
             for _ in range(4)]
    for p in procs:
        out, err = p.communicate(_host_input(3), timeout=120)
        assert p.returncode == 0 and out.splitlines()[-1] == "freed", (p.returncode, out, err)


# ------------------------------------------------------------------ libcosim
def test_libcosim_closed_loop_balances(controller_fmu, plant_fmu, vr):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    from plant_fmu.build import VR as PVR

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=int(round(H * 1e9)))
    c = ex.add_local_slave(CosimLocalSlave(fmu_path=str(controller_fmu), instance_name="controller"))
    p = ex.add_local_slave(CosimLocalSlave(fmu_path=str(plant_fmu), instance_name="plant"))
    assert ex.real_initial_value(p, PVR["alpha0"], 0.05)
    assert ex.integer_initial_value(c, vr["start_mode"], 1)
    ex.connect_real_variables(p, PVR["theta"], c, vr["theta"])
    ex.connect_real_variables(p, PVR["alpha"], c, vr["alpha"])
    ex.connect_real_variables(c, vr["Vm"], p, PVR["Vm"])
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(int(2.0e9))
    (alpha,) = obs.last_real_values(p, [PVR["alpha"]])
    (vm,) = obs.last_real_values(c, [vr["Vm"]])
    (mode,) = obs.last_integer_values(c, [vr["mode"]])
    assert abs(alpha) < math.radians(5) and mode == 1 and math.isfinite(vm)
