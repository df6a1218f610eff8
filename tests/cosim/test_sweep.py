"""``cosim sweep``: syntax, points and draws, failing points, resume, and a Dask cluster on
loopback giving the same results as the local process pool."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.errors import UserError
from cosim.metrics import METRICS
from cosim.sweep import make_points, parse_grid, parse_random, read_sweep_csv, run_sweep


# ---------------------------------------------------------------- syntax (no FMU needed)
def test_parse_grid_lists_ranges_and_strings():
    assert parse_grid("controller.m=3,5,7") == ("controller.m", [3, 5, 7])
    assert parse_grid("controller.m=3:15:2") == ("controller.m", [3, 5, 7, 9, 11, 13, 15])
    assert parse_grid("plant.Beq_scale=0.5:1.0:0.25") == ("plant.Beq_scale", [0.5, 0.75, 1.0])
    assert parse_grid("controller.tuning=default,paper") == ("controller.tuning", ["default", "paper"])
    assert parse_grid("plant.Beq_scale=1.5e-3") == ("plant.Beq_scale", [1.5e-3])


@pytest.mark.parametrize("text", ["controller.m", "m=3,5", "controller.m=", "controller.m=3,,5", "controller.m=3,3",
                                  "controller.m=9:3", "controller.m=1:2:0"])
def test_bad_grid_is_a_user_error(text):
    with pytest.raises(UserError):
        parse_grid(text)


def test_parse_random_and_draws():
    name, d = parse_random("plant.Beq_scale=uniform(0.8,1.2)")
    assert name == "plant.Beq_scale" and d.kind == "uniform" and d.args == (0.8, 1.2)
    for text in ("normal(1,0.05)", "lognormal(0,0.1)", "loguniform(1e-3,1e-1)", "randint(1,1000)", "choice(1,2,x)"):
        parse_random(f"plant.x={text}")
    seeds = parse_random("plant.noise_seed=randint(1,9)")
    pts = make_points([("controller.m", [5, 9])], [("plant.Beq_scale", d), seeds], samples=3, seed=7)
    assert len(pts) == 6 and [p.sample for p in pts] == [0, 1, 2, 0, 1, 2]
    # common random numbers: the same draws at every grid point; independent of the option order
    assert [p.params["plant.Beq_scale"] for p in pts[:3]] == [p.params["plant.Beq_scale"] for p in pts[3:]]
    swapped = make_points([("controller.m", [5, 9])], [parse_random("plant.noise_seed=randint(1,9)"),
                                                        ("plant.Beq_scale", d)], samples=3, seed=7)
    assert [p.params for p in swapped] == [{k: p.params[k] for k in swapped[0].params} for p in pts]
    assert all(0.8 <= p.params["plant.Beq_scale"] <= 1.2 and isinstance(p.params["plant.noise_seed"], int)
               for p in pts)
    other = make_points([], [("plant.Beq_scale", d)], samples=3, seed=8)
    assert [p.params for p in other] != [{"plant.Beq_scale": p.params["plant.Beq_scale"]} for p in pts[:3]]
    assert len({p.id for p in pts}) == 6


@pytest.mark.parametrize("text", ["plant.x", "plant.x=gauss(1,2)", "plant.x=uniform(2,1)", "plant.x=uniform(1)",
                                  "plant.x=normal(1,-1)", "plant.x=randint(1.5,3)", "plant.x=loguniform(0,1)",
                                  "plant.x=uniform(a,b)", "plant.x=choice()", "plant.x=uniform 1 2"])
def test_bad_random_is_a_user_error(text):
    with pytest.raises(UserError):
        parse_random(text)


@pytest.mark.parametrize("argv", [
    ["--grid", "controller.m"],
    ["--grid", "controller.m=3,,5"],
    ["--random", "plant.Beq_scale=gauss(1,0.1)"],
    ["--random", "plant.Beq_scale=uniform(1.2,0.8)"],
    ["--grid", "controller.m=3,5", "--samples", "3"],
    ["--grid", "controller.m=3", "--grid", "controller.m=5"],
    [],
])
def test_cli_bad_syntax_one_line_exit_2(argv, capsys, tmp_path):
    rc = main(["sweep", "balance", "--out", str(tmp_path / "s"), "--no-build", "--fmu-dir", str(tmp_path), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("cosim sweep: error: ") and len(err.splitlines()) == 1, err


def test_cli_unknown_parameter_exit_2(fmu_dir, capsys, tmp_path):
    rc = main(["sweep", "balance", "--out", str(tmp_path / "s"), "--fmu-dir", str(fmu_dir),
               "--grid", "controller.horizon=3,5"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "horizon" in err and len(err.splitlines()) == 1, err
    rc = main(["sweep", "balance", "--out", str(tmp_path / "s"), "--fmu-dir", str(fmu_dir),
               "--random", "controller.m=uniform(3,9)"])  # m is an Integer: uniform draws do not fit
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "controller.m" in err and len(err.splitlines()) == 1, err


# ---------------------------------------------------------------- running
def test_failing_point_recorded_and_rerun_skips(fmu_dir, tmp_path, capsys):
    out = tmp_path / "sweep"
    kw = dict(duration=0.4, out=out, fmu_dir=fmu_dir, workers=2, progress=False)
    grid = "plant.alpha_dot0=0.0,1e200"  # the second makes the plant's state non-finite in its first step
    r = run_sweep("balance", grid=[parse_grid(grid)], **kw)
    assert (r.ran, r.skipped, r.failed, r.fell) == (2, 0, 1, 0)  # a failed point is failed, not fallen
    rows = read_sweep_csv(out / "sweep.csv")
    assert [row["plant.alpha_dot0"] for row in rows] == [0.0, 1e200]
    ok, bad = rows
    assert ok["error"] is None and ok["completed"] == 1 and ok["fell"] == 0 and ok["sim_time"] == pytest.approx(0.4)
    assert bad["error"] and "plant: fmi2DoStep failed" in bad["error"] and bad["completed"] == 0
    assert bad["fell"] == 0 and bad["fall_time"] is None
    assert len(list((out / "points").glob("*.json"))) == 2
    assert (out / "figure7.png").is_file()
    before = (out / "sweep.csv").read_text()
    # rerun: nothing runs; extended grid: only the new point runs
    r = run_sweep("balance", grid=[parse_grid(grid)], **kw)
    assert (r.ran, r.skipped) == (0, 2)
    assert (out / "sweep.csv").read_text() == before
    r = run_sweep("balance", grid=[parse_grid(grid + ",0.1")], **kw)
    assert (r.ran, r.skipped) == (1, 2)
    rows = read_sweep_csv(out / "sweep.csv")
    assert [row["plant.alpha_dot0"] for row in rows] == [0.0, 1e200, 0.1]
    # --retry-failed reruns the failed point only
    r = run_sweep("balance", grid=[parse_grid(grid + ",0.1")], retry_failed=True, **kw)
    assert (r.ran, r.skipped) == (1, 2)
    # the command line: one failed point of three is exit code 1, the count in the last line
    rc = main(["sweep", "balance", "--grid", grid + ",0.1", "--duration", "0.4", "--out", str(out), "--fmu-dir",
               str(fmu_dir), "-q", "--no-figures"])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 1 and last.startswith("cosim sweep: error: 1 of 3 points failed (see the error column"), last
    # other settings in the same folder: refused
    with pytest.raises(UserError, match="other settings"):
        run_sweep("balance", grid=[parse_grid("controller.m=9")], overrides=["plant.Beq_scale=2.0"], **kw)
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["columns"][:2] == ["point", "plant.alpha_dot0"] and "error" in manifest["columns"]


def test_a_sweep_with_failed_points_exits_1_with_the_count_in_its_last_line(fmus, tmp_path, capsys):
    import shutil
    import zipfile

    fmu_dir = tmp_path / "fmus"
    shutil.copytree(fmus["dir"], fmu_dir)
    member = "binaries/linux64/RotaryPendulum.so"
    with zipfile.ZipFile(fmus["plant"]) as src, zipfile.ZipFile(fmu_dir / fmus["plant"].name, "w") as dst:
        for name in src.namelist():  # the plant's binary cut in half: every point fails to load it
            data = src.read(name)
            dst.writestr(name, data[:len(data) // 2] if name == member else data)
    out = tmp_path / "sweep"
    argv = ["sweep", "balance", "--grid", "plant.alpha_dot0=0,0.1", "--duration", "0.1", "--workers", "2",
            "--no-figures", "-q", "--no-build", "--fmu-dir", str(fmu_dir), "--out", str(out)]
    for ran in (2, 0):  # the run, then a rerun that skips the two failed points: the sweep still failed
        assert main(argv) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert f"2 points: {ran} run, {2 - ran} already done, 2 failed" in err[-2], err
        assert err[-1] == f"cosim sweep: error: 2 of 2 points failed (see the error column of {out / 'sweep.csv'}); " \
                          "--retry-failed reruns them", err
    rows = read_sweep_csv(out / "sweep.csv")
    assert all(f"{member} is truncated or damaged" in r["error"] for r in rows), rows


# ---------------------------------------------------------------- Dask on loopback
def test_dask_cluster_equals_local_pool(fmu_dir, dask_cluster, tmp_path):
    assert dask_cluster.startswith("tcp://127.0.0.1:")
    kw = dict(grid=[parse_grid("controller.m=5,9,13")], random=[parse_random("plant.noise_seed=randint(1,100000)")],
              samples=2, seed=3, duration=3.0, fmu_dir=fmu_dir, progress=False)
    local = run_sweep("balance", out=tmp_path / "local", workers=2, **kw)
    dist = run_sweep("balance", out=tmp_path / "dask", scheduler=dask_cluster, **kw)
    assert local.ran == dist.ran == 6 and local.failed == dist.failed == 0
    a, b = read_sweep_csv(tmp_path / "local" / "sweep.csv"), read_sweep_csv(tmp_path / "dask" / "sweep.csv")
    assert [r["controller.m"] for r in a] == [5, 5, 9, 9, 13, 13]
    assert len({r["plant.noise_seed"] for r in a}) == 2
    for ra, rb in zip(a, b, strict=True):
        assert ra["plant.noise_seed"] == rb["plant.noise_seed"]
        for c in METRICS:
            assert ra[c] == rb[c], (c, ra[c], rb[c])  # exactly: each point is deterministic
    assert all(r["completed"] == 1 and r["fell"] == 0 and r["alpha_rms_deg"] > 0 for r in a)
    # both cluster workers ran points (each a separate process)
    workers = {json.loads(f.read_text())["worker"] for f in (tmp_path / "dask" / "points").glob("*.json")}
    assert len(workers) == 2, workers
    assert all(Path(p).is_file() for p in (tmp_path / "dask" / "sweep.csv", tmp_path / "dask" / "figure7.png"))
    assert (tmp_path / "dask" / "robustness.png").is_file()


# ---------------------------------------------------------------- metrics on synthetic runs
def _synthetic(n=5000, h=0.002):
    import numpy as np

    t = np.arange(n) * h
    return {"time": t, "theta": np.zeros(n), "alpha": np.zeros(n), "theta_ref": np.zeros(n), "Vm": np.ones(n),
            "mode": np.ones(n), "qp_status": np.zeros(n)}


def test_metrics_windows_and_falls():
    import math

    import numpy as np

    from cosim import scenario as scenario_mod
    from cosim.metrics import run_metrics

    scn = scenario_mod.load("balance", ["scenario.duration=10.0"])  # set-point changes at 2, 5, 8 s
    cols = _synthetic()
    t = cols["time"]
    cols["alpha"] = 0.01 * np.sin(2 * np.pi * 3 * t) + 2 * np.pi  # whole turns are upright too
    cols["alpha"][(t >= 2.0) & (t < 3.5)] = 0.2  # a transient after the step at 2 s: left out of "settled"
    m = run_metrics(cols, 0.002, scn, transient=1.5)
    assert m["fell"] == 0 and m["caught"] == 1 and m["catch_time"] == 0.0 and m["completed"] == 1
    # settled: [1, 2) + [3.5, 5) + [6.5, 8) + [9.5, 10) = 4.5 s (catch_settle = 1 s in balance.toml)
    assert m["settled_time"] == pytest.approx(4.5)
    assert m["alpha_max"] == pytest.approx(0.01, rel=1e-3) and m["alpha_rms"] == pytest.approx(0.01 / math.sqrt(2),
                                                                                                 rel=2e-2)
    assert m["alpha_max_all"] == pytest.approx(0.2)  # transients included
    assert m["alpha_max_deg"] == pytest.approx(math.degrees(m["alpha_max"]))
    assert m["energy"] == pytest.approx(10.0) and m["du2"] == 0.0 and m["qp_failures"] == 0
    # a fall past 45 deg at 6 s ends the windows there
    cols2 = _synthetic()
    cols2["alpha"][t >= 6.0] = math.radians(50)
    m2 = run_metrics(cols2, 0.002, scn)
    assert m2["fell"] == 1 and m2["fall_time"] == pytest.approx(6.0) and m2["energy"] == pytest.approx(6.0)
    # back to swing-up (mode 0) counts as a fall; QP failures are counted in balance only
    cols3 = _synthetic()
    cols3["mode"][t >= 4.0] = 0
    cols3["qp_status"][(t >= 1.0) & (t < 1.01)] = 3
    cols3["qp_status"][t >= 4.5] = 3
    m3 = run_metrics(cols3, 0.002, scn)
    assert m3["fell"] == 1 and m3["fall_time"] == pytest.approx(4.0) and m3["qp_failures"] == 5
    # an error is a failure, not a fall; a run with no balance sample is not caught
    m4 = run_metrics({**_synthetic(), "mode": np.zeros(5000)}, 0.002, scn, error="boom")
    assert m4["completed"] == 0 and m4["fell"] == 0 and m4["caught"] == 0 and m4["alpha_rms"] is None
    m5 = run_metrics(_synthetic(), 0.002, scn, error="boom")
    assert m5["completed"] == 0 and m5["fell"] == 0 and m5["fall_time"] is None


# ---------------------------------------------------------------- the robustness map
def test_robustness_map_of_a_2x2_grid_shows_the_csv(fmu_dir, tmp_path):
    import math

    from cosim.sweep.plots import MAP_ROWS, map_grids

    grid = [parse_grid("plant.tau_coulomb=0,0.01"), parse_grid("plant.V_deadzone=0,0.3"),
            parse_grid("controller.tuning=default,paper")]
    r = run_sweep("tracking", grid=grid, duration=4.0, out=tmp_path / "map", fmu_dir=fmu_dir, workers=2,
                  progress=False)
    assert tmp_path / "map" / "robustness_map.png" in r.figures
    rows = read_sweep_csv(tmp_path / "map" / "sweep.csv")
    data = map_grids(rows, [n for n, _ in grid])
    assert (data["x"], data["y"], data["xs"], data["ys"]) == ("plant.tau_coulomb", "plant.V_deadzone",
                                                              [0.0, 0.01], [0.0, 0.3])
    assert list(data["columns"]) == [("default",), ("paper",)]
    for row in rows:
        cell = data["columns"][(row["controller.tuning"],)]
        i, j = data["ys"].index(row["plant.V_deadzone"]), data["xs"].index(row["plant.tau_coulomb"])
        assert cell["kept"][i, j] == 1 - row["fell"]
        for metric, _label in MAP_ROWS[1:]:
            shown = cell[metric][i, j]
            assert (math.isnan(shown) if row["fell"] else shown == row[metric]), (metric, row)
    # what the map is for: the shipped tuning keeps the balance over this grid, the chapter's falls
    assert [row["fell"] for row in rows if row["controller.tuning"] == "default"] == [0, 0, 0, 0]
    assert [row["fell"] for row in rows if row["controller.tuning"] == "paper"] == [1, 1, 1, 1]
    assert all(row["theta_err_level_end_deg"] > 0 for row in rows if not row["fell"])


def test_points_on_kept_fmu_instances_equal_fresh_instances(fmu_dir, tmp_path, monkeypatch):
    """A worker resets its FMU instances between points (fmi2Reset, then the point's start values):
    every metric equals that of a fresh instance, after a point that failed too (its instance is
    replaced) and with the noise seed swept (the plant's generator restarts)."""
    from cosim.sweep import run as run_mod
    from cosim.sweep import worker

    def in_process(reuse):
        def run_local(tasks, _workers, finished, **_kw):
            for t in tasks:
                finished(worker.run_point({**t, "reuse": reuse}))
        return run_local

    grid = [parse_grid("plant.alpha_dot0=0.0,1e200,0.3"), parse_grid("plant.noise_seed=2,5")]
    metrics = {}
    for reuse in (True, False):
        worker._KEPT.clear()
        monkeypatch.setattr(run_mod, "run_local", in_process(reuse))
        r = run_sweep("balance", grid=grid, duration=0.3, out=tmp_path / str(reuse), fmu_dir=fmu_dir, progress=False,
                      figures=False)
        assert (r.ran, r.failed) == (6, 2)
        metrics[reuse] = {k: {m: v for m, v in rec["metrics"].items() if m not in ("wall_time", "rtf")}
                          for k, rec in r.records.items()}
        if reuse:
            assert len(worker._KEPT) == 2  # one plant, one controller instance for all six points
    assert metrics[True] == metrics[False]
    worker._KEPT.clear()
