"""SSP export: the archive, libcosim (libcosimpy) and fmpy.ssp run it, and libcosim's trajectory
equals ours in Jacobi order.  Also: what a C host needs to load the pythonfmu controller."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from cosim import scenario as scenario_mod
from cosim.cli import main
from cosim.runner import run_scenario
from cosim.ssp import NS, fmpy_parameter_set, python_fmu_host_env, run_ecos, run_libcosim, simulate_fmpy, ssp_equivalent

DURATION = 3.0  # s simulated in the libcosim / fmpy runs (balance scenario, set point held at 0)
REFS = ["plant.theta_true", "plant.alpha_true", "plant.theta", "plant.alpha", "controller.Vm", "controller.mode",
        "controller.delta_un_1", "controller.qp_status"]


@pytest.fixture(scope="module")
def ssp(fmus, tmp_path_factory):
    path = tmp_path_factory.mktemp("ssp") / "balance.ssp"
    rc = main(["ssp", "balance", "--out", str(path), "--fmu-dir", str(fmus["dir"]),
               "--set", f"scenario.duration={DURATION}"])
    assert rc == 0
    return path


@pytest.fixture(scope="module")
def libcosim_run(ssp, tmp_path_factory):
    out = tmp_path_factory.mktemp("libcosim") / "run.npz"
    return run_libcosim(ssp, DURATION, REFS, out)


def test_archive_layout_and_annotation(ssp):
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        assert names == {"SystemStructure.ssd", "resources/IHMPCController.fmu", "resources/RotaryPendulum.fmu"}
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    q = {k: f"{{{v}}}" for k, v in NS.items()}
    assert root.tag == q["ssd"] + "SystemStructureDescription" and root.get("version") == "1.0"
    de = root.find(f"{q['ssd']}DefaultExperiment")
    assert float(de.get("stopTime")) == DURATION
    ann = de.find(f"{q['ssd']}Annotations/{q['ssc']}Annotation")
    assert ann.get("type") == "com.opensimulationplatform"
    fs = ann.find(f"{q['osp']}Algorithm/{q['osp']}FixedStepAlgorithm")
    assert float(fs.get("baseStepSize")) == 0.002 and fs.get("numWorkerThreads") == "0"
    comps = {c.get("name"): c for c in root.iter(f"{q['ssd']}Component")}
    assert comps["plant"].get("source") == "resources/RotaryPendulum.fmu"
    conns = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
             for c in root.iter(f"{q['ssd']}Connection")}
    assert conns == {("controller", "Vm", "plant", "Vm"), ("plant", "theta", "controller", "theta"),
                     ("plant", "alpha", "controller", "alpha")}
    params = {p.get("name"): p[0] for p in comps["plant"].iter(f"{q['ssv']}Parameter")}
    assert params["counts_alpha"].tag == q["ssv"] + "Integer" and params["counts_alpha"].get("value") == "4096"
    assert float(params["alpha0"].get("value")) == pytest.approx(np.radians(3.0))
    cparams = {p.get("name"): p[0] for p in comps["controller"].iter(f"{q['ssv']}Parameter")}
    assert cparams["start_mode"].get("value") == "1"
    assert "preset" not in cparams  # structural in the native FMU: the FMU (a variant) carries it
    assert not list(root.iter(f"{q['ssv']}String"))  # OMSimulator rejects String bindings
    assert float(cparams["theta_ref"].get("value")) == 0.0  # the square wave's start value, held constant


def test_ssd_carries_omsimulators_annotation_and_defines_its_units(ssp):
    """OMSimulator builds a fixed-step (weakly coupled) system only from its own annotation on the
    system; every unit a connector names is defined in ssd:Units as the FMU defines it."""
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    q = {k: f"{{{v}}}" for k, v in NS.items()}
    ann = root.find(f"{q['ssd']}System/{q['ssd']}Annotations/{q['ssc']}Annotation")
    assert ann.get("type") == "org.openmodelica"
    master = ann.find(f"{q['oms']}Annotations/{q['oms']}SimulationInformation/{q['oms']}FixedStepMaster")
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == 0.002
    used = {r.get("unit") for r in root.iter(f"{q['ssc']}Real") if r.get("unit")}
    defined = {u.get("name"): u.find(f"{q['ssc']}BaseUnit").attrib for u in root.iter(f"{q['ssc']}Unit")}
    assert used == set(defined) and {"V", "rad", "rad/s", "s", "1"} <= used
    assert defined["V"] == {"kg": "1", "m": "2", "s": "-3", "A": "-1"} and defined["1"] == {}
    # pugixml (OMSimulator) matches these names with their prefixes, as written
    text = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    assert "<oms:FixedStepMaster " in text and "<ssc:Annotation " in text
    assert zipfile.ZipFile(ssp).getinfo("SystemStructure.ssd").external_attr >> 16 == 0o100644  # extracts rw-r--r--


def test_a_structural_value_other_than_the_fmus_is_refused(fmus, tmp_path):
    """The SSP's controller is the FMU given: a structural value it was not built with cannot be bound."""
    from cosim.errors import UserError
    from cosim.ssp import export_ssp

    scn = scenario_mod.load("balance", ["controller.m=7"])
    with pytest.raises(UserError, match=r"'m' = 7 cannot be set: it is structural in IHMPCController.fmu, built "
                                        r"with '\d+'"):
        export_ssp(scn, {"controller": fmus["controller"], "plant": fmus["plant"]}, tmp_path / "m7.ssp")


def test_ssd_is_schema_valid_for_fmpy(ssp):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(ssp), validate=True)
    assert {c.name for c in ssd.system.elements} == {"controller", "plant"}
    pset, skipped = fmpy_parameter_set(ssp)
    assert skipped == []
    assert {p.name for p in pset.parameters} >= {"plant.alpha0", "controller.start_mode", "plant.noise_seed"}


def test_libcosim_runs_the_ssp_and_balances(libcosim_run):
    t, v = libcosim_run
    assert t.size == int(round(DURATION / 0.002)) and t[0] == pytest.approx(0.002) and t[-1] == pytest.approx(DURATION)
    assert np.all(v["controller.mode"] == 1)
    assert np.all(v["controller.qp_status"] == 0)
    assert np.max(np.abs(np.degrees(v["plant.alpha_true"]))) < 5.0
    assert np.max(np.abs(np.degrees(v["plant.alpha_true"][t > 1.0]))) < 1.0


@pytest.mark.parametrize("io_delay", [0, 1])
def test_libcosim_swings_the_paper_ssp_up_and_balances_to_the_end(fmus, tmp_path, io_delay):
    """The exported ``paper`` (45 s from hanging; SSP holds the set point at 0 and no kicks) in libcosim, a
    parallel (Jacobi) engine: caught within 10 s, in balance to the end; io_delay = 1 (the value for a
    parallel master) catches earlier (docs/controller.md, "Swing-up in both orders")."""
    path = tmp_path / "paper.ssp"
    assert main(["ssp", "paper", "--out", str(path), "--fmu-dir", str(fmus["dir"]),
                 "--set", f"controller.io_delay={io_delay}"]) == 0
    t, v = run_libcosim(path, 45.0, ["controller.mode", "plant.alpha_true"], tmp_path / "run.npz")
    mode = v["controller.mode"]
    k = int(np.argmax(mode == 1))
    assert mode[k] == 1 and t[k] < (1.5 if io_delay else 2.0)
    assert np.all(mode[k:] == 1) and t[-1] == pytest.approx(45.0)
    alpha = np.degrees(np.abs((v["plant.alpha_true"] + np.pi) % (2 * np.pi) - np.pi))
    # the catch's overshoot (measured at m = 20: up to 23.3 deg, below the 45 deg fall angle), then balanced
    assert np.max(alpha[t > t[k]]) < 30.0 and np.max(alpha[t > t[k] + 3.0]) < 1.0


def test_libcosim_equals_our_jacobi_master(fmus, libcosim_run):
    t, v = libcosim_run
    scn = ssp_equivalent(scenario_mod.load("balance", [f"scenario.duration={DURATION}"]))
    scn.record = {ref.replace(".", "__"): ref for ref in REFS}
    res, _ = run_scenario(scn, None, fmu_dir=fmus["dir"])
    assert res.error is None and res.order == "jacobi"
    # libcosim's sample after its step i is the state at t_{i+1}: our row i + 1
    n = t.size - 1
    assert np.allclose(res["time"][1:], t[:n], atol=1e-12, rtol=0)
    for ref in REFS:
        ours, theirs = res[ref.replace(".", "__")][1:], v[ref][:n]
        assert np.max(np.abs(ours - theirs)) <= 1e-9, ref


def test_fmpy_ssp_simulates_the_ssp(ssp):
    r = simulate_fmpy(ssp, DURATION)
    # fmpy.ssp advances time by repeated addition of the step: round-off may add one step
    assert r.size in (int(round(DURATION / 0.002)), int(round(DURATION / 0.002)) + 1)
    alpha = r["plant.alpha_true"]
    assert np.all(np.isfinite(alpha)) and np.max(np.abs(np.degrees(alpha))) < 5.5  # from 3 deg: 5.02 at m = 20
    assert np.max(np.abs(np.degrees(alpha[r["time"] > 1.0]))) < 1.0
    assert np.all(r["controller.mode"] == 1)


def test_ecos_runs_the_ssp_with_its_parameter_set_as_libcosim_does(ssp, libcosim_run, tmp_path):
    """ecos (a parallel engine like libcosim) on the SSP, its bindings applied by the parameter set's
    name (ecos applies none otherwise): libcosim's controller outputs and measurements sample for
    sample; the plant's true state within round-off (ecos's steps differ from 0.002 s in the last
    bits: 3e-8 rad after 3 s)."""
    pytest.importorskip("ecospy", reason="ecospy (the ecos engine) is not installed")
    t, v = run_ecos(ssp, DURATION, REFS, tmp_path / "ecos.npz")
    lt, lv = libcosim_run
    assert t.size == lt.size and np.allclose(t, lt, atol=1e-9, rtol=0)  # ecos: t += h
    for ref in REFS:
        exact = ref.startswith("controller.") or ref in ("plant.theta", "plant.alpha")  # quantized
        assert np.max(np.abs(v[ref] - lv[ref])) <= (0.0 if exact else 1e-6), ref
    assert np.all(v["controller.mode"] == 1)


def test_fmpy_ssp_swings_up_from_the_fmus_initial_outputs(fmus, tmp_path):
    """fmpy.ssp starts every connector at 0: the controller's first sample sees the hanging pendulum
    upright, catches, and faults on the jump to pi.  simulate_fmpy carries the FMUs' outputs after
    initialization into the first step (as the other engines do): the swing-up and catch of paper."""
    path = tmp_path / "paper.ssp"
    assert main(["ssp", "--scenario", "paper", "--out", str(path), "--fmu-dir", str(fmus["dir"]),
                 "--set", "scenario.duration=2.5"]) == 0
    plain = simulate_fmpy(path, 0.1, initial_outputs=False)["controller.mode"]
    assert plain[0] == 1 and plain[-1] == 2  # the zero connector "caught", then the fault
    mode = simulate_fmpy(path, 2.5)["controller.mode"]
    k = int(np.argmax(mode == 1))
    assert mode[0] == 0 and mode[k] == 1 and 1.0 < k * 0.002 < 2.0 and np.all(mode[k:] == 1)


def test_libcosim_fails_without_the_osp_annotation(ssp, tmp_path):
    """The fixed-step algorithm comes from the annotation: without it libcosim cannot build the
    execution from the SSP alone (it would need an explicit step size)."""
    bare = tmp_path / "bare.ssp"
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(bare, "w") as dst:
        for n in src.namelist():
            data = src.read(n)
            if n == "SystemStructure.ssd":
                root = ET.fromstring(data)
                de = root.find(f"{{{NS['ssd']}}}DefaultExperiment")
                de.remove(de.find(f"{{{NS['ssd']}}}Annotations"))
                data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
            dst.writestr(n, data)
    code = ("import sys\nfrom libcosimpy.CosimExecution import CosimExecution\n"
            "try:\n    ex = CosimExecution.from_ssp_file(sys.argv[1])\n    ok = ex.step(1)\n"
            "except Exception as e:\n    print('failed:', e)\n    sys.exit(3)\nsys.exit(0 if ok else 4)\n")
    r = subprocess.run([sys.executable, "-c", code, str(bare)], capture_output=True, text=True, timeout=300,
                       env=python_fmu_host_env())
    assert r.returncode != 0


# ---------------------------------------------------------------- a C host (libcosim's C API)
C_HOST = textwrap.dedent(r'''
    #include <stdbool.h>
    #include <stdint.h>
    #include <stdio.h>
    #include <stdlib.h>
    #include <string.h>
    typedef struct cosim_execution_s cosim_execution;
    typedef struct cosim_observer_s cosim_observer;
    typedef struct { char name[1024]; int index; } cosim_slave_info;
    cosim_execution* cosim_ssp_execution_create(const char*, bool, int64_t);
    int cosim_execution_step(cosim_execution*, int64_t);
    int cosim_execution_destroy(cosim_execution*);
    size_t cosim_execution_get_num_slaves(cosim_execution*);
    int cosim_execution_get_slave_infos(cosim_execution*, cosim_slave_info*, size_t);
    cosim_observer* cosim_last_value_observer_create(void);
    int cosim_execution_add_observer(cosim_execution*, cosim_observer*);
    int cosim_observer_slave_get_real(cosim_observer*, int, const uint32_t*, size_t, double*);
    const char* cosim_last_error_message(void);
    int cosim_log_set_output_level(int);
    /* usage: host SSP STEPS VR_ALPHA_TRUE ; prints the plant's alpha_true after STEPS steps */
    int main(int argc, char** argv) {
        cosim_log_set_output_level(4); /* error */
        cosim_execution* ex = cosim_ssp_execution_create(argv[1], false, 0);
        if (!ex) { fprintf(stderr, "create: %s\n", cosim_last_error_message()); return 2; }
        cosim_observer* obs = cosim_last_value_observer_create();
        cosim_execution_add_observer(ex, obs);
        if (cosim_execution_step(ex, atol(argv[2])) < 0) {
            fprintf(stderr, "step: %s\n", cosim_last_error_message());
            return 3;
        }
        size_t n = cosim_execution_get_num_slaves(ex);
        cosim_slave_info infos[8];
        cosim_execution_get_slave_infos(ex, infos, n);
        for (size_t i = 0; i < n; i++) if (strcmp(infos[i].name, "plant") == 0) {
            uint32_t vr = (uint32_t)atol(argv[3]); double v;
            cosim_observer_slave_get_real(obs, infos[i].index, &vr, 1, &v);
            printf("%.17g\n", v);
        }
        cosim_execution_destroy(ex);
        return 0;
    }
''')


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    cc = shutil.which("cc") or shutil.which("gcc")
    import libcosimpy

    libdir = Path(libcosimpy.__file__).parent / "libcosimc"
    if cc is None or not (libdir / "libcosimc.so").is_file() or not sys.platform.startswith("linux"):
        pytest.skip("needs a C compiler and libcosimpy's libcosimc.so (Linux)")
    d = tmp_path_factory.mktemp("c_host")
    src = d / "host.c"
    src.write_text(C_HOST)
    exe = d / "host"
    subprocess.run([cc, "-o", str(exe), str(src), f"-L{libdir}", "-lcosimc", f"-Wl,-rpath,{libdir}"], check=True)
    return exe


def _alpha_true_vr(fmus):
    from fmpy import read_model_description

    return next(v.valueReference for v in read_model_description(str(fmus["plant"])).modelVariables
                if v.name == "alpha_true")


CLEAN = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}


def test_c_host_plain_pythonfmu_needs_ld_preload_and_pythonpath(c_host, fmus, tmp_path):
    """What the README says for a plain pythonfmu FMU (here the tests' mock controller) in a C/C++
    host (a C program on libcosim's C API): it loads only with LD_PRELOAD of libpython and
    PYTHONPATH to the environment's site-packages (python_fmu_host_env)."""
    from support import mock_scenario

    from cosim.ssp import export_ssp

    scn = scenario_mod.load(str(mock_scenario(tmp_path, fmus, duration=1.0)))
    path, _ = export_ssp(scn, {"controller": fmus["mock"], "plant": fmus["plant"]}, tmp_path / "mock.ssp")
    args = [str(c_host), str(path), "100", str(_alpha_true_vr(fmus))]
    bad = subprocess.run(args, capture_output=True, text=True, timeout=300, env=CLEAN)
    assert bad.returncode != 0  # pythonfmu's library cannot resolve the Python C API on its own
    good = subprocess.run(args, capture_output=True, text=True, timeout=300, env=python_fmu_host_env(CLEAN))
    assert good.returncode == 0, good.stderr[-2000:]
    assert np.isfinite(float(good.stdout.strip().splitlines()[-1]))


def test_c_host_runs_the_controller_ssp(c_host, ssp, fmus):
    """IHMPCController.fmu's own shim loads the build machine's libpython and sets PYTHONHOME /
    PYTHONPATH from resources/python_runtime.txt: on this machine a C host needs nothing, and the
    documented environment (python_fmu_host_env) works as well."""
    args = [str(c_host), str(ssp), "500", str(_alpha_true_vr(fmus))]
    for env in (CLEAN, python_fmu_host_env(CLEAN)):
        r = subprocess.run(args, capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr[-2000:]
        assert abs(float(r.stdout.strip().splitlines()[-1])) < np.radians(5.0)
