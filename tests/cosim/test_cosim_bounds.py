"""Bounds checked before any work, and bad input as one line with exit code 2:
sizes, time settings, physics and tuning, summary settings, paths, options."""

from __future__ import annotations

import math
import subprocess
import tempfile

import pytest
from support import assert_one_line_error, mock_scenario, run_cli

from cosim import scenario as scenario_mod
from cosim.closed_loop import simulate
from cosim.errors import UserError
from cosim.master import build_master
from cosim.sweep import MAX_POINTS, make_points, parse_grid
from ihmpc_fmu.tuning import M_MAX, Tuning
from plant_fmu.parameters import PendulumParameters


@pytest.fixture
def tmpdir_watch(tmp_path, monkeypatch):
    """The temporary folder of this test, where runs extract their FMUs (COSIM_TMPDIR) and Python
    puts its temporary files: empty afterwards means nothing leaked."""
    d = tmp_path / "tmpdir"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    monkeypatch.setenv("COSIM_TMPDIR", str(d))
    return d


def run_balance(capsys, fmus, tmp_path, *sets, args=()):
    argv = ["run", "balance", "-q", "--no-figures", "--fmu-dir", fmus["dir"], "--no-build", "--out", tmp_path / "o"]
    for s in sets:
        argv += ["--set", s]
    return run_cli(capsys, *argv, *args)


# ---------------------------------------------------------------- sizes
def test_control_horizon_bound():
    assert Tuning(m=M_MAX).m == M_MAX
    with pytest.raises(ValueError, match=r"'m' \(control horizon\) must be in 1\.\.100, got 100000"):
        Tuning(m=100000)


def test_control_horizon_bound_on_the_command_line(fmus, tmp_path, capsys, tmpdir_watch):
    rc, _, err = run_balance(capsys, fmus, tmp_path, "controller.m=100000")
    assert_one_line_error(rc, err, "--set controller.m=100000", "must be in 1..100")
    assert list(tmpdir_watch.iterdir()) == []


def test_sweep_point_count_is_checked_before_the_points_exist():
    big = parse_grid("controller.m=1:100000")
    with pytest.raises(UserError, match=rf"100000 x 100000 = 10000000000 points; at most {MAX_POINTS}"):
        make_points([big, parse_grid("plant.mp_scale=1:100000")], [])


def test_sweep_seed_must_be_non_negative(fmus, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "sweep", "balance", "--grid", "controller.m=7,9", "--seed", "-1",
                         "--random", "plant.Beq_scale=uniform(0.9,1.1)", "--fmu-dir", fmus["dir"],
                         "--out", tmp_path / "sw", "-q")
    assert_one_line_error(rc, err, "--seed must be a whole number >= 0, got -1")


def test_sweep_duration_shorter_than_a_step(fmus, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "sweep", "balance", "--grid", "controller.m=7,9", "--duration", "1e-9",
                         "--fmu-dir", fmus["dir"], "--out", tmp_path / "sw", "-q")
    assert_one_line_error(rc, err, "--duration 1e-09", "shorter than one communication step (0.002 s)")


def test_a_bad_sweep_point_is_refused_before_any_runs(fmus, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "sweep", "balance", "--grid", "plant.mp=0.1,-1", "--fmu-dir", fmus["dir"],
                         "--out", tmp_path / "sw", "-q")
    assert_one_line_error(rc, err, "point 1 (plant.mp=-1)", "plant.mp = -1.0 is outside its allowed range (0, inf)")
    assert not (tmp_path / "sw").exists()


# ---------------------------------------------------------------- time settings
@pytest.mark.parametrize("setting, needles", [
    ("scenario.duration=1e9", ["5e+11 steps", "at most 5000000 steps"]),
    ("scenario.step=1e-300", ["scenario.step = 1e-300 s is below 1e-09 s"]),
    ("scenario.start=1e12", ["scenario.start = 1e+12 s is outside [-1e+06, 1e+06] s"]),
    ("scenario.start=1e8", ["scenario.start = 1e+08 s is outside [-1e+06, 1e+06] s"]),
    ("scenario.duration=1e-12", ["shorter than one communication step (0.002 s)"]),
])
def test_time_settings_one_line_no_leak(fmus, tmp_path, capsys, tmpdir_watch, setting, needles):
    rc, _, err = run_balance(capsys, fmus, tmp_path, setting)
    assert_one_line_error(rc, err, f"--set {setting}", *needles)
    assert list(tmpdir_watch.iterdir()) == []


def test_master_closes_its_fmus_when_the_duration_is_refused(fmus, tmp_path, tmpdir_watch):
    scn = scenario_mod.load(str(mock_scenario(tmp_path, fmus)))
    master = build_master(scn, {n: i.fmu for n, i in scn.instances.items()})
    assert len(list(tmpdir_watch.iterdir())) == 2  # both FMUs extracted
    with pytest.raises(UserError, match="at most 5000000 steps"):
        master.run(1e9)
    assert list(tmpdir_watch.iterdir()) == []


def test_realtime_zero_is_refused(fmus, tmp_path, capsys):
    rc, _, err = run_balance(capsys, fmus, tmp_path, args=("--realtime", "0"))
    assert_one_line_error(rc, err, "--realtime 0: the speed must be within [0.001, 1e+06]")


# ---------------------------------------------------------------- physics and tuning: before the run, exit 2
@pytest.mark.parametrize("setting, needles", [
    ("plant.mp=-1", ["plant.mp = -1.0 is outside its allowed range (0, inf)"]),
    ("plant.Beq_scale=0", ["plant.Beq_scale = 0.0 is outside its allowed range (0, inf)"]),
    ("plant.noise_theta=-1", ["plant.noise_theta = -1.0 is outside its allowed range [0, 1]"]),
    ("plant.eta_g_scale=2", ["the effective plant.eta_g = 0.9 x 2.0", "outside its allowed range (0, 1]"]),
    ("controller.R=-1", ["controller: tuning field 'R' must be positive definite"]),
    ("controller.mp=0", ["controller: parameter 'mp' (pendulum mass) = 0.0 kg is outside"]),
    ("controller.preset=qube", ["controller: unknown preset 'qube'"]),
])
def test_bad_physics_or_tuning_before_the_run(fmus, tmp_path, capsys, tmpdir_watch, setting, needles):
    rc, _, err = run_balance(capsys, fmus, tmp_path, setting)
    assert_one_line_error(rc, err, f"--set {setting}", *needles)
    assert not (tmp_path / "o" / "result.csv").exists()  # nothing ran
    assert list(tmpdir_watch.iterdir()) == []


def test_pendulum_parameters_refuse_bools():
    with pytest.raises(ValueError, match="parameter 'mp' .* must be a number, got True"):
        PendulumParameters(mp=True)
    with pytest.raises(ValueError, match="'encoder_theta' .* must be a number, got False"):
        PendulumParameters(encoder_theta=False)


@pytest.mark.parametrize("duration, needle", [(-1, "must be at least one sample (0.002 s)"),
                                              (1e-9, "must be at least one sample"),
                                              (math.nan, "must be a finite number of seconds")])
def test_closed_loop_duration(duration, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        simulate(PendulumParameters(), duration)


# ---------------------------------------------------------------- scenario files and settings
def test_binary_toml(tmp_path, capsys):
    p = tmp_path / "x.toml"
    p.write_bytes(bytes(range(256)) * 4)
    rc, _, err = run_cli(capsys, "run", p, "-q")
    assert_one_line_error(rc, err, f"{p}: not a TOML text file (not UTF-8 at byte 128)")


def test_scenario_name_cannot_leave_results(fmus, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, _, err = run_cli(capsys, "run", "balance", "-q", "--fmu-dir", fmus["dir"], "--set", "scenario.name=../../x")
    assert_one_line_error(rc, err, "--set scenario.name=../../x", "must be a plain name")
    assert not (tmp_path.parent / "x").exists() and not (tmp_path / "results").exists()


@pytest.mark.parametrize("setting, needles", [
    ("summary.reference=nosuch", ["summary.reference = 'nosuch' is not a signal of the scenario",
                                  "signals: theta_ref, tau_d"]),
    ("summary.disturbance=theta_rf", ["is not a signal", "did you mean 'theta_ref'"]),
    ("summary.disturbance_window=-1", ["summary.disturbance_window = -1 must be >= 0"]),
    ("summary.catch_settle=abc", ["summary.catch_settle must be a finite number, got 'abc'"]),
])
def test_summary_settings(setting, needles):
    with pytest.raises(UserError) as e:
        scenario_mod.load("balance", [setting])
    msg = str(e.value)
    assert msg.startswith(f"--set {setting}: "), msg  # blamed on the --set, not on the scenario file
    for n in needles:
        assert n in msg


def test_no_figures_are_announced_with_no_figures(fmus, tmp_path, capsys):
    p = mock_scenario(tmp_path, fmus, duration=0.1)
    rc, out, err = run_cli(capsys, "run", p, "--out", tmp_path / "o", "--no-figures")
    assert rc == 0, err
    assert out.strip() == f"wrote {tmp_path / 'o'}/result.csv, summary.json, scenario.toml"


# ---------------------------------------------------------------- read-only output places, bench --cpu
@pytest.fixture
def read_only_dir(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=True)


@pytest.mark.parametrize("where", ["x.ssp", "sub/x.ssp"])
def test_ssp_out_read_only(fmus, read_only_dir, capsys, where):
    rc, _, err = run_cli(capsys, "ssp", "balance", "--fmu-dir", fmus["dir"], "--out",
                         read_only_dir / where)
    assert_one_line_error(rc, err, f"cannot write {read_only_dir / where}: Read-only file system")


@pytest.mark.parametrize("where, needle", [("b", "cannot create the output folder"),
                                           ("", "cannot write into the output folder")])
def test_build_out_read_only(read_only_dir, capsys, where, needle):
    rc, _, err = run_cli(capsys, "build", "--out", read_only_dir / where)
    assert_one_line_error(rc, err, needle)


def test_bench_cpu_outside_the_affinity_set(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "bench", "--cpu", "99", "--out", tmp_path / "b", "-q")
    assert_one_line_error(rc, err, "--cpu 99: not a CPU this process may run on (available: ")


def test_bench_duration_shorter_than_a_step(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "bench", "--duration", "1e-9", "--out", tmp_path / "b", "-q")
    assert_one_line_error(rc, err, "--duration 1e-09: the duration 1e-09 s is shorter than one communication step")
