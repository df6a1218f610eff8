"""The master's mechanics: signals, scenarios and --set, stepping orders, recording alignment."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from support import mock_scenario

from cosim import scenario as scenario_mod
from cosim.errors import UserError
from cosim.results import read_csv, wrap
from cosim.runner import run_scenario
from cosim.signals import Signal


# ---------------------------------------------------------------- signals
def test_square_wave_levels_and_events():
    s = Signal("r", "c.theta_ref", "square", {"amplitude": 2.0, "period": 4.0, "start": 1.0, "stop": 9.0,
                                               "offset": 0.5})
    t = 0.002 * np.arange(6000)
    v = s.evaluate(t)
    assert v[t < 1.0 - 1e-9].tolist() == [0.5] * int(np.sum(t < 1.0 - 1e-9))
    # k*h round-off: the switch at 3.0 s applies at the sample k = 1500 exactly
    assert v[500] == 2.5 and v[1499] == 2.5 and v[1500] == -1.5 and v[2500] == 2.5
    assert v[4500] == 0.5  # after stop
    assert s.events(12.0) == [1.0, 3.0, 5.0, 7.0, 9.0]


def test_pulses_and_steps():
    p = Signal("d", "p.tau_d", "pulses", {"times": [1.0, 2.0], "amplitude": [0.1, -0.2], "width": 0.02})
    t = 0.002 * np.arange(1500)
    v = p.evaluate(t)
    assert np.count_nonzero(v == 0.1) == 10 and np.count_nonzero(v == -0.2) == 10
    assert v[500] == 0.1 and v[509] == 0.1 and v[510] == 0.0
    st = Signal("s", "c.x", "steps", {"times": [0.5, 1.0], "values": [1.0, 3.0], "initial": -1.0})
    assert st.evaluate(np.array([0.0, 0.5, 0.9, 1.0])).tolist() == [-1.0, 1.0, 1.0, 3.0]


def test_signal_errors():
    with pytest.raises(UserError, match="unknown type"):
        Signal("x", "a.b", "sine", {})
    with pytest.raises(UserError, match="unknown field"):
        Signal("x", "a.b", "square", {"amplitud": 1.0})
    with pytest.raises(UserError, match="finite"):
        Signal("x", "a.b", "constant", {"value": math.nan})
    with pytest.raises(UserError, match="2 amplitudes for 3 times"):
        Signal("x", "a.b", "pulses", {"times": [1, 2, 3], "amplitude": [1, 2]})


# ---------------------------------------------------------------- scenarios
@pytest.mark.parametrize("name", ["paper", "balance"])
def test_shipped_scenarios_parse(name):
    s = scenario_mod.load(name)
    assert s.step == 0.002 and s.order == "gauss-seidel"
    for col in ("theta alpha theta_ref Vm mode qp_status delta_y_theta delta_y_alpha delta_un_1 delta_un_2 "
                "delta_i theta_true alpha_true tau_d cost solve_time").split():
        assert col in s.record, col
    assert ("controller.Vm", "plant.Vm") in s.connections
    assert s.instances["plant"].parameters["counts_theta"].value == 4096
    # round trip of the resolved scenario
    again = scenario_mod.from_dict(tomllib.loads(s.to_toml()), None, [])
    assert again.record == s.record and again.connections == s.connections
    assert {k: p.value for k, p in again.instances["plant"].parameters.items()} == \
        {k: p.value for k, p in s.instances["plant"].parameters.items()}


def test_paper_scenario_matches_the_chapter():
    s = scenario_mod.load("paper")
    assert s.instances["plant"].parameters["alpha0"].value == pytest.approx(math.pi)
    assert s.instances["controller"].parameters["start_mode"].value == 0
    ref = s.signals["theta_ref"]
    assert ref.type == "square" and math.degrees(ref.amplitude) == pytest.approx(20.0)
    assert ref.start > 5.5  # after the chapter's catch time
    assert min(s.signals["tau_d"].times) > ref.stop  # disturbances after the square wave


def test_overrides():
    s = scenario_mod.load("balance", ["controller.m=12", "plant.Beq_scale=1.5", "scenario.duration=10",
                                      "signal.theta_ref.amplitude=0.1", "controller.preset=qube-servo2",
                                      "scenario.order=jacobi"])
    assert s.instances["controller"].parameters["m"].value == 12
    assert s.instances["controller"].parameters["m"].origin == "--set controller.m=12"
    assert s.instances["plant"].parameters["Beq_scale"].value == 1.5
    assert s.duration == 10.0 and s.n_steps == 5000 and s.order == "jacobi"
    assert s.signals["theta_ref"].amplitude == 0.1
    assert s.instances["controller"].parameters["preset"].value == "qube-servo2"


@pytest.mark.parametrize("ov, msg", [
    ("ctrl.m=3", "unknown instance 'ctrl'"),
    ("scenario.duraton=3", "unknown scenario key 'duraton'"),
    ("signal.nope.amplitude=1", "unknown signal 'nope'"),
    ("controller.m", "expected INSTANCE.NAME=VALUE"),
    ("scenario.duration=abc", "scenario.duration must be a finite number"),
    ("scenario.duration=0.0031", "not a whole number of steps"),
    ("scenario.order=random", "scenario.order"),
])
def test_override_errors(ov, msg):
    with pytest.raises(UserError, match=msg):
        scenario_mod.load("balance", [ov])


def test_unknown_scenario():
    with pytest.raises(UserError, match="unknown scenario 'papr'.*did you mean 'paper'"):
        scenario_mod.load("papr")


# ---------------------------------------------------------------- stepping orders and recording
def test_gauss_seidel_records_the_rig_sequence(fmus, tmp_path):
    p = mock_scenario(tmp_path, fmus, duration=0.4)
    res, summary = run_scenario(scenario_mod.load(str(p)), tmp_path / "out", fmu_dir=fmus["dir"], figures=False)
    assert res.error is None and res.n_rows == 200
    d = read_csv(tmp_path / "out" / "result.csv")
    assert np.allclose(d["time"], 0.002 * np.arange(200))
    # row k: the controller's output from the plant's measurement at t_k, applied over [t_k, t_k + h]
    assert np.array_equal(d["Vm"], np.clip(2.0 * (d["theta_ref"] - d["theta"]), -12, 12))
    assert np.array_equal(d["plant_Vm"], d["Vm"])
    assert np.array_equal(d["samples"], np.arange(1, 201))
    assert d["theta_ref"][49] == 0.0 and d["theta_ref"][50] == 0.2
    assert summary["completed"] and summary["rows"] == 200


def test_jacobi_delays_the_voltage_by_one_step(fmus, tmp_path):
    p = mock_scenario(tmp_path, fmus, duration=0.4, order="jacobi")
    res, _ = run_scenario(scenario_mod.load(str(p)), None, fmu_dir=fmus["dir"])
    assert res.error is None and res.order == "jacobi"
    theta, ref, vm, samples = res["theta"], res["theta_ref"], res["Vm"], res["samples"]
    # row k: the plant integrates with the voltage the controller computed at t_{k-1}
    assert vm[0] == 0.0 and samples[0] == 0
    assert np.array_equal(vm[1:], np.clip(2.0 * (ref[:-1] - theta[:-1]), -12, 12))
    assert np.array_equal(res["plant_Vm"], vm)
    # and --order overrides the scenario's order
    res2, _ = run_scenario(scenario_mod.load(str(p)), None, fmu_dir=fmus["dir"], order="gauss-seidel")
    assert res2.order == "gauss-seidel" and not np.array_equal(res2["theta_true"], res["theta_true"])


def test_step_times_and_realtime_clock(fmus, tmp_path):
    p = mock_scenario(tmp_path, fmus, duration=0.2)
    res, summary = run_scenario(scenario_mod.load(str(p)), None, fmu_dir=fmus["dir"], realtime=1.0)
    assert set(res.step_times) == {"controller", "plant"} and res.step_times["controller"].size == 100
    assert summary["timing"]["controller"]["doStep_p50_us"] > 0
    assert "overruns" in summary["timing"]


def test_wrap():
    assert np.allclose(wrap(np.array([2 * np.pi + 0.1, -0.1, np.pi - 0.01])), [0.1, -0.1, np.pi - 0.01])


class PythonPlant:
    """A plant unit that is not an FMU (what a hardware backend looks like to the master):
    theta integrates Vm; alpha stays 0."""

    name = "plant"
    OUT = ("theta", "alpha", "theta_true")

    def __init__(self):
        self.steps = []

    def describe(self):
        return "python plant"

    def check_input(self, var):
        if var not in ("Vm", "tau_d"):
            raise UserError(f"python plant has no input {var!r}")

    def check_output(self, var):
        if var not in self.OUT:
            raise UserError(f"python plant has no output {var!r}")

    def check_parameter(self, var, value, origin):
        return value

    def bind(self, inputs, outputs):
        self.inputs, self.outputs = inputs, outputs
        self.in_values, self.out_values = np.zeros(len(inputs)), np.zeros(len(outputs))
        self.theta = 0.0

    def setup(self, start, stop, parameters):
        self.params = parameters

    def enter_initialization(self):
        pass

    def exit_initialization(self):
        pass

    def write_inputs(self):
        self.vm = self.in_values[self.inputs.index("Vm")]

    def step(self, t, h):
        self.steps.append((t, h))
        self.theta += h * self.vm

    def read_outputs(self):
        for i, n in enumerate(self.outputs):
            self.out_values[i] = self.theta if n in ("theta", "theta_true") else 0.0
        return self.out_values

    def close(self):
        self.closed = True


def test_plant_can_be_a_non_fmu_unit(fmus, tmp_path):
    p = mock_scenario(tmp_path, fmus, duration=0.2)
    plant = PythonPlant()
    res, _ = run_scenario(scenario_mod.load(str(p)), None, fmu_dir=fmus["dir"], plant=plant)
    assert res.error is None and res.n_rows == 100 and plant.closed
    assert [round(t, 9) for t, _ in plant.steps[:3]] == [0.0, 0.002, 0.004]
    theta, vm = res["theta"], res["Vm"]
    assert np.allclose(theta[1:], np.cumsum(vm)[:-1] * 0.002)
