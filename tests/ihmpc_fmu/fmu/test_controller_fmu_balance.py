"""The controller FMUs' ``balance`` parameter: the Python FMU swaps the balance law under the same
supervisor; the native FMU runs the IHMPC only and refuses the baselines, saying what to use."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description

from cosim import api
from cosim.cli import main


@pytest.mark.parametrize("law", ["lqmpc", "lqr"])
def test_the_python_fmu_balances_with_a_baseline(fmus, law):
    res, summary = api.run("balance", overrides=[f"controller.balance={law}", "scenario.duration=3"],
                           fmu_dir=fmus["dir"], auto_build=False, controller="python", figures=False)
    assert res.error is None and res.n_rows == 1500 and summary["falls"] == 0
    assert np.all(res["mode"] == 1)
    assert np.max(np.abs(res["alpha_true"][res["time"] >= 0.5])) < math.radians(3.0)
    qp = res["qp_status"]
    assert np.all(qp == 0) if law == "lqmpc" else np.all(qp == -1)  # the LQR solves no QP
    if law == "lqmpc":
        assert np.max(np.abs(np.diff(res["Vm"]))) <= 1.0 + 1e-9 and np.all(res["cost"] > 0)


def test_both_fmus_declare_balance_and_the_native_one_refuses_a_baseline(fmus, capsys):
    for key, structural in (("controller", True), ("controller_py", False)):
        var = {v.name: v for v in read_model_description(str(fmus[key])).modelVariables}["balance"]
        # structural in the native FMU: a calculatedParameter, read-only in a tool
        assert var.type == "String" and var.start == "ihmpc"
        assert var.causality == ("calculatedParameter" if structural else "parameter"), key
        assert ("structural" in var.description) == structural, key
    code = main(["run", "balance", "--fmu-dir", str(fmus["dir"]), "--no-build", "--set", "controller.balance=lqmpc",
                 "--set", "scenario.duration=0.1"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "'balance' = 'lqmpc'" in err and "IHMPCControllerPy.fmu (cosim run, sweep, bridge: --controller" in err
