"""IHMPCControllerPy.fmu: the library behind FMI, loaded by fmpy in this process."""

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_host import Instance
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from cosim.closed_loop import simulate as library_loop
from cosim.signals import square_wave
from plant_fmu import PendulumParameters

H = 0.002
SLACKS = ("delta_y_theta", "delta_y_alpha", "delta_un_1", "delta_un_2", "delta_i")


@pytest.fixture(scope="module")
def balance_run():
    p = PendulumParameters.preset()
    return library_loop(p, 3.0, x0=[0.0, math.radians(3), 0.0, 0.0],
                        theta_ref=square_wave(math.radians(20), 2.0, start=0.5))


def drive(inst, run, n=None):
    """Feed the library run's measurements into the FMU; return its outputs per sample."""
    n = len(run["time"]) if n is None else n
    rows = []
    for k in range(n):
        inst.set(theta=run["theta"][k], alpha=run["alpha"][k], theta_ref=run["theta_ref"][k])
        inst.step(H)
        rows.append(inst.get("Vm", "mode", "qp_status", *SLACKS))
    return np.array(rows, dtype=float)


def test_validate_fmu_reports_no_problems(controller_fmu):
    assert validate_fmu(str(controller_fmu)) == []


def test_model_description_follows_the_contract(controller_unzipped):
    inst = Instance(controller_unzipped)
    try:
        v = inst.vars
        assert {n for n in v if v[n].causality == "input"} == {"theta", "alpha", "theta_ref"}
        outputs = {n for n in v if v[n].causality == "output"}
        assert {"Vm", "mode", "cost", "qp_status", "qp_iterations", "solve_time", *SLACKS} <= outputs
        assert v["Vm"].unit == "V" and v["theta"].unit == "rad" and v["solve_time"].unit == "s"
        for name in ("m", "Ts", "Qy_theta", "Qy_alpha", "R", "Sy_theta", "Sy_alpha", "Sun_1", "Sun_2", "Si",
                     "u_min", "u_max", "du_max", "Qk[1]", "Qk[9]", "Rk[2]", "Rm", "mp", "Lp", "Beq"):
            assert v[name].causality == "parameter", name
        assert inst.md.defaultExperiment.stepSize == "0.002" or float(inst.md.defaultExperiment.stepSize) == H
    finally:
        inst.free()


def test_code_is_loaded_from_the_fmus_own_resources(controller_unzipped):
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        (bundle,) = inst.get("bundle_path")
        assert Path(bundle) == (Path(controller_unzipped) / "resources").resolve()
        assert any(str((Path(controller_unzipped) / "resources").resolve()) in line for line in inst.log)
    finally:
        inst.free()
    import ihmpc_fmu  # the test process's own copy is untouched

    assert Path(ihmpc_fmu.__file__).resolve().parent != Path(bundle) / "ihmpc_fmu"


def test_outputs_equal_the_library_on_the_same_inputs(controller_unzipped, balance_run):
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        got = drive(inst, balance_run)
    finally:
        inst.free()
    want = np.column_stack([balance_run[k] for k in ("Vm", "mode", "qp_status", *SLACKS)])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.ptp(got[:, 0]) > 1.0  # the run really moved the voltage


def test_swing_up_outputs_equal_the_library(controller_unzipped):
    p = PendulumParameters.preset()
    run = library_loop(p, 3.0)  # from hanging: swing-up, then the catch
    assert (run["mode"] == 1).any() and run["mode"][0] == 0
    inst = Instance(controller_unzipped).init()
    try:
        got = drive(inst, run)
    finally:
        inst.free()
    np.testing.assert_allclose(got[:, 0], run["Vm"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got[:, 1], run["mode"])


def test_get_and_set_fmu_state_cover_the_controller(controller_unzipped, balance_run):
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        drive(inst, balance_run, 300)
        state = inst.fmu.getFMUstate()
        t_saved = inst.t
        tail = {k: v[300:500] for k, v in balance_run.items()}
        first = drive(inst, tail)
        inst.fmu.setFMUstate(state)
        inst.t = t_saved
        second = drive(inst, tail)
        inst.fmu.freeFMUstate(state)
    finally:
        inst.free()
    # piqp keeps its proximal parameters between solves, outside the FMU state: a restored
    # state reproduces the run to the solver's tolerance (measured: 9e-10), not bit for bit.
    np.testing.assert_allclose(first, second, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(first[:, 1], second[:, 1])


def test_reset_gives_a_fresh_controller(controller_unzipped, balance_run):
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        fresh = drive(inst, balance_run, 200)
        inst.fmu.reset()
        inst.init(start_mode=1)
        again = drive(inst, balance_run, 200)
    finally:
        inst.free()
    np.testing.assert_array_equal(fresh, again)


def test_several_instances_in_one_process(controller_unzipped, balance_run):
    a = Instance(controller_unzipped, "a").init(start_mode=1)
    b = Instance(controller_unzipped, "b").init(start_mode=1, Qy_alpha=300.0)
    alone = Instance(controller_unzipped, "alone").init(start_mode=1)
    try:
        rows_a, rows_b = [], []
        for k in range(200):
            for inst, rows in ((a, rows_a), (b, rows_b)):
                inst.set(theta=balance_run["theta"][k], alpha=balance_run["alpha"][k],
                         theta_ref=balance_run["theta_ref"][k])
                inst.step(H)
                rows.append(inst.get("Vm")[0])
        ref = drive(alone, balance_run, 200)[:, 0]
    finally:
        for inst in (a, b, alone):
            inst.free()
    np.testing.assert_array_equal(rows_a, ref)
    assert np.max(np.abs(np.array(rows_b) - ref)) > 1e-6  # b's own tuning


@pytest.mark.parametrize(
    "params, words",
    [({"m": 0}, "'m'"), ({"u_min": 5.0, "u_max": -5.0}, "'u_min'"), ({"du_max": -1.0}, "'du_max'"),
     ({"mp": -0.1}, "'mp'"), ({"preset": "segway"}, "unknown preset 'segway'"),
     ({"tuning": "fast"}, "'tuning'"), ({"start_mode": 7}, "'start_mode'")],
)
def test_bad_parameter_is_an_fmi_error_with_the_cause_logged(controller_unzipped, params, words):
    inst = Instance(controller_unzipped)
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set(**params)
        with pytest.raises(FMICallException, match="fmi2ExitInitializationMode"):
            inst.fmu.exitInitializationMode()
        assert any(words in line for line in inst.log), inst.log
        with pytest.raises(FMICallException):
            inst.step(H)  # no controller: doStep refuses instead of crashing
    finally:
        inst.free()


@pytest.mark.parametrize("t, h, words", [(0.0, 0.01, "Ts = 0.002"), (0.5, H, "expected t = 0.0")])
def test_wrong_step_size_and_time_are_refused(controller_unzipped, t, h, words):
    # a refused doStep leaves the instance in the error state until fmi2Reset or fmi2SetFMUstate,
    # so each case has its own instance
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        with pytest.raises(FMICallException):
            inst.fmu.doStep(t, h)
        assert any(words in line for line in inst.log), inst.log
    finally:
        inst.free()


def test_nan_measurement_holds_the_input_then_faults_to_zero(controller_unzipped, balance_run):
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        good = drive(inst, balance_run, 100)
        held = []
        for _ in range(30):
            inst.set(theta=0.0, alpha=float("nan"), theta_ref=0.0)
            inst.step(H)
            held.append(inst.get("Vm", "mode"))
        held = np.array(held)
    finally:
        inst.free()
    assert np.all(np.isfinite(held))
    np.testing.assert_array_equal(held[:5, 0], good[-1, 0])  # held for max_bad_samples samples
    assert held[4, 1] == 1 and held[5, 1] == 2  # then the fault latches
    assert held[-1, 0] == 0.0 and np.all(np.abs(np.diff(held[:, 0])) <= 1.0 + 1e-12)


# ------------------------------------------------------------------ the variable table, the bundle
def _declared(fmu_or_dir):
    """(name, value reference, causality, variability, initial, unit, start, description) per variable."""
    return [(v.name, v.valueReference, v.causality, v.variability, v.initial, v.unit, v.start, v.description)
            for v in read_model_description(str(fmu_or_dir)).modelVariables]


def test_both_controller_fmus_declare_the_one_variable_table(controller_fmu, native_fmu):
    """Same names, value references, units and variability; the native FMU's structural values are
    calculatedParameters with their built value (tools show them read-only) and the variant command."""
    from ihmpc_fmu.fmu.variables import BUNDLE_PATH, RESIDUE_UNITS, variables
    from ihmpc_fmu.native import NATIVE_BALANCE_LAWS
    from ihmpc_fmu.native.fmu import SETTABLE

    py, nat = _declared(controller_fmu), _declared(native_fmu)
    table = variables()
    assert [row[:2] for row in py] == [(v.name, i) for i, v in enumerate([*table, BUNDLE_PATH])]
    assert [row[:2] for row in nat] == [(v.name, i) for i, v in enumerate(table)]
    for p, n, v in zip(py, nat, table, strict=False):
        assert (p[3], p[5]) == (n[3], n[5]) == (v.variability, v.unit), v.name
        assert p[2] == v.causality, v.name
        assert p[6] == n[6] or v.name not in SETTABLE, v.name  # the shipped design: the same start values
        # the Python FMU's realization is settable: its descriptions name the other realization's units
        py_desc = p[7].removesuffix(f" (unit {RESIDUE_UNITS.get(v.name)} with realization = residue)")
        if v.name in SETTABLE or v.causality != "parameter":
            assert p[2:7] == n[2:7] and py_desc == n[7], v.name
        else:
            assert (n[2], n[4]) == ("calculatedParameter", "approx") and n[6] is not None, v.name
            note = (f"; structural: fixed when this FMU was built; another value is another build: "
                    f"cosim build --set controller.{v.name}=VALUE")
            assert n[7].endswith(note) and (n[7] == py_desc + note or v.name == "balance"), v.name
    from ihmpc_fmu.blocks import BALANCE_LAWS

    offered = {r[0]: r[7] for r in nat}["balance"].split(";")[0]
    assert [law for law in BALANCE_LAWS if law in offered] == list(NATIVE_BALANCE_LAWS)  # only what it runs
    assert all(law in {r[0]: r[7] for r in py}["balance"] for law in BALANCE_LAWS)  # the Python FMU runs all
    assert dict((r[0], r[5]) for r in py)["Vm"] == "V" and py[-1][:5] == ("bundle_path", len(table), "local",
                                                                         "fixed", "calculated")


def test_the_fmu_carries_only_the_modules_its_slave_imports(controller_fmu):
    with zipfile.ZipFile(controller_fmu) as z:
        bundled = {n.removeprefix("resources/") for n in z.namelist()
                   if n.startswith(("resources/ihmpc_fmu/", "resources/plant_fmu/"))}
    assert {"ihmpc_fmu/fmu/interface.py", "ihmpc_fmu/controller.py", "ihmpc_fmu/ihmpc.py",
            "plant_fmu/parameters.py", "plant_fmu/__init__.py"} <= bundled
    assert not {"plant_fmu/model.py", "plant_fmu/build.py", "ihmpc_fmu/closed_loop.py", "ihmpc_fmu/fmu/build.py",
                "ihmpc_fmu/fmu/variables.py", "ihmpc_fmu/fmu/bundle.py", "ihmpc_fmu/native/fmu.py"} & bundled
    assert not any(n.endswith((".c", ".h")) for n in bundled)


def test_an_impossible_reading_is_held_then_faults_with_the_reason_logged(controller_unzipped, balance_run):
    """theta = 1e308 (finite) once: the input held, the next good reading taken again; six in a row: the
    fault, the ramp to 0 V and a warning naming the reason."""
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        good = drive(inst, balance_run, 100)
        inst.set(theta=1e308, alpha=float(balance_run["alpha"][100]), theta_ref=0.0)
        inst.step(H)
        once = inst.get("Vm", "mode")
        after = drive(inst, {k: v[101:] for k, v in balance_run.items()}, 20)
        burst = []
        for _ in range(20):
            inst.set(theta=1e308, alpha=0.0, theta_ref=0.0)
            inst.step(H)
            burst.append(inst.get("Vm", "mode"))
        burst = np.array(burst)
    finally:
        inst.free()
    assert once[0] == good[-1, 0] and once[1] == 1 and np.all(after[:, 1] == 1) and np.all(np.isfinite(after))
    assert np.all(burst[:5, 1] == 1) and np.all(burst[5:, 1] == 2) and burst[-1, 0] == 0.0
    assert any("too many bad measurements (implausible measurement: theta = 1e+308 rad" in line
               for line in inst.log), inst.log


def test_every_other_reading_impossible_faults_on_the_13th_and_ramps_to_0_v(controller_unzipped, balance_run):
    """theta = 1e308 every other sample (the leaky count: 4 a bad one, -1 a good one, fault above 20): the
    input is held on the bad ones, the fault latches on the 13th sample and Vm is 0 V by the 25th."""
    inst = Instance(controller_unzipped).init(start_mode=1)
    try:
        drive(inst, balance_run, 100)
        out = []
        for k in range(40):
            inst.set(theta=1e308 if k % 2 == 0 else float(balance_run["theta"][100]),
                     alpha=float(balance_run["alpha"][100]), theta_ref=0.0)
            inst.step(H)
            out.append(inst.get("Vm", "mode"))
        out = np.array(out)
    finally:
        inst.free()
    assert np.all(out[:12, 1] == 1) and np.all(out[12:, 1] == 2) and np.all(out[24:, 0] == 0.0), out
