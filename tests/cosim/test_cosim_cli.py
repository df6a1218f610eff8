"""``cosim build`` and ``cosim scenarios``, the API under them (cosim/api.py), a failed build,
and which sources the stale-FMU note watches."""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
import zipfile

from fmpy import read_model_description
from support import ROOT

from cosim import api
from cosim import fmus as project
from cosim.cli import main


def test_build_writes_the_three_fmus(fmus):  # the session fixture ran `cosim build --out DIR`
    assert {p.name for p in fmus["dir"].glob("*.fmu")} == {"RotaryPendulum.fmu", "IHMPCController.fmu",
                                                          "IHMPCControllerPy.fmu"}
    names = {v.name for v in read_model_description(str(fmus["plant"])).modelVariables}
    assert {"Vm", "tau_d", "theta", "alpha", "theta_true", "alpha_true", "alpha0"} <= names
    for key in ("controller", "controller_py"):
        md = read_model_description(str(fmus[key]))
        names = {v.name for v in md.modelVariables}
        assert {"theta", "alpha", "theta_ref", "Vm", "mode", "qp_status", "delta_y_theta", "delta_i",
                "preset", "start_mode", "m"} <= names, key


def test_a_build_runs_no_compiler(tmp_path, monkeypatch, capsys):
    """The native binaries were compiled at install: `cosim build` packs them, whatever CC says."""
    cc = tmp_path / "cc"
    cc.write_text('#!/bin/sh\necho "the compiler says no" >&2\nexit 1\n')
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("PATH", f"{tmp_path}:{os.environ['PATH']}")
    for only in ("plant", "native", "python"):
        assert main(["build", "--only", only, "--platform", "linux64", "--out", str(tmp_path / "out")]) == 0
    assert "the compiler says no" not in capsys.readouterr().err
    assert (tmp_path / "out" / "RotaryPendulum.fmu").is_file() and (tmp_path / "out" / "IHMPCController.fmu").is_file()
    with zipfile.ZipFile(tmp_path / "out" / "IHMPCControllerPy.fmu") as z:  # the shim compiled at install
        guid = ET.fromstring(z.read("modelDescription.xml")).get("guid")
        assert z.read("resources/shim_guid.txt").decode().strip() == guid
        assert z.read("binaries/linux64/IHMPCControllerPy.so")[:4] == b"\x7fELF"


def test_scenarios_lists_the_shipped_ones(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "balance" in out
    assert set(api.scenarios()) == {"paper", "balance", "bridge", "tracking"}  # bridge: the loop of `cosim bridge`
    assert api.scenarios()["paper"].duration == 45.0


def test_api_run_is_what_cosim_run_does(fmus, tmp_path):
    res, summary = api.run("balance", overrides=["scenario.duration=0.5"], fmu_dir=fmus["dir"], auto_build=False)
    assert res.error is None and res.n_rows == 250 and summary["rows"] == 250
    assert summary["completed"] is True and not list(tmp_path.iterdir())  # out=None writes nothing


def test_the_commands_are_cosim_names():
    import cosim

    assert (cosim.run, cosim.build, cosim.study, cosim.load_scenario) == (api.run, api.build, api.study,
                                                                          api.load_scenario)


def test_stale_note_watches_every_file_that_goes_into_an_fmu():
    def rel(name):
        return {p.relative_to(ROOT).as_posix() for p in project.sources_of(name)}

    python, native, plant = rel(project.CONTROLLER_PY_FMU), rel(project.CONTROLLER_FMU), rel(project.PLANT_FMU)
    assert {"plant_fmu/parameters.py", "ihmpc_fmu/fmu/interface.py", "ihmpc_fmu/fmu/slave_template.py",
            "ihmpc_fmu/fmu/shim.c", "ihmpc_fmu/controller.py", "ihmpc_fmu/fmu/build.py"} <= python
    assert not {"plant_fmu/model.py", "ihmpc_fmu/closed_loop.py", "ihmpc_fmu/native/fmu.py"} & python
    assert {"plant_fmu/parameters.py", "ihmpc_fmu/native/c/ihmpc_runtime.c", "ihmpc_fmu/native/c/daqp/src/daqp.c",
            "ihmpc_fmu/fmu/variables.py", "fmukit/c/fmi2_glue.c", "fmukit/variables.py"} <= native
    assert {"plant_fmu/c/pendulum.c", "plant_fmu/parameters.py", "plant_fmu/build.py",
            "fmukit/c/fmi2_glue.c"} <= plant
    assert not any(f.startswith("ihmpc_fmu/") for f in plant)


def test_stale_fmu_is_noted_with_the_newer_file(fmus, tmp_path, capsys):
    fmu = shutil.copy(fmus["plant"], tmp_path / "RotaryPendulum.fmu")
    os.utime(fmu, (0, 0))
    assert project.resolve("RotaryPendulum.fmu", tmp_path, auto_build=False) == tmp_path / "RotaryPendulum.fmu"
    err = capsys.readouterr().err
    assert f"{fmu} is older than {ROOT}" in err and f"cosim build --out {tmp_path}" in err
