"""``cosim run balance`` and ``cosim run paper`` end to end with both FMUs (chapter section 4)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cosim.cli import main
from cosim.results import read_csv, wrap

COLUMNS = ("time theta alpha theta_ref Vm mode qp_status delta_y_theta delta_y_alpha delta_un_1 delta_un_2 "
           "delta_i theta_true alpha_true tau_d cost solve_time").split()
SLACKS = ("delta_y_theta", "delta_y_alpha", "delta_un_1", "delta_un_2", "delta_i")


def _run(fmus, tmp_path_factory, name, *extra):
    out = tmp_path_factory.mktemp(f"run_{name}")
    rc = main(["run", name, "--out", str(out), "--fmu-dir", str(fmus["dir"]), "-q", *extra])
    assert rc == 0
    return out, read_csv(out / "result.csv"), json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module", params=["gauss-seidel", "jacobi"])
def paper(fmus, tmp_path_factory, request):
    """``cosim run paper`` in each order: every figure must hold in both (Jacobi is what every
    outside engine does: the voltage reaches the plant one sample later)."""
    return _run(fmus, tmp_path_factory, "paper", "--order", request.param)


@pytest.fixture(scope="module")
def paper_catch_times(fmus, tmp_path_factory):
    return {order: _run(fmus, tmp_path_factory, "paper", "--order", order)[2]["catch_time"]
            for order in ("gauss-seidel", "jacobi")}


@pytest.fixture(scope="module")
def balance(fmus, tmp_path_factory):
    return _run(fmus, tmp_path_factory, "balance")


def _files_and_columns(out, d, s, duration):
    for f in ("result.csv", "summary.json", "scenario.toml", "figure4_angles.png", "figure5_voltage.png",
              "figure6_slacks.png"):
        assert (out / f).is_file(), f
    for c in COLUMNS:
        assert c in d, c
    n = int(round(duration / 0.002))
    assert d["time"].size == n and s["rows"] == n and s["completed"]
    for key in ("catch_time", "alpha_after_catch", "theta_iae", "u_balance", "du_balance", "qp_failures", "slack",
                "timing"):
        assert key in s, key
    t = s["timing"]
    for key in ("real_time_factor", "wall_time_s"):
        assert t[key] is not None and t[key] > 0
    assert t["controller"]["doStep_p50_us"] > 0 and t["controller"]["doStep_p99_us"] >= t["controller"]["doStep_p50_us"]


def _balance_mode_limits(d):
    bal = d["mode"] == 1
    assert np.all(np.abs(d["Vm"][bal]) <= 12.0 + 1e-9)
    pairs = bal[1:] & bal[:-1]
    assert np.all(np.abs(np.diff(d["Vm"])[pairs]) <= 1.0 + 1e-9)
    assert np.all(d["qp_status"][bal] == 0)


def _setpoints_reached(s, tol_deg=1.0):
    assert len(s["setpoints"]) >= 5
    for lv in s["setpoints"]:
        assert lv["balanced"]
        assert lv["final_error_deg"] < tol_deg, lv


def _slacks_rise_and_return(s):
    events = s["events"]
    assert {e["kind"] for e in events} == {"setpoint", "disturbance"}
    for e in events:
        # the controller uses its slacks after a disturbance; a set-point step is a planned move of the
        # reference (Tuning.move_time), which the arm follows without a jump of the slacks (with
        # move_time = 0, the chapter's steps, they jump there too)
        if e["kind"] == "disturbance":
            assert e["slack_peak"] > 5 * e["slack_before"], e
        # and they return to about zero: the noise floor they had before the event
        assert e["slack_after"] < max(2.0 * e["slack_before"], 0.2 * e["slack_peak"]), e


# ---------------------------------------------------------------- balance
def test_balance_end_to_end(balance):
    out, d, s = balance
    _files_and_columns(out, d, s, 23.0)
    assert s["catch_time"] == 0.0 and s["balance_fraction"] == 1.0
    assert s["alpha_tracking"]["abs_max_deg"] < 2.0
    assert s["alpha_after_catch"]["abs_max_deg"] < 5.0
    _balance_mode_limits(d)
    _setpoints_reached(s)
    _slacks_rise_and_return(s)


# ---------------------------------------------------------------- paper (chapter section 4)
def test_paper_files_and_columns(paper):
    out, d, s = paper
    _files_and_columns(out, d, s, 45.0)
    assert np.all(np.isfinite(d["Vm"]))


def test_paper_swing_up_and_catch(paper):
    _, d, s = paper
    assert s["catch_time"] is not None and 0.5 < s["catch_time"] < 10.0  # before the square wave starts
    assert d["mode"][0] == 0 and abs(d["alpha"][0] - math.pi) < 0.01  # starts hanging, swinging up
    after = d["time"] >= s["catch_time"]
    assert np.all(d["mode"][after] == 1)  # never falls back to swing-up or fault
    assert s.get("falls", 0) == 0


def test_paper_catches_in_both_orders_within_1_s(paper_catch_times):
    gs, jacobi = paper_catch_times["gauss-seidel"], paper_catch_times["jacobi"]
    assert gs is not None and jacobi is not None
    assert gs < 2.0 and abs(jacobi - gs) < 1.0, paper_catch_times


def test_paper_pendulum_within_2_deg_while_tracking(paper):
    _, d, s = paper
    t = d["time"]
    tracking = (t >= 10.0) & (t < 33.0)  # square wave and the return to 0, before the first disturbance
    assert np.max(np.abs(np.degrees(wrap(d["alpha"][tracking])))) < 2.0
    assert s["alpha_tracking"]["abs_max_deg"] < 2.0
    # disturbances move it more, and it comes back
    assert 2.0 < s["alpha_disturbed"]["abs_max_deg"] < 15.0
    assert np.max(np.abs(np.degrees(wrap(d["alpha"][t > 44.0])))) < 1.0


def test_paper_theta_reaches_every_set_point(paper):
    _, _, s = paper
    _setpoints_reached(s)
    refs = sorted({round(lv["theta_ref_deg"]) for lv in s["setpoints"]})
    assert refs == [-20, 0, 20]


def test_paper_input_limits_in_balance_mode(paper):
    _, d, s = paper
    _balance_mode_limits(d)
    assert s["du_balance"]["abs_max"] <= 1.0 + 1e-9 and s["u_balance"]["abs_max"] <= 12.0
    assert s["qp_failures"] == 0


def test_paper_slacks_rise_after_events_and_return(paper):
    _, _, s = paper
    _slacks_rise_and_return(s)
    assert len([e for e in s["events"] if e["kind"] == "setpoint"]) == 5
    assert len([e for e in s["events"] if e["kind"] == "disturbance"]) == 3


def test_set_override_reaches_the_fmu(fmus, tmp_path_factory):
    out, d, s = _run(fmus, tmp_path_factory, "balance", "--set", "scenario.duration=1", "--set", "controller.m=12",
                     "--set", "plant.Beq_scale=1.5", "--order", "jacobi", "--no-figures")
    assert d["time"].size == 500 and s["order"] == "jacobi"
    text = (out / "scenario.toml").read_text()
    assert "m = 12" in text and "Beq_scale = 1.5" in text
