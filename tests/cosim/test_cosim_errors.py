"""Bad input ends in one line on stderr and exit code 2; an FMU failing during a run ends in a
message naming the FMU, the call and the time, with the rows recorded so far in result.csv."""

from __future__ import annotations

import re
import shutil
import tempfile
import zipfile

import numpy as np
import pytest
from support import assert_one_line_error, mock_scenario, run_cli

from cosim.cli import main
from cosim.results import read_csv
from cosim.scenario import SCENARIO_DIR


# ---------------------------------------------------------------- bad input: exit 2
def test_missing_fmu(fmus, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "run", "balance", "--fmu-dir", tmp_path / "empty", "--no-build", "-q",
                         "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "FMU not found", "IHMPCController.fmu")


def test_missing_fmu_path_in_scenario(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus)
    p.write_text(p.read_text().replace(str(fmus["mock"]), str(tmp_path / "nowhere" / "X.fmu")))
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "FMU not found", "X.fmu")


def test_connection_to_unknown_variable(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus)
    p.write_text(p.read_text().replace('to = "plant.Vm"', 'to = "plant.Vmotor"'))
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "controller.Vm -> plant.Vmotor", "no variable 'Vmotor'", "did you mean 'Vm'")


def test_connection_from_an_input(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus)
    p.write_text(p.read_text().replace('from = "plant.theta"', 'from = "plant.tau_d"'))
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "'tau_d' is an input, not an output")


@pytest.mark.parametrize("setting, needles", [
    ("foo.m=3", ["--set foo.m=3", "unknown instance 'foo'"]),
    ("plant.Bqe=1", ["--set plant.Bqe=1", "no variable 'Bqe'", "did you mean 'Beq'"]),
    ("plant.Beq=abc", ["--set plant.Beq=abc", "'abc' is not a valid Real value for 'Beq'"]),
    ("plant.counts_theta=1.5", ["--set plant.counts_theta=1.5", "Integer", "whole number"]),
    ("plant.theta=0.1", ["--set plant.theta=0.1", "'theta' is an output, not a parameter"]),
    ("controller.theta_ref=0.1", ["controller.theta_ref is an input driven by signal 'theta_ref'"]),
    ("scenario.duration=-1", ["scenario.duration must be > 0"]),
])
def test_bad_set(fmus, tmp_path, capsys, setting, needles):
    p = mock_scenario(tmp_path, fmus)
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", tmp_path / "o", "--set", setting)
    assert_one_line_error(rc, err, *needles)


def test_bad_set_on_the_controller_fmu(fmus, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "run", "balance", "-q", "--fmu-dir", fmus["dir"], "--out", tmp_path / "o",
                         "--set", "controller.mm=3")
    assert_one_line_error(rc, err, "--set controller.mm=3", "IHMPCController.fmu", "no variable 'mm'")
    rc, _, err = run_cli(capsys, "run", "balance", "-q", "--fmu-dir", fmus["dir"], "--out", tmp_path / "o",
                         "--set", "controller.m=nine")
    assert_one_line_error(rc, err, "--set controller.m=nine", "not a valid Integer value")


def test_unknown_scenario(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "run", "papr", "-q", "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "unknown scenario 'papr'", "paper")
    rc, _, err = run_cli(capsys, "run", tmp_path / "missing.toml", "-q")
    assert_one_line_error(rc, err, "scenario file not found")


def test_invalid_toml(capsys, tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[scenario\nduration = 1\n")
    rc, _, err = run_cli(capsys, "run", p, "-q")
    assert_one_line_error(rc, err, "invalid TOML")


@pytest.mark.parametrize("kind", ["garbage", "zip-garbage", "no-binary"])
def test_corrupt_fmu(fmus, tmp_path, capsys, kind):
    bad = tmp_path / "fmus"
    bad.mkdir()
    shutil.copy(fmus["mock"], bad / fmus["mock"].name)
    target = bad / "RotaryPendulum.fmu"
    if kind == "garbage":
        target.write_bytes(b"this is not an FMU\x00\x01" * 100)
    elif kind == "zip-garbage":
        with zipfile.ZipFile(target, "w") as z:
            z.writestr("modelDescription.xml", "<fmiModelDescription garbage")
            z.writestr("binaries/linux64/RotaryPendulum.so", b"\x7fELF garbage")
    else:
        with zipfile.ZipFile(fmus["plant"]) as src, zipfile.ZipFile(target, "w") as z:
            for n in src.namelist():
                if not n.startswith("binaries/"):
                    z.writestr(n, src.read(n))
    p = mock_scenario(tmp_path, fmus)
    p.write_text(p.read_text().replace(str(fmus["plant"]), str(target)))
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "plant", "RotaryPendulum.fmu")


def test_bad_order_and_ssp_name(capsys, tmp_path, fmus):
    with pytest.raises(SystemExit) as e:  # argparse's own usage error
        main(["run", "balance", "--order", "random"])
    assert e.value.code == 2
    capsys.readouterr()
    rc, _, err = run_cli(capsys, "ssp", "balance", "--fmu-dir", fmus["dir"], "--out",
                         tmp_path / "x.zip")
    if "controller" in fmus:
        assert_one_line_error(rc, err, "must end in .ssp")


# ---------------------------------------------------------------- failures during a run: exit 1
def _renamed(fmu, tmp_path, name):
    """A copy under another file name: cosim does not know it as one of the project's FMUs, so
    only the FMU itself checks its parameters (the FMU-failure path)."""
    dst = tmp_path / name
    shutil.copy(fmu, dst)
    return dst


def test_plant_error_at_initialization(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus)
    p.write_text(p.read_text().replace(str(fmus["plant"]), str(_renamed(fmus["plant"], tmp_path, "Other.fmu"))))
    out = tmp_path / "o"
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", out, "--set", "plant.Rm=-1")
    assert_one_line_error(rc, err, "plant: fmi2ExitInitializationMode failed at t = 0 s", "Rm", code=1)
    d = read_csv(out / "result.csv")
    assert "theta" in d and d["time"].size == 0  # header, no rows
    assert (out / "summary.json").is_file()


def test_nan_input_stops_the_run(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus, duration=1.0, nan_time=0.5)
    out = tmp_path / "o"
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", out)
    assert_one_line_error(rc, err, "plant: fmi2DoStep failed at t = 0.5 s", "Vm", "nan", code=1)
    d = read_csv(out / "result.csv")
    # every row up to the failing step, the last one holding the NaN voltage that caused it
    assert d["time"].size == 251 and d["time"][-1] == pytest.approx(0.5)
    assert np.isnan(d["Vm"][-1]) and np.all(np.isfinite(d["Vm"][:-1]))
    assert (out / "figure4_angles.png").is_file()


def test_controller_exception_stops_the_run(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus, duration=1.0, fail_time=0.3)
    out = tmp_path / "o"
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", out)
    assert_one_line_error(rc, err, "controller: fmi2DoStep failed at t = 0.3 s", code=1)
    d = read_csv(out / "result.csv")
    assert d["time"].size == 150 and d["time"][-1] == pytest.approx(0.298)


def test_controller_error_at_initialization_names_the_controller(fmus, tmp_path, capsys):
    out = tmp_path / "o"
    fmu_dir = tmp_path / "fmus"
    fmu_dir.mkdir()
    shutil.copy(fmus["plant"], fmu_dir)
    scn = tmp_path / "balance.toml"
    scn.write_text((SCENARIO_DIR / "balance.toml").read_text().replace(
        'fmu = "IHMPCController.fmu"', f'fmu = "{_renamed(fmus["controller"], tmp_path, "Other.fmu")}"'))
    # settable limits that the controller refuses when it initializes (u_min above u_max); a renamed FMU is
    # not the project's, so cosim cannot check them before the run
    rc, _, err = run_cli(capsys, "run", scn, "-q", "--fmu-dir", fmu_dir, "--out", out, "--set", "controller.u_min=3",
                         "--set", "controller.u_max=-3")
    # the controller's own log message is routed to it (fmpy's logger proxy is one per process)
    assert_one_line_error(rc, err, "controller: fmi2ExitInitializationMode failed at t = 0 s", "u_min",
                          code=1)
    assert "plant:" not in err
    assert read_csv(out / "result.csv")["time"].size == 0


def _wrong_guid_copy(fmu, dst):
    """A copy of a native FMU whose modelDescription GUID does not match its binary."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dst, "w") as out:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'guid="\{.', b'guid="{X', data, count=1)
            out.writestr(item, data)
    return dst


def test_instantiate_failure_leaves_no_extracted_fmu(fmus, tmp_path, capsys, monkeypatch):
    tmpdir = tmp_path / "tmpdir"
    tmpdir.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmpdir))
    p = mock_scenario(tmp_path, fmus)
    bad = _wrong_guid_copy(fmus["plant"], tmp_path / "Other.fmu")
    p.write_text(p.read_text().replace(str(fmus["plant"]), str(bad)))
    # the plant first: the controller, loaded but never instantiated, must be removed as well
    rc, _, err = run_cli(capsys, "run", p, "-q", "--out", tmp_path / "o", "--set",
                         'scenario.sequence=["plant","controller"]')
    assert_one_line_error(rc, err, "plant: fmi2Instantiate failed at t = 0 s", "GUID", code=1)
    assert list(tmpdir.iterdir()) == []


@pytest.mark.parametrize(("argv", "needle"), [
    (["run", "bridge"], "its plant is hardware, not an FMU; run it with `cosim bridge --hardware URI`"),
    (["run", "balance", "--realtime", "1e-300"], "--realtime 1e-300: the speed must be within [0.001, 1e+06]"),
    (["sweep", "balance", "--grid", "scenario.duration=1,2", "--duration", "0.5"],
     "--duration 0.5 and a swept scenario.duration contradict each other"),
    (["run", "balance", "--set", "scenario.step=0.001"],
     "--set scenario.step=0.001: scenario.step = 0.001 s differs from controller.Ts = 0.002 s (the controller's"),
    (["sweep", "balance", "--grid", "scenario.step=0.002,0.004", "--duration", "0.5"],
     "point 1 (scenario.step=0.004): --set scenario.step=0.004: scenario.step = 0.004 s differs from controller.Ts"),
    (["run", "balance", "--set", "controller.Ts=0.004"],
     "scenario.step = 0.002 s differs from controller.Ts = 0.004 s (--set controller.Ts=0.004)"),
])
def test_contradictions_and_unrunnable_scenarios_are_one_line(capsys, fmu_dir, tmp_path, argv, needle):
    rc, _out, err = run_cli(capsys, *argv, "--fmu-dir", fmu_dir, "--out", tmp_path / "o")
    assert_one_line_error(rc, err, needle)


def test_the_api_refuses_a_string_for_overrides_and_takes_any_stop_callable(fmu_dir, tmp_path):
    from cosim import api
    from cosim.errors import UserError

    with pytest.raises(UserError, match="overrides must be a list of 'INSTANCE.NAME=VALUE' strings"):
        api.run("balance", overrides="controller.m=12", fmu_dir=fmu_dir)
    res, summary = api.run("balance", overrides=["scenario.duration=1"], fmu_dir=fmu_dir, out=tmp_path / "o",
                           figures=False, stop=lambda: True)
    assert summary["interrupted"] and summary["error"] == "interrupted by a stop request" and res.n_rows == 0
