"""What FMI tools we did not write read in the three FMUs (docs/fmi-tools.md): honest step-size
capability, structural values read-only, held outputs discrete, a unit on every Real, binaries with
their run bit, fmu-manipulation-toolbox's check clean, OMSimulator's leftover step taken; and our own
master keeps setting a variant's structural values."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_host import Instance, fails
from fmpy import read_model_description

from cosim.errors import UserError
from cosim.fmu import FMUComponent

H = 0.002


@pytest.fixture(scope="module", params=["plant", "controller", "controller_py"])
def any_fmu(request, fmus):
    return request.param, fmus[request.param]


def test_every_real_has_a_unit_the_fmu_defines(any_fmu):
    _key, path = any_fmu
    md = read_model_description(str(path))
    defined = {u.name for u in md.unitDefinitions}
    reals = [v for v in md.modelVariables if v.type == "Real"]
    assert reals and all(v.unit in defined for v in reals), [v.name for v in reals if v.unit not in defined]


def test_step_size_capability_says_what_the_fmu_does(any_fmu):
    key, path = any_fmu
    cs = read_model_description(str(path)).coSimulation
    # the plant integrates any step; a controller samples every Ts, one doStep a sample
    assert cs.canHandleVariableCommunicationStepSize == (key == "plant")


def test_held_outputs_are_discrete_and_binaries_have_the_run_bit(any_fmu):
    key, path = any_fmu
    md = read_model_description(str(path))
    outputs = {v.name: v.variability for v in md.modelVariables if v.causality == "output"}
    if key == "plant":
        assert outputs["theta"] == outputs["alpha_true"] == "continuous"
    else:
        assert set(outputs.values()) == {"discrete"} and {"Vm", "delta_y_theta", "delta_un_1", "cost"} <= set(outputs)
    with zipfile.ZipFile(path) as z:
        modes = {i.filename: (i.external_attr >> 16) & 0o777 for i in z.infolist()
                 if i.filename.startswith("binaries/")}
    assert modes and all(m == 0o755 for m in modes.values()), modes


def test_fmu_manipulation_toolbox_finds_nothing(any_fmu):
    tool = shutil.which("fmutool") or shutil.which("fmutool", path=str(Path(sys.executable).parent))
    if tool is None:
        pytest.skip("fmu-manipulation-toolbox (fmutool) is not installed")
    _key, path = any_fmu
    r = subprocess.run([tool, "-input", str(path), "-check"], capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    assert r.returncode == 0 and "compliant with FMI-2.0" in out and "No semantic error" in out, out[-2000:]
    assert "ERROR" not in out and "WARNING" not in out, out[-2000:]


def test_structural_values_are_read_only_with_their_built_value(fmus):
    nat = {v.name: v for v in read_model_description(str(fmus["controller"])).modelVariables}
    py = {v.name: v for v in read_model_description(str(fmus["controller_py"])).modelVariables}
    for name in ("m", "Ts", "Qy_alpha", "Qk[9]", "preset", "tuning", "balance", "io_delay"):
        assert (nat[name].causality, nat[name].initial, nat[name].start) == ("calculatedParameter", "approx",
                                                                             py[name].start), name
        assert py[name].causality == "parameter"  # the Python FMU rebuilds its controller from them
    assert nat["m"].description.endswith("cosim build --set controller.m=VALUE")
    assert (nat["u_max"].causality, nat["start_mode"].causality) == ("parameter", "parameter")  # settable
    assert (nat["delta_un_1"].unit, nat["delta_i"].unit, nat["cost"].unit, nat["Si"].unit) == ("rad", "rad/s", "1",
                                                                                               "s2/rad2")


@pytest.mark.parametrize("key", ["controller", "controller_py"])
def test_a_leftover_sliver_before_the_stop_time_is_held(key, fmus, tmp_path):
    """OMSimulator ends a run with a leftover step of ~1e-13 s: no sample, the outputs held, no error;
    any other step than Ts is still refused."""
    from fmi_host import unzip

    inst = Instance(unzip(fmus[key], tmp_path / key), logging_on=False).init(start_mode=1)
    inst.set(theta=0.01, alpha=0.02, theta_ref=0.0)
    for _ in range(3):
        inst.step(H)
    held = inst.get("Vm", "mode", "cost")
    inst.step(2e-13)
    assert inst.get("Vm", "mode", "cost") == held
    assert "0.003" in fails(inst, inst.fmu.doStep, inst.t, 0.003)
    inst.free()


def test_our_master_sets_a_variants_structural_values_and_refuses_others(fmus):
    comp = FMUComponent(fmus["controller"], "controller")
    try:
        comp.instantiate()
        comp.setup_experiment(0.0, 1.0)
        built = int(comp.variable("m").start)
        comp.set_value("m", built, "--set controller.m")  # what the variant carries: accepted, not set
        comp.set_value("preset", "srv02-rotpen", "scenario")
        with pytest.raises(UserError, match=r"--set controller.m: 'm' = 7 cannot be set: it is structural in "
                                            r"controller \(IHMPCController.fmu\)"):
            comp.set_value("m", 7, "--set controller.m")
    finally:
        comp.close()


def test_a_variant_runs_with_its_structural_values_set_by_the_scenario(fmus, tmp_path):
    from cosim import scenario as scenario_mod
    from cosim.runner import run_scenario

    scn = scenario_mod.load("balance", ["scenario.duration=0.5", "controller.m=12", "controller.preset=srv02-rotpen"])
    res, _summary = run_scenario(scn, None, fmu_dir=fmus["dir"])
    assert res.error is None and np.all(res["mode"] == 1)
