"""The master's two step loops: the C loop repeats the Python loop bit for bit, failures read alike,
observers see every row and can end a run."""

from __future__ import annotations

import numpy as np
import pytest
from support import mock_scenario

from cosim import fastloop
from cosim import scenario as scenario_mod
from cosim.clock import RealtimeClock
from cosim.errors import UserError
from cosim.master import Observer, RunStopped, build_master
from cosim.runner import resolve_fmus

WALL_CLOCK_COLUMNS = {"solve_time"}  # the controller's own measurement of its QP time


def _run(scn, fmus, loop, **kw):
    master = build_master(scn, resolve_fmus(scn, fmus["dir"]), order=kw.pop("order", None))
    return master.run(scn.duration, loop=loop, **kw)


def _same_rows(a, b):
    keep = [i for i, c in enumerate(a.columns) if c not in WALL_CLOCK_COLUMNS]
    return a.n_rows == b.n_rows and np.array_equal(a.data[: a.n_rows, keep], b.data[: b.n_rows, keep], equal_nan=True)


@pytest.mark.parametrize(("name", "order"), [("paper", "gauss-seidel"), ("balance", "jacobi")])
def test_c_loop_repeats_the_python_loop_bit_for_bit(fmus, name, order):
    # paper: swing-up, catch and the first set-point steps; balance: MPC from the first sample
    scn = scenario_mod.load(name, ["scenario.duration=8"])
    py, c = _run(scn, fmus, "python", order=order), _run(scn, fmus, "auto", order=order)
    assert (py.loop, c.loop) == ("python", "c")
    assert py.error is None and c.error is None and c.n_rows == 4000
    assert _same_rows(py, c)
    assert np.count_nonzero(c["mode"] == 1) > 1000
    for name in py.step_times:
        assert len(c.step_times[name]) == len(py.step_times[name]) == 4000
        assert np.all(c.step_times[name] > 0)


@pytest.mark.parametrize("failure", ["fail_time", "nan_time"])
def test_failures_read_alike_in_both_loops(fmus, tmp_path, failure):
    # fail_time: the controller's doStep fails; nan_time: its Vm is NaN and the plant refuses the input
    p = mock_scenario(tmp_path, fmus, duration=1.0, **{failure: 0.5})
    scn = scenario_mod.load(str(p))
    py, c = _run(scn, fmus, "python"), _run(scn, fmus, "c")
    assert c.loop == "c" and py.error is not None and c.error is not None
    assert str(c.error) == str(py.error)
    assert "0.5" in str(c.error)
    assert _same_rows(py, c)
    assert {k: len(v) for k, v in c.step_times.items()} == {k: len(v) for k, v in py.step_times.items()}


class Rows(Observer):
    def __init__(self, stop_at=None):
        self.rows, self.started, self.finished, self.stop_at = [], 0, 0, stop_at

    def start(self, result):
        self.started += 1

    def sample(self, k, result):
        self.rows.append((k, result.time[k], result.data[k].copy()))
        if k == self.stop_at:
            raise RunStopped(f"observer stopped at sample {k}")

    def finish(self, result):
        self.finished += 1


def test_observers_see_every_row_once(fmus, tmp_path):
    scn = scenario_mod.load(str(mock_scenario(tmp_path, fmus, duration=0.2)))
    ob = Rows()
    res = _run(scn, fmus, "auto", observers=[ob])
    assert res.loop == "python" and res.n_rows == 100 and res.stopped is None
    assert (ob.started, ob.finished) == (1, 1)
    assert [k for k, _t, _r in ob.rows] == list(range(100))
    assert all(np.array_equal(row, res.data[k]) and t == res.time[k] for k, t, row in ob.rows)


def test_an_observer_ends_the_run_with_run_stopped(fmus, tmp_path):
    scn = scenario_mod.load(str(mock_scenario(tmp_path, fmus, duration=0.2)))
    ob = Rows(stop_at=10)
    res = _run(scn, fmus, "auto", observers=[ob])
    assert isinstance(res.stopped, RunStopped) and "sample 10" in str(res.stopped)
    assert res.error is None and not res.interrupted and res.n_rows == 11 and ob.finished == 1
    # row 10 was recorded, its last unit (the plant) never stepped: 10 whole steps
    assert len(res.step_times["plant"]) == 10


def test_the_stop_request_ends_the_c_loop_between_chunks(fmus):
    scn = scenario_mod.load("paper", ["scenario.duration=4"])
    calls = []

    def stop():
        calls.append(1)
        return len(calls) > 3  # the unit setups (2) and the first chunk pass, the second chunk does not

    res = _run(scn, fmus, "c", stop=stop)
    chunk = min(fastloop.CHUNK, max(1, 2000 // 200))
    assert res.interrupted and res.error is None and res.n_rows == chunk
    assert len(res.step_times["plant"]) == chunk


def test_loop_choices(fmus, tmp_path):
    scn = scenario_mod.load(str(mock_scenario(tmp_path, fmus, duration=0.02)))
    master = build_master(scn, resolve_fmus(scn, fmus["dir"]), clock=RealtimeClock(100.0))
    with pytest.raises(UserError, match="the C loop cannot run this: a clock paces the run"):
        master.run(scn.duration, loop="c")
    master = build_master(scn, resolve_fmus(scn, fmus["dir"]))
    with pytest.raises(UserError, match="unknown loop 'fast'; choose auto, c, python"):
        master.run(scn.duration, loop="fast")


def test_runs_extract_into_the_scratch_folder_and_remove_it(fmus, tmp_path, monkeypatch):
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setenv("COSIM_TMPDIR", str(scratch))
    seen = []

    class Look(Observer):
        def sample(self, k, result):
            if k == 0:
                seen.extend(p.name for p in scratch.iterdir())

    for fail_time in (1e9, 0.1):  # a whole run, and one whose controller fails
        scn = scenario_mod.load(str(mock_scenario(tmp_path, fmus, duration=0.2, fail_time=fail_time)))
        res = _run(scn, fmus, "auto", observers=[Look()])
        assert (res.error is None) == (fail_time > 1)
        assert list(scratch.iterdir()) == []
    assert len(seen) == 4 and all(n.startswith("cosim-fmu-") for n in seen)  # two FMUs, extracted there
