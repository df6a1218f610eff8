"""``cosim study domain``: the classification of a point, the controllers' first samples, bad
options, resume, and a Dask cluster giving the same files as the local pool."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from cosim.cli import main
from cosim.errors import UserError
from cosim.studies import DomainSettings, classify, run_domain
from cosim.studies.domain import make_tasks, run_task
from ihmpc_fmu.ihmpc import FALLBACK, INFEASIBLE

DT = 0.002


def _run(alpha_deg, n=2500, vm=None, status=None):
    """A synthetic record of ``n`` samples (a shorter one: the run was stopped)."""
    alpha = np.radians(np.broadcast_to(np.asarray(alpha_deg, dtype=float), (n,)))
    return {"time": np.arange(n) * DT, "alpha_true": alpha,
            "Vm": np.zeros(n) if vm is None else np.asarray(vm, dtype=float),
            "qp_status": np.zeros(n, dtype=int) if status is None else np.asarray(status)}


# ---------------------------------------------------------------- classification (synthetic runs)
def test_a_decaying_swing_is_held():
    t = np.arange(2500) * DT
    vm = 3.0 * np.sin(7 * t)
    vm[100] = -7.5
    out = classify(_run(15.0 * np.exp(-t) * np.cos(9 * t), vm=vm), 5.0, DT)
    assert out.held and out.left_time is None
    assert out.end_alpha == pytest.approx(math.radians(15.0 * math.exp(-4.5)), rel=0.05)  # the last 0.5 s
    assert out.peak_u == 7.5 and out.first_qp_status == 0 and not out.first_qp_failed


def test_held_needs_the_end_within_2_deg_over_the_last_half_second():
    assert classify(_run(2.0), 5.0, DT).held  # 2 deg itself is within
    assert not classify(_run(2.05), 5.0, DT).held
    late = np.zeros(2500)
    late[-240] = 3.0  # 0.48 s before the end: in the window
    out = classify(_run(late), 5.0, DT)
    assert not out.held and out.left_time is None and out.end_alpha == pytest.approx(math.radians(3.0))
    late[-240], late[-260] = 0.0, 3.0  # 0.52 s before the end: before it
    assert classify(_run(late), 5.0, DT).held


def test_leaving_20_deg_is_not_held_even_when_it_comes_back():
    a = np.zeros(2500)
    a[1000:1010] = -20.0  # 20 deg itself is out
    out = classify(_run(a), 5.0, DT)
    assert not out.held and out.left_time == pytest.approx(2.0) and out.end_alpha == 0.0
    start = classify(_run(25.0, n=1), 5.0, DT)  # started outside: left at once
    assert not start.held and start.left_time == 0.0 and start.end_alpha is None


def test_a_stopped_run_left_at_the_sample_after_its_last():
    out = classify(_run(np.linspace(5, 19.9, 700), n=700, status=[INFEASIBLE | FALLBACK] * 700), 5.0, DT)
    assert not out.held and out.left_time == pytest.approx(1.4) and out.end_alpha is None
    assert out.first_qp_status == 18 and out.first_qp_failed
    assert not classify(_run(0.0, status=[-1] * 2500), 5.0, DT).first_qp_failed  # no QP (LQR)


def test_whole_turns_are_upright():
    assert classify(_run(360.0 + 0.5), 5.0, DT).held
    assert not classify(_run(-360.0 + 21.0), 5.0, DT).held


# ---------------------------------------------------------------- the blocks on real points
def test_first_samples_of_the_three_controllers():
    """From 5 deg at rest: the slacked IHMPC and the LQR catch it; the hard-terminal QP is
    infeasible at the first sample already (|du| <= 1 V, m = 9: the terminal equalities cannot
    be met within 18 ms), and its fallback move holds 0 V."""
    s = DomainSettings(size=3, du_max=(1.0,), u_max=(12.0,), duration=2.0)
    rows = {}
    for t in make_tasks(s):
        if t["row"] == 1:  # alpha_dot0 = 0
            rows[t["controller"]] = run_task({**t, "alpha0_deg": [5.0]})["points"][0]
    assert rows["ihmpc"]["held"] and rows["ihmpc"]["first_qp_status"] == 0 and 1.0 < rows["ihmpc"]["peak_u"] <= 12
    assert rows["lqr"]["held"] and rows["lqr"]["first_qp_status"] == -1
    hard = rows["ihmpc-hard"]
    assert hard["first_qp_status"] == INFEASIBLE | FALLBACK and not hard["held"]
    assert hard["peak_u"] == 0.0 and 0.1 < hard["left_time"] < 0.5
    assert all(p["error"] is None for p in rows.values())


def _native_tasks(fmu_dir, controllers, rows):
    from cosim.studies.domain_run import _fmu_files

    s = DomainSettings(size=5, du_max=(1.0,), u_max=(12.0,), controllers=controllers, duration=1.0)
    files = _fmu_files(fmu_dir, list(controllers), auto_build=False)
    return [(t, {**t, "fmus": files[t["controller"]]}) for t in make_tasks(s) if t["row"] in rows]


def test_the_native_fmus_give_the_python_references_outcomes(fmu_dir):
    """The study on the FMUs (the native IHMPC, LQ-MPC and LQR in the C loop) against
    ``closed_loop.simulate``: the same outcomes.  The C loop's steps are the nanosecond grid's
    differences, within an ulp of the Python loop's 2 ms, so the runs agree to 1e-9."""
    for python, native in _native_tasks(fmu_dir, ("ihmpc", "lqmpc", "lqr"), rows=(1, 2)):
        ref, fmu = run_task(python)["points"], run_task(native)["points"]
        assert [p["error"] for p in fmu] == [None] * 5
        assert [p["held"] for p in fmu] == [p["held"] for p in ref]
        assert [p["first_qp_status"] for p in fmu] == [p["first_qp_status"] for p in ref]
        for a, b in zip(ref, fmu, strict=True):
            for field in ("left_time", "end_alpha", "peak_u"):
                if a[field] is None:
                    assert b[field] is None, (python["id"], field)
                else:
                    assert b[field] == pytest.approx(a[field], abs=1e-9), (python["id"], field)
    [(_python, native)] = _native_tasks(fmu_dir, ("ihmpc",), rows=(2,))
    at_rest = [(p["held"], p["left_time"]) for p in run_task(native)["points"]]  # alpha0 = -30, -15, 0, 15, 30 deg
    assert at_rest == [(False, 0.0), (False, None), (True, None), (False, None), (False, 0.0)]  # 15 deg: caught,
    # not settled within 2 deg by 1 s; 30 deg: out of the 20 deg at once


# ---------------------------------------------------------------- options
@pytest.mark.parametrize("argv", [
    ["--size", "1"], ["--size", "x"], ["--du-max", "0"], ["--du-max", "1,a"], ["--du-max", "1,1"],
    ["--u-max", "-5"], ["--u-max", "nan"], ["--controllers", "ihmpc,mpc"], ["--controllers", ""],
    ["--duration", "0.3"], ["--workers", "0"], ["--workers", "1", "--scheduler", "tcp://127.0.0.1:1"],
    ["--scheduler", "localhost"],
])
def test_bad_options_one_line_exit_2(argv, capsys, tmp_path):
    try:
        rc = main(["study", "domain", "--out", str(tmp_path / "d"), "--quiet", *argv])
    except SystemExit as e:  # argparse's own errors (a value of the wrong type), one line too
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "error" in err, err
    assert not (tmp_path / "d" / "domain.csv").exists()


def test_settings_are_checked_in_the_api():
    with pytest.raises(UserError, match="--size"):
        run_domain(DomainSettings(size=2.5), progress=False)


# ---------------------------------------------------------------- local pool, resume and Dask
def test_dask_cluster_equals_local_pool_and_rerun_skips(dask_cluster, tmp_path, fmu_dir):  # noqa: F811
    s = DomainSettings(size=3, du_max=(1.0,), u_max=(12.0,), controllers=("ihmpc", "lqr"), duration=1.0)
    local = run_domain(s, out=tmp_path / "local", workers=2, progress=False, fmu_dir=fmu_dir)
    dist = run_domain(s, out=tmp_path / "dask", scheduler=dask_cluster, progress=False, figures=False,
                      fmu_dir=fmu_dir)
    assert local.ran == dist.ran == 6 and local.infra == dist.infra == 0
    a, b = (tmp_path / "local" / "domain.csv").read_text(), (tmp_path / "dask" / "domain.csv").read_text()
    assert a == b  # exactly: every point is deterministic
    rows = list(csv.DictReader(a.splitlines()))
    assert len(rows) == 18 and {r["controller"] for r in rows} == {"ihmpc", "lqr"}
    assert {r["du_max"] for r in rows if r["controller"] == "lqr"} == {""}  # no move limit
    assert all(r["held"] == "0" and float(r["left_time"]) == 0.0 for r in rows if abs(float(r["alpha0_deg"])) == 30)
    centre = [r for r in rows if float(r["alpha0_deg"]) == 0 and float(r["alpha_dot0"]) == 0]
    assert [r["held"] for r in centre] == ["1", "1"]
    areas = json.loads((tmp_path / "local" / "domain.json").read_text())["areas"]
    for area in areas:
        held = sum(r["held"] == "1" for r in rows if r["controller"] == area["controller"])
        assert area["held"] == held and area["size"] == 3
        assert area["area"] == pytest.approx(held * 30 * 6)  # cell 30 deg x 6 rad/s
    assert {p.name for p in local.files} >= {"domain.csv", "domain.json", "domain.md", "domain.png",
                                             "domain_limits.png"}
    assert "| IHMPC slacked | 12 |" in (tmp_path / "local" / "domain.md").read_text()
    again = run_domain(s, out=tmp_path / "local", workers=2, progress=False, figures=False, fmu_dir=fmu_dir)
    assert (again.ran, again.skipped) == (0, 6)
    assert (tmp_path / "local" / "domain.csv").read_text() == a


def test_the_small_multiples_may_use_a_coarser_grid():
    s = DomainSettings(size=41, limits_size=21)
    assert s.main() == (1.0, 12.0)
    assert s.grid_size(1.0, 12.0) == s.grid_size(None, 12.0) == 41  # None: the LQR, no move limit
    assert s.grid_size(0.5, 12.0) == s.grid_size(1.0, 5.0) == s.grid_size(None, 5.0) == 21
    tasks = make_tasks(s)
    assert len(tasks) == 4 * 41 + (5 + 5 + 5 + 1) * 21
    assert [t["controller"] for t in tasks[:4 * 41:41]] == ["ihmpc", "ihmpc-hard", "lqmpc", "lqr"]  # main limits first
    assert {len(t["alpha0_deg"]) for t in tasks[:164]} == {41} and {len(t["alpha0_deg"]) for t in tasks[164:]} == {21}
    assert DomainSettings(size=41).grid_size(0.5, 5.0) == 41


def test_a_task_of_another_controller_code_has_another_resume_key(monkeypatch):
    from cosim.studies import domain

    s = DomainSettings(size=3, du_max=(1.0,), u_max=(12.0,), controllers=("ihmpc",), duration=1.0)
    keys = [t["key"] for t in make_tasks(s)]
    assert keys == [t["key"] for t in make_tasks(s)]  # deterministic
    monkeypatch.setattr(domain, "code_fingerprint", lambda: "0" * 16)
    assert not set(keys) & {t["key"] for t in make_tasks(s)}


def test_an_output_that_cannot_be_written_is_one_line_and_keeps_the_finished_tasks(capsys, tmp_path, fmu_dir):
    out = tmp_path / "d"
    (out / "domain.csv").mkdir(parents=True)  # a folder where the table goes
    rc = main(["study", "domain", "--out", str(out), "--quiet", "--size", "3", "--limits-size", "3", "--du-max", "1",
               "--u-max", "12", "--controllers", "lqr", "--duration", "1", "--workers", "1", "--no-figures",
               "--fmu-dir", str(fmu_dir)])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err and "cannot write" in err and "domain.csv" in err, err
    assert len(list((out / "domain_points").glob("*.json"))) == 3  # the three rows ran and are kept


def test_a_damaged_task_record_is_named_and_its_task_rerun(capsys, tmp_path, fmu_dir):
    out = tmp_path / "d"
    argv = ["study", "domain", "--out", str(out), "--quiet", "--size", "3", "--limits-size", "3", "--du-max", "1",
            "--u-max", "12", "--controllers", "lqr", "--duration", "1", "--workers", "1", "--no-figures",
            "--fmu-dir", str(fmu_dir)]
    assert main(argv) == 0
    table = (out / "domain.csv").read_text()
    files = sorted((out / "domain_points").glob("*.json"))
    good = files[2].read_bytes()
    rec = json.loads(files[0].read_text())
    files[0].write_text(json.dumps({**rec, "points": [{"held": "garbage"}] * len(rec["points"])}))
    files[1].write_bytes(files[1].read_bytes()[:50])
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    notes = [line for line in err.splitlines() if line.startswith("cosim study domain: note:")]
    assert len(notes) == 2, err
    assert notes[0] == f"cosim study domain: note: {files[0]} is not a task's record (the 'alpha0_deg' of its " \
                       "point 0 is null); its task is rerun"
    assert notes[1].startswith(f"cosim study domain: note: {files[1]} is not a task's record (not complete JSON (")
    assert notes[1].endswith("); its task is rerun")
    assert files[2].read_bytes() == good and (out / "domain.csv").read_text() == table
