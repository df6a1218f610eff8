"""The controller FMUs' ``balance`` parameter: both FMUs swap the balance law under the same supervisor,
the native one bit for bit with the Python one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description

from cosim import api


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


@pytest.mark.parametrize("law", ["lqmpc", "lqr"])
def test_the_native_fmu_runs_a_baseline_bit_for_bit_with_the_python_fmu(fmus, law):
    """paper (swing-up from hanging, catch, balance): every sample's Vm, mode and QP report equal."""
    runs = [api.run("paper", overrides=[f"controller.balance={law}", "scenario.duration=3"], fmu_dir=fmus["dir"],
                    auto_build=False, controller=which, figures=False)[0] for which in ("native", "python")]
    native, python = runs
    assert native.error is None and python.error is None and native.n_rows == python.n_rows == 1500
    assert set(np.unique(python["mode"])) == {0, 1}  # swing-up, then the catch
    for key in ("Vm", "mode", "qp_status", "qp_iterations", "cost"):
        np.testing.assert_array_equal(native[key], python[key], err_msg=key)


def test_both_fmus_declare_balance(fmus):
    for key, structural in (("controller", True), ("controller_py", False)):
        var = {v.name: v for v in read_model_description(str(fmus[key])).modelVariables}["balance"]
        # structural in the native FMU: a calculatedParameter, read-only in a tool
        assert var.type == "String" and var.start == "ihmpc"
        assert var.causality == ("calculatedParameter" if structural else "parameter"), key
        assert ("structural" in var.description) == structural, key
