"""The public API: ``import cosim`` gives the commands as functions with the CLI's option names,
``__version__``, the typed errors; result files' number format; progress events."""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import io
import math
from types import SimpleNamespace

import numpy as np
import pytest
from support import ROOT

import cosim
from cosim import api
from cosim.cli import main
from cosim.errors import UserError
from cosim.progress import CountProgress, Progress, report, reporting
from cosim.results import csv_lines

COMMANDS = ("run", "build", "ssp", "sweep", "study", "bench", "bridge")


def test_import_cosim_gives_every_command_with_the_cli_option_names():
    for name in COMMANDS:
        assert callable(getattr(cosim, name)), name
    importlib.import_module("cosim.sweep")  # the subpackages, once imported, are still the functions
    importlib.import_module("cosim.bridge.bridge")
    assert cosim.sweep.run_sweep is not None and callable(cosim.sweep) and callable(cosim.bridge)
    with pytest.raises(UserError, match="nothing to sweep"):
        cosim.sweep("paper")  # the module, called, is api.sweep
    args = {name: set(inspect.signature(getattr(api, name)).parameters) for name in COMMANDS}
    for name in ("run", "ssp", "sweep", "bench", "bridge"):
        assert {"out", "fmu_dir", "overrides", "auto_build"} <= args[name], name
    assert {"out", "only", "platform", "progress"} <= args["build"]
    assert {"out", "workers", "scheduler", "progress"} <= args["study"] and "out_dir" not in args["bench"]
    assert "fmu_path" not in args["bridge"] and "fmu" in args["bridge"]
    assert inspect.signature(api.run).return_annotation == "tuple[Result, dict]"


def test_every_api_function_documents_its_parameters_and_returns():
    for name in (*COMMANDS, "load_scenario", "scenarios"):
        doc = inspect.getdoc(getattr(api, name))
        assert "Returns\n-------" in doc, name
        params = [p for p in inspect.signature(getattr(api, name)).parameters if p != "stop" or name == "run"]
        if name != "scenarios":
            assert "Parameters\n----------" in doc, name
            missing = [p for p in params if p not in doc]
            assert not missing, (name, missing)


def test_version_is_the_distributions_and_cosim_version_prints_it(capsys):
    assert cosim.__version__ == importlib.metadata.version("ihmpc-pendulum")
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"cosim {cosim.__version__}"
    for package in ("cosim", "ihmpc_fmu", "plant_fmu"):
        assert (ROOT / package / "py.typed").is_file(), package
    license_text = (ROOT / "LICENSE").read_text()
    assert license_text.startswith("MIT License") and "DAQP" in license_text
    daqp = (ROOT / "LICENSE-DAQP").read_text()
    assert daqp == (ROOT / "ihmpc_fmu/native/c/daqp/LICENSE").read_text() and "Arnström" in daqp
    assert (ROOT / "CHANGELOG.md").read_text().startswith("# Changelog")


def test_ihmpc_fmu_exports_the_controller_blocks():
    import ihmpc_fmu
    from ihmpc_fmu import LQMPCBalance, PendulumController, make_block
    from plant_fmu.parameters import PendulumParameters

    assert {"PendulumController", "LQMPCBalance", "IHMPCBalance", "make_block", "balance_law"} <= set(ihmpc_fmu.__all__)
    assert isinstance(make_block("lqmpc", PendulumParameters()), LQMPCBalance)
    assert isinstance(make_block("ihmpc", PendulumParameters()), PendulumController)
    with pytest.raises(AttributeError, match="no attribute 'Nothing'"):
        ihmpc_fmu.Nothing  # noqa: B018


@pytest.mark.parametrize("argv, scenario, note", [
    (["ssp", "balance", "--out", "x.ssp"], "balance", False),
    (["ssp", "--scenario", "balance", "--out", "x.ssp"], "balance", True),
    (["bench", "tracking"], "tracking", False),
    (["bench", "--scenario", "tracking"], "tracking", True),
    (["run", "balance"], "balance", False),
    (["sweep", "balance"], "balance", False),
])
def test_the_scenario_is_positional_everywhere_and_scenario_a_deprecated_alias(argv, scenario, note, capsys):
    from cosim.cli import parser
    from cosim.options import take_scenario

    args = parser().parse_args(argv)
    assert take_scenario(args, argv[0]) == scenario
    assert ("--scenario is deprecated" in capsys.readouterr().err) == note


def test_two_scenarios_are_one_line_error(capsys, tmp_path):
    assert main(["ssp", "tracking", "--scenario", "balance", "--out", str(tmp_path / "x.ssp")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "cosim ssp: error: two scenarios: tracking and --scenario balance; give one (positional)"


def test_csv_numbers_are_shortest_round_trip_and_never_minus_zero():
    block = np.array([[0.004, -0.0, 1 / 3, 2.0, -1e-300, math.nan], [0.006, 5e-324, -2.5, 3.0, 1e300, math.inf]])
    text = csv_lines(block, [False, False, False, True, False, False])
    assert text == (f"0.004,0.0,{1 / 3!r},2,-1e-300,nan\n"
                    "0.006,5e-324,-2.5,3,1e+300,inf\n")
    back = np.loadtxt(io.StringIO(text), delimiter=",")
    assert np.array_equal(back, block + 0.0, equal_nan=True)  # bit for bit
    assert "-0" not in text.replace("-0.", "")


def test_progress_reports_reach_the_callback_of_the_enclosing_block():
    seen: list[Progress] = []
    report("nobody listens", 1, 2)  # outside a block: nothing, no error
    with reporting(seen.append):
        report("building X.fmu", 0, 3, "FMUs", "linux64")
        with reporting(None):
            report("hidden", 1, 3)
    report("after", 1, 1)
    assert seen == [Progress("building X.fmu", 0, 3, "FMUs", "linux64")]


def test_count_progress_names_its_unit_and_gives_no_eta_before_the_second_item(monkeypatch):
    clock = iter([0.0, 100.0, 110.0, 120.0, 130.0])  # the first item took 100 s (workers starting), then 10 s each
    monkeypatch.setattr("cosim.progress.time", SimpleNamespace(perf_counter=lambda: next(clock)))
    seen: list[Progress] = []
    bar = CountProgress("domain", 5, unit="points", callback=seen.append, stream=io.StringIO())
    etas = []
    for _ in range(3):
        bar.update(n=1)
        etas.append(bar._last_eta)
    assert math.isnan(etas[0]) and etas[1:] == [pytest.approx(30.0), pytest.approx(20.0)]
    assert [(p.done, p.total, p.unit) for p in seen] == [(1, 5, "points"), (2, 5, "points"), (3, 5, "points")]
    bar.close()


def test_a_failed_run_raises_run_error_with_the_rows_so_far(fmus, tmp_path):
    from support import mock_scenario

    scn = mock_scenario(tmp_path, fmus, fail_time=0.5)
    with pytest.raises(api.RunError, match=r"failed at t = 0\.5") as e:
        api.run(str(scn), fmu_dir=fmus["dir"], auto_build=False, out=tmp_path / "out", figures=False)
    err = e.value
    assert isinstance(err, cosim.SimulationError) and err.cause is not None and err.cause.instance == err.instance
    assert 200 <= err.result.n_rows <= 252 and err.summary["error"]
    assert (tmp_path / "out" / "result.csv").is_file()
    assert main(["run", str(scn), "--fmu-dir", str(fmus["dir"]), "--no-build", "--out", str(tmp_path / "cli"),
                 "--no-figures", "-q"]) == 1  # the CLI's exit code is kept


def test_api_sweep_reports_its_points_to_a_callback_from_the_start(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default out: results/sweep-balance/, as the CLI's
    seen: list[Progress] = []
    r = cosim.sweep("balance", grid=["plant.Beq_scale=1,1.5"], duration=0.2, workers=1, fmu_dir=fmu_dir,
                    auto_build=False, figures=False, progress=seen.append)
    assert r.ran == 2 and r.failed == 0
    assert r.csv_path.resolve() == tmp_path.resolve() / "results" / "sweep-balance" / "sweep.csv"
    counts = [(p.done, p.total, p.unit) for p in seen if p.task == "sweep balance"]
    assert counts == [(0, 2, "points"), (1, 2, "points"), (2, 2, "points")]  # at once, then per finished point


def test_api_run_reports_simulated_seconds_to_a_callback(fmus):
    seen: list[Progress] = []
    res, summary = cosim.run("balance", overrides=["scenario.duration=1"], fmu_dir=fmus["dir"], auto_build=False,
                             progress=seen.append)
    assert summary["completed"] and seen and all(p.task == "run balance" and p.unit == "s" for p in seen)
    assert seen[-1].done == seen[-1].total == pytest.approx(1.0)
    assert [p.done for p in seen] == sorted(p.done for p in seen) and len(seen) <= 102  # at most every 1 %
