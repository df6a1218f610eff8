"""``cosim bench`` on a short run: every engine runs, bench.json has the contract keys, the engines agree
on the final state; ecos runs where ecospy loads and is otherwise skipped with a note."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

from support import ROOT

from cosim import scenario as scenario_mod
from cosim.bench import TARGETS, format_table, run_bench
from cosim.bench.engines import ecos_unavailable
from cosim.cli import main
from ihmpc_fmu import Tuning
from plant_fmu import PendulumParameters


def test_bench_short_run(fmus, tmp_path):
    s = run_bench(tmp_path, scenario="balance", duration=1.0, fmu_dir=fmus["dir"], repeat=1, log=lambda m: None,
                  throughputs=False)
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["rtf"] == s["rtf"]
    for key in ("rtf", "ratio_vs_libcosim", "ratio_vs_fmpy_ssp", "controller_step_p99_us", "rtf_native", "rtf_python",
                "controller_step_native_p50_us", "controller_step_native_p99_us", "controller_step_python_p50_us",
                "controller_step_python_p99_us", "ratio_vs_libcosim_python", "ratio_vs_fmpy_ssp_python",
                "master_overhead_per_step_us", "rtf_lean_record", "floor_us_per_step", "floor_us_per_step_python",
                "master_vs_floor_median"):
        assert isinstance(data[key], float) and data[key] > 0, (key, data["engines"])
    assert data["rtf"] == data["rtf_native"] and data["controllers"] == ["native", "python"]
    compared = ["ours_ssp", "libcosim", "fmpy_ssp"]
    ecos_note = ecos_unavailable()
    if ecos_note is None:
        compared.append("ecos")
        assert isinstance(data["ratio_vs_ecos"], float) and isinstance(data["ratio_vs_ecos_python"], float)
    else:
        assert "ratio_vs_ecos" not in data and f"{ecos_note}: no ecos comparison" in data["notes"]
    # the comparison system balances in every engine (else no ratio is made)
    for name in compared:
        assert data["balance_fraction"][name] == 1.0 and data["balance_fraction_python"][name] == 1.0, name
    for name in ["ours", "ours_lean", *compared]:
        e = data["engines"][name]
        assert "error" not in e and e["total_s"] > 0, e
    assert data["engines"]["ours"]["steps"] == 500 and data["engines"]["ours_lean"]["recorded"] == 5
    # the same system: libcosim's state equals ours, ecos's to round-off; fmpy.ssp's differs a little (it starts
    # every connector at 0 instead of exchanging the initial outputs, so its first controller sample differs)
    diffs = data["final_state_diff_vs_ours_ssp"]
    assert diffs["libcosim"] <= 1e-9 and diffs["floor"] <= 1e-9 and diffs["fmpy_ssp"] < 0.05, diffs
    assert set(data["ratio_to_floor"]) >= {"ours_ssp", "libcosim"}
    # each engine's process loaded what it uses: with the native controller, none of the Python controller's
    # libraries (ecos, where it runs, not even numpy)
    for name, e in data["engines"].items():
        assert not set(e["modules"]) & {"scipy", "piqp", "daqp", "control", "matplotlib"}, (name, e["modules"])
    if ecos_note is None:
        assert "numpy" not in data["engines"]["ecos"]["modules"]
    if ecos_note is None:  # ecos adds its time up in floating point: its plant steps differ in the last bits
        assert diffs["ecos"] <= 1e-9, diffs
    assert "controller" not in data and "qp_solvers" not in data  # benchmarks/, not cosim bench
    assert set(data["targets"]) == set(TARGETS)
    text = format_table(data)
    assert "libcosim" in text and "target rtf" in text and "python controller" in text


def test_bench_bad_arguments_exit_2(capsys, tmp_path):
    assert main(["bench", "--out", str(tmp_path), "--repeat", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cosim bench: error: ") and len(err.splitlines()) == 1
    assert main(["bench", "nosuch", "--out", str(tmp_path)]) == 2


def test_bench_library_does_not_import_the_cli():
    code = "import sys, cosim.bench, cosim.bench.child; print('cosim.cli' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "False"


def _benchmark(name):
    """A script of benchmarks/ as a module."""
    path = ROOT / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_controller_step_breakdown_replays_the_fmu(fmus):
    """benchmarks/bench_controller_step.py: the controller the FMU's own parameter mapping builds, stepped
    in-process through the measurements of the FMU run, gives the FMU's voltage exactly; every balance
    sample has an estimator and a QP time."""
    b = _benchmark("bench_controller_step")
    scn = scenario_mod.load("balance", ["scenario.duration=1.0"])
    run = b.fmu_run(scn, fmus["dir"])
    c = b.breakdown(run, b.replay(b.controller_for(scn), run))
    assert c["samples"] == 500 and c["balance_samples"] == 500
    assert c["vm_max_abs_diff_vs_fmu"] == 0.0
    assert c["qp_balance"]["n"] == c["estimator_balance"]["n"] == c["balance_samples"]
    assert 0 < c["unconstrained_samples"] < c["balance_samples"]
    assert "QP (IHMPC.solve)" in b.format_breakdown(c)


def test_qp_solver_comparison_on_the_loops_qps():
    """benchmarks/bench_solve.py --solvers: the loop's QPs (IHMPC.qp_data) solved by piqp dense and sparse,
    DAQP and clarabel reach the same optimum."""
    b = _benchmark("bench_solve")
    qps = []
    b.closed_loop_times(PendulumParameters.preset("srv02-rotpen"), Tuning(), 0.4, True, qps=qps)
    q = b.compare_qp_solvers(qps)
    assert q["qps"] == 200 and q["variables"] == 20 and q["constraints"] == 39  # Tuning(): m = 20
    assert q["piqp_dense"]["not_solved"] == q["piqp_sparse"]["not_solved"] == q["daqp"]["not_solved"] == 0
    assert q["piqp_sparse"]["max_rel_objective_diff_vs_piqp_dense"] < 1e-8
    assert q["daqp"]["max_rel_objective_diff_vs_piqp_dense"] < 1e-4
    assert q["clarabel"]["max_rel_objective_diff_vs_piqp_dense"] < 1e-2
    assert "piqp_sparse" in b.format_solvers(q)
