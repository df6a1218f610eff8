"""IHMPCController.fmu, native (ihmpc_fmu/native/fmu.py): packaging, what a host may set, FMU state,
variants, and the same answers as the Python FMU (IHMPCControllerPy.fmu) sample for sample."""

from __future__ import annotations

import math
import os
import subprocess
import zipfile

import numpy as np
import pytest
from fmi_host import Instance, fails, unzip
from fmpy import read_model_description
from support import C_HOST

from cosim import scenario as scenario_mod
from fmukit.build import find_compiler, fmi_header_dir
from ihmpc_fmu.native.fmu import SETTABLE, build_native_fmu, design_key
from plant_fmu.build import VR as PVR

H = 0.002
HOST_SRC = str(C_HOST / "loop_host.c")


@pytest.fixture(scope="module")
def native_dir(native_fmu, tmp_path_factory):
    return unzip(native_fmu, tmp_path_factory.mktemp("native_unzipped"))


# ------------------------------------------------------------------ packaging
def test_validates_and_needs_no_python(native_fmu, native_dir):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(native_fmu)) == []
    lib = native_dir / "binaries" / "linux64" / "IHMPCController.so"
    ldd = subprocess.run(["ldd", str(lib)], capture_output=True, text=True, check=True).stdout
    needed = {line.split()[0] for line in ldd.splitlines() if line.strip()}
    assert not any("python" in n for n in needed), needed
    allowed = ("linux-vdso", "libc.so", "libm.so", "libstdc++", "libgcc_s", "ld-linux")
    assert all(n.startswith(allowed) or "ld-linux" in n for n in needed), needed
    names = set(zipfile.ZipFile(native_fmu).namelist())
    for n in ("resources/ihmpc_design.bin", "sources/buildDescription.xml", "sources/fmi2_glue.c",
              "sources/ihmpc_fmu_model.c", "sources/ihmpc_runtime.c", "sources/daqp.c", "sources/DAQP_LICENSE",
              "sources/ihmpc_variables.c"):
        assert n in names, n


def test_same_variables_as_the_python_fmu(native_dir, controller_unzipped):
    nat = {v.name: v for v in read_model_description(str(native_dir)).modelVariables}
    py = {v.name: v for v in read_model_description(str(controller_unzipped)).modelVariables
          if v.causality != "local"}
    assert set(nat) == set(py)
    for name, v in nat.items():
        w = py[name]
        assert (v.type, v.unit, v.variability) == (w.type, w.unit, w.variability), name
        # structural in the native FMU: a calculatedParameter, shown read-only with its built value
        assert v.causality == (w.causality if name in SETTABLE or w.causality != "parameter"
                               else "calculatedParameter"), name
    assert nat["m"].start == "20" and "structural" in nat["m"].description
    assert float(nat["theta_max"].start) == pytest.approx(math.pi / 2) and "structural" in nat["theta_max"].description
    assert nat["u_max"].description == py["u_max"].description


def test_shipped_sources_build_the_same_binary_interface(native_dir, tmp_path):
    src = native_dir / "sources"
    lib = tmp_path / "rebuilt.so"
    r = subprocess.run([find_compiler(), "-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-builtin",
                        "-D_POSIX_C_SOURCE=200809L", "-I", str(src), "-o", str(lib),
                        *map(str, sorted(src.glob("*.c"))), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert fmi_header_dir().is_dir()


# ------------------------------------------------------------------ what a host may set
def test_structural_values_cannot_be_changed(native_dir):
    inst = Instance(native_dir, "ctrl")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    msg = fails(inst, inst.fmu.setInteger, [inst.vars["m"].valueReference], [12])
    assert "'m' is structural" in msg and "cosim build --set controller.m=" in msg
    msg = fails(inst, inst.fmu.setString, [inst.vars["preset"].valueReference], ["qube-servo2"])
    assert "'preset' is structural" in msg
    inst.set(m=20, preset="srv02-rotpen", u_max=5.0, start_mode=1)  # the built values, and settable ones
    inst.fmu.exitInitializationMode()
    assert "parameter 'u_max' is fixed" in fails(inst, inst.fmu.setReal, [inst.vars["u_max"].valueReference],
                                                  [4.0])
    assert "'Vm' is an output" in fails(inst, inst.fmu.setReal, [inst.vars["Vm"].valueReference], [1.0])
    inst.free()


def test_a_bad_setting_is_an_error_at_initialization(native_dir):
    inst = Instance(native_dir, "ctrl")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(u_min=3.0, u_max=-3.0)
    msg = fails(inst, inst.fmu.exitInitializationMode)
    assert "u_min" in msg or "u_max" in msg
    inst.free()


def test_state_get_set_and_serialize_repeat_a_run(native_dir):
    inst = Instance(native_dir, "ctrl").init(start_mode=1)
    rng = np.random.default_rng(1)
    meas = [(0.01 * np.sin(0.01 * k), 0.03 * np.cos(0.02 * k) + 1e-3 * rng.standard_normal(), 0.0)
            for k in range(1500)]

    def run(samples):
        out = []
        for th, al, ref in samples:
            inst.set(theta=th, alpha=al, theta_ref=ref)
            inst.step(H)
            out.append(inst.get("Vm", "mode", "qp_iterations"))
        return out

    run(meas[:1000])
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    t = inst.t
    first = run(meas[1000:])
    inst.fmu.setFMUstate(state)
    inst.t = t
    assert run(meas[1000:]) == first
    inst.fmu.setFMUstate(inst.fmu.deSerializeFMUstate(blob))
    inst.t = t
    assert run(meas[1000:]) == first
    inst.free()


def test_an_impossible_reading_is_held_then_faults_with_the_reason_logged(native_dir):
    """theta = 1e308 once in balance: Vm held, no fault, and the run goes on; six in a row: the fault, a
    warning naming it (once) and the ramp to 0 V."""
    inst = Instance(native_dir, "ctrl").init(start_mode=1)

    def run(samples):
        out = []
        for th, al in samples:
            inst.set(theta=th, alpha=al, theta_ref=0.0)
            inst.step(H)
            out.append(inst.get("Vm", "mode"))
        return np.array(out)

    try:
        calm = [(0.0, 0.01 * np.cos(0.02 * k)) for k in range(200)]
        before = run(calm[:100])
        once = run([(1e308, calm[100][1])])
        after = run(calm[101:])
        n = len(inst.log)
        burst = run([(1e308, 0.0)] * 20)
        log = inst.log[n:]
    finally:
        inst.free()
    assert once[0, 0] == before[-1, 0] and once[0, 1] == 1 and np.all(after[:, 1] == 1)
    assert np.all(burst[:5, 1] == 1) and np.all(burst[5:, 1] == 2) and burst[-1, 0] == 0.0
    assert len(log) == 1 and log[0].startswith("logEvents: fmi2DoStep: fault at t = 0.41 s: too many bad "
                                               "measurements, the last implausible (theta 1e+308"), log


def test_every_other_reading_impossible_faults_on_the_13th_and_ramps_to_0_v(native_dir):
    """As the Python FMU: theta = 1e308 every other sample latches the fault on the 13th, 0 V by the 25th."""
    inst = Instance(native_dir, "ctrl").init(start_mode=1)
    try:
        out = []
        for k in range(140):
            inst.set(theta=1e308 if k >= 100 and k % 2 == 0 else 0.0, alpha=0.01, theta_ref=0.0)
            inst.step(H)
            out.append(inst.get("Vm", "mode"))
        out = np.array(out)[100:]
    finally:
        inst.free()
    assert np.all(out[:12, 1] == 1) and np.all(out[12:, 1] == 2) and np.all(out[24:, 0] == 0.0), out


# ------------------------------------------------------------------ variants
def test_a_variant_carries_its_design(tmp_path):
    assert design_key({}) != design_key({"m": 12}) == design_key({"m": 12})
    assert design_key({"u_max": 5.0}) == design_key({})  # settable values are not part of the design
    path = build_native_fmu(tmp_path, {"m": 12, "R": 0.2})
    md = read_model_description(str(path))
    starts = {v.name: v.start for v in md.modelVariables}
    assert starts["m"] == "12" and float(starts["R"]) == 0.2
    assert "m = 12" in md.description
    assert {"start_mode", "u_max", "catch_angle"} <= set(SETTABLE)


def test_cosim_run_builds_and_caches_a_variant(tmp_path):
    from cosim.cli import main

    fmu_dir = tmp_path / "fmus"
    argv = ["run", "balance", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "r"), "--no-figures", "--quiet",
            "--set", "controller.m=7", "--set", "scenario.duration=1"]
    assert main(argv) == 0
    variants = sorted((fmu_dir / "variants").glob("IHMPCController-*.fmu"))
    assert len(variants) == 1
    stamp = variants[0].stat().st_mtime_ns
    assert main(argv) == 0  # the second run finds it
    assert variants[0].stat().st_mtime_ns == stamp
    assert "m = 7" in read_model_description(str(variants[0])).description


# ------------------------------------------------------------------ same answers as the Python FMU
@pytest.fixture(scope="module")
def paper_measurements(fmu_dir):
    """The controller's inputs recorded by `cosim run paper` (swing-up, catch, tracking, kicks)."""
    from cosim.runner import run_scenario

    scn = scenario_mod.load("paper")
    res, summary = run_scenario(scn, None, fmu_dir=fmu_dir, figures=False)
    assert res.error is None and res.n_rows == 22500
    params = {k: p.value for k, p in scn.instances["controller"].parameters.items()}
    return np.column_stack([res["theta"], res["alpha"], res["theta_ref"]]), params, summary


def _replay(unzipped, samples, params, name):
    inst = Instance(unzipped, name, logging_on=False).init(**params)
    out = np.empty((len(samples), 2))
    for k, (th, al, ref) in enumerate(samples):
        inst.set(theta=th, alpha=al, theta_ref=ref)
        inst.step(H)
        out[k] = inst.get("Vm", "mode")
    inst.free()
    return out


def test_replay_of_cosim_run_paper_equals_the_python_fmu(native_dir, controller_unzipped, paper_measurements):
    samples, params, _ = paper_measurements
    nat = _replay(native_dir, samples, params, "native")
    py = _replay(controller_unzipped, samples, params, "python")
    assert len(nat) == 22500
    assert np.array_equal(nat[:, 1], py[:, 1])  # mode at every sample
    assert np.max(np.abs(nat[:, 0] - py[:, 0])) <= 1e-6
    assert {0, 1} <= set(nat[:, 1].astype(int).tolist())  # swing-up and balance both replayed


def test_cosim_run_paper_with_each_controller(paper_measurements, tmp_path):
    """Closed loops part after the first encoder count that flips (quantized plant), so the two runs
    are compared by their summaries: same catch sample (both loops are bit-identical until then), and
    tracking figures within 0.5 deg."""
    from cosim.runner import run_scenario

    _, _, native = paper_measurements
    _, py = run_scenario(scenario_mod.load("paper"), None, fmu_dir=tmp_path, figures=False, controller="python")
    assert native["catch_time"] == py["catch_time"] and native["falls"] == py["falls"] == 0
    assert abs(native["alpha_tracking"]["abs_max_deg"] - py["alpha_tracking"]["abs_max_deg"]) <= 0.5
    assert abs(native["theta_iae_deg_s"] - py["theta_iae_deg_s"]) <= 0.02 * py["theta_iae_deg_s"]
    for a, b in zip(native["setpoints"], py["setpoints"], strict=True):
        assert a["balanced"] and b["balanced"] and abs(a["final_error_deg"] - b["final_error_deg"]) <= 0.5


# ------------------------------------------------------------------ other hosts
def test_closed_loop_in_a_c_host_without_python(native_dir, plant_fmu, tmp_path):
    """Native controller + native plant in a C program with no Python in its environment: 10 s balanced."""
    exe = tmp_path / "loop_host"
    r = subprocess.run([find_compiler(), "-std=c99", "-O2", "-D_POSIX_C_SOURCE=200809L", "-I", str(fmi_header_dir()),
                        "-o", str(exe), HOST_SRC, "-ldl"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    plant_dir = unzip(plant_fmu, tmp_path / "plant")
    pmd, cmd = read_model_description(str(plant_dir)), read_model_description(str(native_dir))
    cvr = {v.name: v.valueReference for v in cmd.modelVariables}
    vrs = [PVR["Vm"], PVR["theta"], PVR["alpha"], cvr["theta"], cvr["alpha"], cvr["theta_ref"], cvr["Vm"],
           cvr["mode"]]
    args = [str(exe), str(plant_dir / "binaries" / "linux64" / "RotaryPendulum.so"), pmd.guid,
            (plant_dir / "resources").as_uri(), str(native_dir / "binaries" / "linux64" / "IHMPCController.so"),
            cmd.guid, (native_dir / "resources").as_uri(), ",".join(map(str, vrs)), "5000",
            f"P:{PVR['alpha0']}=0.05", f"CI:{cvr['start_mode']}=1"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "LD_PRELOAD"}
    res = subprocess.run(args, capture_output=True, text=True, env=env, timeout=60)
    assert res.returncode == 0, res.stdout[-500:] + res.stderr
    rows = np.array([[float(x) for x in line.split()] for line in res.stdout.splitlines()])
    assert rows.shape == (5000, 5)
    assert set(rows[:, 4].astype(int).tolist()) == {1}
    assert np.max(np.abs(rows[2500:, 2])) < np.radians(3) and np.max(np.abs(rows[:, 3])) <= 12.0


def test_both_source_fmus_link_into_one_binary(native_dir, plant_fmu, tmp_path):
    """FMI2_FUNCTION_PREFIX (FMI 2.0 section 2.1.1): the plant's and the controller's shipped sources,
    each compiled with its modelIdentifier as prefix, link into one library without a clash."""
    plant_dir = unzip(plant_fmu, tmp_path / "plant")
    objs = []
    for name, d in (("RotaryPendulum", plant_dir), ("IHMPCController", native_dir)):
        src = d / "sources"
        for c in sorted(src.glob("*.c")):
            obj = tmp_path / f"{name}_{c.stem}.o"
            r = subprocess.run([find_compiler(), "-std=c99", "-O2", "-fPIC", "-ffp-contract=off", "-fno-builtin",
                                "-D_POSIX_C_SOURCE=200809L", f"-DFMI2_FUNCTION_PREFIX={name}_", "-I", str(src), "-c",
                                str(c), "-o", str(obj)], capture_output=True, text=True)
            assert r.returncode == 0, r.stderr
            objs.append(str(obj))
    lib = tmp_path / "both.so"
    r = subprocess.run([find_compiler(), "-shared", "-o", str(lib), *objs, "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    syms = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True).stdout
    names = {line.split()[-1] for line in syms.splitlines()}
    assert {"RotaryPendulum_fmi2DoStep", "IHMPCController_fmi2DoStep"} <= names
    assert not {n for n in names if n.startswith("fmi2")}
