"""RotaryPendulum.fmu (native C, FMI 2.0 CS) against seed Eq. 1 in Python, in three hosts.

Tolerances (mismatch off unless said):
- against scipy DOP853 (rtol = atol = 1e-12) per 2 ms step, substeps = 4: 1e-6 rad on the angles,
  1e-5 rad/s on the rates over 3 s (measured 1e-11..3e-11 rad and <1e-9 rad/s; see
  benchmarks/bench_plant.py for other substeps);
- energy with e = 0 and Vm = 0 over 10 s: |E - E0| <= 1e-9 d (RK4 drift measured 1.2e-11 d);
- linear Eq. 2 (zero-order-hold transfer functions) around upright for a small pulse over
  0.4 s: 0.5 % of the peak of each angle (measured 0.03 %; the nonlinear terms are O(alpha^2));
- against plant_fmu.model.PendulumSimulator (same substeps), mismatch on: 1e-9 rad (it is bitwise);
- fmpy, libcosim and a C host: bitwise identical trajectories.
"""

from __future__ import annotations

import math
import os
import pathlib
import struct
import subprocess
import zipfile

import numpy as np
import pytest
from fmi_host import Instance, resign_state
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from scipy.integrate import solve_ivp
from support import C_HOST

from plant_fmu import PendulumParameters
from plant_fmu.build import DEFAULT_SUBSTEPS, VARIABLES, VR, build_fmu
from plant_fmu.model import Mismatch, PendulumSimulator, derivatives, energy

H = 0.002
OUTPUTS = ("theta", "alpha", "theta_true", "alpha_true", "theta_dot", "alpha_dot")
TYPES = {v.name: v.type for v in VARIABLES}
P = PendulumParameters.preset("srv02-rotpen")


# ------------------------------------------------------------------ fixtures and helpers
@pytest.fixture(scope="session")
def fmu_path(plant_fmu) -> pathlib.Path:
    return plant_fmu


@pytest.fixture(scope="session")
def unzipped(fmu_path, tmp_path_factory) -> pathlib.Path:
    d = tmp_path_factory.mktemp("plant_fmu_unzipped")
    with zipfile.ZipFile(fmu_path) as zf:
        zf.extractall(d)
    return d


@pytest.fixture(scope="session")
def guid(fmu_path) -> str:
    return read_model_description(str(fmu_path)).guid


class Plant(Instance):
    """An instance of RotaryPendulum.fmu through fmpy (tests/fmi_host.py), with the log captured."""

    def __init__(self, unzipped, guid, name="plant"):
        super().__init__(unzipped, name, logging_on=False)
        assert self.md.guid == guid

    def get(self, *names):
        return self.fmu.getReal([VR[n] for n in names])

    def step(self, Vm=0.0, tau_d=0.0):
        self.fmu.setReal([VR["Vm"], VR["tau_d"]], [Vm, tau_d])
        self.fmu.doStep(self.t, H)
        self.t += H
        return self.get(*OUTPUTS)

    def run(self, Vm, tau_d=None):
        Vm = np.asarray(Vm, dtype=float)
        tau = np.zeros_like(Vm) if tau_d is None else np.asarray(tau_d, dtype=float)
        return np.array([self.step(v, w) for v, w in zip(Vm, tau, strict=True)])


@pytest.fixture
def make_plant(unzipped, guid):
    made = []

    def make(**params):
        p = Plant(unzipped, guid, name=f"plant{len(made)}")
        made.append(p)
        return p.init(**params)

    yield make
    for p in made:
        p.free()


def reference(x0, Vm, tau_d=None, p=P):
    """Seed Eq. 1 by DOP853 (rtol = atol = 1e-12), inputs held over each 2 ms step."""
    x = np.asarray(x0, dtype=float)
    tau = np.zeros(len(Vm)) if tau_d is None else tau_d
    out = []
    for v, w in zip(Vm, tau, strict=True):
        sol = solve_ivp(lambda t, y, v=v, w=w: derivatives(y, v, p, w), (0.0, H), x, method="DOP853",
                        rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


# ------------------------------------------------------------------ build
def test_build_needs_no_compiler(tmp_path, monkeypatch):
    """The binary was compiled at install: building the FMU packs it, with no compiler in reach."""
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    monkeypatch.setenv("PATH", str(tmp_path))
    path = build_fmu(tmp_path)
    with zipfile.ZipFile(path) as z:
        assert {"binaries/linux64/RotaryPendulum.so", "resources/rp_starts.bin", "modelDescription.xml"} <= set(
            z.namelist())


def test_build_cli(tmp_path, capsys):
    from plant_fmu.build import main

    assert main(["--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "RotaryPendulum.fmu")
    names = zipfile.ZipFile(tmp_path / "RotaryPendulum.fmu").namelist()
    for n in ("modelDescription.xml", "binaries/linux64/RotaryPendulum.so", "sources/pendulum.c",
              "sources/fmi2_glue.c", "sources/rp_variables.c", "sources/buildDescription.xml",
              "sources/fmi2Functions.h"):
        assert n in names


def test_fmpy_simulate_fmu(fmu_path):
    from fmpy import simulate_fmu

    res = simulate_fmu(str(fmu_path), stop_time=1.0, start_values={"alpha0": 2.0, "Vm": 0.5},
                       output=list(OUTPUTS))
    assert len(res) >= 500 and np.all(np.isfinite(res["alpha"]))
    assert res["time"][1] == pytest.approx(H)


# ------------------------------------------------------------------ model description
def test_validate_fmu_reports_no_problems(fmu_path):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_path)) == []


def test_model_description_matches_contract(fmu_path):
    md = read_model_description(str(fmu_path))
    assert md.coSimulation.modelIdentifier == "RotaryPendulum"
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.defaultExperiment.stepSize == "0.002" or float(md.defaultExperiment.stepSize) == H
    by = {v.name: v for v in md.modelVariables}
    for n in ("Vm", "tau_d"):
        assert by[n].causality == "input" and float(by[n].start) == 0.0
    for n in OUTPUTS:
        assert by[n].causality == "output"
    for n, s in {"theta0": 0.0, "alpha0": math.pi, "theta_dot0": 0.0, "alpha_dot0": 0.0}.items():
        assert by[n].causality == "parameter" and float(by[n].start) == s
    for n, v in P.physical().items():
        assert float(by[n].start) == v and float(by[f"{n}_scale"].start) == 1.0
    for n in ("counts_theta", "counts_alpha", "noise_seed", "substeps"):
        assert by[n].type == "Integer"
    for n in "abcdef":
        assert by[n].causality == "calculatedParameter"
    assert [by[n].unit for n in ("Vm", "tau_d", "theta", "theta_dot")] == ["V", "N.m", "rad", "rad/s"]
    assert {v.valueReference for v in md.modelVariables} == set(range(len(VARIABLES)))


def test_binary_start_values_equal_model_description(fmu_path, unzipped, guid):
    md = read_model_description(str(fmu_path))
    plant = Plant(unzipped, guid)
    plant.fmu.enterInitializationMode()
    for v in md.modelVariables:
        if v.start is None:
            continue
        if v.type == "Integer":
            assert plant.fmu.getInteger([v.valueReference]) == [int(v.start)], v.name
        else:
            assert plant.fmu.getReal([v.valueReference]) == [float(v.start)], v.name
    # initialization-mode outputs preview the initial state
    assert plant.get("alpha", "alpha_true", "theta_dot") == [math.pi, math.pi, 0.0]
    plant.free()


def test_shipped_sources_compile_on_their_own(unzipped, tmp_path):
    from plant_fmu.build import CFLAGS, find_compiler

    src = unzipped / "sources"
    res = subprocess.run([find_compiler(), *CFLAGS, "-Werror", "-I", str(src), "-o", str(tmp_path / "rp.so"),
                          *map(str, sorted(src.glob("*.c"))), "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_calculated_parameters_equal_python(make_plant):
    plant = make_plant()
    assert plant.get(*"abcdef") == [P.constants()[k] for k in "abcdef"]
    scaled = make_plant(mp_scale=1.2, Beq_scale=2.0)
    q = P.scaled(mp=1.2, Beq=2.0)
    assert scaled.get(*"abcdef") == pytest.approx([q.constants()[k] for k in "abcdef"], rel=1e-15)


# ------------------------------------------------------------------ accuracy against Eq. 1
CASES = {
    "big swing from hanging": ((0.0, math.pi - 2.0, 0.0, 0.0), lambda t: 0.0 * t),
    "falls from near upright": ((0.0, 0.05, 0.0, 0.0), lambda t: 0.0 * t),
    "voltage held per step": ((0.0, math.pi, 0.0, 0.0), lambda t: 3.0 * np.sin(2 * np.pi * 1.5 * t)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_trajectory_matches_solve_ivp(make_plant, case):
    x0, u = CASES[case]
    Vm = u(np.arange(1500) * H)  # 3 s
    plant = make_plant(theta0=x0[0], alpha0=x0[1], theta_dot0=x0[2], alpha_dot0=x0[3])
    got = plant.run(Vm)
    ref = reference(x0, Vm)
    assert np.max(np.abs(got[:, 2:4] - ref[:, :2])) < 1e-6
    assert np.max(np.abs(got[:, 4:6] - ref[:, 2:4])) < 1e-5
    assert np.array_equal(got[:, :2], got[:, 2:4])  # no quantization, no noise: measured == true
    assert np.ptp(got[:, 3]) > 0.5  # the case really swings


def test_energy_conserved_without_damping_and_input(make_plant):
    q = P.replace(Beq=0.0).scaled(km=1e-15)
    x0 = (0.0, math.pi - 1.0, 0.0, 0.0)
    plant = make_plant(alpha0=x0[1], Beq=0.0, km_scale=1e-15)
    assert plant.get("e")[0] < 1e-13
    got = plant.run(np.zeros(5000))  # 10 s
    E0 = energy(np.array(x0), q)
    E = np.array([energy(np.array([r[2], r[3], r[4], r[5]]), q) for r in got])
    assert np.max(np.abs(E - E0)) <= 1e-9 * q.d
    assert np.ptp(got[:, 2]) > 0.1  # the arm reacts to the swing


def test_small_pulse_around_upright_matches_eq2(make_plant):
    import control

    n = 200  # 0.4 s
    Vm = np.zeros(n)
    Vm[:5] = 0.2  # 10 ms pulse
    plant = make_plant(alpha0=0.0)
    got = plant.run(Vm)
    (nt, dt_), (na, da) = P.transfer_functions()
    t = np.arange(n + 1) * H
    u = np.append(Vm, 0.0)
    lin = []
    for num, den in ((nt, dt_), (na, da)):
        gd = control.sample_system(control.tf(num, den), H, method="zoh")
        lin.append(control.forced_response(gd, T=t, U=u).outputs[1:])
    for k, y in zip((2, 3), lin, strict=True):
        peak = np.max(np.abs(y))
        assert peak > 1e-3
        assert np.max(np.abs(got[:, k] - y)) <= 0.005 * peak
    assert np.max(np.abs(got[:, 3])) < 0.05  # small angles: the linear model applies


# ------------------------------------------------------------------ the Python reference simulator
def test_matches_python_simulator_with_mismatch(make_plant):
    mm = Mismatch(tau_coulomb=0.01, V_deadzone=0.3, counts_theta=4096, counts_alpha=1024, B_arm=2e-3)
    sim = PendulumSimulator(P, x0=(0.0, math.pi - 0.5, 0.0, 0.0), mismatch=mm, substeps=DEFAULT_SUBSTEPS)
    plant = make_plant(alpha0=math.pi - 0.5, tau_coulomb=0.01, V_deadzone=0.3, counts_theta=4096,
                       counts_alpha=1024, B_arm=2e-3)
    k = np.arange(1500)
    Vm = 1.5 * np.sin(2 * np.pi * 0.7 * k * H) * (k % 300 < 200)
    tau = np.where((k > 400) & (k < 420), 0.02, 0.0)
    got = plant.run(Vm, tau)
    ref = np.array([(*sim.step(v, w), *sim.x) for v, w in zip(Vm, tau, strict=True)])
    assert np.max(np.abs(got - ref)) <= 1e-9
    assert np.sum(np.abs(got[:, 4]) <= 1e-4) > 10  # friction really held the arm at times


# ------------------------------------------------------------------ mismatch features
def test_quantization(make_plant):
    plant = make_plant(alpha0=math.pi - 1.0, counts_theta=4096, counts_alpha=2048)
    got = plant.run(np.full(500, 1.0))
    for col, counts in ((0, 4096), (1, 2048)):
        n = got[:, col] / (2 * math.pi / counts)
        assert np.max(np.abs(n - np.round(n))) < 1e-9
        assert np.max(np.abs(got[:, col] - got[:, col + 2])) <= 0.5 * 2 * math.pi / counts * (1 + 1e-12)
        n_true = got[:, col + 2] / (2 * math.pi / counts)
        assert np.mean(np.abs(n_true - np.round(n_true)) > 1e-6) > 0.9


def test_coulomb_friction_holds_arm_against_small_voltage(make_plant):
    Vm = np.full(500, 0.2)  # f Vm = 0.026 N.m < tau_coulomb
    stuck = make_plant(tau_coulomb=0.05).run(Vm)
    free = make_plant().run(Vm)
    assert np.max(np.abs(stuck[:, 2])) < 1e-12
    assert np.max(np.abs(free[:, 2])) > 0.05
    moving = make_plant(tau_coulomb=0.05).run(np.full(500, 1.0))  # f Vm = 0.128 N.m > tau_coulomb
    assert np.max(np.abs(moving[:, 2])) > 0.05


def test_dead_zone(make_plant):
    quiet = make_plant(V_deadzone=0.5).run(np.full(300, 0.45))
    np.testing.assert_array_equal(quiet, make_plant().run(np.zeros(300)))  # as if Vm = 0
    assert np.max(np.abs(quiet[:, 2])) < 1e-12  # (sin(pi) = 1.2e-16 is all that moves it)
    k = np.arange(600)
    Vm = 2.0 * np.sign(np.sin(2 * np.pi * k / 200))  # +-2 V square wave
    dz = make_plant(V_deadzone=0.5).run(Vm)
    shifted = make_plant().run(Vm - 0.5 * np.sign(Vm))
    np.testing.assert_array_equal(dz, shifted)


def test_viscous_arm_friction(make_plant):
    Vm = np.full(500, 1.0)
    base = make_plant().run(Vm)
    slow = make_plant(B_arm=0.05).run(Vm)
    same = make_plant(Beq=P.Beq + 0.05).run(Vm)
    assert abs(slow[-1, 2]) < 0.8 * abs(base[-1, 2])
    assert np.max(np.abs(slow - same)) < 1e-9


def test_noise_statistics_and_seed(make_plant):
    n = 4000
    kw = dict(noise_theta=1e-3, noise_alpha=2e-3, noise_seed=7)
    a = make_plant(**kw).run(np.zeros(n))
    b = make_plant(**kw).run(np.zeros(n))
    c = make_plant(**{**kw, "noise_seed": 8}).run(np.zeros(n))
    for col, std in ((0, 1e-3), (1, 2e-3)):
        e = a[:, col] - a[:, col + 2]
        assert abs(np.std(e) - std) < 0.1 * std
        assert abs(np.mean(e)) < 4 * std / math.sqrt(n)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:, :2], c[:, :2])
    np.testing.assert_array_equal(a[:, 2:], c[:, 2:])  # noise never touches the true state


def test_scale_factor_equals_scaled_parameter(make_plant):
    Vm = np.full(500, 1.0)
    scaled = make_plant(alpha0=math.pi - 0.3, mp_scale=1.2).run(Vm)
    direct = make_plant(alpha0=math.pi - 0.3, mp=P.mp * 1.2).run(Vm)
    nominal = make_plant(alpha0=math.pi - 0.3).run(Vm)
    np.testing.assert_array_equal(scaled, direct)
    assert np.max(np.abs(scaled - nominal)) > 1e-3


def test_disturbance_torque_pulse(make_plant):
    n = 500
    tau = np.zeros(n)
    tau[10:35] = 0.01  # 50 ms
    got = make_plant().run(np.zeros(n), tau)
    sim = PendulumSimulator(P, substeps=DEFAULT_SUBSTEPS)
    ref = np.array([sim.step(0.0, w) + tuple(sim.x) for w in tau])
    assert np.max(np.abs(got - ref)) < 1e-9
    assert np.max(np.abs(got[:, 3] - math.pi)) > 1e-2
    assert np.all(got[:10, 3] == math.pi)


# ------------------------------------------------------------------ FMU state, reset
def test_get_set_fmu_state_reproduces(make_plant):
    plant = make_plant(alpha0=math.pi - 1.0, noise_theta=1e-3, noise_alpha=1e-3, noise_seed=3)
    Vm = np.sin(np.arange(600) * 0.01)
    plant.run(Vm[:100])
    t_saved = plant.t
    state = plant.fmu.getFMUstate()
    first = plant.run(Vm[100:])
    plant.fmu.setFMUstate(state)
    plant.t = t_saved
    second = plant.run(Vm[100:])
    np.testing.assert_array_equal(first, second)
    # serialization round trip, restored into the same instance
    blob = plant.fmu.serializeFMUstate(state)
    restored = plant.fmu.deSerializeFMUstate(blob)
    plant.fmu.setFMUstate(restored)
    plant.t = t_saved
    third = plant.run(Vm[100:])
    np.testing.assert_array_equal(first, third)
    plant.fmu.freeFMUstate(state)
    plant.fmu.freeFMUstate(restored)
    # ... and into another instance of the FMU
    other = make_plant()
    moved = other.fmu.deSerializeFMUstate(blob)
    other.fmu.setFMUstate(moved)
    other.t = t_saved
    np.testing.assert_array_equal(first, other.run(Vm[100:]))
    other.fmu.freeFMUstate(moved)
    with pytest.raises(FMICallException):
        other.fmu.deSerializeFMUstate(blob[:-1])
    assert "expected" in "\n".join(other.log)


def test_reset_then_reinitialize_gives_fresh_trajectory(make_plant):
    kw = dict(alpha0=math.pi - 1.0, noise_theta=1e-3, noise_seed=5, counts_alpha=4096)
    Vm = np.full(300, 0.7)
    plant = make_plant(**kw)
    first = plant.run(Vm)
    plant.fmu.terminate()
    plant.fmu.reset()
    plant.init(**kw)
    np.testing.assert_array_equal(first, plant.run(Vm))
    plant.fmu.reset()  # back to the start values
    plant.init()
    np.testing.assert_array_equal(make_plant().run(Vm), plant.run(Vm))


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize(
    ("params", "words"),
    [
        ({"mp": -0.1}, ["'mp'", "(0, inf)"]),
        ({"Lp": 0.0}, ["'Lp'", "(0, inf)"]),
        ({"counts_theta": -1}, ["'counts_theta'", "[0, inf)"]),
        ({"eta_g": 1.5}, ["'eta_g'", "(0, 1]"]),
        ({"eta_m_scale": 1.5}, ["'eta_m'", "eta_m_scale", "(0, 1]"]),
        ({"Jeq_scale": 0.0}, ["'Jeq_scale'"]),
        ({"theta0": math.nan}, ["'theta0'"]),
        ({"substeps": 0}, ["'substeps'", "[1, 100000]"]),
    ],
)
def test_bad_parameter_is_an_error_naming_it(unzipped, guid, params, words):
    plant = Plant(unzipped, guid)
    with pytest.raises(FMICallException):
        plant.init(**params)
    text = "\n".join(plant.log)
    assert "logStatusError" in text
    for w in words:
        assert w in text, text
    with pytest.raises(FMICallException):
        plant.fmu.doStep(0.0, H)
    plant.free()


@pytest.mark.parametrize("name", ["Vm", "tau_d"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_input_is_an_error_and_keeps_state(unzipped, guid, name, value):
    plant = Plant(unzipped, guid).init(alpha0=2.0)
    plant.run(np.full(10, 0.5))
    before = plant.get(*OUTPUTS)
    plant.fmu.setReal([VR[name]], [value])
    with pytest.raises(FMICallException):
        plant.fmu.doStep(plant.t, H)
    assert f"input '{name}'" in "\n".join(plant.log)
    assert plant.get(*OUTPUTS) == before and np.all(np.isfinite(before))
    with pytest.raises(FMICallException):  # the instance is in the error state ...
        plant.fmu.doStep(plant.t, H)
    plant.fmu.reset()  # ... until reset
    plant.init(alpha0=2.0)
    assert np.all(np.isfinite(plant.run(np.full(10, 0.5))))
    plant.free()


def test_diverging_state_is_an_error_and_outputs_stay_finite(unzipped, guid):
    plant = Plant(unzipped, guid).init(substeps=1)
    plant.fmu.setReal([VR["Vm"]], [1e300])
    with pytest.raises(FMICallException):
        for _ in range(10):
            plant.fmu.doStep(plant.t, H)
            plant.t += H
    assert "non-finite" in "\n".join(plant.log)
    assert np.all(np.isfinite(plant.get(*OUTPUTS)))
    plant.free()


def test_outputs_and_calculated_parameters_cannot_be_set(make_plant):
    plant = make_plant()
    for name in ("theta", "a"):
        with pytest.raises(FMICallException):
            plant.fmu.setReal([VR[name]], [1.0])
        assert f"'{name}' is" in plant.log[-1]
    with pytest.raises(FMICallException):  # fixed parameters are fixed after initialization
        plant.fmu.setReal([VR["mp"]], [0.2])
    assert "'mp' is fixed" in plant.log[-1]


@pytest.mark.parametrize("name", ["alpha_dot", "time"])
def test_state_with_non_finite_values_is_refused_and_the_state_kept(make_plant, name):
    plant = make_plant(alpha0=2.0)
    plant.run(np.full(20, 0.5))
    state = plant.fmu.getFMUstate()
    blob = bytearray(plant.fmu.serializeFMUstate(state))
    plant.fmu.freeFMUstate(state)
    value = plant.get("alpha_dot")[0] if name == "alpha_dot" else plant.t
    packed = struct.pack("<d", value)
    assert blob.count(packed) >= 1
    nan_blob = resign_state(bytes(blob).replace(packed, struct.pack("<d", math.nan)))  # the header stays valid
    before = plant.get(*OUTPUTS)
    with pytest.raises(FMICallException):
        plant.fmu.deSerializeFMUstate(nan_blob)
    assert "not finite" in plant.log[-1] and "fmi2DeSerializeFMUstate" in plant.log[-1], plant.log[-1]
    assert plant.get(*OUTPUTS) == before and np.all(np.isfinite(before))
    assert np.all(np.isfinite(plant.run(np.full(5, 0.5))))


@pytest.mark.parametrize("name", ["noise_theta", "noise_alpha"])
def test_noise_std_is_bounded_so_outputs_stay_finite(unzipped, guid, make_plant, name):
    plant = Plant(unzipped, guid)
    with pytest.raises(FMICallException):
        plant.init(**{name: 1e308})
    assert f"'{name}'" in plant.log[-1] and "[0, 1]" in plant.log[-1], plant.log[-1]
    plant.free()
    loudest = make_plant(**{name: 1.0}, noise_seed=1)
    out = loudest.run(np.zeros(2000))
    assert np.all(np.isfinite(out)) and np.max(np.abs(out[:, :2])) < math.pi + 9.0  # |deviate| <= 8.6


def test_out_of_order_step_is_an_error(unzipped, guid):
    plant = Plant(unzipped, guid).init()
    plant.run(np.zeros(5))
    with pytest.raises(FMICallException):
        plant.fmu.doStep(plant.t + H, H)  # skips a step
    text = "\n".join(plant.log)
    assert "expected 0.01" in text and "got 0.012" in text
    plant.free()


def test_round_off_in_communication_points_is_accepted(make_plant):
    """fmpy.ssp adds the step repeatedly: communication points off by round-off are accepted."""
    plant = make_plant()
    t = 0.0
    plant.fmu.setReal([VR["Vm"]], [0.1])
    for _ in range(3):
        plant.fmu.doStep(t, H)
        t += H
    plant.fmu.doStep(t + 1e-12, H)  # a clock that drifted by round-off
    assert plant.fmu.getRealStatus(2) == pytest.approx(t + H, abs=1e-11)


def test_variable_step_size(make_plant):
    a = make_plant(alpha0=2.0, substeps=8)
    a.fmu.doStep(0.0, 2 * H)
    b = make_plant(alpha0=2.0, substeps=4)
    b.fmu.doStep(0.0, H)
    b.fmu.doStep(H, H)
    assert a.get(*OUTPUTS) == pytest.approx(b.get(*OUTPUTS), abs=1e-12)


# ------------------------------------------------------------------ other hosts
HOST_SRC = C_HOST / "host.c"
HOST_INPUT = [0.5 * math.sin(0.01 * k) + (0.3 if k % 97 < 40 else -0.2) for k in range(1000)]
HOST_PARAMS = {"alpha0": math.pi - 0.7, "theta_dot0": 0.3}


def _fmpy_run(unzipped, guid, clock_ns=None):
    """HOST_INPUT through fmpy; ``clock_ns``: step k from clock_ns*k to clock_ns*(k+1) converted
    to seconds by the host (as libcosim does), else t += 0.002."""
    plant = Plant(unzipped, guid).init(**HOST_PARAMS)
    if clock_ns is None:
        out = plant.run(HOST_INPUT)
    else:
        out = []
        for k, v in enumerate(HOST_INPUT):
            t0, t1 = k * clock_ns / 1e9, (k + 1) * clock_ns / 1e9
            plant.fmu.setReal([VR["Vm"]], [v])
            plant.fmu.doStep(t0, t1 - t0)
            out.append(plant.get(*OUTPUTS))
        out = np.array(out)
    plant.free()
    return out


def test_c_host_gives_the_same_trajectory(unzipped, guid, tmp_path):
    from plant_fmu.build import _fmi_header_dir, find_compiler

    exe = tmp_path / "host"
    res = subprocess.run([find_compiler(), "-std=c99", "-O2", "-D_POSIX_C_SOURCE=200809L", "-I",
                          str(_fmi_header_dir()), "-o", str(exe), str(HOST_SRC), "-ldl"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    lib = unzipped / "binaries" / "linux64" / "RotaryPendulum.so"
    args = [str(exe), str(lib), guid, str(VR["Vm"]), ",".join(str(VR[n]) for n in OUTPUTS)]
    args += [f"{VR[k]}={v!r}" for k, v in HOST_PARAMS.items()]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["FMU_RESOURCES"] = (unzipped / "resources").as_uri()
    res = subprocess.run(args, input="\n".join(repr(v) for v in HOST_INPUT) + "\n", capture_output=True,
                         text=True, env=env, timeout=60)
    assert res.returncode == 0, res.stderr
    rows = np.array([[float(s) for s in line.split()] for line in res.stdout.splitlines()])
    assert rows.shape == (len(HOST_INPUT), 1 + len(OUTPUTS))
    np.testing.assert_allclose(rows[:, 0], (np.arange(len(HOST_INPUT)) + 1) * H, rtol=1e-12)
    np.testing.assert_array_equal(rows[:, 1:], _fmpy_run(unzipped, guid))


def test_libcosim_gives_the_same_trajectory(fmu_path, unzipped, guid):
    libcosim = pytest.importorskip("libcosimpy")
    del libcosim
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=int(round(H * 1e9)))
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_path), instance_name="plant"))
    for k, v in HOST_PARAMS.items():
        assert ex.real_initial_value(idx, VR[k], v)
    assert ex.real_initial_value(idx, VR["Vm"], HOST_INPUT[0])
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    manip = CosimManipulator.create_override()
    ex.add_manipulator(manip)
    rows = []
    for v in HOST_INPUT:
        assert manip.slave_real_values(idx, [VR["Vm"]], [v])
        assert ex.step()
        rows.append(obs.last_real_values(idx, [VR[n] for n in OUTPUTS]))
    rows = np.array(rows)
    # libcosim's step is the difference of two ns -> s conversions (0.0019999999999999983 s at
    # t = 16 ms): the same clock through fmpy is bitwise equal, the fixed 2 ms clock within 1e-12.
    np.testing.assert_array_equal(rows, _fmpy_run(unzipped, guid, clock_ns=int(round(H * 1e9))))
    np.testing.assert_allclose(rows, _fmpy_run(unzipped, guid), rtol=0, atol=1e-12)
